"""``make_env``: a run's batched env on any backend, with the transforms it needs."""
from __future__ import annotations

import functools
import os

import torch
from torchrl.data import Bounded
from torchrl.envs import Compose, EnvBase, ObservationNorm, Transform, TransformedEnv

from pg_torchrl._checks import check_bool, check_int
from pg_torchrl.envs.envpool import EnvpoolEnv, check_envpool_id
from pg_torchrl.envs.fused import FiniteCheck, can_fuse
from pg_torchrl.envs.vector import CLIP_ACTIONS, VectorGymEnv, check_env_id, make_vector_env

__all__ = ["ClipAction", "BACKENDS", "make_env", "add_run_transforms", "fit_obs_norm"]


class ClipAction(Transform):
    """The env receives ``"action"`` clipped to the action spec's box, ``clamp(a, low, high)``; the
    tensordict the collector stores keeps the unclipped sample (an inverse transform works on a copy)."""

    def __init__(self):
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=["action"], out_keys_inv=["action"])

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        space = self.parent.base_env.action_spec.space
        return torch.maximum(torch.minimum(action, space.high.to(action)), space.low.to(action))


BACKENDS = ("vector", "serial", "parallel", "gym", "envpool")


def make_env(
    env_id: str,
    num_envs: int = 8,
    *,
    seed: int | None = None,
    obs_norm: ObservationNorm | None = None,
    reward_shaping: Transform | None = None,
    reward_norm: Transform | None = None,
    backend: str = "vector",
    device: str | torch.device = "cpu",
    clip_actions: bool = CLIP_ACTIONS,
    gym_kwargs: dict | None = None,
    check_finite: bool = True,
) -> EnvBase:
    """``num_envs`` copies of ``env_id`` (``gymnasium.make(env_id, **gym_kwargs)``; gymnasium's
    ``module:EnvId`` form imports ``module`` first) stepped together, wrapped in a ``TransformedEnv`` with
    ``reward_shaping`` (e.g. :class:`~pg_torchrl.envs.shaping.PotentialShaping`, on raw observations), then
    ``reward_norm`` (e.g. :class:`~pg_torchrl.envs.reward_norm.RewardNormalization`) and then ``obs_norm`` when
    given (share one ``ObservationNorm``'s statistics between training and evaluation envs). ``"episode_reward"`` is always the true, unshaped return.

    ``backend`` (how the envs are batched; measured by ``python -m benchmarks.breakdown backends``):

    - ``"vector"`` (default, the fastest here): :class:`VectorGymEnv`, gymnasium's vector env in this
      process — numpy-vectorized for CartPole.
    - ``"serial"``: TorchRL's ``SerialEnv`` of ``GymEnv``s, stepped one after another in this process.
    - ``"parallel"``: TorchRL's ``ParallelEnv``, one subprocess per env.
    - ``"gym"``: TorchRL's ``GymEnv(env_id, num_envs=...)``, gymnasium's async vector env in subprocesses.
    - ``"envpool"``: :class:`EnvpoolEnv`, TorchRL's ``MultiThreadedEnv`` over envpool's C++ thread pool (the
      ``envpool`` extra; the ids envpool has: classic control, MuJoCo), one thread per env up to the cores.

    The last four get ``StepCounter`` and ``RewardSum`` to provide ``"step_count"`` and
    ``"episode_reward"`` as :class:`VectorGymEnv` does.

    ``clip_actions`` (Box actions; default True, :data:`~pg_torchrl.envs.vector.CLIP_ACTIONS`): the env
    receives the action clipped to its box, on every backend (:class:`VectorGymEnv`'s and :class:`EnvpoolEnv`'s own clip, :class:`ClipAction` on
    TorchRL's); the batch
    keeps the sample. Otherwise the env receives the sample as it is (gymnasium's classic-control and MuJoCo
    envs then apply their own bounds, but MountainCarContinuous and MuJoCo charge their action cost on the
    unclipped value).

    On ``"vector"`` the transforms run inside :class:`VectorGymEnv`'s step on the whole numpy batch (the same
    arithmetic on the same statistics, :mod:`~pg_torchrl.envs.fused`) when each has a numpy twin; otherwise,
    and on the other backends, as TorchRL transforms.

    ``check_finite`` (default on): a NaN or infinite observation or reward raises
    :class:`~pg_torchrl.envs.fused.NonFiniteEnvData` naming the key, the env index, the step and ``env_id``,
    before any transform or the policy sees it (VectorGymEnv's own vectorized check; :class:`FiniteCheck`,
    first, on the other backends).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    check_env_id(env_id)
    check_int("num_envs", num_envs, low=1)
    check_bool("clip_actions", clip_actions)
    gym_kwargs = dict(gym_kwargs or {})
    if backend == "vector":
        given = [t for t in (reward_shaping, reward_norm, obs_norm) if t is not None]
        fused = all(can_fuse(t) for t in given)
        env: EnvBase = VectorGymEnv(make_vector_env(env_id, num_envs, **gym_kwargs), device=device,
                                    clip_actions=clip_actions, transforms=given if fused else (),
                                    check_finite=check_finite, env_id=env_id)
        if fused:
            if seed is not None:
                env.set_seed(seed)
            return env
    elif backend == "envpool":
        check_envpool_id(env_id)
        threads = min(num_envs, os.cpu_count() or 1)
        env = EnvpoolEnv(num_envs, env_id, device=device, create_env_kwargs={"num_threads": threads, **gym_kwargs})
        env.clip_actions = clip_actions
    else:
        from torchrl.envs import GymEnv, ParallelEnv, SerialEnv

        if backend == "gym":
            env = GymEnv(env_id, num_envs=num_envs, device=device, categorical_action_encoding=True, **gym_kwargs)
        else:
            batched = SerialEnv if backend == "serial" else ParallelEnv
            env = batched(num_envs, functools.partial(GymEnv, env_id, device=device, categorical_action_encoding=True,
                                                      **gym_kwargs))
    own_clip = backend in ("vector", "envpool")  # VectorGymEnv and EnvpoolEnv clip in their own step
    env = add_run_transforms(env, reward_shaping=reward_shaping, reward_norm=reward_norm, obs_norm=obs_norm,
                             clip_actions=clip_actions and not own_clip,
                             check_finite=check_finite and backend != "vector", env_id=env_id)
    if seed is not None:
        env.set_seed(seed)
    return env


def add_run_transforms(env: EnvBase, *, reward_shaping: Transform | None = None, reward_norm: Transform | None = None,
                       obs_norm: Transform | None = None, clip_actions: bool = CLIP_ACTIONS, check_finite: bool = True,
                       env_id: str | None = None) -> EnvBase:
    """``env`` with what a run needs of it, as a ``TransformedEnv`` when anything is added: ``StepCounter``
    and ``RewardSum`` when it does not write ``"step_count"`` / ``"episode_reward"`` itself (so
    ``"episode_reward"`` is the true return), :class:`FiniteCheck` when ``check_finite`` (on the raw data,
    naming ``env_id``), :class:`ClipAction` when ``clip_actions`` and its actions are a bounded box, then
    ``reward_shaping``, ``reward_norm`` and ``obs_norm`` in that order. Any TorchRL ``EnvBase`` with an
    ``"observation"`` key serves."""
    from torchrl.envs import RewardSum, StepCounter

    keys = env.observation_spec.keys()
    transforms = [t() for key, t in (("step_count", StepCounter), ("episode_reward", RewardSum)) if key not in keys]
    if check_finite:
        transforms.append(FiniteCheck(env_id))
    if clip_actions and isinstance(env.action_spec, Bounded):
        transforms.append(ClipAction())
    if reward_shaping is not None:  # after RewardSum: "episode_reward" stays the true return
        transforms.append(reward_shaping)
    if reward_norm is not None:  # e.g. pg_torchrl.envs.RewardNormalization, on the (shaped) reward
        transforms.append(reward_norm)
    if obs_norm is not None:
        transforms.append(obs_norm)
    return TransformedEnv(env, Compose(*transforms)) if transforms else env


def fit_obs_norm(env: str | EnvBase, *, num_envs: int = 8, steps: int = 200, seed: int = 0,
                 gym_kwargs: dict | None = None) -> ObservationNorm:
    """An ``ObservationNorm`` with loc/scale estimated from ``steps`` random-policy steps of a batched env: a
    gymnasium id (``num_envs`` copies, seeded with ``seed``) or a TorchRL ``EnvBase``."""
    made = isinstance(env, str)
    if made:
        env = make_env(env, num_envs, seed=seed, gym_kwargs=gym_kwargs)
    obs = env.rollout(steps, break_when_any_done=False).get("observation")
    obs = obs.reshape(-1, obs.shape[-1])
    loc, scale = obs.mean(0), obs.std(0).clamp_min(1e-3)
    if made:
        env.close()
    return ObservationNorm(loc=loc, scale=scale, in_keys=["observation"], standard_normal=True)
