"""KL-penalty PPO: the KL-penalized surrogate with the PPO paper's adaptive β."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from pg_torchrl.app.algorithms._base import Algorithm, Require, make_optimizer, minibatches_of_two, network_groups
from pg_torchrl.app.algorithms._base import loss_kwargs
from pg_torchrl.app.algorithms.ppo import ppo_family_kwargs
from pg_torchrl.app.schema_fields import from_loss, from_update


@dataclass
class KLPenaltyConfig:
    """KL-penalty PPO's own settings."""

    beta: float = from_loss()  # initial β
    target_kl: Optional[float] = from_update()  # d_targ of adaptive β (null: β fixed)
    anneal_lr: bool = False  # learning rates × (1 − frames / total_frames)
    recompute_advantage: bool = from_update()  # re-estimate advantages before every epoch


def build_loss(cls, actor, critic, cfg):
    return cls(actor, critic, beta=cfg.ppo_kl.beta, **loss_kwargs(cfg))


def build_update(cls, loss, cfg, remaining):
    return cls(loss, make_optimizer(cfg, network_groups(cfg, loss.actor_network, loss.critic_network)),
               target_kl=cfg.ppo_kl.target_kl, **ppo_family_kwargs(cfg, cfg.ppo_kl, remaining))


def check(cfg, require: Require) -> None:
    minibatches_of_two(cfg, require)
    k = cfg.ppo_kl
    require(k.beta >= 0, "ppo_kl.beta", k.beta, "a value >= 0")
    require(k.target_kl is None or k.target_kl > 0, "ppo_kl.target_kl", k.target_kl, "a value > 0 or null")


ALGORITHM = Algorithm(
    name="ppo_kl", summary="the KL-penalized surrogate with adaptive β",
    loss_class="pg_torchrl.objectives:KLPenaltyLoss", update_class="pg_torchrl.updates:KLPenaltyUpdate",
    build_loss=build_loss, build_update=build_update, section=KLPenaltyConfig, check=check)
