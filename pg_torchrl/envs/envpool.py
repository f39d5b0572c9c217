"""envpool's C++ thread pool through TorchRL's ``MultiThreadedEnv``, with :class:`~pg_torchrl.envs.VectorGymEnv`'s
semantics (the ``envpool`` extra)."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, MultiThreadedEnv

from pg_torchrl.envs.compat import envpool_pool
from pg_torchrl.envs.vector import CLIP_ACTIONS

__all__ = ["EnvpoolEnv", "check_envpool_id"]


class EnvpoolEnv(MultiThreadedEnv):
    """TorchRL's ``MultiThreadedEnv`` (envpool's C++ thread pool) with :class:`VectorGymEnv`'s semantics.

    What it changes in ``MultiThreadedEnv`` (torchrl 0.15), and why:

    - Explicit resets. envpool resets a finished env on its *next* step, which returns the new episode's first
      observation with reward 0 and ignores the action; ``MultiThreadedEnv.step_and_maybe_reset`` keeps that
      step as a transition (from the final observation, with done cleared), so a batch holds one step per
      episode that no policy took. Here ``EnvBase.step_and_maybe_reset`` resets the done envs through
      ``envpool.reset(env_ids)``, as for any batched env: every transition is a real step and the root after a
      done holds the new episode's first observation.
    - Specs built with gymnasium: ``MultiThreadedEnv`` builds them under ``set_gym_backend("gym")``, which
      needs the legacy ``gym`` package (``ModuleNotFoundError: No module named 'gym'`` without it), while
      envpool 1.2 hands out gymnasium spaces.
    - Shapes and dtypes as :class:`VectorGymEnv`: ``"reward"``, ``"done"``, ``"terminated"`` and
      ``"truncated"`` ``[N, 1]`` (``MultiThreadedEnv``: ``[N]``), float32 observations (envpool's MuJoCo
      envs return float64), continuous actions clipped to the box before the env sees them (unless
      ``clip_actions`` is off).
    - Flat observations without ``treevalue``: ``MultiThreadedEnv``'s reset imports it (``No module named
      'treevalue'``), and envpool 1.2 does not install it; the ids served here all have one flat
      ``"observation"``.

    ``terminated`` / ``truncated`` are envpool's (the time limit is envpool's ``max_episode_steps``, the same
    as gymnasium's registered one for the ids it shares). Seeding rebuilds the pool (envpool takes its seed
    at construction only); sub-env ``i`` gets envpool's seed ``seed + i``.
    """

    clip_actions = CLIP_ACTIONS  # continuous actions reach envpool clipped to the box (make_env sets it per policy)

    def _make_specs(self, env) -> None:
        from torchrl.envs.libs.gym import set_gym_backend

        with set_gym_backend("gymnasium"):
            action_spec = self._get_action_spec()
            output_spec = self._get_output_spec()
        # float32 actions (as the policies give them): cast to envpool's dtype in _step
        self.action_spec = action_spec.to(torch.float32) if action_spec.dtype == torch.float64 else action_spec
        obs = output_spec["full_observation_spec"]
        for key in list(obs.keys()):
            if obs[key].dtype == torch.float64:
                obs[key] = obs[key].to(torch.float32)
        self.observation_spec = obs
        self.reward_spec = output_spec["full_reward_spec"]
        self.done_spec = output_spec["full_done_spec"]
        space = envpool_pool(self).spec.action_space
        self._bounds = None if isinstance(space, gym.spaces.Discrete) else (space.low, space.high, space.dtype)

    def _get_reward_spec(self):
        return Unbounded(device=self.device, shape=(*self.batch_size, 1), dtype=torch.float32)

    def _get_done_spec(self):
        flag = Categorical(2, device=self.device, shape=(*self.batch_size, 1), dtype=torch.bool)
        return Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=self.batch_size,
                         device=self.device)

    def _obs(self, obs: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(obs, dtype=torch.float32, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:
            obs, _ = envpool_pool(self).reset()
            self.obs = TensorDict({"observation": self._obs(obs)}, self.batch_size, device=self.device)
        else:  # the done envs only; the others keep their current observation
            rows = mask.reshape(-1).cpu().numpy()
            obs, _ = envpool_pool(self).reset(np.flatnonzero(rows))
            self.obs.get("observation")[torch.as_tensor(rows)] = self._obs(obs)
        out = self.obs.clone()
        out.update(self.full_done_spec.zero())
        self.is_closed = False
        return out

    @torch.no_grad()
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key).detach().cpu().numpy()
        if self._bounds is not None:
            low, high, dtype = self._bounds
            action = (np.clip(action, low, high) if self.clip_actions else action).astype(dtype, copy=False)
        obs, reward, terminated, truncated, _ = envpool_pool(self).step(action)
        flags = {k: torch.as_tensor(v, dtype=torch.bool).reshape(-1, 1)
                 for k, v in (("terminated", terminated), ("truncated", truncated))}
        out = TensorDict(
            {"observation": self._obs(obs),
             "reward": torch.as_tensor(reward, dtype=torch.float32).reshape(-1, 1),
             "done": flags["terminated"] | flags["truncated"], **flags},
            batch_size=self.batch_size, device=self.device,
        )
        self.obs = out.select("observation")
        return out

    def step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        return EnvBase.step_and_maybe_reset(self, tensordict)


def check_envpool_id(env_id: str) -> None:
    """Raise a ValueError naming ``env_id`` if envpool lacks it (or an ImportError if envpool is missing)."""
    try:
        import envpool
    except ImportError:
        raise ImportError("env.backend='envpool' needs the envpool package: "
                          "pip install -c constraints.txt -e '.[envpool]'") from None
    known = envpool.list_all_envs()
    if env_id not in known:
        close = sorted(k for k in known if k.split("-")[0].lower() == env_id.split("-")[0].lower())
        hint = f"; it has {close}" if close else ""
        raise ValueError(f"envpool has no env {env_id!r}{hint} (env.backend='vector' serves every gymnasium id)")
