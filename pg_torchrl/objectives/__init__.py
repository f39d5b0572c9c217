"""Policy-gradient losses as TorchRL ``LossModule`` subclasses, thin classes over the kernels of
:mod:`pg_torchrl.objectives.functional`."""
from pg_torchrl.objectives.a2c import A2CLoss
from pg_torchrl.objectives.common import PolicyGradientLoss
from pg_torchrl.objectives.kl_penalty import KLPenaltyLoss
from pg_torchrl.objectives.ppo import PPOClipLoss
from pg_torchrl.objectives.reinforce import ReinforceLoss
from pg_torchrl.objectives.trpo import TRPOLoss

__all__ = ["PolicyGradientLoss", "ReinforceLoss", "A2CLoss", "TRPOLoss", "PPOClipLoss", "KLPenaltyLoss"]
