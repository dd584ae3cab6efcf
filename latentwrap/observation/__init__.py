"""Observations as the model sees them: the layout a checkpoint records, and the checks.

:class:`ObservationSpec` (:mod:`~latentwrap.observation.spec`) says what shape, dtype and Dict
keys the model was trained on and flattens a raw observation to its input;
:mod:`~latentwrap.observation.checks` holds the parts of :func:`check_observation`, which names
the entry, the shape and the fix when an observation does not fit.

Example:
    >>> import numpy as np
    >>> from latentwrap.observation import ObservationSpec
    >>> spec = ObservationSpec((3,), "float32")
    >>> spec.flatten(np.zeros(3)).shape
    (3,)
"""

from latentwrap.observation.spec import (
    ObservationSpec,
    ScalarEntriesAsVectors,
    check_observation,
    check_observation_layout,
)

__all__ = ["ObservationSpec", "ScalarEntriesAsVectors", "check_observation",
           "check_observation_layout"]
