"""TRPO: one trust-region step on the actor, then the critic fit with its own optimizer."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

from pg_torchrl._checks import check_bool, check_int, check_number
from pg_torchrl._defaults import default_of
from pg_torchrl.data import Minibatches
from pg_torchrl.objectives import TRPOLoss
from pg_torchrl.optim import trust_region_step
from pg_torchrl.updates.common import NonFiniteLossError, Update, gradient_step

__all__ = ["TRPOUpdate"]


def _step_default(name: str):
    return default_of(trust_region_step, name)


class TRPOUpdate(Update):
    """TRPO: estimate advantages once, take one trust-region step on the actor
    (:func:`~pg_torchrl.optim.trust_region_step` on :meth:`TRPOLoss.surrogate_loss` and
    :meth:`TRPOLoss.mean_kl`), then fit the critic for ``epochs × num_minibatches`` minibatches of the value
    targets with ``critic_optimizer``, as the references do.

    Args:
        loss: a :class:`~pg_torchrl.objectives.TRPOLoss`; its value estimator is the one it was given, else
            its default (GAE), and a batch's own ``"advantage"`` / ``"value_target"`` are used as they are.
        critic_optimizer: over the critic's parameters only (the actor moves by the trust-region step).

    Keyword Args (each range-checked):
        max_kl (``> 0``), cg_iterations (``>= 1``), cg_residual_tol (``>= 0``), damping (``>= 0``),
            backtrack_coeff (in (0, 1)), max_backtracks (``>= 1``), line_search: the trust-region step's
            (defaults: :func:`~pg_torchrl.optim.trust_region_step`'s).
        fisher_subsample: Fisher-vector products on every k-th transition, ``>= 1`` (default 1: all).
        epochs, num_minibatches, max_grad_norm: the critic fit (default 10 epochs of 16 minibatches,
            unclipped: sb3-contrib's TRPO, ``n_critic_updates=10`` over batch_size 128 of n_steps 2048).
        estimator: overrides the loss's value estimator.

    Returns (logged): ``trpo/accepted``, ``trpo/backtracks``, ``trpo/kl``, ``trpo/improvement``,
    ``trpo/improvement_ratio``, ``trpo/cg_residual``, ``train/critic_grad_norm``, ``train/loss_critic``,
    ``train/entropy`` (the policy's after the step, where in closed form: :meth:`TRPOLoss.entropy`) and,
    where the batch holds the estimator's values, ``train/explained_variance`` (the whole batch's, before the
    critic fit: :meth:`~pg_torchrl.updates.common.Update.explained_variance`).

    Example (TRPO by hand, with the README's collector)::

        loss = TRPOLoss(actor, critic).make_value_estimator(GAE(gamma=0.99, lmbda=0.95, value_network=critic,
                                                                  vectorized=True))
        update = TRPOUpdate(loss, torch.optim.Adam(critic.parameters(), lr=1e-3), max_kl=0.01, epochs=10)
        for batch in collector:
            logs = update(batch)
    """

    def __init__(
        self, loss: TRPOLoss, critic_optimizer: torch.optim.Optimizer, *,
        max_kl: float = _step_default("max_kl"),
        cg_iterations: int = _step_default("cg_iterations"),
        cg_residual_tol: float = _step_default("cg_residual_tol"),
        damping: float = _step_default("damping"),
        backtrack_coeff: float = _step_default("backtrack_coeff"),
        max_backtracks: int = _step_default("max_backtracks"),
        line_search: bool = _step_default("line_search"),
        fisher_subsample: int = 1,
        epochs: int = 10, num_minibatches: int = 16, max_grad_norm: float | None = None, estimator=None,
    ):
        super().__init__(loss, critic_optimizer, estimator)
        check_number("max_kl", max_kl, low=0, low_open=True)
        check_int("cg_iterations", cg_iterations, low=1)
        check_number("cg_residual_tol", cg_residual_tol, low=0)
        check_number("damping", damping, low=0)
        check_number("backtrack_coeff", backtrack_coeff, low=0, high=1, low_open=True, high_open=True)
        check_int("max_backtracks", max_backtracks, low=1)
        check_bool("line_search", line_search)
        check_int("fisher_subsample", fisher_subsample, low=1)
        check_int("epochs", epochs, low=1)
        check_int("num_minibatches", num_minibatches, low=1)
        check_number("max_grad_norm", max_grad_norm, low=0, low_open=True, none_ok=True)
        actor = {id(p) for p in loss.actor_network.parameters()}
        shared = [p for p in loss.critic_network.parameters() if id(p) in actor]
        if shared:
            raise ValueError("TRPOUpdate: actor and critic share parameters; the trust-region step must move the "
                             "policy's parameters only")
        self.actor_params = [p for p in loss.actor_network.parameters() if p.requires_grad]
        self.step_kwargs = dict(max_kl=max_kl, cg_iterations=cg_iterations, cg_residual_tol=cg_residual_tol,
                                damping=damping, backtrack_coeff=backtrack_coeff, max_backtracks=max_backtracks,
                                line_search=line_search)
        self.fisher_subsample = fisher_subsample
        self.max_grad_norm = max_grad_norm
        self.minibatches = Minibatches(epochs=epochs, num_minibatches=num_minibatches)

    def compile(self, **options) -> TRPOUpdate:
        """``torch.compile`` the critic fit's loss (``loss.critic_loss``), in place. The trust-region step stays
        eager: its Fisher-vector products differentiate the KL twice, which compiled graphs do not support."""
        self.loss.critic_loss = torch.compile(self.loss.critic_loss, **options)
        return self

    def step(self, batch: TensorDictBase, index: int) -> dict[str, float]:
        self.estimate(batch)
        flat = batch.select(*self.loss.in_keys).reshape(-1)  # only what the loss reads: cheaper to flatten
        fisher = flat[:: self.fisher_subsample]
        try:
            res = trust_region_step(
                self.actor_params,
                lambda: self.loss.surrogate_loss(flat),
                lambda: self.loss.mean_kl(flat),
                fisher_kl_fn=(lambda: self.loss.mean_kl(fisher)) if self.fisher_subsample > 1 else None,
                **self.step_kwargs,
            )
        except FloatingPointError as err:
            raise NonFiniteLossError(f"loss_objective: {err} at iteration {index + 1}") from None
        logs = {"trpo/accepted": float(res.accepted), "trpo/backtracks": float(res.backtracks),
                "trpo/kl": res.kl, "trpo/improvement": res.improvement,
                "trpo/improvement_ratio": res.improvement_ratio, "trpo/cg_residual": res.cg_residual}
        entropy = self.loss.entropy(flat)  # the policy's after the step
        if entropy is not None:
            logs["train/entropy"] = float(entropy)
        critic_data = flat.select(*self.loss.critic_network.in_keys, self.loss.tensor_keys.value_target)
        for mb in self.minibatches(critic_data):
            critic_loss = TensorDict({"loss_critic": self.loss.critic_loss(mb)}, [])
            logs["train/critic_grad_norm"] = gradient_step(
                critic_loss, self.optimizer, self.params, self.max_grad_norm, index + 1)
        logs["train/loss_critic"] = float(critic_loss["loss_critic"].detach())
        ev = self.explained_variance(batch)  # before the critic fit, as the estimator's values are
        if ev is not None:
            logs["train/explained_variance"] = ev
        return logs
