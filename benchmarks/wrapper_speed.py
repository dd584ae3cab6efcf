"""Per-step cost of the latent wrappers on ``dm_control/cartpole-swingup-v0``.

A paper-size world model (512x512 hidden, latent 50, random init) is saved to a temporary
checkpoint; then:

1. the single-env wrapper: ``env.step`` alone vs the wrapped ``env.step`` (same env, same
   actions), and the added microseconds per step (median and mean after warm-up);
2. the vector wrapper's encoding throughput: ``observations()`` on batches of cartpole
   observations (one forward pass per batch), in observations per second;
3. a full ``SyncVectorEnv`` step, raw and wrapped, for scale.

Targets: the single-env wrapper adds < 150 us per step; vector encoding > 100k obs/s.

Usage::

    python benchmarks/wrapper_speed.py [--steps 2000] [--batch 1024] [--num-envs 16]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import gymnasium as gym
import numpy as np
import torch
from provenance import describe

from latentwrap import (
    LatentObservationVectorWrapper,
    LatentObservationWrapper,
    ObservationSpec,
    WorldModel,
    make_env,
    save_checkpoint,
)

ENV_ID = "dm_control/cartpole-swingup-v0"
TARGET_STEP_US = 150.0
TARGET_OBS_PER_S = 100_000.0


def time_steps(env: gym.Env, actions: np.ndarray, warmup: int) -> list[float]:
    """Seconds per ``env.step`` over a block of steps; resets (untimed) when an episode ends."""
    env.reset(seed=0)
    times = []
    for i, action in enumerate(actions):
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        dt = time.perf_counter() - t0
        if i >= warmup:
            times.append(dt)
        if terminated or truncated:
            env.reset()
    return times


def time_paired_steps(
    raw: gym.Env, wrapped: gym.Env, actions: np.ndarray, warmup: int
) -> tuple[list[float], list[float]]:
    """Seconds per ``step`` of two envs stepped in turn with the same actions.

    Interleaving the two, step by step, gives both the same machine load, which matters on a
    shared CPU; resets (untimed) happen when an episode ends.
    """
    raw.reset(seed=0)
    wrapped.reset(seed=0)
    raw_t, wrap_t = [], []
    for i, action in enumerate(actions):
        t0 = time.perf_counter()
        _, _, term_r, trunc_r, _ = raw.step(action)
        t1 = time.perf_counter()
        _, _, term_w, trunc_w, _ = wrapped.step(action)
        t2 = time.perf_counter()
        if i >= warmup:
            raw_t.append(t1 - t0)
            wrap_t.append(t2 - t1)
        if term_r or trunc_r:
            raw.reset()
        if term_w or trunc_w:
            wrapped.reset()
    return raw_t, wrap_t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="timed steps per variant")
    parser.add_argument("--warmup", type=int, default=200, help="untimed steps first")
    parser.add_argument("--repeats", type=int, default=3, help="runs of --steps paired steps")
    parser.add_argument("--batch", type=int, default=1024, help="observations per batch")
    parser.add_argument("--num-envs", type=int, default=16, help="envs in the SyncVectorEnv")
    args = parser.parse_args()

    print(describe())
    env = make_env(ENV_ID)
    spec = ObservationSpec.from_space(env.observation_space)
    model = WorldModel(spec.shape, env.action_space.shape[0], latent_dim=50,
                       hidden_dims=(512, 512))
    with tempfile.TemporaryDirectory() as tmp:
        path = save_checkpoint(tmp, model, observation_space=env.observation_space,
                               action_space=env.action_space, env_id=ENV_ID)
        wrapped = LatentObservationWrapper(make_env(ENV_ID), path, device="cpu")
        vec_raw = gym.vector.SyncVectorEnv([lambda: make_env(ENV_ID)] * args.num_envs)
        vec = LatentObservationVectorWrapper(
            gym.vector.SyncVectorEnv([lambda: make_env(ENV_ID)] * args.num_envs), path,
            device="cpu",
        )
    print(f"env: {ENV_ID}, model: obs {spec.shape[0]} -> 512 -> 512 -> 50")

    # 1. Single env, raw vs wrapped step, measured two ways: in alternating blocks of --steps
    # (each env keeps its data in cache, as when nothing else runs between steps), and
    # interleaved step by step (each step finds the other env's data in cache, closer to a
    # training loop, and both see the same machine load).
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (args.warmup + args.steps, *env.action_space.shape))
    print(f"\n[single env] {args.repeats} x {args.steps} timed steps per variant")
    added_by_mode = {}
    for mode in ("blocks", "interleaved"):
        raw_t: list[float] = []
        wrap_t: list[float] = []
        for _ in range(args.repeats):
            if mode == "blocks":
                raw_t += time_steps(env, actions, args.warmup)
                wrap_t += time_steps(wrapped, actions, args.warmup)
            else:
                r, w = time_paired_steps(env, wrapped, actions, args.warmup)
                raw_t += r
                wrap_t += w
        raw_med, wrap_med = statistics.median(raw_t) * 1e6, statistics.median(wrap_t) * 1e6
        raw_mean, wrap_mean = statistics.fmean(raw_t) * 1e6, statistics.fmean(wrap_t) * 1e6
        added = added_by_mode[mode] = wrap_med - raw_med
        print(f"{mode}:")
        print(f"  env.step alone      : median {raw_med:8.1f} us   mean {raw_mean:8.1f} us")
        print(f"  wrapped env.step    : median {wrap_med:8.1f} us   mean {wrap_mean:8.1f} us")
        print(f"  added by the wrapper: median {added:8.1f} us   "
              f"mean {wrap_mean - raw_mean:8.1f} us")
    worst = max(added_by_mode.values())
    print(f"added per step, worse of the two medians: {worst:.1f} us "
          f"(target < {TARGET_STEP_US:.0f} us: {'met' if worst < TARGET_STEP_US else 'MISSED'})")

    # The encoder call alone, on one real observation.
    obs, _ = env.reset(seed=0)
    encoder = wrapped.encoder
    for _ in range(args.warmup):
        encoder(obs)
    enc_t = []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        encoder(obs)
        enc_t.append(time.perf_counter() - t0)
    print(f"LatentEncoder(obs)    : median {statistics.median(enc_t) * 1e6:8.1f} us   "
          f"mean {statistics.fmean(enc_t) * 1e6:8.1f} us")

    # The same observation through the torch path (what the fast path replaces).
    for _ in range(args.warmup):
        encoder.encode_tensor(obs).numpy()
    torch_t = []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        encoder.encode_tensor(obs).numpy()
        torch_t.append(time.perf_counter() - t0)
    print(f"  via the torch path  : median {statistics.median(torch_t) * 1e6:8.1f} us   "
          f"mean {statistics.fmean(torch_t) * 1e6:8.1f} us   ({torch.get_num_threads()} threads)")

    # 2. Vector encoding throughput on batches of real cartpole observations.
    collected = []
    env.reset(seed=1)
    for _ in range(args.batch):
        o, *_ = env.step(env.action_space.sample())
        collected.append(o)
    batch = {k: np.stack([o[k] for o in collected]) for k in collected[0]}
    n_rounds = 50
    print(f"\n[vector encoding] batch {args.batch}, {n_rounds} batches")
    threads = torch.get_num_threads()
    for n_threads in dict.fromkeys((threads, 1)):
        torch.set_num_threads(n_threads)
        for _ in range(5):
            vec.observations(batch)
        t0 = time.perf_counter()
        for _ in range(n_rounds):
            vec.observations(batch)
        per_batch = (time.perf_counter() - t0) / n_rounds
        rate = args.batch / per_batch
        verdict = "met" if rate > TARGET_OBS_PER_S else "MISSED"
        print(f"observations(), {n_threads} thr: {per_batch * 1e3:8.2f} ms per batch, "
              f"{rate:,.0f} obs/s   (target > {TARGET_OBS_PER_S:,.0f}: {verdict})")
    torch.set_num_threads(threads)

    # 3. A full SyncVectorEnv step, raw and wrapped.
    vec_actions = rng.uniform(-1, 1, (args.warmup + 500, args.num_envs, 1))
    res = {}
    for name, venv in (("raw", vec_raw), ("wrapped", vec)):
        venv.reset(seed=0)
        ts = []
        for i, a in enumerate(vec_actions):
            t0 = time.perf_counter()
            venv.step(a)
            if i >= args.warmup:
                ts.append(time.perf_counter() - t0)
        res[name] = statistics.median(ts) * 1e6
    print(f"\n[SyncVectorEnv x {args.num_envs}] 500 timed steps")
    print(f"step raw              : median {res['raw']:8.1f} us")
    print(f"step wrapped          : median {res['wrapped']:8.1f} us   "
          f"(+{res['wrapped'] - res['raw']:.1f} us per step, "
          f"{(res['wrapped'] - res['raw']) / args.num_envs:.1f} us per env)")
    for e in (env, wrapped, vec_raw, vec):
        e.close()


if __name__ == "__main__":
    main()
