"""latentwrap: learned TCRL latent states for any Gymnasium agent.

Example:
    >>> import latentwrap
    >>> isinstance(latentwrap.__version__, str)
    True
"""

from latentwrap.checkpoint import Checkpoint, CheckpointError, load_checkpoint, save_checkpoint
from latentwrap.envs import ActionRepeat, ObservationSpec, make_env, make_env_from_checkpoint
from latentwrap.model import WorldModel, consistency_loss
from latentwrap.mppi import MPPIController
from latentwrap.wrappers import LatentObservationVectorWrapper, LatentObservationWrapper

__version__ = "0.1.0"

_SB3_NAMES = ("LatentFeaturesExtractor", "LatentVecEnvWrapper", "ScalarEntriesAsVectors",
              "latent_policy_kwargs")


def __getattr__(name: str):
    # the SB3 integration is the `sb3` extra: import it only when one of its names is asked for
    if name in _SB3_NAMES:
        from latentwrap import sb3

        return getattr(sb3, name)
    raise AttributeError(f"module 'latentwrap' has no attribute {name!r}")

__all__ = [
    "ActionRepeat",
    "Checkpoint",
    "CheckpointError",
    "LatentObservationVectorWrapper",
    "LatentFeaturesExtractor",
    "LatentObservationWrapper",
    "LatentVecEnvWrapper",
    "MPPIController",
    "ObservationSpec",
    "ScalarEntriesAsVectors",
    "WorldModel",
    "consistency_loss",
    "latent_policy_kwargs",
    "load_checkpoint",
    "make_env",
    "make_env_from_checkpoint",
    "save_checkpoint",
]
