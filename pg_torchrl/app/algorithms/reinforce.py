"""REINFORCE: the score-function gradient, with an optional learned baseline."""
from __future__ import annotations

from dataclasses import dataclass

from pg_torchrl.app.algorithms._base import Algorithm, loss_kwargs, make_optimizer, network_groups, optim_kwargs


@dataclass
class ReinforceConfig:
    """REINFORCE's own settings."""

    # critic-free: the longest unfinished episode carried to the next batch, for an env without a time limit
    # of its own (one with max_episode_steps is bounded by it); longer stops the run, naming this key
    max_episode_frames: int = 100_000


def check(cfg, require) -> None:
    require(cfg.reinforce.max_episode_frames >= 1, "reinforce.max_episode_frames", cfg.reinforce.max_episode_frames,
            "an integer >= 1")


def build_loss(cls, actor, critic, cfg):
    return cls(actor, critic, **loss_kwargs(cfg))


def build_update(cls, loss, cfg, remaining, lr_schedule=None):
    """Critic-free: only finished episodes are trained on (``FinishedEpisodes`` carries the rest over), each
    at most the env's time limit long (else ``reinforce.max_episode_frames``)."""
    from pg_torchrl.app.faults import episode_limit
    from pg_torchrl.data import FinishedEpisodes

    actor, critic = loss.actor_network, loss.critic_network
    episodes = FinishedEpisodes(max_episode_steps=episode_limit(cfg)[0]) if critic is None else None
    return cls(loss, make_optimizer(cfg, network_groups(cfg, actor, critic)), **optim_kwargs(cfg),
               episodes=episodes, lr_schedule=lr_schedule)


ALGORITHM = Algorithm(
    name="reinforce", summary="REINFORCE (optional learned baseline): the score-function gradient",
    loss_class="pg_torchrl.objectives:ReinforceLoss", update_class="pg_torchrl.updates:ScoreFunctionUpdate",
    build_loss=build_loss, build_update=build_update, needs_critic=False, section=ReinforceConfig, check=check,
    benchmark_frames=80_000)
