"""Linear probe: how much of the raw state a checkpoint's latent keeps.

    python experiments/latent_probe.py --ckpt cartpole-swingup

Collects observations from the checkpoint's own env (``make_env_from_checkpoint``), half the
episodes with uniform random actions and half with the checkpoint's DDPG actor plus exploration
noise (random actions only, for a checkpoint without one), encodes them, and fits a ridge
regression from the latent to each raw (flattened, standardised) state feature on the episodes of
one split (for a pixel checkpoint, the raw state is the DMC task's state observation, which
the encoder never sees). It prints the R^2 on the held-out episodes, per feature and averaged;
the last line is
``held-out R^2 X``. A latent that dropped part of the state scores low on those features, which
separates "the latent lost information" from "the agent on top of it learns slowly".
The same probe of an untrained encoder of the same architecture (seeded, orthogonal init) is
printed beside it as the control: a random 50-dim ELU net of a low-dimensional state is nearly
invertible too, so a high R^2 says the latent lost nothing, not that it is a better state.
``--out FILE`` writes the figures with their provenance as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))  # provenance
from provenance import cpu_model, git_revision

from latentwrap import WorldModel, load_checkpoint, make_env_from_checkpoint
from latentwrap.encoder import LatentEncoder
from latentwrap.policy import load_policy


def dmc_state(env) -> np.ndarray:
    """The DMC task's own state observation (its keys in sorted order), under any wrappers."""
    dm_env = env.unwrapped._env
    obs = dm_env.task.get_observation(dm_env.physics)
    return np.concatenate([np.ravel(obs[k]) for k in sorted(obs)])


def collect(ckpt, episodes: int, seed: int, noise: float,
            control: torch.nn.Module) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per episode, ``(raw, latent, control latent)`` arrays of every observation it visited.

    ``raw`` is the flattened observation, or for a pixel checkpoint the DMC task's state
    observation; the control latent is ``control`` (an untrained encoder) of the same input the
    checkpoint's encoder sees.
    """
    pixels = bool(ckpt.config.get("pixels"))
    env = make_env_from_checkpoint(ckpt)
    env.action_space.seed(seed)
    encode = LatentEncoder(ckpt, device="cpu")
    try:
        actor, _ = load_policy(ckpt)
    except ValueError:
        actor = None
    low, high = ckpt.action_low, ckpt.action_high
    rng = np.random.default_rng(seed)
    out = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        use_actor = actor is not None and i % 2 == 1
        raws, latents, controls, done = [], [], [], False
        while not done:
            raws.append(dmc_state(env) if pixels else encode.spec.flatten(obs))
            z = encode(obs)
            latents.append(z)
            with torch.no_grad():
                x = torch.as_tensor(np.asarray(obs) if pixels else encode.spec.flatten(obs))
                controls.append(control(x.float().unsqueeze(0))[0].double().numpy())
            if use_actor:
                with torch.no_grad():
                    a = actor(torch.as_tensor(z).unsqueeze(0))[0].numpy()
                a = np.clip(a + noise * rng.standard_normal(a.shape), -1.0, 1.0)
                action = low + (a + 1.0) * 0.5 * (high - low)
            else:
                action = env.action_space.sample()
            obs, _, terminated, truncated, _ = env.step(action.astype(np.float32))
            done = bool(terminated or truncated)
        out.append((np.asarray(raws, np.float64), np.asarray(latents, np.float64),
                    np.asarray(controls)))
    env.close()
    return out


def ridge_r2(train: tuple[np.ndarray, np.ndarray], test: tuple[np.ndarray, np.ndarray],
             ridge: float) -> np.ndarray:
    """Held-out R^2 per raw feature of a ridge fit latent -> raw (features standardised on the
    training split; a constant feature scores nan)."""
    (y_tr, z_tr), (y_te, z_te) = train, test
    mu_z, sd_z = z_tr.mean(0), z_tr.std(0) + 1e-8
    mu_y, sd_y = y_tr.mean(0), y_tr.std(0)
    keep = sd_y > 1e-8
    x_tr = np.hstack([(z_tr - mu_z) / sd_z, np.ones((len(z_tr), 1))])
    x_te = np.hstack([(z_te - mu_z) / sd_z, np.ones((len(z_te), 1))])
    t_tr = (y_tr - mu_y) / np.where(keep, sd_y, 1.0)
    t_te = (y_te - mu_y) / np.where(keep, sd_y, 1.0)
    w = np.linalg.solve(x_tr.T @ x_tr + ridge * np.eye(x_tr.shape[1]), x_tr.T @ t_tr)
    resid = ((t_te - x_te @ w) ** 2).sum(0)
    total = ((t_te - t_te.mean(0)) ** 2).sum(0)
    r2 = 1.0 - resid / np.maximum(total, 1e-12)
    return np.where(keep, r2, np.nan)


def probe(episodes: list[tuple[np.ndarray, ...]], ridge: float) -> np.ndarray:
    """Fits on half the episodes, scores on the other half (alternating pairs, so both halves
    hold random and actor episodes)."""
    fit = [e for i, e in enumerate(episodes) if i % 4 < 2]
    held = [e for i, e in enumerate(episodes) if i % 4 >= 2] or episodes[-1:]
    train, test = [(np.vstack([e[0] for e in part]), np.vstack([e[1] for e in part]))  # raw, z
                   for part in (fit, held)]
    return ridge_r2(train, test, ridge)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ckpt", required=True)
    p.add_argument("--episodes", type=int, default=20, help="episodes in all (half held out)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--noise", type=float, default=0.3, help="exploration std of the actor")
    p.add_argument("--ridge", type=float, default=1e-3)
    p.add_argument("--out", help="also write the figures as JSON here")
    args = p.parse_args(argv)
    if args.episodes < 2:
        p.error("--episodes must be at least 2 (one to fit, one held out)")
    torch.set_num_threads(1)
    ckpt = load_checkpoint(args.ckpt)
    # the control: the same observations through an untrained encoder
    torch.manual_seed(args.seed)
    untrained = WorldModel(**ckpt.model.config()).encoder.eval()
    episodes = collect(ckpt, args.episodes, args.seed, args.noise, untrained)
    control = [(raw, z_control) for raw, _, z_control in episodes]
    r2, r2_control = probe(episodes, args.ridge), probe(control, args.ridge)
    mean, mean_control = float(np.nanmean(r2)), float(np.nanmean(r2_control))
    print(f"{args.ckpt}: {ckpt.config['env'].get('id')}, latent {ckpt.model.latent_dim}, "
          f"{sum(len(e[0]) for e in episodes)} observations from {args.episodes} episodes")
    print("held-out R^2 per raw feature: " + " ".join(f"{v:.3f}" for v in r2))
    print(f"control (untrained encoder): held-out R^2 {mean_control:.3f}")
    if args.out:
        record = {"command": " ".join(["python", "experiments/latent_probe.py", *sys.argv[1:]]),
                  "git_revision": git_revision(), "machine": cpu_model(),
                  "date": time.strftime("%Y-%m-%d %H:%M:%S"),
                  "env": ckpt.config["env"].get("id"),
                  "checkpoint_env_steps": ckpt.config["training"].get("env_steps"),
                  "episodes": args.episodes, "seed": args.seed,
                  "r2_per_feature": [None if np.isnan(v) else round(float(v), 4) for v in r2],
                  "r2_mean": round(mean, 4), "r2_mean_untrained_encoder": round(mean_control, 4)}
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(record, indent=2) + "\n")
    print(f"held-out R^2 {mean:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
