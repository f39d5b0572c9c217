"""Return and advantage estimators (``ValueEstimatorBase`` modules) over pure kernels."""
from pg_torchrl.value import functional
from pg_torchrl.value.monte_carlo import FullReturnEstimator, RewardToGoEstimator
from pg_torchrl.value.n_step import NStepEstimator

__all__ = ["functional", "RewardToGoEstimator", "FullReturnEstimator", "NStepEstimator"]
