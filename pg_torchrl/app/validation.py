"""The rules a config's types cannot express, and what this machine must provide for it.

:func:`validate` checks values against each other and against the choices and ranges the application owns
(intervals, the seed, the optimizer, the collector's workers), the library's allowed values (its own
constants: activations, distributions, critic losses, estimator windows, env backends, potentials) and each
algorithm's ``check`` (its declaration's). The library's constructors own their ranges; where the config is
checked before they run (γ, the PPO clip, TRPO's step) the rule here names the key early.
:func:`check_runnable` asks the outside world: gymnasium (the env id, its spaces, ``env.kwargs``), torch (the
device), the filesystem (``logger.run_dir``), ray and envpool when asked for, and for ``eval.record_every`` the
video packages and an env that renders.
"""
from __future__ import annotations

import math
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

from pg_torchrl.app.algorithms import ALGORITHMS, ESTIMATORS
from pg_torchrl.app.schema import COLLECTOR_BACKENDS, INITS, LOGGERS, OPTIMIZERS, ConfigError

__all__ = ["validate", "check_runnable", "require"]


def require(cond: bool, key: str, value: Any, expected: str) -> None:
    """Raise ``ConfigError("<key>=<value>: expected <expected>")`` unless ``cond``."""
    if not cond:
        raise ConfigError(f"{key}={value!r}: expected {expected}")


def _library_choices() -> dict[str, tuple]:
    """The library's allowed values, by config key (imported here, after the schema check)."""
    from pg_torchrl.envs import BACKENDS, POTENTIALS
    from pg_torchrl.envs.obs_norm import COUNTS
    from pg_torchrl.models import ACTIVATIONS, CONTINUOUS_DISTRIBUTIONS, EXPLORATIONS
    from pg_torchrl.objectives.functional import CRITIC_LOSSES
    from pg_torchrl.value.functional import WINDOWS

    return {"model.activation": tuple(ACTIVATIONS), "model.continuous_distribution": CONTINUOUS_DISTRIBUTIONS,
            "model.exploration": EXPLORATIONS, "estimator.windows": WINDOWS, "env.backend": BACKENDS,
            "env.shaping": ("none", *POTENTIALS),
            "env.obs_norm_counts": COUNTS, "loss.loss_critic_type": (None, *CRITIC_LOSSES)}


