"""REINFORCE and A2C: estimate once, then gradient steps on the score-function loss."""
from __future__ import annotations

import functools
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.objectives import LossModule

from pg_torchrl._checks import check_int, check_number
from pg_torchrl.data import FinishedEpisodes, Minibatches
from pg_torchrl.objectives.common import PolicyGradientLoss
from pg_torchrl.updates.common import Update, gradient_step

__all__ = ["ScoreFunctionUpdate"]


class ScoreFunctionUpdate(Update):
    """Score-function methods (:class:`~pg_torchrl.objectives.ReinforceLoss`,
    :class:`~pg_torchrl.objectives.A2CLoss`): estimate the advantages on the batch once, then
    ``epochs × num_minibatches`` gradient steps on the loss (1 × 1 by default: one step per batch; more go
    through a ``ReplayBuffer``).

    Args:
        loss: the loss; its value estimator is the one it was given, else its default (reward-to-go
            without a critic, GAE with one), and a batch's own ``"advantage"`` / ``"value_target"`` are
            used as they are.
        optimizer: over the actor's (and critic's) parameters.

    Keyword Args (each range-checked):
        epochs, num_minibatches: passes over the batch and minibatches per pass, each ``>= 1`` (default 1,
            1: one gradient step on the whole batch, the on-policy step REINFORCE and A2C are defined by).
        max_grad_norm: gradient clipping by global norm, ``> 0`` or None (default None: off, as REINFORCE
            and the A2C paper; SB3's A2C clips at 0.5).
        episodes: a :class:`~pg_torchrl.data.FinishedEpisodes` for critic-free returns: only finished
            episodes are trained on, the unfinished ones are carried to the next batch (its ``"mask"`` is
            applied here, once). None (default): every transition is used (with a critic the estimator
            bootstraps at the cuts).
        estimator: overrides the loss's value estimator.
        lr_schedule: ``i ↦ factor`` on the initial learning rates for the ``i``-th batch (see
            :class:`~pg_torchrl.updates.common.Update`). None (default): constant.

    Returns (logged): ``train/transitions``, ``train/grad_norm`` of the last step, and the loss terms and
    diagnostics of the last minibatch as ``train/<name>``.

    Example:
        >>> update = ScoreFunctionUpdate(loss, torch.optim.Adam(loss.parameters(), lr=1e-2),
        ...                              episodes=FinishedEpisodes())            # doctest: +SKIP
        >>> logs = update(batch)                                                # doctest: +SKIP
    """

    def __init__(
        self, loss: LossModule, optimizer: torch.optim.Optimizer, *, epochs: int = 1, num_minibatches: int = 1,
        max_grad_norm: float | None = None, episodes: FinishedEpisodes | None = None, estimator=None,
        lr_schedule: Callable[[int], float] | None = None,
    ):
        super().__init__(loss, optimizer, estimator, lr_schedule)
        check_int("epochs", epochs, low=1)
        check_int("num_minibatches", num_minibatches, low=1)
        check_number("max_grad_norm", max_grad_norm, low=0, low_open=True, none_ok=True)
        if episodes is not None and not isinstance(episodes, FinishedEpisodes):
            raise ValueError(f"episodes must be a FinishedEpisodes or None, got {episodes!r}")
        self.max_grad_norm = max_grad_norm
        self.episodes = episodes
        self.minibatches = Minibatches(epochs=epochs, num_minibatches=num_minibatches)

    def step(self, batch: TensorDictBase, index: int) -> dict[str, float]:
        if self.episodes is not None:
            batch = self.episodes(batch)  # [B, carried + T]
        self.estimate(batch)
        data = batch.select(*self.loss.in_keys)  # only what the loss reads: cheaper to flatten and slice
        if self.episodes is not None:  # the finished transitions; the mask has done its work
            flat = data[batch.get(self.episodes.mask_key)]
        else:
            flat = data.reshape(-1)
        n = flat.batch_size.numel()  # (TensorDict.numel() is 1 for an empty batch)
        logs: dict[str, float] = {"train/transitions": float(n)}
        if n == 0:
            return logs  # no episode has finished yet: nothing unbiased to train on
        # our losses: their forward's terms, without TorchRL's wrappers of it (exploration and recurrent modes,
        # which the terms do not read); any other LossModule: its forward
        loss = functools.partial(self.loss.terms, diagnostics=self.loss.diagnostics) \
            if isinstance(self.loss, PolicyGradientLoss) else self.loss
        for mb in self.minibatches(flat):
            out = loss(mb)
            logs["train/grad_norm"] = gradient_step(out, self.optimizer, self.params, self.max_grad_norm, index + 1)
        logs.update({f"train/{k}": float(v.detach()) for k, v in out.items()})
        return logs

    def start(self) -> None:
        # a new collector resets the envs: carried pieces of episodes can never finish
        if self.episodes is not None:
            self.episodes.reset()

    def state_dict(self) -> dict:
        state = super().state_dict()
        if self.episodes is not None:
            state["episodes"] = self.episodes.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        if self.episodes is not None and "episodes" in state:
            self.episodes.load_state_dict(state["episodes"])
