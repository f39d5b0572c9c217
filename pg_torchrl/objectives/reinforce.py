"""REINFORCE: the Monte Carlo policy gradient (the seed's first algorithm).

Key equations (numbered as referenced below):

    (1) ∇θ J(θ) = E_τ[ Σₜ ∇θ log πθ(aₜ|sₜ) R(τ) ]                     full-return REINFORCE
    (2) ∇θ J(θ) ≈ E_τ[ Σₜ ∇θ log πθ(aₜ|sₜ) (Gₜ − b(sₜ)) ]             reward-to-go, optional baseline
    (3) L(θ) = −(1/N) Σᵢ log πθ(aᵢ|sᵢ) Âᵢ                              the loss whose gradient is −(1)/(2)
    (4) L_critic(φ) = c_V (1/N) Σᵢ (V_φ(sᵢ) − Gᵢ)²                     baseline regression
    (5) L_entropy(θ) = −c_H (1/N) Σᵢ H[πθ(·|sᵢ)]                       optional exploration bonus

The advantage ``Â`` (``R(τ)``, ``Gₜ`` or ``Gₜ − V(sₜ)``) comes from an estimator in :mod:`pg_torchrl.value`
and is treated as a constant. N is the number of transitions in the batch, so the gradient of (3) is
the sample mean of (1)/(2) per transition, not per episode.
"""
from __future__ import annotations

from tensordict import TensorDictBase

from pg_torchrl.objectives import terms
from pg_torchrl.objectives.common import PolicyGradientLoss
from pg_torchrl.objectives.functional import score_function_loss


class ReinforceLoss(PolicyGradientLoss):
    """REINFORCE loss ``L = −mean(log π(a|s)·Â)`` (eq. 3), with an optional learned baseline (eq. 4) and
    an optional entropy bonus (eq. 5, off by default).

    Args:
        actor_network: a ``ProbabilisticActor`` (Categorical, OneHotCategorical, Normal, TanhNormal, ...).
        critic_network: optional ``V_φ`` writing ``"state_value"``, used as baseline; its own term
            ``loss_critic`` gets the only gradient that reaches it.

    Keyword Args:
        entropy_coeff: ``c_H``; 0 (default) is plain REINFORCE.
        critic_coeff: ``c_V``.
        loss_critic_type: ``"l2"``, ``"smooth_l1"`` or ``"l1"``.
        normalize_advantage: standardize ``Â`` over the input (default False).
        diagnostics: report the detached diagnostics (default True).

    Reads (keys settable with ``.set_keys``): the actor's in_keys, ``"action"``, ``"advantage"``; with a
    critic, its in_keys and ``"value_target"``. A batch that holds ``"advantage"`` is used as it is; if it is
    missing, the loss's value estimator computes it (on a shallow copy: the input is never modified): the
    one set with :meth:`make_value_estimator`, else the default. Without a critic the default is
    :class:`~pg_torchrl.value.RewardToGoEstimator` with TorchRL's γ = 0.99 — REINFORCE's own return (eq. 2
    without baseline), the only one that needs no V to bootstrap from (GAE, TorchRL's default, does); train
    it on finished episodes (:class:`~pg_torchrl.data.FinishedEpisodes`). With a critic: TorchRL's
    ``GAE`` (γ = 0.99, λ = 0.95), as TorchRL's ``ReinforceLoss``.

    Returns a TensorDict with ``loss_objective``, ``loss_critic`` (with a critic), ``loss_entropy`` (if
    ``entropy_coeff > 0``), and detached diagnostics ``entropy``, ``explained_variance``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import ProbabilisticActor
        >>> from torch.distributions import Categorical
        >>> actor = ProbabilisticActor(TensorDictModule(torch.nn.Linear(4, 2), ["observation"], ["logits"]),
        ...     in_keys=["logits"], distribution_class=Categorical, return_log_prob=True)
        >>> loss = ReinforceLoss(actor)
        >>> td = TensorDict({"observation": torch.randn(5, 4), "action": torch.randint(2, (5,)),
        ...     "advantage": torch.randn(5, 1)}, [5])
        >>> out = loss(td)
        >>> out["loss_objective"].backward()
    """

    def terms(self, tensordict: TensorDictBase, *, diagnostics: bool = True) -> TensorDictBase:
        td, advantage = terms.batch_and_advantage(self, tensordict)
        dist = terms.policy_dist(self, td)
        return self._output(
            loss_objective=score_function_loss(terms.log_prob(self, td, dist), advantage),  # eq. (3)
            **terms.critic_terms(self, td, diagnostics=diagnostics),  # eq. (4), with a critic
            **terms.entropy_terms(self, dist, td, diagnostics=diagnostics),  # eq. (5), with entropy_coeff > 0
        )
