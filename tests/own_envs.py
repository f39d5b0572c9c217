"""Envs of a user's own, as a user writes them: a gymnasium env registered in its module (trained through
``env.id: own_envs:Corridor-v0``), and a batched TorchRL ``EnvBase`` (given to ``Trainer(cfg, env=...)``)."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase


class Corridor(gym.Env):
    """A corridor of ``length`` cells: action 1 steps right, 0 left; reaching the right end ends the episode
    with reward 1, every other step costs 0.01. The start is drawn from the left half."""

    def __init__(self, length: int = 5):
        self.length = int(length)
        self.observation_space = gym.spaces.Box(0.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.pos = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = int(self.np_random.integers(0, self.length // 2 + 1))
        return self._obs(), {}

    def step(self, action):
        self.pos = max(0, self.pos + (1 if int(action) == 1 else -1))
        terminated = self.pos >= self.length
        return self._obs(), 1.0 if terminated else -0.01, terminated, False, {}

    def _obs(self) -> np.ndarray:
        return np.array([self.pos / self.length, 1.0], dtype=np.float32)


gym.register("Corridor-v0", entry_point=Corridor, max_episode_steps=50)


class TorchCorridor(EnvBase):
    """The same corridor as a batched TorchRL env in torch (no ``"episode_reward"`` or ``"step_count"`` of its
    own: the trainer adds them), time limit 50 steps."""

    def __init__(self, num_envs: int, length: int = 5):
        super().__init__(batch_size=torch.Size([num_envs]))
        self.length = length
        self.observation_spec = Composite(observation=Unbounded((num_envs, 2)), shape=(num_envs,))
        self.action_spec = Categorical(2, shape=(num_envs,), dtype=torch.int64)
        self.reward_spec = Unbounded((num_envs, 1))
        flag = Categorical(2, shape=(num_envs, 1), dtype=torch.bool)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=(num_envs,))
        self.pos = torch.zeros(num_envs, dtype=torch.int64)
        self.steps = torch.zeros(num_envs, dtype=torch.int64)
        self.rng = torch.Generator().manual_seed(0)

    def _obs(self) -> torch.Tensor:
        return torch.stack([self.pos.float() / self.length, torch.ones(self.batch_size)], -1)

    def _reset(self, tensordict=None, **kwargs):
        mask = None if tensordict is None else tensordict.get("_reset", None)
        rows = torch.ones(self.batch_size, dtype=torch.bool) if mask is None else mask.reshape(-1)
        fresh = torch.randint(0, self.length // 2 + 1, self.batch_size, generator=self.rng)
        self.pos = torch.where(rows, fresh, self.pos)
        self.steps = torch.where(rows, torch.zeros_like(self.steps), self.steps)
        zeros = torch.zeros(*self.batch_size, 1, dtype=torch.bool)
        return TensorDict({"observation": self._obs(), "done": zeros, "terminated": zeros.clone(),
                           "truncated": zeros.clone()}, batch_size=self.batch_size)

    def _step(self, tensordict):
        move = tensordict.get("action").reshape(-1) * 2 - 1
        self.pos = (self.pos + move).clamp_min(0)
        self.steps = self.steps + 1
        terminated = (self.pos >= self.length).unsqueeze(-1)
        truncated = (self.steps >= 50).unsqueeze(-1) & ~terminated
        reward = torch.where(terminated, 1.0, -0.01)
        return TensorDict({"observation": self._obs(), "reward": reward, "done": terminated | truncated,
                           "terminated": terminated, "truncated": truncated}, batch_size=self.batch_size)

    def _set_seed(self, seed):
        self.rng.manual_seed(int(seed))


def torch_corridor(num_envs: int, seed: int | None) -> TorchCorridor:
    """The factory ``Trainer(cfg, env=...)`` takes: ``(num_envs, seed) -> EnvBase``."""
    env = TorchCorridor(num_envs)
    if seed is not None:
        env.set_seed(seed)
    return env
