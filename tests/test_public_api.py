"""The public API does not move silently: every name importable before the subpackages came
still is at its old path, or raises an error that says where it went."""

from __future__ import annotations

import importlib
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

import latentwrap
from latentwrap import _moved
from latentwrap.errors import MovedNameError

#: what ``latentwrap`` exports; a name dropped from here or from the package fails a test
PUBLIC = sorted([
    "Checkpoint", "CheckpointError", "CountedRepeatAction", "LatentObservationVectorWrapper",
    "LatentObservationWrapper", "MPPIController", "ObservationSpec", "ScalarEntriesAsVectors",
    "UnknownLatentError", "WorldModel", "consistency_loss", "load_checkpoint", "make_env",
    "make_env_from_checkpoint", "save_checkpoint",
])
SB3 = ["LatentFeaturesExtractor", "LatentVecEnvWrapper", "latent_policy_kwargs"]

#: every module of latentwrap 0.x before its subpackages, with the names it exported
OLD_MODULES = {
    "latentwrap": [*PUBLIC, "ActionRepeat"],
    "latentwrap.actions": ["ActionRepeat", "recorded_action_bounds", "require_box_actions"],
    "latentwrap.checkpoint": ["Checkpoint", "CheckpointError", "FORMAT_VERSION",
                              "checkpoint_config", "load_checkpoint", "save_checkpoint"],
    "latentwrap.checkpoint_schema": ["FORMAT_VERSION", "STORAGE_DTYPES", "check_digest",
                                     "check_header", "check_values", "digest", "policy_shapes",
                                     "validate_config"],
    "latentwrap.device": ["available_devices", "resolve_device"],
    "latentwrap.encoder": ["LatentEncoder"],
    "latentwrap.envs": ["make_env", "make_env_from_checkpoint"],
    "latentwrap.errors": ["CheckpointError", "NonFiniteLossError", "ResumeStateError",
                          "SharedStorageError", "UnknownLatentError"],
    "latentwrap.extras": ["DMC_HINT", "DMC_INSTALL", "DMC_OVERRIDES", "DMC_PREFIX",
                          "DMC_REQUIREMENTS", "dmc_install_command", "missing_dmc",
                          "require_dmc"],
    "latentwrap.guidance": ["ActorFn", "CriticFn", "PolicyGuidance"],
    "latentwrap.model": ["PixelEncoder", "WorldModel", "consistency_loss", "mlp",
                         "orthogonal_init_", "shared_input_mlps"],
    "latentwrap.mppi": ["MPPIController"],
    "latentwrap.observation": ["ObservationSpec", "ScalarEntriesAsVectors", "check_observation",
                               "check_observation_layout"],
    "latentwrap.observation_checks": ["batch_of", "check_kind", "entries", "entry_array", "fits"],
    "latentwrap.pixels": ["FrameStack", "PixelObservation", "make_pixel_env", "resize_frame"],
    "latentwrap.planner_settings": ["DEFAULTS", "MAX_MODEL_STEPS", "PRESETS", "UNGUIDED_PRESETS",
                                    "check_compute", "check_memory", "check_settings",
                                    "memory_estimate", "memory_limit", "preset_settings"],
    "latentwrap.policy": ["Actor", "Critic", "load_policy"],
    "latentwrap.rendering": ["GL_BACKENDS", "NO_RENDERER", "gl_backend",
                             "preload_torch_compiler", "prepare_rendering",
                             "register_dm_control", "select_gl_backend"],
    "latentwrap.rollout": ["BufferedRollout", "discounted_returns", "elu_"],
    "latentwrap.sampling": ["ActionSampler", "EliteMemory", "coloured_noise", "refit"],
    "latentwrap.validation": ["FLOAT32_MAX", "check_bool", "check_float", "check_int"],
    "latentwrap.wrappers": ["LatentObservationVectorWrapper", "LatentObservationWrapper"],
    "latentwrap.zoo": ["KINDS", "UnknownLatentError", "ZOO_DIR", "entry", "kind", "names", "path",
                       "resolve_name", "table"],
}
OLD_NAMES = [(module, name) for module, names in OLD_MODULES.items() for name in names]


def test_the_package_exports_its_public_names() -> None:
    assert sorted(latentwrap.__all__) == PUBLIC
    for name in PUBLIC:
        assert getattr(latentwrap, name).__module__.startswith("latentwrap")


def test_the_sb3_names_are_served_by_the_package() -> None:
    pytest.importorskip("stable_baselines3")
    for name in SB3:
        assert getattr(latentwrap, name) is getattr(importlib.import_module("latentwrap.sb3"), name)


def _old(module: str, name: str) -> object:
    """``from module import name``, as user code written for the old layout does it."""
    return getattr(importlib.import_module(module), name)


@pytest.mark.parametrize(("module", "name"), OLD_NAMES, ids=[f"{m}.{n}" for m, n in OLD_NAMES])
def test_every_old_import_works_or_says_where_it_went(module: str, name: str) -> None:
    renamed = _moved.RENAMED.get((module, name))
    if renamed is None:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # an unrenamed name does not warn
            assert _old(module, name) is not None
        return
    new, kept = renamed
    target_module, _, target = new.rpartition(".")
    current = getattr(importlib.import_module(target_module), target)
    if kept:
        with pytest.warns(DeprecationWarning, match=rf"{module}\.{name} is now {new}"):
            assert _old(module, name) is current
    else:
        with pytest.raises(MovedNameError, match=rf"{module}\.{name} is now {new}"):
            _old(module, name)


def test_an_old_module_path_reads_and_patches_the_module_at_its_new_home() -> None:
    old = importlib.import_module("latentwrap.zoo")
    new = importlib.import_module("latentwrap.checkpoint.zoo")
    assert old.names is new.names
    before = new.ZOO_DIR
    old.ZOO_DIR = "elsewhere"  # a monkeypatch through the old path reaches the code
    try:
        assert new.ZOO_DIR == "elsewhere"
    finally:
        old.ZOO_DIR = before
    assert new.ZOO_DIR is before


def test_a_name_that_never_existed_is_an_attribute_error() -> None:
    with pytest.raises(AttributeError, match="has no attribute 'nope'"):
        _old("latentwrap.mppi", "nope")
    with pytest.raises(AttributeError, match="has no attribute 'nope'"):
        _old("latentwrap", "nope")


def test_from_import_of_a_moved_name_shows_where_it_went() -> None:
    # `from m import n` hides an AttributeError's message behind its own; a moved name's does not
    done = subprocess.run(
        [sys.executable, "-c", "from latentwrap.actions import require_box_actions"],
        capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode != 0
    assert "is now latentwrap.validation.check_box_actions" in done.stderr


def test_the_moved_modules_exist_and_are_not_files_at_the_old_place() -> None:
    root = Path(latentwrap.__file__).parent
    for old, new in _moved.MOVED_MODULES.items():
        assert importlib.import_module(new).__name__ == new
        assert not (root / f"{old.split('.')[-1]}.py").exists(), old
