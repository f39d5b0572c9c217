"""Policy-gradient losses as TorchRL ``LossModule`` subclasses."""
from pg_torchrl.objectives.common import PolicyGradientLoss
from pg_torchrl.objectives.reinforce import ReinforceLoss

__all__ = ["PolicyGradientLoss", "ReinforceLoss"]
