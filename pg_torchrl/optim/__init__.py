"""Update rules: the natural-gradient trust-region step (TRPO / NPG)."""
from pg_torchrl.optim.trust_region import (
    CGResult,
    TrustRegionResult,
    conjugate_gradient,
    fisher_operator,
    fisher_vector_product,
    flat_grad,
    trust_region_step,
)

__all__ = [
    "CGResult",
    "TrustRegionResult",
    "conjugate_gradient",
    "fisher_operator",
    "fisher_vector_product",
    "flat_grad",
    "trust_region_step",
]
