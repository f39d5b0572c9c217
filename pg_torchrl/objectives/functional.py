"""Pure loss kernels: tensors in, tensors out; they know no keys, modules or configs.

Shapes: every per-transition input is ``[*B, 1]`` (or any shape, as long as the inputs of one call agree);
the losses return scalars — means over every entry, signs such that they are minimized. Notation:
``ρₜ = log πθ(aₜ|sₜ) − log π_old(aₜ|sₜ)`` (``log_ratio``), ``rₜ = exp ρₜ``, ``Aₜ`` the advantage (a constant).
"""
from __future__ import annotations

import torch
from torch import Tensor
from torch.nn import functional as F

__all__ = [
    "CRITIC_LOSSES",
    "score_function_loss",
    "importance_weighted_surrogate_loss",
    "clipped_surrogate_loss",
    "kl_penalized_surrogate_loss",
    "critic_loss",
    "k3_kl",
    "explained_variance",
    "standardize",
]

CRITIC_LOSSES = ("l2", "smooth_l1", "l1")


def _check_same_shape(**tensors: Tensor) -> None:
    shapes = {name: tuple(t.shape) for name, t in tensors.items()}
    if len(set(shapes.values())) > 1:
        raise ValueError(f"shapes must agree, got {', '.join(f'{k} {list(v)}' for k, v in shapes.items())}")


def score_function_loss(log_prob: Tensor, advantage: Tensor) -> Tensor:
    """``L(θ) = −(1/N) Σₜ log πθ(aₜ|sₜ) Aₜ``; its gradient is minus the vanilla policy gradient
    ``(1/N) Σₜ ∇log πθ(aₜ|sₜ) Aₜ``."""
    _check_same_shape(log_prob=log_prob, advantage=advantage)
    return -(log_prob * advantage.detach()).mean()


def importance_weighted_surrogate_loss(log_ratio: Tensor, advantage: Tensor) -> Tensor:
    """``−L(θ) = −(1/N) Σₜ rₜ(θ) Aₜ`` (TRPO's surrogate); ``∇L(θ_old) = (1/N) Σₜ ∇log πθ Aₜ``."""
    _check_same_shape(log_ratio=log_ratio, advantage=advantage)
    return -(log_ratio.exp() * advantage.detach()).mean()


def clipped_surrogate_loss(log_ratio: Tensor, advantage: Tensor, epsilon: float) -> Tensor:
    """``−L^CLIP(θ) = −(1/N) Σₜ min(rₜ(θ) Aₜ, clip(rₜ(θ), 1 − ε, 1 + ε) Aₜ)`` (PPO-clip).

    Where the min takes the clipped term the gradient is zero: for Aₜ > 0 once rₜ > 1 + ε, for Aₜ < 0 once
    rₜ < 1 − ε."""
    _check_same_shape(log_ratio=log_ratio, advantage=advantage)
    ratio, advantage = log_ratio.exp(), advantage.detach()
    return -torch.minimum(ratio * advantage, ratio.clamp(1 - epsilon, 1 + epsilon) * advantage).mean()


def kl_penalized_surrogate_loss(log_ratio: Tensor, advantage: Tensor, kl: Tensor, beta: float) -> Tensor:
    """``−L^KLPEN(θ) = −(1/N) Σₜ [rₜ(θ) Aₜ − β KL(π_old(·|sₜ) ‖ πθ(·|sₜ))]`` (the seed's KL-penalized
    surrogate; PPO paper eq. 8). ``kl`` is the per-state KL, differentiable in θ; at θ_old it is 0 with zero
    gradient, so the gradient there is the vanilla policy gradient."""
    _check_same_shape(log_ratio=log_ratio, advantage=advantage, kl=kl)
    return -(log_ratio.exp() * advantage.detach() - beta * kl).mean()


def _distance(value: Tensor, target: Tensor, loss_type: str) -> Tensor:
    if loss_type == "l2":
        return (value - target).pow(2)
    if loss_type == "smooth_l1":
        return F.smooth_l1_loss(value, target, reduction="none")
    if loss_type == "l1":
        return (value - target).abs()
    raise ValueError(f"loss_type must be one of {CRITIC_LOSSES}, got {loss_type!r}")


def critic_loss(
    value: Tensor, target: Tensor, loss_type: str = "l2", *, old_value: Tensor | None = None,
    clip: float | None = None,
) -> Tensor:
    """``(1/N) Σₜ ℓ(V_φ(sₜ), Rₜ)`` with ``ℓ`` = ``(V − R)²`` (l2), Huber (smooth_l1) or ``|V − R|`` (l1);
    ``R`` is detached.

    With ``clip`` = ε_V and ``old_value`` = V_old (PPO's clipped value loss), the pessimistic
    ``(1/N) Σₜ max(ℓ(V_φ(sₜ), Rₜ), ℓ(V_old + clip(V_φ(sₜ) − V_old, −ε_V, ε_V), Rₜ))``."""
    _check_same_shape(value=value, target=target)
    target = target.detach()
    loss = _distance(value, target, loss_type)
    if clip is not None:
        if old_value is None:
            raise ValueError("a clipped critic loss needs old_value (V_old)")
        _check_same_shape(value=value, old_value=old_value)
        old_value = old_value.detach()
        clipped = old_value + (value - old_value).clamp(-clip, clip)
        loss = torch.maximum(loss, _distance(clipped, target, loss_type))
    return loss.mean()


def k3_kl(log_ratio: Tensor) -> Tensor:
    """Per-sample ``(rₜ − 1) − log rₜ``: for aₜ ~ π_old an unbiased, non-negative estimate of
    KL(π_old ‖ πθ) (Schulman's "k3")."""
    return log_ratio.exp() - 1 - log_ratio


@torch.no_grad()
def explained_variance(value: Tensor, target: Tensor) -> Tensor:
    """``1 − Var[R − V] / Var[R]`` (1: perfect, 0: no better than the mean, < 0: worse)."""
    return 1 - (target - value).var(correction=0) / target.var(correction=0).clamp_min(1e-8)


def standardize(x: Tensor, eps: float = 1e-8) -> Tensor:
    """``(x − mean x) / max(std x, eps)`` over all entries, with the unbiased std (as Stable-Baselines3 and
    TorchRL standardize advantages); fewer than two entries are returned unchanged."""
    if x.numel() < 2:
        return x
    return (x - x.mean()) / x.std().clamp_min(eps)
