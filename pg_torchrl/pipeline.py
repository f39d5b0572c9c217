"""The on-policy loop: collect → estimate → (buffer) → update → log / evaluate / checkpoint.

Read top to bottom, :meth:`Trainer.train` is the data flow of DESIGN.md. What differs between algorithms
is only how a batch becomes an update — an :class:`Updater` — and the rest is shared.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type
from torchrl.objectives import LossModule
from torchrl.objectives.value import GAE, ValueEstimatorBase

from pg_torchrl._io import atomic_write
from pg_torchrl.config import TrainConfig, to_dict
from pg_torchrl.data import FinishedEpisodes, Minibatches
from pg_torchrl.envs import fit_obs_norm, make_env
from pg_torchrl.models import make_actor, make_actor_critic, orthogonal_init_
from pg_torchrl.objectives import A2CLoss, PPOClipLoss, ReinforceLoss, TRPOLoss
from pg_torchrl.optim import trust_region_step
from pg_torchrl.shaping import PotentialShaping, make_potential
from pg_torchrl.value import FullReturnEstimator, NStepEstimator, RewardToGoEstimator

__all__ = [
    "Trainer",
    "Updater",
    "PolicyGradientUpdater",
    "ReinforceUpdater",
    "A2CUpdater",
    "TRPOUpdater",
    "PPOUpdater",
    "NonFiniteLossError",
    "evaluate",
    "make_estimator",
    "save_checkpoint",
    "load_checkpoint",
]


class NonFiniteLossError(RuntimeError):
    """A loss term became NaN or infinite; raised before the optimizer step."""


def make_estimator(cfg: TrainConfig, critic: TensorDictModuleBase | None) -> ValueEstimatorBase:
    """The value estimator the config names (ours, or TorchRL's vectorized GAE)."""
    e = cfg.estimator
    if e.name == "reward_to_go":
        return RewardToGoEstimator(gamma=e.gamma, value_network=critic, normalize_advantage=e.normalize_advantage)
    if e.name == "full_return":
        return FullReturnEstimator(gamma=e.gamma, value_network=critic, normalize_advantage=e.normalize_advantage)
    if e.name == "n_step":
        return NStepEstimator(gamma=e.gamma, n=e.n, windows=e.windows, value_network=critic,
                              normalize_advantage=e.normalize_advantage)
    return GAE(gamma=e.gamma, lmbda=e.lmbda, value_network=critic, average_gae=e.normalize_advantage,
               vectorized=True)


def gradient_step(
    losses: TensorDictBase, optimizer: torch.optim.Optimizer, params: list[torch.nn.Parameter],
    max_grad_norm: float | None, iteration: int,
) -> float:
    """Sum the ``loss_*`` terms, check each is finite, backprop, check the gradient norm is finite, clip,
    step. A non-finite term or gradient raises :class:`NonFiniteLossError` naming it and the iteration,
    before anything is stepped. Returns the gradient norm before clipping."""
    terms = {k: v for k, v in losses.items() if k.startswith("loss_")}
    total = sum(terms.values())
    if not torch.isfinite(total):  # one check for all: a non-finite term makes the sum non-finite
        # the culprit term, or the sum itself when finite terms overflow together
        name, value = next(((k, v) for k, v in terms.items() if not torch.isfinite(v).all()), ("the summed loss", total))
        raise NonFiniteLossError(
            f"{name} is {value.item()} at iteration {iteration}; stopped before the optimizer step, "
            "nothing of this iteration was saved"
        )
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    if max_grad_norm is not None:
        norm = torch.nn.utils.clip_grad_norm_(params, max_grad_norm)  # the norm before clipping
    else:
        norm = torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in params if p.grad is not None]))
    if not torch.isfinite(norm):
        raise NonFiniteLossError(
            f"the gradient norm of {' + '.join(terms)} is {norm.item()} at iteration {iteration}; stopped "
            "before the optimizer step, nothing of this iteration was saved"
        )
    optimizer.step()
    return float(norm)


class Updater:
    """How a collected batch becomes an update. Subclasses own the loss and its optimizer."""

    loss: LossModule
    optimizer: torch.optim.Optimizer

    def __call__(self, batch: TensorDictBase, iteration: int) -> dict[str, float]:
        raise NotImplementedError

    def start(self) -> None:
        """Called when a new collector starts (the envs were reset)."""

    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])


