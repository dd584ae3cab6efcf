"""The checkpoint layer: the file format, what a file must hold, and the zoo of shipped latents.

:mod:`~latentwrap.checkpoint.format` reads and writes a checkpoint (one safetensors file, its
JSON config in the header); :mod:`~latentwrap.checkpoint.schema` checks a file before anything
is built from it; :mod:`~latentwrap.checkpoint.zoo` resolves a zoo name such as
``"cartpole-swingup"`` to a file in ``latentwrap/checkpoint/latents/``. Every function that takes
a checkpoint takes a path, a zoo name or a loaded :class:`Checkpoint`.

Example:
    >>> from latentwrap.checkpoint import load_checkpoint, zoo
    >>> ckpt = load_checkpoint("cartpole-swingup")
    >>> ckpt.config["env"]["id"], zoo.kind("cartpole-swingup")
    ('dm_control/cartpole-swingup-v0', 'ddpg')
"""

from latentwrap.checkpoint import zoo
from latentwrap.checkpoint.format import (
    FILENAME,
    FORMAT_VERSION,
    Checkpoint,
    CheckpointError,
    checkpoint_config,
    load_checkpoint,
    save_checkpoint,
)

__all__ = ["FILENAME", "FORMAT_VERSION", "Checkpoint", "CheckpointError", "checkpoint_config",
           "load_checkpoint", "save_checkpoint", "zoo"]
