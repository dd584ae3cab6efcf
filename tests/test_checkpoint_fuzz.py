"""Damaged checkpoints generated systematically, with one rule for all of them: each is refused
by a CheckpointError that names the file and the problem, or loads and means exactly what the
undamaged file means (the same config and bit-identical tensors), or is an edit that
docs/validation.md lists as taken as written.

The byte-level properties run on a small checkpoint as a DDPG run writes it (with its digest)
and on a shipped one (bf16, no digest); hypothesis draws the damage, derandomized so that every
run tries the same inputs.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path
from typing import Any

import checkpoint_files as cf
import pytest
import torch
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from latentwrap import CheckpointError
from latentwrap.checkpoint.format import Checkpoint, load_checkpoint
from latentwrap.checkpoint.schema import MAX_SIZE


def fuzz(examples: int) -> Any:
    """Hypothesis settings: the same inputs on every run, and no shrinking (a failure reports
    the damaged input as generated, within seconds rather than minutes)."""
    return settings(max_examples=examples, deadline=None, derandomize=True, database=None,
                    phases=(Phase.explicit, Phase.generate),
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


class Files:
    """The undamaged checkpoints, their loads, and one scratch file to write damaged ones to."""

    def __init__(self, root: Path) -> None:
        self.scratch = root / "damaged.safetensors"
        self.tiny = cf.tiny_ddpg(root / "tiny").read_bytes()
        self.bf16 = cf.tiny_ddpg(root / "bf16", storage_dtype="bfloat16").read_bytes()
        self.real = cf.REAL[0].read_bytes()
        # the tiny one without its digest: what the validator alone must catch
        self.plain = cf.with_config(self.tiny, cf.config_of(cf.split(self.tiny)[0]))
        self.loaded = {key: self.load(getattr(self, key)) for key in ("tiny", "bf16", "real",
                                                                      "plain")}

    def load(self, data: bytes) -> Checkpoint:
        self.scratch.write_bytes(data)
        return load_checkpoint(self.scratch)

    def outcome(self, data: bytes) -> Checkpoint | CheckpointError:
        """The loaded checkpoint, or the CheckpointError (any other exception fails the test)."""
        try:
            return self.load(data)
        except CheckpointError as exc:
            assert str(self.scratch) in str(exc), exc  # the message names the file
            return exc


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> Files:
    return Files(tmp_path_factory.mktemp("fuzz"))


def same_meaning(got: Checkpoint, want: Checkpoint) -> bool:
    """The same config and bit-identical tensors, so the same latents."""
    a, b = got.model.state_dict(), want.model.state_dict()
    return (got.config == want.config and a.keys() == b.keys()
            and all(torch.equal(a[k].view(torch.int32), b[k].view(torch.int32)) for k in a)
            and got.tensors.keys() == want.tensors.keys()
            and all(torch.equal(got.tensors[k], want.tensors[k]) for k in got.tensors))


# ---------------------------------------------------------------------------------------------
# Bytes: truncation, flipped bits


@fuzz(40)
@given(cut=st.floats(0.0, 1.0, exclude_max=True), which=st.sampled_from(["tiny", "bf16", "real"]))
def test_a_truncated_file_is_refused(files: Files, cut: float, which: str) -> None:
    data = getattr(files, which)
    result = files.outcome(data[:int(cut * len(data))])
    assert isinstance(result, CheckpointError)
    assert "cannot read checkpoint" in str(result), result


@fuzz(60)
@given(data=st.data(), which=st.sampled_from(["tiny", "bf16"]), n=st.integers(1, 3))
def test_flipped_bits_in_a_file_with_a_digest_are_refused_or_change_nothing(
        files: Files, data: st.DataObject, which: str, n: int) -> None:
    raw = bytearray(getattr(files, which))
    header_end = 8 + struct.unpack("<Q", raw[:8])[0]
    region = data.draw(st.sampled_from(["header", "tensors"]))
    lo, hi = (0, header_end) if region == "header" else (header_end, len(raw))
    for bit in data.draw(st.lists(st.integers(lo * 8, hi * 8 - 1), min_size=n, max_size=n)):
        raw[bit // 8] ^= 1 << (bit % 8)
    result = files.outcome(bytes(raw))
    assert isinstance(result, CheckpointError) or same_meaning(result, files.loaded[which])


@fuzz(40)
@given(bit=st.integers(0, 8 * 6000 - 1))
def test_flipped_bits_in_a_shipped_header_are_refused_or_leave_its_tensors(files: Files,
                                                                           bit: int) -> None:
    raw = bytearray(files.real)
    header_end = 8 + struct.unpack("<Q", raw[:8])[0]
    raw[(bit // 8) % header_end] ^= 1 << (bit % 8)
    result = files.outcome(bytes(raw))
    if isinstance(result, CheckpointError):
        return
    # no digest: a config value flipped to another valid one is taken as written
    # (docs/validation.md), but the tensors cannot change and every output stays finite
    want = files.loaded["real"]
    assert all(torch.equal(v, want.model.state_dict()[k])
               for k, v in result.model.state_dict().items())
    assert torch.isfinite(cf.latents(result)).all()


# ---------------------------------------------------------------------------------------------
# The header's tensor entries: dtypes relabelled, shapes changed, values made non-finite

_SAME_SIZE = {"F32": ["I32", "U32"], "BF16": ["F16", "I16", "U16"], "F16": ["BF16", "I16"]}


@fuzz(30)
@given(data=st.data(), which=st.sampled_from(["tiny", "bf16", "real"]))
def test_a_relabelled_dtype_is_refused_naming_the_tensor(files: Files, data: st.DataObject,
                                                         which: str) -> None:
    header, body = cf.split(getattr(files, which))
    name = data.draw(st.sampled_from(sorted(k for k in header if k != "__metadata__")))
    code = data.draw(st.sampled_from(_SAME_SIZE[header[name]["dtype"]]))
    header[name]["dtype"] = code
    result = files.outcome(cf.join(header, body))
    assert isinstance(result, CheckpointError)
    assert f"tensor {name!r}" in str(result) and f"stored as {code}" in str(result), result


def _other_shapes(shape: list[int]) -> list[list[int]]:
    n = math.prod(shape)
    options = [[n], [1, n], [n, 1], shape[::-1], [*shape, 1]]
    return [s for s in options if s != shape]


@fuzz(30)
@given(data=st.data(), which=st.sampled_from(["tiny", "real"]))
def test_a_reshaped_tensor_is_refused_naming_it(files: Files, data: st.DataObject,
                                               which: str) -> None:
    header, body = cf.split(getattr(files, which))
    name = data.draw(st.sampled_from(sorted(k for k in header if k != "__metadata__")))
    header[name]["shape"] = data.draw(st.sampled_from(_other_shapes(header[name]["shape"])))
    result = files.outcome(cf.join(header, body))
    assert isinstance(result, CheckpointError)
    assert f"tensor {name!r} has shape" in str(result) or name in str(result), result


@fuzz(30)
@given(data=st.data(), which=st.sampled_from(["tiny", "bf16", "real"]),
       value=st.sampled_from([math.nan, math.inf, -math.inf]))
def test_a_non_finite_value_in_any_tensor_is_refused_naming_it(files: Files, data: st.DataObject,
                                                              which: str, value: float) -> None:
    header, body = cf.split(getattr(files, which))
    name = data.draw(st.sampled_from(sorted(k for k in header if k != "__metadata__")))
    start, end = header[name]["data_offsets"]
    dtype = {"F32": torch.float32, "BF16": torch.bfloat16}[header[name]["dtype"]]
    size = torch.tensor([], dtype=dtype).element_size()
    index = data.draw(st.integers(0, (end - start) // size - 1))
    patch = torch.tensor([value], dtype=dtype).view(torch.uint8).numpy().tobytes()
    at = start + index * size
    result = files.outcome(cf.join(header, body[:at] + patch + body[at + size:]))
    assert isinstance(result, CheckpointError)
    assert f"tensor {name!r}" in str(result) and "non-finite" in str(result), result


# ---------------------------------------------------------------------------------------------
# Config fields: each deleted, each retyped, numbers out of range

# Edits that keep the checkpoint's meaning, or change only what docs/validation.md says is
# taken as written (records, free-form fields, what rebuilds the env).
FREE_FIELDS = (("training", "seed"), ("training", "mode"))
FREE_INSIDE = (("extra",), ("env", "kwargs"))
DELETABLE = {("storage_dtype",)}
RETYPABLE = {("env", "id"): (type(None),), ("training", "eval_return"): (type(None), int, float)}


def _paths(value: Any, path: tuple = ()) -> list[tuple]:
    found = [path] if path else []
    if isinstance(value, dict):
        for key, sub in value.items():
            found += _paths(sub, (*path, key))
    elif isinstance(value, list):
        for i, sub in enumerate(value):
            found += _paths(sub, (*path, i))
    return found


def _config_paths(files: Files) -> list[tuple]:
    return [p for p in _paths(files.loaded["plain"].config) if p != ("sha256",)]


def _free(path: tuple) -> bool:
    """Free-form or record fields, which the loader keeps as written."""
    return (any(path[:len(f)] == f for f in FREE_FIELDS)
            or any(path[:len(f)] == f and len(path) > len(f) for f in FREE_INSIDE))


def _named(exc: CheckpointError, path: tuple) -> bool:
    """Whether the message names the field: its dotted path, the entry holding it (for a list
    element or a Dict entry's size), or the section that lacks it."""
    text = str(exc)
    dotted = [".".join(map(str, path[:i])) for i in range(len(path), 0, -1)]
    special = {"format_version": "format version", "storage_dtype": "stores its tensors as"}
    return (dotted[0] in text or any(d in text for d in dotted[1:-1])
            or (len(path) == 2 and f"{path[0]} lacks field(s) {[path[1]]!r}" in text)
            or special.get(path[0], "\0") in text)


def test_deleting_any_config_field_is_refused_naming_it(files: Files) -> None:
    base = files.loaded["plain"]
    for path in _config_paths(files):
        result = files.outcome(cf.with_config(files.plain, cf.edit_config(base.config, path)))
        if isinstance(result, CheckpointError):
            assert path not in DELETABLE and not _free(path), (path, result)
            assert _named(result, path) or "does not match its config" in str(result), (
                path, result)
        else:
            assert path in DELETABLE or _free(path), path
            assert torch.equal(cf.latents(result), cf.latents(base)), path


_CLASSES = {type(None): "null", bool: "bool", int: "number", float: "number", str: "string",
            list: "array", dict: "object"}
_SCALARS = {"null": st.none(), "bool": st.booleans(),
            "number": st.integers(-10**6, 10**6) | st.floats(allow_nan=False),
            "string": st.text(max_size=6)}
_JSON = st.recursive(st.one_of(*_SCALARS.values()), lambda inner: st.lists(inner, max_size=3)
                     | st.dictionaries(st.text(max_size=4), inner, max_size=3), max_leaves=4)
_OF_CLASS = {**_SCALARS, "array": st.lists(_JSON, max_size=3),
             "object": st.dictionaries(st.text(max_size=4), _JSON, max_size=3)}


@fuzz(70)
@given(data=st.data())
def test_retyping_any_config_field_is_refused_naming_it(files: Files, data: st.DataObject) -> None:
    base = files.loaded["plain"]
    path = data.draw(st.sampled_from(_config_paths(files)))
    parent = base.config
    for key in path[:-1]:
        parent = parent[key]
    current = _CLASSES[type(parent[path[-1]])]
    other = data.draw(st.sampled_from(sorted(set(_OF_CLASS) - {current})))
    value = data.draw(_OF_CLASS[other])
    result = files.outcome(cf.with_config(files.plain, cf.edit_config(base.config, path, value)))
    if isinstance(result, CheckpointError):
        assert _named(result, path), (path, value, result)
        return
    accepted = _free(path) or isinstance(value, RETYPABLE.get(path, ()))
    assert accepted, (path, value)
    assert torch.equal(cf.latents(result), cf.latents(base)), path


_NUMBERS = [("model", "obs_shape", 0), ("model", "action_dim"), ("model", "latent_dim"),
            ("model", "hidden_dims", 0), ("model", "hidden_dims", 1), ("observation", "shape", 0),
            ("observation", "key_shapes", "velocity", 0), ("env", "action_repeat"),
            ("training", "env_steps"), ("action_space", "shape", 0), ("format_version",)]
OUT_OF_RANGE = st.one_of(st.integers(-2**70, 0), st.integers(MAX_SIZE + 1, 2**70), st.floats(),
                         st.booleans())
_RECORDS = {("env", "action_repeat"): (1, MAX_SIZE), ("training", "env_steps"): (0, 2**63 - 1)}


@fuzz(80)
@given(path=st.sampled_from(_NUMBERS), value=OUT_OF_RANGE | st.integers(2, MAX_SIZE))
def test_sizes_out_of_range_or_unlike_the_tensors_are_refused(files: Files, path: tuple,
                                                              value: Any) -> None:
    base = files.loaded["plain"]
    parent = base.config
    for key in path[:-1]:
        parent = parent[key]
    if type(value) is type(parent[path[-1]]) and value == parent[path[-1]]:
        return  # the saved value itself
    result = files.outcome(cf.with_config(files.plain, cf.edit_config(base.config, path, value)))
    low, high = _RECORDS.get(path, (1, 0))
    if type(value) is int and low <= value <= high:
        assert not isinstance(result, CheckpointError), result  # valid, taken as written
        return
    assert isinstance(result, CheckpointError), (path, value)
    assert _named(result, path) or "does not match its config" in str(result), (path, result)


def test_any_config_edit_under_a_digest_is_refused(files: Files) -> None:
    base = files.loaded["tiny"]
    for path in _config_paths(files)[::3]:
        config = cf.edit_config(base.config, path, "edited")
        edited = cf.with_config(files.tiny, config, keep_digest=True)
        assert isinstance(files.outcome(edited), CheckpointError), path
