"""What an algorithm declares (:class:`Algorithm`, its benchmark :class:`Peer`) and the helpers its build
functions share. Importable without torch: the library is imported when a loss or update is built."""
from __future__ import annotations

import contextlib
import importlib
import re
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import Any, Optional

__all__ = ["Algorithm", "Peer", "Require", "load", "make_optimizer", "network_groups", "loss_kwargs",
           "remaining_budget", "config_errors"]

Require = Callable[[bool, str, Any, str], None]  # require(condition, key, value, expected)


def load(target: str) -> Any:
    """The object ``"module:name"`` names (imported on first use)."""
    module, _, name = target.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class Peer:
    """The benchmarks' peer implementation of an algorithm: ``cls`` (``"module:Class"``, constructed as
    ``cls("MlpPolicy", env, **kwargs)`` with the cell's RL Zoo kwargs), its ``label`` in the tables, and the
    ``speed_target``: our training frames/s over the peer's that the CartPole cell must reach (None: none set),
    and ``kwargs(cfg)``: our config as the peer's keyword arguments (what a cell whose config does the peer's
    computation must agree with; ``{"linear": x}`` is a linearly annealed x)."""

    cls: str
    label: str
    speed_target: Optional[float] = None
    kwargs: Optional[Callable[[Any], dict]] = None


@dataclass(frozen=True)
class Algorithm:
    """One algorithm, declared once: its ``name`` (the config's ``algorithm:``), a one-line ``summary`` (the
    CLI's help), ``loss_class`` and ``update_class`` (``"module:Class"``: where the defaults of the
    ``from_loss`` / ``from_update`` fields come from), ``build_loss(cls, actor, critic, cfg)`` and
    ``build_update(cls, loss, cfg, remaining)`` (``remaining``: ``i ↦`` the fraction of the budget left after
    batch ``i``, what annealing scales by), its config ``section`` (a dataclass, ``cfg.<name>``, or None),
    ``needs_critic``, ``check(cfg, require)`` for rules the types cannot express, its benchmark ``peer`` and
    ``benchmark_frames`` (the CartPole budget of ``benchmarks.revisions``)."""

    name: str
    summary: str
    loss_class: str
    update_class: str
    build_loss: Callable[..., Any]
    build_update: Callable[..., Any]
    section: Optional[type] = None
    needs_critic: bool = True
    check: Optional[Callable[[Any, Require], None]] = None
    peer: Optional[Peer] = None
    benchmark_frames: int = 51_200

    def loss(self, actor, critic, cfg):
        """The loss, its constructor's ``ValueError`` raised as a ``ConfigError`` naming the key."""
        with config_errors(cfg, (self.name, "loss")):
            return self.build_loss(load(self.loss_class), actor, critic, cfg)

    def update(self, loss, cfg, remaining: Callable[[int], float]):
        """The update rule over ``loss``, its constructor's ``ValueError`` raised as a ``ConfigError``."""
        with config_errors(cfg, (self.name, "optim")):
            return self.build_update(load(self.update_class), loss, cfg, remaining)


@contextlib.contextmanager
def config_errors(cfg, sections: tuple[str, ...]):
    """Turn a library constructor's ``ValueError`` that names one of its parameters into a ``ConfigError``
    naming the config key it came from (the first of ``sections`` with a field of that name); any other
    error passes unchanged."""
    from pg_torchrl.app.schema import ConfigError

    try:
        yield
    except ConfigError:
        raise
    except ValueError as err:
        msg = str(err)
        for name in sections:
            part = getattr(cfg, name, None)
            for f in fields(part) if part is not None else ():
                if re.search(rf"(^|[\s(']){f.name}\b", msg):
                    raise ConfigError(f"{name}.{f.name}={getattr(part, f.name)!r}: {msg}") from None
        raise


def make_optimizer(cfg, groups):
    """``optim.name`` (Adam or RMSprop, with ``optim.eps``) over ``(parameters, learning rate)`` groups."""
    import torch

    param_groups = [{"params": params, "lr": lr} for params, lr in groups]
    if cfg.optim.name == "rmsprop":
        return torch.optim.RMSprop(param_groups, alpha=cfg.optim.rmsprop_alpha, eps=cfg.optim.eps, foreach=True)
    # the fused kernel: one call for all parameters (docs/benchmarks.md: faster than the default here)
    return torch.optim.Adam(param_groups, eps=cfg.optim.eps, fused=True)


def network_groups(cfg, actor, critic) -> list:
    """The actor at ``optim.lr``, the critic at ``optim.critic_lr`` (α_actor, α_critic): one parameter group per
    rate — one for both networks when the rates are equal, so that the optimizer's step is one kernel call, not
    one per network (the actor's parameters first either way). Layers shared by both train at the actor's rate."""
    actor_params = list(actor.parameters())
    if critic is None:
        return [(actor_params, cfg.optim.lr)]
    seen = {id(p) for p in actor_params}
    critic_params = [p for p in critic.parameters() if id(p) not in seen]
    critic_lr = cfg.optim.critic_lr or cfg.optim.lr
    if critic_lr == cfg.optim.lr:
        return [(actor_params + critic_params, cfg.optim.lr)]
    return [(actor_params, cfg.optim.lr), (critic_params, critic_lr)]


def loss_kwargs(cfg) -> dict:
    """The ``loss.*`` settings that are set (null: the loss class's own default)."""
    return {k: v for k, v in vars(cfg.loss).items() if v is not None}


def optim_kwargs(cfg) -> dict:
    """``optim.epochs``, ``optim.num_minibatches``, ``optim.max_grad_norm``: every update rule takes them."""
    o = cfg.optim
    return dict(epochs=o.epochs, num_minibatches=o.num_minibatches, max_grad_norm=o.max_grad_norm)


def remaining_budget(cfg) -> Callable[[int], float]:
    """The fraction of ``collector.total_frames`` left after each batch (a fresh run's annealing)."""
    from pg_torchrl.updates import linear_schedule

    return linear_schedule(cfg.collector.frames_per_batch, cfg.collector.total_frames)


def rollout_kwargs(cfg) -> dict:
    """The settings every SB3 on-policy algorithm shares, from our config."""
    c, lr = cfg.collector, cfg.optim.lr
    section = getattr(cfg, cfg.algorithm, None)
    return dict(n_envs=cfg.env.num_envs, n_steps=c.frames_per_batch // cfg.env.num_envs, gamma=cfg.estimator.gamma,
                gae_lambda=cfg.estimator.lmbda if cfg.estimator.name == "gae" else 1.0,
                learning_rate={"linear": lr} if getattr(section, "anneal_lr", False) else lr,
                normalize_advantage=cfg.loss.normalize_advantage)


def minibatches_of_two(cfg, require: Require) -> None:
    """``optim.num_minibatches`` ≤ ``frames_per_batch // 2``: a minibatch of one cannot be normalized."""
    limit = cfg.collector.frames_per_batch // 2
    require(cfg.optim.num_minibatches <= limit, "optim.num_minibatches", cfg.optim.num_minibatches,
            f"at most collector.frames_per_batch // 2 = {limit} for {cfg.algorithm} (a minibatch of one "
            "transition cannot be normalized)")
