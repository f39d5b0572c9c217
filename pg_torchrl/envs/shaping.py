"""Potential-based reward shaping as a TorchRL ``Transform`` (for sparse-reward tasks like MountainCar).

    r'ₜ = rₜ + γ Φ(s'ₜ) − Φ(sₜ)                     (Ng, Harada & Russell 1999)

Along an episode the shaping terms telescope: Σₜ γᵗ r'ₜ = Σₜ γᵗ rₜ + γᵀ Φ(s_T) − Φ(s₀). With Φ := 0 at
terminal states (``zero_at_termination``, the default) an episode that terminates changes its return by
−Φ(s₀), a constant of the start state, so the optimal policy is unchanged; an episode cut by the time
limit keeps the γᵀ Φ(s_T) term (the task goes on past the cut, and a critic bootstraps there). Only the training reward is shaped:
``"episode_reward"`` (written by :class:`~pg_torchrl.envs.VectorGymEnv` before any transform) and the
evaluation env keep the true return.

Potentials for MountainCar (observation = (position x, velocity v)); its dynamics are
``v ← v + 0.001·a − 0.0025·cos(3x)``, so the mechanical energy per unit mass is
``E(x, v) = (0.0025/3)·sin(3x) + ½v²``:

- ``"height"``: Φ = scale · (sin(3x) + 1) / 2, the hill's shape, 0 at the valley floor;
- ``"energy"``: Φ = scale · (E(x, v) − E_min) / (E_goal − E_min), 0 at rest in the valley, 1 at rest at the
  goal.

Both are ≥ 0: with γ < 1 the shaping adds −(1 − γ)Φ(s) each step, and a potential that is negative in the
valley would pay the agent for staying there.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.envs import Transform

from pg_torchrl.value.functional import check_gamma

__all__ = ["PotentialShaping", "POTENTIALS", "make_potential"]

_G = 0.0025  # MountainCar's gravity term
_E_MIN = -_G / 3  # at rest at the valley floor, sin(3x) = −1
_E_GOAL = _G / 3 * math.sin(3 * 0.5)  # at rest at the goal position x = 0.5


def height_potential(obs: Tensor) -> Tensor:
    return (torch.sin(3 * obs[..., :1]) + 1) / 2


def energy_potential(obs: Tensor) -> Tensor:
    x, v = obs[..., :1], obs[..., 1:2]
    return (_G / 3 * torch.sin(3 * x) + 0.5 * v**2 - _E_MIN) / (_E_GOAL - _E_MIN)


POTENTIALS: dict[str, Callable[[Tensor], Tensor]] = {"height": height_potential, "energy": energy_potential}


def make_potential(name: str, scale: float = 1.0) -> Callable[[Tensor], Tensor]:
    if name not in POTENTIALS:
        raise ValueError(f"potential must be one of {sorted(POTENTIALS)}, got {name!r}")
    base = POTENTIALS[name]
    return lambda obs: scale * base(obs)


class PotentialShaping(Transform):
    """``reward ← reward + γ Φ(s') − Φ(s)`` on every step (place it before any observation transform, so Φ
    sees raw observations).

    Args:
        potential: ``Φ``, a function of the observation ``[..., obs_dim] → [..., 1]``, e.g.
            ``make_potential("energy", scale=10.0)``.
        gamma: the discount of the objective being trained (the estimator's γ).
        zero_at_termination: Φ(s') := 0 when the step terminated (keeps the optimal policy unchanged).
        observation_key, reward_key: the keys read and written.
    """

    def __init__(self, potential: Callable[[Tensor], Tensor], *, gamma: float, zero_at_termination: bool = True,
                 observation_key="observation", reward_key="reward"):
        super().__init__(in_keys=[reward_key], out_keys=[reward_key])
        check_gamma(gamma)
        self.potential, self.gamma = potential, float(gamma)
        self.zero_at_termination = zero_at_termination
        self.observation_key, self.reward_key = observation_key, reward_key
        self._phi: Tensor | None = None  # Φ of the raw observation each env shows now

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        # Φ(s) of the raw observation this transform saw last (the root's may be normalized by a later
        # transform); the root's when it has seen none
        phi = self._phi if self._phi is not None else self.potential(tensordict.get(self.observation_key))
        phi_next = self.potential(next_tensordict.get(self.observation_key))
        self._phi = phi_next  # Φ(s) of the next step (rows that reset get theirs in _reset)
        if self.zero_at_termination:
            terminated = next_tensordict.get("terminated", None)
            if terminated is not None:
                phi_next = phi_next.masked_fill(terminated.reshape(phi_next.shape), 0.0)
        reward = next_tensordict.get(self.reward_key)
        next_tensordict.set(self.reward_key, reward + (self.gamma * phi_next - phi).to(reward.dtype).reshape(reward.shape))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        phi = self.potential(tensordict_reset.get(self.observation_key))  # raw: before any observation transform
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None or self._phi is None or self._phi.shape != phi.shape:
            self._phi = phi
        else:  # a partial reset: the reset rows start over
            self._phi = torch.where(mask.reshape(phi.shape[0], *[1] * (phi.ndim - 1)), phi, self._phi)
        return tensordict_reset
