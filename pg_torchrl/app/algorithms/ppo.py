"""PPO-clip: epochs × minibatches of the clipped surrogate, optional KL early stop and annealing."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from pg_torchrl.app.algorithms._base import (Algorithm, Peer, Require, loss_kwargs, make_optimizer,
                                             minibatches_of_two, network_groups, optim_kwargs, rollout_kwargs)
from pg_torchrl.app.schema_fields import from_loss, from_update


@dataclass
class PPOConfig:
    """PPO-clip's own settings."""

    clip_epsilon: float = from_loss()  # ε of the clipped surrogate
    clip_value: Optional[float] = from_loss()  # ε_V of the clipped value loss (null: unclipped)
    target_kl: Optional[float] = from_update()  # stop a batch at KL > 1.5 · target_kl (null: never)
    anneal_lr: bool = False  # learning rates × (1 − frames / total_frames)
    anneal_clip: bool = False  # ε × (1 − frames / total_frames)
    # re-estimate advantages before every epoch (default: once per batch); with clip_value, V_old is then
    # the critic of the start of each epoch, not of collection time
    recompute_advantage: bool = from_update()


def build_loss(cls, actor, critic, cfg):
    return cls(actor, critic, clip_epsilon=cfg.ppo.clip_epsilon, clip_value=cfg.ppo.clip_value, **loss_kwargs(cfg))


def ppo_family_kwargs(cfg, section, remaining) -> dict:
    return dict(**optim_kwargs(cfg), recompute_advantage=section.recompute_advantage,
                lr_schedule=remaining if section.anneal_lr else None)


def build_update(cls, loss, cfg, remaining):
    """The clip ε is the update's to schedule (``anneal_clip``); the loss holds its start value."""
    p = cfg.ppo
    clip = (lambda i: p.clip_epsilon * remaining(i)) if p.anneal_clip else p.clip_epsilon
    return cls(loss, make_optimizer(cfg, network_groups(cfg, loss.actor_network, loss.critic_network)),
               target_kl=p.target_kl, clip_epsilon=clip, **ppo_family_kwargs(cfg, p, remaining))


def check(cfg, require: Require) -> None:
    minibatches_of_two(cfg, require)
    p = cfg.ppo
    require(0 < p.clip_epsilon < 1, "ppo.clip_epsilon", p.clip_epsilon, "a value in (0, 1)")
    require(p.clip_value is None or p.clip_value > 0, "ppo.clip_value", p.clip_value, "a value > 0 or null")
    require(p.target_kl is None or p.target_kl > 0, "ppo.target_kl", p.target_kl, "a value > 0 or null")


def peer_kwargs(cfg) -> dict:
    """SB3's ``PPO``."""
    p = cfg.ppo
    return dict(rollout_kwargs(cfg), n_epochs=cfg.optim.epochs,
                batch_size=cfg.collector.frames_per_batch // cfg.optim.num_minibatches,
                clip_range={"linear": p.clip_epsilon} if p.anneal_clip else p.clip_epsilon, clip_range_vf=p.clip_value,
                target_kl=p.target_kl, ent_coef=cfg.loss.entropy_coeff, vf_coef=cfg.loss.critic_coeff,
                max_grad_norm=cfg.optim.max_grad_norm)


ALGORITHM = Algorithm(
    name="ppo", summary="PPO-clip",
    loss_class="pg_torchrl.objectives:PPOClipLoss", update_class="pg_torchrl.updates:PPOUpdate",
    build_loss=build_loss, build_update=build_update, section=PPOConfig, check=check,
    peer=Peer("stable_baselines3:PPO", "Stable-Baselines3 2.9", speed_target=2.0, kwargs=peer_kwargs))
