"""The Stable-Baselines3 integration: the encoder as a features extractor; the VecEnv wrapper."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import DummyVecEnv

from conftest import FakeEnv, dict_obs, dict_space, save_for_env
from latentwrap import LatentObservationWrapper, load_checkpoint
from latentwrap.encoder import LatentEncoder
from latentwrap.sb3 import (
    LatentFeaturesExtractor,
    LatentVecEnvWrapper,
    ScalarEntriesAsVectors,
    latent_policy_kwargs,
)

torch.set_num_threads(1)

# Small SAC networks: these tests check plumbing, not learning.
SMALL = {"net_arch": [32, 32]}


def sac(env, ckpt, *, fine_tune: bool = False, policy: str = "MultiInputPolicy", **kw) -> SAC:
    kwargs = {**latent_policy_kwargs(ckpt, fine_tune=fine_tune), **SMALL}
    return SAC(policy, env, policy_kwargs=kwargs, learning_starts=100, batch_size=32, seed=0,
               device="cpu", **kw)


def extractors(agent: SAC) -> dict[str, LatentFeaturesExtractor]:
    return {"actor": agent.actor.features_extractor,
            "critic": agent.critic.features_extractor,
            "critic_target": agent.critic_target.features_extractor}


def encoder_state(extractor: LatentFeaturesExtractor) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in extractor.encoder.state_dict().items()}


@pytest.fixture
def raw_dict_env() -> FakeEnv:
    """Walker-like Dict observations in a non-alphabetical key order, with a scalar entry."""
    return FakeEnv(dict_space(), episode_length=50, end="truncated")


@pytest.fixture
def dict_env(raw_dict_env: FakeEnv) -> ScalarEntriesAsVectors:
    """The same, with the scalar entry reshaped to (1,) for SB3's Dict replay buffer."""
    return ScalarEntriesAsVectors(raw_dict_env)


@pytest.fixture
def dict_ckpt(tmp_path: Path, raw_dict_env: FakeEnv) -> Path:
    """A checkpoint of the raw env (scalar entry of shape ())."""
    return save_for_env(tmp_path / "dict", raw_dict_env)[0]


def pendulum(max_steps: int = 200) -> gym.Env:
    return gym.make("Pendulum-v1", max_episode_steps=max_steps)


@pytest.fixture
def box_ckpt(tmp_path: Path) -> Path:
    return save_for_env(tmp_path / "box", pendulum())[0]


# ---------------------------------------------------------------------------- features extractor
def test_extractor_equals_the_latent_encoder_on_dict_observations(dict_env, dict_ckpt) -> None:
    agent = sac(dict_env, dict_ckpt)
    venv = agent.get_env()
    obs = venv.reset()
    for _ in range(3):
        obs, *_ = venv.step(np.stack([dict_env.action_space.sample()]))
    tensors, _ = agent.policy.obs_to_tensor(obs)
    for extractor in extractors(agent).values():
        with torch.no_grad():
            got = agent.actor.extract_features(tensors, extractor).numpy()
        want = LatentEncoder(dict_ckpt, device="cpu")(obs, batched=True)
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
        assert extractor.features_dim == 8


def test_extractor_flattens_in_the_checkpoints_key_order(raw_dict_env, dict_ckpt) -> None:
    # The same space listed in another order: SB3 hands a dict in its own order.
    space = raw_dict_env.observation_space
    reordered = spaces.Dict({k: space[k] for k in sorted(space.spaces)})
    assert list(reordered.spaces) != list(space.spaces)
    extractor = LatentFeaturesExtractor(reordered, dict_ckpt)
    obs = raw_dict_env.reset(seed=0)[0]
    batch = {k: torch.as_tensor(np.asarray(obs[k])[None], dtype=torch.float32)
             for k in reordered.spaces}
    np.testing.assert_allclose(extractor(batch).numpy()[0],
                               LatentEncoder(dict_ckpt, device="cpu")(obs), rtol=1e-5, atol=1e-6)


def test_extractor_on_box_observations_and_mlp_policy(box_ckpt) -> None:
    env = pendulum()
    agent = sac(env, box_ckpt, policy="MlpPolicy")
    obs, _ = env.reset(seed=0)
    tensor, _ = agent.policy.obs_to_tensor(obs)
    with torch.no_grad():
        got = agent.actor.features_extractor(tensor).numpy()[0]
    np.testing.assert_allclose(got, LatentEncoder(box_ckpt, device="cpu")(obs), rtol=1e-5,
                               atol=1e-6)


