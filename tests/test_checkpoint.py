"""The checkpoint format: round trip, recorded config, and refusal of anything unreadable."""

from __future__ import annotations

import json
import os
import pathlib
import pickle
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from safetensors.torch import save_file

import latentwrap
from conftest import FakeEnv, dict_space, save_for_env
from latentwrap import Checkpoint, CheckpointError, ObservationSpec, WorldModel
from latentwrap.checkpoint.format import FORMAT_VERSION, load_checkpoint, save_checkpoint

CUSTOM_ORDER = (("velocity", (3,)), ("height", ()), ("orientations", (2, 2)))


@pytest.fixture
def saved(tmp_path: Path) -> tuple[Path, WorldModel]:
    """A full checkpoint (Dict obs in a custom order, bounded actions, extras) in tmp_path."""
    env = FakeEnv(dict_space(CUSTOM_ORDER),
                  spaces.Box(np.array([-2, 0], np.float32), np.array([2, 1], np.float32)))
    torch.manual_seed(0)
    model = WorldModel((8,), 2, latent_dim=5, hidden_dims=(16, 12))
    with torch.no_grad():  # a momentum encoder that differs from the online one
        for p in model.momentum_encoder.parameters():
            p.add_(torch.randn_like(p))
    file, _ = save_for_env(
        tmp_path / "run", env, model=model, env_id="dm_control/walker-walk-v0", action_repeat=2,
        env_kwargs={"environment_kwargs": {"flat_observation": False}}, env_steps=12345,
        eval_return=np.float32(812.5), training={"seed": 3, "mode": "policy"},
        tensors={"actor.weight": torch.arange(6.0).reshape(2, 3),
                 "critic.steps": torch.tensor([7], dtype=torch.int64)},
        extra={"note": "hello"},
    )
    return file, model


def test_round_trip_weights_and_config(saved: tuple[Path, WorldModel]) -> None:
    file, model = saved
    assert file.name == "latentwrap.safetensors" and file.parent.name == "run"
    ckpt = load_checkpoint(file.parent)  # the directory form
    assert isinstance(ckpt, Checkpoint) and ckpt.path == file
    assert not ckpt.model.training
    assert all(not p.requires_grad for p in ckpt.model.momentum_encoder.parameters())

    want, got = model.state_dict(), ckpt.model.state_dict()
    assert want.keys() == got.keys()
    assert any(k.startswith("momentum_encoder.") for k in got)
    for key in want:
        assert torch.equal(want[key], got[key]), key

    cfg = ckpt.config
    assert cfg["format"] == "latentwrap"
    assert cfg["format_version"] == FORMAT_VERSION
    assert cfg["library_version"] == latentwrap.__version__
    assert cfg["model"] == {"obs_shape": [8], "action_dim": 2, "latent_dim": 5,
                            "hidden_dims": [16, 12], "inverse_dynamics": False}
    assert cfg["observation"]["shape"] == [8]
    assert cfg["observation"]["dtype"] == "float64"
    assert cfg["observation"]["keys"] == ["velocity", "height", "orientations"]  # not sorted
    assert cfg["observation"]["key_shapes"] == {"velocity": [3], "height": [],
                                                "orientations": [2, 2]}
    assert cfg["action_space"] == {"shape": [2], "low": [-2.0, 0.0], "high": [2.0, 1.0]}
    assert cfg["env"] == {"id": "dm_control/walker-walk-v0", "action_repeat": 2,
                          "kwargs": {"environment_kwargs": {"flat_observation": False}}}
    assert cfg["pixels"] == {}
    assert cfg["training"] == {"env_steps": 12345, "eval_return": 812.5, "seed": 3,
                               "mode": "policy"}
    assert cfg["extra"] == {"note": "hello"}

    assert ckpt.observation_spec == ObservationSpec(
        (8,), "float64", ("velocity", "height", "orientations"),
        {"velocity": (3,), "height": (), "orientations": (2, 2)},
    )
    np.testing.assert_array_equal(ckpt.action_low, [-2.0, 0.0])
    np.testing.assert_array_equal(ckpt.action_high, [2.0, 1.0])
    assert ckpt.action_low.dtype == np.float32
    assert ckpt.action_repeat == 2

    assert set(ckpt.tensors) == {"actor.weight", "critic.steps"}
    assert torch.equal(ckpt.tensors["actor.weight"], torch.arange(6.0).reshape(2, 3))
    assert ckpt.tensors["critic.steps"].dtype == torch.int64
    assert ckpt.tensors["critic.steps"].tolist() == [7]


