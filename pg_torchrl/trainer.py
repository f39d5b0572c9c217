"""The on-policy loop: collect → estimate → update → log / evaluate / checkpoint.

Read top to bottom, :meth:`Trainer.train` is the data flow of DESIGN.md. The trainer reads the config once,
at construction, and builds every box from it; what differs between algorithms — the loss and how a batch
becomes an update — comes from the registry (:mod:`pg_torchrl.algorithms`).
"""
from __future__ import annotations

import fcntl
import functools
import math
import os
import shutil
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import ProbabilisticTensorDictSequential
from torchrl.checkpoint import GlobalRNGState, StopOnSignal
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

from pg_torchrl._io import atomic_write
from pg_torchrl.algorithms import ALGORITHMS, make_estimator
from pg_torchrl.checkpoint import CHECKPOINT_FORMAT, load_checkpoint, save_checkpoint
from pg_torchrl.config import ConfigError, TrainConfig, check_resume, to_dict
from pg_torchrl.envs import VectorGymEnv, fit_obs_norm, make_env
from pg_torchrl.models import make_actor, make_actor_critic, orthogonal_init_, reset_exploration_noise
from pg_torchrl.obs_norm import RunningObsNorm
from pg_torchrl.reward_norm import RewardNormalization
from pg_torchrl.shaping import PotentialShaping, make_potential
from pg_torchrl.updates import NonFiniteLossError, linear_schedule

__all__ = ["Trainer", "History", "NonFiniteLossError", "TrainingInterrupted", "evaluate", "trainer_from_checkpoint"]



class TrainingInterrupted(Exception):
    """A first Ctrl-C / SIGTERM: the iteration in progress was finished and ``checkpoint`` (at ``frames``)
    saved; ``pg-torchrl resume`` continues from it exactly."""

    def __init__(self, signal: str, frames: int, checkpoint: Path):
        super().__init__(f"{signal} at {frames} frames; checkpoint saved: {checkpoint}")
        self.signal, self.frames, self.checkpoint = signal, frames, checkpoint


@torch.no_grad()
def evaluate(actor: ProbabilisticTensorDictSequential, env: EnvBase, *, seed: int | None = None,
             max_steps: int = 100_000) -> np.ndarray:
    """The true return of the first episode of each of ``env``'s sub-envs under the deterministic policy
    (mode / mean action). Returns one return per sub-env. With ``seed``, the envs are reseeded first, so the
    result is a function of the weights alone: the same parameters give the same returns however often and
    whenever they are evaluated."""
    if seed is not None:
        env.set_seed(seed)
    param = next(actor.parameters(), None)
    device = env.device if param is None else param.device  # e.g. the policy on the GPU, the envs on the CPU
    n = env.batch_size[0]
    returns = torch.zeros(n, device=env.device)
    finished = torch.zeros(n, dtype=torch.bool, device=env.device)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        for _ in range(max_steps):
            td = actor(td) if device == env.device else actor(td.to(device)).to(env.device)
            td, next_td = env.step_and_maybe_reset(td)
            reward = td.get(("next", "reward")).reshape(n)
            returns += torch.where(finished, torch.zeros_like(reward), reward)
            finished |= td.get(("next", "done")).reshape(n)
            if finished.all():
                break
            td = next_td
    return returns.cpu().numpy()


@dataclass
class History:
    """What the learning curve plots: env steps against training and evaluation returns."""

    frames: list[int] = field(default_factory=list)
    train_return: list[float] = field(default_factory=list)
    eval_frames: list[int] = field(default_factory=list)
    eval_return: list[float] = field(default_factory=list)
    eval_std: list[float] = field(default_factory=list)
    eval_seconds: list[float] = field(default_factory=list)  # training wall-clock at each evaluation

    def seconds_to(self, threshold: float) -> float | None:
        """Training wall-clock (collection and updates; evaluations excluded) at the first evaluation whose
        mean return is ≥ ``threshold`` (None: never, or not known: a run resumed from a checkpoint that did
        not record training time)."""
        t = next((t for t, r in zip(self.eval_seconds, self.eval_return) if r >= threshold), None)
        return None if t is None or math.isnan(t) else t

    def first_reach(self, threshold: float) -> int | None:
        """Env steps at the first evaluation whose mean return is ≥ ``threshold`` (None: never)."""
        return next((f for f, r in zip(self.eval_frames, self.eval_return) if r >= threshold), None)


