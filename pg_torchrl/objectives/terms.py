"""The terms every policy-gradient loss shares, as functions of the loss (its keys, networks and
coefficients) and the batch: the advantage lookup, log π_θ(a|s) and log π_old(a|s) with their shape checks,
the KL to π_old, the critic and entropy terms. The formulas are the kernels of
:mod:`pg_torchrl.objectives.functional`; :class:`~pg_torchrl.objectives.common.PolicyGradientLoss` holds
the state they read.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, distributions as d
from torchrl.modules.distributions.utils import has_analytic_entropy

from pg_torchrl.objectives.functional import critic_loss, explained_variance, k3_kl, standardize
from pg_torchrl.value._base import module_output

__all__ = ["entropy_of", "batch_and_advantage", "policy_dist", "log_prob", "old_log_prob", "kl", "critic_value",
           "critic_terms", "entropy_terms"]


def entropy_of(dist: d.Distribution, batch_shape: torch.Size, samples: int = 1) -> Tensor:
    """``H[π(·|s)]`` in closed form where the distribution has one, else ``−mean log π(a'|s)`` over
    ``samples`` reparameterized draws ``a' ~ π`` (e.g. TanhNormal). Returned with shape ``[*batch, 1]``."""
    if has_analytic_entropy(dist):
        h = dist.entropy()
    else:
        a = dist.rsample((samples,)) if dist.has_rsample else dist.sample((samples,))
        h = -dist.log_prob(a).mean(0)
    return h.reshape(*batch_shape, -1).sum(-1, keepdim=True)


def name(loss, key: NestedKey) -> str:
    """How an error names one of ``loss``'s keys."""
    return f"{type(loss).__name__}: {key!r}"


def get(loss, td: TensorDictBase, key: NestedKey, what: str) -> Tensor:
    """``td[key]``, or a ``KeyError`` naming the key and ``what`` it is."""
    value = td.get(key, None)
    if value is None:
        raise KeyError(f"{name(loss, key)} ({what}) is missing from the input")
    return value


def policy_dist(loss, tensordict: TensorDictBase) -> d.Distribution:
    """π_θ(·|sₜ) of the batch, from the actor's input keys."""
    return loss.actor_network.get_dist(tensordict.select(*loss.actor_network.in_keys, strict=False))


def batch_and_advantage(loss, tensordict: TensorDictBase) -> tuple[TensorDictBase, Tensor]:
    """The batch (a shallow copy when the estimator must write into it: the input is never modified)
    and its constant advantage ``[*B, 1]``, standardized over the batch if ``normalize_advantage``."""
    if tensordict.batch_dims < 1 or tensordict.batch_size.numel() == 0:
        raise ValueError(
            f"{type(loss).__name__}: the input must be a non-empty batch of transitions, got "
            f"batch_size={list(tensordict.batch_size)}"
        )
    advantage = tensordict.get(loss.tensor_keys.advantage, None)
    if advantage is None:  # TorchRL's convention: a batch's own advantage is used as it is
        tensordict = tensordict.copy()  # the estimator writes into it
        estimator = loss.value_estimator  # the default one is built on first use
        try:
            estimator(tensordict)
        except KeyError as err:
            raise KeyError(
                f"{name(loss, loss.tensor_keys.advantage)} is missing and the value estimator "
                f"({type(estimator).__name__}) cannot write it: {err.args[0] if err.args else err}. Put the "
                "advantage in the batch, or set another estimator with loss.make_value_estimator(...)"
            ) from None
        advantage = tensordict.get(loss.tensor_keys.advantage)
    needed = [*tensordict.batch_size, 1]
    if list(advantage.shape) != needed:
        raise ValueError(f"{name(loss, loss.tensor_keys.advantage)} has shape {list(advantage.shape)}, "
                         f"needs {needed}")
    advantage = advantage.detach()
    return tensordict, standardize(advantage) if loss.normalize_advantage else advantage


def log_prob(loss, tensordict: TensorDictBase, dist: d.Distribution) -> Tensor:
    """``log π_θ(a|s)`` of the stored action, ``[*B, 1]`` (summed over action dims if the distribution
    is not already independent over them). The action must have the distribution's shape
    ``batch_shape + event_shape`` — ``[*B]`` for a Categorical, ``[*B, k]`` for k continuous dims."""
    key = loss.tensor_keys.action
    action = get(loss, tensordict, key, "the action taken")
    if action.requires_grad:
        raise RuntimeError(f"{name(loss, key)} requires grad; detach it")
    needed = dist.batch_shape + dist.event_shape
    if action.shape != needed:
        raise ValueError(
            f"{name(loss, key)} has shape {list(action.shape)}, but the actor's {type(dist).__name__} over "
            f"a batch of {list(tensordict.batch_size)} needs {list(needed)}"
        )
    return dist.log_prob(action).reshape(*tensordict.batch_size, -1).sum(-1, keepdim=True)


def old_log_prob(loss, tensordict: TensorDictBase, dist: d.Distribution) -> Tensor:
    """``log π_old(a|s)`` as the collector stored it (a constant), ``[*B, 1]``. Accepted shapes: that of
    ``dist.log_prob(action)``, ``[*B]`` or ``[*B, 1]``."""
    key = loss.tensor_keys.sample_log_prob
    old = get(loss, tensordict, key, "the behaviour policy's log-probabilities; the actor writes them "
                                     "with return_log_prob=True")
    if old.requires_grad:
        raise RuntimeError(f"{name(loss, key)} requires grad; detach it")
    batch = list(tensordict.batch_size)
    allowed = [list(dist.batch_shape), batch, [*batch, 1]]
    if list(old.shape) not in allowed:
        raise ValueError(f"{name(loss, key)} has shape {list(old.shape)}, needs one of "
                         f"{[list(s) for s in dict.fromkeys(map(tuple, allowed))]}")
    return old.reshape(*batch, -1).sum(-1, keepdim=True)


def kl(loss, tensordict: TensorDictBase, dist: d.Distribution) -> Tensor:
    """Per-state ``KL(π_old(·|sₜ) ‖ πθ(·|sₜ))``, ``[*B, 1]``, differentiable in θ: analytic, with π_old
    rebuilt from the distribution parameters the collector stored (e.g. ``"logits"``, ``"loc"`` /
    ``"scale"``); where they are missing or no closed form exists, the k3 estimate of the stored sample
    ``(rₜ − 1) − log rₜ`` (unbiased for aₜ ~ π_old, ≥ 0)."""
    keys = loss.actor_network.dist_params_keys
    if all(tensordict.get(k, None) is not None for k in keys):
        with torch.no_grad():
            old = loss.actor_network.build_dist_from_params(tensordict.select(*keys).detach())
        try:
            exact = d.kl_divergence(old, dist)
        except NotImplementedError:
            pass
        else:
            return exact.reshape(*tensordict.batch_size, -1).sum(-1, keepdim=True)
    return k3_kl(log_prob(loss, tensordict, dist) - old_log_prob(loss, tensordict, dist))


def critic_value(loss, tensordict: TensorDictBase) -> tuple[Tensor, Tensor]:
    """``(V_φ(sₜ), Rₜ)``, both ``[*B, 1]``; ``R`` detached."""
    key = loss.tensor_keys.value_target
    target = get(loss, tensordict, key, "the critic's target; the value estimator writes it").detach()
    needed = [*tensordict.batch_size, 1]
    if list(target.shape) != needed:
        raise ValueError(f"{name(loss, key)} has shape {list(target.shape)}, needs {needed}")
    value = module_output(loss.critic_network, tensordict, loss.tensor_keys.value)
    if list(value.shape) != needed:
        raise ValueError(f"the critic's {loss.tensor_keys.value!r} has shape {list(value.shape)}, needs {needed}")
    return value, target


def critic_terms(loss, tensordict: TensorDictBase, *, clip: float | None = None,
                  diagnostics: bool = True) -> dict[str, Tensor]:
    """``loss_critic = critic_coeff · mean ℓ(V_φ(sₜ), Rₜ)`` (with ``clip``, the clipped form against the
    ``"state_value"`` the estimator stored); ``R`` is detached, so its gradient reaches only the critic.
    Adds ``explained_variance`` when ``diagnostics``. Empty without a critic."""
    if loss.critic_network is None:
        return {}
    value, target = critic_value(loss, tensordict)
    old = None
    if clip is not None:
        old = get(loss, tensordict, loss.tensor_keys.value,
                        "V_old for the clipped value loss: the estimator stores it when it runs with a "
                        "value_network (ours and TorchRL's GAE do)")
        if old.shape != value.shape:
            raise ValueError(f"{name(loss, loss.tensor_keys.value)} has shape {list(old.shape)}, "
                             f"needs {list(value.shape)}")
    out = {"loss_critic": loss.critic_coeff * critic_loss(value, target, loss.loss_critic_type,
                                                          old_value=old, clip=clip)}
    if diagnostics:
        out["explained_variance"] = explained_variance(value.detach(), target)
        if clip is not None:
            out["value_clip_fraction"] = ((value.detach() - old).abs() > clip).float().mean()
    return out


def entropy_terms(loss, dist: d.Distribution, tensordict: TensorDictBase, *,
                   diagnostics: bool = True) -> dict[str, Tensor]:
    """``loss_entropy = −entropy_coeff · mean H[π_θ(·|sₜ)]`` when ``entropy_coeff > 0``; the entropy
    itself is reported (detached) when it has a closed form or is needed anyway."""
    if loss.entropy_coeff == 0 and (not diagnostics or not has_analytic_entropy(dist)):
        return {}  # a sampled estimate only for a diagnostic: not worth a draw per update
    entropy = entropy_of(dist, tensordict.batch_size)
    out = {"entropy": entropy.detach().mean()}
    if loss.entropy_coeff > 0:
        out["loss_entropy"] = -loss.entropy_coeff * entropy.mean()
    return out
