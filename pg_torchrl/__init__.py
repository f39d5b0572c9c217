"""pg_torchrl: policy-gradient algorithms as TorchRL components.

- :mod:`pg_torchrl.value` — return kernels (``functional``) and ``ValueEstimatorBase`` estimators
- :mod:`pg_torchrl.objectives` — ``LossModule`` losses (``ReinforceLoss``, ``A2CLoss``, ``TRPOLoss``, ``PPOClipLoss``)
- :mod:`pg_torchrl.optim` — the TRPO trust-region step (Fisher-vector products, conjugate gradient)
- :mod:`pg_torchrl.envs`, :mod:`pg_torchrl.models`, :mod:`pg_torchrl.data` — env, networks, batch handling
- :mod:`pg_torchrl.pipeline` — the on-policy training loop behind the ``pg-torchrl`` CLI
"""
__version__ = "0.1.0"
