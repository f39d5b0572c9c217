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
- TorchRL's ``CSVLogger.experiment.files`` (one open file per scalar; :func:`flush_logger`).
"""
from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv
from gymnasium.vector import AutoresetMode

__all__ = ["MaskedResetCartPoleVectorEnv", "generic_step_needed", "envpool_pool", "set_np_random", "flush_logger"]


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
