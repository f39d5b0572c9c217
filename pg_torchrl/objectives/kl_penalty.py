"""The KL-penalized surrogate (the seed's TRPO section: "a surrogate objective with a KL divergence
penalty"; PPO paper, Schulman et al. 2017, section 4), the fifth algorithm.

Key equations (numbered as referenced below):

    (1) rₜ(θ) = πθ(aₜ|sₜ) / π_old(aₜ|sₜ)
    (2) L^KLPEN(θ) = (1/N) Σₜ [rₜ(θ) Aₜ − β KL(π_old(·|sₜ) ‖ πθ(·|sₜ))]
    (3) L^VF(φ) = c₁ (1/N) Σₜ ℓ(V_φ(sₜ), Rₜ),   L^H(θ) = −c₂ (1/N) Σₜ H[πθ(·|sₜ)]
    (4) adaptive β, once per collected batch, after its update, with d = D̄_KL(π_old ‖ π_new) on the batch:
        d > 1.5·d_targ → β ← 2β;   d < d_targ / 1.5 → β ← β / 2          (the update rule's job)

At θ = θ_old the KL term is 0 with zero gradient (the KL is minimal there), so ∇L^KLPEN(θ_old) is the
vanilla policy gradient (1/N) Σₜ ∇log πθ Aₜ. The KL is analytic where π_old's stored parameters and a
closed form exist, else the k3 estimate (rₜ − 1) − log rₜ of the stored sample.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModuleBase

from pg_torchrl._checks import check_number
from pg_torchrl.objectives import terms
from pg_torchrl.objectives.common import PolicyGradientLoss, set_scalar_buffer
from pg_torchrl.objectives.functional import kl_penalized_surrogate_loss

__all__ = ["KLPenaltyLoss"]


class KLPenaltyLoss(PolicyGradientLoss):
    """KL-penalized surrogate loss: ``loss_objective`` (−eq. 2), ``loss_critic`` and ``loss_entropy`` (eq. 3).

    Args:
        actor_network: a ``ProbabilisticActor`` whose collector stored ``"action_log_prob"`` and its
            distribution parameters (π_old is rebuilt from them: no old network).
        critic_network: ``V_φ`` writing ``"state_value"`` (optional). Advantages as
            :class:`~pg_torchrl.objectives.PPOClipLoss` (the batch's own, else the default GAE).

    Keyword Args:
        beta: β ≥ 0 of eq. (2) (default 1.0, the PPO paper's initial value and TorchRL's). Read-only
            attribute: the update rule (:class:`~pg_torchrl.updates.KLPenaltyUpdate`) adapts it between
            batches (eq. 4) through :meth:`set_beta`, the one way to change it.
        entropy_coeff, critic_coeff, loss_critic_type, normalize_advantage, diagnostics: as in
            :class:`~pg_torchrl.objectives.PPOClipLoss`.

    Returns the ``loss_*`` terms and detached ``kl`` (the batch's D̄_KL, what eq. 4 compares with d_targ),
    ``ratio_mean``, ``entropy``, ``explained_variance``.

    Compared with :class:`torchrl.objectives.KLPENPPOLoss` (``tests/test_kl_penalty.py`` checks it): the
    same ``loss_objective`` and gradient for the same β and inputs; TorchRL adapts β inside ``forward``,
    on every minibatch, and the caller cannot switch it off; here the loss never changes its β — the update
    rule adapts it once per batch as the PPO paper does. (TorchRL 0.15 rescales β in place after its graph
    saved it: on a call that adapts β, its ``loss_objective`` has the old β's value and the new β's
    gradient; the test shows it.)
    """

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        critic_network: TensorDictModuleBase | None = None,
        *,
        beta: float = 1.0,
        entropy_coeff: float = 0.0,
        critic_coeff: float = 0.5,
        loss_critic_type: str = "l2",
        normalize_advantage: bool = False,
        diagnostics: bool = True,
    ):
        super().__init__(actor_network, critic_network, entropy_coeff=entropy_coeff, critic_coeff=critic_coeff,
                         loss_critic_type=loss_critic_type, normalize_advantage=normalize_advantage,
                         diagnostics=diagnostics)
        self.set_beta(beta)

    @property
    def beta(self) -> float:
        """β of eq. (2); set it with :meth:`set_beta`."""
        return self._beta

    def set_beta(self, beta: float) -> None:
        """Set β of eq. (2), a finite number ≥ 0 (a ``ValueError`` otherwise): the hyperparameter the update
        rule adapts (eq. 4)."""
        self._beta = float(check_number("beta", beta, low=0))
        set_scalar_buffer(self, "_beta_t", self._beta)  # β under torch.compile: a graph input (see PPOClipLoss._eps)

    @property
    def in_keys(self):
        return [*super().in_keys, self.tensor_keys.sample_log_prob, *self.actor_network.dist_params_keys]

    def terms(self, tensordict: TensorDictBase, *, diagnostics: bool = True) -> TensorDictBase:
        td, advantage = terms.batch_and_advantage(self, tensordict)
        dist = terms.policy_dist(self, td)
        log_ratio = terms.log_prob(self, td, dist) - terms.old_log_prob(self, td, dist)  # log of eq. (1)
        kl = terms.kl(self, td, dist)
        out = self._output(
            loss_objective=kl_penalized_surrogate_loss(
                log_ratio, advantage, kl, self._beta_t if torch.compiler.is_compiling() else self._beta),  # −eq. (2)
            kl=kl.detach().mean(),
            **terms.critic_terms(self, td, diagnostics=diagnostics),  # eq. (3)
            **terms.entropy_terms(self, dist, td, diagnostics=diagnostics),
        )
        if diagnostics:
            with torch.no_grad():
                out.set("ratio_mean", log_ratio.exp().mean())
        return out
