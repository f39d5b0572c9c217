"""The small base shared by the policy-gradient losses: keys, log-probabilities, entropy, critic loss.

Every ``loss_*`` term is a mean over the transitions of the batch; diagnostics are detached.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor, distributions as d
from torch.nn import functional as F
from torchrl.modules.distributions.utils import has_analytic_entropy
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators, default_value_kwargs
from torchrl.objectives.value import GAE, TD0Estimator, TD1Estimator, TDLambdaEstimator, ValueEstimatorBase

CRITIC_LOSSES = ("l2", "smooth_l1", "l1")


def critic_distance(value: Tensor, target: Tensor, loss_critic_type: str) -> Tensor:
    """Elementwise ``(V − R)²`` (l2), Huber (smooth_l1) or ``|V − R|`` (l1)."""
    if loss_critic_type == "l2":
        return (value - target).pow(2)
    if loss_critic_type == "smooth_l1":
        return F.smooth_l1_loss(value, target, reduction="none")
    return (value - target).abs()


def entropy_of(dist: d.Distribution, batch_shape: torch.Size, samples: int = 1) -> Tensor:
    """``H[π(·|s)]`` in closed form where the distribution has one, else ``−mean log π(a'|s)`` over
    ``samples`` reparameterized draws ``a' ~ π`` (e.g. TanhNormal). Returned with shape ``[*batch, 1]``."""
    if has_analytic_entropy(dist):
        h = dist.entropy()
    else:
        a = dist.rsample((samples,)) if dist.has_rsample else dist.sample((samples,))
        h = -dist.log_prob(a).mean(0)
    return h.reshape(*batch_shape, -1).sum(-1, keepdim=True)


class PolicyGradientLoss(LossModule):
    """Base of the four losses: an actor (a ``ProbabilisticActor``), an optional critic, TorchRL's keys.

    It provides ``log π_θ(a|s)`` of the stored action, the entropy, the critic term and the advantage
    lookup; the algorithm's module writes the policy objective.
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
            mask: optional bool entry of the batch's shape; where present, only the entries where it is
                True enter the loss (e.g. the finished episodes marked by ``FinishedEpisodes``).
                Defaults to ``"mask"``.
        """

        advantage: NestedKey = "advantage"
        value_target: NestedKey = "value_target"
        value: NestedKey = "state_value"
        action: NestedKey = "action"
        sample_log_prob: NestedKey = "action_log_prob"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"
        mask: NestedKey = "mask"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = None

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        critic_network: TensorDictModuleBase | None = None,
        *,
        entropy_coeff: float = 0.0,
        critic_coeff: float = 1.0,
        loss_critic_type: str = "l2",
    ):
        super().__init__()
        if not hasattr(actor_network, "get_dist"):
            raise TypeError(
                f"actor_network must be a probabilistic actor with .get_dist() (e.g. torchrl.modules."
                f"ProbabilisticActor), got {type(actor_network).__name__}"
            )
        if loss_critic_type not in CRITIC_LOSSES:
            raise ValueError(f"loss_critic_type must be one of {CRITIC_LOSSES}, got {loss_critic_type!r}")
        for name, value in (("entropy_coeff", entropy_coeff), ("critic_coeff", critic_coeff)):
            if not value >= 0:
                raise ValueError(f"{name} must be >= 0, got {value}")
        self.actor_network = actor_network
        self.critic_network = critic_network
        self.entropy_coeff = float(entropy_coeff)
        self.critic_coeff = float(critic_coeff)
        self.loss_critic_type = loss_critic_type

    @property
    def functional(self) -> bool:
        return False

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
        :class:`~torchrl.objectives.value.ValueEstimatorBase` (ours or TorchRL's, e.g. ``GAE``) or a
        subclass with its hyperparameters (``value_network`` defaults to this loss's critic)."""
        if value_type is None:
            raise ValueError(
                f"{type(self).__name__} has no default value estimator: pass one, e.g. "
                "loss.make_value_estimator(RewardToGoEstimator(gamma=0.99))"
            )
        if isinstance(value_type, ValueEstimators):  # TorchRL's enum: GAE, TD0, TD1, TDLambda
            kind = value_type
            classes = {ValueEstimators.GAE: GAE, ValueEstimators.TD0: TD0Estimator,
                       ValueEstimators.TD1: TD1Estimator, ValueEstimators.TDLambda: TDLambdaEstimator}
            if kind not in classes:
                raise ValueError(f"value estimator {kind} is not supported by {type(self).__name__}")
            hyperparams = {**default_value_kwargs(kind), **hyperparams}
            if kind == ValueEstimators.GAE:
                hyperparams.setdefault("vectorized", True)  # TorchRL's GAE loops in Python otherwise
            value_type = classes[kind]
        if isinstance(value_type, type) and issubclass(value_type, ValueEstimatorBase):
            hyperparams.setdefault("value_network", self.critic_network)
            value_type = value_type(**hyperparams)
        elif not isinstance(value_type, ValueEstimatorBase):
            raise TypeError(
                f"value_type must be a ValueEstimatorBase instance or subclass, or a ValueEstimators "
                f"member, got {value_type!r}"
            )
        elif value_type.value_network is None and self.critic_network is not None:
            warnings.warn(
                f"{type(value_type).__name__} has no value_network but {type(self).__name__} has a critic: "
                "the advantage will not use the critic as baseline; pass value_network=critic",
                stacklevel=2,
            )
        self._value_estimator = value_type
        self.value_type = type(value_type)
        self._forward_value_estimator_keys()
        return self

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = [*self.actor_network.in_keys, self.tensor_keys.action, self.tensor_keys.advantage]
        if self.critic_network is not None:
            keys += [*self.critic_network.in_keys, self.tensor_keys.value_target]
        return list(dict.fromkeys(keys))

    def _advantage(self, tensordict: TensorDictBase) -> Tensor:
        """The stored advantage, or the one the value estimator writes into ``tensordict``."""
        advantage = tensordict.get(self.tensor_keys.advantage, None)
        if advantage is None:
            if self._value_estimator is None:
                raise KeyError(
                    f"{type(self).__name__}: the input has no {self.tensor_keys.advantage!r} entry and no "
                    "value estimator is set. Run an estimator on the batch first, or call "
                    "loss.make_value_estimator(RewardToGoEstimator(gamma=...)) (any "
                    "ValueEstimatorBase works)."
                )
            self._value_estimator(tensordict)
            advantage = tensordict.get(self.tensor_keys.advantage)
        if advantage.shape != (*tensordict.batch_size, 1):
            raise ValueError(
                f"{self.tensor_keys.advantage!r} must have shape {[*tensordict.batch_size, 1]}, "
                f"got {list(advantage.shape)}"
            )
        return advantage.detach()

    def _dist(self, tensordict: TensorDictBase) -> d.Distribution:
        return self.actor_network.get_dist(tensordict.select(*self.actor_network.in_keys, strict=False))

    def _log_prob(self, tensordict: TensorDictBase, dist: d.Distribution) -> Tensor:
        """``log π_θ(a|s)`` of the stored action, ``[*B, 1]`` (summed over action dims if the
        distribution is not already independent over them)."""
        action = tensordict.get(self.tensor_keys.action, None)
        if action is None:
            raise KeyError(f"{type(self).__name__}: the input has no {self.tensor_keys.action!r} entry")
        if action.requires_grad:
            raise RuntimeError(f"the stored {self.tensor_keys.action!r} requires grad; detach it")
        log_prob = dist.log_prob(action)
        return log_prob.reshape(*tensordict.batch_size, -1).sum(-1, keepdim=True)

    def critic_loss(self, tensordict: TensorDictBase) -> Tensor:
        """``critic_coeff · mean ℓ(V_φ(sₜ), Rₜ)`` alone (for update rules that train the critic apart)."""
        out = TensorDict({}, batch_size=[])
        self._critic_terms(tensordict, out, diagnostics=False)
        return out["loss_critic"]

    def _critic_terms(self, tensordict: TensorDictBase, out: TensorDictBase, *, diagnostics: bool = True) -> None:
        """``loss_critic = critic_coeff · mean ℓ(V_φ(sₜ), Rₜ)``; ``R`` is detached, so its gradient reaches
        only the critic. Adds the explained variance ``1 − Var[R − V]/Var[R]`` as a diagnostic."""
        if self.critic_network is None:
            return
        target = tensordict.get(self.tensor_keys.value_target, None)
        if target is None:
            raise KeyError(
                f"{type(self).__name__}: a critic is set but the input has no "
                f"{self.tensor_keys.value_target!r} entry (the value estimator writes it)"
            )
        target = target.detach()
        value = self.critic_network(
            tensordict.select(*self.critic_network.in_keys, strict=False)
        ).get(self.tensor_keys.value)
        if value.shape != target.shape:
            raise ValueError(
                f"the critic's {self.tensor_keys.value!r} has shape {list(value.shape)} but "
                f"{self.tensor_keys.value_target!r} has shape {list(target.shape)}"
            )
        out.set("loss_critic", self.critic_coeff * critic_distance(value, target, self.loss_critic_type).mean())
        if not diagnostics:
            return
        with torch.no_grad():
            var = target.var(correction=0)
            out.set("explained_variance", 1 - (target - value).var(correction=0) / var.clamp_min(1e-8))

    def _entropy_terms(self, dist: d.Distribution, tensordict: TensorDictBase, out: TensorDictBase, *,
                       diagnostics: bool = True) -> None:
        """``loss_entropy = −entropy_coeff · mean H[π_θ(·|sₜ)]`` when ``entropy_coeff > 0``; the entropy
        itself is reported (detached) when it has a closed form or is needed anyway."""
        if self.entropy_coeff == 0 and (not diagnostics or not has_analytic_entropy(dist)):
            return  # a sampled estimate only for a diagnostic: not worth a draw per update
        entropy = entropy_of(dist, tensordict.batch_size)
        out.set("entropy", entropy.detach().mean())
        if self.entropy_coeff > 0:
            out.set("loss_entropy", -self.entropy_coeff * entropy.mean())

    def _batch_and_advantage(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, Tensor]:
        """The batch (a shallow copy when the estimator must write into it: the input is never modified)
        and its constant advantage, both restricted to the ``mask`` entries when the batch has one
        (estimated on the whole batch first)."""
        if tensordict.get(self.tensor_keys.advantage, None) is None:
            tensordict = tensordict.copy()  # the estimator writes into it
        advantage = self._advantage(tensordict)
        mask = tensordict.get(self.tensor_keys.mask, None)
        if mask is not None:
            mask = mask.reshape(tensordict.shape)
            tensordict, advantage = tensordict[mask], advantage[mask]
        return tensordict, advantage

    def _score_function_terms(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The vanilla policy-gradient terms: ``loss_objective = −mean(log π_θ(a|s)·Â)`` with ``Â``
        constant, plus the critic and entropy terms. The input is not modified."""
        tensordict, advantage = self._batch_and_advantage(tensordict)
        dist = self._dist(tensordict)
        log_prob = self._log_prob(tensordict, dist)
        out = TensorDict({"loss_objective": -(log_prob * advantage).mean()}, batch_size=[])
        self._critic_terms(tensordict, out)
        self._entropy_terms(dist, tensordict, out)
        return out
