"""The latent observation wrappers (single and vector) and the LatentEncoder they share."""

from __future__ import annotations

import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.vector.utils import batch_space

from conftest import DICT_ENTRIES, FakeEnv, dict_obs, dict_space, save_for_env
from latentwrap import (
    Checkpoint,
    LatentObservationVectorWrapper,
    LatentObservationWrapper,
    ObservationSpec,
    WorldModel,
    load_checkpoint,
    make_env,
)
from latentwrap.encoder import LatentEncoder

CARTPOLE = "dm_control/cartpole-swingup-v0"


def torch_latent(model: WorldModel, flat: np.ndarray, momentum: bool = False) -> np.ndarray:
    with torch.no_grad():
        return model.encode(torch.from_numpy(np.asarray(flat, np.float32)),
                            momentum=momentum).numpy()


def assert_latent_close(got: np.ndarray, want: np.ndarray) -> None:
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def make_pendulum_ckpt(tmp_path: Path, **kwargs) -> Path:
    env = gym.make("Pendulum-v1")
    file, _ = save_for_env(tmp_path / "pendulum", env, env_id="Pendulum-v1", **kwargs)
    env.close()
    return file


# ---------------------------------------------------------------------------------------------
# Single-env wrapper


def test_space_and_latent_equal_the_models_encoding(fake_dict_env, dict_checkpoint) -> None:
    file, model = dict_checkpoint
    env = LatentObservationWrapper(fake_dict_env, file)
    assert env.observation_space == spaces.Box(-np.inf, np.inf, (8,), np.float32)
    assert env.observation_space.dtype == np.float32
    assert isinstance(env.checkpoint, Checkpoint)
    spec = ObservationSpec.from_space(fake_dict_env.observation_space)
    obs, _ = env.reset(seed=0)
    for t in range(3):
        assert type(obs) is np.ndarray and obs.dtype == np.float32 and obs.shape == (8,)
        assert env.observation_space.contains(obs)
        raw = dict_obs(fake_dict_env.observation_space, t)
        assert_latent_close(obs, torch_latent(model, spec.flatten(raw)))
        obs, *_ = env.step(env.action_space.sample())
    # The torch path (what MPPI uses) gives exactly the model's output.
    z = env.encoder.encode_tensor(raw)
    assert torch.equal(z, torch.from_numpy(torch_latent(model, spec.flatten(raw)[None])[0]))


def test_same_observation_same_latent_whatever_the_key_order(tmp_path: Path) -> None:
    env_a = FakeEnv(dict_space(DICT_ENTRIES))
    env_b = FakeEnv(dict_space(DICT_ENTRIES[::-1]))
    # The trap: the spaces compare equal but iterate (and so flatten) in different orders.
    assert list(env_a.observation_space) != list(env_b.observation_space)
    assert env_a.observation_space == env_b.observation_space
    obs_a, _ = env_a.reset()
    obs_b, _ = env_b.reset()
    for key in obs_a:
        np.testing.assert_array_equal(obs_a[key], obs_b[key])
    flat_a = spaces.flatten(env_a.observation_space, obs_a)
    flat_b = spaces.flatten(env_b.observation_space, obs_b)
    assert not np.array_equal(flat_a, flat_b)

    file, model = save_for_env(tmp_path / "a", env_a)  # trained on env_a's order
    za, _ = LatentObservationWrapper(env_a, file).reset()
    zb, _ = LatentObservationWrapper(env_b, file).reset()
    np.testing.assert_array_equal(za, zb)
    assert_latent_close(zb, torch_latent(model, flat_a))
    assert not np.allclose(zb, torch_latent(model, flat_b), atol=1e-3)


def test_momentum_encoder_option(fake_dict_env, dict_checkpoint) -> None:
    file, _ = dict_checkpoint
    ckpt = load_checkpoint(file)
    online = LatentObservationWrapper(fake_dict_env, ckpt)
    momentum = LatentObservationWrapper(fake_dict_env, ckpt, encoder="momentum")
    assert momentum.encoder.model is online.encoder.model  # one model, two encoders
    obs = dict_obs(fake_dict_env.observation_space, 0)
    z_online, z_momentum = online.observation(obs), momentum.observation(obs)
    np.testing.assert_array_equal(z_online, z_momentum)  # EMA starts as a copy

    with torch.no_grad():
        ckpt.model.encoder[0].weight.add_(0.5)
    z_online2, z_momentum2 = online.observation(obs), momentum.observation(obs)
    assert not np.allclose(z_online2, z_online, atol=1e-3)
    np.testing.assert_array_equal(z_momentum2, z_momentum)
    flat = ckpt.observation_spec.flatten(obs)
    assert_latent_close(z_online2, torch_latent(ckpt.model, flat))
    assert_latent_close(z_momentum2, torch_latent(ckpt.model, flat, momentum=True))
    with pytest.raises(ValueError, match="encoder must be 'online' or 'momentum', got 'ema'"):
        LatentObservationWrapper(fake_dict_env, ckpt, encoder="ema")


