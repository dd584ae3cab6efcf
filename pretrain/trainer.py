"""The pretraining loop, for both modes: TCRL (DDPG on latents) and TCRL-dynamics (MPPI data).

Data flows one way: env -> replay buffer -> agent update -> checkpoint. Evaluations (every
``eval_every`` env steps and at the end) append to ``OUT/eval.csv``, write the library checkpoint
``OUT/latentwrap.safetensors`` and the resume state ``OUT/resume.safetensors``; both are written
by temp file + rename, so a kill at any point leaves the previous ones loadable. The update's
losses (once per 100 agent steps) go to ``OUT/losses.csv`` and every training episode's return to
``OUT/episodes.csv``, beside the TensorBoard logs in ``OUT/tb``: plain files a results folder can
keep.

On a GPU. The replay buffer lives in host memory; each update's batch goes to the device once,
one asynchronous copy per tensor from pinned memory (:meth:`pretrain.data.batch.Batch.to`). The
update reads nothing back from the device except for the logged one (``Config.lazy_metrics``,
on by default for CUDA): a NaN/inf loss of an update in between is found by a device-side flag
(:class:`pretrain.metrics.LazyMetrics`), checked at each logged update, before every evaluation
and save, and whenever the policy's action is not finite; the error names the env step of the
update it came from. Acting still reads one action back per agent step, which the env needs.
The update is not captured in a CUDA graph.

Example:
    >>> from pretrain.config import Config
    >>> from pretrain.trainer import Trainer
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     cfg = Config(env="Pendulum-v1", steps=60, seed_episodes=0, batch_size=8,
    ...                  hidden_dim=16, eval_every=60, eval_episodes=1, out=d)
    ...     result = Trainer(cfg, progress=False).run()
    >>> result["env_step"]
    60
"""

from __future__ import annotations

import json
import math
import signal
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch

from latentwrap.checkpoint.format import FILENAME as CHECKPOINT_FILE
from latentwrap.checkpoint.format import Checkpoint, checkpoint_config, save_checkpoint
from latentwrap.device import resolve_device
from latentwrap.envs.make import make_env
from latentwrap.observation.spec import ObservationSpec
from pretrain.agent import Agent, NonFiniteLossError, linear_schedule
from pretrain.config import Config
from pretrain.data.augment import random_shift
from pretrain.data.buffer import ReplayBuffer
from pretrain.metrics import LazyMetrics, lazy_by_default, read_back
from pretrain.precision import bf16_warning
from pretrain.resume import load_state, optimizer_from_tensors, optimizer_to_tensors, save_state
from pretrain.run_files import append_csv, drop_rows_after, progress_bar, summary_writer

__all__ = ["Trainer", "RESUME_FILE", "EVAL_FILE", "LOSSES_FILE", "EPISODES_FILE"]

RESUME_FILE = "resume.safetensors"
EVAL_FILE = "eval.csv"
LOSSES_FILE = "losses.csv"  # the update's metrics, once per 100 agent steps
EPISODES_FILE = "episodes.csv"  # every training episode's return
_EPISODE_SEED_STRIDE = 1_000_003
_EVAL_STREAM_KEY = 0x6576616C  # "eval": keeps the evaluation stream apart from other seeds


