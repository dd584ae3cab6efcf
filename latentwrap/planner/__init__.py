"""The planner: MPPI over a checkpoint's latent model (TCRL-dynamics), with or without its actor.

An observation enters :class:`MPPIController` (:mod:`~latentwrap.planner.controller`), which
encodes it (:class:`latentwrap.encoder.LatentEncoder`), draws action sequences around its plan
(:mod:`~latentwrap.planner.sampling`), optionally adds the actor's proposals
(:mod:`~latentwrap.planner.guidance`), rolls them out through the model and scores them
(:mod:`~latentwrap.planner.rollout`), and refits the plan to the best; the sizes and their
checks are :mod:`~latentwrap.planner.settings`.

Example:
    >>> from latentwrap.planner import MPPIController, PRESETS
    >>> sorted(PRESETS)
    ['fast', 'paper', 'realtime']
"""

from latentwrap.planner.controller import MPPIController
from latentwrap.planner.guidance import PolicyGuidance
from latentwrap.planner.rollout import BufferedRollout, discounted_returns
from latentwrap.planner.sampling import ActionSampler, EliteMemory, coloured_noise
from latentwrap.planner.settings import DEFAULTS, PRESETS, UNGUIDED_PRESETS, preset_settings

__all__ = ["DEFAULTS", "PRESETS", "UNGUIDED_PRESETS", "ActionSampler", "BufferedRollout",
           "EliteMemory", "MPPIController", "PolicyGuidance", "coloured_noise",
           "discounted_returns", "preset_settings"]
