"""The registry: everything the config, the trainer, the CLI and the benchmarks know about an algorithm or
an estimator, in one entry each.

An :class:`Algorithm` is (loss factory, update factory, its config section, its checks, whether it needs a
critic). The config schema gets one section per entry that has one (``cfg.<name>``), validation runs each
entry's checks, and the trainer builds ``entry.update(entry.loss(actor, critic, cfg), cfg)``. Adding an
algorithm is one loss, one update, one entry here and one YAML.

This is the only module below the trainer that reads a config; the losses and update rules it builds
take plain values.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Optional

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.objectives import LossModule
from torchrl.objectives.value import GAE, ValueEstimatorBase

from pg_torchrl._defaults import default_of
from pg_torchrl.app.faults import episode_limit
from pg_torchrl.data import FinishedEpisodes
from pg_torchrl.objectives import A2CLoss, KLPenaltyLoss, PPOClipLoss, ReinforceLoss, TRPOLoss
from pg_torchrl.updates import KLPenaltyUpdate, PPOUpdate, ScoreFunctionUpdate, TRPOUpdate, Update, linear_schedule
from pg_torchrl.updates.trpo import _step_default
from pg_torchrl.value import FullReturnEstimator, NStepEstimator, RewardToGoEstimator

__all__ = ["Algorithm", "Estimator", "ALGORITHMS", "ESTIMATORS", "make_estimator", "make_optimizer",
           "TRPOConfig", "PPOConfig", "KLPenaltyConfig"]

Require = Callable[[bool, str, Any, str], None]  # require(condition, key, value, expected)


# ---- the config sections of the algorithms that have one (their defaults: the signatures') ----------------

@dataclass
class TRPOConfig:
    max_kl: float = _step_default("max_kl")  # δ, the trust region on the mean KL
    cg_iterations: int = _step_default("cg_iterations")
    cg_residual_tol: float = _step_default("cg_residual_tol")
    damping: float = _step_default("damping")  # λ in (F + λI)
    backtrack_coeff: float = _step_default("backtrack_coeff")
    max_backtracks: int = _step_default("max_backtracks")
    line_search: bool = _step_default("line_search")  # false: the natural policy gradient (NPG) step
    fisher_subsample: int = default_of(TRPOUpdate, "fisher_subsample")  # Fisher-vector products on every k-th


@dataclass
class ReinforceConfig:
    # critic-free: the longest unfinished episode carried to the next batch, for an env without a time limit
    # of its own (one with max_episode_steps is bounded by it); longer stops the run, naming this key
    max_episode_frames: int = 100_000


@dataclass
class A2CConfig:
    anneal_lr: bool = False  # learning rates × (1 − frames / total_frames) (RL Zoo's lin_<lr>)


@dataclass
class PPOConfig:
    clip_epsilon: float = default_of(PPOClipLoss, "clip_epsilon")  # ε of the clipped surrogate
    clip_value: Optional[float] = default_of(PPOClipLoss, "clip_value")  # ε_V of the clipped value loss
    target_kl: Optional[float] = default_of(PPOUpdate, "target_kl")  # stop a batch at KL > 1.5 · target_kl
    anneal_lr: bool = False  # learning rates × (1 − frames / total_frames)
    anneal_clip: bool = False  # ε × (1 − frames / total_frames)
    # re-estimate advantages before every epoch (default: once per batch); with clip_value, V_old is then
    # the critic of the start of each epoch, not of collection time
    recompute_advantage: bool = default_of(PPOUpdate, "recompute_advantage")


@dataclass
class KLPenaltyConfig:
    beta: float = default_of(KLPenaltyLoss, "beta")  # initial β
    target_kl: Optional[float] = default_of(KLPenaltyUpdate, "target_kl")  # d_targ of adaptive β (null: fixed)
    anneal_lr: bool = False  # learning rates × (1 − frames / total_frames)
    recompute_advantage: bool = default_of(KLPenaltyUpdate, "recompute_advantage")


# ---- optimizers ------------------------------------------------------------------------------------------

def make_optimizer(cfg, groups: list[tuple[list[torch.nn.Parameter], float]]) -> torch.optim.Optimizer:
    """``optim.name`` (Adam or RMSprop, with ``optim.eps``) over ``(parameters, learning rate)`` groups."""
    param_groups = [{"params": params, "lr": lr} for params, lr in groups]
    if cfg.optim.name == "rmsprop":
        return torch.optim.RMSprop(param_groups, alpha=cfg.optim.rmsprop_alpha, eps=cfg.optim.eps, foreach=True)
    # the fused kernel: one call for all parameters (docs/benchmarks.md: faster than the default here)
    return torch.optim.Adam(param_groups, eps=cfg.optim.eps, fused=True)


def network_groups(cfg, actor, critic) -> list[tuple[list[torch.nn.Parameter], float]]:
    """One parameter group per network: the actor at ``optim.lr``, the critic at ``optim.critic_lr``
    (α_actor, α_critic). Layers shared by both train at the actor's rate."""
    actor_params = list(actor.parameters())
    groups = [(actor_params, cfg.optim.lr)]
    if critic is not None:
        seen = {id(p) for p in actor_params}
        groups.append(([p for p in critic.parameters() if id(p) not in seen], cfg.optim.critic_lr or cfg.optim.lr))
    return groups


