"""Evaluation: the deterministic policy's true return, and the history a learning curve plots."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from tensordict.nn import ProbabilisticTensorDictSequential
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

__all__ = ["evaluate", "History"]


@torch.no_grad()
def evaluate(actor: ProbabilisticTensorDictSequential, env: EnvBase, *, seed: int | None = None,
             max_steps: int = 100_000) -> np.ndarray:
    """The true return of the first episode of each of ``env``'s sub-envs under the deterministic policy
    (mode / mean action). Returns one return per sub-env. With ``seed``, the envs are reseeded first, so the
    result is a function of the weights alone: the same parameters give the same returns however often and
    whenever they are evaluated."""
    if seed is not None:
        env.set_seed(seed)
    param = next(actor.parameters(), None)
    device = env.device if param is None else param.device  # e.g. the policy on the GPU, the envs on the CPU
    n = env.batch_size[0]
    returns = torch.zeros(n, device=env.device)
    finished = torch.zeros(n, dtype=torch.bool, device=env.device)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.reset()
        for _ in range(max_steps):
            td = actor(td) if device == env.device else actor(td.to(device)).to(env.device)
            td, next_td = env.step_and_maybe_reset(td)
            reward = td.get(("next", "reward")).reshape(n)
            returns += torch.where(finished, torch.zeros_like(reward), reward)
            finished |= td.get(("next", "done")).reshape(n)
            if finished.all():
                break
            td = next_td
    return returns.cpu().numpy()


@dataclass
class History:
    """What the learning curve plots: env steps against training and evaluation returns."""

    frames: list[int] = field(default_factory=list)
    train_return: list[float] = field(default_factory=list)
    eval_frames: list[int] = field(default_factory=list)
    eval_return: list[float] = field(default_factory=list)
    eval_std: list[float] = field(default_factory=list)
    eval_seconds: list[float] = field(default_factory=list)  # training wall-clock at each evaluation

    def record_batch(self, frames: int, train_return: float) -> None:
        self.frames.append(frames)
        self.train_return.append(train_return)

    def record_eval(self, frames: int, mean: float, std: float, seconds: float) -> None:
        self.eval_frames.append(frames)
        self.eval_return.append(mean)
        self.eval_std.append(std)
        self.eval_seconds.append(seconds)

    def seconds_to(self, threshold: float) -> float | None:
        """Training wall-clock (collection and updates; evaluations excluded) at the first evaluation whose
        mean return is ≥ ``threshold`` (None: never, or not known: a run resumed from a checkpoint that did
        not record training time)."""
        t = next((t for t, r in zip(self.eval_seconds, self.eval_return) if r >= threshold), None)
        return None if t is None or math.isnan(t) else t

    def first_reach(self, threshold: float) -> int | None:
        """Env steps at the first evaluation whose mean return is ≥ ``threshold`` (None: never)."""
        return next((f for f, r in zip(self.eval_frames, self.eval_return) if r >= threshold), None)