class Trainer:
    """Runs one pretraining job described by a :class:`~pretrain.config.Config`.

    Args:
        cfg: The run's configuration (``None`` fields are resolved from the task preset).
        resume: Continue from ``cfg.out``'s resume state instead of starting afresh.
        progress: Show a progress bar.
    """

    def __init__(self, cfg: Config, *, resume: bool = False, progress: bool = True) -> None:
        self.cfg = cfg.resolved()
        cfg = self.cfg
        self.out = Path(cfg.out)
        self.progress = progress
        self.device = resolve_device(cfg.device)
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed)

        # Envs: one for data, one for evaluation.
        pixels = cfg.pixel_settings() or None
        self.env = make_env(cfg.env, action_repeat=cfg.action_repeat, pixels=pixels)
        self.eval_env = make_env(cfg.env, action_repeat=cfg.action_repeat, pixels=pixels)
        self.spec = ObservationSpec.from_space(self.env.observation_space)
        # pixels: the buffer stores each frame once and rebuilds the stacks itself
        self.frame_channels = self.spec.shape[0] // cfg.frame_stack if cfg.pixels else 0
        space = self.env.action_space
        self.action_low = np.asarray(space.low, dtype=np.float32)
        self.action_high = np.asarray(space.high, dtype=np.float32)
        action_dim = int(np.prod(space.shape))

        self.agent = Agent(
            self.spec.shape, action_dim, latent_dim=cfg.latent_dim, hidden_dim=cfg.hidden_dim,
            lr=cfg.lr, weight_decay=cfg.weight_decay, grad_clip=cfg.grad_clip,
            horizon=cfg.horizon, rho=cfg.rho, state_coef=cfg.state_coef,
            reward_coef=cfg.reward_coef, loss=cfg.loss, tau=cfg.tau, gamma=cfg.gamma,
            std_clip=cfg.std_clip, inverse_dynamics=cfg.inverse_dynamics,
            policy=cfg.mode == "ddpg", bf16=cfg.bf16, compile=cfg.compile,
            fuse_heads=cfg.fuse_heads, separate_critic_trunks=cfg.separate_critic_trunks,
            device=self.device, augment=random_shift if cfg.pixels else None,
        )
        capacity = max(1024, math.ceil(cfg.steps / cfg.action_repeat) + 16)
        stored_shape = self.spec.shape
        if cfg.pixels:
            stored_shape = (self.frame_channels, *self.spec.shape[1:])
        # host storage (on a GPU too): each update moves its batch to the device
        self.buffer = ReplayBuffer(
            stored_shape, action_dim, horizon=cfg.horizon, n_step=cfg.n_step,
            gamma=cfg.gamma, capacity=capacity, device="cpu",
            obs_dtype=torch.uint8 if cfg.pixels else torch.float32,
            frame_stack=cfg.frame_stack if cfg.pixels else 1,
        )
        self.generator = torch.Generator(device=self.device).manual_seed(cfg.seed)
        #: draws the replay batches where they are built (on the host); on the CPU it is
        #: ``generator`` itself
        self.sample_generator = self.generator
        if self.device.type != "cpu":
            self.sample_generator = torch.Generator().manual_seed(cfg.seed)
        #: whether updates leave their metrics on the device (``Config.lazy_metrics``)
        self.lazy_metrics = (lazy_by_default(self.device) if cfg.lazy_metrics is None
                             else cfg.lazy_metrics)
        self.watch = LazyMetrics()
        self.np_random = np.random.default_rng(cfg.seed)
        self.env_step = 0
        self.agent_step = 0
        self.episode = 0
        #: evaluation episodes run so far: the next evaluation's starts follow on in the stream
        self.eval_starts = 0
        self.planner = None
        if cfg.mode == "dynamics":
            from latentwrap.planner.controller import MPPIController

            self.planner = MPPIController.from_preset(self._live_checkpoint(), device=self.device,
                                                      seed=cfg.seed, **cfg.planner)  # + "preset"

        self.last_eval: float | None = None
        self.eval_rows: list[dict[str, Any]] = []
        #: ``(env_step, metrics)`` of one update per 100 agent steps (what TensorBoard gets),
        #: since this Trainer started; not part of the resume state.
        self.history: list[tuple[int, dict[str, float]]] = []
        self._stop = False
        #: an evaluation a stop request cut short: the resume state records it and the resumed
        #: run redoes it before training on
        self._eval_pending = False
        self._evaluating = False  # inside the loop's evaluation, which a stop request ends
        if resume:
            self._load_resume()

    # ------------------------------------------------------------------------------ acting
    def _obs_tensor(self, obs: Any) -> torch.Tensor:
        return torch.from_numpy(self.spec.flatten(obs)).to(self.device)

    def _stored(self, obs: Any) -> np.ndarray:
        """What the buffer keeps of an observation: the flat state, or the newest frame."""
        flat = self.spec.flatten(obs)
        return flat[-self.frame_channels:] if self.frame_channels else flat

    def _to_env(self, action: np.ndarray) -> np.ndarray:
        """``[-1, 1]`` to the env's own action bounds.

        Not Gymnasium's ``RescaleAction``: under it the env would report ``[-1, 1]`` as its
        action space, and the checkpoint records the env's own bounds, which the wrappers and
        the MPPI controller act in.
        """
        return self.action_low + (action + 1.0) * 0.5 * (self.action_high - self.action_low)

    def _live_checkpoint(self) -> Checkpoint:
        """An in-memory checkpoint around the model being trained (for the planner)."""
        config = checkpoint_config(
            self.agent.model, observation_space=self.spec, action_space=self.env.action_space,
            env_id=self.cfg.env, action_repeat=self.cfg.action_repeat,
            pixels=self.cfg.pixel_settings(),
        )
        return Checkpoint(model=self.agent.model, config=config)

    def std(self) -> float:
        """Exploration std of the DDPG policy at the current env step."""
        cfg = self.cfg
        return linear_schedule(cfg.std_init, cfg.std_final, cfg.std_duration, self.env_step)

    def _policy_action(self, obs: Any, *, explore: bool) -> np.ndarray:
        """Normalised action in ``[-1, 1]`` from the agent or the planner."""
        if self.planner is not None:
            action = self.planner.act(obs, deterministic=not explore)
            return 2.0 * (action - self.action_low) / (self.action_high - self.action_low) - 1.0
        std = self.std() if explore else 0.0
        a = self.agent.act(self._obs_tensor(obs), std=std, generator=self.generator)
        return a.cpu().numpy()

    # ------------------------------------------------------------------------------ the loop
    def run(self) -> dict[str, Any]:
        """Trains to ``cfg.steps`` env steps; returns the final counters and last eval return.

        Raises:
            NonFiniteLossError: When a loss turns NaN/inf (the last good checkpoint is kept).
        """
        cfg = self.cfg
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
        print(f"precision {cfg.precision} on {self.device}"
              f"{', metrics read back once per 100 agent steps' if self.lazy_metrics else ''}",
              file=sys.stderr)
        warning = bf16_warning(cfg.bf16, self.device)
        if warning:
            warnings.warn(warning, RuntimeWarning, stacklevel=2)
        writer = summary_writer(self.out / "tb")
        bar = progress_bar(cfg.steps, self.env_step, enabled=self.progress)
        previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
        for sig in previous:
            signal.signal(sig, self._request_stop)
        seed_agent_steps = 0
        metrics: dict[str, float] | None = None
        start = time.time()
        next_eval = (self.env_step // cfg.eval_every + 1) * cfg.eval_every
        try:
            if self._eval_pending:  # resumed from a stop in the middle of an evaluation
                self._evaluate_and_save(writer, time.time() - start)
            obs, ep_return, done = None, 0.0, True
            while self.env_step < cfg.steps and not self._stop:
                if done:
                    obs, _ = self.env.reset(seed=cfg.seed * _EPISODE_SEED_STRIDE + self.episode)
                    self.buffer.start_episode(self._stored(obs))
                    if self.planner is not None:
                        self.planner.reset()
                    ep_return, done = 0.0, False
                seeding = self.episode < cfg.seed_episodes
                if seeding:
                    action = self.np_random.uniform(-1.0, 1.0, self.action_low.shape)
                    seed_agent_steps += 1
                else:
                    action = self._policy_action(obs, explore=True)
                action = action.astype(np.float32)
                if self.watch.pending and not np.isfinite(action).all():
                    self._check_updates()  # a NaN update since the last read-back, if any
                obs, reward, terminated, truncated, info = self.env.step(self._to_env(action))
                self.buffer.add(action, float(reward), self._stored(obs),
                                bool(terminated), bool(truncated))
                ep_return += float(reward)
                self.agent_step += 1
                # fewer at an episode end: latentwrap's CountedRepeatAction reports the env steps it
                # took (Gymnasium's RepeatAction does not), and the pipeline counts env steps
                taken = int(info.get("env_steps", cfg.action_repeat))
                self.env_step += taken
                bar.update(taken)
                done = bool(terminated or truncated)

                if not seeding and self.agent_step % cfg.update_every == 0:
                    # One update per 100 agent steps is logged, whatever update_every is.
                    logged = self.agent_step % 100 < cfg.update_every
                    try:
                        metrics = self._update(read=logged)
                    except NonFiniteLossError as exc:
                        raise self._stopped(exc) from None
                    if metrics is not None and logged:
                        self.history.append((self.env_step, dict(metrics)))
                        for key, value in metrics.items():
                            writer.add_scalar(key, value, self.env_step)
                        append_csv(self.out / LOSSES_FILE,
                                    {"env_step": self.env_step,
                                     **{k: round(v, 6) for k, v in metrics.items()}})
                        bar.set_postfix(ret=f"{ep_return:.0f}",
                                        loss=f"{metrics['loss/consistency']:.3f}", refresh=False)
                if done:
                    self.episode += 1
                    writer.add_scalar("train/episode_return", ep_return, self.env_step)
                    append_csv(self.out / EPISODES_FILE,
                                {"env_step": self.env_step, "episode": self.episode,
                                 "return": round(ep_return, 3), "seeding": int(seeding)})
                    bar.set_postfix(ret=f"{ep_return:.0f}", refresh=False)
                if self.env_step >= next_eval or self.env_step >= cfg.steps:
                    self._evaluate_and_save(writer, time.time() - start)
                    next_eval = (self.env_step // cfg.eval_every + 1) * cfg.eval_every
            saved = self.eval_rows and self.eval_rows[-1]["env_step"] == self.env_step
            if self._stop and not saved:
                self._save()  # interrupted between evaluations: keep the progress
            elif not (self.out / CHECKPOINT_FILE).is_file():
                # e.g. a finished run resumed from a committed resume state (checkpoints are
                # git-ignored): `--resume` at its --steps writes the checkpoint again
                self._save_checkpoint()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            bar.close()
            writer.close()
        return {"env_step": self.env_step, "agent_step": self.agent_step,
                "episodes": self.episode, "eval_return": self.last_eval,
                "interrupted": self._stop}

    def _request_stop(self, signum: int, frame: Any) -> None:
        if self._stop:  # second signal: stop now
            raise KeyboardInterrupt
        self._stop = True
        during = " (the evaluation there is redone on resume)" if self._evaluating else ""
        print(f"\nstopping at env step {self.env_step}{during} (signal {signum}); saving, then "
              f"`python -m pretrain --resume --out {self.out}` continues", file=sys.stderr)

    # -------------------------------------------------------------------------- evaluation
    def evaluate(self, episodes: int | None = None) -> float:
        """Mean return over ``episodes`` evaluation episodes, acting greedily."""
        return float(np.mean(self.evaluate_episodes(episodes)))

    def update(self) -> dict[str, float]:
        """One agent update from a replay batch, as the loop makes every ``update_every`` steps.

        Returns its metrics as floats (with :attr:`lazy_metrics`, after checking the updates
        since the last read-back).

        Raises:
            NonFiniteLossError: If a loss is NaN or inf.
        """
        metrics = self._update(read=True)
        assert metrics is not None
        return metrics

    def _update(self, *, read: bool) -> dict[str, float] | None:
        """An update; its metrics as floats, or ``None`` when lazy and not ``read``."""
        batch = self.buffer.sample(self.cfg.batch_size, generator=self.sample_generator)
        batch = batch.to(self.device)
        std = self.std()
        if not self.lazy_metrics:
            return self.agent.update(batch, std=std, generator=self.generator)
        metrics = self.agent.update(batch, std=std, generator=self.generator, lazy=True)
        self.watch.record(metrics, self.env_step)
        if not read:
            return None
        self.watch.check()
        return read_back(metrics)

    def _check_updates(self) -> None:
        """Reads back the NaN/inf watch of the updates since the last read-back (lazy metrics).

        Raises:
            NonFiniteLossError: Naming the loss and the env step of its update.
        """
        try:
            self.watch.check()
        except NonFiniteLossError as exc:
            raise self._stopped(exc) from None

    def _stopped(self, exc: NonFiniteLossError) -> NonFiniteLossError:
        """The error that stops the run: the loss, the env step of its update, what was kept."""
        step = self.env_step if exc.env_step is None else exc.env_step
        found = ("" if step == self.env_step else
                 f" (found when the updates' metrics were read back at env step {self.env_step})")
        return NonFiniteLossError(f"{exc} at env step {step}; stopped without overwriting the "
                                  f"last good checkpoint in {self.out}{found}", env_step=step)

    def eval_seed(self, i: int) -> int:
        """The env seed of episode ``i`` of the next evaluation.

        By default each evaluation takes new starts: episode ``i`` is draw ``eval_starts + i`` of
        a stream of seeds determined by ``cfg.seed`` (``eval_starts`` counts the evaluation
        episodes run so far and is part of the resume state, so a resumed run goes on with the
        stream exactly as an uninterrupted one). With ``cfg.eval_fixed_starts`` every evaluation
        reuses the same starts.
        """
        if self.cfg.eval_fixed_starts:
            return 10_000_019 + self.cfg.seed * 1000 + i
        entropy = (self.cfg.seed, _EVAL_STREAM_KEY, self.eval_starts + i)
        return int(np.random.SeedSequence(entropy).generate_state(1)[0])

    def evaluate_episodes(self, episodes: int | None = None) -> list[float]:
        """The return of each evaluation episode, in the order of their seeded starts
        (:meth:`eval_seed`); once all are done the stream of starts moves on past them."""
        episodes = self.cfg.eval_episodes if episodes is None else episodes
        returns = []
        for i in range(episodes):
            obs, _ = self.eval_env.reset(seed=self.eval_seed(i))
            if self.planner is not None:
                self.planner.reset()
            total, done = 0.0, False
            while not done:
                if self._stop and self._evaluating:  # preemption's grace period is short
                    raise _EvaluationInterrupted
                action = self._policy_action(obs, explore=False).astype(np.float32)
                obs, reward, terminated, truncated, _ = self.eval_env.step(self._to_env(action))
                total += float(reward)
                done = bool(terminated or truncated)
            returns.append(total)
        self.eval_starts += episodes
        if self.planner is not None:
            self.planner.reset()
        return returns

    def _evaluate_and_save(self, writer: Any, wall: float) -> None:
        self._check_updates()  # never evaluate or keep weights a NaN loss has stepped
        self._evaluating = True
        try:
            self.last_eval = self.evaluate()
        except _EvaluationInterrupted:
            # Acting draws from no RNG the state keeps, so the state before the evaluation is
            # the one after it: the loop saves it, marked for the evaluation to be redone.
            self._eval_pending = True
            return
        finally:
            self._evaluating = False
        self._eval_pending = False
        row = {"env_step": self.env_step, "eval_return": round(self.last_eval, 3),
               "episodes": self.episode, "wall_time_s": round(wall, 1)}
        self.eval_rows.append(row)
        writer.add_scalar("eval/return", self.last_eval, self.env_step)
        writer.flush()
        append_csv(self.out / EVAL_FILE, row)
        self._save()

    # ------------------------------------------------------------------------ save / resume
    def _save(self) -> None:
        """Resume state first, then the library checkpoint; both atomic."""
        self._check_updates()
        tensors: dict[str, torch.Tensor] = {}
        meta: dict[str, Any] = {"config": self.cfg.to_dict(), "optimizers": {}}
        for name, module in self.agent.modules().items():
            tensors.update({f"{name}.{k}": v for k, v in module.state_dict().items()})
        for name, optim in self.agent.optimizers().items():
            t, m = optimizer_to_tensors(f"optim.{name}", optim)
            tensors.update(t)
            meta["optimizers"][name] = m
        tensors.update({f"buffer.{k}": v for k, v in self.buffer.state_dict().items()})
        tensors["rng.generator"] = self.generator.get_state()
        if self.sample_generator is not self.generator:
            tensors["rng.sample_generator"] = self.sample_generator.get_state()
        tensors["rng.torch"] = torch.get_rng_state()
        meta["np_random"] = self.np_random.bit_generator.state
        meta["counters"] = {"env_step": self.env_step, "agent_step": self.agent_step,
                            "episode": self.episode, "last_eval": self.last_eval,
                            "eval_starts": self.eval_starts,
                            "eval_pending": self._eval_pending}
        save_state(self.out / RESUME_FILE, tensors, meta)
        self._save_checkpoint()

    def _save_checkpoint(self) -> None:
        """The library checkpoint (world model, plus actor and critic in DDPG mode)."""
        self._check_updates()
        extra = {}
        if self.agent.policy:
            for name in ("actor", "critic"):
                module = self.agent.modules()[name]
                extra.update({f"{name}.{k}": v for k, v in module.state_dict().items()})
        save_checkpoint(
            self.out, self.agent.model, observation_space=self.spec,
            action_space=self.env.action_space, env_id=self.cfg.env,
            action_repeat=self.cfg.action_repeat, env_steps=self.env_step,
            eval_return=self.last_eval, tensors=extra, pixels=self.cfg.pixel_settings(),
            training={"seed": self.cfg.seed, "mode": self.cfg.mode,
                      "config": self.cfg.to_dict()},
        )

    def _load_resume(self) -> None:
        path = self.out / RESUME_FILE
        if not path.is_file():
            raise FileNotFoundError(f"cannot resume: no {RESUME_FILE} in {self.out}; start the "
                                    "run without --resume")
        tensors, meta = load_state(path)
        # a field an older resume state lacks had its default value then
        saved = {**Config().to_dict(), **meta["config"]}
        for key in ("env", "mode", "action_repeat", "latent_dim", "hidden_dim", "pixels",
                    "inverse_dynamics"):
            if saved[key] != getattr(self.cfg, key):
                raise ValueError(f"cannot resume {self.out}: it was trained with {key}="
                                 f"{saved[key]!r}, this run asks for {getattr(self.cfg, key)!r}")
        for name, module in self.agent.modules().items():
            prefix = name + "."
            module.load_state_dict({k[len(prefix):]: v for k, v in tensors.items()
                                    if k.startswith(prefix)})
        for name, optim in self.agent.optimizers().items():
            optimizer_from_tensors(f"optim.{name}", optim, tensors, meta["optimizers"][name])
        self.buffer.load_state_dict({k[len("buffer."):]: v for k, v in tensors.items()
                                     if k.startswith("buffer.")})
        self.generator.set_state(tensors["rng.generator"])
        if self.sample_generator is not self.generator and "rng.sample_generator" in tensors:
            self.sample_generator.set_state(tensors["rng.sample_generator"])
        torch.set_rng_state(tensors["rng.torch"])
        self.np_random.bit_generator.state = meta["np_random"]
        counters = meta["counters"]
        self.env_step = counters["env_step"]
        self.agent_step = counters["agent_step"]
        if self.sample_generator is not self.generator and "rng.sample_generator" not in tensors:
            # a state from before the host sampler had its own stream: go on with a new one
            # rather than replay the run's first batches
            self.sample_generator.manual_seed(self.cfg.seed * 1_000_003 + self.agent_step)
        self.episode = counters["episode"]
        self.last_eval = counters["last_eval"]
        # an older state lacks the count (its evaluations reused fixed starts): begin the stream
        self.eval_starts = int(counters.get("eval_starts", 0))
        self._eval_pending = bool(counters.get("eval_pending", False))
        for name in (EVAL_FILE, LOSSES_FILE, EPISODES_FILE):
            drop_rows_after(self.out / name, self.env_step)


class _EvaluationInterrupted(Exception):
    """A stop request ended the loop's evaluation before its last episode was done."""