def network_groups(cfg: TrainConfig, actor, critic) -> list[tuple[list[torch.nn.Parameter], float]]:
    """One parameter group per network: the actor at ``optim.lr``, the critic at ``optim.critic_lr``
    (α_actor, α_critic). Layers shared by both train at the actor's rate."""
    actor_params = list(actor.parameters())
    groups = [(actor_params, cfg.optim.lr)]
    if critic is not None:
        seen = {id(p) for p in actor_params}
        groups.append(([p for p in critic.parameters() if id(p) not in seen], cfg.optim.critic_lr or cfg.optim.lr))
    return groups


def make_optimizer(
    cfg: TrainConfig, groups: list[tuple[list[torch.nn.Parameter], float]]
) -> tuple[torch.optim.Optimizer, list[torch.nn.Parameter]]:
    """``optim.name`` (Adam or RMSprop, with ``optim.eps``) over ``(parameters, learning rate)`` groups;
    also returns the flat parameter list (for gradient clipping)."""
    param_groups = [{"params": params, "lr": lr} for params, lr in groups]
    params = [p for params, _ in groups for p in params]
    if cfg.optim.name == "rmsprop":
        return torch.optim.RMSprop(param_groups, alpha=cfg.optim.rmsprop_alpha, eps=cfg.optim.eps, foreach=True), params
    # the fused kernel: one call for all parameters (≈ 3× faster than the default for these small nets)
    return torch.optim.Adam(param_groups, eps=cfg.optim.eps, fused=True), params


class PolicyGradientUpdater(Updater):
    """Score-function methods (REINFORCE, A2C): estimate advantages on the batch once, then
    ``optim.epochs × optim.num_minibatches`` gradient steps on the loss (1 × 1 by default: one step per
    batch; more go through a ``ReplayBuffer``).

    Without a critic only finished episodes are trained on (:class:`~pg_torchrl.data.FinishedEpisodes`
    carries the unfinished ones over); with a critic the estimator bootstraps at cuts and every
    transition is used.
    """

    loss_class: type[LossModule]

    def __init__(self, cfg: TrainConfig, actor, critic, estimator: ValueEstimatorBase):
        self.cfg = cfg
        self.loss = self.loss_class(
            actor,
            critic,
            entropy_coeff=cfg.loss.entropy_coeff,
            critic_coeff=cfg.loss.critic_coeff,
            loss_critic_type=cfg.loss.loss_critic_type,
        )
        self.loss.make_value_estimator(estimator)
        self.estimator = estimator
        self.optimizer, self.params = make_optimizer(cfg, network_groups(cfg, actor, critic))
        self.episodes = FinishedEpisodes() if critic is None else None
        self.minibatches = Minibatches(epochs=cfg.optim.epochs, num_minibatches=cfg.optim.num_minibatches)

    def __call__(self, batch: TensorDictBase, iteration: int) -> dict[str, float]:
        if self.episodes is not None:
            batch = self.episodes(batch)
        self.estimator(batch)
        if self.episodes is not None:  # the finished transitions; the mask has done its work
            mask_key = self.episodes.mask_key
            flat = batch[batch.get(mask_key)].exclude(mask_key)
        else:
            flat = batch.reshape(-1)
        n = flat.batch_size.numel()  # (TensorDict.numel() is 1 for an empty batch)
        logs: dict[str, float] = {"train/transitions": float(n)}
        if n == 0:
            return logs  # no episode has finished yet: nothing unbiased to train on
        for mb in self.minibatches(flat):
            out = self.loss(mb)
            logs["train/grad_norm"] = gradient_step(out, self.optimizer, self.params, self.cfg.optim.max_grad_norm, iteration)
        logs.update({f"train/{k}": float(v.detach()) for k, v in out.items()})
        return logs

    def start(self) -> None:
        # a new collector resets the envs: carried pieces of episodes can never finish
        if self.episodes is not None:
            self.episodes.reset()


class ReinforceUpdater(PolicyGradientUpdater):
    """REINFORCE (:class:`~pg_torchrl.objectives.ReinforceLoss`), with or without a baseline."""

    loss_class = ReinforceLoss


class A2CUpdater(PolicyGradientUpdater):
    """A2C (:class:`~pg_torchrl.objectives.A2CLoss`): always with a critic, n-step advantages."""

    loss_class = A2CLoss


