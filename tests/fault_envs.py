"""Envs that fail the way the world does, registered as a user registers their own (``env.id:
fault_envs:Flaky-v0``): one that raises from its own code once a switch is set, one whose episodes never end.

The switch is an environment variable, read at every step, so a test sets it from outside the code under test
and removes it to "fix" the env before resuming; or the env's own kwargs (``env.kwargs.raise_at``,
``env.kwargs.home_pid``), which reach worker processes and Ray actors with the env's factory whatever
environment they were started with.
"""
from __future__ import annotations

import os
import time

import gymnasium as gym
import numpy as np

RAISE_AT = "PG_TORCHRL_FAULT_RAISE_AT"  # the env raises at this (per-env) step count, once set


class EnvBug(RuntimeError):
    """The user's own bug, as their env raises it."""


class Flaky(gym.Env):
    """A random walk on [-1, 1] (action 1 right, 0 left; reward 1 for each step inside, the episode ends when it
    leaves) that raises :class:`EnvBug` from :meth:`_physics` at its ``raise_at``-th step (else
    ``$PG_TORCHRL_FAULT_RAISE_AT``). While it is built in any process but ``home_pid`` (the training process:
    its env builds, its workers' do not), :meth:`_load_assets` raises :class:`EnvBug` (``away="raise"``) or
    takes a minute (``away="hang"``)."""

    def __init__(self, raise_at: int | None = None, home_pid: int | None = None, away: str = "raise"):
        self.observation_space = gym.spaces.Box(-2.0, 2.0, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.x, self.steps, self.raise_at = 0.0, 0, raise_at
        if home_pid is not None and os.getpid() != home_pid:
            self._load_assets(away)

    def _load_assets(self, away: str) -> None:
        if away == "hang":
            time.sleep(60)
        raise EnvBug(f"the assets are not there in process {os.getpid()}")

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-0.1, 0.1))
        return self._obs(), {}

    def step(self, action):
        self.steps += 1
        self._physics(int(action))
        terminated = abs(self.x) > 1.0
        return self._obs(), 1.0, terminated, False, {}

    def _physics(self, action: int) -> None:
        limit = self.raise_at if self.raise_at is not None else os.environ.get(RAISE_AT)
        if limit is not None and self.steps >= int(limit):
            raise EnvBug(f"the physics diverged at step {self.steps}")
        self.x += 0.1 * (1 if action == 1 else -1) + float(self.np_random.normal(0.0, 0.05))

    def _obs(self) -> np.ndarray:
        return np.array([self.x, 1.0], dtype=np.float32)


class Endless(gym.Env):
    """A bandit whose episodes never end: no termination and no time limit (registered without one)."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.ones(1, np.float32), {}

    def step(self, action):
        return np.ones(1, np.float32), float(action), False, False, {}


gym.register("Flaky-v0", entry_point=Flaky, max_episode_steps=100)
gym.register("Endless-v0", entry_point=Endless, max_episode_steps=None)
