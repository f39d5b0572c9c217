"""PPO-clip: the clipped surrogate, the value loss and the entropy bonus (the seed's PPO section).

Key equations (numbered as referenced below):

    (1) rₜ(θ) = πθ(aₜ|sₜ) / π_old(aₜ|sₜ) = exp(log πθ(aₜ|sₜ) − log π_old(aₜ|sₜ))       rₜ(θ_old) = 1
    (2) L^CLIP(θ) = (1/N) Σₜ min(rₜ(θ) Aₜ, clip(rₜ(θ), 1 − ε, 1 + ε) Aₜ)
    (3) L^VF(φ) = c₁ (1/N) Σₜ ℓ(V_φ(sₜ), Rₜ)                                   ℓ = (V − R)² by default
    (3') with value clipping (radius ε_V, V_old the value the estimator stored):
         L^VF(φ) = c₁ (1/N) Σₜ max(ℓ(V_φ(sₜ), Rₜ), ℓ(V_old + clip(V_φ(sₜ) − V_old, −ε_V, ε_V), Rₜ))
    (4) L^H(θ) = −c₂ (1/N) Σₜ H[πθ(·|sₜ)]
    (5) KL(π_old ‖ πθ) ≈ (1/N) Σₜ [(rₜ − 1) − log rₜ]                         the k3 estimator (≥ 0,
        unbiased for aₜ ~ π_old); the quantity ``target_kl`` early stopping watches
    (6) Âₜ = (Aₜ − mean A) / std A over the minibatch                          optional normalization

The seed maximizes L^CLIP − L^VF + L^H; as a loss to minimize, ``loss_objective = −L^CLIP``,
``loss_critic = L^VF``, ``loss_entropy = L^H``.

Where min(·) takes the clipped term, its gradient in θ is zero: for Aₜ > 0 once rₜ > 1 + ε, for Aₜ < 0
once rₜ < 1 − ε — the objective gains nothing from moving the ratio further out. Inside [1 − ε, 1 + ε],
and on the side where moving makes things worse, the gradient is the unclipped ∇rₜ Aₜ.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModuleBase

from pg_torchrl._checks import check_number
from pg_torchrl.objectives import terms
from pg_torchrl.objectives.common import PolicyGradientLoss, set_scalar_buffer
from pg_torchrl.objectives.functional import clipped_surrogate_loss, k3_kl

__all__ = ["PPOClipLoss"]


class PPOClipLoss(PolicyGradientLoss):
    """PPO-clip loss: ``loss_objective`` (−eq. 2), ``loss_critic`` (eq. 3 / 3'), ``loss_entropy`` (eq. 4).

    Args:
        actor_network: a ``ProbabilisticActor`` (discrete or continuous) whose collector stored
            ``"action_log_prob"`` (``return_log_prob=True``): π_old is read from it, no old network.
        critic_network: ``V_φ`` writing ``"state_value"``; optional (without one, the advantages must come
            from a critic-free estimator and there is no ``loss_critic``).

    The advantage and value target: the batch's own when it holds them; otherwise the loss's value
    estimator writes them (by default TorchRL's ``GAE``, γ = 0.99, λ = 0.95, as ``ClipPPOLoss``;
    reward-to-go without a critic).

    Keyword Args:
        clip_epsilon: ε of eq. (2) in (0, 1) (default 0.2, TorchRL's too). Read-only attribute; an update
            rule anneals it through :meth:`set_clip_epsilon`, the one way to change it.
        entropy_coeff: c₂ (default 0.0, RL Zoo's CartPole value; SB3's default too).
        critic_coeff: c₁ (default 0.5, SB3's ``vf_coef``).
        loss_critic_type: ``"l2"`` (default), ``"smooth_l1"`` or ``"l1"``.
        clip_value: ε_V of eq. (3'), or None (default) for the unclipped value loss. Needs the values the
            estimator stored under ``"state_value"`` when it ran (our estimators and TorchRL's GAE do).
        normalize_advantage: standardize the advantage over each input (eq. 6) — with minibatches, per
            minibatch, as SB3 does. Default False.
        diagnostics: compute the detached diagnostics below in ``forward`` (default True; an update loop
            calls ``terms(td, diagnostics=False)`` for the minibatches it does not log; ``kl_approx`` is
            always there).

    Returns a TensorDict of the ``loss_*`` terms and detached diagnostics: ``clip_fraction`` (share of
    transitions with |rₜ − 1| > ε), ``kl_approx`` (eq. 5), ``ratio_mean``, ``ratio_max``, ``entropy``,
    ``explained_variance`` and, with ``clip_value``, ``value_clip_fraction``.

    Compared with :class:`torchrl.objectives.ClipPPOLoss` (``tests/test_ppo.py`` checks the parity): the
    loss terms and their gradients are the same for the same inputs and settings; the defaults differ
    (``loss_critic_type`` l2 here, smooth_l1 there; ``critic_coeff`` 0.5 vs 1.0; entropy off vs on) to
    match the PPO paper and SB3; TorchRL's ``kl_approx`` is the k1 estimate mean(log π_old − log πθ),
    which can be negative — ours is k3 (eq. 5), the one SB3's ``target_kl`` reads; and each
    ``loss_*`` is a scalar mean over the transitions here, as in the other losses of this package.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import ProbabilisticActor, ValueOperator
        >>> actor = ProbabilisticActor(TensorDictModule(torch.nn.Linear(4, 2), ["observation"], ["logits"]),
        ...     in_keys=["logits"], distribution_class=torch.distributions.Categorical, return_log_prob=True)
        >>> critic = ValueOperator(torch.nn.Linear(4, 1), in_keys=["observation"])
        >>> loss = PPOClipLoss(actor, critic, clip_epsilon=0.2)
        >>> with torch.no_grad():  # as a collector does: stores action, logits, log-prob
        ...     td = actor(TensorDict({"observation": torch.randn(5, 4)}, [5]))
        >>> _ = td.update({"advantage": torch.randn(5, 1), "value_target": torch.randn(5, 1)})
        >>> out = loss(td)
        >>> float(out["kl_approx"])  # rₜ = 1 at θ_old
        0.0
    """

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        critic_network: TensorDictModuleBase | None = None,
        *,
        clip_epsilon: float = 0.2,
        entropy_coeff: float = 0.0,
        critic_coeff: float = 0.5,
        loss_critic_type: str = "l2",
        clip_value: float | None = None,
        normalize_advantage: bool = False,
        diagnostics: bool = True,
    ):
        super().__init__(actor_network, critic_network, entropy_coeff=entropy_coeff, critic_coeff=critic_coeff,
                         loss_critic_type=loss_critic_type, normalize_advantage=normalize_advantage,
                         diagnostics=diagnostics)
        check_number("clip_value", clip_value, low=0, low_open=True, none_ok=True)
        if clip_value is not None and critic_network is None:
            raise ValueError("clip_value clips the critic's loss, but no critic_network was given")
        self.set_clip_epsilon(clip_epsilon)
        self.clip_value = None if clip_value is None else float(clip_value)

    @property
    def clip_epsilon(self) -> float:
        """ε of eq. (2); set it with :meth:`set_clip_epsilon`."""
        return self._clip_epsilon

    def set_clip_epsilon(self, clip_epsilon: float) -> None:
        """Set ε of eq. (2), a number in (0, 1) (a ``ValueError`` otherwise): the hyperparameter an update
        rule schedules (:class:`~pg_torchrl.updates.PPOUpdate`'s ``clip_epsilon``)."""
        self._clip_epsilon = float(check_number("clip_epsilon", clip_epsilon, low=0, high=1, low_open=True,
                                                high_open=True))
        set_scalar_buffer(self, "_clip_epsilon_t", self._clip_epsilon)

    def _eps(self):
        """ε as ``terms`` uses it: the float, or under ``torch.compile`` the tensor that holds it (a new ε then
        changes an input of the compiled graph, not a constant baked into it: no recompile)."""
        return self._clip_epsilon_t if torch.compiler.is_compiling() else self._clip_epsilon

    @property
    def in_keys(self):
        keys = [*super().in_keys, self.tensor_keys.sample_log_prob]
        if self.clip_value is not None:
            keys.append(self.tensor_keys.value)
        return keys

    def terms(self, tensordict: TensorDictBase, *, diagnostics: bool = True) -> TensorDictBase:
        td, advantage = terms.batch_and_advantage(self, tensordict)  # eq. (6) with normalize_advantage
        dist = terms.policy_dist(self, td)
        log_ratio = terms.log_prob(self, td, dist) - terms.old_log_prob(self, td, dist)  # log of eq. (1)
        out = self._output(
            loss_objective=clipped_surrogate_loss(log_ratio, advantage, self._eps()),  # −eq. (2)
            **terms.critic_terms(self, td, clip=self.clip_value, diagnostics=diagnostics),  # eq. (3) / (3')
            **terms.entropy_terms(self, dist, td, diagnostics=diagnostics),  # eq. (4)
        )
        with torch.no_grad():
            out.set("kl_approx", k3_kl(log_ratio).mean())  # eq. (5)
            if diagnostics:
                ratio = log_ratio.exp()
                out.set("clip_fraction", ((ratio - 1).abs() > self._eps()).float().mean())
                out.set("ratio_mean", ratio.mean())
                out.set("ratio_max", ratio.max())
        return out