class TRPOUpdater(Updater):
    """TRPO: estimate advantages once, take one trust-region step on the actor
    (:func:`~pg_torchrl.optim.trust_region_step` on :class:`~pg_torchrl.objectives.TRPOLoss`'s surrogate
    and mean KL), then fit the critic with its own optimizer for ``optim.epochs × optim.num_minibatches``
    minibatches of the value targets, as the references do."""

    def __init__(self, cfg: TrainConfig, actor, critic, estimator: ValueEstimatorBase):
        self.cfg = cfg
        self.loss = TRPOLoss(actor, critic, critic_coeff=cfg.loss.critic_coeff,
                             loss_critic_type=cfg.loss.loss_critic_type)
        self.loss.make_value_estimator(estimator)
        self.estimator = estimator
        self.actor_params = [p for p in actor.parameters() if p.requires_grad]
        self.optimizer, self.params = make_optimizer(
            cfg, [(list(critic.parameters()), cfg.optim.critic_lr or cfg.optim.lr)])
        self.minibatches = Minibatches(epochs=cfg.optim.epochs, num_minibatches=cfg.optim.num_minibatches)

    def __call__(self, batch: TensorDictBase, iteration: int) -> dict[str, float]:
        t = self.cfg.trpo
        self.estimator(batch)
        flat = batch.reshape(-1)
        fisher = flat[:: t.fisher_subsample]
        try:
            res = trust_region_step(
                self.actor_params,
                lambda: self.loss.surrogate_loss(flat),
                lambda: self.loss.mean_kl(flat),
                fisher_kl_fn=(lambda: self.loss.mean_kl(fisher)) if t.fisher_subsample > 1 else None,
                max_kl=t.max_kl, cg_iterations=t.cg_iterations, cg_residual_tol=t.cg_residual_tol,
                damping=t.damping, backtrack_coeff=t.backtrack_coeff, max_backtracks=t.max_backtracks,
                line_search=t.line_search,
            )
        except FloatingPointError as err:
            raise NonFiniteLossError(f"loss_objective: {err} at iteration {iteration}") from None
        logs = {"trpo/accepted": float(res.accepted), "trpo/backtracks": float(res.backtracks),
                "trpo/kl": res.kl, "trpo/improvement": res.improvement,
                "trpo/improvement_ratio": res.improvement_ratio, "trpo/cg_residual": res.cg_residual}
        critic_data = flat.select(*self.loss.critic_network.in_keys, self.loss.tensor_keys.value_target)
        for mb in self.minibatches(critic_data):
            critic_loss = TensorDict({"loss_critic": self.loss.critic_loss(mb)}, [])
            logs["train/critic_grad_norm"] = gradient_step(
                critic_loss, self.optimizer, self.params, self.cfg.optim.max_grad_norm, iteration)
        logs["train/loss_critic"] = float(critic_loss["loss_critic"].detach())
        return logs


