"""Every reach into a private attribute of TorchRL or gymnasium, in one place, each pinned by a test
(``tests/test_compat.py``): when a release renames one, that test names it.

- ``EnvBase.__dict__["_compiled_step_and_maybe_reset"]``, ``_torchrl_native_autoreset``,
  ``_post_step_mdp_hooks`` (torchrl 0.15): when any is set, :class:`~pg_torchrl.envs.VectorGymEnv` falls back
  to the stock ``step_and_maybe_reset`` (:func:`generic_step_needed`).
- ``MultiThreadedEnv._env`` (the envpool pool), ``_make_specs``, ``_get_action_spec``, ``_get_output_spec``,
  ``_get_reward_spec``, ``_get_done_spec``: what :class:`~pg_torchrl.envs.EnvpoolEnv` overrides or calls.
- gymnasium's ``CartPoleVectorEnv.state`` / ``steps`` / ``prev_done`` / ``steps_beyond_terminated`` and its
  ``low`` / ``high`` bounds (:class:`MaskedResetCartPoleVectorEnv`), and ``MujocoEnv._np_random``
  (:func:`set_np_random`).
- gymnasium's ``SyncVectorEnv.envs``, ``_env_obs``, ``_observations``, ``_rewards``, ``_terminations``,
  ``_truncations``, ``_autoreset_envs`` (:func:`sync_vector_step`, its step without the infos).
- tensordict's ``TensorDict._new_unsafe`` (:func:`new_tensordict`, a TensorDict without per-entry checks).
- torch's ``nn.Module._buffers`` (:func:`module_buffers`: the fused normalizations read their transform's
  statistics there each step).
- TorchRL's ``CSVLogger.experiment.files`` (one open file per scalar; :func:`flush_logger`).
"""
from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from tensordict import TensorDict

__all__ = ["MaskedResetCartPoleVectorEnv", "generic_step_needed", "lean_steppable", "sync_vector_step",
           "new_tensordict", "module_buffers", "envpool_pool", "set_np_random", "flush_logger"]


class MaskedResetCartPoleVectorEnv(CartPoleVectorEnv):
    """``CartPoleVectorEnv`` with ``reset(options={"reset_mask": m})`` resetting only the envs in ``m``.

    The parent only autoresets on the step after a done (``NEXT_STEP``). Resetting the done envs here
    clears their pending autoreset, so when every done env is reset before the next step (as TorchRL
    does) the dynamics and start-state distribution are exactly the parent's.
    """

    metadata = {**CartPoleVectorEnv.metadata, "autoreset_mode": AutoresetMode.DISABLED}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        mask = None if options is None else options.get("reset_mask")
        if mask is None or seed is not None:
            return super().reset(seed=seed, options=options)
        mask = np.asarray(mask, dtype=bool)
        self.state[:, mask] = self.np_random.uniform(low=self.low, high=self.high, size=(4, int(mask.sum())))
        self.steps[mask] = 0
        self.prev_done[mask] = False
        self.steps_beyond_terminated = None
        return self.state.T.astype(np.float32), {}


def generic_step_needed(env) -> bool:
    """Whether TorchRL has armed ``env`` for its own ``step_and_maybe_reset`` (compiled, native autoreset,
    post-step hooks): then a fast override must defer to it."""
    d = env.__dict__
    return bool(d.get("_compiled_step_and_maybe_reset") or d.get("_torchrl_native_autoreset")
                or env._post_step_mdp_hooks is not None)


def lean_steppable(vec_env) -> bool:
    """Whether :func:`sync_vector_step` may step ``vec_env``: a ``SyncVectorEnv`` itself (not a subclass, which
    may override its step), autoreset disabled, Box observations."""
    return (type(vec_env) is SyncVectorEnv and vec_env.autoreset_mode == AutoresetMode.DISABLED
            and isinstance(vec_env.single_observation_space, gym.spaces.Box))


def sync_vector_step(vec: SyncVectorEnv, actions: np.ndarray):
    """``SyncVectorEnv.step`` (autoreset disabled, Box observations: :func:`lean_steppable`) without merging
    the sub-envs' infos, which :class:`~pg_torchrl.envs.VectorGymEnv` drops: each sub-env steps on its row of
    ``actions``, the vector env's buffers and pending-reset flags are updated as its own step updates them,
    and fresh copies of the observations, rewards, ``terminated`` and ``truncated`` are returned."""
    if vec._autoreset_envs.any():  # SyncVectorEnv.step asserts this: a done sub-env is reset before it steps
        raise RuntimeError(f"sub-envs {np.flatnonzero(vec._autoreset_envs).tolist()} are done and were not reset "
                           "before this step (reset them with reset(options={'reset_mask': mask}))")
    env_obs, rewards, terminated, truncated = vec._env_obs, vec._rewards, vec._terminations, vec._truncations
    for i, env in enumerate(vec.envs):
        env_obs[i], rewards[i], terminated[i], truncated[i], _ = env.step(actions[i])
    obs = np.stack(env_obs, axis=0, out=vec._observations)  # gymnasium's concatenate() for a Box space
    vec._autoreset_envs = np.logical_or(terminated, truncated)
    return obs.copy(), rewards.copy(), terminated.copy(), truncated.copy()


def new_tensordict(entries: dict[str, torch.Tensor], batch_size: torch.Size, device: torch.device) -> TensorDict:
    """``TensorDict(entries, batch_size, device)`` without its per-entry checks and copies: for flat
    ``entries`` of tensors already on ``device`` whose leading dims are ``batch_size`` (the caller's promise)."""
    return TensorDict._new_unsafe(entries, batch_size, device, nested=False)


def module_buffers(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    """``module``'s buffers by name, the dict ``register_buffer``, assignment and ``Module.to`` write (a plain
    dict lookup, where ``getattr`` goes through ``nn.Module.__getattr__``)."""
    return module._buffers


def envpool_pool(env) -> Any:
    """The envpool pool a TorchRL ``MultiThreadedEnv`` steps (its ``_env``)."""
    return env._env


def set_np_random(env, rng: np.random.Generator) -> None:
    """Put a saved generator back into a gymnasium env without reseeding it (``np_random``'s setter would
    work too, but the MuJoCo envs read ``_np_random``)."""
    env.unwrapped._np_random = rng


def flush_logger(logger) -> None:
    """Flush what a TorchRL logger has buffered: the CSV logger's open files, TensorBoard's writer."""
    experiment = getattr(logger, "experiment", None)
    for f in getattr(experiment, "files", {}).values():  # TorchRL's CSV logger: one open file a scalar
        f.flush()
    if hasattr(experiment, "flush"):  # TensorBoard's SummaryWriter
        experiment.flush()
