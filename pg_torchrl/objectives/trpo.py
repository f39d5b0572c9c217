"""TRPO: the surrogate objective and the KL constraint (the seed's TRPO section). Losses evaluate; the
trust-region update itself is :func:`pg_torchrl.optim.trust_region_step`.

Key equations (numbered as referenced below):

    (1) rₜ(θ) = πθ(aₜ|sₜ) / π_old(aₜ|sₜ) = exp(log πθ(aₜ|sₜ) − log π_old(aₜ|sₜ))
    (2) L(θ) = (1/N) Σₜ rₜ(θ) Aₜ                                      the surrogate; ∇L(θ_old) = (1/N) Σ ∇log π Aₜ
    (3) D̄_KL(θ) = (1/N) Σₜ KL(π_old(·|sₜ) ‖ πθ(·|sₜ))               analytic for Categorical, Normal
    (4) D̄_KL(θ) ≈ (1/N) Σₜ [(rₜ(θ) − 1) − log rₜ(θ)]                  where no closed form exists: the
        aₜ ~ π_old were sampled by the behaviour policy, so this is unbiased and ≥ 0 (the "k3" estimator)
    (5) L_critic(φ) = c_V (1/N) Σₜ ℓ(V_φ(sₜ), Rₜ)

π_old is rebuilt from what the collector stored, no copy of an old network: its distribution parameters
(the actor's ``"logits"``, or ``"loc"`` / ``"scale"``) for (3), its log-probabilities
(``"action_log_prob"``) for (1) and (4).
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor, distributions as d

from pg_torchrl.objectives.common import PolicyGradientLoss


class TRPOLoss(PolicyGradientLoss):
    """TRPO's surrogate (eq. 2), mean KL (eq. 3/4) and critic term (eq. 5).

    Args:
        actor_network: a ``ProbabilisticActor``; the collector must have stored its distribution
            parameters (it does: they are outputs of the actor's forward) and ``"action_log_prob"``.
        critic_network: ``V_φ`` (required: TRPO's advantages come from a critic).

    Keyword Args:
        critic_coeff, loss_critic_type: as in the other losses (the critic is trained by its own optimizer).

    ``forward`` returns ``loss_objective = −L(θ)`` and ``loss_critic`` (with gradient), and detached
    diagnostics ``kl`` (eq. 3/4), ``ratio_mean`` and ``entropy``. The trust-region step needs ``−L`` and
    ``D̄_KL`` with their graphs: :meth:`surrogate_loss` and :meth:`mean_kl` return those.
    """

    def __init__(self, actor_network, critic_network, *, critic_coeff: float = 1.0, loss_critic_type: str = "l2"):
        if critic_network is None:
            raise ValueError("TRPOLoss needs a critic_network (V_φ) for its advantages")
        super().__init__(actor_network, critic_network, entropy_coeff=0.0, critic_coeff=critic_coeff,
                         loss_critic_type=loss_critic_type)
        self._dist_module = actor_network.module[-1]  # the ProbabilisticTensorDictModule
        self._param_keys = list(self._dist_module.in_keys)

    def _old_log_prob(self, td: TensorDictBase) -> Tensor:
        old = td.get(self.tensor_keys.sample_log_prob, None)
        if old is None:
            raise KeyError(
                f"TRPOLoss needs the behaviour policy's log-probabilities {self.tensor_keys.sample_log_prob!r} "
                "(the actor writes them with return_log_prob=True)"
            )
        return old.reshape(*td.batch_size, -1).sum(-1, keepdim=True).detach()

    def _old_dist(self, td: TensorDictBase) -> d.Distribution | None:
        """π_old(·|s) from the stored distribution parameters, or None if they were not stored."""
        if not all(k in td.keys(True) for k in self._param_keys):
            return None
        with torch.no_grad():
            return self._dist_module.get_dist(td.select(*self._param_keys).detach())

    def _ratio(self, td: TensorDictBase, dist: d.Distribution) -> Tensor:
        return (self._log_prob(td, dist) - self._old_log_prob(td)).exp()  # eq. (1)

    def surrogate_loss(self, tensordict: TensorDictBase) -> Tensor:
        """``−L(θ) = −(1/N) Σ rₜ(θ) Aₜ`` (eq. 2), differentiable in θ."""
        td, advantage = self._batch_and_advantage(tensordict)
        return -(self._ratio(td, self._dist(td)) * advantage).mean()

    def mean_kl(self, tensordict: TensorDictBase) -> Tensor:
        """``D̄_KL(π_old ‖ πθ)`` (eq. 3, analytic; eq. 4 where no closed form exists), differentiable in θ."""
        td = tensordict.copy()
        mask = td.get(self.tensor_keys.mask, None)
        if mask is not None:
            td = td[mask.reshape(td.shape)]
        new = self._dist(td)
        old = self._old_dist(td)
        if old is not None:
            try:
                kl = d.kl_divergence(old, new)
                return kl.reshape(*td.batch_size, -1).sum(-1).mean()
            except NotImplementedError:
                pass
        log_ratio = self._log_prob(td, new) - self._old_log_prob(td)
        return (log_ratio.exp() - 1 - log_ratio).mean()  # eq. (4)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td, advantage = self._batch_and_advantage(tensordict)
        dist = self._dist(td)
        ratio = self._ratio(td, dist)
        out = TensorDict({}, batch_size=[])
        out.set("loss_objective", -(ratio * advantage).mean())  # eq. (2)
        self._critic_terms(td, out)  # eq. (5)
        with torch.no_grad():
            out.set("kl", self.mean_kl(td.exclude(self.tensor_keys.mask)).detach())
            out.set("ratio_mean", ratio.mean())
        self._entropy_terms(dist, td, out)
        return out
