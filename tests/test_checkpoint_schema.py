"""The checkpoint validator, case by case: each config field, the tensors' shapes, dtypes and
values, the digest, and loading without side effects on torch's global state."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import pytest
import torch
from checkpoint_files import (
    REAL,
    config_of,
    edit_config,
    join,
    latents,
    split,
    tiny_ddpg,
    with_config,
)

from latentwrap import CheckpointError
from latentwrap.checkpoint.format import load_checkpoint
from latentwrap.checkpoint.schema import MAX_SIZE, policy_shapes
from latentwrap.policy import Actor, Critic, load_policy


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return tiny_ddpg(tmp_path_factory.mktemp("tiny") / "ckpt").read_bytes()


@pytest.fixture(scope="module")
def tiny_bf16(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    return tiny_ddpg(tmp_path_factory.mktemp("bf16") / "ckpt", storage_dtype="bfloat16"
                     ).read_bytes()


def load_bytes(tmp_path: Path, data: bytes, name: str = "bad.safetensors") -> Any:
    file = tmp_path / name
    file.write_bytes(data)
    return load_checkpoint(file)


def edited(data: bytes, path: tuple, value: Any = ..., *, keep_digest: bool = False) -> bytes:
    """``data`` with the config entry at ``path`` set to ``value`` (deleted when omitted)."""
    config = edit_config(config_of(split(data)[0]), path, value)
    return with_config(data, config, keep_digest=keep_digest)


# ---------------------------------------------------------------------------------------------
# Good checkpoints load


@pytest.mark.parametrize("file", REAL, ids=lambda p: p.stem)
def test_the_shipped_checkpoints_load_with_their_actor_and_critic(file: Path) -> None:
    ckpt = load_checkpoint(file)
    assert ckpt.config["storage_dtype"] == "bfloat16"
    # Older files carry no digest; a file that carries one had it checked by the load above.
    assert len(ckpt.config.get("sha256", "0" * 64)) == 64
    assert torch.isfinite(latents(ckpt)).all()
    if ckpt.config["training"].get("mode") == "dynamics":  # a planning latent: no policy
        assert not any(k.startswith(("actor.", "critic.")) for k in ckpt.tensors)
        with pytest.raises(ValueError, match=r"holds no 'actor\.\*' tensors"):
            load_policy(ckpt)
        return
    actor, critic = load_policy(ckpt)
    z = latents(ckpt)
    assert torch.isfinite(critic(z, actor(z))[0]).all()


def test_the_shipped_checkpoints_are_there() -> None:
    assert {p.stem for p in REAL} >= {"cartpole-swingup", "reacher-easy"}


def test_a_saved_checkpoint_records_a_digest_and_loads(tmp_path: Path, tiny: bytes) -> None:
    ckpt = load_bytes(tmp_path, tiny)
    assert len(ckpt.config["sha256"]) == 64
    assert torch.isfinite(latents(ckpt)).all()
    pixel = load_checkpoint(tiny_ddpg(tmp_path / "pix", pixels=True))
    assert pixel.model.pixels and torch.isfinite(latents(pixel)).all()


def test_the_policy_layout_written_out_matches_the_modules() -> None:
    for group, net in (("actor", Actor(6, 3, 10)), ("critic", Critic(6, 3, 10)),
                       ("critic", Critic(6, 3, 10, separate_trunks=True))):
        separate = getattr(net, "trunk2", None) is not None
        assert policy_shapes(group, 6, 3, 10, separate_trunks=separate) == {
            f"{group}.{k}": tuple(v.shape) for k, v in net.state_dict().items()}


# ---------------------------------------------------------------------------------------------
# Config fields: the examples that used to crash at first use, and more


BAD_FIELDS = [
    (("model", "hidden_dims"), 512, r"model\.hidden_dims must be a list of ints .* got int 512"),
    (("model", "hidden_dims"), [8, 0], r"model\.hidden_dims must be a list of ints from 1"),
    (("model", "latent_dim"), "4", r"model\.latent_dim must be an int from 1 .*got str \"4\""),
    (("model", "latent_dim"), 4.0, r"model\.latent_dim must be an int .*got float 4\.0"),
    (("model", "action_dim"), True, r"model\.action_dim must be an int .*got bool true"),
    (("model", "obs_shape"), [8, 1], r"model\.obs_shape must be a list of 1 or 3 ints"),
    (("model", "inverse_dynamics"), "yes", r"model\.inverse_dynamics must be true or false"),
    (("model", "latent_dim"), ..., r"model lacks field\(s\) \['latent_dim'\]"),
    (("observation",), "Box", r"observation must be an object, got str \"Box\""),
    (("observation", "dtype"), ..., r"observation lacks field\(s\) \['dtype'\]"),
    (("observation", "dtype"), "complex64", r"observation\.dtype must be a real numeric"),
    (("observation", "dtype"), "float33", r"observation\.dtype must be a real numeric"),
    (("observation", "type"), "Tuple", r"observation\.type must be 'Box' or 'Dict'"),
    (("observation", "keys"), ["velocity", "height", "height"],
     r"observation\.keys must be a list of distinct non-empty strings"),
    (("observation", "key_shapes", "height"), ...,
     r"observation\.key_shapes has keys \['orientations', 'velocity'\], observation\.keys lists"),
    (("observation", "key_shapes", "velocity"), [4],
     r"observation\.key_shapes .* hold 9 values in all, observation\.shape is \[8\]"),
    (("observation", "key_shapes", "velocity"), "3",
     r"observation\.key_shapes\.velocity must be a list of ints from 0"),
    (("action_space", "shape"), [3], r"action_space\.shape must be \[2\] \(model\.action_dim\)"),
    (("action_space", "low"), [-2.0], r"action_space\.low must be a list of 2 finite numbers"),
    (("action_space", "high"), [math.inf, 1.0], r"action_space\.high must be a list of 2 finite"),
    (("action_space", "high"), [1e39, 1.0], r"within float32's range, got list \[1e\+39"),
    (("action_space", "high"), [10**400, 1.0], r"action_space\.high must be a list of 2 finite"),
    (("action_space", "low"), [3.0, 0.0], r"action_space\.low \[3\.0, 0\.0\] exceeds"),
    (("env", "action_repeat"), "2", r"env\.action_repeat must be an int from 1 .*got str \"2\""),
    (("env", "action_repeat"), 0, r"env\.action_repeat must be an int from 1"),
    (("env", "id"), "", r"env\.id must be a non-empty string or null"),
    (("env", "kwargs"), [], r"env\.kwargs must be an object, got list \[\]"),
    (("env", "render"), True, r"env has unknown field\(s\) \['render'\]"),
    (("pixels",), {"size": 16}, r"pixels \{'size': 16\} give observations \(9, 16, 16\)"),
    (("pixels", "fps"), 3, r"pixels has unknown field\(s\) \['fps'\]"),
    (("training", "env_steps"), -1, r"training\.env_steps must be an int from 0"),
    (("training", "eval_return"), "812", r"training\.eval_return must be a number or null"),
    (("training",), None, r"training must be an object, got null"),
    (("extra",), [], r"extra must be an object"),
    (("format",), "other", r"format must be 'latentwrap', got str \"other\""),
    (("library_version",), 1, r"library_version must be a non-empty string, got int 1"),
    (("storage_dtype",), "float16", r"stores its tensors as 'float16'"),
    (("storage_dtype",), ["float32"], r"stores its tensors as \['float32'\]"),
    (("sha256",), "abc", r"sha256 must be 64 lowercase hex digits"),
    (("format_version",), 2, r"newer than this latentwrap"),
]


@pytest.mark.parametrize(("path", "value", "match"), BAD_FIELDS,
                         ids=[".".join(map(str, p)) + f"={v!r:.12}" for p, v, _ in BAD_FIELDS])
def test_a_bad_config_field_is_refused_naming_it(tmp_path: Path, tiny: bytes, path: tuple,
                                                 value: Any, match: str) -> None:
    with pytest.raises(CheckpointError, match=match) as info:
        load_bytes(tmp_path, edited(tiny, path, value, keep_digest=path == ("sha256",)))
    assert "bad.safetensors" in str(info.value)


def test_pixel_fields_are_checked_against_the_image_shape(tmp_path: Path) -> None:
    data = tiny_ddpg(tmp_path / "pix", pixels=True).read_bytes()
    for path, value, match in [
        (("pixels", "frame_stack"), 3, r"give observations \(9, 16, 16\) .*is \(6, 16, 16\)"),
        (("pixels", "camera_id"), 1.5, r"pixels\.camera_id must be an int or a camera name"),
        (("pixels", "size"), "16", r"pixels\.size must be an int from 1"),
    ]:
        with pytest.raises(CheckpointError, match=match):
            load_bytes(tmp_path, edited(data, path, value))
    assert load_bytes(tmp_path, edited(data, ("pixels",), {})).model.pixels  # own env: accepted


def test_a_pixel_model_too_small_for_its_convolutions_is_refused(tmp_path: Path) -> None:
    data = tiny_ddpg(tmp_path / "pix", pixels=True).read_bytes()
    config = config_of(split(data)[0])
    config["model"]["obs_shape"] = config["observation"]["shape"] = [6, 8, 8]
    config["pixels"] = {}
    with pytest.raises(CheckpointError, match=r"convolutions cannot take images of "
                                              r"model\.obs_shape \(6, 8, 8\)"):
        load_bytes(tmp_path, with_config(data, config))
    huge = MAX_SIZE
    config["model"]["obs_shape"] = config["observation"]["shape"] = [6, huge, huge]
    with pytest.raises(CheckpointError, match=rf"images of model\.obs_shape \(6, {huge}, {huge}\)"):
        load_bytes(tmp_path, with_config(data, config))


def test_what_is_accepted_as_written(tmp_path: Path, tiny: bytes) -> None:
    want = latents(load_bytes(tmp_path, tiny))
    for path, value in [(("storage_dtype",), ...), (("sha256",), ...),
                        (("training", "eval_return"), None),
                        (("training", "eval_return"), math.nan),
                        (("training", "note"), [1, 2]), (("extra", "x"), {"y": None}),
                        (("env", "id"), None), (("env", "kwargs"), {"a": 1}),
                        (("observation", "key_shapes"), {"orientations": [4], "height": [1],
                                                         "velocity": [3]}),
                        (("observation", "dtype"), "float32"), (("action_space", "type"), "Box"),
                        (("written_by",), "another tool")]:
        ckpt = load_bytes(tmp_path, edited(tiny, path, value))
        assert torch.equal(latents(ckpt), want), path


# ---------------------------------------------------------------------------------------------
# Tensors: shapes and sizes, before anything is allocated


@pytest.mark.parametrize("hidden", [[10**6, 10**6], [50_000, 50_000], [MAX_SIZE, 1]])
def test_a_config_asking_for_huge_layers_is_refused_before_allocating(tmp_path: Path, tiny: bytes,
                                                                      hidden: list[int]) -> None:
    start = time.perf_counter()
    with pytest.raises(CheckpointError, match=r"tensor 'model\.encoder\.0\.weight' has shape "
                                              rf"\[8, 8\], the config needs \[{hidden[0]}, 8\]"):
        load_bytes(tmp_path, edited(tiny, ("model", "hidden_dims"), hidden))
    assert time.perf_counter() - start < 2.0


def test_sizes_past_the_range_and_layer_counts_past_the_file_are_refused(tmp_path, tiny) -> None:
    with pytest.raises(CheckpointError, match=r"model\.latent_dim must be an int from 1 to "
                                              rf"{MAX_SIZE}, got int {2**40}"):
        load_bytes(tmp_path, edited(tiny, ("model", "latent_dim"), 2**40))
    with pytest.raises(CheckpointError, match=r"hidden_dims lists 100000 layers, more than the "
                                              r"file's \d+ model tensors hold"):
        load_bytes(tmp_path, edited(tiny, ("model", "hidden_dims"), [1] * 100_000))


def test_a_header_claiming_terabytes_is_refused_unread(tmp_path: Path, tiny: bytes) -> None:
    header, body = split(tiny)
    header["model.encoder.0.weight"]["shape"] = [10**6, 10**6]
    with pytest.raises(CheckpointError, match="cannot read checkpoint .*not a valid safetensors"):
        load_bytes(tmp_path, join(header, body))


@pytest.mark.parametrize(("name", "shape"), [("model.encoder.0.weight", [8, 8, 1]),
                                             ("model.dynamics.0.weight", [6, 8]),
                                             ("actor.head.2.weight", [8, 2]),
                                             ("critic.q2.2.weight", [8, 1])])
def test_a_reshaped_tensor_is_refused_naming_it(tmp_path: Path, tiny: bytes, name: str,
                                                shape: list[int]) -> None:
    header, body = split(tiny)
    old = header[name]["shape"]
    assert math.prod(old) == math.prod(shape) and old != shape
    header[name]["shape"] = shape
    with pytest.raises(CheckpointError, match=rf"tensor '{name}' has shape {shape}, the config "
                                              rf"needs {old}".replace("[", r"\[")):
        load_bytes(tmp_path, join(header, body))


def test_actor_and_critic_tensors_are_checked_when_in_latentwrap_layout(tmp_path, tiny) -> None:
    header, body = split(tiny)
    header["actor.head.9.bias"] = header.pop("actor.head.2.bias")
    with pytest.raises(CheckpointError, match=r"actor tensors in .* do not match its model: "
                                              r"tensor\(s\) missing from the file: "
                                              r"\['actor\.head\.2\.bias'\]"):
        load_bytes(tmp_path, join(header, body))
    header, body = split(tiny)
    header["critic.trunk.0.weight"]["shape"] = [80]
    header["critic.trunk.0.weight"]["dtype"] = "F32"
    with pytest.raises(CheckpointError):
        load_bytes(tmp_path, join(header, body))


# ---------------------------------------------------------------------------------------------
# Dtypes: relabelled bytes, integer weights


@pytest.mark.parametrize(("storage", "name", "code"), [
    ("bfloat16", "model.encoder.0.weight", "F16"), ("bfloat16", "model.encoder.0.weight", "I16"),
    ("bfloat16", "actor.head.0.weight", "F16"), ("bfloat16", "critic.q1.0.bias", "U16"),
    ("float32", "model.reward_head.0.weight", "I32"), ("float32", "actor.trunk.1.bias", "U32"),
])
def test_relabelled_tensor_bytes_are_refused(tmp_path: Path, tiny: bytes, tiny_bf16: bytes,
                                             storage: str, name: str, code: str) -> None:
    header, body = split(tiny_bf16 if storage == "bfloat16" else tiny)
    header[name]["dtype"] = code
    wanted = "BF16" if storage == "bfloat16" else "F32"
    with pytest.raises(CheckpointError, match=rf"tensor '{name}' is stored as {code}, the "
                                              rf"declared storage dtype needs {wanted}"):
        load_bytes(tmp_path, join(header, body))


def test_storage_declared_otherwise_than_the_tensors_is_refused(tmp_path, tiny_bf16) -> None:
    with pytest.raises(CheckpointError, match=r"is stored as BF16, the declared storage dtype "
                                              "needs F32"):
        load_bytes(tmp_path, edited(tiny_bf16, ("storage_dtype",), "float32"))


def test_integer_model_tensors_are_refused(tmp_path: Path, tiny: bytes) -> None:
    from safetensors.torch import load_file, save_file
    file = tmp_path / "ints.safetensors"
    source = tmp_path / "src.safetensors"
    source.write_bytes(tiny)
    tensors = load_file(source)
    tensors["model.dynamics.0.bias"] = tensors["model.dynamics.0.bias"].to(torch.int64)
    save_file(tensors, file, metadata={"latentwrap": json.dumps(
        {k: v for k, v in config_of(split(tiny)[0]).items() if k != "sha256"})})
    with pytest.raises(CheckpointError, match=r"'model\.dynamics\.0\.bias' is stored as I64"):
        load_checkpoint(file)


def test_a_float_extra_tensor_that_is_not_bf16_under_bf16_storage_is_refused(tmp_path) -> None:
    from safetensors.torch import load_file, save_file
    source = tiny_ddpg(tmp_path / "src", storage_dtype="bfloat16")
    tensors = load_file(source)
    tensors["stats.mean"] = torch.zeros(3, dtype=torch.float16)
    config = {k: v for k, v in config_of(split(source.read_bytes())[0]).items() if k != "sha256"}
    save_file(tensors, tmp_path / "x.safetensors", metadata={"latentwrap": json.dumps(config)})
    with pytest.raises(CheckpointError, match=r"tensor 'stats\.mean' .* is stored as F16, but the "
                                              r"checkpoint declares storage_dtype 'bfloat16'"):
        load_checkpoint(tmp_path / "x.safetensors")


def test_extra_tensors_outside_the_model_and_policy_are_returned_as_stored(tmp_path) -> None:
    from safetensors.torch import load_file, save_file
    source = tiny_ddpg(tmp_path / "src")
    tensors = load_file(source)
    tensors["stats.mean"] = torch.tensor([1.0, math.inf], dtype=torch.float64)
    config = {k: v for k, v in config_of(split(source.read_bytes())[0]).items() if k != "sha256"}
    save_file(tensors, tmp_path / "x.safetensors", metadata={"latentwrap": json.dumps(config)})
    stats = load_checkpoint(tmp_path / "x.safetensors").tensors["stats.mean"]
    assert stats.dtype == torch.float64 and stats.tolist() == [1.0, math.inf]


# ---------------------------------------------------------------------------------------------
# Values and the digest


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("name", ["model.encoder.2.bias", "model.momentum_encoder.0.weight",
                                  "model.dynamics.4.weight", "model.reward_head.0.bias",
                                  "model.inverse_dynamics.0.weight", "actor.trunk.1.weight",
                                  "critic.q1.2.bias"])
def test_a_non_finite_weight_is_refused_naming_the_tensor(tmp_path: Path, name: str,
                                                          value: float) -> None:
    from safetensors.torch import load_file, save_file
    source = tiny_ddpg(tmp_path / "src")
    tensors = load_file(source)
    tensors[name].view(-1)[-1] = value
    config = {k: v for k, v in config_of(split(source.read_bytes())[0]).items() if k != "sha256"}
    save_file(tensors, tmp_path / "x.safetensors", metadata={"latentwrap": json.dumps(config)})
    with pytest.raises(CheckpointError, match=rf"tensor '{name}' in .* holds 1 non-finite "
                                              r"value\(s\) \(NaN or inf; the first at index"):
        load_checkpoint(tmp_path / "x.safetensors")


def test_the_digest_catches_swapped_tensor_bytes_and_edited_values(tmp_path, tiny) -> None:
    header, body = split(tiny)
    a, b = header["model.encoder.2.weight"], header["model.dynamics.2.weight"]
    assert a["shape"] == b["shape"] and a["dtype"] == b["dtype"]
    a["data_offsets"], b["data_offsets"] = b["data_offsets"], a["data_offsets"]
    with pytest.raises(CheckpointError, match=r"is damaged: its config or tensors differ from "
                                              r"what was saved"):
        load_bytes(tmp_path, join(header, body))
    with pytest.raises(CheckpointError, match="is damaged"):
        load_bytes(tmp_path, edited(tiny, ("action_space", "low"), [-3.0, 0.0], keep_digest=True))
    # without the digest the same edit is a valid config, taken as written
    assert load_bytes(tmp_path, edited(tiny, ("action_space", "low"), [-3.0, 0.0])
                      ).action_low.tolist() == [-3.0, 0.0]


# ---------------------------------------------------------------------------------------------
# No side effects


@pytest.mark.parametrize("which", ["tiny", "pixels", "real"])
def test_loading_leaves_the_global_rng_as_it_was(tmp_path: Path, which: str) -> None:
    file = {"tiny": lambda: tiny_ddpg(tmp_path / "t"),
            "pixels": lambda: tiny_ddpg(tmp_path / "p", pixels=True),
            "real": lambda: REAL[0]}[which]()
    torch.manual_seed(123)
    expected = torch.rand(4)
    torch.manual_seed(123)
    load_checkpoint(file)
    assert torch.equal(torch.rand(4), expected)


def test_the_model_is_float32_whatever_the_default_dtype(tmp_path: Path) -> None:
    file = tiny_ddpg(tmp_path / "t", storage_dtype="bfloat16")
    pixel_file = tiny_ddpg(tmp_path / "p", pixels=True)
    want = latents(load_checkpoint(file))
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        ckpt, pixel = load_checkpoint(file), load_checkpoint(pixel_file)
        # a model built under float64 is stored, and loads, as the float32 it declares
        written = load_checkpoint(tiny_ddpg(tmp_path / "f64"))
    finally:
        torch.set_default_dtype(previous)
    for model in (ckpt.model, pixel.model, written.model):
        assert {p.dtype for p in model.parameters()} == {torch.float32}
    assert {t.dtype for t in ckpt.tensors.values()} == {torch.float32}
    assert latents(ckpt).dtype == torch.float32 and torch.equal(latents(ckpt), want)
    assert written.config["storage_dtype"] == "float32"
