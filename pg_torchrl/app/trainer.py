"""The on-policy loop: collect → estimate → update → log / evaluate / checkpoint.

Read top to bottom, :meth:`Trainer.train` is the data flow of docs/architecture.md. The trainer reads the
config once, at construction: its parts come from :mod:`~pg_torchrl.app.build` (or from the caller: an env,
an actor, a critic of their own), and what differs between algorithms — the loss and how a batch becomes an
update — from the registry (:mod:`pg_torchrl.app.algorithms`).
"""
from __future__ import annotations

import contextlib
import dataclasses
import gc
import math
import os
import time
from pathlib import Path

import numpy as np
import torch
from torchrl.checkpoint import GlobalRNGState, StopOnSignal

from pg_torchrl.app import faults, logs
from pg_torchrl.app._io import atomic_write
from pg_torchrl.app.algorithms import ALGORITHMS, make_estimator
from pg_torchrl.app.build import EnvFactory, build_parts
from pg_torchrl.app.checkpoint import CheckpointError, load_checkpoint, restore_run, run_state, save_checkpoint
from pg_torchrl.app.collectors import make_collector
from pg_torchrl.app.config import ConfigError, TrainConfig, check_resume, to_dict
from pg_torchrl.app.evaluation import History, evaluate
from pg_torchrl.app.progress import Progress
from pg_torchrl.app.record import EvalVideos
from pg_torchrl.app.rundir import RunDir
from pg_torchrl.envs import VectorGymEnv
from pg_torchrl.models import reset_exploration_noise
from pg_torchrl.updates import NonFiniteLossError, linear_schedule

__all__ = ["Trainer", "History", "NonFiniteLossError", "TrainingInterrupted", "evaluate", "trainer_from_checkpoint"]


def _compile_cache() -> None:
    """torch.compile's code cache: ``TORCHINDUCTOR_CACHE_DIR`` when set, else ``$XDG_CACHE_HOME/pg_torchrl/
    torchinductor`` (``~/.cache`` without it), which outlives the run and the machine's /tmp."""
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "pg_torchrl" / "torchinductor"
    os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", str(cache))


class TrainingInterrupted(Exception):
    """A first Ctrl-C / SIGTERM: the iteration in progress was finished and ``checkpoint`` (at ``frames``)
    saved; ``pg-torchrl resume`` continues from it exactly."""

    def __init__(self, signal: str, frames: int, checkpoint: Path):
        super().__init__(f"{signal} at {frames} frames; checkpoint saved: {checkpoint}")
        self.signal, self.frames, self.checkpoint = signal, frames, checkpoint