def test_dict_space_needs_multi_input_policy(dict_env, dict_ckpt) -> None:
    with pytest.raises(ValueError, match="MultiInputPolicy"):
        sac(dict_env, dict_ckpt, policy="MlpPolicy")


def test_scalar_entries_as_vectors(raw_dict_env, dict_ckpt) -> None:
    env = ScalarEntriesAsVectors(raw_dict_env)
    assert list(env.observation_space.spaces) == list(raw_dict_env.observation_space.spaces)
    assert env.observation_space["height"].shape == (1,)
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space
    raw, _ = raw_dict_env.reset(seed=0)
    encode = LatentEncoder(dict_ckpt, device="cpu")
    np.testing.assert_array_equal(encode(obs), encode(raw))
    with pytest.raises(TypeError, match="needs a Dict observation space"):
        ScalarEntriesAsVectors(pendulum())


def test_frozen_encoder_stays_bit_identical_through_sac_learn(dict_env, dict_ckpt) -> None:
    agent = sac(dict_env, dict_ckpt)
    ckpt_encoder = load_checkpoint(dict_ckpt).model.encoder.state_dict()
    before = {name: encoder_state(e) for name, e in extractors(agent).items()}
    optimised = {id(p) for o in (agent.actor.optimizer, agent.critic.optimizer)
                 for g in o.param_groups for p in g["params"]}
    for e in extractors(agent).values():
        assert list(e.parameters()) == []
        assert all(not t.requires_grad for t in e.encoder.state_dict().values())
        assert not any(id(t) in optimised for t in e.encoder.state_dict().values())
    actor_head = [p.detach().clone() for p in agent.actor.mu.parameters()]

    agent.learn(300)

    assert agent.num_timesteps == 300 and agent._n_updates > 0
    for name, e in extractors(agent).items():
        for key, value in encoder_state(e).items():
            assert torch.equal(value, before[name][key]), (name, key)
            assert torch.equal(value, ckpt_encoder[key]), (name, key)
    # the rest of the policy did learn
    assert any(not torch.equal(p, q) for p, q in zip(agent.actor.mu.parameters(), actor_head,
                                                     strict=True))


def test_fine_tuned_encoder_trains(dict_env, dict_ckpt) -> None:
    agent = sac(dict_env, dict_ckpt, fine_tune=True)
    before = {name: encoder_state(e) for name, e in extractors(agent).items()}
    actor_params = {id(p) for g in agent.actor.optimizer.param_groups for p in g["params"]}
    critic_params = {id(p) for g in agent.critic.optimizer.param_groups for p in g["params"]}
    for e in extractors(agent).values():
        params = list(e.parameters())
        assert params and all(p.requires_grad for p in params)
    assert all(id(p) in actor_params for p in agent.actor.features_extractor.parameters())
    assert all(id(p) in critic_params for p in agent.critic.features_extractor.parameters())

    agent.learn(300)

    for name, e in extractors(agent).items():
        after = encoder_state(e)
        assert any(not torch.equal(after[k], before[name][k]) for k in after), name
    # share_features_extractor=False: actor and critic train their own copies
    actor, critic = (encoder_state(agent.actor.features_extractor),
                     encoder_state(agent.critic.features_extractor))
    assert any(not torch.equal(actor[k], critic[k]) for k in actor)


def test_fine_tuned_momentum_encoder_is_trainable(box_ckpt) -> None:
    extractor = LatentFeaturesExtractor(pendulum().observation_space, box_ckpt, fine_tune=True,
                                        encoder="momentum")
    assert all(p.requires_grad for p in extractor.parameters())
    model = load_checkpoint(box_ckpt).model
    x = torch.randn(5, 3)
    with torch.no_grad():
        want = model.encode(x, momentum=True)
    torch.testing.assert_close(extractor(x).detach(), want)
    extractor(x).sum().backward()
    assert all(p.grad is not None for p in extractor.parameters())


def test_frozen_agent_saves_and_loads(tmp_path, box_ckpt) -> None:
    agent = sac(pendulum(), box_ckpt, policy="MlpPolicy")
    agent.save(tmp_path / "agent")
    loaded = SAC.load(tmp_path / "agent", device="cpu")
    for name, e in extractors(loaded).items():
        original = encoder_state(extractors(agent)[name])
        assert all(torch.equal(v, original[k]) for k, v in encoder_state(e).items())