def test_no_gradients_and_eval_mode(fake_dict_env, dict_checkpoint) -> None:
    ckpt = load_checkpoint(dict_checkpoint[0])
    ckpt.model.train()
    env = LatentObservationWrapper(fake_dict_env, ckpt)
    assert not env.encoder.model.training
    obs, _ = env.reset()
    assert type(obs) is np.ndarray
    z = env.encoder.encode_tensor(dict_obs(fake_dict_env.observation_space, 0))
    assert not z.requires_grad and torch.is_inference(z)
    assert all(p.grad is None for p in ckpt.model.parameters())


def test_float64_box_observations_are_cast(tmp_path: Path) -> None:
    env = FakeEnv(spaces.Box(-5, 5, (3,), np.float64))
    file, model = save_for_env(tmp_path / "box", env)
    wrapped = LatentObservationWrapper(env, file)
    obs, _ = wrapped.reset()
    raw = env._obs()
    assert raw.dtype == np.float64
    assert obs.dtype == np.float32 and wrapped.observation_space.contains(obs)
    assert_latent_close(obs, torch_latent(model, raw.astype(np.float32)))
    # A float32 env for a float64-trained checkpoint is fine too.
    LatentObservationWrapper(FakeEnv(spaces.Box(-5, 5, (3,), np.float32)), file)


def test_mismatched_observations_are_refused_at_construction(tmp_path: Path,
                                                             dict_checkpoint) -> None:
    file, _ = save_for_env(tmp_path / "box3", FakeEnv(spaces.Box(-1, 1, (3,))))
    with pytest.raises(ValueError, match=r"observation shape \(4,\) differs from the "
                                         r"checkpoint's \(3,\).*make_env_from_checkpoint"):
        LatentObservationWrapper(FakeEnv(spaces.Box(-1, 1, (4,))), file)
    wrong_keys = FakeEnv(dict_space((("velocity", (3,)), ("height", ()), ("angles", (2, 2)))))
    with pytest.raises(ValueError, match=r"checkpoint expects \['height', 'orientations', "
                                         r"'velocity'\], the env gives \['angles', 'height', "
                                         r"'velocity'\]"):
        LatentObservationWrapper(wrong_keys, dict_checkpoint[0])
    with pytest.raises(TypeError, match="expects a Dict observation"):
        LatentObservationWrapper(FakeEnv(spaces.Box(-1, 1, (8,))), dict_checkpoint[0])


def test_image_env_for_a_state_checkpoint_is_refused(tmp_path: Path) -> None:
    file, _ = save_for_env(tmp_path / "state", FakeEnv(spaces.Box(-1, 1, (12,))))
    image = FakeEnv(spaces.Box(0, 255, (64, 64, 3), np.uint8))
    with pytest.raises(ValueError, match=r"observation shape \(64, 64, 3\) differs from the "
                                         r"checkpoint's \(12,\)"):
        LatentObservationWrapper(image, file)
    same_size = FakeEnv(spaces.Box(0, 255, (12,), np.uint8))
    with pytest.raises(ValueError, match="dtype uint8 cannot stand for the checkpoint's float32.*"
                                         "pixel env for a state checkpoint"):
        LatentObservationWrapper(same_size, file)