class Trainer:
    """Runs the data flow on a :class:`~pg_torchrl.app.config.TrainConfig`'s parts.

    ``Trainer(cfg).train()`` returns a summary dict (final evaluation return, frames, paths). ``env`` (a
    callable ``(num_envs, seed) -> torchrl.envs.EnvBase``), ``actor`` and ``critic`` replace the config's
    env and networks (see :func:`~pg_torchrl.app.build.build_parts`). The run directory holds the logger
    output, ``checkpoint.pt`` (atomic), ``config.yaml``, ``learning_curve.png`` and, with ``eval.record_every``,
    ``videos/``.

    ``run_dir``: where the run goes (default ``<logger.run_dir>/<logger.name or a unique name>``); a new run
    refuses a directory that already holds one unless ``logger.overwrite``. ``existing_run``: the directory
    of a checkpoint (resume, evaluate). ``lock`` (default: unless evaluating an existing run) holds a file
    lock on the directory, refusing a second process; a run refused while it is built removes the directory
    it created. ``schedule``: ``(batch, factor)`` the annealing continues from (a resumed run whose budget
    changed; see :func:`trainer_from_checkpoint`); a factor of 0 with annealing on is refused (no step size).
    """

    def __init__(self, cfg: TrainConfig, *, env: EnvFactory | None = None, actor=None, critic=None,
                 run_dir: str | Path | None = None, existing_run: bool = False, lock: bool | None = None,
                 schedule: tuple[int, float] = (0, 1.0)):
        if critic is not None and not cfg.model.critic:  # a given critic is the run's critic
            cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, critic=True))
        self.cfg = cfg
        torch.set_num_threads(cfg.num_threads)
        torch.manual_seed(cfg.seed)
        np.random.seed(cfg.seed)
        self.dir = RunDir(cfg, run_dir, existing=existing_run)
        self.run_dir = self.dir.path
        self._wants_lock = lock if lock is not None else not existing_run
        if self._wants_lock:
            self.dir.lock()
        try:
            self._build(cfg, env, actor, critic, schedule)
        except BaseException:
            self.dir.discard()  # the lock file, and the directory if this run made it and wrote nothing else
            raise

    def _build(self, cfg: TrainConfig, env, actor, critic, schedule: tuple[int, float]) -> None:
        self.eval_seed = cfg.seed + 10_000
        self.parts = build_parts(cfg, env=env, actor=actor, critic=critic)
        self.env, self.eval_env = self.parts.env, self.parts.eval_env
        self.actor, self.critic = self.parts.actor, self.parts.critic
        # the envs run in this process (self.env, exact resume) or in workers (self.env only gives the specs)
        self.in_process = cfg.collector.num_workers == 1 and cfg.collector.backend == "local"
        base = getattr(self.env, "base_env", self.env)
        self.vector_env = base if isinstance(base, VectorGymEnv) and self.in_process else None  # saved state
        algorithm = ALGORITHMS[cfg.algorithm]
        self.estimator = make_estimator(cfg.estimator, self.critic)
        self.loss = algorithm.loss(self.actor, self.critic, cfg).make_value_estimator(self.estimator)
        self.schedule = schedule
        c = cfg.collector
        if schedule[1] <= 0 and annealed_keys(cfg):
            raise ConfigError(f"the annealing of {', '.join(annealed_keys(cfg))} starts at factor {schedule[1]}: "
                              "every batch would train with step size 0")
        self.update = algorithm.update(self.loss, cfg, linear_schedule(c.frames_per_batch, c.total_frames,
                                                                       start=schedule[0], factor=schedule[1]))
        if cfg.optim.compile:
            _compile_cache()
            self.update.compile()
        self.logger = logs.make_logger(cfg, self.run_dir)
        self.videos = EvalVideos(cfg, self.run_dir)  # its env is made at the first video
        self.history = History()
        self.iteration = self.frames = 0
        self.seconds = 0.0  # training wall-clock so far (collection + updates), across resumes
        self.update_seconds = 0.0  # the updates' share of it (estimator, loss, optimizer), across resumes
        self.last_checkpoint: tuple[int, Path] | None = None  # (frames, path) of the newest checkpoint on disk
        self.env_restored = False  # a checkpoint's env state is armed for the collector's first reset

    def state_dict(self) -> dict:
        """Everything the rest of the run depends on (:func:`~pg_torchrl.app.checkpoint.run_state`)."""
        return run_state(self)

    def load_state_dict(self, state: dict, *, weights_only: bool = False) -> None:
        """Restore the networks and observation statistics; unless ``weights_only``, also everything else."""
        restore_run(self, state, weights_only=weights_only)

    def close(self) -> None:
        """End the logger's run (wandb, mlflow) and release the run directory's lock."""
        if self.logger is not None:
            logs.close(self.logger)
        self.videos.close()
        self.dir.release()

    def checkpoint(self) -> Path:
        """Write ``checkpoint.pt`` atomically, after flushing the logs (a kill never leaves a checkpoint
        ahead of its logs)."""
        logs.flush(self.logger)
        path = self.run_dir / "checkpoint.pt"
        save_checkpoint(path, self.state_dict())
        self.last_checkpoint = (self.frames, path)
        return path

    def evaluate(self) -> tuple[float, float]:
        """Evaluate the current weights (the same episodes every time: a function of the weights) and
        record it. Non-finite returns raise :class:`NonFiniteLossError`."""
        returns = evaluate(self.actor, self.eval_env, seed=self.eval_seed)
        if not np.isfinite(returns).all():
            raise NonFiniteLossError(f"evaluation returns {returns.tolist()} on {self.cfg.env.id} at {self.frames} "
                                     "frames are not finite")
        mean, std = float(returns.mean()), float(returns.std())
        self.history.record_eval(self.frames, mean, std, self.seconds)
        logs.log_scalars(self.logger, {"eval/episode_return": mean, "eval/episode_return_std": std}, self.frames)
        return mean, std

    def record_video(self) -> Path:
        """A video of one episode of the current deterministic policy at ``frames`` into
        ``videos/eval_<frames>.mp4`` (:class:`~pg_torchrl.app.record.EvalVideos`), also to the logger where it
        takes videos (:func:`~pg_torchrl.app.logs.log_video`); returns its path."""
        path, frames, fps = self.videos.record(self.actor, self.parts.eval_obs_norm, self.frames)
        logs.log_video(self.logger, "eval/video", path, frames, self.frames, fps)
        return path

    def train(self) -> dict:
        """Run to ``collector.total_frames`` (from where a loaded checkpoint left off); returns a summary.
        The run directory stays locked while it runs."""
        if self._wants_lock and not self.dir.locked:
            self.dir.lock()
        try:
            with faults.reported(self), frozen_heap():  # a fault: one line naming it, where, and the checkpoint
                return _run(self)
        finally:
            self.close()

    def _final_evaluation(self) -> tuple[float, float]:
        """The last evaluation if it is of the current weights, else a new one."""
        if self.history.eval_frames and self.history.eval_frames[-1] == self.frames:
            return self.history.eval_return[-1], self.history.eval_std[-1]
        return self.evaluate()

    def plot(self) -> Path:
        from pg_torchrl.app.plotting import plot_history

        path = self.run_dir / "learning_curve.png"
        plot_history(self.history, title=f"{self.cfg.algorithm} / {self.cfg.estimator.name} on {self.cfg.env.id}",
                     path=path)
        return path



