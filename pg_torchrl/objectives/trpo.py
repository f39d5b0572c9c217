"""TRPO: the surrogate objective and the KL constraint (the seed's TRPO section). Losses evaluate; the
trust-region update itself is :func:`pg_torchrl.optim.trust_region_step`.

Key equations (numbered as referenced below):

    (1) rₜ(θ) = πθ(aₜ|sₜ) / π_old(aₜ|sₜ) = exp(log πθ(aₜ|sₜ) − log π_old(aₜ|sₜ))
    (2) L(θ) = (1/N) Σₜ rₜ(θ) Aₜ                                      the surrogate; ∇L(θ_old) = (1/N) Σ ∇log π Aₜ
    (3) D̄_KL(θ) = (1/N) Σₜ KL(π_old(·|sₜ) ‖ πθ(·|sₜ))               analytic for Categorical, Normal
    (4) D̄_KL(θ) ≈ (1/N) Σₜ [(rₜ(θ) − 1) − log rₜ(θ)]                  where no closed form exists: the
        aₜ ~ π_old were sampled by the behaviour policy, so this is unbiased and ≥ 0 (the "k3" estimator)
    (5) L_critic(φ) = c_V (1/N) Σₜ ℓ(V_φ(sₜ), Rₜ)
    (6) L_entropy(θ) = −c_H (1/N) Σₜ H[πθ(·|sₜ)]                       optional; part of the actor's objective

π_old is rebuilt from what the collector stored, no copy of an old network: its distribution parameters
(the actor's ``"logits"``, or ``"loc"`` / ``"scale"``) for (3), its log-probabilities
(``"action_log_prob"``) for (1) and (4).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModuleBase
from torch import Tensor

from pg_torchrl.objectives import terms
from pg_torchrl.objectives.common import PolicyGradientLoss
from pg_torchrl.objectives.functional import importance_weighted_surrogate_loss


class TRPOLoss(PolicyGradientLoss):
    """TRPO's surrogate (eq. 2), mean KL (eq. 3/4), critic term (eq. 5) and optional entropy term (eq. 6).

    Args:
        actor_network: a ``ProbabilisticActor``; the collector must have stored its distribution
            parameters (it does: they are outputs of the actor's forward) and ``"action_log_prob"``.
        critic_network: ``V_φ`` (required: TRPO's advantages come from a critic). The batch's own
            ``"advantage"`` / ``"value_target"`` are used when it holds them; otherwise the loss's value
            estimator writes them (by default TorchRL's ``GAE``, γ = 0.99, λ = 0.95).

    Keyword Args:
        entropy_coeff: c_H of eq. (6) (default 0: TRPO as published); with c_H > 0 the trust-region step
            maximizes L(θ) + c_H·H (``surrogate_loss`` includes it).
        critic_coeff, loss_critic_type, normalize_advantage, diagnostics: as in the other losses (the critic
            is trained by its own optimizer).

    ``terms`` returns ``loss_objective = −L(θ)``, ``loss_critic`` (with gradient), ``loss_entropy`` (if
    c_H > 0) and detached diagnostics ``kl`` (eq. 3/4), ``ratio_mean`` and ``entropy``. The trust-region
    step needs ``−L`` and ``D̄_KL`` with their graphs: :meth:`surrogate_loss` and :meth:`mean_kl`.
    """

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        critic_network: TensorDictModuleBase,
        *,
        entropy_coeff: float = 0.0,
        critic_coeff: float = 1.0,
        loss_critic_type: str = "l2",
        normalize_advantage: bool = False,
        diagnostics: bool = True,
    ):
        if critic_network is None:
            raise ValueError("TRPOLoss needs a critic_network (V_φ) for its advantages")
        super().__init__(actor_network, critic_network, entropy_coeff=entropy_coeff, critic_coeff=critic_coeff,
                         loss_critic_type=loss_critic_type, normalize_advantage=normalize_advantage,
                         diagnostics=diagnostics)

    @property
    def in_keys(self):
        return [*super().in_keys, self.tensor_keys.sample_log_prob, *self.actor_network.dist_params_keys]

    def surrogate_loss(self, tensordict: TensorDictBase) -> Tensor:
        """``−L(θ) − c_H·H̄`` (eq. 2, and eq. 6 when c_H > 0), differentiable in θ: what the trust-region step
        minimizes."""
        td, advantage = terms.batch_and_advantage(self, tensordict)
        dist = terms.policy_dist(self, td)
        loss = importance_weighted_surrogate_loss(terms.log_prob(self, td, dist) - terms.old_log_prob(self, td, dist), advantage)
        return loss + terms.entropy_terms(self, dist, td, diagnostics=False).get("loss_entropy", 0.0)

    def mean_kl(self, tensordict: TensorDictBase) -> Tensor:
        """``D̄_KL(π_old ‖ πθ)`` (eq. 3, analytic; eq. 4 where no closed form exists), differentiable in θ."""
        return terms.kl(self, tensordict, terms.policy_dist(self, tensordict)).mean()

    def entropy(self, tensordict: TensorDictBase) -> Tensor | None:
        """``(1/N) Σₜ H[πθ(·|sₜ)]`` on the batch, detached, where the policy has it in closed form (None
        otherwise: a sampled estimate is not worth a draw per update)."""
        with torch.no_grad():
            dist = terms.policy_dist(self, tensordict)
            return terms.entropy_of(dist, tensordict.batch_size).mean() if terms.has_analytic_entropy(dist) else None

    def terms(self, tensordict: TensorDictBase, *, diagnostics: bool = True) -> TensorDictBase:
        td, advantage = terms.batch_and_advantage(self, tensordict)
        dist = terms.policy_dist(self, td)
        log_ratio = terms.log_prob(self, td, dist) - terms.old_log_prob(self, td, dist)  # log of eq. (1)
        out = self._output(
            loss_objective=importance_weighted_surrogate_loss(log_ratio, advantage),  # eq. (2)
            **terms.critic_terms(self, td, diagnostics=diagnostics),  # eq. (5)
            **terms.entropy_terms(self, dist, td, diagnostics=diagnostics),  # eq. (6)
        )
        if diagnostics:
            with torch.no_grad():
                out.set("kl", terms.kl(self, td, dist).mean())
                out.set("ratio_mean", log_ratio.exp().mean())
        return out