def _critic_lr(cfg) -> float:
    return cfg.optim.critic_lr or cfg.optim.lr


# ---- the entries -----------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Algorithm:
    """One algorithm: ``loss(actor, critic, cfg) -> LossModule`` (its value estimator is set by the
    trainer), ``update(loss, cfg, remaining) -> Update`` (``remaining``: ``i ↦`` the fraction of the budget
    left after batch ``i``, what annealing scales by), ``section`` (its config dataclass, ``cfg.<name>``, or None),
    ``needs_critic``, and ``check(cfg, require)`` for what the schema's types cannot express."""

    loss: Callable[[Any, Optional[TensorDictModuleBase], Any], LossModule]
    update: Callable[[LossModule, Any, Callable[[int], float]], Update]
    section: Optional[type] = None
    needs_critic: bool = True
    check: Optional[Callable[[Any, Require], None]] = None
    summary: str = ""


def loss_kwargs(cfg) -> dict:
    """The ``loss.*`` settings that are set (null: the loss class's own default)."""
    return {k: v for k, v in vars(cfg.loss).items() if v is not None}


def remaining_budget(cfg) -> Callable[[int], float]:
    """The fraction of ``collector.total_frames`` left after each batch (a fresh run's annealing)."""
    return linear_schedule(cfg.collector.frames_per_batch, cfg.collector.total_frames)


def _score_function_update(loss, cfg, remaining, lr_schedule=None) -> ScoreFunctionUpdate:
    actor, critic = loss.actor_network, loss.critic_network
    return ScoreFunctionUpdate(
        loss, make_optimizer(cfg, network_groups(cfg, actor, critic)), epochs=cfg.optim.epochs,
        num_minibatches=cfg.optim.num_minibatches, max_grad_norm=cfg.optim.max_grad_norm,
        # critic-free: finished episodes only, each at most the env's time limit (else reinforce.max_episode_frames)
        episodes=FinishedEpisodes(max_episode_steps=episode_limit(cfg)[0]) if critic is None else None,
        lr_schedule=lr_schedule,
    )


def _a2c_update(loss, cfg, remaining) -> ScoreFunctionUpdate:
    return _score_function_update(loss, cfg, remaining, lr_schedule=remaining if cfg.a2c.anneal_lr else None)


def _trpo_update(loss, cfg, remaining) -> TRPOUpdate:
    return TRPOUpdate(loss, make_optimizer(cfg, [(list(loss.critic_network.parameters()), _critic_lr(cfg))]),
                      **vars(cfg.trpo), epochs=cfg.optim.epochs, num_minibatches=cfg.optim.num_minibatches,
                      max_grad_norm=cfg.optim.max_grad_norm)


def _ppo_family_kwargs(cfg, section, remaining) -> dict:
    return dict(epochs=cfg.optim.epochs, num_minibatches=cfg.optim.num_minibatches,
                max_grad_norm=cfg.optim.max_grad_norm, recompute_advantage=section.recompute_advantage,
                lr_schedule=remaining if section.anneal_lr else None)


def _ppo_update(loss, cfg, remaining) -> PPOUpdate:
    p = cfg.ppo
    clip = (lambda i: p.clip_epsilon * remaining(i)) if p.anneal_clip else p.clip_epsilon
    return PPOUpdate(loss, make_optimizer(cfg, network_groups(cfg, loss.actor_network, loss.critic_network)),
                     target_kl=p.target_kl, clip_epsilon=clip, **_ppo_family_kwargs(cfg, p, remaining))


def _kl_penalty_update(loss, cfg, remaining) -> KLPenaltyUpdate:
    return KLPenaltyUpdate(loss, make_optimizer(cfg, network_groups(cfg, loss.actor_network, loss.critic_network)),
                           target_kl=cfg.ppo_kl.target_kl, **_ppo_family_kwargs(cfg, cfg.ppo_kl, remaining))


def _no_shared_trunk(cfg, require: Require) -> None:
    require(not cfg.model.shared, "model.shared", cfg.model.shared,
            f"false for {cfg.algorithm} (the trust-region step must move the policy's parameters only)")


def _minibatches_of_two(cfg, require: Require) -> None:
    limit = cfg.collector.frames_per_batch // 2
    require(cfg.optim.num_minibatches <= limit, "optim.num_minibatches", cfg.optim.num_minibatches,
            f"at most collector.frames_per_batch // 2 = {limit} for {cfg.algorithm} (a minibatch of one "
            "transition cannot be normalized)")


