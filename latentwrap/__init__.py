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

__all__ = [
    "ActionRepeat",
    "Checkpoint",
    "CheckpointError",
    "LatentObservationVectorWrapper",
    "LatentObservationWrapper",
    "MPPIController",
    "ObservationSpec",
    "WorldModel",
    "consistency_loss",
    "load_checkpoint",
    "make_env",
    "make_env_from_checkpoint",
    "save_checkpoint",
]
