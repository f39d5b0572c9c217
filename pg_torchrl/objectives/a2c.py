"""A2C: advantage actor-critic with n-step returns (the seed's second algorithm).

Key equations (numbered as referenced below):

    (1) Rₜ⁽ⁿ⁾ = Σ_{k=0}^{n−1} γᵏ r_{t+k} + γⁿ V_φ(s_{t+n})          n-step return (pg_torchrl.value.NStepEstimator)
    (2) Aₜ = Rₜ⁽ⁿ⁾ − V_φ(sₜ)                                          advantage, a constant in the losses
    (3) L_actor(θ) = −(1/N) Σₜ log πθ(aₜ|sₜ) Aₜ                       ∇ is −E[∇log π(aₜ|sₜ) Aₜ]
    (4) L_critic(φ) = c_V (1/N) Σₜ ℓ(V_φ(sₜ), Rₜ⁽ⁿ⁾)                   ℓ = (V − R)² (l2) or Huber (smooth_l1)
    (5) L_entropy(θ) = −c_H (1/N) Σₜ H[πθ(·|sₜ)]                       exploration bonus

The seed's updates θ ← θ + α_actor E[∇log π Aₜ] and φ ← φ − α_critic ∇E[(Rₜ⁽ⁿ⁾ − V_φ(sₜ))²] are gradient
steps on (3) and (4); the pipeline gives actor and critic their own learning rates.
"""
from __future__ import annotations

from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModuleBase

from pg_torchrl.objectives.reinforce import ReinforceLoss


class A2CLoss(ReinforceLoss):
    """A2C loss: ``loss_objective`` (eq. 3), ``loss_critic`` (eq. 4), ``loss_entropy`` (eq. 5).

    Args:
        actor_network: a ``ProbabilisticActor`` (discrete or continuous).
        critic_network: ``V_φ`` writing ``"state_value"`` — required. Actor and critic may share a trunk
            (e.g. the policy and value operators of a TorchRL ``ActorValueOperator``); then the critic term
            trains the shared layers too, as in the original A2C.

    Keyword Args:
        entropy_coeff: ``c_H`` (default 0.01).
        critic_coeff: ``c_V`` (default 0.5, as Stable-Baselines3's ``vf_coef``).
        loss_critic_type: ``"l2"``, ``"smooth_l1"`` or ``"l1"``.
        normalize_advantage: standardize ``Â`` over the input (default False, as SB3's A2C).
        diagnostics: report the detached diagnostics (default True).

    The terms are :class:`~pg_torchrl.objectives.ReinforceLoss`'s with a critic: what makes A2C is the
    n-step advantage (eq. 1-2) the estimator writes, and these defaults.

    Reads the actor's and critic's in_keys, ``"action"``, ``"advantage"`` and ``"value_target"`` (keys
    settable with ``.set_keys``), used as they are when the batch holds them; if ``"advantage"`` is
    missing, the estimator set with :meth:`make_value_estimator` (e.g. ``NStepEstimator(gamma=0.99, n=5,
    value_network=critic)`` for eq. 1) writes it on a shallow copy — by default TorchRL's ``GAE``
    (γ = 0.99, λ = 0.95), as TorchRL's ``A2CLoss``. The input is never modified.

    Returns a TensorDict with the three ``loss_*`` terms (``loss_entropy`` only if ``entropy_coeff > 0``)
    and detached ``entropy`` and ``explained_variance``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import ProbabilisticActor, ValueOperator
        >>> actor = ProbabilisticActor(TensorDictModule(torch.nn.Linear(4, 2), ["observation"], ["logits"]),
        ...     in_keys=["logits"], distribution_class=torch.distributions.Categorical, return_log_prob=True)
        >>> critic = ValueOperator(torch.nn.Linear(4, 1), in_keys=["observation"])
        >>> loss = A2CLoss(actor, critic)
        >>> td = TensorDict({"observation": torch.randn(5, 4), "action": torch.randint(2, (5,)),
        ...     "advantage": torch.randn(5, 1), "value_target": torch.randn(5, 1)}, [5])
        >>> out = loss(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_critic', 'loss_entropy', 'loss_objective']
    """

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        critic_network: TensorDictModuleBase,
        *,
        entropy_coeff: float = 0.01,
        critic_coeff: float = 0.5,
        loss_critic_type: str = "l2",
        normalize_advantage: bool = False,
        diagnostics: bool = True,
    ):
        if critic_network is None:
            raise ValueError("A2CLoss needs a critic_network (V_φ); for a critic-free loss use ReinforceLoss")
        super().__init__(
            actor_network,
            critic_network,
            entropy_coeff=entropy_coeff,
            critic_coeff=critic_coeff,
            loss_critic_type=loss_critic_type,
            normalize_advantage=normalize_advantage,
            diagnostics=diagnostics,
        )