class Trainer:
    """Builds every box of the data flow from a :class:`~pg_torchrl.config.TrainConfig` and runs it.

    ``Trainer(cfg).train()`` returns a summary dict (final evaluation return, frames, paths). The run
    directory holds the logger output, ``checkpoint.pt`` (atomic), ``config.yaml`` and
    ``learning_curve.png``.
    """

    def __init__(self, cfg: TrainConfig, *, run_dir: str | Path | None = None, existing_run: bool = False,
                 lock: bool | None = None, schedule: tuple[int, float] = (0, 1.0)):
        """``run_dir``: where the run goes (default ``<logger.run_dir>/<logger.name or a unique name>``);
        a new run refuses a directory that already holds one unless ``logger.overwrite``. ``existing_run``:
        the directory of a checkpoint (resume, evaluate). ``lock`` (default: unless evaluating an existing
        run) holds a file lock on the directory, refusing a second process. ``schedule``: ``(batch, factor)``
        the annealing continues from (a resumed run whose budget changed; see :func:`trainer_from_checkpoint`)."""
        self.cfg = cfg
        torch.set_num_threads(cfg.num_threads)
        torch.manual_seed(cfg.seed)
        np.random.seed(cfg.seed)
        self.run_dir = self._claim_run_dir(run_dir, existing_run)
        self._lock_file = None
        self._wants_lock = lock if lock is not None else not existing_run
        if self._wants_lock:
            self._lock()
        self.eval_seed = cfg.seed + 10_000
        self.obs_norm = fit_obs_norm(cfg.env.id, seed=cfg.seed) if cfg.env.normalize_obs else None
        if cfg.env.running_obs_norm:  # updated by the training env's steps; evaluation reads the same, frozen
            self.obs_norm = RunningObsNorm.for_env(cfg.env.id)
        shaping = None
        if cfg.env.shaping != "none":  # the training reward only; evaluation reports the true return
            shaping = PotentialShaping(make_potential(cfg.env.shaping, cfg.env.shaping_scale), gamma=cfg.estimator.gamma)
        self.shaping = shaping
        self.reward_norm = None  # the training reward only, as shaping
        if cfg.env.normalize_reward:  # with worker processes: applied to each batch here (see _make_collector)
            self.reward_norm = RewardNormalization(gamma=cfg.estimator.gamma, clip=cfg.env.reward_clip,
                                                   num_envs=cfg.env.num_envs * cfg.collector.num_workers)
        m = cfg.model
        self.clip_actions = m.continuous_distribution != "normal"  # the env gets the sample clipped to its box
        self.env = make_env(cfg.env.id, cfg.env.num_envs, seed=cfg.seed, obs_norm=self.obs_norm,
                            reward_shaping=shaping, reward_norm=self.reward_norm, backend=cfg.env.backend,
                            clip_actions=self.clip_actions)
        self.eval_obs_norm = None if self.obs_norm is None else \
            self.obs_norm.frozen() if isinstance(self.obs_norm, RunningObsNorm) else self.obs_norm.clone()
        self.eval_env = make_env(cfg.env.id, cfg.eval.episodes, obs_norm=self.eval_obs_norm,
                                 clip_actions=self.clip_actions)  # envs: on the CPU
        net = {"hidden_sizes": m.hidden_sizes, "activation": m.activation,
               "continuous_distribution": m.continuous_distribution, "init_log_std": m.init_log_std,
               "exploration": m.exploration, "sde_sample_freq": m.sde_sample_freq}
        if m.critic:
            self.actor, self.critic = make_actor_critic(self.env, shared=m.shared, **net)
            self.critic.to(cfg.device)
        else:
            self.actor, self.critic = make_actor(self.env, **net), None
        if m.init == "orthogonal":
            orthogonal_init_(self.actor, output_gain=0.01)
            if self.critic is not None:  # a shared trunk is re-drawn here, still orthogonal
                orthogonal_init_(self.critic, output_gain=1.0)
        self.actor.to(cfg.device)
        algorithm = ALGORITHMS[cfg.algorithm]
        self.estimator = make_estimator(cfg.estimator, self.critic)
        self.loss = algorithm.loss(self.actor, self.critic, cfg).make_value_estimator(self.estimator)
        c = cfg.collector
        self.schedule = schedule
        remaining = linear_schedule(c.frames_per_batch, c.total_frames, start=schedule[0], factor=schedule[1])
        self.update = algorithm.update(self.loss, cfg, remaining)
        self.logger = self._make_logger()
        self.history = History()
        self.iteration = 0
        self.frames = 0
        self.seconds = 0.0  # training wall-clock so far (collection + updates), across resumes
        self.last_checkpoint: tuple[int, Path] | None = None  # (frames, path) of the newest checkpoint on disk
        self._env_restored = False
        # the envs run in this process (self.env, exact resume) or in workers (self.env only gives the specs)
        self.in_process = cfg.collector.num_workers == 1 and cfg.collector.backend == "local"

    def _claim_run_dir(self, run_dir: str | Path | None, existing_run: bool) -> Path:
        """The run's directory, created. A default name is made unique (``_2``, ``_3``, ... for runs started
        in the same second); a named one that already holds a run is refused unless ``logger.overwrite``."""
        cfg = self.cfg
        self._replace = False
        if existing_run:
            path = Path(run_dir)
            if not path.is_dir():
                raise ConfigError(f"run directory {str(path)!r} does not exist")
            return path
        if run_dir is None and not cfg.logger.name:
            base = Path(cfg.logger.run_dir) / (
                f"{cfg.algorithm}_{cfg.env.id}_{cfg.estimator.name}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}")
            base.parent.mkdir(parents=True, exist_ok=True)
            for k in range(1, 10_000):
                path = base if k == 1 else base.with_name(f"{base.name}_{k}")
                try:
                    path.mkdir()  # atomic: two processes never get the same directory
                    return path
                except FileExistsError:
                    continue
            raise ConfigError(f"no free run directory name beside {str(base)!r}")
        path = Path(run_dir) if run_dir is not None else Path(cfg.logger.run_dir) / cfg.logger.name
        held = [p.name for p in (path / "checkpoint.pt", path / "config.yaml", path / "logs") if p.exists()]
        self._replace = bool(held)
        if held and not cfg.logger.overwrite:
            raise ConfigError(
                f"run directory {str(path)!r} already holds a run ({', '.join(held)}): choose another logger.name, "
                f"continue it with `pg-torchrl resume {path / 'checkpoint.pt'}`, or replace it with "
                "logger.overwrite=true")
        path.mkdir(parents=True, exist_ok=True)
        return path

    def _lock(self) -> None:
        """An exclusive lock on ``<run_dir>/.lock`` for this trainer's life (released by the OS if the process
        dies); then what a replaced run or a killed write left behind is removed."""
        f = open(self.run_dir / ".lock", "a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            pid = f.read().strip() or "?"
            f.close()
            raise ConfigError(f"run directory {str(self.run_dir)!r} is in use by another process (pid {pid})") from None
        f.seek(0), f.truncate(), f.write(str(os.getpid())), f.flush()
        self._lock_file = f
        for stale in self.run_dir.glob(".*.tmp*"):  # an atomic write killed before its rename
            stale.unlink()
        if self._replace:  # logger.overwrite=true on a directory that held a run
            for name in ("checkpoint.pt", "config.yaml", "learning_curve.png"):
                (self.run_dir / name).unlink(missing_ok=True)
            shutil.rmtree(self.run_dir / "logs", ignore_errors=True)

    def close(self) -> None:
        """Release the run directory's lock."""
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None

    def _make_logger(self):
        backend = self.cfg.logger.backend
        if backend == "csv":
            from torchrl.record.loggers import CSVLogger

            logger = CSVLogger(exp_name="logs", log_dir=str(self.run_dir))
            for sub in ("texts", "videos"):  # made by TorchRL's CSV logger, never written by a run
                d = self.run_dir / "logs" / sub
                if d.is_dir() and not any(d.iterdir()):
                    d.rmdir()
            return logger
        if backend == "tensorboard":
            from torchrl.record.loggers import TensorboardLogger

            try:
                return TensorboardLogger(exp_name="logs", log_dir=str(self.run_dir))
            except ImportError:
                raise ImportError(
                    "logger.backend=tensorboard needs the tensorboard package: "
                    "pip install -c constraints.txt -e '.[tensorboard]' (or use logger.backend=csv)"
                ) from None
        return None

    def _log(self, scalars: dict[str, float]) -> None:
        if self.logger is not None:
            for key, value in scalars.items():
                self.logger.log_scalar(key, value, step=self.frames)

    def state_dict(self) -> dict:
        """Everything the rest of the run depends on, between two iterations: networks, the update rule's
        state (optimizer, counter, carried episodes, β, ε), observation and reward statistics, every RNG (Python, numpy,
        torch), the envs (for the ``vector`` backend: the gymnasium envs themselves, their episode counters
        and current observation), counters, the history and the annealing anchor. Plain tensors, numbers,
        strings and bytes: it loads with ``torch.load(weights_only=True)``."""
        base = getattr(self.env, "base_env", self.env)
        return {
            "format_version": CHECKPOINT_FORMAT,
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict() if self.critic is not None else None,
            "obs_norm": self.obs_norm.state_dict() if self.obs_norm is not None else None,
            "reward_norm": self.reward_norm.state_dict() if self.reward_norm is not None else None,
            "update": self.update.state_dict(),
            "config": to_dict(self.cfg),
            "iteration": self.iteration,
            "frames": self.frames,
            "seconds": self.seconds,
            "history": dict(self.history.__dict__),
            "rng": GlobalRNGState().state_dict(),
            "env": base.run_state() if isinstance(base, VectorGymEnv) and self.frames and self.in_process else None,
            "schedule": {"start": self.schedule[0], "factor": self.schedule[1],
                         "total_frames": self.cfg.collector.total_frames},
        }

    def load_state_dict(self, state: dict, *, weights_only: bool = False) -> None:
        """Restore the networks and observation statistics; unless ``weights_only``, also everything else
        :meth:`state_dict` holds, so that :meth:`train` continues exactly where the checkpoint was taken."""
        self.actor.load_state_dict(state["actor"])
        if self.critic is not None:
            if state["critic"] is None:
                raise ValueError("the checkpoint has no critic but the config asks for one (model.critic)")
            self.critic.load_state_dict(state["critic"])
        if self.obs_norm is not None and state["obs_norm"] is not None:
            self.obs_norm.load_state_dict(state["obs_norm"])
            self.eval_obs_norm.load_state_dict(state["obs_norm"])
        if weights_only:
            return
        self.update.load_state_dict(state["update"])
        if self.reward_norm is not None and state.get("reward_norm") is not None:
            self.reward_norm.load_state_dict(state["reward_norm"])
        self.iteration, self.frames = state["iteration"], state["frames"]
        self.seconds = state.get("seconds", math.nan)  # NaN: a checkpoint from before training time was kept
        self.history = History(**state["history"])
        missing = len(self.history.eval_return) - len(self.history.eval_seconds)
        self.history.eval_seconds = [math.nan] * missing + self.history.eval_seconds
        GlobalRNGState().load_state_dict(state["rng"])
        base = getattr(self.env, "base_env", self.env)
        if state.get("env") is not None and isinstance(base, VectorGymEnv):
            base.set_run_state(state["env"])  # the collector's first reset continues the envs
            self._env_restored = True
        self.last_checkpoint = (self.frames, self.run_dir / "checkpoint.pt")

    def checkpoint(self) -> Path:
        """Write ``checkpoint.pt`` atomically, after flushing the logs (a kill never leaves a checkpoint
        ahead of its logs)."""
        experiment = getattr(self.logger, "experiment", None)
        for f in getattr(experiment, "files", {}).values():  # TorchRL's CSV logger: one open file a scalar
            f.flush()
        if hasattr(experiment, "flush"):  # TensorBoard's SummaryWriter
            experiment.flush()
        path = self.run_dir / "checkpoint.pt"
        save_checkpoint(path, self.state_dict())
        self.last_checkpoint = (self.frames, path)
        return path

    def _cut_logs(self) -> None:
        """A resumed run's CSV logs, cut back to the checkpoint: rows past its frames were written after it
        by the run that was killed, and will be written again (TensorBoard's event files cannot be cut)."""
        for csv in (self.run_dir / "logs" / "scalars").rglob("*.csv"):
            lines = csv.read_text().splitlines(keepends=True)
            kept = [line for line in lines if line.strip() and int(float(line.split(",", 1)[0])) <= self.frames]
            if len(kept) != len(lines):
                csv.write_text("".join(kept))

    def evaluate(self) -> tuple[float, float]:
        """Evaluate the current weights (the same episodes every time: a function of the weights) and
        record it. Non-finite returns raise :class:`NonFiniteLossError`."""
        returns = evaluate(self.actor, self.eval_env, seed=self.eval_seed)
        if not np.isfinite(returns).all():
            raise NonFiniteLossError(f"evaluation returns {returns.tolist()} on {self.cfg.env.id} at {self.frames} "
                                     "frames are not finite")
        self.history.eval_frames.append(self.frames)
        self.history.eval_return.append(float(returns.mean()))
        self.history.eval_std.append(float(returns.std()))
        self.history.eval_seconds.append(self.seconds)
        self._log({"eval/episode_return": float(returns.mean()), "eval/episode_return_std": float(returns.std())})
        return float(returns.mean()), float(returns.std())

    def train(self) -> dict:
        """Run to ``collector.total_frames`` (from where a loaded checkpoint left off); returns a summary.
        The run directory stays locked while it runs."""
        if self._wants_lock and self._lock_file is None:
            self._lock()
        try:
            return self._train()
        finally:
            self.close()

    def _train(self) -> dict:
        cfg = self.cfg
        atomic_write(self.run_dir / "config.yaml", lambda f: f.write(_yaml(to_dict(cfg)).encode()))
        remaining = cfg.collector.total_frames - self.frames  # < total when resuming
        if self.frames:
            self._cut_logs()
        if not self._env_restored:
            self.update.start()  # the collector resets the envs: carried episodes can never finish
        self._env_restored = False
        rng = GlobalRNGState().state_dict()  # building the collector runs the policy once: not part of the run
        collector = self._make_collector(max(remaining, cfg.collector.frames_per_batch))
        GlobalRNGState().load_state_dict(rng)
        reset_exploration_noise(self.actor)  # gSDE: fresh noise for each rollout, drawn at its first step
        # The collector steps the very module we train when it runs in this process on this device: then
        # there is nothing to sync, and update_policy_weights_() would copy every weight onto itself
        # (docs/benchmarks.md, "The fast paths"). Workers hold their own copy: synced after every update.
        sync_weights = not self.in_process or collector.policy is not self.actor
        bar = _progress(cfg.collector.total_frames, cfg.logger.progress)
        bar.update(self.frames)
        last_return = float("nan")
        update_seconds, start_frames = 0.0, self.frames
        start = time.perf_counter()
        run_seconds = 0.0  # this call's share of self.seconds
        tick = start  # self.seconds counts collection and updates, not evaluations or checkpoints
        # a first Ctrl-C / SIGTERM: finish this iteration, save, stop; a second: stop at once
        with StopOnSignal() as stop:
            try:
                for batch in collector if remaining > 0 else ():  # [B, T]; workers: [W·B, T], rows fixed
                    if batch.batch_dims == 3:  # RayCollector stacks the workers' [B, T] batches
                        batch = batch.reshape(-1, batch.shape[-1])
                    if self._batch_reward_norm:
                        self.reward_norm.apply_to_batch(batch)
                    n = batch.numel()
                    done = batch.get(("next", "done")).squeeze(-1)
                    batch_return = float(batch.get(("next", "episode_reward"))[done].mean()) if done.any() else math.nan
                    last_return = batch_return if done.any() else last_return
                    t_update = time.perf_counter()
                    logs = self.update(batch)
                    reset_exploration_noise(self.actor)
                    if sync_weights:
                        collector.update_policy_weights_()
                    self.iteration, self.frames = self.iteration + 1, self.frames + n
                    now = time.perf_counter()
                    update_seconds += now - t_update
                    run_seconds += now - tick
                    self.seconds += now - tick
                    fps = (self.frames - start_frames) / run_seconds
                    self.history.frames.append(self.frames)
                    self.history.train_return.append(batch_return)  # NaN: no episode finished in this batch
                    logs.update({"train/episode_return": batch_return, "train/fps": fps})
                    if self.iteration % cfg.logger.log_interval == 0:
                        self._log({k: v for k, v in logs.items() if math.isfinite(v)})
                    if cfg.eval.interval and self.iteration % cfg.eval.interval == 0:
                        self.evaluate()
                    if cfg.logger.checkpoint_interval and self.iteration % cfg.logger.checkpoint_interval == 0:
                        self.checkpoint()
                    bar.update(n)
                    postfix = {"return": f"{last_return:.1f}", "fps": f"{fps:.0f}"}
                    if self.history.eval_return:
                        postfix["eval"] = f"{self.history.eval_return[-1]:.1f}"
                    bar.set_postfix(postfix, refresh=False)  # tqdm redraws at its own pace
                    if stop.requested:
                        raise TrainingInterrupted(stop.signal_name, self.frames, self.checkpoint())
                    tick = time.perf_counter()
            finally:  # a KeyboardInterrupt (a second signal) saves nothing: the envs or the parameters may be
                # halfway through an iteration; the last checkpoint stays (self.last_checkpoint says which)
                bar.close()
                collector.shutdown()
        train_seconds = time.perf_counter() - start
        if self.history.eval_frames and self.history.eval_frames[-1] == self.frames:
            eval_mean, eval_std = self.history.eval_return[-1], self.history.eval_std[-1]
        else:
            eval_mean, eval_std = self.evaluate()
        ckpt = self.checkpoint()
        png = self.plot()
        return {
            "eval_return": eval_mean,
            "eval_return_std": eval_std,
            "frames": self.frames,
            "train_seconds": train_seconds,
            "update_seconds": update_seconds,  # estimator + loss + optimizer; the rest is collection/logging
            # training frames/s: collection and updates, evaluations and checkpoints excluded
            "fps": (self.frames - start_frames) / max(run_seconds, 1e-9),
            "run_dir": str(self.run_dir),
            "checkpoint": str(ckpt),
            "learning_curve": str(png),
        }

    def _make_collector(self, total_frames: int):
        """TorchRL's collector for this run. One worker on this machine: a ``Collector`` over ``self.env`` in
        this process. More: ``Collector(num_collectors=N, sync=True)`` (a ``MultiSyncCollector``) whose
        worker processes each build ``env.num_envs`` envs with :func:`~pg_torchrl.envs.make_env`, their
        batches concatenated along the env dimension (``[N·B, T]``, worker ``i``'s envs always in rows
        ``i·B … i·B + B − 1``, so per-env carries stay valid); or, with ``collector.backend: ray``,
        TorchRL's ``RayCollector`` with the same workers as Ray actors. Workers get their weights after every
        update, their own seeds (TorchRL's ``set_seed`` chain from ``seed``, renewed on resume so that the
        envs do not replay the run's start); worker processes ignore SIGINT (the training process decides
        what a Ctrl-C does, and shuts them down)."""
        cfg, c = self.cfg, self.cfg.collector
        self._batch_reward_norm = False
        # the envs step on the CPU; the policy, and the batches the updates read, are on cfg.device
        devices = {"env_device": "cpu", "policy_device": cfg.device, "storing_device": cfg.device}
        if self.in_process:  # no ("collector", "traj_ids"): nothing reads it, and it costs ~15% of a step
            return Collector(self.env, self.actor, frames_per_batch=c.frames_per_batch, total_frames=total_frames,
                             auto_register_policy_transforms=False, track_traj_ids=False, **devices)
        # the envs of a worker: everything of the training env but reward normalization, whose statistics
        # must stay in this process (the checkpoint holds them): it is applied to each batch here instead
        make_worker_env = functools.partial(make_env, cfg.env.id, cfg.env.num_envs, obs_norm=self.obs_norm,
                                            reward_shaping=self.shaping, backend=cfg.env.backend,
                                            clip_actions=self.clip_actions)
        self._batch_reward_norm = self.reward_norm is not None
        seed = cfg.seed if not self.frames else int(np.random.SeedSequence([cfg.seed, self.frames]).generate_state(1)[0])
        if c.backend == "ray":
            from torchrl.collectors.distributed import RayCollector

            # RayCollector.set_seed seeds the actors' envs only (the process workers' torch and numpy too):
            # each actor's env factory seeds its process's generators, which sample the actions
            factories = [functools.partial(_seeded, int(np.random.SeedSequence([seed, i]).generate_state(1)[0]),
                                           make_worker_env) for i in range(c.num_workers)]
            init = {"address": c.ray_address} if c.ray_address else {"num_cpus": max(os.cpu_count() or 1, c.num_workers)}
            collector = RayCollector(
                factories, self.actor, num_collectors=c.num_workers, sync=True,
                frames_per_batch=c.frames_per_batch, total_frames=total_frames,
                ray_init_config={**_RAY_INIT, **init},
                remote_configs={"num_cpus": 1},  # one CPU per actor
                collector_kwargs={"auto_register_policy_transforms": False},
                **devices,
            )
            collector.update_policy_weights_()  # initializes the weight sync (TorchRL warns without it)
        else:
            from torchrl.weight_update import SharedMemWeightSyncScheme


            collector = Collector(
                make_worker_env, self.actor, num_collectors=c.num_workers, sync=True, cat_results=0,
                use_buffers=True, frames_per_batch=c.frames_per_batch, total_frames=total_frames,
                num_threads=cfg.num_threads, init_fn=_ignore_sigint, auto_register_policy_transforms=False,
                # workers keep a private copy of the weights, replaced by update_policy_weights_() only
                weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
                **devices,
            )
        collector.set_seed(seed)
        return collector

    def plot(self) -> Path:
        from pg_torchrl.plotting import plot_history

        path = self.run_dir / "learning_curve.png"
        plot_history(self.history, title=f"{self.cfg.algorithm} / {self.cfg.estimator.name} on {self.cfg.env.id}",
                     path=path)
        return path


def _seeded(seed: int, make) -> EnvBase:
    """``make()`` after seeding this process's torch and numpy generators (a Ray actor's env factory)."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    return make()


def _ignore_sigint() -> None:
    """In a collector worker: a Ctrl-C at the terminal reaches the whole process group; the training process
    alone handles it (finish the iteration, save, then shut the workers down)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


_RAY_INIT = {"ignore_reinit_error": False, "include_dashboard": False, "log_to_driver": False}


def _progress(total: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="frames", disable=not enabled, dynamic_ncols=True)


def _yaml(data: dict) -> str:
    from omegaconf import OmegaConf

    return OmegaConf.to_yaml(OmegaConf.create(data))


def trainer_from_checkpoint(
    path: str | Path, overrides: list[str] | tuple[str, ...] = (), *, resume: bool = False
) -> tuple[Trainer, dict]:
    """Rebuild a Trainer from a checkpoint: its config (with ``key=value`` overrides, e.g.
    ``eval.episodes=20`` or a larger ``collector.total_frames``), networks and observation statistics;
    with ``resume=True`` also everything else, so that ``train()`` continues the run exactly, in the
    checkpoint's directory (its logs cut back to the checkpoint).

    Budget rule on resume: a smaller ``collector.total_frames`` than the checkpoint's frames is refused; a
    larger one continues the annealing from where it was: the factor the checkpoint's schedule had reached
    decays linearly from there to 0 at the new end (no jump)."""
    from pg_torchrl.config import apply_overrides, from_dict

    state = load_checkpoint(path)
    saved = from_dict(state["config"])
    cfg = apply_overrides(saved, overrides)
    schedule = (0, 1.0)
    if resume:
        check_resume(saved, cfg, state["frames"])
        anchor = state["schedule"]
        schedule = (anchor["start"], anchor["factor"])
        if cfg.collector.total_frames != anchor["total_frames"] and state["iteration"]:
            fpb = cfg.collector.frames_per_batch
            before = linear_schedule(fpb, anchor["total_frames"], start=anchor["start"], factor=anchor["factor"])
            schedule = (state["iteration"], before(state["iteration"] - 1))
    else:
        cfg.logger.backend = "none"
    trainer = Trainer(cfg, run_dir=Path(path).parent, existing_run=True, lock=resume, schedule=schedule)
    trainer.load_state_dict(state, weights_only=not resume)
    return trainer, state
