"""The replay data of the pipeline: what is stored, what is sampled, how pixels are augmented.

:mod:`pretrain.data.buffer` keeps the episodes and samples H-step windows from them
(:class:`ReplayBuffer`), :mod:`pretrain.data.batch` is one such sample and its move to a device
(:class:`Batch`), and :mod:`pretrain.data.augment` shifts a window's images (:func:`random_shift`).

Example:
    >>> import torch
    >>> from pretrain.data import ReplayBuffer
    >>> buffer = ReplayBuffer((3,), action_dim=1, horizon=2, n_step=1, capacity=8)
    >>> buffer.start_episode(torch.zeros(3))
    >>> buffer.add(torch.zeros(1), 1.0, torch.ones(3), terminated=True, truncated=False)
    >>> buffer.sample(4, generator=torch.Generator().manual_seed(0)).mask.shape
    torch.Size([2, 4])
"""

from pretrain.data.augment import random_shift
from pretrain.data.batch import Batch
from pretrain.data.buffer import ReplayBuffer

__all__ = ["Batch", "ReplayBuffer", "random_shift"]
