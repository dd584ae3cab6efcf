"""A replay batch: ``B`` sub-trajectories of ``H`` steps, time-major, and its move to a device.

:meth:`pretrain.data.buffer.ReplayBuffer.sample` makes them;
:meth:`pretrain.agent.Agent.update` takes them.

Example:
    >>> import torch
    >>> batch = Batch(*(torch.zeros(2) for _ in range(7)))
    >>> sorted(batch.tensors())[:3]
    ['actions', 'mask', 'nstep_discount']
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import torch

__all__ = ["Batch"]


@dataclass
class Batch:
    """A batch of ``B`` sub-trajectories of ``H`` steps, time-major.

    Observations keep the buffer's ``obs_dtype`` (uint8 for pixels); everything else is float32.

    Attributes:
        obs: ``(H + 1, B, *stacked_obs_shape)``, the observations ``o_t .. o_{t+H}``.
        actions: ``(H, B, action_dim)``, the actions ``a_t .. a_{t+H-1}``.
        rewards: ``(H, B)``, the rewards ``r_t .. r_{t+H-1}``.
        mask: ``(H, B)``, 1 where step ``h`` is a transition of the start's episode, else 0. Where
            it is 0 the entries of ``obs``, ``actions`` and ``rewards`` repeat the last valid ones.
            ``obs[h + 1]`` is a real observation exactly where ``mask[h]`` is 1.
        nstep_reward: ``(B,)``, ``sum_{h<k} gamma^h r_{t+h}`` with
            ``k = min(n_step, transitions left in the episode from t)``.
        nstep_discount: ``(B,)``, ``gamma^k``, or 0 where the episode terminated within those
            ``k`` steps (a truncated episode still bootstraps).
        nstep_obs: ``(B, *stacked_obs_shape)``, the observation ``o_{t+k}`` to bootstrap from.
    """

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    mask: torch.Tensor
    nstep_reward: torch.Tensor
    nstep_discount: torch.Tensor
    nstep_obs: torch.Tensor

    def tensors(self) -> dict[str, torch.Tensor]:
        """The batch's tensors by field name."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def to(self, device: str | torch.device) -> Batch:
        """The batch on ``device``: one ``.to(device, non_blocking=True)`` per tensor.

        A batch already there is returned as it is (the CPU pipeline samples where it trains).
        Towards CUDA, each tensor is first copied into pinned (page-locked) host memory, so the
        copy to the GPU runs asynchronously; pinning needs CUDA, and happens only where it is
        available. The pinned blocks come from torch's caching host allocator, which keeps a
        block until the copy that reads it is done.

        Example:
            >>> batch = Batch(*(torch.zeros(2) for _ in range(7)))
            >>> batch.to("cpu") is batch, batch.to("meta").obs.device
            (True, device(type='meta'))
        """
        device = torch.device(device)
        tensors = self.tensors()
        if all(t.device == device for t in tensors.values()):
            return self
        pin = device.type == "cuda" and torch.cuda.is_available()
        moved = {}
        for name, t in tensors.items():
            if pin and t.device.type == "cpu":
                t = t.pin_memory()
            moved[name] = t.to(device, non_blocking=True)
        return Batch(**moved)