@contextlib.contextmanager
def frozen_heap():
    """While the loop runs, the objects alive at its start (the imported libraries, the envs, the networks) are
    out of the cyclic garbage collector's sight (``gc.freeze``): its full collections would traverse all of them
    every few hundred steps, ≈ 25 µs a Hopper step on average (docs/benchmarks.md, "Fourth pass"). New objects
    are collected as before; the frozen ones go back to the collector afterwards (``gc.unfreeze``). A program
    that froze its heap itself keeps it as it was."""
    if gc.get_freeze_count():
        yield
        return
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def _run(t: Trainer) -> dict:
    """The loop: collect → estimate → update → log / evaluate / checkpoint, to ``collector.total_frames``;
    returns the run's summary."""
    cfg = t.cfg
    atomic_write(t.run_dir / "config.yaml", lambda f: f.write(_yaml(to_dict(cfg)).encode()))
    remaining = cfg.collector.total_frames - t.frames  # < total when resuming
    if t.frames:
        logs.cut_csv_logs(t.run_dir, t.frames)
        t.videos.cut(t.frames)
    if not t.env_restored:
        t.update.start()  # the collector resets the envs: carried episodes can never finish
    t.env_restored = False
    rng = GlobalRNGState().state_dict()  # building the collector runs the policy once: not part of the run
    with faults.starting(t):  # a worker that dies while it starts: one line naming it, no worker left
        collector = make_collector(cfg, t.env, t.actor, frames=t.frames,
                                   total_frames=max(remaining, cfg.collector.frames_per_batch),
                                   make_worker_env=t.parts.make_worker_env)
    GlobalRNGState().load_state_dict(rng)
    # with workers, reward normalization runs here, on each batch (its statistics stay in the checkpoint)
    batch_reward_norm = None if t.in_process else t.parts.reward_norm
    reset_exploration_noise(t.actor)  # gSDE: fresh noise for each rollout, drawn at its first step
    # The collector steps the very module we train when it runs in this process on this device: then
    # there is nothing to sync, and update_policy_weights_() would copy every weight onto itself
    # (docs/benchmarks.md, "The fast paths"). Workers hold their own copy: synced after every update.
    sync_weights = not t.in_process or collector.policy is not t.actor
    bar = Progress(cfg.collector.total_frames, frames=t.frames, bar=cfg.logger.progress,
                   print_every=cfg.logger.print_every)
    last_return = math.nan
    report_compile = cfg.optim.compile
    final = None  # the final evaluation, before the bar closes: the bar shows the one the summary reports
    update_seconds, start_frames, run_seconds = 0.0, t.frames, 0.0  # run_seconds: this call's share
    start = tick = time.perf_counter()  # t.seconds counts collection and updates, not evaluations
    # a first Ctrl-C / SIGTERM: finish this iteration, save, stop; a second: stop at once
    with StopOnSignal() as stop:
        try:
            # [B, T]; workers: [W·B, T], rows fixed. Watched: an env that raises, a worker that dies
            for batch in faults.watched(collector, t) if remaining > 0 else ():
                if batch.batch_dims == 3:  # RayCollector stacks the workers' [B, T] batches
                    batch = batch.reshape(-1, batch.shape[-1])
                if batch_reward_norm is not None:
                    batch_reward_norm.apply_to_batch(batch)
                n = batch.numel()
                done = batch.get(("next", "done")).squeeze(-1)
                batch_return = float(batch.get(("next", "episode_reward"))[done].mean()) if done.any() else math.nan
                last_return = batch_return if done.any() else last_return
                t_update = time.perf_counter()
                logs_ = t.update(batch)
                reset_exploration_noise(t.actor)
                if sync_weights:
                    faults.synced(collector, t)  # a worker or actor that died meanwhile: one line, as above
                t.iteration, t.frames = t.iteration + 1, t.frames + n
                now = time.perf_counter()
                update_seconds += now - t_update
                t.update_seconds += now - t_update
                if report_compile:  # this call's first update compiled the loss (or loaded it from the cache)
                    report_compile = False
                    print(f"optim.compile: the first update took {now - t_update:.1f} s (compiling the loss; "
                          f"cached in {os.environ['TORCHINDUCTOR_CACHE_DIR']})", flush=True)
                run_seconds += now - tick
                t.seconds += now - tick
                fps = (t.frames - start_frames) / run_seconds
                t.history.record_batch(t.frames, batch_return)  # NaN: no episode finished in it
                logs_.update({"train/episode_return": batch_return, "train/fps": fps})
                if t.iteration % cfg.logger.log_interval == 0:
                    logs.log_scalars(t.logger, {k: v for k, v in logs_.items() if math.isfinite(v)},
                                     t.frames)
                if cfg.eval.interval and t.iteration % cfg.eval.interval == 0:
                    t.evaluate()
                    if cfg.eval.record_every and t.iteration % (cfg.eval.interval * cfg.eval.record_every) == 0:
                        t.record_video()
                if cfg.logger.checkpoint_interval and t.iteration % cfg.logger.checkpoint_interval == 0:
                    t.checkpoint()
                bar.update(t.frames, _postfix(t.history, last_return, fps), iteration=t.iteration)
                if stop.requested:
                    ckpt = t.checkpoint()
                    t.plot()  # the learning curve of what the run has
                    raise TrainingInterrupted(stop.signal_name, t.frames, ckpt)
                tick = time.perf_counter()
            final = t._final_evaluation()
            fps = (t.frames - start_frames) / run_seconds if run_seconds else math.nan
            bar.update(t.frames, _postfix(t.history, last_return, fps), iteration=t.iteration)
        finally:  # a KeyboardInterrupt (a second signal) saves nothing: the envs or the parameters may be
            # halfway through an iteration; the last checkpoint stays (t.last_checkpoint says which)
            bar.close()
            faults.shutdown(collector)  # no worker left behind, also when one died
    train_seconds = time.perf_counter() - start
    eval_mean, eval_std = final
    ckpt = t.checkpoint()
    png = t.plot()
    return {
        "eval_return": eval_mean,
        "eval_return_std": eval_std,
        "frames": t.frames,
        "train_seconds": train_seconds,
        "update_seconds": update_seconds,  # estimator + loss + optimizer; the rest is collection/logging
        "trained_frames": t.frames - start_frames,  # by this call (0: the budget was reached already)
        # training frames/s: collection and updates, evaluations and checkpoints excluded (NaN: none trained)
        "fps": (t.frames - start_frames) / run_seconds if run_seconds else math.nan,
        "run_dir": str(t.run_dir),
        "checkpoint": str(ckpt),
        "learning_curve": str(png),
    }