def test_pixel_checkpoint_takes_raw_frames(tmp_path) -> None:
    space = spaces.Box(0, 255, (6, 16, 16), np.uint8)
    env = FakeEnv(space, episode_length=20)
    ckpt = save_for_env(tmp_path / "pix", env)[0]
    kwargs = latent_policy_kwargs(ckpt)
    assert kwargs["normalize_images"] is False
    agent = SAC("CnnPolicy", env, policy_kwargs={**kwargs, **SMALL}, buffer_size=100,
                device="cpu")
    obs, _ = env.reset(seed=0)
    tensor, _ = agent.policy.obs_to_tensor(obs)
    with torch.no_grad():
        got = agent.actor.extract_features(tensor, agent.actor.features_extractor).numpy()[0]
    np.testing.assert_allclose(got, LatentEncoder(ckpt, device="cpu")(obs), rtol=1e-5, atol=1e-5)


def test_extractor_refuses_bad_arguments(dict_env, dict_ckpt, box_ckpt) -> None:
    with pytest.raises(ValueError, match=r"LatentFeaturesExtractor: observation shape \(4,\) "
                                         r"differs from the checkpoint's \(3,\)"):
        LatentFeaturesExtractor(spaces.Box(-1, 1, (4,)), box_ckpt)
    with pytest.raises(TypeError, match="expects a Dict observation"):
        LatentFeaturesExtractor(spaces.Box(-1, 1, (8,)), dict_ckpt)
    with pytest.raises(ValueError, match="Dict observation keys differ"):
        LatentFeaturesExtractor(dict_space((("velocity", (3,)), ("height", ()))), dict_ckpt)
    with pytest.raises(TypeError, match="fine_tune must be a bool"):
        LatentFeaturesExtractor(dict_env.observation_space, dict_ckpt, fine_tune="yes")
    with pytest.raises(ValueError, match="encoder must be 'online' or 'momentum'"):
        latent_policy_kwargs(dict_ckpt, encoder="target")
    with pytest.raises(TypeError, match="checkpoint path or a latentwrap Checkpoint"):
        LatentFeaturesExtractor(dict_env.observation_space, 3)
    with pytest.raises(FileNotFoundError, match="no checkpoint at"):
        latent_policy_kwargs(dict_ckpt.parent / "missing")
    # through SB3: a mismatched env fails when the policy is built
    with pytest.raises(ValueError, match="differs from the checkpoint's"):
        sac(FakeEnv(spaces.Box(-1, 1, (4,), np.float32)), box_ckpt, policy="MlpPolicy")


# ------------------------------------------------------------------------------- VecEnv wrapper
def counting_hook(wrapper: LatentVecEnvWrapper) -> list[int]:
    """Batch sizes of every forward pass through the wrapper's encoder."""
    sizes: list[int] = []
    wrapper.encoder.model.encoder.register_forward_hook(
        lambda module, args, out: sizes.append(args[0].shape[0])
    )
    return sizes


def test_vec_wrapper_one_forward_pass_per_step_and_single_env_latents(box_ckpt) -> None:
    n, length = 2, 5
    raw = DummyVecEnv([lambda: pendulum(length)] * n)
    raw_twin = DummyVecEnv([lambda: pendulum(length)] * n)
    wrapped = LatentVecEnvWrapper(raw, box_ckpt, device="cpu")
    single = LatentObservationWrapper(pendulum(), box_ckpt, device="cpu")
    assert wrapped.observation_space == spaces.Box(-np.inf, np.inf, (8,), np.float32)
    sizes = counting_hook(wrapped)
    wrapped.seed(3)
    raw_twin.seed(3)
    z = wrapped.reset()
    raw_obs = raw_twin.reset()
    assert sizes == [n] and z.shape == (n, 8) and z.dtype == np.float32
    np.testing.assert_allclose(z, np.stack([single.observation(o) for o in raw_obs]), atol=1e-6)

    rng = np.random.default_rng(0)
    ended = 0
    for t in range(2 * length + 1):
        actions = rng.uniform(-2, 2, (n, 1)).astype(np.float32)
        z, rewards, dones, infos = wrapped.step(actions)
        raw_obs, raw_rewards, raw_dones, raw_infos = raw_twin.step(actions)
        np.testing.assert_array_equal(rewards, raw_rewards)
        np.testing.assert_array_equal(dones, raw_dones)
        np.testing.assert_allclose(z, np.stack([single.observation(o) for o in raw_obs]),
                                   atol=1e-6)
        for i in range(n):
            if dones[i]:  # TimeLimit of 5: the terminal observation is a latent too
                ended += 1
                term = infos[i]["terminal_observation"]
                assert term.shape == (8,) and term.dtype == np.float32
                raw_term = raw_infos[i]["terminal_observation"]
                np.testing.assert_allclose(term, single.observation(raw_term), atol=1e-6)
                assert infos[i]["TimeLimit.truncated"]
        # one forward pass per step, the terminal observations in the same batch
        assert len(sizes) == t + 2 and sizes[-1] == n + int(dones.sum())
    assert ended == 2 * n


