"""The small base shared by the policy-gradient losses: keys, shape checks, log-probabilities, the critic
and entropy terms. The formulas are the kernels of :mod:`pg_torchrl.objectives.functional`.

Every ``loss_*`` term is a mean over the transitions of the batch; diagnostics are detached. Losses do not
filter: a caller that trains on part of a batch (e.g. the finished episodes) indexes it first.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor, distributions as d
from torchrl.modules.distributions.utils import has_analytic_entropy
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators, default_value_kwargs
from torchrl.objectives.value import GAE, TD0Estimator, TD1Estimator, TDLambdaEstimator, ValueEstimatorBase

from pg_torchrl._checks import check_bool, check_choice, check_number
from pg_torchrl.objectives.functional import CRITIC_LOSSES, critic_loss, explained_variance, k3_kl, standardize
from pg_torchrl.value import RewardToGoEstimator
from pg_torchrl.value.functional import check_gamma


def entropy_of(dist: d.Distribution, batch_shape: torch.Size, samples: int = 1) -> Tensor:
    """``H[π(·|s)]`` in closed form where the distribution has one, else ``−mean log π(a'|s)`` over
    ``samples`` reparameterized draws ``a' ~ π`` (e.g. TanhNormal). Returned with shape ``[*batch, 1]``."""
    if has_analytic_entropy(dist):
        h = dist.entropy()
    else:
        a = dist.rsample((samples,)) if dist.has_rsample else dist.sample((samples,))
        h = -dist.log_prob(a).mean(0)
    return h.reshape(*batch_shape, -1).sum(-1, keepdim=True)


def _check_hyperparams(hyperparams: dict) -> None:
    """γ and λ of an estimator built here, before its constructor sees them (TorchRL's do not check)."""
    if "gamma" in hyperparams:
        check_gamma(hyperparams["gamma"])
    if "lmbda" in hyperparams:
        check_number("lmbda", hyperparams["lmbda"], low=0, high=1)


def build_value_estimator(value_type, hyperparams: dict, *, critic: TensorDictModuleBase | None,
                          owner: str) -> ValueEstimatorBase:
    """What :meth:`PolicyGradientLoss.make_value_estimator` accepts, as an estimator instance.

    ``value_type=None`` is the default: TorchRL's ``GAE`` with its default γ = 0.99, λ = 0.95 when there is a
    critic (as ``ClipPPOLoss``, ``A2CLoss`` and ``ReinforceLoss`` of TorchRL), otherwise our
    :class:`~pg_torchrl.value.RewardToGoEstimator` with TorchRL's default γ (its TD(1) return is the
    reward-to-go: GAE needs a V to bootstrap from, and without a critic there is none)."""
    if value_type is None:
        if critic is None:
            hyperparams = {"gamma": default_value_kwargs(ValueEstimators.TD1)["gamma"], **hyperparams}
            _check_hyperparams(hyperparams)
            return RewardToGoEstimator(**hyperparams)
        value_type = ValueEstimators.GAE
    if isinstance(value_type, ValueEstimators):  # TorchRL's enum: GAE, TD0, TD1, TDLambda
        kind = value_type
        classes = {ValueEstimators.GAE: GAE, ValueEstimators.TD0: TD0Estimator,
                   ValueEstimators.TD1: TD1Estimator, ValueEstimators.TDLambda: TDLambdaEstimator}
        if kind not in classes:
            raise ValueError(f"value estimator {kind} is not supported by {owner}")
        # estimators run without grad here (the losses detach Â and the target anyway)
        hyperparams = {**default_value_kwargs(kind), "differentiable": False, **hyperparams}
        if kind == ValueEstimators.GAE:
            hyperparams.setdefault("vectorized", True)  # TorchRL's GAE loops in Python otherwise
        value_type = classes[kind]
    if isinstance(value_type, type) and issubclass(value_type, ValueEstimatorBase):
        _check_hyperparams(hyperparams)
        return value_type(**{"value_network": critic, **hyperparams})
    if not isinstance(value_type, ValueEstimatorBase):
        raise TypeError(f"value_type must be a ValueEstimatorBase instance or subclass, or a ValueEstimators "
                        f"member, got {value_type!r}")
    if value_type.value_network is None and critic is not None:
        warnings.warn(f"{type(value_type).__name__} has no value_network but {owner} has a critic: the advantage "
                      "will not use the critic as baseline; pass value_network=critic", stacklevel=3)
    return value_type


class PolicyGradientLoss(LossModule):
    """Base of the losses: an actor (a ``ProbabilisticActor``), an optional critic, TorchRL's keys.

    It provides ``log π_θ(a|s)`` of the stored action, ``log π_old(a|s)``, the per-state KL to π_old, the
    entropy and critic terms and the advantage lookup, each checking the shapes it reads; the algorithm's
    module writes the policy objective in :meth:`terms`.

    The estimator follows TorchRL's convention (``ClipPPOLoss``): an input that holds ``"advantage"`` (and
    ``"value_target"`` where there is a critic) is used as it is; otherwise ``value_estimator`` writes them
    on a shallow copy — the one set with :meth:`make_value_estimator`, or the default built on first use
    (GAE with TorchRL's γ = 0.99, λ = 0.95 given a critic; reward-to-go with γ = 0.99 without one).
    Constructor arguments are range-checked: a bad one raises a ``ValueError`` naming it and its value.
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable tensordict keys (set them with ``.set_keys(...)``).

        Attributes:
            advantage: the advantage ``Â``. Defaults to ``"advantage"``.
            value_target: the critic's regression target. Defaults to ``"value_target"``.
            value: the critic's output. Defaults to ``"state_value"``.
            action: the action taken. Defaults to ``"action"``.
            sample_log_prob: the behaviour policy's ``log π_old(a|s)``. Defaults to ``"action_log_prob"``.
            reward, done, terminated: forwarded to the value estimator; read under ``"next"``.
        """

        advantage: NestedKey = "advantage"
        value_target: NestedKey = "value_target"
        value: NestedKey = "state_value"
        action: NestedKey = "action"
        sample_log_prob: NestedKey = "action_log_prob"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    # TorchRL's convention: built on first use of ``value_estimator`` (see make_value_estimator for the
    # critic-free default)
    default_value_estimator = ValueEstimators.GAE

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        critic_network: TensorDictModuleBase | None = None,
        *,
        entropy_coeff: float = 0.0,
        critic_coeff: float = 1.0,
        loss_critic_type: str = "l2",
        normalize_advantage: bool = False,
        diagnostics: bool = True,
    ):
        super().__init__()
        if not hasattr(actor_network, "get_dist"):
            raise TypeError(
                f"actor_network must be a probabilistic actor with .get_dist() (e.g. torchrl.modules."
                f"ProbabilisticActor), got {type(actor_network).__name__}"
            )
        check_choice("loss_critic_type", loss_critic_type, CRITIC_LOSSES)
        check_number("entropy_coeff", entropy_coeff, low=0)
        check_number("critic_coeff", critic_coeff, low=0)
        check_bool("normalize_advantage", normalize_advantage)
        check_bool("diagnostics", diagnostics)
        self.actor_network = actor_network
        self.critic_network = critic_network
        self.entropy_coeff = float(entropy_coeff)
        self.critic_coeff = float(critic_coeff)
        self.loss_critic_type = loss_critic_type
        self.normalize_advantage = bool(normalize_advantage)
        self.diagnostics = bool(diagnostics)

    @property
    def functional(self) -> bool:
        return False

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The ``loss_*`` terms and, if ``self.diagnostics``, the detached diagnostics (see :meth:`terms`)."""
        return self.terms(tensordict, diagnostics=self.diagnostics)

    def terms(self, tensordict: TensorDictBase, *, diagnostics: bool = True) -> TensorDictBase:
        """The loss terms of ``tensordict``; the diagnostics only when ``diagnostics`` (an update loop
        skips them on the minibatches it does not log). The input is not modified."""
        raise NotImplementedError

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            self._value_estimator.set_keys(
                advantage=self.tensor_keys.advantage,
                value_target=self.tensor_keys.value_target,
                value=self.tensor_keys.value,
                reward=self.tensor_keys.reward,
                done=self.tensor_keys.done,
                terminated=self.tensor_keys.terminated,
            )

    def make_value_estimator(self, value_type=None, **hyperparams):
        """Set the estimator that writes the advantage when the input has none: an instance of
        :class:`~torchrl.objectives.value.ValueEstimatorBase` (ours or TorchRL's, e.g. ``GAE``), a subclass
        with its hyperparameters, or a TorchRL ``ValueEstimators`` member (``value_network`` defaults to
        this loss's critic). Returns the loss.

        ``value_type=None`` (what ``loss.value_estimator`` builds on first use when none was set, as in
        TorchRL): ``GAE`` with TorchRL's default γ = 0.99, λ = 0.95 when the loss has a critic; without one,
        :class:`~pg_torchrl.value.RewardToGoEstimator` with γ = 0.99 (GAE needs a V to bootstrap from).
        ``gamma`` / ``lmbda`` given here are range-checked."""
        self._value_estimator = build_value_estimator(value_type, hyperparams, critic=self.critic_network,
                                                      owner=type(self).__name__)
        self.value_type = type(self._value_estimator)
        self._forward_value_estimator_keys()
        return self

    def _default_value_estimator(self) -> None:
        # LossModule passes default_value_estimator (GAE) itself; the critic-free default is decided above
        self.make_value_estimator(None, device=self._default_device)

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = [*self.actor_network.in_keys, self.tensor_keys.action, self.tensor_keys.advantage]
        if self.critic_network is not None:
            keys += [*self.critic_network.in_keys, self.tensor_keys.value_target]
        return list(dict.fromkeys(keys))

    def _name(self, key: NestedKey) -> str:
        return f"{type(self).__name__}: {key!r}"

    def _get(self, td: TensorDictBase, key: NestedKey, what: str) -> Tensor:
        value = td.get(key, None)
        if value is None:
            raise KeyError(f"{self._name(key)} ({what}) is missing from the input")
        return value

    def _batch_and_advantage(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, Tensor]:
        """The batch (a shallow copy when the estimator must write into it: the input is never modified)
        and its constant advantage ``[*B, 1]``, standardized over the batch if ``normalize_advantage``."""
        if tensordict.batch_dims < 1 or tensordict.batch_size.numel() == 0:
            raise ValueError(
                f"{type(self).__name__}: the input must be a non-empty batch of transitions, got "
                f"batch_size={list(tensordict.batch_size)}"
            )
        advantage = tensordict.get(self.tensor_keys.advantage, None)
        if advantage is None:  # TorchRL's convention: a batch's own advantage is used as it is
            tensordict = tensordict.copy()  # the estimator writes into it
            estimator = self.value_estimator  # the default one is built on first use
            try:
                estimator(tensordict)
            except KeyError as err:
                raise KeyError(
                    f"{self._name(self.tensor_keys.advantage)} is missing and the value estimator "
                    f"({type(estimator).__name__}) cannot write it: {err.args[0] if err.args else err}. Put the "
                    "advantage in the batch, or set another estimator with loss.make_value_estimator(...)"
                ) from None
            advantage = tensordict.get(self.tensor_keys.advantage)
        needed = [*tensordict.batch_size, 1]
        if list(advantage.shape) != needed:
            raise ValueError(f"{self._name(self.tensor_keys.advantage)} has shape {list(advantage.shape)}, "
                             f"needs {needed}")
        advantage = advantage.detach()
        return tensordict, standardize(advantage) if self.normalize_advantage else advantage

    def _dist(self, tensordict: TensorDictBase) -> d.Distribution:
        return self.actor_network.get_dist(tensordict.select(*self.actor_network.in_keys, strict=False))

    def _log_prob(self, tensordict: TensorDictBase, dist: d.Distribution) -> Tensor:
        """``log π_θ(a|s)`` of the stored action, ``[*B, 1]`` (summed over action dims if the distribution
        is not already independent over them). The action must have the distribution's shape
        ``batch_shape + event_shape`` — ``[*B]`` for a Categorical, ``[*B, k]`` for k continuous dims."""
        key = self.tensor_keys.action
        action = self._get(tensordict, key, "the action taken")
        if action.requires_grad:
            raise RuntimeError(f"{self._name(key)} requires grad; detach it")
        needed = dist.batch_shape + dist.event_shape
        if action.shape != needed:
            raise ValueError(
                f"{self._name(key)} has shape {list(action.shape)}, but the actor's {type(dist).__name__} over "
                f"a batch of {list(tensordict.batch_size)} needs {list(needed)}"
            )
        return dist.log_prob(action).reshape(*tensordict.batch_size, -1).sum(-1, keepdim=True)

    def _old_log_prob(self, tensordict: TensorDictBase, dist: d.Distribution) -> Tensor:
        """``log π_old(a|s)`` as the collector stored it (a constant), ``[*B, 1]``. Accepted shapes: that of
        ``dist.log_prob(action)``, ``[*B]`` or ``[*B, 1]``."""
        key = self.tensor_keys.sample_log_prob
        old = self._get(tensordict, key, "the behaviour policy's log-probabilities; the actor writes them "
                                         "with return_log_prob=True")
        if old.requires_grad:
            raise RuntimeError(f"{self._name(key)} requires grad; detach it")
        batch = list(tensordict.batch_size)
        allowed = [list(dist.batch_shape), batch, [*batch, 1]]
        if list(old.shape) not in allowed:
            raise ValueError(f"{self._name(key)} has shape {list(old.shape)}, needs one of "
                             f"{[list(s) for s in dict.fromkeys(map(tuple, allowed))]}")
        return old.reshape(*batch, -1).sum(-1, keepdim=True)

    def _kl(self, tensordict: TensorDictBase, dist: d.Distribution) -> Tensor:
        """Per-state ``KL(π_old(·|sₜ) ‖ πθ(·|sₜ))``, ``[*B, 1]``, differentiable in θ: analytic, with π_old
        rebuilt from the distribution parameters the collector stored (e.g. ``"logits"``, ``"loc"`` /
        ``"scale"``); where they are missing or no closed form exists, the k3 estimate of the stored sample
        ``(rₜ − 1) − log rₜ`` (unbiased for aₜ ~ π_old, ≥ 0)."""
        keys = self.actor_network.dist_params_keys
        if all(tensordict.get(k, None) is not None for k in keys):
            with torch.no_grad():
                old = self.actor_network.build_dist_from_params(tensordict.select(*keys).detach())
            try:
                kl = d.kl_divergence(old, dist)
            except NotImplementedError:
                pass
            else:
                return kl.reshape(*tensordict.batch_size, -1).sum(-1, keepdim=True)
        return k3_kl(self._log_prob(tensordict, dist) - self._old_log_prob(tensordict, dist))

    def critic_loss(self, tensordict: TensorDictBase) -> Tensor:
        """``critic_coeff · mean ℓ(V_φ(sₜ), Rₜ)`` alone (for update rules that train the critic apart)."""
        return self._critic_terms(tensordict, diagnostics=False)["loss_critic"]

    def _critic_value(self, tensordict: TensorDictBase) -> tuple[Tensor, Tensor]:
        """``(V_φ(sₜ), Rₜ)``, both ``[*B, 1]``; ``R`` detached."""
        key = self.tensor_keys.value_target
        target = self._get(tensordict, key, "the critic's target; the value estimator writes it").detach()
        needed = [*tensordict.batch_size, 1]
        if list(target.shape) != needed:
            raise ValueError(f"{self._name(key)} has shape {list(target.shape)}, needs {needed}")
        value = self.critic_network(
            tensordict.select(*self.critic_network.in_keys, strict=False)
        ).get(self.tensor_keys.value)
        if list(value.shape) != needed:
            raise ValueError(f"the critic's {self.tensor_keys.value!r} has shape {list(value.shape)}, needs {needed}")
        return value, target

    def _critic_terms(self, tensordict: TensorDictBase, *, clip: float | None = None,
                      diagnostics: bool = True) -> dict[str, Tensor]:
        """``loss_critic = critic_coeff · mean ℓ(V_φ(sₜ), Rₜ)`` (with ``clip``, the clipped form against the
        ``"state_value"`` the estimator stored); ``R`` is detached, so its gradient reaches only the critic.
        Adds ``explained_variance`` when ``diagnostics``. Empty without a critic."""
        if self.critic_network is None:
            return {}
        value, target = self._critic_value(tensordict)
        old = None
        if clip is not None:
            old = self._get(tensordict, self.tensor_keys.value,
                            "V_old for the clipped value loss: the estimator stores it when it runs with a "
                            "value_network (ours and TorchRL's GAE do)")
            if old.shape != value.shape:
                raise ValueError(f"{self._name(self.tensor_keys.value)} has shape {list(old.shape)}, "
                                 f"needs {list(value.shape)}")
        out = {"loss_critic": self.critic_coeff * critic_loss(value, target, self.loss_critic_type,
                                                              old_value=old, clip=clip)}
        if diagnostics:
            out["explained_variance"] = explained_variance(value.detach(), target)
            if clip is not None:
                out["value_clip_fraction"] = ((value.detach() - old).abs() > clip).float().mean()
        return out

    def _entropy_terms(self, dist: d.Distribution, tensordict: TensorDictBase, *,
                       diagnostics: bool = True) -> dict[str, Tensor]:
        """``loss_entropy = −entropy_coeff · mean H[π_θ(·|sₜ)]`` when ``entropy_coeff > 0``; the entropy
        itself is reported (detached) when it has a closed form or is needed anyway."""
        if self.entropy_coeff == 0 and (not diagnostics or not has_analytic_entropy(dist)):
            return {}  # a sampled estimate only for a diagnostic: not worth a draw per update
        entropy = entropy_of(dist, tensordict.batch_size)
        out = {"entropy": entropy.detach().mean()}
        if self.entropy_coeff > 0:
            out["loss_entropy"] = -self.entropy_coeff * entropy.mean()
        return out

    @staticmethod
    def _output(**terms: Tensor) -> TensorDictBase:
        return TensorDict(terms, batch_size=[])
