"""Return-based reward normalization (Stable-Baselines3's ``VecNormalize(norm_reward=True)``) as a TorchRL
``Transform``, for the training env only.

Per sub-env ``i`` it keeps the running discounted return of the episode in progress, and over all envs
and steps the running variance of those returns:

    (1) Rᵢ ← γ Rᵢ + rᵢ                                   (before the step's reward is scaled)
    (2) Var[R] updated with the B values Rᵢ of this step (:mod:`~pg_torchrl.envs.running_stats`; count starts at ε_count = 1e-4)
    (3) r̃ᵢ = clip(rᵢ / √(Var[R] + ε), −c, c)
    (4) Rᵢ ← 0 where the step ended the episode (done)

The scale is the std of the discounted return, not of the reward: it keeps the critic's targets of order 1
whatever the reward's scale and the horizon, and leaves the reward's sign and zero where they are (no mean
is subtracted). γ is the estimator's. Evaluation never sees it (the true return is what it reports), and
``"episode_reward"`` stays the true, unscaled return. The statistics are buffers: they travel in the
transform's ``state_dict``, hence in the checkpoint, and a resumed run continues them exactly.

When the envs run in worker processes, the statistics would live (and be lost) there: the trainer then
applies the same transform to each collected batch in the training process instead
(:meth:`RewardNormalization.apply_to_batch`, step by step along time), which gives the rewards the
transform gives inside one env of all the workers' envs together.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import Transform

from pg_torchrl._checks import check_int, check_number
from pg_torchrl.envs.running_stats import update_moments_
from pg_torchrl.value.functional import check_gamma

__all__ = ["RewardNormalization"]


class RewardNormalization(Transform):
    """Scale ``"reward"`` by the running std of the discounted return (eqs. 1–4), clipped to ``±clip``.

    Args:
        gamma: the discount of the return whose std scales the reward (the estimator's γ).
        num_envs: the batch size of the env it wraps (one running return per sub-env).
        clip: ``c`` (default 10, SB3's ``clip_reward``).
        epsilon: ``ε`` (default 1e-8, SB3's).
        reward_key, done_key: the keys read.
    """

    def __init__(self, *, gamma: float, num_envs: int, clip: float = 10.0, epsilon: float = 1e-8,
                 reward_key="reward", done_key="done"):
        super().__init__(in_keys=[reward_key], out_keys=[reward_key])
        check_gamma(gamma)
        check_number("clip", clip, low=0, low_open=True)
        check_number("epsilon", epsilon, low=0, low_open=True)
        check_int("num_envs", num_envs, low=1)
        self.gamma, self.clip, self.epsilon = float(gamma), float(clip), float(epsilon)
        self.reward_key, self.done_key = reward_key, done_key
        # float64 statistics, as SB3's RunningMeanStd; the count starts at 1e-4 as SB3's does
        self.register_buffer("returns", torch.zeros(num_envs, dtype=torch.float64))
        self.register_buffer("mean", torch.zeros((), dtype=torch.float64))
        self.register_buffer("var", torch.ones((), dtype=torch.float64))
        self.register_buffer("count", torch.full((), 1e-4, dtype=torch.float64))

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        reward = next_tensordict.get(self.reward_key)
        r = reward.reshape(-1).to(torch.float64)
        if r.numel() != self.returns.numel():
            raise ValueError(f"RewardNormalization was built for {self.returns.numel()} envs, the reward has "
                             f"{r.numel()} entries")
        self.returns.mul_(self.gamma).add_(r)  # eq. (1)
        update_moments_(self.mean, self.var, self.count, self.returns)  # eq. (2)
        scaled = (r / (self.var + self.epsilon).sqrt()).clamp(-self.clip, self.clip)  # eq. (3)
        next_tensordict.set(self.reward_key, scaled.to(reward.dtype).reshape(reward.shape))
        done = next_tensordict.get(self.done_key).reshape(-1)
        self.returns.masked_fill_(done, 0.0)  # eq. (4)
        return next_tensordict

    def apply_to_batch(self, batch: TensorDictBase) -> TensorDictBase:
        """Eqs. (1)–(4) on a collected batch ``[B, T]`` (B = the ``num_envs`` it was built for), time step by
        time step, in place on ``("next", reward_key)``: the same rewards and statistics as the transform
        inside the env that collected it. Usable as a collector's ``postproc``."""
        if batch.batch_dims != 2:
            raise ValueError(f"apply_to_batch expects a [B, T] batch, got batch_size={list(batch.batch_size)}")
        key = ("next", self.reward_key)
        reward, done = batch.get(key), batch.get(("next", self.done_key))
        scaled = torch.empty_like(reward)
        for t in range(batch.shape[1]):
            step = TensorDict({self.reward_key: reward[:, t], self.done_key: done[:, t]}, batch_size=batch.shape[:1])
            scaled[:, t] = self._step(None, step).get(self.reward_key)
        batch.set(key, scaled)
        return batch

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset
