"""The small base shared by the policy-gradient losses: keys, shape checks, log-probabilities, the critic
and entropy terms. The formulas are the kernels of :mod:`pg_torchrl.objectives.functional`.

Every ``loss_*`` term is a mean over the transitions of the batch; diagnostics are detached. Losses do not
filter: a caller that trains on part of a batch (e.g. the finished episodes) indexes it first.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModuleBase
from tensordict.utils import NestedKey
import torch
from torch import Tensor
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators, default_value_kwargs
from torchrl.objectives.value import GAE, TD0Estimator, TD1Estimator, TDLambdaEstimator, ValueEstimatorBase

from pg_torchrl._checks import check_bool, check_choice, check_number
from pg_torchrl.objectives import terms
from pg_torchrl.objectives.functional import CRITIC_LOSSES
from pg_torchrl.objectives.terms import entropy_of  # noqa: F401  (re-exported)
from pg_torchrl.value import RewardToGoEstimator
from pg_torchrl.value.functional import check_gamma


def set_scalar_buffer(module: torch.nn.Module, name: str, value: float) -> None:
    """Hold ``value`` in ``module``'s 0-d non-persistent buffer ``name`` (created on first use), updated in
    place: a hyperparameter changed between batches (PPO's ε, the KL penalty's β) is then an input of a
    ``torch.compile``'d graph, not a constant baked into it."""
    buf = getattr(module, name, None)
    if buf is None:
        module.register_buffer(name, torch.tensor(float(value)), persistent=False)
    else:
        with torch.no_grad():
            buf.fill_(float(value))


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

    def critic_loss(self, tensordict: TensorDictBase) -> Tensor:
        """``critic_coeff · mean ℓ(V_φ(sₜ), Rₜ)`` alone (for update rules that train the critic apart)."""
        return terms.critic_terms(self, tensordict, diagnostics=False)["loss_critic"]

    @staticmethod
    def _output(**terms: Tensor) -> TensorDictBase:
        return TensorDict(terms, batch_size=[])
