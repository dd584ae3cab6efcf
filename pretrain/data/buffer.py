"""Replay buffer of the TCRL pipeline: episode-bounded H-step windows with n-step returns.

Storage layout. Episodes are stored back to back. An episode with ``T`` transitions stores its
``T + 1`` observations ``o_0 .. o_T`` once each in one observation array, and its ``T`` actions,
rewards and episode ids in the transition arrays. Because every episode contributes exactly one
observation more than it has transitions, the observation ``o_t`` of the transition with global
index ``i`` in episode ``e`` sits at row ``i + e`` of the observation array, and its next
observation at row ``i + e + 1``. Frame stacks are assembled at sampling time, so each frame is
stored once whatever ``frame_stack`` is.

Sampling. The start transition is drawn uniformly over all stored transitions, so the last
transitions of every episode (the terminal ones in particular) are sampled as often as any other.
Window steps that run past the end of the start's episode get mask 0 and repeat the last valid
entry of that episode; data from another episode is never returned. A sample is a
:class:`pretrain.data.batch.Batch`.

Example:
    >>> import torch
    >>> from pretrain.data.buffer import ReplayBuffer
    >>> buffer = ReplayBuffer((3,), action_dim=1, horizon=2, n_step=2, capacity=8)
    >>> buffer.start_episode(torch.zeros(3))
    >>> for step in range(4):
    ...     buffer.add(torch.zeros(1), 1.0, torch.full((3,), step + 1.0),
    ...                terminated=False, truncated=step == 3)
    >>> len(buffer), buffer.num_episodes
    (4, 1)
    >>> batch = buffer.sample(16, generator=torch.Generator().manual_seed(0))
    >>> tuple(batch.obs.shape), tuple(batch.actions.shape), tuple(batch.mask.shape)
    ((3, 16, 3), (2, 16, 1), (2, 16))
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from latentwrap.validation import check_int
from pretrain.data.batch import Batch

__all__ = ["Batch", "ReplayBuffer"]


def _grow(tensor: torch.Tensor, min_rows: int) -> torch.Tensor:
    """Returns ``tensor`` or a copy with at least ``min_rows`` rows, doubling the row count."""
    rows = tensor.shape[0]
    if rows >= min_rows:
        return tensor
    new_rows = max(min_rows, 2 * rows, 1)
    grown = torch.empty((new_rows, *tensor.shape[1:]), dtype=tensor.dtype, device=tensor.device)
    grown[:rows] = tensor
    return grown


class ReplayBuffer:
    """Unbounded replay buffer that samples H-step sub-trajectories inside single episodes.

    Feed it one episode at a time: :meth:`start_episode` with the reset observation, then
    :meth:`add` once per environment step. Storage starts at ``capacity`` transitions and doubles
    whenever it is full, so nothing is ever evicted.

    Args:
        obs_shape: Shape of one stored observation. With ``frame_stack > 1`` this is the shape of
            a single frame, e.g. ``(3, 64, 64)``.
        action_dim: Size of the (flat) action vector.
        obs_dtype: Storage dtype of observations, e.g. ``torch.uint8`` for pixels.
        horizon: Number of steps ``H`` of each sampled sub-trajectory.
        n_step: Number of steps ``n`` of the critic's n-step return.
        gamma: Discount of the n-step return, in ``[0, 1]``.
        frame_stack: Number ``k`` of most recent frames concatenated on axis 0 of each sampled
            observation, padded at the episode start with the episode's first frame (as
            ``gymnasium.wrappers.FrameStackObservation(env, k, padding_type="reset")``). With 1,
            observations are returned as stored.
        capacity: Initial number of transitions preallocated; storage grows past it.
        device: Where storage lives and batches are returned.

    Raises:
        TypeError: If an argument has the wrong type.
        ValueError: If an argument has an invalid value.

    Example:
        >>> import numpy as np
        >>> buffer = ReplayBuffer((1, 2, 2), action_dim=2, obs_dtype=torch.uint8, frame_stack=3)
        >>> buffer.start_episode(np.zeros((1, 2, 2), dtype=np.uint8))
        >>> buffer.add(np.zeros(2), 0.5, np.ones((1, 2, 2), dtype=np.uint8), False, False)
        >>> batch = buffer.sample(4)
        >>> tuple(batch.obs.shape), batch.obs.dtype, buffer.stacked_obs_shape
        ((6, 4, 3, 2, 2), torch.uint8, (3, 2, 2))
    """

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        action_dim: int,
        *,
        obs_dtype: torch.dtype = torch.float32,
        horizon: int = 5,
        n_step: int = 3,
        gamma: float = 0.99,
        frame_stack: int = 1,
        capacity: int = 100_000,
        device: str | torch.device = "cpu",
    ) -> None:
        if not isinstance(obs_shape, Sequence) or not all(
            isinstance(d, int) and not isinstance(d, bool) for d in obs_shape
        ):
            raise TypeError(f"obs_shape must be a tuple of ints, got {obs_shape!r}")
        if any(d < 1 for d in obs_shape):
            raise ValueError(f"obs_shape must have positive sizes, got {tuple(obs_shape)}")
        if not isinstance(obs_dtype, torch.dtype):
            raise TypeError(f"obs_dtype must be a torch.dtype, got {obs_dtype!r}")
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float)):
            raise TypeError(f"gamma must be a float, got {type(gamma).__name__} ({gamma!r})")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        frame_stack = check_int("frame_stack", frame_stack, minimum=1)
        if frame_stack > 1 and len(obs_shape) == 0:
            raise ValueError(
                "frame_stack > 1 stacks frames on axis 0, so obs_shape needs at least one "
                f"dimension, got {tuple(obs_shape)}"
            )
        self.obs_shape: tuple[int, ...] = tuple(obs_shape)
        self.action_dim = check_int("action_dim", action_dim, minimum=1)
        self.obs_dtype = obs_dtype
        self.horizon = check_int("horizon", horizon, minimum=1)
        self.n_step = check_int("n_step", n_step, minimum=1)
        self.gamma = float(gamma)
        self.frame_stack = frame_stack
        capacity = check_int("capacity", capacity, minimum=1)
        self.device = torch.device(device)

        dev = self.device
        # Transition arrays, one row per transition.
        self._obs = torch.empty((capacity + 1, *self.obs_shape), dtype=obs_dtype, device=dev)
        self._actions = torch.empty((capacity, action_dim), dtype=torch.float32, device=dev)
        self._rewards = torch.empty((capacity,), dtype=torch.float32, device=dev)
        self._episode = torch.empty((capacity,), dtype=torch.int64, device=dev)
        # Episode arrays: transitions [start, end) belong to the episode.
        ep_capacity = 64
        self._ep_start = torch.empty((ep_capacity,), dtype=torch.int64, device=dev)
        self._ep_end = torch.empty((ep_capacity,), dtype=torch.int64, device=dev)
        self._ep_terminated = torch.zeros((ep_capacity,), dtype=torch.bool, device=dev)

        self._num_transitions = 0
        self._num_obs = 0
        self._num_slots = 0  # episodes in the arrays, including an in-progress empty one
        self._current_length = 0  # transitions of the last episode
        self._open = False  # whether the last episode still accepts add()

        # Constants used by sample().
        self._gamma_powers = (
            torch.tensor(self.gamma, dtype=torch.float64) ** torch.arange(self.n_step + 1)
        ).to(device=dev, dtype=torch.float32)
        self._window_steps = torch.arange(self.horizon + 1, device=dev).unsqueeze(1)
        self._nstep_steps = torch.arange(self.n_step, device=dev).unsqueeze(1)
        self._frame_lags = torch.arange(self.frame_stack - 1, -1, -1, device=dev)

    # ------------------------------------------------------------------ properties

    def __len__(self) -> int:
        """Number of stored transitions."""
        return self._num_transitions

    @property
    def num_episodes(self) -> int:
        """Number of episodes with at least one stored transition, finished or in progress."""
        empty_last = self._num_slots > 0 and self._current_length == 0
        return self._num_slots - int(empty_last)

    @property
    def stacked_obs_shape(self) -> tuple[int, ...]:
        """Shape of one sampled observation: ``obs_shape`` with axis 0 times ``frame_stack``."""
        if self.frame_stack == 1:
            return self.obs_shape
        return (self.frame_stack * self.obs_shape[0], *self.obs_shape[1:])

    # ------------------------------------------------------------------ collection

    def start_episode(self, obs: Any) -> None:
        """Begins a new episode with its first (reset) observation.

        An episode still in progress ends here without being terminal (as if truncated). An
        episode without any transition is discarded, its observation replaced.

        Args:
            obs: First observation, array-like of shape ``obs_shape`` (a single frame when
                ``frame_stack > 1``).

        Raises:
            ValueError: If ``obs`` has the wrong shape.
            TypeError: If ``obs`` holds floats but ``obs_dtype`` is an integer type.
        """
        frame = self._as_obs(obs, "obs")
        if self._num_slots > 0 and self._current_length == 0:
            self._obs[self._num_obs - 1] = frame
            return
        self._reserve(self._num_transitions, self._num_obs + 1, self._num_slots + 1)
        self._obs[self._num_obs] = frame
        slot = self._num_slots
        self._ep_start[slot] = self._num_transitions
        self._ep_end[slot] = self._num_transitions
        self._ep_terminated[slot] = False
        self._num_obs += 1
        self._num_slots += 1
        self._current_length = 0
        self._open = True

    def add(
        self, action: Any, reward: float, next_obs: Any, terminated: bool, truncated: bool
    ) -> None:
        """Appends one transition to the episode in progress.

        Args:
            action: Action taken, array-like of shape ``(action_dim,)``.
            reward: Reward received.
            next_obs: Observation after the step, shape ``obs_shape``. For the last step of an
                episode this is the final observation (Gymnasium's returned ``obs``, not the next
                reset observation).
            terminated: Whether the episode reached a terminal state; stops bootstrapping.
            truncated: Whether the episode was cut off (time limit); it still bootstraps. A step
                both terminated and truncated is terminal.

        Raises:
            RuntimeError: If no episode was started, or the last one has ended.
            ValueError: If ``action`` or ``next_obs`` has the wrong shape.
            TypeError: If ``next_obs`` holds floats but ``obs_dtype`` is an integer type.
        """
        if self._num_slots == 0:
            raise RuntimeError(
                "add() called before start_episode(); call start_episode(obs) with the reset "
                "observation first"
            )
        if not self._open:
            raise RuntimeError(
                "add() called after the episode ended (terminated or truncated); call "
                "start_episode(obs) with the next reset observation first"
            )
        act = torch.as_tensor(action, dtype=torch.float32, device=self.device)
        if tuple(act.shape) != (self.action_dim,):
            raise ValueError(f"action has shape {tuple(act.shape)}, expected ({self.action_dim},)")
        frame = self._as_obs(next_obs, "next_obs")
        self._reserve(self._num_transitions + 1, self._num_obs + 1, self._num_slots)

        index, slot = self._num_transitions, self._num_slots - 1
        self._actions[index] = act
        self._rewards[index] = float(reward)
        self._episode[index] = slot
        self._obs[self._num_obs] = frame
        self._num_transitions += 1
        self._num_obs += 1
        self._current_length += 1
        self._ep_end[slot] = self._num_transitions
        if terminated:
            self._ep_terminated[slot] = True
        if terminated or truncated:
            self._open = False

    def _as_obs(self, obs: Any, name: str) -> torch.Tensor:
        tensor = torch.as_tensor(obs, device=self.device)
        if tuple(tensor.shape) != self.obs_shape:
            hint = (
                f" (with frame_stack={self.frame_stack}, pass single frames, not stacks)"
                if self.frame_stack > 1
                else ""
            )
            raise ValueError(
                f"{name} has shape {tuple(tensor.shape)}, expected {self.obs_shape}{hint}"
            )
        if tensor.is_floating_point() and not self.obs_dtype.is_floating_point:
            raise TypeError(
                f"{name} has dtype {tensor.dtype} but the buffer stores {self.obs_dtype}; "
                "convert it first (e.g. pixels as uint8) or pass a floating obs_dtype"
            )
        return tensor.to(self.obs_dtype)

    def _reserve(self, transitions: int, observations: int, episodes: int) -> None:
        self._actions = _grow(self._actions, transitions)
        self._rewards = _grow(self._rewards, transitions)
        self._episode = _grow(self._episode, transitions)
        self._obs = _grow(self._obs, observations)
        if self._ep_start.shape[0] < episodes:
            self._ep_start = _grow(self._ep_start, episodes)
            self._ep_end = _grow(self._ep_end, episodes)
            rows = self._ep_terminated.shape[0]
            self._ep_terminated = _grow(self._ep_terminated, episodes)
            self._ep_terminated[rows:] = False

    # ------------------------------------------------------------------ sampling

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> Batch:
        """Samples sub-trajectories whose start is uniform over all stored transitions.

        Args:
            batch_size: Number ``B`` of sub-trajectories.
            generator: Source of randomness; the same generator state gives the same batch.
                Indices are drawn on the generator's device, then moved to the buffer's.

        Returns:
            The batch, on the buffer's device; see :class:`Batch`.

        Raises:
            RuntimeError: If the buffer holds no transition.
            ValueError: If ``batch_size`` is not positive.
        """
        if self._num_transitions == 0:
            raise RuntimeError(
                "cannot sample from an empty ReplayBuffer: add at least one transition first"
            )
        check_int("batch_size", batch_size, minimum=1)
        draw_device = generator.device if generator is not None else self.device
        start = torch.randint(
            self._num_transitions, (batch_size,), generator=generator, device=draw_device
        ).to(self.device)

        # Where each start's episode ends (exclusive) and where its observations begin.
        episode = self._episode[start]
        left = self._ep_end[episode] - start  # transitions left in the episode, >= 1
        obs_start = start + episode  # row of o_t in the observation array
        first_obs = self._ep_start[episode] + episode

        # Window o_t .. o_{t+H}, clamped to the episode's last observation / transition.
        steps = self._window_steps
        obs_rows = obs_start + torch.minimum(steps, left)  # (H + 1, B)
        rows = start + torch.minimum(steps[:-1], left - 1)  # (H, B)
        mask = (steps[:-1] < left).to(torch.float32)
        actions = self._actions[rows]
        rewards = self._rewards[rows]

        # n-step return over k = min(n, left) steps.
        k = torch.clamp(left, max=self.n_step)
        nsteps = self._nstep_steps
        if self.n_step <= self.horizon:
            nstep_rewards = rewards[: self.n_step]  # same rows as min(j, left - 1)
        else:
            nstep_rewards = self._rewards[start + torch.minimum(nsteps, left - 1)]
        weights = self._gamma_powers[: self.n_step, None] * (nsteps < k)
        nstep_reward = (weights * nstep_rewards).sum(0)
        terminal = self._ep_terminated[episode] & (k == left)
        nstep_discount = self._gamma_powers[k] * (~terminal)

        # One gather for the window and the bootstrap observation.
        all_rows = torch.cat([obs_rows, (obs_start + k).unsqueeze(0)])
        all_obs = self._gather_obs(all_rows, first_obs)
        return Batch(
            obs=all_obs[:-1],
            actions=actions,
            rewards=rewards,
            mask=mask,
            nstep_reward=nstep_reward,
            nstep_discount=nstep_discount,
            nstep_obs=all_obs[-1],
        )

    def _gather_obs(self, rows: torch.Tensor, first_obs: torch.Tensor) -> torch.Tensor:
        """Observations at ``rows`` (T, B), stacked with the previous frames of their episode."""
        if self.frame_stack == 1:
            return self._obs.index_select(0, rows.reshape(-1)).view(*rows.shape, *self.obs_shape)
        # Frames older than the episode's first are replaced by the first ("reset" padding).
        frames = torch.maximum(rows.unsqueeze(-1) - self._frame_lags, first_obs[:, None])
        stacked = self._obs.index_select(0, frames.reshape(-1))
        return stacked.view(*rows.shape, *self.stacked_obs_shape)

    # ------------------------------------------------------------------ persistence

    def state_dict(self) -> dict[str, torch.Tensor]:
        """Returns the buffer's contents and settings as a flat dict of contiguous tensors.

        The dict can be saved with ``safetensors.torch.save_file``. Its data tensors are views of
        the buffer's storage: save or clone them before adding more data.

        Returns:
            The state, restorable with :meth:`load_state_dict`.
        """
        n, o, e = self._num_transitions, self._num_obs, self._num_slots
        return {
            "obs": self._obs[:o],
            "actions": self._actions[:n],
            "rewards": self._rewards[:n],
            "episode_start": self._ep_start[:e],
            "episode_end": self._ep_end[:e],
            "episode_terminated": self._ep_terminated[:e],
            "episode_open": torch.tensor(self._open),
            "obs_shape": torch.tensor(self.obs_shape, dtype=torch.int64),
            "action_dim": torch.tensor(self.action_dim, dtype=torch.int64),
            "horizon": torch.tensor(self.horizon, dtype=torch.int64),
            "n_step": torch.tensor(self.n_step, dtype=torch.int64),
            "gamma": torch.tensor(self.gamma, dtype=torch.float64),
            "frame_stack": torch.tensor(self.frame_stack, dtype=torch.int64),
        }

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        """Replaces the buffer's contents with a :meth:`state_dict`.

        The buffer must have been constructed with the same settings (shapes, dtype, horizon,
        n_step, gamma, frame_stack); the capacity and device may differ.

        Args:
            state: A dict returned by :meth:`state_dict`, possibly through safetensors.

        Raises:
            ValueError: If keys are missing, the settings differ, or the contents are
                inconsistent.
        """
        missing = sorted(set(self.state_dict()) - set(state))
        if missing:
            raise ValueError(f"state is missing keys {missing}; expected a ReplayBuffer state")
        saved = {
            "obs_shape": tuple(int(d) for d in state["obs_shape"].tolist()),
            "action_dim": int(state["action_dim"]),
            "horizon": int(state["horizon"]),
            "n_step": int(state["n_step"]),
            "gamma": float(state["gamma"]),
            "frame_stack": int(state["frame_stack"]),
        }
        for name, value in saved.items():
            if getattr(self, name) != value:
                raise ValueError(
                    f"state was saved with {name}={value}, this buffer has "
                    f"{name}={getattr(self, name)}; construct the buffer with the same settings"
                )
        if state["obs"].dtype != self.obs_dtype:
            raise ValueError(
                f"state holds obs of dtype {state['obs'].dtype}, this buffer stores "
                f"{self.obs_dtype}"
            )
        start = state["episode_start"].to(self.device, torch.int64)
        end = state["episode_end"].to(self.device, torch.int64)
        lengths = end - start
        n, o, e = state["actions"].shape[0], state["obs"].shape[0], start.shape[0]
        contiguous = e == 0 or (
            int(start[0]) == 0
            and bool((start[1:] == end[:-1]).all())
            and bool((lengths >= 0).all())
            and int(end[-1]) == n
        )
        if not contiguous or o != n + e or state["rewards"].shape[0] != n:
            raise ValueError(
                f"inconsistent ReplayBuffer state: {n} transitions, {o} observations, "
                f"{e} episodes (expected observations = transitions + episodes)"
            )

        capacity = max(self._actions.shape[0], n)
        self._obs = torch.empty((0, *self.obs_shape), dtype=self.obs_dtype, device=self.device)
        self._actions = self._actions.new_empty((0, self.action_dim))
        self._rewards = self._rewards.new_empty((0,))
        self._episode = self._episode.new_empty((0,))
        self._ep_start = self._ep_start.new_empty((0,))
        self._ep_end = self._ep_end.new_empty((0,))
        self._ep_terminated = self._ep_terminated.new_empty((0,))
        self._reserve(capacity, capacity + 1 + e, max(e, 64))
        self._obs[:o] = state["obs"].to(self.device)
        self._actions[:n] = state["actions"].to(self.device, torch.float32)
        self._rewards[:n] = state["rewards"].to(self.device, torch.float32)
        self._episode[:n] = torch.repeat_interleave(
            torch.arange(e, device=self.device), lengths, output_size=n
        )
        self._ep_start[:e] = start
        self._ep_end[:e] = end
        self._ep_terminated[:e] = state["episode_terminated"].to(self.device, torch.bool)
        self._ep_terminated[e:] = False

        self._num_transitions, self._num_obs, self._num_slots = n, o, e
        self._current_length = int(lengths[-1]) if e > 0 else 0
        self._open = bool(state["episode_open"]) and e > 0
