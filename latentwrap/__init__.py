"""latentwrap: learned TCRL latent states for any Gymnasium agent.

The package, bottom up (``docs/architecture.md`` has the whole map and the data flow):
:mod:`~latentwrap.errors`, :mod:`~latentwrap.validation` and :mod:`~latentwrap.device`;
:mod:`~latentwrap.layers` and :mod:`~latentwrap.model`, the world model; the observation layout
and its checks (:mod:`latentwrap.observation`); the checkpoint format, its schema and the zoo
(:mod:`latentwrap.checkpoint`); :mod:`~latentwrap.encoder` and :mod:`~latentwrap.policy`; envs
built as a checkpoint was trained on them (:mod:`latentwrap.envs`); the MPPI planner
(:mod:`latentwrap.planner`) and the observation wrappers (:mod:`~latentwrap.wrappers`); the
SB3 glue (:mod:`~latentwrap.sb3`).

The SB3 integration (:mod:`latentwrap.sb3`, the ``sb3`` extra) is imported only when one of its
names is first asked for, so ``import latentwrap`` and ``from latentwrap import *`` work without
stable-baselines3; ``__all__`` lists only what needs no extra.

Example:
    >>> import latentwrap
    >>> isinstance(latentwrap.__version__, str)
    True
"""

from typing import Any

from latentwrap import _moved
from latentwrap._version import __version__ as __version__
from latentwrap.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from latentwrap.envs import CountedRepeatAction, make_env, make_env_from_checkpoint
from latentwrap.errors import CheckpointError, UnknownLatentError
from latentwrap.model import WorldModel, consistency_loss
from latentwrap.observation import ObservationSpec, ScalarEntriesAsVectors
from latentwrap.planner import MPPIController
from latentwrap.wrappers import LatentObservationVectorWrapper, LatentObservationWrapper

_SB3_NAMES = ("LatentFeaturesExtractor", "LatentVecEnvWrapper", "latent_policy_kwargs")


def __getattr__(name: str) -> Any:
    # the SB3 integration is the `sb3` extra: import it only when one of its names is asked for
    if name in _SB3_NAMES:
        try:
            from latentwrap import sb3
        except ModuleNotFoundError as exc:
            if (exc.name or "").split(".")[0] != "stable_baselines3":
                raise
            raise ModuleNotFoundError(
                f"latentwrap.{name} needs stable-baselines3; install it with "
                "pip install 'latentwrap[sb3]'", name=exc.name,
            ) from exc
        return getattr(sb3, name)
    return _moved.moved_name(__name__, name)


def __dir__() -> list[str]:
    return sorted({*globals(), *_SB3_NAMES})


__all__ = [
    "Checkpoint",
    "CheckpointError",
    "CountedRepeatAction",
    "UnknownLatentError",
    "LatentObservationVectorWrapper",
    "LatentObservationWrapper",
    "MPPIController",
    "ObservationSpec",
    "ScalarEntriesAsVectors",
    "WorldModel",
    "consistency_loss",
    "load_checkpoint",
    "make_env",
    "make_env_from_checkpoint",
    "save_checkpoint",
]
