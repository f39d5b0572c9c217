"""The value estimators the config's ``estimator.name`` can name: ours and TorchRL's vectorized GAE."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pg_torchrl.app.algorithms._base import load


@dataclass(frozen=True)
class Estimator:
    """``make(cfg.estimator, critic) -> ValueEstimatorBase``; ``needs_critic``: it bootstraps from V."""

    make: Callable[[Any, Any], Any]
    needs_critic: bool = False


ESTIMATORS: dict[str, Estimator] = {
    "reward_to_go": Estimator(lambda e, critic: load("pg_torchrl.value:RewardToGoEstimator")(
        gamma=e.gamma, value_network=critic)),
    "full_return": Estimator(lambda e, critic: load("pg_torchrl.value:FullReturnEstimator")(
        gamma=e.gamma, value_network=critic)),
    "n_step": Estimator(lambda e, critic: load("pg_torchrl.value:NStepEstimator")(
        gamma=e.gamma, n=e.n, windows=e.windows, value_network=critic), needs_critic=True),
    # TorchRL's GAE, vectorized (its default path loops in Python)
    "gae": Estimator(lambda e, critic: load("torchrl.objectives.value:GAE")(
        gamma=e.gamma, lmbda=e.lmbda, value_network=critic, vectorized=True), needs_critic=True),
}


def make_estimator(estimator_cfg, critic):
    """The value estimator ``estimator_cfg.name`` names (ours, or TorchRL's vectorized GAE)."""
    entry = ESTIMATORS.get(estimator_cfg.name)
    if entry is None:
        raise ValueError(f"unknown estimator {estimator_cfg.name!r}; expected one of {tuple(ESTIMATORS)}")
    return entry.make(estimator_cfg, critic)
