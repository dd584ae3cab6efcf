"""The world model (sizes, init, momentum encoder, verbs) and the consistency loss."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from latentwrap.model import PixelEncoder, WorldModel, consistency_loss, mlp


def linears(module: nn.Module) -> list[nn.Linear]:
    return [m for m in module.modules() if isinstance(m, nn.Linear)]


def layer_kinds(seq: nn.Sequential) -> list[str]:
    return [type(m).__name__ for m in seq]


# ---------------------------------------------------------------------------------------------
# Architecture and initialisation


@pytest.fixture(scope="module")
def paper_model() -> WorldModel:
    return WorldModel((24,), 6, inverse_dynamics=True)  # defaults: latent 50, hidden (512, 512)


def test_paper_sizes_and_activations(paper_model: WorldModel) -> None:
    model = paper_model
    assert model.latent_dim == 50 and model.hidden_dims == (512, 512)
    expected_kinds = ["Linear", "ELU", "Linear", "ELU", "Linear"]  # no output activation
    for net in (model.encoder, model.momentum_encoder, model.dynamics, model.reward_head):
        assert layer_kinds(net) == expected_kinds
    sizes = {
        "encoder": [(24, 512), (512, 512), (512, 50)],
        "momentum_encoder": [(24, 512), (512, 512), (512, 50)],
        "dynamics": [(56, 512), (512, 512), (512, 50)],  # over concat(z, a): 50 + 6
        "reward_head": [(56, 512), (512, 512), (512, 1)],
    }
    for name, want in sizes.items():
        got = [(m.in_features, m.out_features) for m in linears(getattr(model, name))]
        assert got == want, name
    got = [(m.in_features, m.out_features) for m in linears(model.inverse_dynamics)]
    assert got == [(100, 512), (512, 512), (512, 6)]  # g(z_t, z_{t+1}) -> a_t
    assert WorldModel((3,), 2, latent_dim=4, hidden_dims=(8,)).inverse_dynamics is None


def test_orthogonal_init_and_zero_bias(paper_model: WorldModel) -> None:
    layers = linears(paper_model)
    assert len(layers) == 15
    for layer in layers:
        w = layer.weight.detach().double()
        out_f, in_f = w.shape
        gram = w @ w.T if out_f <= in_f else w.T @ w
        torch.testing.assert_close(gram, torch.eye(min(out_f, in_f), dtype=torch.double),
                                   atol=1e-5, rtol=0)
        assert torch.count_nonzero(layer.bias) == 0


def test_mlp_builder() -> None:
    net = mlp(3, (), 2)
    assert layer_kinds(net) == ["Linear"]
    net = mlp(3, (4, 5), 2, activation=nn.Tanh)
    assert layer_kinds(net) == ["Linear", "Tanh", "Linear", "Tanh", "Linear"]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"obs_shape": (3, 4)}, r"obs_shape must be .* got \(3, 4\)"),
        ({"obs_shape": (0,)}, r"positive sizes, got \(0,\)"),
        ({"action_dim": 0}, "action_dim must be positive, got 0"),
        ({"latent_dim": -1}, "latent_dim must be positive, got -1"),
        ({"hidden_dims": (16, 0)}, r"hidden_dims must all be positive, got \(16, 0\)"),
    ],
)
def test_constructor_rejects_bad_sizes(kwargs: dict, match: str) -> None:
    args = {"obs_shape": (3,), "action_dim": 1, **kwargs}
    with pytest.raises(ValueError, match=match):
        WorldModel(args.pop("obs_shape"), args.pop("action_dim"), **args)


def test_config_rebuilds_the_same_architecture() -> None:
    model = WorldModel((7,), 2, latent_dim=5, hidden_dims=(9, 11), inverse_dynamics=True)
    rebuilt = WorldModel(**model.config())
    assert rebuilt.config() == model.config()
    assert [p.shape for p in rebuilt.parameters()] == [p.shape for p in model.parameters()]


# ---------------------------------------------------------------------------------------------
# Momentum encoder


def test_momentum_encoder_is_not_trained_by_gradient() -> None:
    torch.manual_seed(0)
    model = WorldModel((4,), 2, latent_dim=6, hidden_dims=(16, 16))
    assert all(not p.requires_grad for p in model.momentum_encoder.parameters())
    # Starts as an exact copy of the online encoder.
    for p_tar, p in zip(model.momentum_encoder.parameters(), model.encoder.parameters(),
                        strict=True):
        assert torch.equal(p_tar, p)
    before = {k: v.clone() for k, v in model.state_dict().items()}

    # The whole module's parameters, as a careless trainer would pass them, with weight decay.
    opt = torch.optim.Adam(model.parameters(), lr=1e-2, weight_decay=1e-3)
    h, b = 3, 5
    loss, _ = consistency_loss(model, torch.randn(h + 1, b, 4), torch.rand(h, b, 2) * 2 - 1,
                               torch.randn(h, b))
    opt.zero_grad()
    loss.backward()
    for p in model.momentum_encoder.parameters():
        assert p.grad is None
    for name in ("encoder", "dynamics", "reward_head"):
        grads = [p.grad for p in getattr(model, name).parameters()]
        assert all(g is not None for g in grads), name
        assert sum(float(g.abs().sum()) for g in grads) > 0, name
    opt.step()

    after = model.state_dict()
    for key, value in before.items():
        if key.startswith("momentum_encoder."):
            assert torch.equal(after[key], value), key
    for prefix in ("encoder.", "dynamics.", "reward_head."):
        assert any(not torch.equal(after[k], v) for k, v in before.items()
                   if k.startswith(prefix)), prefix


def test_update_momentum_matches_the_formula() -> None:
    torch.manual_seed(1)
    model = WorldModel((4,), 2, latent_dim=3, hidden_dims=(5,))
    with torch.no_grad():  # make target and online parameters differ
        for p in model.momentum_encoder.parameters():
            p.copy_(torch.randn_like(p))
    theta = [p.detach().numpy().astype(np.float64).copy() for p in model.encoder.parameters()]
    target = [p.detach().numpy().astype(np.float64).copy()
              for p in model.momentum_encoder.parameters()]
    tau = 0.005
    model.update_momentum(tau)
    for p_tar, th, tar in zip(model.momentum_encoder.parameters(), theta, target, strict=True):
        np.testing.assert_allclose(p_tar.detach().numpy(), tar + tau * (th - tar), rtol=0,
                                   atol=1e-6)
    # The online encoder is untouched, and tau = 1 copies it.
    for p, th in zip(model.encoder.parameters(), theta, strict=True):
        np.testing.assert_array_equal(p.detach().numpy(), th.astype(np.float32))
    model.update_momentum(1.0)
    for p_tar, th in zip(model.momentum_encoder.parameters(), theta, strict=True):
        np.testing.assert_allclose(p_tar.detach().numpy(), th, atol=1e-7, rtol=0)


def test_update_momentum_on_known_numbers() -> None:
    model = WorldModel((2,), 1, latent_dim=2, hidden_dims=())
    with torch.no_grad():
        model.encoder[0].weight.fill_(1.0)
        model.encoder[0].bias.fill_(-2.0)
        model.momentum_encoder[0].weight.fill_(3.0)
        model.momentum_encoder[0].bias.fill_(0.0)
    model.update_momentum(0.25)
    # 3 + 0.25 * (1 - 3) = 2.5 ; 0 + 0.25 * (-2 - 0) = -0.5
    assert torch.equal(model.momentum_encoder[0].weight, torch.full((2, 2), 2.5))
    assert torch.equal(model.momentum_encoder[0].bias, torch.full((2,), -0.5))


# ---------------------------------------------------------------------------------------------
# Verbs


def test_encode_keeps_leading_dims_and_picks_the_encoder() -> None:
    torch.manual_seed(2)
    model = WorldModel((4,), 2, latent_dim=6, hidden_dims=(16,))
    obs = torch.randn(3, 5, 4)
    z = model.encode(obs)
    assert z.shape == (3, 5, 6)
    torch.testing.assert_close(z, model.encoder(obs.reshape(15, 4)).reshape(3, 5, 6))
    assert model.encode(obs[0, 0]).shape == (6,)
    with torch.no_grad():
        model.momentum_encoder[0].weight.add_(1.0)
    torch.testing.assert_close(model.encode(obs, momentum=True),
                               model.momentum_encoder(obs.reshape(15, 4)).reshape(3, 5, 6))
    assert not torch.allclose(model.encode(obs, momentum=True), z)


def test_next_and_reward_are_mlps_over_concat() -> None:
    torch.manual_seed(3)
    model = WorldModel((4,), 2, latent_dim=6, hidden_dims=(16,))
    z, a = torch.randn(5, 6), torch.rand(5, 2) * 2 - 1
    za = torch.cat([z, a], dim=-1)
    torch.testing.assert_close(model.next(z, a), model.dynamics(za))
    torch.testing.assert_close(model.reward(z, a), model.reward_head(za)[:, 0])
    assert model.reward(z, a).shape == (5,)
    z_next, r = model.step(z, a)
    torch.testing.assert_close(z_next, model.next(z, a))
    torch.testing.assert_close(r, model.reward(z, a))


def test_rollout_feeds_predictions_back() -> None:
    torch.manual_seed(4)
    model = WorldModel((4,), 2, latent_dim=6, hidden_dims=(16, 16))
    z0 = model.encode(torch.randn(5, 4))
    actions = torch.rand(4, 5, 2) * 2 - 1
    latents, rewards = model.rollout(z0, actions)
    assert latents.shape == (4, 5, 6) and rewards.shape == (4, 5)
    z = z0
    for h in range(4):
        torch.testing.assert_close(rewards[h], model.reward(z, actions[h]))
        z = model.next(z, actions[h])
        torch.testing.assert_close(latents[h], z)


def test_inverse_dynamics_head() -> None:
    model = WorldModel((4,), 3, latent_dim=6, hidden_dims=(16,), inverse_dynamics=True)
    a = model.inverse(torch.randn(5, 6), torch.randn(5, 6))
    assert a.shape == (5, 3) and bool((a.abs() <= 1).all())
    with pytest.raises(RuntimeError, match="no inverse-dynamics head.*inverse_dynamics=True"):
        WorldModel((4,), 3, latent_dim=6, hidden_dims=(16,)).inverse(a, a)


def test_pixel_model_encodes_uint8_frames() -> None:
    model = WorldModel((9, 16, 16), 2, latent_dim=7, hidden_dims=(8,))
    assert isinstance(model.encoder, PixelEncoder) and model.pixels
    frames = torch.randint(0, 256, (2, 3, 9, 16, 16), dtype=torch.uint8)
    assert model.encode(frames).shape == (2, 3, 7)
    assert model.encode(frames, momentum=True).shape == (2, 3, 7)


def test_pixel_encoder_channels_last_matches_the_default_layout() -> None:
    """The channels-last fast path changes the memory layout only, not the function."""
    torch.manual_seed(0)
    enc = PixelEncoder((9, 20, 20), latent_dim=5, channels=8)
    frames = torch.randint(0, 256, (3, 9, 20, 20), dtype=torch.uint8)
    x = frames.float() / 255.0 - 0.5
    reference = enc.head(torch.flatten(enc.convs(x.contiguous()), 1))
    assert torch.allclose(enc(frames), reference, atol=1e-5)
    assert all(p.is_contiguous() for p in enc.state_dict().values())  # safetensors can save them


def test_pixel_encoder_slices_a_large_batch_without_changing_it() -> None:
    torch.manual_seed(0)
    enc = PixelEncoder((3, 20, 20), latent_dim=4, channels=4)
    frames = torch.randint(0, 256, (5, 3, 20, 20), dtype=torch.uint8)
    whole = enc(frames)
    enc.chunk = 2  # slices of 2, 2 and 1 frames
    sliced = enc(frames)
    assert sliced.shape == (5, 4)
    assert torch.allclose(sliced, whole, atol=1e-6)
    sliced.sum().backward()  # gradients flow through the slices
    assert enc.head.weight.grad is not None and enc.head.weight.grad.abs().sum() > 0


# ---------------------------------------------------------------------------------------------
# Consistency loss against hand-computed values


def hand_model() -> WorldModel:
    """Linear pieces with weights set by hand (no hidden layers, so no ELU).

    e(o) = o ; e_tar(o) = (o[1], o[0]) ; d(z, a) = (z0 + a, z1) ; r(z, a) = z0 + z1.
    """
    model = WorldModel((2,), 1, latent_dim=2, hidden_dims=())
    with torch.no_grad():
        for layer in linears(model):
            layer.bias.zero_()
        model.encoder[0].weight.copy_(torch.eye(2))
        model.momentum_encoder[0].weight.copy_(torch.tensor([[0.0, 1.0], [1.0, 0.0]]))
        model.dynamics[0].weight.copy_(torch.tensor([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0]]))
        model.reward_head[0].weight.copy_(torch.tensor([[1.0, 1.0, 0.0]]))
    return model


# o_0 = (1, 0), a = (1, -1), o_1 = (3, 4), o_2 = (1, 0), r = (0.5, 2).
# h = 0: z = (1, 0), r_hat = 1, z_hat = (2, 0), target e_tar(o_1) = (4, 3)
#        cos = 8 / (2 * 5) = 0.8 -> 2 - 1.6 = 0.4 ; reward (1 - 0.5)^2 = 0.25 ; mse (4 + 9) / 2
# h = 1: z = (2, 0), r_hat = 2, z_hat = (1, 0), target e_tar(o_2) = (0, 1)
#        cos = 0 -> 2 ; reward (2 - 2)^2 = 0 ; mse (1 + 1) / 2 = 1
HAND_OBS = torch.tensor([[[1.0, 0.0]], [[3.0, 4.0]], [[1.0, 0.0]]])
HAND_ACTIONS = torch.tensor([[[1.0]], [[-1.0]]])
HAND_REWARDS = torch.tensor([[0.5], [2.0]])


def test_consistency_loss_cosine_by_hand() -> None:
    loss, parts = consistency_loss(hand_model(), HAND_OBS, HAND_ACTIONS, HAND_REWARDS, rho=0.9)
    assert parts["state"].item() == pytest.approx(0.4 + 0.9 * 2.0, abs=1e-6)  # 2.2
    assert parts["reward"].item() == pytest.approx(0.25 + 0.9 * 0.0, abs=1e-6)
    assert loss.item() == pytest.approx(2.45, abs=1e-6)
    assert not parts["state"].requires_grad and not parts["reward"].requires_grad
    assert "inverse" not in parts


def test_consistency_loss_mse_by_hand() -> None:
    loss, parts = consistency_loss(hand_model(), HAND_OBS, HAND_ACTIONS, HAND_REWARDS, rho=0.9,
                                   kind="mse")
    assert parts["state"].item() == pytest.approx(6.5 + 0.9 * 1.0, abs=1e-6)  # 7.4
    assert loss.item() == pytest.approx(7.65, abs=1e-6)


def test_consistency_loss_coefficients_and_mask_by_hand() -> None:
    model = hand_model()
    loss, _ = consistency_loss(model, HAND_OBS, HAND_ACTIONS, HAND_REWARDS, rho=0.5,
                               state_coef=2.0, reward_coef=3.0)
    assert loss.item() == pytest.approx(2.0 * (0.4 + 0.5 * 2.0) + 3.0 * 0.25, abs=1e-6)
    # Masking the second step leaves only h = 0.
    loss, parts = consistency_loss(model, HAND_OBS, HAND_ACTIONS, HAND_REWARDS,
                                   mask=torch.tensor([[1.0], [0.0]]))
    assert parts["state"].item() == pytest.approx(0.4, abs=1e-6)
    assert loss.item() == pytest.approx(0.65, abs=1e-6)
    loss, _ = consistency_loss(model, HAND_OBS, HAND_ACTIONS, HAND_REWARDS,
                               mask=torch.zeros(2, 1))
    assert loss.item() == 0.0


def numpy_forward(net: nn.Sequential, x: np.ndarray) -> np.ndarray:
    """An independent float64 forward pass of a Linear/ELU stack."""
    h = x.astype(np.float64)
    for layer in net:
        if isinstance(layer, nn.Linear):
            h = h @ layer.weight.detach().double().numpy().T + layer.bias.detach().double().numpy()
        else:
            assert isinstance(layer, nn.ELU)
            h = np.where(h > 0, h, np.exp(np.minimum(h, 0)) - 1.0)
    return h


def numpy_consistency(model: WorldModel, obs: np.ndarray, actions: np.ndarray,
                      rewards: np.ndarray, mask: np.ndarray, rho: float, kind: str) -> float:
    horizon, batch = actions.shape[:2]
    z = numpy_forward(model.encoder, obs[0])
    total = 0.0
    for h in range(horizon):
        za = np.concatenate([z, actions[h]], axis=-1)
        r_hat = numpy_forward(model.reward_head, za)[:, 0]
        z = numpy_forward(model.dynamics, za)
        target = numpy_forward(model.momentum_encoder, obs[h + 1])
        if kind == "cosine":
            cos = (z * target).sum(-1) / (np.linalg.norm(z, axis=-1)
                                           * np.linalg.norm(target, axis=-1))
            state = 2.0 - 2.0 * cos
        else:
            state = ((z - target) ** 2).mean(-1)
        step = state + (r_hat - rewards[h]) ** 2
        total += rho**h * float((mask[h] * step).sum())
    return total / batch


@pytest.mark.parametrize("kind", ["cosine", "mse"])
def test_consistency_loss_matches_numpy_with_elu_and_mask(kind: str) -> None:
    torch.manual_seed(5)
    model = WorldModel((4,), 2, latent_dim=6, hidden_dims=(16, 16))
    with torch.no_grad():  # a target encoder different from the online one
        for p in model.momentum_encoder.parameters():
            p.add_(0.1 * torch.randn_like(p))
    h, b = 4, 3
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(h + 1, b, 4)).astype(np.float32)
    actions = rng.uniform(-1, 1, (h, b, 2)).astype(np.float32)
    rewards = rng.normal(size=(h, b)).astype(np.float32)
    mask = np.ones((h, b), np.float32)
    mask[2:, 0] = 0.0  # the first sample's episode ends after two steps
    loss, _ = consistency_loss(model, torch.from_numpy(obs), torch.from_numpy(actions),
                               torch.from_numpy(rewards), mask=torch.from_numpy(mask), rho=0.7,
                               kind=kind)
    want = numpy_consistency(model, obs, actions, rewards, mask, rho=0.7, kind=kind)
    assert loss.item() == pytest.approx(want, rel=1e-5)
    no_mask, _ = consistency_loss(model, torch.from_numpy(obs), torch.from_numpy(actions),
                                  torch.from_numpy(rewards), rho=0.7, kind=kind)
    want_all = numpy_consistency(model, obs, actions, rewards, np.ones((h, b)), 0.7, kind)
    assert no_mask.item() == pytest.approx(want_all, rel=1e-5)
    assert want_all != pytest.approx(want, rel=1e-3)  # the mask did change something


def test_consistency_loss_with_inverse_dynamics() -> None:
    model = WorldModel((4,), 2, latent_dim=6, hidden_dims=(16,), inverse_dynamics=True)
    obs, actions, rewards = torch.randn(3, 5, 4), torch.rand(2, 5, 2) * 2 - 1, torch.randn(2, 5)
    base, _ = consistency_loss(model, obs, actions, rewards, inverse_coef=0.0)
    loss, parts = consistency_loss(model, obs, actions, rewards, inverse_coef=2.0)
    assert parts["inverse"].item() > 0
    assert loss.item() == pytest.approx(base.item() + 2.0 * parts["inverse"].item(), rel=1e-5)
    loss.backward()
    assert model.inverse_dynamics[0].weight.grad is not None


@pytest.mark.parametrize(
    ("obs", "actions", "rewards", "mask", "match"),
    [
        ((3, 5, 4), (2, 5, 2), (2, 5), None, None),
        ((4, 5, 4), (2, 5, 2), (2, 5), None, r"H \+ 1 observations and H rewards for H = 2"),
        ((3, 5, 4), (2, 5, 2), (3, 5), None, r"H \+ 1 observations and H rewards for H = 2"),
        ((3, 5, 4), (2, 5, 2), (2, 5, 1), None, r"rewards.shape is \(2, 5, 1\), expected \(2, 5\)"),
        ((3, 5, 4), (2, 5, 2), (2, 1), None, r"rewards.shape is \(2, 1\), expected \(2, 5\)"),
        ((3, 4, 4), (2, 5, 2), (2, 5), None, r"obs.shape\[:2\] is \(3, 4\), expected \(3, 5\)"),
        ((3, 5, 4), (2, 5, 2), (2, 5), (2, 1), r"mask.shape is \(2, 1\), expected \(2, 5\)"),
        ((1, 5, 4), (0, 5, 2), (0, 5), None, r"H >= 1, got shape \(0, 5, 2\)"),
        ((3, 5, 4), (2, 10), (2, 5), None, r"actions must be \(H, B, action_dim\)"),
    ],
)
def test_consistency_loss_rejects_mismatched_shapes(obs, actions, rewards, mask, match) -> None:
    model = WorldModel((4,), 2, latent_dim=6, hidden_dims=(8,))
    args = (torch.zeros(obs), torch.zeros(actions), torch.zeros(rewards))
    kwargs = {"mask": torch.ones(mask)} if mask is not None else {}
    if match is None:  # the well-formed case
        loss, _ = consistency_loss(model, *args, **kwargs)
        assert loss.shape == ()
        return
    with pytest.raises(ValueError, match=match):
        consistency_loss(model, *args, **kwargs)


def test_consistency_loss_rejects_unknown_kind() -> None:
    with pytest.raises(ValueError, match="kind must be 'cosine' or 'mse', got 'huber'"):
        consistency_loss(hand_model(), HAND_OBS, HAND_ACTIONS, HAND_REWARDS, kind="huber")
