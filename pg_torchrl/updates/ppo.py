"""PPO: epochs × minibatches on the clipped surrogate, KL early stopping, schedules; and the adaptive-β
update of the KL-penalized surrogate."""
from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import torch
from tensordict import TensorDictBase

from pg_torchrl._checks import check_bool, check_int, check_number
from pg_torchrl.data import Minibatches
from pg_torchrl.objectives import KLPenaltyLoss, PPOClipLoss
from pg_torchrl.updates.common import Update, gradient_step

__all__ = ["PPOUpdate", "KLPenaltyUpdate", "linear_schedule"]

Schedule = Callable[[int], float]


def linear_schedule(frames_per_batch: int, total_frames: int, *, start: int = 0, factor: float = 1.0) -> Schedule:
    """``i ↦ max(0, 1 − (i + 1)·frames_per_batch / total_frames)``: the remaining fraction of the budget
    after the ``i``-th batch (0-based) — SB3's linear schedule, as a factor.

    Continued from batch ``start`` at ``factor`` (a resumed run whose budget grew): ``i ↦ factor · max(0,
    1 − (i + 1 − start)·frames_per_batch / (total_frames − start·frames_per_batch))`` — no jump at the resume,
    zero at the new end."""
    check_int("frames_per_batch", frames_per_batch, low=1)
    check_int("total_frames", total_frames, low=1)
    check_int("start", start, low=0)
    check_number("factor", factor, low=0)
    left = total_frames - start * frames_per_batch
    if left <= 0:
        raise ValueError(f"total_frames={total_frames} leaves no batch after batch {start}")
    return lambda i: factor * max(0.0, 1.0 - (i + 1 - start) * frames_per_batch / left)


