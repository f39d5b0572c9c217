"""Monte Carlo return estimators: reward-to-go and full-episode return (the seed's REINFORCE section).

Shapes ``[*B, T]`` tensordicts, time last; kernels in :mod:`pg_torchrl.value.functional`.
"""
from __future__ import annotations

from torch import Tensor
from tensordict import TensorDictBase

from pg_torchrl.value._base import ReturnEstimatorBase
from pg_torchrl.value.functional import _from_episode_start, full_return, n_step_return, reward_to_go


class RewardToGoEstimator(ReturnEstimatorBase):
    """Reward-to-go ``Gₜ = Σ_{k=0}^{T_ep−t−1} γᵏ r_{t+k}``; ``advantage = Gₜ − V(sₜ)`` with a critic.

    Without a critic the sum stops at every episode end and at the batch end (train only on finished
    episodes: :class:`pg_torchrl.data.FinishedEpisodes` holds unfinished ones back). With a critic the
    return is bootstrapped where the episode is cut but not terminated — at a time-limit truncation and at
    the batch end — ``Gₜ = rₜ + γ[(1 − doneₜ) Gₜ₊₁ + (doneₜ ∧ ¬terminatedₜ) V(s'ₜ)]``, and at the last step
    ``G = r + γ (1 − terminated) V(s')``: the n-step return with ``n = ∞`` (TD(1)).

    Bias note: ``Σₜ ∇log π(aₜ|sₜ) Gₜ`` drops the ``γᵗ`` weight of the discounted objective, so for
    ``γ < 1`` it is not an unbiased gradient of ``J(θ) = E[Σₜ γᵗ rₜ]`` (it is the usual, lower-variance
    surrogate); with ``γ = 1`` it is unbiased. :class:`FullReturnEstimator` is unbiased for any ``γ``.

    Keyword Args:
        gamma: discount in ``[0, 1]``.
        value_network: optional critic writing ``"state_value"``; used as baseline and for bootstrapping.

    Writes ``"advantage"`` and ``"value_target"`` (``= Gₜ``), ``[*B, T, 1]``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"next": {"reward": torch.ones(1, 4, 1),
        ...     "done": torch.tensor([[[0], [1], [0], [0]]], dtype=torch.bool),
        ...     "terminated": torch.tensor([[[0], [1], [0], [0]]], dtype=torch.bool)}}, [1, 4])
        >>> RewardToGoEstimator(gamma=0.5)(td)["advantage"].flatten().tolist()
        [1.5, 1.0, 1.5, 1.0]
    """

    def _returns(self, td: TensorDictBase, value: Tensor | None, next_value: Tensor | None):
        reward, done, terminated = self._episode_data(td)
        if next_value is None:
            g = reward_to_go(reward, done, self.gamma, time_dim=self.time_dim)
        else:
            n = reward.shape[self.time_dim]
            g = n_step_return(reward, next_value, done, terminated, self.gamma, n, time_dim=self.time_dim)
        return g, g


class FullReturnEstimator(ReturnEstimatorBase):
    """Full-episode return ``R(τ) = Σₜ γᵗ rₜ`` for every step of the episode; ``advantage = R(τ) − V(sₜ)``
    with a critic.

    ``Σₜ ∇log π(aₜ|sₜ) R(τ)`` is the original REINFORCE estimator: unbiased for any ``γ`` on whole
    episodes, and of higher variance than reward-to-go (rewards earned before ``aₜ`` add noise, not
    signal). An episode that started before the batch counts from the batch's first step, so its steps
    are discounted from there, not from the episode start: for ``γ < 1`` that piece is not the unbiased
    estimator (critic-free training sees only whole episodes through ``FinishedEpisodes``). With a critic, ``R(τ)`` is bootstrapped at
    cuts as in :class:`RewardToGoEstimator`, and ``value_target`` is the reward-to-go (what ``V(sₜ)``
    estimates), not ``R(τ)``.

    Keyword arguments and outputs as :class:`RewardToGoEstimator`.
    """

    def _returns(self, td: TensorDictBase, value: Tensor | None, next_value: Tensor | None):
        reward, done, terminated = self._episode_data(td)
        if next_value is None:
            g = reward_to_go(reward, done, self.gamma, time_dim=self.time_dim)
            return full_return(reward, done, self.gamma, time_dim=self.time_dim), g
        n = reward.shape[self.time_dim]
        g = n_step_return(reward, next_value, done, terminated, self.gamma, n, time_dim=self.time_dim)
        return _from_episode_start(g, done, time_dim=self.time_dim), g
