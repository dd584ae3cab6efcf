"""Tests for pretrain.data.buffer on hand-made episodes whose observations encode
(episode, step)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from pretrain.data.buffer import Batch, ReplayBuffer

OBS_DIM = 2
ACTION_DIM = 3


def code(episode: int, step: int) -> float:
    """Value filled into the observation ``o_step`` of ``episode``."""
    return 1000.0 * episode + step


def reward_of(episode: int, step: int) -> float:
    """Reward of transition ``step`` of ``episode`` (distinct per transition)."""
    return 1.0 + step + 0.01 * episode


def fill(
    buffer: ReplayBuffer,
    lengths: list[int],
    ends: list[str] | None = None,
    first_episode: int = 0,
) -> None:
    """Adds episodes of the given lengths; ``ends[i]`` in {"truncated", "terminated", "both",
    "open"} says how episode ``i`` ends (default truncated)."""
    ends = ends or ["truncated"] * len(lengths)
    for i, (length, end) in enumerate(zip(lengths, ends, strict=True)):
        e = first_episode + i
        buffer.start_episode(np.full((OBS_DIM,), code(e, 0), dtype=np.float32))
        for step in range(length):
            last = step == length - 1
            buffer.add(
                np.full((ACTION_DIM,), code(e, step) + 0.5, dtype=np.float32),
                reward_of(e, step),
                np.full((OBS_DIM,), code(e, step + 1), dtype=np.float32),
                terminated=last and end in ("terminated", "both"),
                truncated=last and end in ("truncated", "both"),
            )


def expected(
    lengths: list[int], ends: list[str], episode: int, step: int, horizon: int, n: int, gamma: float
) -> dict[str, np.ndarray | float]:
    """Reference window and n-step return for the start (episode, step), written plainly."""
    length = lengths[episode]
    left = length - step
    obs = [code(episode, min(step + h, length)) for h in range(horizon + 1)]
    actions = [code(episode, min(step + h, length - 1)) + 0.5 for h in range(horizon)]
    rewards = [reward_of(episode, min(step + h, length - 1)) for h in range(horizon)]
    mask = [1.0 if h < left else 0.0 for h in range(horizon)]
    k = min(n, left)
    nstep_reward = sum(gamma**h * reward_of(episode, step + h) for h in range(k))
    terminal = ends[episode] in ("terminated", "both") and k == left
    return {
        "obs": np.array(obs),
        "actions": np.array(actions),
        "rewards": np.array(rewards),
        "mask": np.array(mask),
        "nstep_reward": nstep_reward,
        "nstep_discount": 0.0 if terminal else gamma**k,
        "nstep_obs": code(episode, step + k),
    }


def decode(value: float) -> tuple[int, int]:
    return int(value) // 1000, int(value) % 1000


def column(batch: Batch, b: int) -> dict[str, np.ndarray | float]:
    """Sample ``b`` of a state batch, one scalar per observation/action (they are constant)."""
    return {
        "obs": batch.obs[:, b, 0].double().numpy(),
        "actions": batch.actions[:, b, 0].double().numpy(),
        "rewards": batch.rewards[:, b].double().numpy(),
        "mask": batch.mask[:, b].double().numpy(),
        "nstep_reward": float(batch.nstep_reward[b]),
        "nstep_discount": float(batch.nstep_discount[b]),
        "nstep_obs": float(batch.nstep_obs[b, 0]),
    }


def assert_matches(got: dict, want: dict) -> None:
    for key in want:
        np.testing.assert_allclose(got[key], want[key], rtol=1e-5, atol=1e-5, err_msg=key)


def start_of(batch: Batch, episode: int, step: int) -> int:
    """Index of a sample starting at (episode, step); fails if none was drawn."""
    hits = (batch.obs[0, :, 0] == code(episode, step)).nonzero()
    assert len(hits) > 0, f"no sample starts at episode {episode} step {step}"
    return int(hits[0])


# ---------------------------------------------------------------------- windows and masks


@pytest.mark.parametrize(("horizon", "n_step"), [(5, 3), (2, 4), (1, 1), (4, 4)])
def test_every_sample_matches_reference(horizon: int, n_step: int) -> None:
    lengths = [1, 2, 7, 3, 6]
    ends = ["truncated", "terminated", "both", "terminated", "open"]
    gamma = 0.9
    buffer = ReplayBuffer(
        (OBS_DIM,), ACTION_DIM, horizon=horizon, n_step=n_step, gamma=gamma, capacity=4
    )
    fill(buffer, lengths, ends)
    batch = buffer.sample(1000, generator=torch.Generator().manual_seed(1))

    assert batch.obs.shape == (horizon + 1, 1000, OBS_DIM)
    assert batch.actions.shape == (horizon, 1000, ACTION_DIM)
    assert batch.rewards.shape == batch.mask.shape == (horizon, 1000)
    assert batch.nstep_reward.shape == batch.nstep_discount.shape == (1000,)
    assert batch.nstep_obs.shape == (1000, OBS_DIM)
    for tensor in (batch.actions, batch.rewards, batch.mask, batch.nstep_reward):
        assert tensor.dtype == torch.float32
    starts = set()
    for b in range(1000):
        episode, step = decode(float(batch.obs[0, b, 0]))
        starts.add((episode, step))
        assert_matches(
            column(batch, b), expected(lengths, ends, episode, step, horizon, n_step, gamma)
        )
    # Every transition, the last ones of each episode included, can start a window.
    assert starts == {(e, s) for e, length in enumerate(lengths) for s in range(length)}


def test_windows_never_cross_episode_boundaries() -> None:
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM, horizon=5)
    fill(buffer, [2, 1, 4, 3])
    batch = buffer.sample(500, generator=torch.Generator().manual_seed(0))
    episodes = torch.div(batch.obs[..., 0], 1000, rounding_mode="floor")
    assert (episodes == episodes[0]).all()
    assert (torch.div(batch.actions[..., 0], 1000, rounding_mode="floor") == episodes[0]).all()
    assert (torch.div(batch.nstep_obs[:, 0], 1000, rounding_mode="floor") == episodes[0]).all()


def test_mask_near_episode_end() -> None:
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM, horizon=5)
    fill(buffer, [4])
    batch = buffer.sample(400, generator=torch.Generator().manual_seed(0))
    for step, want in [(0, [1, 1, 1, 1, 0]), (2, [1, 1, 0, 0, 0]), (3, [1, 0, 0, 0, 0])]:
        b = start_of(batch, 0, step)
        assert batch.mask[:, b].tolist() == want
        # Past the end the last observation is repeated, never anything else.
        assert batch.obs[:, b, 0].tolist()[-1] == code(0, 4)


# ---------------------------------------------------------------------- n-step returns by hand

# One episode of 6 transitions with rewards 1..6 (reward_of(0, s) = s + 1), gamma 0.5, n 3.


def six_step_buffer(end: str) -> Batch:
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM, horizon=5, n_step=3, gamma=0.5)
    fill(buffer, [6], [end])
    return buffer.sample(600, generator=torch.Generator().manual_seed(0))


def nstep_at(batch: Batch, step: int) -> tuple[float, float, float]:
    b = start_of(batch, 0, step)
    return (
        float(batch.nstep_reward[b]),
        float(batch.nstep_discount[b]),
        float(batch.nstep_obs[b, 0]),
    )


@pytest.mark.parametrize("end", ["truncated", "terminated", "both", "open"])
def test_nstep_mid_episode(end: str) -> None:
    # t = 1: k = 3, 2 + 0.5 * 3 + 0.25 * 4 = 4.5; the end is not within reach, so it bootstraps.
    assert nstep_at(six_step_buffer(end), 1) == pytest.approx((4.5, 0.125, code(0, 4)))


def test_nstep_near_truncated_end_bootstraps() -> None:
    batch = six_step_buffer("truncated")
    # t = 4: k = 2, 5 + 0.5 * 6 = 8, discount 0.5^2, bootstrap from the final observation.
    assert nstep_at(batch, 4) == pytest.approx((8.0, 0.25, code(0, 6)))
    assert nstep_at(batch, 5) == pytest.approx((6.0, 0.5, code(0, 6)))


def test_nstep_in_progress_episode_bootstraps() -> None:
    batch = six_step_buffer("open")
    assert nstep_at(batch, 4) == pytest.approx((8.0, 0.25, code(0, 6)))


@pytest.mark.parametrize("end", ["terminated", "both"])
def test_nstep_near_terminated_end_does_not_bootstrap(end: str) -> None:
    batch = six_step_buffer(end)
    assert nstep_at(batch, 4) == pytest.approx((8.0, 0.0, code(0, 6)))
    assert nstep_at(batch, 5) == pytest.approx((6.0, 0.0, code(0, 6)))
    # t = 3 reaches exactly the terminal step: 4 + 0.5 * 5 + 0.25 * 6 = 8, no bootstrap.
    assert nstep_at(batch, 3) == pytest.approx((8.0, 0.0, code(0, 6)))
    # t = 2 stops one short of it and bootstraps from o_5.
    assert nstep_at(batch, 2) == pytest.approx((3 + 2 + 1.25, 0.125, code(0, 5)))


# ---------------------------------------------------------------------- storage


def test_each_observation_stored_once() -> None:
    lengths = [4, 5, 6]
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM, horizon=5, capacity=2)
    fill(buffer, lengths)
    state = buffer.state_dict()
    assert len(buffer) == 15
    assert buffer.num_episodes == 3
    assert state["obs"].shape == (15 + 3, OBS_DIM)
    assert state["actions"].shape == (15, ACTION_DIM)
    want = [code(e, s) for e, length in enumerate(lengths) for s in range(length + 1)]
    assert state["obs"][:, 0].tolist() == want


def test_restarting_an_empty_episode_replaces_its_observation() -> None:
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM)
    fill(buffer, [2])
    buffer.start_episode(np.full(OBS_DIM, -1.0))
    assert buffer.num_episodes == 1
    fill(buffer, [3], first_episode=1)
    state = buffer.state_dict()
    assert state["obs"].shape[0] == 2 + 3 + 2
    assert -1.0 not in state["obs"][:, 0].tolist()
    assert buffer.num_episodes == 2


def test_growth_past_initial_capacity_keeps_data() -> None:
    lengths = [3, 1, 9, 20, 2, 15]
    ends = ["truncated", "terminated", "truncated", "both", "terminated", "open"]
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM, horizon=3, n_step=2, gamma=0.8, capacity=1)
    fill(buffer, lengths, ends)
    assert len(buffer) == sum(lengths)
    state = buffer.state_dict()
    assert state["actions"][:, 0].tolist() == [
        code(e, s) + 0.5 for e, length in enumerate(lengths) for s in range(length)
    ]
    batch = buffer.sample(300, generator=torch.Generator().manual_seed(3))
    for b in range(300):
        episode, step = decode(float(batch.obs[0, b, 0]))
        assert_matches(column(batch, b), expected(lengths, ends, episode, step, 3, 2, 0.8))


def test_pixels_stored_as_uint8() -> None:
    buffer = ReplayBuffer((3, 8, 8), 1, obs_dtype=torch.uint8)
    buffer.start_episode(np.full((3, 8, 8), 7, dtype=np.uint8))
    buffer.add(np.zeros(1), 0.0, np.full((3, 8, 8), 9, dtype=np.uint8), False, False)
    batch = buffer.sample(4)
    assert batch.obs.dtype == torch.uint8
    assert batch.obs[0].unique().tolist() == [7]
    assert batch.obs[1].unique().tolist() == [9]


# ---------------------------------------------------------------------- frame stacking


class CountingEnv(gym.Env):
    """Emits frames of shape (2, 1, 1) filled with ``100 * episode + step``."""

    observation_space = gym.spaces.Box(0, 255, (2, 1, 1), np.uint8)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self, lengths: list[int]) -> None:
        self.lengths = lengths
        self.episode = -1
        self.step_index = 0

    def frame(self) -> np.ndarray:
        return np.full((2, 1, 1), 100 * self.episode + self.step_index, dtype=np.uint8)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.episode += 1
        self.step_index = 0
        return self.frame(), {}

    def step(self, action):
        self.step_index += 1
        done = self.step_index == self.lengths[self.episode]
        return self.frame(), 0.0, False, done, {}


def test_frame_stack_matches_gymnasium_reset_padding() -> None:
    k, lengths = 3, [5, 1, 2]
    buffer = ReplayBuffer((2, 1, 1), 1, obs_dtype=torch.uint8, frame_stack=k, horizon=2)
    assert buffer.stacked_obs_shape == (2 * k, 1, 1)
    raw = CountingEnv(lengths)
    stacked_env = gym.wrappers.FrameStackObservation(CountingEnv(lengths), k, padding_type="reset")
    reference: dict[int, np.ndarray] = {}  # frame value -> the wrapper's stack, (k*C, H, W)
    for _ in lengths:
        frame, _ = raw.reset()
        stack, _ = stacked_env.reset()
        buffer.start_episode(frame)
        reference[int(frame[0, 0, 0])] = stack.reshape(2 * k, 1, 1)
        done = False
        while not done:
            frame, _, terminated, truncated, _ = raw.step(np.zeros(1))
            stack, *_ = stacked_env.step(np.zeros(1))
            buffer.add(np.zeros(1), 0.0, frame, terminated, truncated)
            reference[int(frame[0, 0, 0])] = stack.reshape(2 * k, 1, 1)
            done = terminated or truncated

    batch = buffer.sample(400, generator=torch.Generator().manual_seed(0))
    assert batch.obs.shape == (3, 400, 2 * k, 1, 1)
    assert batch.nstep_obs.shape == (400, 2 * k, 1, 1)
    seen = set()
    for b in range(400):
        for h in range(3):
            newest = int(batch.obs[h, b, -1, 0, 0])
            seen.add(newest)
            np.testing.assert_array_equal(batch.obs[h, b].numpy(), reference[newest])
        np.testing.assert_array_equal(
            batch.nstep_obs[b].numpy(), reference[int(batch.nstep_obs[b, -1, 0, 0])]
        )
    # Starts at the first step of an episode were drawn, so padding was checked.
    assert {0, 100, 200} <= seen
    np.testing.assert_array_equal(reference[201].ravel(), [200, 200, 200, 200, 201, 201])
    # Frames are stored once each, not once per stack.
    assert buffer.state_dict()["obs"].shape == (sum(lengths) + len(lengths), 2, 1, 1)


# ---------------------------------------------------------------------- sampling distribution


def test_sampling_is_uniform_over_transitions() -> None:
    lengths = [1, 3, 10]
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM, horizon=5)
    fill(buffer, lengths, ["terminated", "truncated", "terminated"])
    batch = buffer.sample(70_000, generator=torch.Generator().manual_seed(0))
    _, counts = batch.obs[0, :, 0].unique(return_counts=True)
    assert len(counts) == sum(lengths)
    expected_count = 70_000 / sum(lengths)  # 5000, std about 70
    assert (counts - expected_count).abs().max() < 0.08 * expected_count


def test_sampling_is_reproducible_with_generator() -> None:
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM)
    fill(buffer, [7, 9, 4])
    first = buffer.sample(64, generator=torch.Generator().manual_seed(5))
    second = buffer.sample(64, generator=torch.Generator().manual_seed(5))
    other = buffer.sample(64, generator=torch.Generator().manual_seed(6))
    assert torch.equal(first.obs, second.obs)
    assert torch.equal(first.nstep_reward, second.nstep_reward)
    assert not torch.equal(first.obs, other.obs)


# ---------------------------------------------------------------------- persistence


def assert_batches_equal(a: Batch, b: Batch) -> None:
    for name in Batch.__dataclass_fields__:
        assert torch.equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("frame_stack", [1, 2])
def test_state_dict_round_trip_through_safetensors(tmp_path, frame_stack: int) -> None:
    kwargs = dict(horizon=4, n_step=3, gamma=0.9, frame_stack=frame_stack)
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM, capacity=3, **kwargs)
    fill(buffer, [5, 1, 8, 3], ["terminated", "both", "truncated", "open"])
    save_file(buffer.state_dict(), tmp_path / "buffer.safetensors")

    restored = ReplayBuffer((OBS_DIM,), ACTION_DIM, capacity=100, **kwargs)
    restored.load_state_dict(load_file(tmp_path / "buffer.safetensors"))
    assert len(restored) == len(buffer) == 17
    assert restored.num_episodes == buffer.num_episodes == 4
    generator = torch.Generator().manual_seed(11)
    state = generator.get_state()
    want = buffer.sample(256, generator=generator)
    generator.set_state(state)
    assert_batches_equal(restored.sample(256, generator=generator), want)

    # The in-progress episode continues in both, identically.
    for target in (buffer, restored):
        target.add(np.zeros(ACTION_DIM), 1.0, np.full(OBS_DIM, 99.0), True, False)
        fill(target, [2], first_episode=4)
    assert_batches_equal(
        buffer.sample(256, generator=torch.Generator().manual_seed(2)),
        restored.sample(256, generator=torch.Generator().manual_seed(2)),
    )


def test_state_dict_round_trip_of_closed_and_empty_buffers(tmp_path) -> None:
    closed = ReplayBuffer((OBS_DIM,), ACTION_DIM)
    fill(closed, [2], ["terminated"])
    save_file(closed.state_dict(), tmp_path / "closed.safetensors")
    restored = ReplayBuffer((OBS_DIM,), ACTION_DIM)
    restored.load_state_dict(load_file(tmp_path / "closed.safetensors"))
    with pytest.raises(RuntimeError, match="after the episode ended"):
        restored.add(np.zeros(ACTION_DIM), 0.0, np.zeros(OBS_DIM), False, False)

    save_file(ReplayBuffer((OBS_DIM,), ACTION_DIM).state_dict(), tmp_path / "empty.safetensors")
    empty = ReplayBuffer((OBS_DIM,), ACTION_DIM)
    empty.load_state_dict(load_file(tmp_path / "empty.safetensors"))
    assert len(empty) == 0 and empty.num_episodes == 0
    fill(empty, [3])
    assert len(empty) == 3


def test_state_dict_holds_only_contiguous_tensors() -> None:
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM)
    fill(buffer, [3])
    for name, value in buffer.state_dict().items():
        assert isinstance(value, torch.Tensor), name
        assert value.is_contiguous(), name


def test_load_state_dict_rejects_other_settings() -> None:
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM, horizon=5)
    fill(buffer, [3])
    with pytest.raises(ValueError, match="saved with horizon=5, this buffer has horizon=2"):
        ReplayBuffer((OBS_DIM,), ACTION_DIM, horizon=2).load_state_dict(buffer.state_dict())
    with pytest.raises(ValueError, match=r"saved with obs_shape=\(2,\)"):
        ReplayBuffer((4,), ACTION_DIM).load_state_dict(buffer.state_dict())
    state = buffer.state_dict()
    del state["rewards"]
    with pytest.raises(ValueError, match=r"missing keys \['rewards'\]"):
        ReplayBuffer((OBS_DIM,), ACTION_DIM).load_state_dict(state)
    state = buffer.state_dict()
    state["obs"] = state["obs"][:-1]
    with pytest.raises(ValueError, match="inconsistent ReplayBuffer state"):
        ReplayBuffer((OBS_DIM,), ACTION_DIM).load_state_dict(state)


# ---------------------------------------------------------------------- errors


def test_add_before_start_episode_raises() -> None:
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM)
    with pytest.raises(RuntimeError, match=r"before start_episode\(\)"):
        buffer.add(np.zeros(ACTION_DIM), 0.0, np.zeros(OBS_DIM), False, False)


@pytest.mark.parametrize(("terminated", "truncated"), [(True, False), (False, True), (True, True)])
def test_add_after_episode_end_raises(terminated: bool, truncated: bool) -> None:
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM)
    buffer.start_episode(np.zeros(OBS_DIM))
    buffer.add(np.zeros(ACTION_DIM), 0.0, np.zeros(OBS_DIM), terminated, truncated)
    with pytest.raises(RuntimeError, match=r"after the episode ended .* start_episode"):
        buffer.add(np.zeros(ACTION_DIM), 0.0, np.zeros(OBS_DIM), False, False)
    buffer.start_episode(np.zeros(OBS_DIM))
    buffer.add(np.zeros(ACTION_DIM), 0.0, np.zeros(OBS_DIM), False, False)
    assert len(buffer) == 2


def test_wrong_shapes_raise() -> None:
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM)
    with pytest.raises(ValueError, match=r"obs has shape \(3,\), expected \(2,\)"):
        buffer.start_episode(np.zeros(3))
    buffer.start_episode(np.zeros(OBS_DIM))
    with pytest.raises(ValueError, match=r"next_obs has shape \(1, 2\), expected \(2,\)"):
        buffer.add(np.zeros(ACTION_DIM), 0.0, np.zeros((1, OBS_DIM)), False, False)
    with pytest.raises(ValueError, match=r"action has shape \(2,\), expected \(3,\)"):
        buffer.add(np.zeros(2), 0.0, np.zeros(OBS_DIM), False, False)
    assert len(buffer) == 0


def test_stacked_frames_passed_in_raise_with_hint() -> None:
    buffer = ReplayBuffer((3, 4, 4), 1, obs_dtype=torch.uint8, frame_stack=3)
    with pytest.raises(ValueError, match=r"expected \(3, 4, 4\) .*single frames"):
        buffer.start_episode(np.zeros((9, 4, 4), dtype=np.uint8))


def test_float_obs_into_uint8_buffer_raises() -> None:
    buffer = ReplayBuffer((3, 4, 4), 1, obs_dtype=torch.uint8)
    with pytest.raises(TypeError, match="stores torch.uint8"):
        buffer.start_episode(np.zeros((3, 4, 4), dtype=np.float32))


def test_sample_empty_buffer_raises() -> None:
    buffer = ReplayBuffer((OBS_DIM,), ACTION_DIM)
    with pytest.raises(RuntimeError, match="empty ReplayBuffer"):
        buffer.sample(8)
    buffer.start_episode(np.zeros(OBS_DIM))
    with pytest.raises(RuntimeError, match="empty ReplayBuffer"):
        buffer.sample(8)
    buffer.add(np.zeros(ACTION_DIM), 0.0, np.zeros(OBS_DIM), False, False)
    with pytest.raises(ValueError, match="batch_size must be >= 1"):
        buffer.sample(0)


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"horizon": 0}, ValueError, "horizon must be >= 1, got 0"),
        ({"n_step": 0}, ValueError, "n_step must be >= 1"),
        ({"gamma": 1.5}, ValueError, r"gamma must be in \[0, 1\]"),
        ({"frame_stack": 0}, ValueError, "frame_stack must be >= 1"),
        ({"capacity": 0}, ValueError, "capacity must be >= 1"),
        ({"horizon": 2.0}, TypeError, "horizon must be an int"),
        ({"obs_dtype": np.uint8}, TypeError, "obs_dtype must be a torch.dtype"),
    ],
)
def test_constructor_validates_arguments(kwargs: dict, error: type, match: str) -> None:
    with pytest.raises(error, match=match):
        ReplayBuffer((OBS_DIM,), ACTION_DIM, **kwargs)


def test_constructor_validates_shapes() -> None:
    with pytest.raises(ValueError, match="obs_shape must have positive sizes"):
        ReplayBuffer((0, 3), 1)
    with pytest.raises(TypeError, match="obs_shape must be a tuple of ints"):
        ReplayBuffer(3, 1)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="action_dim must be >= 1"):
        ReplayBuffer((3,), 0)