def test_file_form_box_env_and_defaults(tmp_path: Path) -> None:
    env = gym.make("Pendulum-v1")
    model = WorldModel((3,), 1, latent_dim=4, hidden_dims=(8,), inverse_dynamics=True)
    file = save_checkpoint(tmp_path / "sub" / "pendulum.safetensors", model,
                           observation_space=env.observation_space, action_space=env.action_space)
    assert file == tmp_path / "sub" / "pendulum.safetensors"
    ckpt = load_checkpoint(str(file))
    cfg = ckpt.config
    assert cfg["observation"] == {"type": "Box", "shape": [3], "dtype": "float32", "keys": None,
                                  "key_shapes": {}}
    assert cfg["env"] == {"id": None, "action_repeat": 1, "kwargs": {}}
    assert cfg["pixels"] == {}
    assert cfg["training"] == {"env_steps": 0, "eval_return": None}
    assert ckpt.tensors == {}
    assert ckpt.model.inverse_dynamics is not None
    for key, value in model.state_dict().items():
        assert torch.equal(ckpt.model.state_dict()[key], value)


def test_save_is_atomic_and_readable_by_others(saved: tuple[Path, WorldModel]) -> None:
    file, model = saved
    assert sorted(p.name for p in file.parent.iterdir()) == ["latentwrap.safetensors"]
    umask = os.umask(0)
    os.umask(umask)
    assert file.stat().st_mode & 0o777 == 0o666 & ~umask
    # Overwriting replaces the file whole and leaves no temporary file behind.
    env = FakeEnv(dict_space(CUSTOM_ORDER))
    save_checkpoint(file.parent, model, observation_space=env.observation_space,
                    action_space=env.action_space, env_steps=1)
    assert sorted(p.name for p in file.parent.iterdir()) == ["latentwrap.safetensors"]
    assert load_checkpoint(file).config["training"]["env_steps"] == 1


def test_save_rejects_bad_arguments(tmp_path: Path) -> None:
    model = WorldModel((3,), 1, latent_dim=4, hidden_dims=(8,))
    box = spaces.Box(-1, 1, (3,))
    with pytest.raises(TypeError, match=r"save_checkpoint needs a continuous Box action space, "
                                        r"got Discrete\(3\)"):
        save_checkpoint(tmp_path, model, observation_space=box, action_space=spaces.Discrete(3))
    with pytest.raises(ValueError, match="extra tensor names must not start with 'model.'"):
        save_checkpoint(tmp_path, model, observation_space=box, action_space=spaces.Box(-1, 1),
                        tensors={"model.encoder.0.weight": torch.zeros(1)})
    assert not (tmp_path / "latentwrap.safetensors").exists()


@pytest.mark.parametrize(("kwargs", "named"), [
    ({"action_repeat": 0}, "env.action_repeat must be an int from 1"),
    ({"env_steps": -5}, "training.env_steps must be an int from 0"),
    ({"tensors": {"actor.trunk.0.weight": torch.zeros(3, 3)}}, "actor tensors .* do not match"),
])
def test_save_refuses_a_checkpoint_that_would_not_load(tmp_path: Path, kwargs: dict,
                                                       named: str) -> None:
    # the loader's checks run before the write: the error names the field, nothing is written
    model = WorldModel((3,), 1, latent_dim=4, hidden_dims=(8,))
    box = spaces.Box(-1, 1, (3,))
    with pytest.raises(ValueError, match=f"save_checkpoint wrote nothing: .*{named}") as caught:
        save_checkpoint(tmp_path / "ckpt", model, observation_space=box,
                        action_space=spaces.Box(-1, 1), **kwargs)
    assert "undamaged copy" not in str(caught.value)  # load-time advice left out
    assert not (tmp_path / "ckpt").exists()


# ---------------------------------------------------------------------------------------------
# Refusing bad input


def test_missing_path_names_it(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere"
    with pytest.raises(FileNotFoundError, match=f"no checkpoint at {missing}"):
        load_checkpoint(missing)
    with pytest.raises(FileNotFoundError, match=f"no checkpoint at {missing}.safetensors"):
        load_checkpoint(f"{missing}.safetensors")
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(FileNotFoundError, match=r"empty_dir \(looked for .*empty_dir/"
                                                r"latentwrap\.safetensors\)"):
        load_checkpoint(tmp_path / "empty_dir")


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda data: b"", "the file is empty"),
        (lambda data: data[: len(data) // 2], r"it is not a valid safetensors file \(truncated"),
        (lambda data: data[:-1], r"it is not a valid safetensors file \(truncated"),
        (lambda data: data[:12], r"it is not a valid safetensors file \(truncated"),
        (lambda data: np.random.default_rng(0).bytes(4096), "it is not a valid safetensors file"),
    ],
    ids=["empty", "half", "one-byte-short", "header-cut", "random-bytes"],
)
def test_unreadable_files_are_refused(saved: tuple[Path, WorldModel], tmp_path: Path,
                                      make, match: str) -> None:
    file, _ = saved
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(make(file.read_bytes()))
    with pytest.raises(CheckpointError, match=f"cannot read checkpoint {bad}: {match}"):
        load_checkpoint(bad)
    assert issubclass(CheckpointError, ValueError)