def test_vec_wrapper_on_dict_observations(dict_ckpt) -> None:
    space = dict_space()
    wrapped = LatentVecEnvWrapper(
        DummyVecEnv([lambda: FakeEnv(space, episode_length=3, end="truncated")] * 2),
        dict_ckpt, device="cpu")
    sizes = counting_hook(wrapped)
    encode = LatentEncoder(dict_ckpt, device="cpu")
    wrapped.reset()
    for _ in range(3):
        z, _, dones, infos = wrapped.step(np.zeros((2, 2), np.float32))
    # both episodes ended: 2 observations + 2 terminal observations in one pass
    assert dones.all() and sizes[-1] == 4
    for info in infos:
        np.testing.assert_allclose(info["terminal_observation"], encode(dict_obs(space, 3)),
                                   atol=1e-6)
    np.testing.assert_allclose(z, np.stack([encode(dict_obs(space, 0))] * 2), atol=1e-6)


def test_vec_wrapper_trains_sac_with_two_envs(box_ckpt) -> None:
    wrapped = LatentVecEnvWrapper(DummyVecEnv([lambda: pendulum(20)] * 2), box_ckpt,
                                  device="cpu")
    agent = SAC("MlpPolicy", wrapped, policy_kwargs=SMALL, learning_starts=40, batch_size=32,
                seed=0, device="cpu")
    agent.learn(120)
    buffer = agent.replay_buffer
    assert buffer.observations.shape[1:] == (2, 8)
    stored = buffer.next_observations[: buffer.pos]
    dones = buffer.dones[: buffer.pos].astype(bool)
    assert dones.any() and np.isfinite(stored).all()
    actions, _ = agent.predict(wrapped.reset(), deterministic=True)
    assert actions.shape == (2, 1)


def test_vec_wrapper_refuses_bad_arguments(box_ckpt, dict_ckpt) -> None:
    with pytest.raises(TypeError, match="needs a stable_baselines3 VecEnv.*DummyVecEnv"):
        LatentVecEnvWrapper(pendulum(), box_ckpt)
    with pytest.raises(TypeError, match="LatentObservationVectorWrapper"):
        LatentVecEnvWrapper(gym.make_vec("Pendulum-v1", num_envs=1), box_ckpt)
    five = DummyVecEnv([lambda: FakeEnv(spaces.Box(-1, 1, (5,), np.float32))])
    with pytest.raises(ValueError, match=r"LatentVecEnvWrapper: observation shape \(5,\)"):
        LatentVecEnvWrapper(five, box_ckpt)
    with pytest.raises(TypeError, match="expects a Dict observation"):
        LatentVecEnvWrapper(DummyVecEnv([pendulum]), dict_ckpt)
    with pytest.raises(ValueError, match="encoder must be"):
        LatentVecEnvWrapper(DummyVecEnv([pendulum]), box_ckpt, encoder="ema")


def test_sac_on_a_dm_control_dict_env(tmp_path) -> None:
    from latentwrap import make_env

    env = make_env("dm_control/cartpole-swingup-v0", action_repeat=2)
    assert isinstance(env.observation_space, spaces.Dict)
    ckpt = save_for_env(tmp_path / "cartpole", env, env_id="dm_control/cartpole-swingup-v0",
                        action_repeat=2)[0]
    agent = SAC("MultiInputPolicy", env, policy_kwargs={**latent_policy_kwargs(ckpt), **SMALL},
                learning_starts=32, batch_size=16, seed=0, device="cpu")
    agent.learn(64)
    obs, _ = env.reset(seed=0)
    tensor, _ = agent.policy.obs_to_tensor(obs)
    with torch.no_grad():
        got = agent.actor.features_extractor(tensor).numpy()[0]
    np.testing.assert_allclose(got, LatentEncoder(ckpt, device="cpu")(obs), rtol=1e-5, atol=1e-6)
