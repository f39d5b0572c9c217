"""pg_torchrl: policy-gradient algorithms as TorchRL components.

The library (no config anywhere in it):

- :mod:`pg_torchrl.value` — return kernels (``functional``) and ``ValueEstimatorBase`` estimators
- :mod:`pg_torchrl.objectives` — ``LossModule`` losses (``ReinforceLoss``, ``A2CLoss``, ``TRPOLoss``, ``PPOClipLoss``,
  ``KLPenaltyLoss``) over pure loss kernels (``functional``)
- :mod:`pg_torchrl.optim` — the TRPO trust-region step (Fisher-vector products, conjugate gradient)
- :mod:`pg_torchrl.updates` — config-free update rules: ``(loss, optimizer, plain arguments)(batch) -> dict``
- :mod:`pg_torchrl.models`, :mod:`pg_torchrl.envs`, :mod:`pg_torchrl.data` — networks, envs and their
  transforms, batch handling
- :mod:`pg_torchrl.testing` — gradient and contract checks for any TorchRL loss

The application, :mod:`pg_torchrl.app` (config, trainer, CLI), whose entry points are re-exported here lazily:
``Trainer``, ``load_config``, ``trainer_from_checkpoint`` (importing ``pg_torchrl.objectives`` pulls in no config).
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

_LAZY = {"Trainer": "pg_torchrl.app.trainer", "trainer_from_checkpoint": "pg_torchrl.app.trainer",
         "load_config": "pg_torchrl.app.config"}

__all__ = [*_LAZY, "__version__"]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'pg_torchrl' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_LAZY])
