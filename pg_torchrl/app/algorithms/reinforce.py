"""REINFORCE: the score-function gradient, with an optional learned baseline."""
from __future__ import annotations

from pg_torchrl.app.algorithms._base import Algorithm, loss_kwargs, make_optimizer, network_groups, optim_kwargs


def build_loss(cls, actor, critic, cfg):
    return cls(actor, critic, **loss_kwargs(cfg))


def build_update(cls, loss, cfg, remaining, lr_schedule=None):
    """Critic-free: only finished episodes are trained on (``FinishedEpisodes`` carries the rest over)."""
    from pg_torchrl.data import FinishedEpisodes

    actor, critic = loss.actor_network, loss.critic_network
    return cls(loss, make_optimizer(cfg, network_groups(cfg, actor, critic)), **optim_kwargs(cfg),
               episodes=FinishedEpisodes() if critic is None else None, lr_schedule=lr_schedule)


ALGORITHM = Algorithm(
    name="reinforce", summary="REINFORCE (optional learned baseline): the score-function gradient",
    loss_class="pg_torchrl.objectives:ReinforceLoss", update_class="pg_torchrl.updates:ScoreFunctionUpdate",
    build_loss=build_loss, build_update=build_update, needs_critic=False, benchmark_frames=80_000)