def test_pixel_checkpoint_encodes_uint8_frames(tmp_path: Path) -> None:
    env = FakeEnv(spaces.Box(0, 255, (9, 16, 16), np.uint8))
    model = WorldModel((9, 16, 16), 2, latent_dim=6, hidden_dims=(8,))
    file, _ = save_for_env(tmp_path / "pix", env, model=model)
    wrapped = LatentObservationWrapper(env, file)
    obs, _ = wrapped.reset()
    with torch.no_grad():
        want = model.encode(torch.from_numpy(env._obs())[None])[0].numpy()
    np.testing.assert_array_equal(obs, want)
    with pytest.raises(ValueError, match="dtype float32 cannot stand for the checkpoint's uint8"):
        LatentObservationWrapper(FakeEnv(spaces.Box(0, 255, (9, 16, 16), np.float32)), file)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_observations(tmp_path: Path, bad: float) -> None:
    def obs_fn(t: int) -> np.ndarray:
        return np.array([0.1, bad if t >= 1 else 0.2, 0.3])

    space = spaces.Box(-np.inf, np.inf, (3,), np.float64)
    file, model = save_for_env(tmp_path / "nan", FakeEnv(space))
    strict = LatentObservationWrapper(FakeEnv(space, obs_fn=obs_fn), file)
    strict.reset()
    with pytest.raises(ValueError, match="observation contains NaN or inf.*check_finite=False"):
        strict.step(strict.action_space.sample())
    lenient = LatentObservationWrapper(FakeEnv(space, obs_fn=obs_fn), file, check_finite=False)
    lenient.reset()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # encoding it must not warn either
        z, *_ = lenient.step(lenient.action_space.sample())
    assert z.shape == (8,) and z.dtype == np.float32
    assert not np.isfinite(z).all()
    want = torch_latent(model, obs_fn(1))
    np.testing.assert_array_equal(np.isnan(z), np.isnan(want))
    assert_latent_close(np.nan_to_num(z), np.nan_to_num(want))


def test_loaded_checkpoint_is_recorded_as_a_path(fake_dict_env, dict_checkpoint) -> None:
    file, model = dict_checkpoint
    ckpt = load_checkpoint(file)
    env = LatentObservationWrapper(fake_dict_env, ckpt)
    assert env.checkpoint is ckpt
    assert env._saved_kwargs["ckpt"] == str(file)
    by_path = LatentObservationWrapper(fake_dict_env, file)
    assert by_path._saved_kwargs["ckpt"] == str(file)  # str, not Path: JSON-serialisable
    obs = dict_obs(fake_dict_env.observation_space, 0)
    np.testing.assert_array_equal(env.observation(obs), by_path.observation(obs))
    # A checkpoint built in memory (no file) works and is recorded as a (deep) copy.
    spec = ObservationSpec.from_space(fake_dict_env.observation_space)
    memory = Checkpoint(model=model, config={**ckpt.config, "observation": spec.to_dict()})
    in_memory = LatentObservationWrapper(fake_dict_env, memory)
    recorded = in_memory._saved_kwargs["ckpt"]
    assert isinstance(recorded, Checkpoint) and recorded.path is None
    assert_latent_close(in_memory.observation(obs), env.observation(obs))


def test_bad_arguments(fake_dict_env, dict_checkpoint, tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="no checkpoint at"):
        LatentObservationWrapper(fake_dict_env, tmp_path / "missing")
    vec = gym.make_vec("Pendulum-v1", num_envs=2)
    with pytest.raises(TypeError, match="LatentObservationWrapper needs a gymnasium.Env, got "
                                        "SyncVectorEnv; use LatentObservationVectorWrapper"):
        LatentObservationWrapper(vec, dict_checkpoint[0])
    with pytest.raises(TypeError, match="needs a gymnasium.vector.VectorEnv, got FakeEnv; use "
                                        "LatentObservationWrapper"):
        LatentObservationVectorWrapper(fake_dict_env, dict_checkpoint[0])
    vec.close()


@pytest.mark.filterwarnings("ignore:.*Box observation space m.* value is -?infinity")
@pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version")
@pytest.mark.filterwarnings("ignore:.*a symmetric and normalized")
@pytest.mark.filterwarnings("ignore:Your action space has dtype float64")
@pytest.mark.parametrize("env_id", ["Pendulum-v1", CARTPOLE])
def test_passes_gymnasium_and_sb3_env_checkers(tmp_path: Path, env_id: str) -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    raw = make_env(env_id, action_repeat=2)
    file, _ = save_for_env(tmp_path / "c", raw, env_id=env_id, action_repeat=2)
    env = LatentObservationWrapper(raw, load_checkpoint(file))
    # check_env rebuilds the env from env.spec (ckpt recorded as a path). Render checks are
    # skipped: they test the simulator's renderer, not the wrapper (and need pygame/GL).
    gym_check_env(env, skip_render_check=True)
    rebuilt = gym.make(env.spec)
    assert isinstance(rebuilt, LatentObservationWrapper)
    assert rebuilt.observation_space == env.observation_space
    sb3_check_env(LatentObservationWrapper(make_env(env_id, action_repeat=2), file))
    if env_id == "Pendulum-v1":
        gym.envs.registration.EnvSpec.from_json(env.spec.to_json())
    env.close()
    rebuilt.close()