class PPOUpdater(Updater):
    """PPO-clip (:class:`~pg_torchrl.objectives.PPOClipLoss`): estimate advantages and value targets once
    per collected batch (with ``ppo.recompute_advantage``, again before every epoch, with the critic as it
    is then — which also makes the clipped value loss's V_old that epoch's critic), then ``optim.epochs`` passes of ``optim.num_minibatches`` minibatches drawn without
    replacement from the ``ReplayBuffer``, one Adam step each (gradient clipping at ``optim.max_grad_norm``).

    Logged: the means of the loss terms and diagnostics over the last epoch's minibatches (over all steps
    taken when ``ppo.target_kl`` is set), the mean gradient norm, the number of steps.

    Early stopping (``ppo.target_kl``): before each step the minibatch's k3 estimate of KL(π_old ‖ πθ) is
    compared with ``1.5 · target_kl`` — SB3's and Spinning Up's rule — and the update of this batch ends
    there, without that step. Annealing (``ppo.anneal_lr`` / ``ppo.anneal_clip``): the learning rates and
    ε are scaled by the remaining fraction of the budget, ``1 − frames / total_frames`` (frames including
    this batch), as SB3's linear schedules are.
    """

    KL_STOP_FACTOR = 1.5

    def __init__(self, cfg: TrainConfig, actor, critic, estimator: ValueEstimatorBase):
        self.cfg = cfg
        p = cfg.ppo
        self.loss = PPOClipLoss(
            actor, critic, clip_epsilon=p.clip_epsilon, entropy_coeff=cfg.loss.entropy_coeff,
            critic_coeff=cfg.loss.critic_coeff, loss_critic_type=cfg.loss.loss_critic_type,
            clip_value=p.clip_value, normalize_advantage=p.normalize_advantage,
        )
        self.loss.make_value_estimator(estimator)
        self.estimator = estimator
        groups = network_groups(cfg, actor, critic)
        self.optimizer, self.params = make_optimizer(cfg, groups)
        self.base_lrs = [lr for _, lr in groups]
        epochs = 1 if p.recompute_advantage else cfg.optim.epochs
        self.minibatches = Minibatches(epochs=epochs, num_minibatches=cfg.optim.num_minibatches)

    def _anneal(self, iteration: int) -> float:
        """Set lr and ε for this batch; returns the remaining fraction of the budget."""
        c = self.cfg.collector
        remaining = max(0.0, 1.0 - iteration * c.frames_per_batch / c.total_frames)
        if self.cfg.ppo.anneal_lr:
            for group, lr in zip(self.optimizer.param_groups, self.base_lrs):
                group["lr"] = lr * remaining
        if self.cfg.ppo.anneal_clip:
            self.loss.clip_epsilon = max(self.cfg.ppo.clip_epsilon * remaining, 1e-8)
        return remaining

    def _passes(self, batch: TensorDictBase):
        """One iterator of minibatches per pass over the batch (estimating before each pass if asked), of
        only the entries the loss reads (a third of the collector's: cheaper to buffer and slice)."""
        keys = self.loss.in_keys
        if self.cfg.ppo.recompute_advantage:
            for _ in range(self.cfg.optim.epochs):
                self.estimator(batch)
                yield self.minibatches(batch.reshape(-1).select(*keys))
        else:
            self.estimator(batch)
            yield self.minibatches(batch.reshape(-1).select(*keys))

    def __call__(self, batch: TensorDictBase, iteration: int) -> dict[str, float]:
        p = self.cfg.ppo
        self._anneal(iteration)
        per_epoch = min(self.cfg.optim.num_minibatches, batch.batch_size.numel())
        total = self.cfg.optim.epochs * per_epoch
        # diagnostics (clip fraction, entropy, explained variance, ...) cost ~10% of a step: computed on
        # the last epoch only, whose means are logged — or on every step when the KL is watched
        diag_from = 0 if p.target_kl is not None else total - per_epoch
        sums: dict[str, float] = {}
        steps, diag_steps, grad_norms, stopped = 0, 0, 0.0, False
        try:
            for minibatches in self._passes(batch):
                for mb in minibatches:
                    self.loss.diagnostics = steps >= diag_from
                    out = self.loss(mb)
                    if p.target_kl is not None and float(out["kl_approx"]) > self.KL_STOP_FACTOR * p.target_kl:
                        stopped = True
                        break
                    grad_norms += gradient_step(out, self.optimizer, self.params, self.cfg.optim.max_grad_norm, iteration)
                    steps += 1
                    if self.loss.diagnostics:
                        diag_steps += 1
                        for k, v in out.items():
                            sums[k] = sums.get(k, 0.0) + float(v.detach())
                if stopped:
                    break
        finally:
            self.loss.diagnostics = True
        logs = {f"train/{k}": v / diag_steps for k, v in sums.items()}
        logs.update({"train/grad_norm": grad_norms / steps if steps else math.nan, "ppo/steps": float(steps),
                     "ppo/early_stop": float(stopped), "ppo/clip_epsilon": self.loss.clip_epsilon,
                     "ppo/lr": self.optimizer.param_groups[0]["lr"]})
        if stopped:
            logs["ppo/stop_kl"] = float(out["kl_approx"])
        return logs


UPDATERS = {"reinforce": ReinforceUpdater, "a2c": A2CUpdater, "trpo": TRPOUpdater, "ppo": PPOUpdater}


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


def save_checkpoint(path: str | Path, state: dict) -> None:
    """``torch.save`` through :func:`atomic_write`."""
    atomic_write(path, lambda f: torch.save(state, f))


def load_checkpoint(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {str(path)!r}")
    return torch.load(path, map_location="cpu", weights_only=False)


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
        self.estimator = make_estimator(cfg, self.critic)
        self.updater = UPDATERS[cfg.algorithm](cfg, self.actor, self.critic, self.estimator)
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
            "updater": self.updater.state_dict(),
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
        self.updater.load_state_dict(state["updater"])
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
        self.updater.start()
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
        # (0.36 ms an update, 6% of A2C's 40-frame iteration).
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
                logs = self.updater(batch, self.iteration + 1)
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
