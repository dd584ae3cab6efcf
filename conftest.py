"""Doctest collection: skip the SB3 integration's module where stable-baselines3 is absent."""

import importlib.util

collect_ignore = [] if importlib.util.find_spec("stable_baselines3") else ["latentwrap/sb3.py"]
