"""A run's parts from its config, or from the user's own env, actor and critic where they are given: the
training, evaluation and worker envs with their transforms, the observation and reward statistics, the
networks."""
from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Optional

import gymnasium as gym
from torchrl.envs import EnvBase, Transform

from pg_torchrl.app.config import ConfigError
from pg_torchrl.envs import (
    PotentialShaping,
    RewardNormalization,
    RunningObsNorm,
    add_run_transforms,
    fit_obs_norm,
    make_env,
    make_potential,
)
from pg_torchrl.models import make_actor, make_actor_critic, make_critic, orthogonal_init_

__all__ = ["Parts", "build_parts", "EnvFactory"]

EnvFactory = Callable[[int, Optional[int]], EnvBase]  # (num_envs, seed) -> a TorchRL env of batch [num_envs]


@dataclass
class Parts:
    env: EnvBase  # training: the config's transforms on top (shaping, reward and observation normalization)
    eval_env: EnvBase  # evaluation: the true reward, frozen observation statistics
    actor: object
    critic: object
    obs_norm: Optional[Transform]  # what the checkpoint saves of the observation statistics
    eval_obs_norm: Optional[Transform]
    reward_norm: Optional[RewardNormalization]
    make_worker_env: Callable[[], EnvBase]  # picklable: a worker's envs (all but reward normalization)


def build_parts(cfg, *, env: EnvFactory | None = None, actor=None, critic=None) -> Parts:
    """Every part the config describes, but ``env`` (a callable ``(num_envs, seed) -> EnvBase``, used for
    training, evaluation and workers instead of ``env.id``), ``actor`` and ``critic`` (TorchRL modules used
    instead of the ``model`` section's networks) where given. A given env gets what the run needs on top
    (:func:`~pg_torchrl.envs.add_run_transforms`: episode return and length, action clipping, the config's
    shaping and normalizations)."""
    e, m = cfg.env, cfg.model
    if env is None and e.id is None:
        raise ConfigError("env.id is null and no env was given: set env.id to a gymnasium id (or module:EnvId), "
                          "or pass Trainer(cfg, env=<callable (num_envs, seed) -> EnvBase>)")
    kwargs = dict(e.kwargs or {})
    base = None if env is None else _own_env(env, e.num_envs, cfg.seed, "env")
    obs_norm = None
    if e.normalize_obs:  # fitted once on random-policy steps, shared with evaluation
        if env is None:
            obs_norm = fit_obs_norm(e.id, seed=cfg.seed, gym_kwargs=kwargs)
        else:
            probe = _own_env(env, 8, cfg.seed, "env")
            obs_norm = fit_obs_norm(probe)
            probe.close()
    if e.running_obs_norm:  # updated by the training env's steps; evaluation reads the same, frozen
        obs_norm = RunningObsNorm(_obs_shape(e.id, kwargs, base), counts=e.obs_norm_counts)
    shaping = None
    if e.shaping != "none":  # the training reward only; evaluation reports the true return
        shaping = PotentialShaping(make_potential(e.shaping, e.shaping_scale), gamma=cfg.estimator.gamma)
    reward_norm = None  # the training reward only, as shaping
    if e.normalize_reward:  # with worker processes: applied to each batch in the training process
        reward_norm = RewardNormalization(gamma=cfg.estimator.gamma, clip=e.reward_clip,
                                          num_envs=e.num_envs * cfg.collector.num_workers)
    clip = m.continuous_distribution != "normal"  # the env gets the sample clipped to its box
    eval_obs_norm = None if obs_norm is None else \
        obs_norm.frozen() if isinstance(obs_norm, RunningObsNorm) else obs_norm.clone()
    if env is None:
        train_env = make_env(e.id, e.num_envs, seed=cfg.seed, obs_norm=obs_norm, reward_shaping=shaping,
                             reward_norm=reward_norm, backend=e.backend, clip_actions=clip, gym_kwargs=kwargs,
                             check_finite=e.check_finite)
        eval_env = make_env(e.id, cfg.eval.episodes, obs_norm=eval_obs_norm, clip_actions=clip,
                            gym_kwargs=kwargs, check_finite=e.check_finite)  # envs: on the CPU
        # a worker's envs: everything of the training env but reward normalization, whose statistics must
        # stay in this process (the checkpoint holds them): it is applied to each batch there instead
        worker = functools.partial(make_env, e.id, e.num_envs, obs_norm=obs_norm, reward_shaping=shaping,
                                   backend=e.backend, clip_actions=clip, gym_kwargs=kwargs,
                                   check_finite=e.check_finite)
    else:
        train_env = add_run_transforms(base, reward_shaping=shaping, reward_norm=reward_norm, obs_norm=obs_norm,
                                       clip_actions=clip, check_finite=e.check_finite)
        train_env.set_seed(cfg.seed)
        eval_env = add_run_transforms(_own_env(env, cfg.eval.episodes, cfg.seed + 10_000, "env"),
                                      obs_norm=eval_obs_norm, clip_actions=clip, check_finite=e.check_finite)
        worker = functools.partial(_own_worker_env, env, e.num_envs, shaping, obs_norm, clip, e.check_finite)
    actor, critic = _networks(cfg, train_env, actor, critic)
    return Parts(train_env, eval_env, actor, critic, obs_norm, eval_obs_norm, reward_norm, worker)


