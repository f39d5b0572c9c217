"""Update rules a user composes without our trainer: each is built from a loss, its optimizer(s) and plain
keyword arguments, and called on a collected batch, ``update(batch) -> dict[str, float]``."""
from pg_torchrl.updates.common import NonFiniteLossError, Update, gradient_step
from pg_torchrl.updates.ppo import KLPenaltyUpdate, PPOUpdate, linear_schedule
from pg_torchrl.updates.score_function import ScoreFunctionUpdate
from pg_torchrl.updates.trpo import TRPOUpdate

__all__ = ["Update", "ScoreFunctionUpdate", "TRPOUpdate", "PPOUpdate", "KLPenaltyUpdate", "gradient_step",
           "linear_schedule", "NonFiniteLossError"]