def _get(cfg, key: str):
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def validate(cfg) -> None:
    """Check values the types cannot: choices, ranges, and the rules that span sections."""
    for key, value in _floats(cfg):  # every float of every section, the algorithms' included
        require(math.isfinite(value), key, value, "a finite number")
    choices = {"algorithm": tuple(ALGORITHMS), "estimator.name": tuple(ESTIMATORS), "logger.backend": LOGGERS,
               "model.init": INITS, "optim.name": OPTIMIZERS, "collector.backend": COLLECTOR_BACKENDS,
               **_library_choices()}
    for key, allowed in choices.items():
        require(_get(cfg, key) in allowed, key, _get(cfg, key), f"one of {allowed}")
    m, e, c = cfg.model, cfg.env, cfg.collector
    require(m.sde_sample_freq == -1 or m.sde_sample_freq >= 1, "model.sde_sample_freq", m.sde_sample_freq,
            "-1 (new noise once per rollout) or an integer >= 1")
    for key in ("estimator.gamma", "estimator.lmbda"):
        require(0.0 <= _get(cfg, key) <= 1.0, key, _get(cfg, key), "a value in [0, 1]")
    for key in ("env.num_envs", "collector.frames_per_batch", "collector.total_frames", "estimator.n",
                "optim.epochs", "optim.num_minibatches", "eval.episodes", "num_threads", "logger.log_interval",
                "collector.num_workers"):
        require(_get(cfg, key) >= 1, key, _get(cfg, key), "an integer >= 1")
    for key in ("eval.interval", "eval.record_every", "logger.checkpoint_interval", "logger.print_every", "seed"):
        require(_get(cfg, key) >= 0, key, _get(cfg, key), "an integer >= 0")
    for key in ("optim.lr", "optim.eps", "env.reward_clip"):
        require(_get(cfg, key) > 0, key, _get(cfg, key), "a value > 0")
    for key in ("optim.critic_lr", "optim.max_grad_norm"):
        require(_get(cfg, key) is None or _get(cfg, key) > 0, key, _get(cfg, key), "a value > 0 or null")
    for key in ("loss.entropy_coeff", "loss.critic_coeff"):
        require(_get(cfg, key) is None or _get(cfg, key) >= 0, key, _get(cfg, key), "a value >= 0 or null")
    require(all(h >= 1 for h in m.hidden_sizes), "model.hidden_sizes", m.hidden_sizes,
            "a list of positive layer widths")
    # the rules that span keys
    if m.exploration == "gsde":
        require(m.continuous_distribution != "tanh_normal", "model.continuous_distribution",
                m.continuous_distribution, "'normal' or 'normal_clipped' with model.exploration=gsde")
        require(not m.shared, "model.shared", m.shared,
                "false with model.exploration=gsde (separate actor and critic networks)")
    require(c.frames_per_batch % e.num_envs == 0, "collector.frames_per_batch", c.frames_per_batch,
            f"a multiple of env.num_envs={e.num_envs}")
    _check_collector(cfg)
    # load_config and apply_overrides round it up; a TrainConfig built in code must be whole batches
    require(c.total_frames % c.frames_per_batch == 0, "collector.total_frames", c.total_frames,
            f"a multiple of collector.frames_per_batch={c.frames_per_batch}")
    require(e.shaping == "none" or (e.id or "").rpartition(":")[2].startswith("MountainCar"), "env.shaping",
            e.shaping, "'none' unless env.id is a MountainCar (the potentials read its (position, velocity))")
    require(not (e.normalize_obs and e.running_obs_norm), "env.running_obs_norm", e.running_obs_norm,
            "false when env.normalize_obs is true (choose one observation normalization)")
    require(e.obs_norm_counts == "step" or e.running_obs_norm, "env.obs_norm_counts", e.obs_norm_counts,
            "'step' unless env.running_obs_norm is true (it says which observations that counts)")
    if cfg.eval.record_every:
        require(cfg.eval.interval > 0, "eval.record_every", cfg.eval.record_every,
                "0 with eval.interval=0 (it records every K-th of the evaluations made every eval.interval iterations)")
        require(e.id is not None, "eval.record_every", cfg.eval.record_every,
                "0 with env.id=null (the videos are rendered by gymnasium.make(env.id, render_mode='rgb_array'))")
    require(not m.shared or m.critic, "model.shared", m.shared,
            "false unless model.critic is true (there is no critic to share layers with)")
    algorithm = ALGORITHMS[cfg.algorithm]
    require(not algorithm.needs_critic or m.critic, "model.critic", m.critic, f"true: {cfg.algorithm} needs a critic")
    if algorithm.check is not None:
        algorithm.check(cfg, require)
    require(not ESTIMATORS[cfg.estimator.name].needs_critic or m.critic, "model.critic", m.critic,
            f"true: estimator {cfg.estimator.name!r} bootstraps from a learned V")
    if e.id is None:  # the env comes from the caller: the trainer checks what it is given
        given = "with env.id=null (the env is given to the Trainer in code, which builds it itself)"
        require(not e.kwargs, "env.kwargs", e.kwargs, f"empty {given}")
        require(e.backend == "vector", "env.backend", e.backend, f"'vector' {given}")


def _check_collector(cfg) -> None:
    """``collector.*``: the workers and what they can serve."""
    c = cfg.collector
    require(c.sync, "collector.sync", c.sync,
            "true: the updates are on-policy, and an asynchronous collector hands them batches from older "
            "policies, one worker at a time (which also breaks the per-env carry of critic-free returns)")
    require(c.ray_address is None or c.backend == "ray", "collector.ray_address", c.ray_address,
            "null unless collector.backend is 'ray'")
    if c.num_workers > 1 or c.backend == "ray":
        envs = c.num_workers * cfg.env.num_envs
        require(c.frames_per_batch % envs == 0, "collector.frames_per_batch", c.frames_per_batch,
                f"a multiple of collector.num_workers × env.num_envs = {c.num_workers} × {cfg.env.num_envs} "
                f"(each worker collects an equal share of every batch)")
        workers = "with worker processes (collector.num_workers > 1 or collector.backend=ray)"
        require(not cfg.env.running_obs_norm, "env.running_obs_norm", cfg.env.running_obs_norm,
                f"false {workers}: its running statistics would live in each worker, apart from the "
                "evaluation env and the checkpoint (env.normalize_obs, fitted once, works)")
        require(cfg.model.exploration == "gaussian", "model.exploration", cfg.model.exploration,
                f"'gaussian' {workers}: the workers' copies of a gSDE policy would not draw new noise at the "
                "start of each rollout")


def _floats(obj, prefix: str = ""):
    """``(dotted key, value)`` of every float field of a config (its dataclasses, recursively)."""
    for f in fields(obj):
        value, key = getattr(obj, f.name), f"{prefix}{f.name}"
        if is_dataclass(value):
            yield from _floats(value, f"{key}.")
        elif isinstance(value, float):
            yield key, value