def test_sb3_sac_learns_on_latents(tmp_path: Path) -> None:
    from stable_baselines3 import SAC

    file = make_pendulum_ckpt(tmp_path)
    env = LatentObservationWrapper(gym.make("Pendulum-v1"), file)
    agent = SAC("MlpPolicy", env, learning_starts=100, batch_size=32, seed=0, device="cpu",
                policy_kwargs={"net_arch": [32, 32]})
    agent.learn(total_timesteps=200)
    assert agent.num_timesteps == 200
    action, _ = agent.predict(env.reset(seed=1)[0], deterministic=True)
    assert env.action_space.contains(action)
    # Also builds on a dm_control env (Dict observations become a Box of latents).
    dmc = make_env(CARTPOLE)
    dmc_file, _ = save_for_env(tmp_path / "dmc", dmc, env_id=CARTPOLE)
    SAC("MlpPolicy", LatentObservationWrapper(dmc, dmc_file), device="cpu")


# ---------------------------------------------------------------------------------------------
# LatentEncoder's numpy fast path for one observation


def test_single_observation_fast_path_matches_torch(tmp_path: Path) -> None:
    space = spaces.Box(-np.inf, np.inf, (24,), np.float64)
    torch.manual_seed(0)
    model = WorldModel((24,), 6)  # paper size: 512 x 512, latent 50
    with torch.no_grad():
        for p in model.momentum_encoder.parameters():
            p.add_(0.05 * torch.randn_like(p))
    file, _ = save_for_env(tmp_path / "big", FakeEnv(space, spaces.Box(-1, 1, (6,), np.float32)),
                           model=model)
    ckpt = load_checkpoint(file)
    online = LatentEncoder(ckpt, device="cpu")
    momentum = LatentEncoder(ckpt, encoder="momentum", device="cpu")
    rng = np.random.default_rng(0)
    obs = rng.normal(scale=[0.1] * 8 + [1.0] * 8 + [10.0] * 8, size=(32, 24))
    for enc, is_momentum in ((online, False), (momentum, True)):
        batch = enc(obs, batched=True)  # the torch path
        assert_latent_close(batch, torch_latent(ckpt.model, obs, momentum=is_momentum))
        for row, want in zip(obs, batch, strict=True):
            z = enc(row)
            assert z.shape == (50,) and z.dtype == np.float32
            assert_latent_close(z, want)
            assert_latent_close(enc.encode_tensor(row).numpy(), want)
    assert online._numpy_mlp is not None  # the fast path was taken

    # Weights are read at each call: an optimiser step and an EMA update are seen at once.
    opt = torch.optim.SGD(ckpt.model.encoder.parameters(), lr=0.1)
    ckpt.model.encode(torch.from_numpy(obs[:8]).float()).pow(2).sum().backward()
    opt.step()
    ckpt.model.update_momentum(0.5)
    for enc, is_momentum in ((online, False), (momentum, True)):
        assert_latent_close(enc(obs[0]), torch_latent(ckpt.model, obs[0], momentum=is_momentum))