def _networks(cfg, env: EnvBase, actor, critic):
    """The given networks, and the config's (``model.*``) for those not given; ``model.init`` applies to the
    config's only."""
    m = cfg.model
    net = {"hidden_sizes": m.hidden_sizes, "activation": m.activation,
           "continuous_distribution": m.continuous_distribution, "init_log_std": m.init_log_std,
           "exploration": m.exploration, "sde_sample_freq": m.sde_sample_freq}
    built_actor, built_critic = actor is None, critic is None and m.critic
    if built_actor and built_critic:
        actor, critic = make_actor_critic(env, shared=m.shared, **net)
    elif built_actor:
        actor = make_actor(env, **net)
    elif built_critic:
        critic = make_critic(env, hidden_sizes=m.hidden_sizes, activation=m.activation)
    if m.init == "orthogonal":
        if built_actor:
            orthogonal_init_(actor, output_gain=0.01)
        if built_critic:  # a shared trunk is re-drawn here, still orthogonal
            orthogonal_init_(critic, output_gain=1.0)
    if critic is not None:
        critic.to(cfg.device)
    actor.to(cfg.device)
    return actor, critic


def _own_env(make: EnvFactory, num_envs: int, seed: int | None, name: str) -> EnvBase:
    """``make(num_envs, seed)``, checked: a TorchRL ``EnvBase`` of batch size ``[num_envs]`` with an
    ``"observation"``."""
    env = make(num_envs, seed)
    if not isinstance(env, EnvBase):
        raise ConfigError(f"{name}({num_envs}, {seed}) returned a {type(env).__name__}, not a torchrl.envs.EnvBase")
    if tuple(env.batch_size) != (num_envs,):
        raise ConfigError(f"{name}({num_envs}, {seed}) returned an env of batch size {list(env.batch_size)}; "
                          f"the run needs [{num_envs}] (one row per env)")
    if "observation" not in env.observation_spec.keys():
        raise ConfigError(f"{name}({num_envs}, {seed}) returned an env without an 'observation' key (it has "
                          f"{sorted(map(str, env.observation_spec.keys()))}); the policies read 'observation'")
    return env


def _own_worker_env(make: EnvFactory, num_envs: int, shaping, obs_norm, clip: bool, check_finite: bool) -> EnvBase:
    """In a worker: the user's env with the run's transforms (the collector seeds it)."""
    return add_run_transforms(_own_env(make, num_envs, None, "env"), reward_shaping=shaping, obs_norm=obs_norm,
                              clip_actions=clip, check_finite=check_finite)


def _obs_shape(env_id: str, kwargs: dict, env: EnvBase | None) -> tuple[int, ...]:
    if env is not None:
        return tuple(env.observation_spec["observation"].shape[env.batch_dims:])
    made = gym.make(env_id, **kwargs)
    shape = made.observation_space.shape
    made.close()
    return shape