def check_runnable(cfg) -> None:
    """What the config asks of this machine: the device, the run directory, ray, and the env (gymnasium
    builds it once: its id, ``env.kwargs``, whether the policies can serve its spaces; envpool's ids)."""
    _check_device(cfg.device)
    _check_run_dir(cfg.logger.run_dir)
    if cfg.collector.backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ConfigError("collector.backend='ray' needs the ray package: "
                              "pip install -c constraints.txt -e '.[ray]'") from None
    e = cfg.env
    if e.id is None:
        return
    if e.backend == "envpool":
        from pg_torchrl.envs import check_envpool_id

        try:
            check_envpool_id(e.id)
        except (ImportError, ValueError) as err:
            raise ConfigError(f"env.backend='envpool' with env.id={e.id!r}: {err}") from None
    if cfg.eval.record_every:
        from pg_torchrl.app.record import headless_gl

        headless_gl()  # before _check_env imports mujoco
    space = _check_env(e.id, e.kwargs)
    if cfg.eval.record_every:
        _check_video(cfg)
    require(cfg.model.exploration == "gaussian" or type(space).__name__ == "Box", "model.exploration",
            cfg.model.exploration, f"'gaussian' for env.id={e.id!r}: gSDE needs Box actions, not {space}")


def _check_video(cfg) -> None:
    """``eval.record_every``: imageio to write the videos, an env that renders here, and what the logger needs
    to take them."""
    import importlib.util

    from pg_torchrl.app.logs import VIDEO_NEEDS
    from pg_torchrl.app.record import RecordError, check_renders

    key = f"eval.record_every={cfg.eval.record_every}"
    if importlib.util.find_spec("imageio") is None:
        raise ConfigError(f"{key} writes its videos with imageio (MP4 with imageio-ffmpeg, else GIF): "
                          "pip install -c constraints.txt -e '.[video]'")
    module, package = VIDEO_NEEDS.get(cfg.logger.backend, (None, None))
    if module is not None:
        try:
            found = importlib.util.find_spec(module) is not None
        except ImportError:  # the parent package is missing
            found = False
        if not found:
            raise ConfigError(f"{key} with logger.backend={cfg.logger.backend}: TorchRL's logger encodes the "
                              f"video with {module}: pip install {package} (or logger.backend=csv: the videos "
                              "are in <run dir>/videos/ with every backend)")
    try:
        check_renders(cfg.env.id, cfg.env.kwargs)
    except RecordError as err:
        raise ConfigError(f"{key}: {err}") from None


def _check_run_dir(run_dir: str) -> None:
    """The runs' parent directory: it, or its nearest existing ancestor, must be a directory."""
    for path in (Path(run_dir), *Path(run_dir).parents):
        if path.exists():
            if not path.is_dir():
                what = "is" if path == Path(run_dir) else f"is under {str(path)!r}, which is"
                raise ConfigError(f"logger.run_dir={run_dir!r} {what} a file, not a directory")
            return


def _check_device(device: str) -> None:
    import torch

    try:
        dev = torch.device(device)
    except RuntimeError:
        raise ConfigError(f"device={device!r}: not a torch device (expected e.g. 'cpu' or 'cuda:0')") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device={device!r}: CUDA is not available on this machine")


def _check_env(env_id: str, kwargs: dict):
    """``env_id``'s action space, after checking that the policies can serve it."""
    import gymnasium as gym

    from pg_torchrl.envs.vector import check_env_id

    try:
        check_env_id(env_id)
    except ValueError as err:
        raise ConfigError(f"env.id: {err}") from None
    try:
        env = gym.make(env_id, **kwargs)
    except Exception as err:
        what = f" with env.kwargs={dict(kwargs)!r}" if kwargs else ""
        raise ConfigError(f"env.id={env_id!r}: gymnasium cannot build it{what}: {type(err).__name__}: {err}") from None
    space, obs_space = env.action_space, env.observation_space
    env.close()
    if not (isinstance(space, gym.spaces.Discrete) and space.start == 0) and not (
        isinstance(space, gym.spaces.Box) and len(space.shape) == 1
    ):
        raise ConfigError(
            f"env.id={env_id!r}: action space {space} cannot be served; the policies support "
            "Discrete(n) and 1-D Box actions"
        )
    if not (isinstance(obs_space, gym.spaces.Box) and len(obs_space.shape) == 1):
        raise ConfigError(f"env.id={env_id!r}: observation space {obs_space} is not a flat Box vector")
    return space