class PPOUpdate(Update):
    """PPO's update of one collected batch: estimate advantages and value targets (once, or before every
    epoch with ``recompute_advantage`` — with the critic as it is then, which also makes the clipped value
    loss's V_old that epoch's critic), then ``epochs`` passes of ``num_minibatches`` minibatches drawn
    without replacement from a ``ReplayBuffer``, one gradient step each.

    Args:
        loss: a :class:`~pg_torchrl.objectives.PPOClipLoss` (or :class:`~pg_torchrl.objectives.KLPenaltyLoss`
            through :class:`KLPenaltyUpdate`); its value estimator is the one it was given, else its default
            (GAE), and a batch's own ``"advantage"`` / ``"value_target"`` are used as they are.
        optimizer: over the actor's and critic's parameters.

    Keyword Args (the defaults are PPO's as Stable-Baselines3 ships it; each is range-checked):
        epochs: passes over the batch, ``>= 1`` (default 10, SB3's ``n_epochs``).
        num_minibatches: minibatches per pass, ``>= 1`` (default 32: SB3's batch_size 64 of n_steps 2048).
        max_grad_norm: gradient clipping by global norm, ``> 0`` or None for off (default 0.5, SB3's).
        target_kl: early stopping, ``> 0`` or None (default: off): before each step the minibatch's k3
            estimate of KL(π_old ‖ πθ) is compared with ``kl_stop_factor · target_kl`` and the update of
            this batch ends there, without that step.
        kl_stop_factor: ``> 0`` (default 1.5: SB3's and Spinning Up's rule).
        lr_schedule: ``i ↦ factor`` on every parameter group's initial learning rate for the ``i``-th batch
            (0-based), as ``torch.optim.lr_scheduler.LambdaLR``; e.g. :func:`linear_schedule`. None: constant.
        clip_epsilon: ε for each batch (PPOClipLoss only): a value in (0, 1), or ``i ↦ ε``, set with
            ``loss.set_clip_epsilon`` before the batch (a schedule's value is floored at 1e-8: a linear
            schedule reaches 0 at the end of the budget). None (default): the loss's own, unchanged.
        recompute_advantage: run the estimator before every epoch, with the critic as it is then (default
            False: once per batch, and not at all when the batch holds its own advantages).
        estimator: overrides the loss's value estimator.

    Returns (logged): the means of the loss terms and diagnostics over the last epoch's minibatches (over all
    steps taken when ``target_kl`` is set) as ``train/<name>``, but ``train/explained_variance``: the whole
    batch's, with the values the estimator stored (:meth:`~pg_torchrl.updates.common.Update.explained_variance`;
    the minibatches' mean only when the batch holds no values); ``train/grad_norm`` (mean), ``ppo/steps``,
    ``ppo/early_stop``, ``ppo/stop_kl`` (when stopped), ``ppo/clip_epsilon``, ``ppo/lr``.

    Example (PPO by hand; see the README for the whole loop)::

        update = PPOUpdate(loss, torch.optim.Adam(loss.parameters(), lr=3e-4), epochs=10, num_minibatches=32,
                           target_kl=0.02, lr_schedule=linear_schedule(2048, 1_000_000))
        for batch in collector:
            logs = update(batch)
    """

    kl_key = "kl_approx"  # the loss's output that early stopping reads

    def __init__(
        self, loss: PPOClipLoss | KLPenaltyLoss, optimizer: torch.optim.Optimizer, *, epochs: int = 10,
        num_minibatches: int = 32, max_grad_norm: float | None = 0.5, target_kl: float | None = None,
        kl_stop_factor: float = 1.5, lr_schedule: Schedule | None = None,
        clip_epsilon: float | Schedule | None = None, recompute_advantage: bool = False, estimator=None,
    ):
        super().__init__(loss, optimizer, estimator, lr_schedule)
        check_int("epochs", epochs, low=1)
        check_int("num_minibatches", num_minibatches, low=1)
        check_number("max_grad_norm", max_grad_norm, low=0, low_open=True, none_ok=True)
        check_number("target_kl", target_kl, low=0, low_open=True, none_ok=True)
        check_number("kl_stop_factor", kl_stop_factor, low=0, low_open=True)
        check_bool("recompute_advantage", recompute_advantage)
        if clip_epsilon is not None:
            if not isinstance(loss, PPOClipLoss):
                raise ValueError(f"clip_epsilon is PPOClipLoss's ε; {type(loss).__name__} has none: pass None")
            if not callable(clip_epsilon):
                check_number("clip_epsilon", clip_epsilon, low=0, high=1, low_open=True, high_open=True)
        self.epochs, self.num_minibatches, self.max_grad_norm = epochs, num_minibatches, max_grad_norm
        self.target_kl, self.kl_stop_factor = target_kl, kl_stop_factor
        self.clip_epsilon = clip_epsilon
        self.recompute_advantage = recompute_advantage
        self.minibatches = Minibatches(epochs=1 if recompute_advantage else epochs, num_minibatches=num_minibatches)

    def _schedule(self, index: int) -> None:
        """Set ε for the ``index``-th batch (the base class sets the lr)."""
        if self.clip_epsilon is not None:
            eps = self.clip_epsilon(index) if callable(self.clip_epsilon) else self.clip_epsilon
            self.loss.set_clip_epsilon(max(float(eps), 1e-8))

    def _passes(self, batch: TensorDictBase) -> Iterator[Iterator[TensorDictBase]]:
        """One iterator of minibatches per pass over the batch (estimating before each pass if asked), of
        only the entries the loss reads (a third of the collector's: cheaper to buffer and slice)."""
        keys = self.loss.in_keys
        for _ in range(self.epochs if self.recompute_advantage else 1):
            self.estimate(batch, force=self.recompute_advantage)
            yield self.minibatches(batch.select(*keys).reshape(-1))

    def step(self, batch: TensorDictBase, index: int) -> dict[str, float]:
        self._schedule(index)
        per_epoch = min(self.num_minibatches, batch.batch_size.numel())
        total = self.epochs * per_epoch
        # diagnostics (clip fraction, entropy, explained variance, ...) are computed on the last epoch only,
        # whose means are logged — or on every step when the KL is watched (docs/benchmarks.md, "The fast paths")
        diag_from = 0 if self.target_kl is not None else total - per_epoch
        sums: dict[str, float] = {}
        steps, diag_steps, grad_norms, stopped = 0, 0, 0.0, False
        for minibatches in self._passes(batch):
            for mb in minibatches:
                diagnostics = steps >= diag_from
                out = self.loss.terms(mb, diagnostics=diagnostics)
                if self.target_kl is not None and float(out[self.kl_key]) > self.kl_stop_factor * self.target_kl:
                    stopped = True
                    break
                grad_norms += gradient_step(out, self.optimizer, self.params, self.max_grad_norm, index + 1)
                steps += 1
                if diagnostics:
                    diag_steps += 1
                    for k, v in out.items():
                        sums[k] = sums.get(k, 0.0) + float(v.detach())
            if stopped:
                break
        logs = {f"train/{k}": v / diag_steps for k, v in sums.items()}
        ev = self.explained_variance(batch)  # the whole batch's, where the minibatches' mean was
        if ev is not None:
            logs["train/explained_variance"] = ev
        logs.update({"train/grad_norm": grad_norms / steps if steps else math.nan, "ppo/steps": float(steps),
                     "ppo/early_stop": float(stopped), "ppo/lr": self.optimizer.param_groups[0]["lr"]})
        if isinstance(self.loss, PPOClipLoss):
            logs["ppo/clip_epsilon"] = self.loss.clip_epsilon
        if stopped:
            logs["ppo/stop_kl"] = float(out[self.kl_key])
        return logs

    def state_dict(self) -> dict:
        state = super().state_dict()
        if isinstance(self.loss, PPOClipLoss):
            state["clip_epsilon"] = self.loss.clip_epsilon
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        if "clip_epsilon" in state:
            self.loss.set_clip_epsilon(state["clip_epsilon"])


