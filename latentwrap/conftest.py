"""pytest doctest collection: skip the SB3 integration where stable-baselines3 is absent (a
conftest inside the package, so it is imported as latentwrap.conftest and clashes with no
other conftest)."""

import importlib.util

collect_ignore = [] if importlib.util.find_spec("stable_baselines3") else ["sb3.py"]
