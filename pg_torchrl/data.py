"""Batch handling between the collector and the update: finished episodes for critic-free returns,
and minibatches through TorchRL's ``ReplayBuffer``."""
from __future__ import annotations

from collections.abc import Iterator

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement

__all__ = ["EpisodeTooLongError", "FinishedEpisodes", "Minibatches"]


class EpisodeTooLongError(ValueError):
    """An episode held back by :class:`FinishedEpisodes` ran past its ``max_episode_steps`` without ending."""

    def __init__(self, env: int, steps: int, limit: int):
        super().__init__(f"env {env}: an episode reached {steps} steps without ending (the limit is {limit})")
        self.env, self.steps, self.limit = env, steps, limit


class FinishedEpisodes:
    """Holds each env's unfinished episode back until it finishes in a later batch.

    A collector batch ``[B, T]`` cuts episodes at its end. Without a critic there is nothing to bootstrap
    from, and training on the cut piece (or dropping it) biases the gradient: dropping favours short
    episodes, truncating the return undervalues long ones. So each call prepends the steps carried over
    from the previous batch to each row, marks with ``"mask"`` the steps whose episode has finished, and
    carries the rest over.

    ``__call__(batch [B, T]) -> [B, C + T]`` where the first ``C`` steps are the carry, right-aligned per
    row and left-padded. Padding steps are single-step "episodes" (``done = terminated = True``, reward
    0, ``mask`` False) so they never join a real one; a return estimator can run on the result as on any
    batch, and ``out[out["mask"]]`` are the transitions to train on.

    Carried steps were sampled by the policies of earlier iterations: an episode of ``L`` steps spans
    up to ``⌈L / T⌉ + 1`` batches, so its first steps may be that many policy updates old (CartPole's 500
    steps in batches of ``T = 500``: one or two; with ``T = 125``: up to five).

    The carry is only valid while the env keeps running: call :meth:`reset` when it restarts (a new
    collector, a resumed run). If the batch has ``"step_count"`` (as :class:`~pg_torchrl.envs.VectorGymEnv`
    writes), a batch that does not continue the carried episodes is refused.

    ``max_episode_steps`` bounds the carry: an env whose episodes never end (no termination, no time limit)
    would make it grow by ``T`` steps a batch forever; once an unfinished episode holds more than
    ``max_episode_steps`` steps, :class:`EpisodeTooLongError` is raised (None: no bound).
    """

    def __init__(self, *, done_key=("next", "done"), terminated_key=("next", "terminated"),
                 reward_key=("next", "reward"), mask_key="mask", step_count_key="step_count",
                 max_episode_steps: int | None = None):
        self.done_key, self.terminated_key, self.reward_key = done_key, terminated_key, reward_key
        self.mask_key, self.step_count_key = mask_key, step_count_key
        if max_episode_steps is not None and max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1 or None, got {max_episode_steps}")
        self.max_episode_steps = max_episode_steps
        self.reset()

    def reset(self) -> None:
        """Forget the carried steps (their episodes can no longer finish)."""
        self._carry: TensorDictBase | None = None
        self._carry_valid: torch.Tensor | None = None

    def _check_continuity(self, batch: TensorDictBase) -> None:
        first = batch.get(self.step_count_key, None)
        last = self._carry.get(("next", self.step_count_key), None)
        if first is None or last is None:
            return
        carried = self._carry_valid[:, -1]
        broken = carried & (first[:, 0].reshape(-1) != last[:, -1].reshape(-1))
        if broken.any():
            env = int(broken.nonzero()[0])
            raise ValueError(
                f"env {env}: the batch does not continue the carried episode ({self.step_count_key} "
                f"{int(first[env, 0])} after {int(last[env, -1])}); call FinishedEpisodes.reset() when "
                "the env restarts"
            )

    def state_dict(self) -> dict:
        """The carried steps as plain tensors (a ``weights_only`` checkpoint holds them): resuming with the
        envs restored exactly (:meth:`~pg_torchrl.envs.VectorGymEnv.set_run_state`) keeps the carry valid."""
        if self._carry is None:
            return {"carry": None}
        return {"carry": self._carry.to_dict(), "batch_size": list(self._carry.batch_size),
                "valid": self._carry_valid.clone()}

    def load_state_dict(self, state: dict) -> None:
        if state["carry"] is None:
            self.reset()
            return
        self._carry = TensorDict(state["carry"], batch_size=state["batch_size"])
        self._carry_valid = state["valid"]

    @property
    def carried_steps(self) -> int:
        """Number of real (non-padding) steps held back."""
        return 0 if self._carry_valid is None else int(self._carry_valid.sum())

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if batch.batch_dims != 2:
            raise ValueError(f"FinishedEpisodes expects a [B, T] batch, got batch_size={list(batch.batch_size)}")
        valid = torch.ones(batch.shape, dtype=torch.bool, device=batch.device)
        if self._carry is not None:
            if self._carry.shape[0] != batch.shape[0]:
                raise ValueError(
                    f"batch has {batch.shape[0]} envs but the carried episodes come from {self._carry.shape[0]}"
                )
            self._check_continuity(batch)
            batch = torch.cat([self._carry, batch.exclude(self.mask_key)], dim=1)
            valid = torch.cat([self._carry_valid, valid], dim=1)
        done = batch.get(self.done_key).reshape(batch.shape)
        L = batch.shape[1]
        t = torch.arange(L, device=batch.device).expand(batch.shape)
        # index of the last done step of each row (-1: none)
        last_done = torch.where(done, t, torch.full_like(t, -1)).max(dim=1, keepdim=True).values
        finished = t <= last_done
        batch.set(self.mask_key, finished & valid)

        # carry the tail after each row's last done, trimmed to the longest such tail
        start = int(last_done.min()) + 1
        carry = batch[:, start:].clone()
        carry_valid = (valid & ~finished)[:, start:]
        if self.max_episode_steps is not None and carry_valid.shape[1] > self.max_episode_steps:
            lengths = carry_valid.sum(dim=1)  # the unfinished episode of each row, so far
            if int(lengths.max()) > self.max_episode_steps:
                env = int(lengths.argmax())
                raise EpisodeTooLongError(env, int(lengths[env]), self.max_episode_steps)
        pad = ~carry_valid
        if pad.any():
            carry.set(self.done_key, carry.get(self.done_key) | pad.unsqueeze(-1))
            carry.set(self.terminated_key, carry.get(self.terminated_key) | pad.unsqueeze(-1))
            carry.set(self.reward_key, carry.get(self.reward_key).masked_fill(pad.unsqueeze(-1), 0.0))
        carry = carry.exclude(self.mask_key)
        self._carry, self._carry_valid = (carry, carry_valid) if carry.shape[1] else (None, None)
        return batch