def write_crafted(path: Path, config: object, tensors: dict | None = None) -> Path:
    """A safetensors file with a hand-made 'latentwrap' header entry."""
    text = config if isinstance(config, str) else json.dumps(config)
    save_file(tensors if tensors is not None else {"x": torch.zeros(1)}, str(path),
              metadata={"latentwrap": text})
    return path


def real_parts(file: Path) -> tuple[dict, dict]:
    """The config (without its digest, which a hand-made file would not match) and model
    tensors of a saved checkpoint."""
    ckpt = load_checkpoint(file)
    tensors = {f"model.{k}": v.contiguous() for k, v in ckpt.model.state_dict().items()}
    config = json.loads(json.dumps(ckpt.config))
    del config["sha256"]
    return config, tensors


def test_crafted_file_with_a_complete_config_loads(saved, tmp_path: Path) -> None:
    config, tensors = real_parts(saved[0])
    ckpt = load_checkpoint(write_crafted(tmp_path / "ok.safetensors", config, tensors))
    assert ckpt.model.latent_dim == 5  # so the refusals below are about what they change


@pytest.mark.parametrize("field", ["format_version", "model", "observation", "action_space",
                                   "env", "pixels", "training"])
def test_config_missing_a_field_is_refused(saved, tmp_path: Path, field: str) -> None:
    config, tensors = real_parts(saved[0])
    del config[field]
    bad = write_crafted(tmp_path / "bad.safetensors", config, tensors)
    with pytest.raises(CheckpointError, match=rf"config in {bad} is missing field\(s\) "
                                              rf"\['{field}'\]"):
        load_checkpoint(bad)


def test_newer_format_version_is_refused(saved, tmp_path: Path) -> None:
    config, tensors = real_parts(saved[0])
    config["format_version"] = FORMAT_VERSION + 1
    bad = write_crafted(tmp_path / "new.safetensors", config, tensors)
    with pytest.raises(CheckpointError, match=rf"format version {FORMAT_VERSION + 1}, newer than "
                                              r"this latentwrap .*upgrade latentwrap"):
        load_checkpoint(bad)


@pytest.mark.parametrize("version", ["1", 0, True, None, 1.0])
def test_malformed_format_version_is_refused(saved, tmp_path: Path, version) -> None:
    config, tensors = real_parts(saved[0])
    config["format_version"] = version
    bad = write_crafted(tmp_path / "v.safetensors", config, tensors)
    with pytest.raises(CheckpointError, match=r"format version .*; expected an integer from 1"):
        load_checkpoint(bad)


def test_header_problems_are_refused(tmp_path: Path) -> None:
    plain = tmp_path / "plain.safetensors"
    save_file({"x": torch.zeros(2)}, str(plain))
    with pytest.raises(CheckpointError, match="not a latentwrap checkpoint"):
        load_checkpoint(plain)
    with pytest.raises(CheckpointError, match="is not valid JSON"):
        load_checkpoint(write_crafted(tmp_path / "json.safetensors", "{not json"))
    with pytest.raises(CheckpointError, match="is not a JSON object"):
        load_checkpoint(write_crafted(tmp_path / "list.safetensors", [1, 2]))
    with pytest.raises(CheckpointError, match="is not valid JSON: maximum recursion depth"):
        load_checkpoint(write_crafted(tmp_path / "deep.safetensors", "[" * 10**5 + "]" * 10**5))


