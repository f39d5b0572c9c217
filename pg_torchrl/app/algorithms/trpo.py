"""TRPO: the natural-gradient trust-region step on the surrogate; the critic fit by its own optimizer."""
from __future__ import annotations

import math
from dataclasses import dataclass

from pg_torchrl.app.algorithms._base import (Algorithm, Peer, Require, loss_kwargs, make_optimizer, optim_kwargs,
                                             rollout_kwargs)
from pg_torchrl.app.schema_fields import ctor, from_update

_STEP = "pg_torchrl.optim:trust_region_step"  # the trust-region step owns these defaults


@dataclass
class TRPOConfig:
    """TRPO's trust-region step."""

    max_kl: float = ctor(_STEP)  # δ, the trust region on the mean KL
    cg_iterations: int = ctor(_STEP)  # conjugate-gradient iterations for F⁻¹g
    cg_residual_tol: float = ctor(_STEP)  # conjugate gradient stops below this residual
    damping: float = ctor(_STEP)  # λ in (F + λI)
    backtrack_coeff: float = ctor(_STEP)  # the line search shrinks the step by this factor
    max_backtracks: int = ctor(_STEP)  # line-search trials before the step is rejected
    line_search: bool = ctor(_STEP)  # false: the natural policy gradient (NPG) step
    fisher_subsample: int = from_update()  # Fisher-vector products on every k-th transition


def build_loss(cls, actor, critic, cfg):
    return cls(actor, critic, **loss_kwargs(cfg))


def build_update(cls, loss, cfg, remaining):
    critic_lr = cfg.optim.critic_lr or cfg.optim.lr
    return cls(loss, make_optimizer(cfg, [(list(loss.critic_network.parameters()), critic_lr)]),
               **vars(cfg.trpo), **optim_kwargs(cfg))


def check(cfg, require: Require) -> None:
    require(not cfg.model.shared, "model.shared", cfg.model.shared,
            f"false for {cfg.algorithm} (the trust-region step must move the policy's parameters only)")
    t = cfg.trpo
    require(t.max_kl > 0, "trpo.max_kl", t.max_kl, "a value > 0")
    require(t.damping >= 0, "trpo.damping", t.damping, "a value >= 0")
    require(0 < t.backtrack_coeff < 1, "trpo.backtrack_coeff", t.backtrack_coeff, "a value in (0, 1)")
    for key in ("cg_iterations", "max_backtracks", "fisher_subsample"):
        require(getattr(t, key) >= 1, f"trpo.{key}", getattr(t, key), "an integer >= 1")


def kl_dims(env_id: str) -> int:
    """The number of action dimensions d that sb3-contrib's TRPO averages its KL over: it takes the mean of
    torch's per-dimension ``Normal`` KL over the batch *and* the d dimensions of a Box action, so that its
    ``target_kl`` bounds D̄_KL / d, where ours bounds D̄_KL (summed over the dimensions, the paper's). A
    discrete action's KL is one number per state: d = 1."""
    import gymnasium as gym

    env = gym.make(env_id)
    space = env.action_space
    env.close()
    return int(math.prod(space.shape)) if isinstance(space, gym.spaces.Box) else 1


def peer_kwargs(cfg) -> dict:
    """sb3-contrib's ``TRPO``: its ``learning_rate`` is the critic's. Its trust region and damping are ours
    over d (:func:`kl_dims`): it solves (F/d + λ_sb3·I) x = g and bounds D̄_KL/d ≤ δ_sb3, the same step as
    ours with δ = d·δ_sb3 and λ = d·λ_sb3 (tested: tests/test_sb3_parity.py)."""
    t, d = cfg.trpo, kl_dims(cfg.env.id)
    return dict(rollout_kwargs(cfg), learning_rate=cfg.optim.critic_lr or cfg.optim.lr,
                batch_size=cfg.collector.frames_per_batch // cfg.optim.num_minibatches,
                n_critic_updates=cfg.optim.epochs, target_kl=round(t.max_kl / d, 12), cg_max_steps=t.cg_iterations,
                cg_damping=round(t.damping / d, 12), line_search_shrinking_factor=t.backtrack_coeff,
                line_search_max_iter=t.max_backtracks, sub_sampling_factor=t.fisher_subsample)


ALGORITHM = Algorithm(
    name="trpo", summary="trust-region natural-gradient step on the surrogate",
    loss_class="pg_torchrl.objectives:TRPOLoss", update_class="pg_torchrl.updates:TRPOUpdate",
    build_loss=build_loss, build_update=build_update, section=TRPOConfig, check=check,
    peer=Peer("sb3_contrib:TRPO", "sb3-contrib 2.9", speed_target=1.5, kwargs=peer_kwargs))
