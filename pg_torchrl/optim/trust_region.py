"""The natural-gradient trust-region step of TRPO, as separate, testable functions.

Key equations (the seed's TRPO section):

    (1) maximize L(θ) = E[πθ(a|s)/π_old(a|s) · A]   s.t.   D̄_KL(π_old ‖ πθ) ≤ δ
    (2) D̄_KL(θ_old + Δ) ≈ ½ Δᵀ F Δ,   F = ∇²_θ D̄_KL at θ_old (the Fisher matrix)
    (3) the natural-gradient direction x = F⁻¹ g, g = ∇_θ L, solved by conjugate gradient with
        Fisher-vector products F v = ∇_θ (∇_θ D̄_KL · v) (double backprop; F is never formed)
    (4) the full step Δ = √(2δ / xᵀ(F + λI)x) · x puts the damped quadratic model ½Δᵀ(F + λI)Δ exactly on
        the trust-region boundary (λ is the damping of the solve, as in the references; with λ > 0 the
        exact KL of the full step is below δ, the line search checks it anyway)
    (5) backtracking: θ = θ_old + βᵏ Δ for k = 0, 1, ..., accepting the first candidate with
        D̄_KL ≤ δ and L(θ) − L(θ_old) > 0; if none is accepted, θ_old is restored exactly.

Here the objective is passed as a *loss to minimize* (``loss = −L``), as a ``LossModule`` returns it.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor
from torch.nn.utils import parameters_to_vector

__all__ = [
    "flat_grad", "fisher_operator", "fisher_vector_product", "conjugate_gradient", "trust_region_step",
    "TrustRegionResult", "CGResult",
]


def flat_grad(
    y: Tensor, params: Sequence[torch.nn.Parameter], *, create_graph: bool = False, retain_graph: bool | None = None
) -> Tensor:
    """``∇_θ y`` as one flat vector (zeros for parameters ``y`` does not depend on)."""
    grads = torch.autograd.grad(y, params, create_graph=create_graph, retain_graph=retain_graph, allow_unused=True)
    return torch.cat([(torch.zeros_like(p) if g is None else g).reshape(-1) for g, p in zip(grads, params)])


def fisher_operator(
    kl_fn: Callable[[], Tensor], params: Sequence[torch.nn.Parameter], *, damping: float = 0.1
) -> Callable[[Tensor], Tensor]:
    """``v ↦ (F + λI) v`` with ``F = ∇²_θ D̄_KL`` (eq. 3), by double backprop ``∇_θ (∇_θ D̄_KL · v)``.
    The KL and its gradient graph are built once and reused for every product."""
    grad_kl = flat_grad(kl_fn(), params, create_graph=True)

    def fvp(vector: Tensor) -> Tensor:
        return flat_grad(grad_kl @ vector.detach(), params, retain_graph=True) + damping * vector

    return fvp


def fisher_vector_product(
    kl_fn: Callable[[], Tensor], params: Sequence[torch.nn.Parameter], vector: Tensor, *, damping: float = 0.1
) -> Tensor:
    """``(F + λI) v`` with ``F = ∇²_θ D̄_KL`` (eq. 3).

    Args:
        kl_fn: returns the mean KL between the behaviour policy (held constant) and the current one; at
            ``θ = θ_old`` its gradient is zero and its Hessian is the Fisher matrix.
        params: the policy parameters θ.
        vector: ``v``, flat, of the parameters' total size.
        damping: ``λ``, added for numerical stability of the conjugate-gradient solve.
    """
    return fisher_operator(kl_fn, params, damping=damping)(vector)


@torch.no_grad()
def _set_flat(params: Sequence[torch.nn.Parameter], vector: Tensor) -> None:
    """Copy a flat vector into the parameters, in place (the Parameter objects and storages stay)."""
    i = 0
    for p in params:
        n = p.numel()
        p.copy_(vector[i : i + n].view_as(p))
        i += n


@dataclass
class CGResult:
    x: Tensor
    iterations: int
    residual: float  # ‖b − A x‖² at the end


def conjugate_gradient(
    matvec: Callable[[Tensor], Tensor], b: Tensor, *, iterations: int = 10, residual_tol: float = 1e-10
) -> CGResult:
    """Solve ``A x = b`` for symmetric positive-definite ``A`` given only ``v ↦ A v``.

    Standard CG from ``x₀ = 0``: ``r = b − A x``, ``p = r``; each iteration
    ``α = rᵀr / pᵀAp``, ``x ← x + αp``, ``r ← r − αAp``, ``p ← r + (r'ᵀr' / rᵀr) p``,
    stopping after ``iterations`` or when ``rᵀr < residual_tol``.
    """
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = r @ r
    done = 0
    for done in range(1, iterations + 1):
        if rr < residual_tol:
            done -= 1
            break
        Ap = matvec(p)
        alpha = rr / (p @ Ap)
        x = x + alpha * p
        r = r - alpha * Ap
        rr_new = r @ r
        p = r + (rr_new / rr) * p
        rr = rr_new
    return CGResult(x=x, iterations=done, residual=float(rr))


@dataclass
class TrustRegionResult:
    """Diagnostics of one trust-region step."""

    accepted: bool  # a candidate was accepted (always True without line search)
    backtracks: int  # candidates rejected before the accepted one (max_backtracks if none accepted)
    step_fraction: float  # βᵏ of the accepted step (0 if none)
    kl: float  # D̄_KL after the step (at θ_old again if rejected)
    improvement: float  # actual decrease of the loss, L(θ) − L(θ_old)
    expected_improvement: float  # first-order prediction gᵀΔ for the accepted step
    improvement_ratio: float  # actual / expected
    cg_iterations: int
    cg_residual: float


@torch.no_grad()
def _evaluate(fn: Callable[[], Tensor]) -> float:
    return float(fn())


def trust_region_step(
    params: Sequence[torch.nn.Parameter],
    loss_fn: Callable[[], Tensor],
    kl_fn: Callable[[], Tensor],
    *,
    max_kl: float = 0.01,
    cg_iterations: int = 10,
    cg_residual_tol: float = 1e-10,
    damping: float = 0.1,
    backtrack_coeff: float = 0.8,
    max_backtracks: int = 10,
    line_search: bool = True,
    fisher_kl_fn: Callable[[], Tensor] | None = None,
) -> TrustRegionResult:
    """One TRPO update of ``params`` in place (eqs. 3–5); with ``line_search=False``, the natural policy
    gradient step (NPG): the full step ``Δ`` taken without checks.

    Args:
        params: the policy parameters θ (currently θ_old).
        loss_fn: returns the loss to minimize, ``−L(θ)`` (e.g. a TRPO loss's ``loss_objective``).
        kl_fn: returns ``D̄_KL(π_old ‖ πθ)`` on the batch (the constraint, checked exactly).
        max_kl: ``δ``.
        cg_iterations, cg_residual_tol: conjugate-gradient budget.
        damping: ``λ`` in ``(F + λI)``.
        backtrack_coeff, max_backtracks: ``β`` and the number of candidates tried.
        line_search: False for NPG.
        fisher_kl_fn: the KL used for the Fisher-vector products, if different from ``kl_fn`` (e.g. on
            every k-th sample of the batch, a cheaper Fisher estimate as in the references).
    """
    params = [p for p in params if p.requires_grad]
    loss = loss_fn()
    g = flat_grad(loss, params)  # gradient of −L
    if not torch.isfinite(g).all():
        raise FloatingPointError("the surrogate's gradient is not finite; refusing to step")
    fvp = fisher_operator(fisher_kl_fn if fisher_kl_fn is not None else kl_fn, params, damping=damping)
    cg = conjugate_gradient(fvp, -g, iterations=cg_iterations, residual_tol=cg_residual_tol)
    x = cg.x  # ≈ F⁻¹ ∇L, the ascent direction of L
    xFx = float(x @ fvp(x))
    del fvp  # frees the KL graph
    old = parameters_to_vector(params).detach().clone()
    loss_old = float(loss.detach())
    if not xFx > 0 or not torch.isfinite(x).all():
        return TrustRegionResult(False, 0, 0.0, 0.0, 0.0, 0.0, float("nan"), cg.iterations, cg.residual)
    full_step = (2 * max_kl / xFx) ** 0.5 * x  # eq. (4)
    expected_full = float(-(g @ full_step))  # first-order decrease of the loss

    fraction = 1.0
    for k in range(max_backtracks if line_search else 1):
        _set_flat(params, old + fraction * full_step)
        loss_new, kl = _evaluate(loss_fn), _evaluate(kl_fn)
        improvement = loss_old - loss_new
        expected = expected_full * fraction
        if not line_search or (kl <= max_kl and improvement > 0):  # a NaN loss or KL fails both tests
            return TrustRegionResult(True, k, fraction, kl, improvement, expected,
                                     improvement / expected if expected else float("nan"),
                                     cg.iterations, cg.residual)
        fraction *= backtrack_coeff
    _set_flat(params, old)  # eq. (5): nothing accepted, θ_old exactly
    return TrustRegionResult(False, max_backtracks, 0.0, _evaluate(kl_fn), 0.0, 0.0, float("nan"),
                             cg.iterations, cg.residual)