class KLPenaltyUpdate(PPOUpdate):
    """The KL-penalized surrogate's update (:class:`~pg_torchrl.objectives.KLPenaltyLoss`): PPOUpdate's
    epochs × minibatches, no early stop, then the PPO paper's adaptive β on the batch's
    d = D̄_KL(π_old ‖ π_new): ``d > 1.5·target_kl → β ← 2β``, ``d < target_kl / 1.5 → β ← β / 2``.

    Keyword Args:
        target_kl: d_targ, ``> 0`` (default 0.01, the PPO paper's best setting); None keeps β fixed.
        the others: as :class:`PPOUpdate`, with its defaults (``target_kl`` here is β's target, not an
            early stop). β changes only through ``loss.set_beta``.

    Returns PPOUpdate's logs and ``kl_penalty/kl`` (d), ``kl_penalty/beta`` (β for the next batch).
    """

    def __init__(self, loss: KLPenaltyLoss, optimizer: torch.optim.Optimizer, *, target_kl: float | None = 0.01,
                 epochs: int = 10, num_minibatches: int = 32, max_grad_norm: float | None = 0.5,
                 lr_schedule: Schedule | None = None, recompute_advantage: bool = False, estimator=None):
        super().__init__(loss, optimizer, epochs=epochs, num_minibatches=num_minibatches,
                         max_grad_norm=max_grad_norm, lr_schedule=lr_schedule,
                         recompute_advantage=recompute_advantage, estimator=estimator)
        if not isinstance(loss, KLPenaltyLoss):
            raise ValueError(f"KLPenaltyUpdate needs a KLPenaltyLoss (its β), got {type(loss).__name__}")
        check_number("target_kl", target_kl, low=0, low_open=True, none_ok=True)
        self.beta_target = target_kl

    def step(self, batch: TensorDictBase, index: int) -> dict[str, float]:
        logs = super().step(batch, index)
        with torch.no_grad():
            kl = float(self.loss.terms(batch.select(*self.loss.in_keys).reshape(-1), diagnostics=False)["kl"])
        if self.beta_target is not None:
            if kl > 1.5 * self.beta_target:
                self.loss.set_beta(2.0 * self.loss.beta)
            elif kl < self.beta_target / 1.5:
                self.loss.set_beta(self.loss.beta / 2.0)
        logs.update({"kl_penalty/kl": kl, "kl_penalty/beta": self.loss.beta})
        return logs

    def state_dict(self) -> dict:
        return {**super().state_dict(), "beta": self.loss.beta}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.loss.set_beta(state["beta"])
