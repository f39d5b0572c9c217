"""A2C: advantage actor-critic on n-step (or GAE) advantages, one gradient step per batch by default."""
from __future__ import annotations

from dataclasses import dataclass

from pg_torchrl.app.algorithms import reinforce
from pg_torchrl.app.algorithms._base import Algorithm, Peer, rollout_kwargs


@dataclass
class A2CConfig:
    """A2C's own settings."""

    anneal_lr: bool = False  # learning rates × (1 − frames / total_frames) (RL Zoo's lin_<lr>)


def build_update(cls, loss, cfg, remaining):
    return reinforce.build_update(cls, loss, cfg, remaining, lr_schedule=remaining if cfg.a2c.anneal_lr else None)


def peer_kwargs(cfg) -> dict:
    """SB3's ``A2C``: one step per batch, RMSprop when ``optim.name`` is rmsprop."""
    return dict(rollout_kwargs(cfg), ent_coef=cfg.loss.entropy_coeff, vf_coef=cfg.loss.critic_coeff,
                max_grad_norm=cfg.optim.max_grad_norm, use_rms_prop=cfg.optim.name == "rmsprop",
                rms_prop_eps=cfg.optim.eps)


ALGORITHM = Algorithm(
    name="a2c", summary="advantage actor-critic, n-step advantages",
    loss_class="pg_torchrl.objectives:A2CLoss", update_class="pg_torchrl.updates:ScoreFunctionUpdate",
    build_loss=reinforce.build_loss, build_update=build_update, section=A2CConfig,
    peer=Peer("stable_baselines3:A2C", "Stable-Baselines3 2.9", speed_target=1.5, kwargs=peer_kwargs), benchmark_frames=40_000)