def test_encoder_accepts_read_only_and_strided_arrays(tmp_path: Path) -> None:
    file, model = save_for_env(tmp_path / "ro", FakeEnv(spaces.Box(-1, 1, (3,))))
    enc = LatentEncoder(file, device="cpu")
    base = np.linspace(-1, 1, 6, dtype=np.float32)
    read_only = base[:3].copy()
    read_only.setflags(write=False)
    strided = base[::-2]  # negative stride, not contiguous
    batch = np.stack([base[:3], base[3:]])
    batch.setflags(write=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for obs in (read_only, strided):
            assert_latent_close(enc(obs), torch_latent(model, obs.copy()))
            assert_latent_close(enc.encode_tensor(obs).numpy(), torch_latent(model, obs.copy()))
        assert_latent_close(enc(batch, batched=True), torch_latent(model, batch.copy()))


# ---------------------------------------------------------------------------------------------
# Vector wrapper


def count_forward_calls(module: torch.nn.Module) -> list[int]:
    calls = [0]

    def hook(*_):
        calls[0] += 1

    module.register_forward_hook(hook)
    return calls


def test_vector_wrapper_on_make_vec_pendulum(tmp_path: Path) -> None:
    file = make_pendulum_ckpt(tmp_path)
    n = 4
    envs = LatentObservationVectorWrapper(gym.make_vec("Pendulum-v1", num_envs=n), file)
    raw = gym.make_vec("Pendulum-v1", num_envs=n)
    single = LatentObservationWrapper(gym.make("Pendulum-v1"), file)
    assert envs.single_observation_space == spaces.Box(-np.inf, np.inf, (8,), np.float32)
    assert envs.observation_space == batch_space(envs.single_observation_space, n)
    calls = count_forward_calls(envs.encoder.model.encoder)

    obs, _ = envs.reset(seed=0)
    raw_obs, _ = raw.reset(seed=0)
    assert calls[0] == 1
    rng = np.random.default_rng(0)
    for step in range(5):
        assert obs.shape == (n, 8) and obs.dtype == np.float32
        assert envs.observation_space.contains(obs)
        for i in range(n):
            assert_latent_close(obs[i], single.observation(raw_obs[i]))
        actions = rng.uniform(-2, 2, (n, 1)).astype(np.float32)
        obs, *_ = envs.step(actions)
        raw_obs, *_ = raw.step(actions)
        assert calls[0] == step + 2  # exactly one forward pass per batch
    envs.close()
    raw.close()


def test_vector_wrapper_on_sync_dm_control_dict_envs(tmp_path: Path) -> None:
    single_env = make_env(CARTPOLE)
    file, _ = save_for_env(tmp_path / "cp", single_env, env_id=CARTPOLE)
    n = 3
    envs = LatentObservationVectorWrapper(
        gym.vector.SyncVectorEnv([lambda: make_env(CARTPOLE)] * n), file)
    raw = gym.vector.SyncVectorEnv([lambda: make_env(CARTPOLE)] * n)
    assert isinstance(raw.single_observation_space, spaces.Dict)
    assert envs.observation_space == batch_space(envs.single_observation_space, n)
    single = LatentObservationWrapper(single_env, file)
    calls = count_forward_calls(envs.encoder.model.encoder)

    obs, _ = envs.reset(seed=3)
    raw_obs, _ = raw.reset(seed=3)
    for step in range(3):
        assert obs.shape == (n, 8) and envs.observation_space.contains(obs)
        for i in range(n):
            row = {k: v[i] for k, v in raw_obs.items()}
            assert_latent_close(obs[i], single.observation(row))
        actions = np.full((n, 1), 0.5 * (step - 1))
        obs, *_ = envs.step(actions)
        raw_obs, *_ = raw.step(actions)
    assert calls[0] == 4
    envs.close()
    raw.close()


def test_fast_path_elu_alpha_and_caller_arrays_untouched(tmp_path: Path) -> None:
    file, _ = save_for_env(tmp_path / "alpha", FakeEnv(spaces.Box(-1, 1, (3,))))
    ckpt = load_checkpoint(file)
    ckpt.model.encoder[1] = torch.nn.ELU(alpha=0.3)  # an ELU other than the default
    enc = LatentEncoder(ckpt, device="cpu")
    rng = np.random.default_rng(1)
    for _ in range(20):
        obs = rng.normal(scale=3.0, size=3).astype(np.float32)
        before = obs.copy()
        assert_latent_close(enc(obs), torch_latent(ckpt.model, obs))
        np.testing.assert_array_equal(obs, before)
    assert enc._numpy_mlp is not None


def test_fast_path_sees_replaced_parameters_and_memory(tmp_path: Path) -> None:
    file, _ = save_for_env(tmp_path / "swap", FakeEnv(spaces.Box(-1, 1, (3,))))
    ckpt = load_checkpoint(file)
    enc = LatentEncoder(ckpt, device="cpu")
    obs = np.array([0.3, -0.2, 0.9], dtype=np.float32)
    assert_latent_close(enc(obs), torch_latent(ckpt.model, obs))
    first = ckpt.model.encoder[0]
    # a new Parameter object in the layer
    first.weight = torch.nn.Parameter(torch.randn_like(first.weight))
    assert_latent_close(enc(obs), torch_latent(ckpt.model, obs))
    # the same Parameter, its data moved to new memory (as Module.to(...) may do)
    first.bias.data = torch.randn_like(first.bias)
    assert_latent_close(enc(obs), torch_latent(ckpt.model, obs))
    # a layer that numpy cannot run: the torch path takes over
    elu = ckpt.model.encoder[1]
    ckpt.model.encoder[1] = torch.nn.Tanh()
    assert_latent_close(enc(obs), torch_latent(ckpt.model, obs))
    assert enc._numpy_mlp is None
    ckpt.model.encoder[1] = elu  # and back: the numpy path again
    assert_latent_close(enc(obs), torch_latent(ckpt.model, obs))
    assert enc._numpy_mlp is not None
