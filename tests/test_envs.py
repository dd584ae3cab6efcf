"""Observation specs and Dict flattening, action repeat, and building envs from checkpoints."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from conftest import FakeEnv, dict_obs, dict_space, save_for_env
from latentwrap import CountedRepeatAction, ObservationSpec, load_checkpoint, make_env
from latentwrap.device import resolve_device
from latentwrap.envs.make import make_env_from_checkpoint
from latentwrap.validation import check_box_actions

CARTPOLE = "dm_control/cartpole-swingup-v0"
WALKER_LIKE = (("orientations", (14,)), ("height", ()), ("velocity", (9,)))


# ---------------------------------------------------------------------------------------------
# ObservationSpec


def test_dict_spec_keeps_the_spaces_order_and_flattens_scalars() -> None:
    space = dict_space(WALKER_LIKE)  # dm_control's own order, not alphabetical
    assert list(space) == ["orientations", "height", "velocity"]
    spec = ObservationSpec.from_space(space)
    assert spec.keys == ("orientations", "height", "velocity")
    assert spec.shape == (24,)
    assert spec.key_shapes == {"orientations": (14,), "height": (), "velocity": (9,)}
    assert spec.dtype == "float64" and not spec.pixels

    obs = {"velocity": np.arange(9.0) + 100, "height": np.float64(1.5),
           "orientations": np.arange(14.0)}
    flat = spec.flatten(obs)
    assert flat.dtype == np.float32 and flat.shape == (24,)
    np.testing.assert_array_equal(flat, np.concatenate([np.arange(14.0), [1.5],
                                                        np.arange(9.0) + 100]))
    # A 0-d array and a Python float work alike for the scalar entry.
    np.testing.assert_array_equal(spec.flatten({**obs, "height": np.array(1.5)}), flat)
    np.testing.assert_array_equal(spec.flatten({**obs, "height": 1.5}), flat)


def test_sorted_dict_space_and_batched_flatten() -> None:
    space = spaces.Dict({"b": spaces.Box(-1, 1, (2, 2)), "a": spaces.Box(-1, 1, ())})
    assert list(space) == ["a", "b"]  # gymnasium sorted the plain dict
    spec = ObservationSpec.from_space(space)
    assert spec.keys == ("a", "b") and spec.shape == (5,) and spec.dtype == "float32"
    batch = {"a": np.array([1.0, 2.0, 3.0]), "b": np.arange(12.0).reshape(3, 2, 2)}
    flat = spec.flatten(batch, batched=True)
    assert flat.shape == (3, 5) and flat.dtype == np.float32
    for i in range(3):
        np.testing.assert_array_equal(flat[i], spec.flatten({"a": batch["a"][i],
                                                             "b": batch["b"][i]}))


def test_box_spec_and_flatten() -> None:
    spec = ObservationSpec.from_space(spaces.Box(-1, 1, (3,), np.float64))
    assert spec == ObservationSpec((3,), "float64")
    assert spec.keys is None and spec.key_shapes == {}
    out = spec.flatten(np.array([1.0, 2.0, 3.0]))
    assert out.dtype == np.float32 and out.tolist() == [1.0, 2.0, 3.0]
    assert spec.flatten(np.zeros((4, 3)), batched=True).shape == (4, 3)
    with pytest.raises(ValueError, match=r"observation has shape \(4,\), expected \(3,\)"):
        spec.flatten(np.zeros(4))
    with pytest.raises(ValueError, match=r"observation has shape \(4, 2\), expected \(4, 3\)"):
        spec.flatten(np.zeros((4, 2)), batched=True)
    pixels = ObservationSpec.from_space(spaces.Box(0, 255, (9, 8, 8), np.uint8))
    assert pixels.pixels and pixels.flatten(np.full((9, 8, 8), 7, np.uint8)).dtype == np.uint8


def test_flatten_rejects_entries_of_the_wrong_size() -> None:
    spec = ObservationSpec.from_space(dict_space(WALKER_LIKE))
    obs = {"orientations": np.zeros(14), "height": 0.0, "velocity": np.zeros(9)}
    with pytest.raises(ValueError, match=r"flattens to shape \(25,\), expected \(24,\); entry "
                                         r"shapes are .*'velocity': \(10,\)"):
        spec.flatten({**obs, "velocity": np.zeros(10)})
    batch = {"orientations": np.zeros((2, 14)), "height": np.zeros(2),
             "velocity": np.zeros((2, 8))}
    with pytest.raises(ValueError, match=r"flattens to shape \(2, 23\), expected \(2, 24\)"):
        spec.flatten(batch, batched=True)
    with pytest.raises(TypeError, match="expected a dict observation with keys"):
        spec.flatten(np.zeros(24))


def test_spec_json_round_trip() -> None:
    spec = ObservationSpec.from_space(dict_space(WALKER_LIKE))
    again = ObservationSpec.from_dict(json.loads(json.dumps(spec.to_dict())))
    assert again == spec and again.keys == spec.keys
    box = ObservationSpec.from_space(spaces.Box(0, 255, (9, 64, 64), np.uint8))
    assert ObservationSpec.from_dict(json.loads(json.dumps(box.to_dict()))) == box


def test_from_space_rejects_other_spaces() -> None:
    with pytest.raises(TypeError, match=r"observations must be a Box or a Dict of Boxes, got "
                                        r"Discrete\(4\).*FlattenObservation"):
        ObservationSpec.from_space(spaces.Discrete(4))
    with pytest.raises(TypeError, match=r"Dict observation entry 'k' must be a Box, got "
                                        r"Discrete\(2\)"):
        ObservationSpec.from_space(spaces.Dict({"k": spaces.Discrete(2)}))


def test_check_space_names_expected_and_actual() -> None:
    spec = ObservationSpec.from_space(dict_space(WALKER_LIKE))
    # Same keys in another order, and float32 instead of float64: fine.
    spec.check_space(dict_space(WALKER_LIKE[::-1], dtype=np.float32))
    with pytest.raises(ValueError, match=r"keys differ: the checkpoint expects \['height', "
                                         r"'orientations', 'velocity'\], the env gives "
                                         r"\['height', 'orientations', 'speed'\]"):
        spec.check_space(dict_space((("orientations", (14,)), ("height", ()), ("speed", (9,)))))
    with pytest.raises(ValueError, match=r"entry 'velocity' has shape \(8,\), the checkpoint "
                                         r"expects \(9,\)"):
        spec.check_space(dict_space((("orientations", (14,)), ("height", ()),
                                     ("velocity", (8,)))))
    with pytest.raises(TypeError, match="expects a Dict observation with keys"):
        spec.check_space(spaces.Box(-1, 1, (24,)))
    mixed = spaces.Dict({"orientations": spaces.Box(-1, 1, (14,)), "height": spaces.Discrete(3),
                         "velocity": spaces.Box(-1, 1, (9,))})
    with pytest.raises(TypeError, match="entry 'height' must be a Box"):
        spec.check_space(mixed)
    box = ObservationSpec((3,), "float32")
    with pytest.raises(ValueError, match=r"observation shape \(4,\) differs from the "
                                         r"checkpoint's \(3,\)"):
        box.check_space(spaces.Box(-1, 1, (4,)))
    with pytest.raises(ValueError, match="dtype uint8 cannot stand for the checkpoint's float32"):
        box.check_space(spaces.Box(0, 255, (3,), np.uint8))
    with pytest.raises(TypeError, match="expects a Box observation"):
        box.check_space(dict_space())


# ---------------------------------------------------------------------------------------------
# CountedRepeatAction


def test_action_repeat_sums_rewards() -> None:
    inner = FakeEnv(dict_space(), episode_length=100)
    env = CountedRepeatAction(inner, 3)
    env.reset(seed=0)
    action = np.array([0.5, -0.5], np.float32)
    obs, reward, terminated, truncated, info = env.step(action)
    assert inner.total_steps == 3
    assert reward == 1.0 + 2.0 + 3.0  # FakeEnv's reward is the step number
    assert not terminated and not truncated and info == {"t": 3, "env_steps": 3}
    np.testing.assert_array_equal(obs["velocity"], dict_obs(inner.observation_space, 3)["velocity"])
    assert all(a is action for a in inner.actions)  # the same action each time
    _, reward, *_ = env.step(action)
    assert reward == 4.0 + 5.0 + 6.0 and inner.total_steps == 6


@pytest.mark.parametrize("end", ["terminated", "truncated"])
def test_action_repeat_stops_at_the_end_of_an_episode(end: str) -> None:
    inner = FakeEnv(dict_space(), episode_length=5, end=end)
    env = CountedRepeatAction(inner, 4)
    env.reset()
    _, reward, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
    assert (reward, terminated, truncated) == (10.0, False, False)
    _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
    assert inner.total_steps == 5  # stopped after 1 of 4 repeats, not 8 steps
    assert reward == 5.0 and info == {"t": 5, "env_steps": 1}
    assert (terminated, truncated) == (end == "terminated", end == "truncated")


def test_action_repeat_refuses_discrete_actions_and_bad_repeats() -> None:
    discrete = FakeEnv(dict_space(), spaces.Discrete(3))
    with pytest.raises(TypeError, match=r"CountedRepeatAction needs a continuous Box action space, "
                                        r"got Discrete\(3\)"):
        CountedRepeatAction(discrete, 2)
    unbounded = FakeEnv(dict_space(), spaces.Box(-np.inf, np.inf, (2,)))
    with pytest.raises(ValueError,
                       match="CountedRepeatAction needs finite action bounds.*ClipAction"):
        CountedRepeatAction(unbounded, 2)
    for bad in (0, -1):
        with pytest.raises(ValueError, match=f"num_repeats must be an integer >= 1, got {bad}"):
            CountedRepeatAction(FakeEnv(), bad)
    for bad in (2.0, "2", True):
        with pytest.raises(TypeError, match="num_repeats must be an integer >= 1, got"):
            CountedRepeatAction(FakeEnv(), bad)
    assert CountedRepeatAction(FakeEnv(), np.int64(2)).repeat == 2


def test_check_box_actions() -> None:
    box = spaces.Box(-1, 1, (2,))
    assert check_box_actions(box, "x") is box
    with pytest.raises(TypeError, match=r"planner needs a continuous Box action space, got "
                                        r"MultiBinary\(2\)"):
        check_box_actions(spaces.MultiBinary(2), "planner")


def test_resolve_device() -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    want = "cuda" if torch.cuda.is_available() else "cpu"
    assert resolve_device("auto").type == want
    assert resolve_device(torch.device("cpu")) == torch.device("cpu")


# ---------------------------------------------------------------------------------------------
# make_env / make_env_from_checkpoint


def test_make_env_dm_control_gives_dict_observations() -> None:
    env = make_env(CARTPOLE, action_repeat=2)
    try:
        assert isinstance(env, CountedRepeatAction) and env.repeat == 2
        assert isinstance(env.observation_space, spaces.Dict)
        assert {k: s.shape for k, s in env.observation_space.spaces.items()} == {
            "position": (3,), "velocity": (2,)}
        assert all(s.dtype == np.float64 for s in env.observation_space.spaces.values())
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs)
        assert ObservationSpec.from_space(env.observation_space).flatten(obs).shape == (5,)
        # The action repeat is part of the env's spec, so gym.make(spec) rebuilds it too.
        rebuilt = gym.make(env.spec)
        assert isinstance(rebuilt, CountedRepeatAction) and rebuilt.repeat == 2
        rebuilt.close()
    finally:
        env.close()


def test_make_env_without_repeat_and_with_kwargs() -> None:
    env = make_env("Pendulum-v1", g=3.0)
    assert not isinstance(env, CountedRepeatAction) and env.unwrapped.g == 3.0
    with pytest.raises(TypeError, match=r"env 'CartPole-v1' needs a continuous Box action "
                                        r"space, got Discrete\(2\)"):
        make_env("CartPole-v1")
    with pytest.raises(ValueError, match="repeat must be an integer >= 1, got 0"):
        make_env("Pendulum-v1", action_repeat=0)


def test_make_env_from_checkpoint_rebuilds_id_repeat_and_kwargs(tmp_path: Path) -> None:
    env = make_env(CARTPOLE)
    file, _ = save_for_env(tmp_path / "cp", env, env_id=CARTPOLE, action_repeat=4)
    for ckpt in (file.parent, str(file), load_checkpoint(file)):
        rebuilt = make_env_from_checkpoint(ckpt)
        assert isinstance(rebuilt, CountedRepeatAction) and rebuilt.repeat == 4
        assert rebuilt.spec.id == CARTPOLE
        assert rebuilt.observation_space == env.observation_space
        rebuilt.close()
    env.close()

    pendulum = gym.make("Pendulum-v1")
    file, _ = save_for_env(tmp_path / "pend", pendulum, env_id="Pendulum-v1",
                           env_kwargs={"g": 4.0})
    rebuilt = make_env_from_checkpoint(file)
    assert not isinstance(rebuilt, CountedRepeatAction) and rebuilt.unwrapped.g == 4.0
    # Caller kwargs win over the recorded ones.
    assert make_env_from_checkpoint(file, g=5.0).unwrapped.g == 5.0


def test_make_env_from_checkpoint_needs_an_env_id(tmp_path: Path) -> None:
    file, _ = save_for_env(tmp_path / "noid", FakeEnv())
    with pytest.raises(ValueError, match="this checkpoint records no env id; build the env "
                                         "yourself"):
        make_env_from_checkpoint(file)


def test_real_walker_height_is_a_scalar_entry() -> None:
    env = make_env("dm_control/walker-walk-v0")
    try:
        space = env.observation_space
        assert space["height"].shape == ()
        spec = ObservationSpec.from_space(space)
        assert spec.shape == (24,) and spec.key_shapes["height"] == ()
        obs, _ = env.reset(seed=0)
        flat = spec.flatten(obs)
        i = spec.keys.index("height")
        start = sum(int(np.prod(spec.key_shapes[k])) for k in spec.keys[:i])
        assert flat[start] == np.float32(obs["height"])
    finally:
        env.close()
