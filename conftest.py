"""pytest collection for the whole checkout: the SB3 integration's module is skipped (its
doctests need stable-baselines3) where stable-baselines3 is absent."""

import importlib.util

collect_ignore = [] if importlib.util.find_spec("stable_baselines3") else ["latentwrap/sb3.py"]