def test_config_that_does_not_match_the_tensors_is_refused(saved, tmp_path: Path) -> None:
    config, tensors = real_parts(saved[0])
    config["model"]["latent_dim"] = 6
    bad = write_crafted(tmp_path / "size.safetensors", config, tensors)
    with pytest.raises(CheckpointError, match=rf"model in {bad} does not match its config: "
                                              r"tensor 'model\.\w+\.\d\.\w+' has shape \[5(, 12)?\]"
                                              r", the config needs \[6"):
        load_checkpoint(bad)
    config, tensors = real_parts(saved[0])
    del tensors["model.dynamics.0.weight"]
    bad = write_crafted(tmp_path / "missing.safetensors", config, tensors)
    with pytest.raises(CheckpointError, match=r"does not match its config: tensor\(s\) missing "
                                              r"from the file: \['model\.dynamics\.0\.weight'\]"):
        load_checkpoint(bad)
    config, tensors = real_parts(saved[0])
    tensors["model.spare"] = torch.zeros(2)
    with pytest.raises(CheckpointError, match=r"unexpected tensor\(s\) \['model\.spare'\]"):
        load_checkpoint(write_crafted(tmp_path / "spare.safetensors", config, tensors))
    config, tensors = real_parts(saved[0])
    config["model"]["bogus"] = 1
    with pytest.raises(CheckpointError, match=r"model has unknown field\(s\) \['bogus'\]"):
        load_checkpoint(write_crafted(tmp_path / "kw.safetensors", config, tensors))
    config, tensors = real_parts(saved[0])
    config["observation"]["shape"] = [9]
    with pytest.raises(CheckpointError, match=r"observation\.shape \(9,\) differs from "
                                              r"model\.obs_shape \(8,\)"):
        load_checkpoint(write_crafted(tmp_path / "obs.safetensors", config, tensors))
    config, tensors = real_parts(saved[0])
    config["observation"] = "Box"
    with pytest.raises(CheckpointError, match="observation must be an object, got str \"Box\""):
        load_checkpoint(write_crafted(tmp_path / "obs2.safetensors", config, tensors))


# ---------------------------------------------------------------------------------------------
# Pickles are refused unread