def _not_storage_init(record) -> bool:
    """A ``logging`` filter dropping TorchRL's INFO record "Initialized LazyTensorStorage with ... shape",
    which its logger prints in colour to stdout when a new storage first receives data (torchrl 0.15,
    ``TensorStorage._init``); its other records, warnings included, pass."""
    return not record.getMessage().startswith("Initialized LazyTensorStorage")


class Minibatches:
    """``epochs × num_minibatches`` minibatches of a flat batch, each epoch a pass without replacement
    through one ``ReplayBuffer(LazyTensorStorage, SamplerWithoutReplacement)`` kept across updates (it is
    emptied and refilled, not rebuilt, while the batch size stays the same). With one minibatch, each
    epoch yields the batch itself (no shuffle: the loss is a mean over it). A batch of fewer transitions
    than ``num_minibatches`` (possible when only finished episodes are kept) is split into single
    transitions."""

    def __init__(self, *, epochs: int, num_minibatches: int):
        self.epochs, self.num_minibatches = epochs, num_minibatches
        self._rb: ReplayBuffer | None = None
        self._shape: tuple[int, int] | None = None

    def __call__(self, batch: TensorDictBase) -> Iterator[TensorDictBase]:
        import logging

        batch = batch.reshape(-1)
        n = batch.batch_size.numel()
        if n == 0:
            raise ValueError("minibatches of an empty batch")
        num = min(self.num_minibatches, n)
        if num == 1:  # every minibatch is the whole batch: a mean over it does not depend on the order
            for _ in range(self.epochs):
                yield batch
            return
        size = n // num
        if self._rb is None or self._shape != (n, size):
            self._rb = ReplayBuffer(
                storage=LazyTensorStorage(n, device=batch.device or "cpu"),
                sampler=SamplerWithoutReplacement(drop_last=True),
                batch_size=n,
            )
            self._shape = (n, size)
            torchrl_logger = logging.getLogger("torchrl")
            torchrl_logger.addFilter(_not_storage_init)
            try:  # the first extend initializes the new storage, and TorchRL logs that
                self._rb.extend(batch)
            finally:
                torchrl_logger.removeFilter(_not_storage_init)
        else:
            self._rb.empty()
            self._rb.extend(batch)
        for _ in range(self.epochs):
            epoch = self._rb.sample()  # the whole batch in a random order: one pass without replacement
            # one split of it (views) is much cheaper than one buffer sample per minibatch, and cheaper than
            # `num` slicings; a short last piece (n not a multiple of num) is dropped, as drop_last does
            yield from epoch.split(size)[:num]

