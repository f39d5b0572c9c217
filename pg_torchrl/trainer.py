"""The on-policy loop: collect → estimate → update → log / evaluate / checkpoint.

Read top to bottom, :meth:`Trainer.train` is the data flow of DESIGN.md. The trainer reads the config once,
at construction, and builds every box from it; what differs between algorithms — the loss and how a batch
becomes an update — comes from the registry (:mod:`pg_torchrl.algorithms`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import ProbabilisticTensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

from pg_torchrl._io import atomic_write
from pg_torchrl.algorithms import ALGORITHMS, make_estimator
from pg_torchrl.checkpoint import load_checkpoint, save_checkpoint
from pg_torchrl.config import TrainConfig, to_dict
from pg_torchrl.envs import fit_obs_norm, make_env
from pg_torchrl.models import make_actor, make_actor_critic, orthogonal_init_
from pg_torchrl.shaping import PotentialShaping, make_potential
from pg_torchrl.updates import NonFiniteLossError

__all__ = ["Trainer", "History", "NonFiniteLossError", "evaluate", "trainer_from_checkpoint"]


@torch.no_grad()
def evaluate(actor: ProbabilisticTensorDictSequential, env: EnvBase, *, max_steps: int = 100_000) -> np.ndarray:
    """The true return of the first episode of each of ``env``'s sub-envs under the deterministic policy
    (mode / mean action). Returns one return per sub-env."""
    n = env.batch_size[0]
    returns = torch.zeros(n, device=env.device)
    finished = torch.zeros(n, dtype=torch.bool, device=env.device)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        for _ in range(max_steps):
            td = actor(td)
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

    def __init__(self, cfg: TrainConfig, *, run_dir: str | Path | None = None):
        self.cfg = cfg
        torch.set_num_threads(cfg.num_threads)
        torch.manual_seed(cfg.seed)
        np.random.seed(cfg.seed)
        name = cfg.logger.name or (
            f"{cfg.algorithm}_{cfg.env.id}_{cfg.estimator.name}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}"
        )
        self.run_dir = Path(run_dir) if run_dir is not None else Path(cfg.logger.run_dir) / name
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.obs_norm = fit_obs_norm(cfg.env.id, seed=cfg.seed) if cfg.env.normalize_obs else None
        shaping = None
        if cfg.env.shaping != "none":  # the training reward only; evaluation reports the true return
            shaping = PotentialShaping(make_potential(cfg.env.shaping, cfg.env.shaping_scale), gamma=cfg.estimator.gamma)
        self.env = make_env(cfg.env.id, cfg.env.num_envs, seed=cfg.seed, obs_norm=self.obs_norm,
                            reward_shaping=shaping, backend=cfg.env.backend, device=cfg.device)
        self.eval_obs_norm = self.obs_norm.clone() if self.obs_norm is not None else None
        self.eval_env = make_env(
            cfg.env.id, cfg.eval.episodes, seed=cfg.seed + 10_000, obs_norm=self.eval_obs_norm, device=cfg.device
        )
        m = cfg.model
        net = {"hidden_sizes": m.hidden_sizes, "activation": m.activation,
               "continuous_distribution": m.continuous_distribution, "init_log_std": m.init_log_std}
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
        self.update = algorithm.update(self.loss, cfg)
        self.logger = self._make_logger(name)
        self.history = History()
        self.iteration = 0
        self.frames = 0
        self.seconds = 0.0  # training wall-clock so far (collection + updates), across resumes

    def _make_logger(self, name: str):
        backend = self.cfg.logger.backend
        if backend == "csv":
            from torchrl.record.loggers import CSVLogger

            return CSVLogger(exp_name="logs", log_dir=str(self.run_dir))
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
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict() if self.critic is not None else None,
            "obs_norm": self.obs_norm.state_dict() if self.obs_norm is not None else None,
            "update": self.update.state_dict(),
            "config": to_dict(self.cfg),
            "iteration": self.iteration,
            "frames": self.frames,
            "seconds": self.seconds,
            "history": dict(self.history.__dict__),
            "torch_rng": torch.get_rng_state(),
        }

    def load_state_dict(self, state: dict, *, weights_only: bool = False) -> None:
        """Restore the networks and observation statistics; unless ``weights_only``, also the optimizer,
        the carried episodes, the counters, the history and the RNG, so that :meth:`train` resumes."""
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
        self.iteration, self.frames = state["iteration"], state["frames"]
        self.seconds = state.get("seconds", math.nan)  # NaN: a checkpoint from before training time was kept
        self.history = History(**state["history"])
        missing = len(self.history.eval_return) - len(self.history.eval_seconds)
        self.history.eval_seconds = [math.nan] * missing + self.history.eval_seconds
        torch.set_rng_state(state["torch_rng"])

    def checkpoint(self) -> Path:
        path = self.run_dir / "checkpoint.pt"
        save_checkpoint(path, self.state_dict())
        return path

    def evaluate(self) -> tuple[float, float]:
        returns = evaluate(self.actor, self.eval_env)
        self.history.eval_frames.append(self.frames)
        self.history.eval_return.append(float(returns.mean()))
        self.history.eval_std.append(float(returns.std()))
        self.history.eval_seconds.append(self.seconds)
        self._log({"eval/episode_return": float(returns.mean()), "eval/episode_return_std": float(returns.std())})
        return float(returns.mean()), float(returns.std())

    def train(self) -> dict:
        cfg = self.cfg
        atomic_write(self.run_dir / "config.yaml", lambda f: f.write(_yaml(to_dict(cfg)).encode()))
        remaining = cfg.collector.total_frames - self.frames  # < total when resuming
        self.update.start()
        collector = Collector(
            self.env,
            self.actor,
            frames_per_batch=cfg.collector.frames_per_batch,
            total_frames=max(remaining, cfg.collector.frames_per_batch),
            device=cfg.device,
            auto_register_policy_transforms=False,
        )
        # The collector steps the very module we train when it runs in this process on this device: then
        # there is nothing to sync, and update_policy_weights_() would copy every weight onto itself
        # (docs/benchmarks.md, "The fast paths").
        sync_weights = collector.policy is not self.actor
        bar = _progress(cfg.collector.total_frames, cfg.logger.progress)
        bar.update(self.frames)
        last_return = float("nan")
        update_seconds, start_frames, consistent = 0.0, self.frames, True
        start = time.perf_counter()
        run_seconds = 0.0  # this call's share of self.seconds
        tick = start  # self.seconds counts collection and updates, not evaluations or checkpoints
        try:
            for batch in collector if remaining > 0 else ():  # [B, T]
                n = batch.numel()
                done = batch.get(("next", "done")).squeeze(-1)
                batch_return = float(batch.get(("next", "episode_reward"))[done].mean()) if done.any() else math.nan
                last_return = batch_return if done.any() else last_return
                t_update, consistent = time.perf_counter(), False
                logs = self.update(batch)
                if sync_weights:
                    collector.update_policy_weights_()
                self.iteration, self.frames, consistent = self.iteration + 1, self.frames + n, True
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
                tick = time.perf_counter()
        except KeyboardInterrupt:
            # Outside an update the state is that of the last finished iteration: keep it (resume with
            # `pg-torchrl resume`). Inside one, parameters may be half-stepped: keep the last checkpoint.
            if consistent:
                self.checkpoint()
            raise
        finally:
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

    def plot(self) -> Path:
        from pg_torchrl.plotting import plot_history

        path = self.run_dir / "learning_curve.png"
        plot_history(self.history, title=f"{self.cfg.algorithm} / {self.cfg.estimator.name} on {self.cfg.env.id}",
                     path=path)
        return path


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
    with ``resume=True`` also the optimizer, counters and history, so that ``train()`` continues the run
    in the checkpoint's directory."""
    from pg_torchrl.config import apply_overrides, from_dict

    state = load_checkpoint(path)
    cfg = apply_overrides(from_dict(state["config"]), overrides)
    if not resume:
        cfg.logger.backend = "none"
    trainer = Trainer(cfg, run_dir=Path(path).parent)
    trainer.load_state_dict(state, weights_only=not resume)
    return trainer, state
