"""The one observation check (latentwrap.observation.check_observation) and every consumer of it:
both wrappers, the encoder, the SB3 helpers; devices and flags checked up front; no side effects
(torch's default dtype, pickling). Generated bad observations are either refused by a named
exception naming the entry, or one of the documented accepted forms."""

from __future__ import annotations

import copy
import math
import os
import pickle
import warnings
from collections import OrderedDict
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from conftest import FakeEnv, save_for_env
from latentwrap import (
    LatentObservationVectorWrapper,
    LatentObservationWrapper,
    ObservationSpec,
    WorldModel,
    save_checkpoint,
)
from latentwrap.device import available_devices, resolve_device
from latentwrap.encoder import LatentEncoder
from latentwrap.observation.spec import check_observation, check_observation_layout

torch.set_num_threads(1)

# Position (3,), velocity (2,): the total size stays 5 when the two are swapped.
ENTRIES = OrderedDict(position=(3,), velocity=(2,), grid=(2, 3), height=())
DICT_SPEC = ObservationSpec.from_space(spaces.Dict(OrderedDict(
    (k, spaces.Box(-1, 1, s, np.float32)) for k, s in ENTRIES.items())))
BOX_SPEC = ObservationSpec((4,), "float32")
FAST = settings(max_examples=100, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


def good_dict(n: int | None, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    lead = () if n is None else (n,)
    return {k: rng.standard_normal((*lead, *s)).astype(np.float32) for k, s in ENTRIES.items()}


def reference_flat(obs: dict[str, Any], n: int | None) -> np.ndarray:
    if n is None:
        return np.concatenate([np.ravel(obs[k]) for k in ENTRIES]).astype(np.float32)
    return np.concatenate([np.reshape(obs[k], (n, -1)) for k in ENTRIES], 1).astype(np.float32)


@pytest.fixture(scope="module")
def pendulum_ckpt(tmp_path_factory: pytest.TempPathFactory) -> Path:
    env = gym.make("Pendulum-v1")
    file, _ = save_for_env(tmp_path_factory.mktemp("pendulum"), env, env_id="Pendulum-v1")
    return file


@pytest.fixture(scope="module")
def dict_ckpt(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, FakeEnv]:
    env = FakeEnv(spaces.Dict(OrderedDict(position=spaces.Box(-1, 1, (3,)),
                                          velocity=spaces.Box(-1, 1, (2,)))))
    file, _ = save_for_env(tmp_path_factory.mktemp("dict"), env, env_id=None)
    return file, env


# ---------------------------------------------------------------------------------------------
# check_observation itself


def test_swapped_entry_sizes_are_refused_although_the_total_fits() -> None:
    obs = {**good_dict(None), "position": np.zeros(2), "velocity": np.zeros(3)}
    with pytest.raises(ValueError, match=r"^here: Dict observation entry 'position' has shape "
                                         r"\(2,\) where the checkpoint expects \(3,\)"):
        check_observation(DICT_SPEC, obs, where="here")


def test_missing_and_extra_keys_are_named_not_a_key_error() -> None:
    obs = good_dict(None)
    del obs["grid"]
    with pytest.raises(ValueError, match=r"lacks Dict key\(s\) \['grid'\]"):
        check_observation(DICT_SPEC, obs, where="here")
    with pytest.raises(ValueError, match=r"has Dict key\(s\) \['speed'\] the checkpoint does "
                                         r"not know"):
        check_observation(DICT_SPEC, {**good_dict(None), "speed": 1.0}, where="here")


@pytest.mark.parametrize("dtype", [np.complex64, bool, object, "U3"])
def test_non_real_dtypes_are_refused_with_an_error_not_a_warning(dtype: Any) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a ComplexWarning would fail here, not pass silently
        with pytest.raises(TypeError, match=r"observation entry 'velocity' has dtype .*"
                                            r"must be real numbers"):
            check_observation(DICT_SPEC, {**good_dict(None),
                                          "velocity": np.zeros(2).astype(dtype)}, where="x")
        with pytest.raises(TypeError, match=r"^x: observation has dtype"):
            check_observation(BOX_SPEC, np.zeros(4).astype(dtype), where="x")


def test_batch_size_is_checked_on_the_whole_and_on_every_entry() -> None:
    with pytest.raises(ValueError, match=r"observation has shape \(2, 4\) \(batch size 2\), "
                                         r"expected \(3, 4\) for a batch of 3"):
        check_observation(BOX_SPEC, np.zeros((2, 4)), batch=3, where="x")
    obs = good_dict(3)
    obs["velocity"] = np.zeros((2, 2))
    with pytest.raises(ValueError, match=r"entry 'velocity' has shape \(2, 2\) \(batch size 2\)"):
        check_observation(DICT_SPEC, obs, batch=3, where="x")
    with pytest.raises(ValueError, match=r"one leading batch size N >= 1 on every entry"):
        check_observation(DICT_SPEC, obs, batch="any", where="x")


def test_a_transposed_entry_is_refused_for_a_batch_not_reshaped() -> None:
    obs = good_dict(3)
    obs["velocity"] = obs["velocity"].T.copy()  # (2, 3) for 3 envs of (2,)
    with pytest.raises(ValueError, match=r"entry 'velocity' has shape \(2, 3\) \(batch size 2\)"):
        check_observation(DICT_SPEC, obs, batch=3, where="x")
    one = {**good_dict(None), "grid": np.zeros((3, 2))}
    with pytest.raises(ValueError, match=r"entry 'grid' has shape \(3, 2\), the checkpoint "
                                         r"expects \(2, 3\) \(the same size, another layout"):
        check_observation(DICT_SPEC, one, where="x")


@pytest.mark.parametrize("n", [None, 4])
def test_documented_accepted_forms_give_the_same_input(n: int | None) -> None:
    obs = good_dict(n)
    want = reference_flat(obs, n)
    lead = () if n is None else (n,)
    variants = {
        "height as (1,)": {**obs, "height": np.reshape(obs["height"], (*lead, 1))},
        "grid raveled": {**obs, "grid": np.reshape(obs["grid"], (*lead, 6))},
        "float64 and lists": {k: np.asarray(v, np.float64).tolist() for k, v in obs.items()},
    }
    for name, variant in variants.items():
        got = check_observation(DICT_SPEC, variant, batch=n, where="x")
        assert got.dtype == np.float32 and got.shape == want.shape, name
        np.testing.assert_array_equal(got, want, err_msg=name)


def test_pixel_checkpoints_take_uint8_frames_only() -> None:
    spec = ObservationSpec((3, 4, 4), "uint8")
    assert check_observation(spec, np.full((3, 4, 4), 7, np.int64), where="x").dtype == np.uint8
    with pytest.raises(ValueError, match="a pixel checkpoint takes uint8 frames"):
        check_observation(spec, np.zeros((3, 4, 4), np.float32), where="x")
    with pytest.raises(ValueError, match="values outside 0-255"):
        check_observation(spec, np.full((3, 4, 4), 300), where="x")


def test_layout_check_reads_torch_tensors_without_converting_them() -> None:
    batch = {k: torch.zeros(5, *s) for k, s in ENTRIES.items()}
    assert check_observation_layout(DICT_SPEC, batch, batch="any", where="x") == 5
    with pytest.raises(TypeError, match="entry 'height' has dtype torch.bool"):
        check_observation_layout(DICT_SPEC, {**batch, "height": torch.zeros(5, dtype=bool)},
                                 batch="any", where="x")


# ---------------------------------------------------------------------------------------------
# Generated bad observations


BAD_DTYPES = st.sampled_from([np.complex64, np.complex128, np.bool_, object, "U2", "S2"])


@st.composite
def mutated(draw: st.DrawFn) -> tuple[str, dict[str, Any], int | None, str | None]:
    """A valid Dict observation (one, or a batch) with one mutation applied; the mutation's
    name and the entry it must name (``None`` for a documented accepted form)."""
    n = draw(st.sampled_from([None, 1, 3]))
    obs = good_dict(n, draw(st.integers(0, 3)))
    lead = () if n is None else (n,)
    key = draw(st.sampled_from(list(ENTRIES)))
    kind = draw(st.sampled_from(["drop", "extra", "dtype", "resize", "batch", "accepted"]))
    if kind == "drop":
        del obs[key]
    elif kind == "extra":
        key = draw(st.text("abcxyz_", min_size=1, max_size=6).filter(lambda k: k not in ENTRIES))
        obs[key] = np.zeros(2)
    elif kind == "dtype":
        obs[key] = obs[key].astype(draw(BAD_DTYPES))
    elif kind == "resize":
        shape = draw(st.lists(st.integers(0, 4), max_size=3).map(tuple).filter(
            lambda s: math.prod(s) != math.prod(ENTRIES[key])))
        obs[key] = np.zeros((*lead, *shape), np.float32)
    elif kind == "batch":
        if n is None:  # one observation given a batch axis on one entry only
            obs[key] = np.stack([obs[key]] * 2)
        else:
            m = draw(st.integers(0, 5).filter(lambda m: m != n))
            obs[key] = np.zeros((m, *ENTRIES[key]), np.float32)
    else:
        form = draw(st.sampled_from(["int", "float64", "unit axes", "raveled"]))
        value = obs[key]
        if form == "int":
            value = np.round(value * 10).astype(np.int16)
        elif form == "float64":
            value = value.astype(np.float64)
        elif form == "unit axes":
            value = value.reshape(*lead, *[s for s in ENTRIES[key] if s != 1] or [1], 1)
        else:
            value = value.reshape(*lead, -1)
        obs[key] = value
        key = None
    return kind, obs, n, key


@FAST
@given(mutated())
def test_every_mutated_dict_observation_is_refused_naming_the_entry_or_accepted(case) -> None:
    kind, obs, n, key = case
    if key is None:  # a documented accepted form: the same values, in the checkpoint's order
        got = check_observation(DICT_SPEC, obs, batch=n, where="gen")
        np.testing.assert_array_equal(got, reference_flat(obs, n))
        return
    with pytest.raises((TypeError, ValueError)) as exc:
        check_observation(DICT_SPEC, obs, batch=n, where="gen")
    message = str(exc.value)
    assert message.startswith("gen: ") and repr(key) in message, (kind, message)
    assert not isinstance(exc.value, KeyError)


@FAST
@given(shape=st.lists(st.integers(0, 5), max_size=3).map(tuple),
       dtype=st.sampled_from([np.float32, np.int8, np.complex64, np.bool_, object]),
       batch=st.sampled_from([None, 2, "any"]))
def test_every_box_observation_is_encoded_exactly_when_documented(shape, dtype, batch) -> None:
    arr = np.ones(shape).astype(dtype)
    lead = {None: (), 2: (2,)}.get(batch, shape[:1] if shape and shape[0] else (-1,))
    accepted = np.dtype(dtype).kind in "fiu" and shape == (*lead, 4)
    if accepted:
        got = check_observation(BOX_SPEC, arr, batch=batch, where="box")
        assert got.dtype == np.float32 and got.shape == shape
    else:
        with pytest.raises((TypeError, ValueError), match=r"^box: (observation has|a batch needs)"):
            check_observation(BOX_SPEC, arr, batch=batch, where="box")


# ---------------------------------------------------------------------------------------------
# Every consumer runs the check


def test_both_wrappers_and_the_encoder_refuse_swapped_entries(dict_ckpt) -> None:
    file, env = dict_ckpt
    swapped = {"position": np.zeros(2, np.float32), "velocity": np.zeros(3, np.float32)}
    wrapper = LatentObservationWrapper(env, file, device="cpu")
    with pytest.raises(ValueError, match=r"^LatentObservationWrapper: Dict observation entry "
                                         r"'position' has shape \(2,\)"):
        wrapper.observation(swapped)
    with pytest.raises(ValueError, match=r"lacks Dict key\(s\) \['velocity'\]"):
        wrapper.observation({"position": np.zeros(3)})
    with pytest.raises(ValueError, match=r"^LatentEncoder: .*'position'"):
        LatentEncoder(file, device="cpu")(swapped)


def test_vector_wrapper_checks_the_batch_against_num_envs(pendulum_ckpt, dict_ckpt) -> None:
    envs = LatentObservationVectorWrapper(gym.make_vec("Pendulum-v1", num_envs=3),
                                          pendulum_ckpt, device="cpu")
    with pytest.raises(ValueError, match=r"^LatentObservationVectorWrapper \(num_envs=3\): "
                                         r"observation has shape \(2, 3\)"):
        envs.observations(np.zeros((2, 3), np.float32))
    assert envs.observations(np.zeros((3, 3), np.float32)).shape == (3, 8)
    file, env = dict_ckpt
    vec = gym.vector.SyncVectorEnv([lambda: env] * 3)
    dict_envs = LatentObservationVectorWrapper(vec, file, device="cpu")
    batch = {"position": np.zeros((3, 3), np.float32), "velocity": np.zeros((2, 3), np.float32)}
    with pytest.raises(ValueError, match=r"entry 'velocity' has shape \(2, 3\) \(batch size 2\)"):
        dict_envs.observations(batch)


def test_sb3_helpers_refuse_bad_batches(pendulum_ckpt, dict_ckpt) -> None:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from latentwrap.sb3 import LatentFeaturesExtractor, LatentVecEnvWrapper

    file, env = dict_ckpt
    extractor = LatentFeaturesExtractor(env.observation_space, file)
    with pytest.raises(ValueError, match=r"^LatentFeaturesExtractor: .*entry 'position'"):
        extractor({"position": torch.zeros(4, 2), "velocity": torch.zeros(4, 3)})
    with pytest.raises(ValueError, match=r"lacks Dict key\(s\) \['velocity'\]"):
        extractor({"position": torch.zeros(4, 3)})
    venv = LatentVecEnvWrapper(DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 2),
                               pendulum_ckpt, device="cpu")
    with pytest.raises(ValueError, match=r"^LatentVecEnvWrapper \(num_envs=2\): observation "
                                         r"has shape \(3, 3\)"):
        venv.encoder(np.zeros((3, 3)), batch_size=2, where=venv._where)


def test_nan_in_an_entry_is_named(dict_ckpt) -> None:
    file, env = dict_ckpt
    obs = {"position": np.zeros(3), "velocity": np.array([0.0, np.nan])}
    with pytest.raises(ValueError, match=r"observation entry 'velocity' contains NaN or inf"):
        LatentObservationWrapper(env, file, device="cpu").observation(obs)


# ---------------------------------------------------------------------------------------------
# Arguments: devices and flags


def test_devices_are_checked_up_front(pendulum_ckpt) -> None:
    with pytest.raises(ValueError, match=r"device 'tpu' is not a torch device; this machine "
                                         r"has: auto, cpu"):
        resolve_device("tpu")
    with pytest.raises(TypeError, match="device must be a string"):
        resolve_device(0)
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    gpus = torch.cuda.device_count() if torch.cuda.is_available() else 0
    with pytest.raises(ValueError, match=r"device 'cuda:7' is not available.*use one of: auto"):
        resolve_device(f"cuda:{max(gpus, 7)}")
    if not gpus:
        with pytest.raises(ValueError, match="this machine has no CUDA device"):
            resolve_device("cuda")
    assert available_devices()[0] == "cpu"
    env = gym.make("Pendulum-v1")
    for build in (lambda: LatentObservationWrapper(env, pendulum_ckpt, device="tpu"),
                  lambda: LatentEncoder(pendulum_ckpt, device="tpu"),
                  lambda: LatentObservationVectorWrapper(gym.make_vec("Pendulum-v1", 2),
                                                         pendulum_ckpt, device="tpu")):
        with pytest.raises(ValueError, match="device 'tpu'"):
            build()


@pytest.mark.parametrize("flag", ["False", 0, None, np.float32(1)])
def test_check_finite_must_be_a_bool(pendulum_ckpt, flag) -> None:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from latentwrap.sb3 import LatentVecEnvWrapper, latent_policy_kwargs

    env = gym.make("Pendulum-v1")
    match = r"check_finite must be a bool \(True or False\), got"
    for build in (lambda: LatentObservationWrapper(env, pendulum_ckpt, check_finite=flag),
                  lambda: LatentEncoder(pendulum_ckpt, check_finite=flag),
                  lambda: LatentObservationVectorWrapper(gym.make_vec("Pendulum-v1", 2),
                                                         pendulum_ckpt, check_finite=flag),
                  lambda: LatentVecEnvWrapper(DummyVecEnv([lambda: env]), pendulum_ckpt,
                                              check_finite=flag)):
        with pytest.raises(TypeError, match=match):
            build()
    with pytest.raises(TypeError, match=r"fine_tune must be a bool"):
        latent_policy_kwargs(pendulum_ckpt, fine_tune="False")


# ---------------------------------------------------------------------------------------------
# No side effects


def test_latents_are_float32_under_a_float64_default_dtype(tmp_path: Path) -> None:
    from stable_baselines3.common.vec_env import DummyVecEnv

    from latentwrap.sb3 import LatentFeaturesExtractor, LatentVecEnvWrapper

    env = gym.make("Pendulum-v1")
    file, _ = save_for_env(tmp_path / "p", env, env_id="Pendulum-v1")
    before = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        single = LatentObservationWrapper(gym.make("Pendulum-v1"), file, device="cpu")
        obs, _ = single.reset(seed=0)
        vector = LatentObservationVectorWrapper(gym.make_vec("Pendulum-v1", 2), file,
                                                device="cpu")
        batch, _ = vector.reset(seed=0)
        venv = LatentVecEnvWrapper(DummyVecEnv([lambda: gym.make("Pendulum-v1")] * 2), file,
                                   device="cpu")
        latents = venv.reset()
        features = LatentFeaturesExtractor(env.observation_space, file)(torch.zeros(2, 3))
    finally:
        torch.set_default_dtype(before)
    assert obs.dtype == np.float32 and single.observation_space.contains(obs)
    assert batch.dtype == np.float32 and vector.observation_space.contains(batch)
    assert latents.dtype == np.float32 and latents.shape == (2, 8)
    assert features.dtype == torch.float32


def test_a_pickled_wrapped_env_carries_only_its_encoder(tmp_path: Path) -> None:
    env = gym.make("Pendulum-v1")
    model = WorldModel((3,), 1, latent_dim=8, hidden_dims=(256, 256))
    big = {"actor.weight": torch.ones(512, 512), "critic.weight": torch.ones(512, 512)}
    file = save_checkpoint(tmp_path / "c", model, observation_space=env.observation_space,
                           action_space=env.action_space, env_id="Pendulum-v1", tensors=big)
    encoder_bytes = sum(p.numel() * 4 for p in model.encoder.parameters())
    assert os.path.getsize(file) > 8 * encoder_bytes  # the rest of the checkpoint is big
    wrapped = LatentObservationWrapper(env, file, device="cpu")
    obs, _ = wrapped.reset(seed=0)
    raw = wrapped.unwrapped._get_obs()
    data = pickle.dumps(wrapped)
    assert len(data) < 1.1 * encoder_bytes + 20_000, (len(data), encoder_bytes)
    for again in (pickle.loads(data), copy.deepcopy(wrapped)):
        np.testing.assert_array_equal(again.observation(raw), wrapped.observation(raw))
        assert again.checkpoint.tensors == {} and again.checkpoint.path == file
        with pytest.raises((NotImplementedError, RuntimeError)):  # never silently random
            again.checkpoint.model.next(torch.zeros(1, 8), torch.zeros(1, 1))
    momentum = LatentObservationWrapper(gym.make("Pendulum-v1"), file, encoder="momentum",
                                        device="cpu")
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(momentum)).observation(raw),
                                  momentum.observation(raw))
