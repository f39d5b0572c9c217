"""Closed-form sampling for the policies' collector path (:class:`~pg_torchrl.models.PolicyActor`): the sample
and log-probability of a Categorical on logits, an ``IndependentNormal`` and a ``TanhNormal`` on ±1, computed
op for op as torch and TorchRL compute them — the same values and the same draws from the torch RNG (tested:
``tests/test_envs.py``) — without building and validating a distribution object per step."""
from __future__ import annotations

import math

import torch
from torchrl.modules import IndependentNormal, TanhNormal

__all__ = ["closed_form_sampler", "normal_draw", "sample_independent_normal", "sample_tanh_normal",
           "sample_categorical"]

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))
_LOG_2 = math.log(2.0)


def normal_draw(loc: torch.Tensor, scale: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``u = μ + σ·ε`` (``Normal.rsample``'s draw from the torch RNG) and ``log N(u; μ, σ) = −(u − μ)²/(2σ²) −
    log σ − log √(2π)`` per dimension, op for op as ``Normal.log_prob`` (tensor methods: no operator wrappers)."""
    if loc.shape != scale.shape:  # Normal broadcasts μ and σ (the heads here give equal shapes: no call)
        loc, scale = torch.broadcast_tensors(loc, scale)
    u = loc + torch.empty(loc.shape, dtype=loc.dtype, device=loc.device).normal_() * scale
    return u, (u - loc).pow(2).neg_().div_(scale.pow(2).mul_(2)).sub_(scale.log()).sub_(_LOG_SQRT_2PI)


def sample_independent_normal(loc, scale):
    """IndependentNormal's sample and log-probability: ``u``, ``Σ_j log N(u_j; μ_j, σ_j)``."""
    u, log_prob = normal_draw(loc, scale)
    return u, log_prob.sum(-1)


def sample_tanh_normal(loc, scale):
    """TanhNormal's (bounds ±1, ``safe_tanh``) ``rsample_and_log_prob``: ``a = tanh(u)`` clamped to ±(1 − the
    dtype's resolution), ``log π(a) = Σ_j [log N(u_j) − 2(log 2 − u_j − softplus(−2u_j))]`` (tanh's log-Jacobian,
    torch's ``TanhTransform`` formula), from the same pre-tanh draw ``u``."""
    u, log_prob = normal_draw(loc, scale)
    lim = 1.0 - torch.finfo(u.dtype).resolution
    jacobian = torch.rsub(u, _LOG_2).sub_(torch.nn.functional.softplus(u.mul(-2.0))).mul_(2.0)
    return u.tanh().clamp(-lim, lim), log_prob.sum(-1) - jacobian.sum(-1)


def sample_categorical(logits):
    """``Categorical(logits=ℓ)``'s ``sample()`` and ``log_prob``, op for op as torch: ``ℓ − logsumexp(ℓ)``, one
    multinomial draw per row from its softmax, the drawn index's normalized log-probability."""
    logits = logits - logits.logsumexp(dim=-1, keepdim=True)
    probs = torch.softmax(logits, dim=-1)
    action = torch.multinomial(probs.reshape(-1, logits.shape[-1]), 1, True).T.reshape(logits.shape[:-1])
    return action, logits.gather(-1, action.unsqueeze(-1)).squeeze(-1)


def closed_form_sampler(prob):
    """The closed-form sampler of ``prob``'s distribution (Categorical on logits, IndependentNormal, TanhNormal on
    ±1), or None (the stock path): no distribution built and validated per step; the same draws and values as
    TorchRL's ``sample_and_log_prob`` (tested: tests/test_envs.py)."""
    cls, kwargs = prob.distribution_class, prob.distribution_kwargs
    if cls is torch.distributions.Categorical and list(prob.dist_keys) == ["logits"] and not kwargs:
        return sample_categorical
    if list(prob.dist_keys) != ["loc", "scale"]:
        return None
    if cls is IndependentNormal and set(kwargs) <= {"tanh_loc"} and not kwargs.get("tanh_loc"):
        return sample_independent_normal
    if (cls is TanhNormal and set(kwargs) <= {"low", "high", "tanh_loc", "safe_tanh"} and not kwargs.get("tanh_loc")
            and kwargs.get("safe_tanh", True) and _is_all(kwargs.get("low", -1.0), -1.0)
            and _is_all(kwargs.get("high", 1.0), 1.0)):
        return sample_tanh_normal
    return None


def _is_all(bound, value: float) -> bool:
    return bool((torch.as_tensor(bound) == value).all())
