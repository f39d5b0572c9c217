"""The registry: each algorithm declared once, in its own module here, and the value estimators.

An algorithm's module declares an :class:`Algorithm`: its config section (``cfg.<name>``), its loss class and
update rule (where the defaults of its ``from_loss`` / ``from_update`` fields come from), how a config
builds them, its checks, a one-line summary, and its benchmark peer. The config schema, the CLI's help and
the benchmarks derive everything they know of an algorithm from :data:`ALGORITHMS`.

Adding an algorithm: its loss and update rule in the library, one module here (listed in ``_MODULES``), and its
YAMLs in ``configs/``. Importing this package imports no torch: the library is imported when a loss or an
update is built.

This is the only code below the trainer that reads a config; the losses and update rules it builds take
plain values.
"""
from __future__ import annotations

import importlib
from dataclasses import field
from typing import Any

from pg_torchrl.app.algorithms._base import (Algorithm, Peer, load, loss_kwargs, make_optimizer, network_groups,
                                             remaining_budget)
from pg_torchrl.app.algorithms.estimators import ESTIMATORS, Estimator, make_estimator

__all__ = ["Algorithm", "Peer", "Estimator", "ALGORITHMS", "ESTIMATORS", "make_estimator", "make_optimizer",
           "network_groups", "loss_kwargs", "remaining_budget", "sections", "load"]

_MODULES = ("reinforce", "a2c", "trpo", "ppo", "ppo_kl")  # the first is the schema's default algorithm

ALGORITHMS: dict[str, Algorithm] = {}
for _module in _MODULES:
    _entry = importlib.import_module(f"{__name__}.{_module}").ALGORITHM
    ALGORITHMS[_entry.name] = _entry


def sections() -> list[tuple[str, type, Any]]:
    """``(name, dataclass, field)`` of each algorithm's config section, for the config schema."""
    return [(name, a.section, field(default_factory=a.section)) for name, a in ALGORITHMS.items() if a.section]

# the algorithms' config sections, by their names
from pg_torchrl.app.algorithms.a2c import A2CConfig  # noqa: E402
from pg_torchrl.app.algorithms.ppo import PPOConfig  # noqa: E402
from pg_torchrl.app.algorithms.ppo_kl import KLPenaltyConfig  # noqa: E402
from pg_torchrl.app.algorithms.trpo import TRPOConfig  # noqa: E402

__all__ += ["A2CConfig", "PPOConfig", "KLPenaltyConfig", "TRPOConfig"]