def _check_ppo(cfg, require: Require) -> None:
    _minibatches_of_two(cfg, require)
    p = cfg.ppo
    require(0 < p.clip_epsilon < 1, "ppo.clip_epsilon", p.clip_epsilon, "a value in (0, 1)")
    require(p.clip_value is None or p.clip_value > 0, "ppo.clip_value", p.clip_value, "a value > 0 or null")
    require(p.target_kl is None or p.target_kl > 0, "ppo.target_kl", p.target_kl, "a value > 0 or null")


def _check_kl_penalty(cfg, require: Require) -> None:
    _minibatches_of_two(cfg, require)
    k = cfg.ppo_kl
    require(k.beta >= 0, "ppo_kl.beta", k.beta, "a value >= 0")
    require(k.target_kl is None or k.target_kl > 0, "ppo_kl.target_kl", k.target_kl, "a value > 0 or null")


def _check_trpo(cfg, require: Require) -> None:
    _no_shared_trunk(cfg, require)
    t = cfg.trpo
    require(t.max_kl > 0, "trpo.max_kl", t.max_kl, "a value > 0")
    require(t.damping >= 0, "trpo.damping", t.damping, "a value >= 0")
    require(0 < t.backtrack_coeff < 1, "trpo.backtrack_coeff", t.backtrack_coeff, "a value in (0, 1)")
    for key in ("cg_iterations", "max_backtracks", "fisher_subsample"):
        require(getattr(t, key) >= 1, f"trpo.{key}", getattr(t, key), "an integer >= 1")


ALGORITHMS: dict[str, Algorithm] = {
    "reinforce": Algorithm(
        loss=lambda actor, critic, cfg: ReinforceLoss(actor, critic, **loss_kwargs(cfg)),
        update=_score_function_update, needs_critic=False, section=ReinforceConfig,
        check=lambda cfg, require: require(cfg.reinforce.max_episode_frames >= 1, "reinforce.max_episode_frames",
                                           cfg.reinforce.max_episode_frames, "an integer >= 1"),
        summary="REINFORCE (optional learned baseline): the score-function gradient"),
    "a2c": Algorithm(
        loss=lambda actor, critic, cfg: A2CLoss(actor, critic, **loss_kwargs(cfg)),
        update=_a2c_update, section=A2CConfig, summary="advantage actor-critic, n-step advantages"),
    "trpo": Algorithm(
        loss=lambda actor, critic, cfg: TRPOLoss(actor, critic, **loss_kwargs(cfg)),
        update=_trpo_update, section=TRPOConfig, check=_check_trpo,
        summary="trust-region natural-gradient step on the surrogate"),
    "ppo": Algorithm(
        loss=lambda actor, critic, cfg: PPOClipLoss(actor, critic, clip_epsilon=cfg.ppo.clip_epsilon,
                                                    clip_value=cfg.ppo.clip_value, **loss_kwargs(cfg)),
        update=_ppo_update, section=PPOConfig, check=_check_ppo, summary="PPO-clip"),
    "ppo_kl": Algorithm(
        loss=lambda actor, critic, cfg: KLPenaltyLoss(actor, critic, beta=cfg.ppo_kl.beta, **loss_kwargs(cfg)),
        update=_kl_penalty_update, section=KLPenaltyConfig, check=_check_kl_penalty,
        summary="the KL-penalized surrogate with adaptive β"),
}


# ---- estimators --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Estimator:
    """``make(cfg.estimator, critic) -> ValueEstimatorBase``; ``needs_critic``: it bootstraps from V."""

    make: Callable[[Any, Optional[TensorDictModuleBase]], ValueEstimatorBase]
    needs_critic: bool = False


ESTIMATORS: dict[str, Estimator] = {
    "reward_to_go": Estimator(lambda e, critic: RewardToGoEstimator(gamma=e.gamma, value_network=critic)),
    "full_return": Estimator(lambda e, critic: FullReturnEstimator(gamma=e.gamma, value_network=critic)),
    "n_step": Estimator(lambda e, critic: NStepEstimator(gamma=e.gamma, n=e.n, windows=e.windows,
                                                         value_network=critic), needs_critic=True),
    # TorchRL's GAE, vectorized (its default path loops in Python)
    "gae": Estimator(lambda e, critic: GAE(gamma=e.gamma, lmbda=e.lmbda, value_network=critic, vectorized=True),
                     needs_critic=True),
}


def make_estimator(estimator_cfg, critic: TensorDictModuleBase | None) -> ValueEstimatorBase:
    """The value estimator ``estimator_cfg.name`` names (ours, or TorchRL's vectorized GAE)."""
    entry = ESTIMATORS.get(estimator_cfg.name)
    if entry is None:
        raise ValueError(f"unknown estimator {estimator_cfg.name!r}; expected one of {tuple(ESTIMATORS)}")
    return entry.make(estimator_cfg, critic)


def sections() -> list[tuple[str, type, Any]]:
    """``(name, dataclass, field)`` of each algorithm's config section, for the config schema."""
    return [(name, a.section, field(default_factory=a.section)) for name, a in ALGORITHMS.items() if a.section]