class _Payload:
    """Unpickling this writes a marker file: proof that code ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.write_text, (self.marker, "code ran"))


@pytest.fixture
def no_unpickling(monkeypatch: pytest.MonkeyPatch) -> None:
    """Makes every unpickling entry point fail loudly while the test runs."""

    def refuse(*args, **kwargs):
        raise AssertionError("load_checkpoint tried to unpickle")

    monkeypatch.setattr(pickle, "load", refuse)
    monkeypatch.setattr(pickle, "loads", refuse)
    monkeypatch.setattr(pickle, "Unpickler", refuse)
    monkeypatch.setattr(torch, "load", refuse)


def test_the_pickle_payload_is_live(tmp_path: Path) -> None:
    # Unpickling it really does run code, so the refusal test below means something.
    marker = tmp_path / "control-marker"
    pickle.loads(pickle.dumps(_Payload(marker)))
    assert marker.read_text() == "code ran"


def test_torch_save_pt_file_is_refused(tmp_path: Path, no_unpickling) -> None:
    marker = tmp_path / "marker-pt"
    pt = tmp_path / "model.pt"
    torch.save({"encoder.weight": torch.zeros(2, 2), "payload": _Payload(marker)}, pt)
    with pytest.raises(CheckpointError, match=r"model\.pt: it looks like a torch\.save/\.pt zip "
                                              r"archive \(pickle\), which is refused unread"):
        load_checkpoint(pt)
    assert not marker.exists()


@pytest.mark.parametrize("name", ["evil.pkl", "evil.safetensors"])
def test_raw_pickle_is_refused_and_nothing_runs(tmp_path: Path, no_unpickling,
                                                name: str) -> None:
    marker = tmp_path / "marker"
    evil = tmp_path / name
    evil.write_bytes(pickle.dumps(_Payload(marker), protocol=4))
    with pytest.raises(CheckpointError, match="it looks like a pickle, which is refused unread"):
        load_checkpoint(evil)
    assert not marker.exists()


def test_loading_a_good_checkpoint_never_unpickles(saved, no_unpickling) -> None:
    assert load_checkpoint(saved[0]).model.latent_dim == 5


# bf16 storage.


def _bf16_round_trip(tmp_path: Path, hidden: tuple[int, ...] = (16, 12)):
    env = FakeEnv(spaces.Box(-1, 1, (8,), np.float32), spaces.Box(-1, 1, (2,), np.float32))
    torch.manual_seed(0)
    model = WorldModel((8,), 2, latent_dim=5, hidden_dims=hidden)
    extra = {"actor.weight": torch.randn(3, 4), "critic.steps": torch.tensor([7])}
    full, _ = save_for_env(tmp_path / "f32", env, model=model, tensors=extra)
    half, _ = save_for_env(tmp_path / "bf16", env, model=model, tensors=extra,
                           storage_dtype="bfloat16")
    return model, extra, full, half


def test_bf16_storage_loads_float32_with_exactly_the_bf16_values(tmp_path: Path) -> None:
    model, extra, full, half = _bf16_round_trip(tmp_path)
    loaded = load_checkpoint(half)
    assert loaded.config["storage_dtype"] == "bfloat16"
    assert load_checkpoint(full).config["storage_dtype"] == "float32"
    state = loaded.model.state_dict()
    for name, value in model.state_dict().items():
        got = state[name]
        assert got.dtype == value.dtype
        expected = value.to(torch.bfloat16).float() if value.is_floating_point() else value
        # bit for bit, not merely close
        assert torch.equal(got.view(torch.int32) if got.dtype == torch.float32 else got,
                           expected.view(torch.int32) if expected.dtype == torch.float32
                           else expected), name
    assert loaded.tensors["actor.weight"].dtype == torch.float32
    assert torch.equal(loaded.tensors["actor.weight"].view(torch.int32),
                       extra["actor.weight"].to(torch.bfloat16).float().view(torch.int32))
    assert not torch.equal(loaded.tensors["actor.weight"], extra["actor.weight"])  # it did round
    assert loaded.tensors["critic.steps"].dtype == torch.int64
    assert torch.equal(loaded.tensors["critic.steps"], extra["critic.steps"])


def test_bf16_storage_halves_the_file(tmp_path: Path) -> None:
    _, _, full, half = _bf16_round_trip(tmp_path, hidden=(256, 256))
    ratio = half.stat().st_size / full.stat().st_size
    assert 0.45 < ratio < 0.6, ratio


def test_bf16_storage_never_unpickles(tmp_path: Path, no_unpickling) -> None:
    _, _, _, half = _bf16_round_trip(tmp_path)
    assert load_checkpoint(half).model.latent_dim == 5


def test_storage_dtype_is_checked(tmp_path: Path) -> None:
    env = FakeEnv(spaces.Box(-1, 1, (8,), np.float32), spaces.Box(-1, 1, (2,), np.float32))
    with pytest.raises(ValueError, match=r"storage_dtype must be one of \['float32', 'bfloat16'\]"
                                         r", got 'float16'"):
        save_for_env(tmp_path / "a", env, storage_dtype="float16")
    with pytest.raises(TypeError, match="storage_dtype must be a str, got dtype"):
        save_for_env(tmp_path / "b", env, storage_dtype=torch.bfloat16)


def test_unknown_storage_dtype_in_a_file_is_refused(saved, tmp_path: Path) -> None:
    file, _ = saved
    ckpt = load_checkpoint(file)
    crafted = tmp_path / "crafted.safetensors"
    config = {**ckpt.config, "storage_dtype": "float8"}
    tensors = {f"model.{k}": v for k, v in ckpt.model.state_dict().items()}
    save_file(tensors, str(crafted), metadata={"latentwrap": json.dumps(config)})
    with pytest.raises(CheckpointError, match=r"stores its tensors as 'float8'"):
        load_checkpoint(crafted)


def test_a_loaded_checkpoint_saved_again_in_bf16_keeps_its_config_and_extra_tensors(tmp_path):
    env = gym.make("Pendulum-v1")
    model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(16,))
    save_checkpoint(tmp_path / "a", model, observation_space=env.observation_space,
                    action_space=env.action_space, env_id="Pendulum-v1", env_steps=123,
                    tensors={"actor.w": torch.randn(4, 3)})
    original = load_checkpoint(tmp_path / "a")
    original.save(tmp_path / "b", storage_dtype="bfloat16")
    again = load_checkpoint(tmp_path / "b")
    assert again.config["storage_dtype"] == "bfloat16"
    assert again.config["training"]["env_steps"] == 123
    assert again.config["env"]["id"] == "Pendulum-v1"
    assert torch.equal(again.tensors["actor.w"],
                       original.tensors["actor.w"].to(torch.bfloat16).float())
    for name, value in original.model.state_dict().items():
        if value.is_floating_point():
            assert torch.equal(again.model.state_dict()[name], value.to(torch.bfloat16).float())
    assert original.config.get("storage_dtype") == "float32"  # the loaded one is not changed


def test_a_device_this_machine_lacks_is_refused_before_reading(saved) -> None:
    file, _ = saved
    with pytest.raises(ValueError, match=r"device 'tpu' is not a torch device; this machine has"):
        load_checkpoint(file, map_location="tpu")
    with pytest.raises(TypeError, match="device must be a string"):
        load_checkpoint(file, map_location=0.5)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="cuda"):
            load_checkpoint(file, map_location="cuda")
    assert load_checkpoint(file, map_location="auto").model.latent_dim == 5