def _postfix(history: History, last_return: float, fps: float) -> dict[str, str]:
    """What the progress output shows beside the frame count."""
    postfix = {"return": f"{last_return:.1f}", "fps": f"{fps:.0f}"}
    if history.eval_return:
        postfix["eval"] = f"{history.eval_return[-1]:.1f}"
    return postfix


def annealed_keys(cfg: TrainConfig) -> list[str]:
    """The config's annealing switches that are on (``ppo.anneal_lr``, ``ppo.anneal_clip``, ...)."""
    section = getattr(cfg, cfg.algorithm, None)
    if not dataclasses.is_dataclass(section):
        return []
    return [f"{cfg.algorithm}.{f.name}" for f in dataclasses.fields(section)
            if f.name.startswith("anneal_") and getattr(section, f.name)]


def _yaml(data: dict) -> str:
    from omegaconf import OmegaConf

    return OmegaConf.to_yaml(OmegaConf.create(data))


SCHEDULES = ("stretch", "restart", "continue")  # what a resume with a changed budget does to the annealing


def trainer_from_checkpoint(
    path: str | Path, overrides: list[str] | tuple[str, ...] = (), *, resume: bool = False,
    env: EnvFactory | None = None, actor=None, critic=None, schedule: str | None = None,
) -> tuple[Trainer, dict]:
    """Rebuild a Trainer from a checkpoint (``path``: the file, or a run directory holding
    ``checkpoint.pt``): its config (with ``key=value`` overrides, e.g. ``eval.episodes=20`` or a larger
    ``collector.total_frames``), networks and observation statistics; with ``resume=True`` also everything
    else, so that ``train()`` continues the run exactly, in the checkpoint's directory (its logs cut back to
    the checkpoint). ``env``, ``actor``, ``critic``: a run trained on parts of the caller's own gets them
    again (the networks' weights are loaded into them).

    Budget rule on resume: a smaller ``collector.total_frames`` than the checkpoint's frames is refused. At
    the same budget the annealing continues exactly. A changed budget, with N = the new total, i the batch
    (0-based) and k the checkpoint's batch count, sets the annealing factor by ``schedule``:

    - ``"stretch"`` (the default; SB3's rule for a run continued with more timesteps): the schedule of a run
      planned for N from the start, ``1 − (i+1)·frames_per_batch/N`` — a jump up at the resume;
    - ``"restart"``: ``1 − (i+1−k)·frames_per_batch/(N − k·frames_per_batch)`` — 1 at the resume, 0 at N;
    - ``"continue"``: the factor f the checkpoint had reached, decaying linearly from there to 0 at N (no
      jump); refused when f is 0 and annealing is on (a finished run: every new batch at step size 0).

    The anchor is saved in the new checkpoints, so a later resume at the same budget stays exact."""
    from pg_torchrl.app.config import apply_overrides, from_dict

    path = Path(path)
    if path.is_dir():  # a run directory
        if not (path / "checkpoint.pt").is_file():
            raise CheckpointError(f"{path}: not a file, and a directory without a checkpoint.pt")
        path = path / "checkpoint.pt"
    if schedule is not None and schedule not in SCHEDULES:
        raise ConfigError(f"schedule {schedule!r}: expected one of {', '.join(SCHEDULES)}")
    state = load_checkpoint(path)
    saved = from_dict(state["config"])
    cfg = apply_overrides(saved, overrides)
    resume_schedule = (0, 1.0)
    if resume:
        check_resume(saved, cfg, state["frames"])
        anchor = state["schedule"]
        resume_schedule = (anchor["start"], anchor["factor"])
        k, fpb = state["iteration"], cfg.collector.frames_per_batch
        if (schedule is not None or cfg.collector.total_frames != anchor["total_frames"]) and k:
            before = linear_schedule(fpb, anchor["total_frames"], start=anchor["start"], factor=anchor["factor"])
            resume_schedule = {"stretch": (0, 1.0), "restart": (k, 1.0), "continue": (k, before(k - 1))}[schedule or "stretch"]
            if resume_schedule[1] <= 0 and annealed_keys(cfg) and cfg.collector.total_frames > state["frames"]:
                raise ConfigError(
                    f"--schedule continue: the annealing ({', '.join(annealed_keys(cfg))}) had reached 0 at "
                    f"{state['frames']} frames, so every new batch would train with step size 0; use --schedule "
                    "stretch (the default) or restart")
    else:
        cfg.logger.backend = "none"
    trainer = Trainer(cfg, env=env, actor=actor, critic=critic, run_dir=path.parent, existing_run=True,
                      lock=resume, schedule=resume_schedule)
    trainer.load_state_dict(state, weights_only=not resume)
    return trainer, state
