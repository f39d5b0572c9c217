"""Typed schemas for the YAML configs in ``configs/`` and their validation.

A config file is merged onto :class:`TrainConfig` with OmegaConf (Hydra's config library), then
``key=value`` overrides on top, so an unknown key or a value of the wrong type fails at once naming the
key. A ``collector.total_frames`` that is not a whole number of batches is rounded up to one, with a notice on
stderr. :func:`validate` then checks the values: choices, ranges, finite floats, the env id and its action
space. :func:`check_resume` refuses what a resumed run cannot change.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field, fields, is_dataclass, make_dataclass
from pathlib import Path
from typing import Any, Optional

import gymnasium as gym
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from pg_torchrl.app.algorithms import ALGORITHMS, ESTIMATORS, sections
from pg_torchrl.envs import BACKENDS, check_env_id, check_envpool_id
from pg_torchrl.models import ACTIVATIONS, CONTINUOUS_DISTRIBUTIONS, EXPLORATIONS, INITS
from pg_torchrl.objectives.functional import CRITIC_LOSSES
from pg_torchrl.envs.shaping import POTENTIALS
from pg_torchrl.value.functional import WINDOWS

__all__ = ["TrainConfig", "ConfigError", "load_config", "apply_overrides", "validate", "to_dict", "from_dict",
           "config_differences", "check_resume"]

LOGGERS = ("csv", "tensorboard", "none")
COLLECTOR_BACKENDS = ("local", "ray")


class ConfigError(ValueError):
    """A config value is missing, unknown, of the wrong type or out of range."""


@dataclass
class EnvConfig:
    # a gymnasium id, or gymnasium's module:EnvId (the module, imported first, registers the env); null: the
    # env is given to the Trainer in code (Trainer(cfg, env=...))
    id: Optional[str] = "CartPole-v1"
    kwargs: dict[str, Any] = field(default_factory=dict)  # gymnasium.make(id, **kwargs): the env's own arguments
    num_envs: int = 8  # envs stepped together by the collector
    backend: str = "vector"  # vector (one process) | serial | parallel | gym | envpool (see envs.make_env)
    normalize_obs: bool = False  # ObservationNorm fitted on random-policy steps, shared with evaluation
    running_obs_norm: bool = False  # running mean/std of the training observations (SB3's VecNormalize; obs_norm.py)
    shaping: str = "none"  # potential-based reward shaping for training: none | height | energy (MountainCar)
    shaping_scale: float = 1.0  # Φ = shaping_scale · potential; γ is the estimator's
    normalize_reward: bool = False  # training rewards ÷ running std of the discounted return (SB3's VecNormalize)
    reward_clip: float = 10.0  # the normalized reward is clipped to ±reward_clip
    check_finite: bool = True  # a NaN/inf observation or reward from the env stops the run, naming key, env, step


@dataclass
class CollectorConfig:
    frames_per_batch: int = 4000  # env steps per iteration, over all envs of all workers
    total_frames: int = 200_000  # training budget in env steps
    # worker processes, each stepping its own env.num_envs envs (1: the envs run in this process, fastest for
    # small envs); > 1: TorchRL's MultiSyncCollector (backend local) or RayCollector (backend ray)
    num_workers: int = 1
    sync: bool = True  # workers collect in lockstep with the updates (on-policy); false (async) is refused
    backend: str = "local"  # local (this machine) | ray (TorchRL's RayCollector; the ray extra)
    ray_address: Optional[str] = None  # backend ray: an existing cluster (e.g. "auto", "ray://head:10001");
    # null: the run starts a local Ray and shuts it down at the end


@dataclass
class EstimatorConfig:
    name: str = next(iter(ESTIMATORS))  # a name of pg_torchrl.app.algorithms.ESTIMATORS (default: its first)
    gamma: float = 0.99
    n: int = 5  # n_step horizon
    windows: str = "fixed"  # n_step: fixed (every step looks n ahead) | rollout (SB3's A2C: n-step segments)
    lmbda: float = 0.95  # gae λ


@dataclass
class ModelConfig:
    hidden_sizes: list[int] = field(default_factory=lambda: [64, 64])
    activation: str = "tanh"  # tanh | relu | elu
    critic: bool = False  # learn V_φ (a baseline for REINFORCE; required by A2C)
    shared: bool = False  # actor and critic share the hidden layers (needs critic)
    # Box actions: tanh_normal (squashed into the box) | normal (the env gets the sample as it is) |
    # normal_clipped (the env gets the sample clipped to the box; the sample's log-prob is trained: SB3's)
    continuous_distribution: str = "tanh_normal"
    init_log_std: float = 0.0  # log σ at init (gsde: every entry of the d_features × d_action matrix)
    exploration: str = "gaussian"  # gaussian (state-independent log-std) | gsde (state-dependent; normal*)
    sde_sample_freq: int = -1  # gsde: new noise every k steps (-1: once per rollout, i.e. per batch)
    init: str = "default"  # default (PyTorch's) | orthogonal (gain √2 hidden, 0.01 policy out, 1 value out)


@dataclass
class LossConfig:
    """The loss's coefficients; null (the default) leaves the loss class's own default (its signature)."""

    entropy_coeff: Optional[float] = None
    critic_coeff: Optional[float] = None
    loss_critic_type: Optional[str] = None  # l2 | smooth_l1 | l1
    normalize_advantage: Optional[bool] = None  # standardize Â over what the loss sees (PPO: per minibatch)


@dataclass
class OptimConfig:
    lr: float = 1.0e-2  # Adam, actor
    critic_lr: Optional[float] = None  # Adam, critic (None: same as lr)
    name: str = "adam"  # adam | rmsprop
    eps: float = 1.0e-8  # the optimizer's ε
    rmsprop_alpha: float = 0.99  # RMSprop smoothing constant
    max_grad_norm: Optional[float] = 1.0  # gradient clipping by global norm (None: off)
    epochs: int = 1  # passes over each batch
    num_minibatches: int = 1  # minibatches per pass (through the ReplayBuffer when > 1)


@dataclass
class EvalConfig:
    interval: int = 10  # evaluate every k iterations (0: only at the end)
    episodes: int = 10  # deterministic episodes per evaluation, true env return


@dataclass
class LoggerConfig:
    backend: str = "csv"  # csv | tensorboard | none
    run_dir: str = "runs"  # runs go to <run_dir>/<name>
    name: Optional[str] = None  # default: <algorithm>_<env>_<estimator>_s<seed>_<time>
    checkpoint_interval: int = 10  # iterations between checkpoints (0: only at the end)
    log_interval: int = 1  # iterations between logger writes
    progress: bool = True  # tqdm progress bar
    print_every: int = 10  # without a bar (progress=false, or not a terminal): a plain line every N iterations; 0: none
    overwrite: bool = False  # train into an existing run directory (its checkpoint and logs are replaced)


@dataclass
class _CommonConfig:
    algorithm: str = next(iter(ALGORITHMS))  # a name of pg_torchrl.app.algorithms.ALGORITHMS (default: its first)
    seed: int = 0
    device: str = "cpu"
    num_threads: int = 1  # torch intra-op threads (small nets: 1 is fastest on 2 cores)
    env: EnvConfig = field(default_factory=EnvConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)  # for TRPO: the critic's optimizer
    eval: EvalConfig = field(default_factory=EvalConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)


# the schema: the common sections and one section per algorithm that has one (cfg.trpo, cfg.ppo, ...)
TrainConfig = make_dataclass("TrainConfig", sections(), bases=(_CommonConfig,))
TrainConfig.__module__ = __name__
TrainConfig.__doc__ = "A run's whole configuration: the common sections and the algorithms' own (the registry's)."


def _merge(base: DictConfig, other: Any, source: str) -> DictConfig:
    try:
        return OmegaConf.merge(base, other)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None)
        msg = str(err).split("\n")[0]
        raise ConfigError(f"{source}: {msg}" + (f" (key: {key})" if key else "")) from None


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> TrainConfig:
    """Load a YAML config onto the schema, apply ``key=value`` overrides, validate; returns a TrainConfig."""
    cfg = OmegaConf.structured(TrainConfig)
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"config file {str(path)!r} does not exist")
        try:
            data = OmegaConf.load(path)
        except Exception as err:  # YAML syntax
            raise ConfigError(f"{path}: cannot parse YAML: {err}") from None
        cfg = _merge(cfg, data, str(path))
    return _finish(cfg, overrides)


def apply_overrides(cfg: TrainConfig, overrides: list[str] | tuple[str, ...] = ()) -> TrainConfig:
    """``cfg`` with ``key=value`` overrides applied, validated."""
    return _finish(OmegaConf.structured(cfg), overrides)


def _finish(cfg: DictConfig, overrides) -> TrainConfig:
    bad = [o for o in overrides if "=" not in o or o.startswith("=")]
    if bad:
        raise ConfigError(f"overrides must look like key=value, got {bad}")
    if overrides:
        try:
            dotlist = OmegaConf.from_dotlist(list(overrides))
        except OmegaConfBaseException as err:
            raise ConfigError(f"overrides: {str(err).splitlines()[0]}") from None
        cfg = _merge(cfg, dotlist, "override")
    out: TrainConfig = OmegaConf.to_object(cfg)
    _round_up_budget(out)
    validate(out)
    return out


def _round_up_budget(cfg: TrainConfig) -> None:
    """``collector.total_frames`` up to whole batches (the collector runs whole batches), with a notice."""
    c, num_envs = cfg.collector, cfg.env.num_envs
    if num_envs < 1 or c.frames_per_batch < 1 or c.frames_per_batch % num_envs or c.total_frames < 1:
        return  # a bad batch shape or budget: validate names it
    rounded = -(-c.total_frames // c.frames_per_batch) * c.frames_per_batch
    if rounded != c.total_frames:
        print(f"notice: collector.total_frames={c.total_frames} rounded up to {rounded} "
              f"(whole batches of {c.frames_per_batch})", file=sys.stderr)
        c.total_frames = rounded


def _require(cond: bool, key: str, value: Any, expected: str) -> None:
    if not cond:
        raise ConfigError(f"{key}={value!r}: expected {expected}")


def validate(cfg: TrainConfig) -> None:
    """Check values the types cannot: choices, ranges, the env id and whether the policy can serve its
    action space."""
    for key, value in _floats(cfg):  # every float of every section, the algorithms' included
        _require(math.isfinite(value), key, value, "a finite number")
    _require(cfg.algorithm in ALGORITHMS, "algorithm", cfg.algorithm, f"one of {tuple(ALGORITHMS)}")
    _require(cfg.estimator.name in ESTIMATORS, "estimator.name", cfg.estimator.name, f"one of {tuple(ESTIMATORS)}")
    _require(cfg.logger.backend in LOGGERS, "logger.backend", cfg.logger.backend, f"one of {LOGGERS}")
    _require(cfg.model.activation in ACTIVATIONS, "model.activation", cfg.model.activation,
             f"one of {tuple(ACTIVATIONS)}")
    _require(cfg.model.continuous_distribution in CONTINUOUS_DISTRIBUTIONS, "model.continuous_distribution",
             cfg.model.continuous_distribution, f"one of {CONTINUOUS_DISTRIBUTIONS}")
    _require(cfg.model.init in INITS, "model.init", cfg.model.init, f"one of {INITS}")
    _require(cfg.model.exploration in EXPLORATIONS, "model.exploration", cfg.model.exploration,
             f"one of {EXPLORATIONS}")
    _require(cfg.model.sde_sample_freq == -1 or cfg.model.sde_sample_freq >= 1, "model.sde_sample_freq",
             cfg.model.sde_sample_freq, "-1 (new noise once per rollout) or an integer >= 1")
    if cfg.model.exploration == "gsde":
        _require(cfg.model.continuous_distribution != "tanh_normal", "model.continuous_distribution",
                 cfg.model.continuous_distribution, "'normal' or 'normal_clipped' with model.exploration=gsde")
        _require(not cfg.model.shared, "model.shared", cfg.model.shared,
                 "false with model.exploration=gsde (separate actor and critic networks)")
    _require(cfg.loss.loss_critic_type in (None, *CRITIC_LOSSES), "loss.loss_critic_type",
             cfg.loss.loss_critic_type, f"one of {CRITIC_LOSSES} or null")
    _require(0.0 <= cfg.estimator.gamma <= 1.0, "estimator.gamma", cfg.estimator.gamma, "a value in [0, 1]")
    _require(0.0 <= cfg.estimator.lmbda <= 1.0, "estimator.lmbda", cfg.estimator.lmbda, "a value in [0, 1]")
    for key, value in [
        ("env.num_envs", cfg.env.num_envs),
        ("collector.frames_per_batch", cfg.collector.frames_per_batch),
        ("collector.total_frames", cfg.collector.total_frames),
        ("estimator.n", cfg.estimator.n),
        ("optim.epochs", cfg.optim.epochs),
        ("optim.num_minibatches", cfg.optim.num_minibatches),
        ("eval.episodes", cfg.eval.episodes),
        ("num_threads", cfg.num_threads),
        ("logger.log_interval", cfg.logger.log_interval),
        ("collector.num_workers", cfg.collector.num_workers),
    ]:
        _require(value >= 1, key, value, "an integer >= 1")
    for key, value in [("eval.interval", cfg.eval.interval), ("logger.checkpoint_interval", cfg.logger.checkpoint_interval)]:
        _require(value >= 0, key, value, "an integer >= 0")
    _require(cfg.optim.lr > 0, "optim.lr", cfg.optim.lr, "a value > 0")
    _require(cfg.optim.critic_lr is None or cfg.optim.critic_lr > 0, "optim.critic_lr", cfg.optim.critic_lr,
             "a value > 0 or null")
    _require(cfg.optim.max_grad_norm is None or cfg.optim.max_grad_norm > 0, "optim.max_grad_norm",
             cfg.optim.max_grad_norm, "a value > 0 or null")
    _require(all(h >= 1 for h in cfg.model.hidden_sizes), "model.hidden_sizes", cfg.model.hidden_sizes,
             "a list of positive layer widths")
    _require(cfg.collector.frames_per_batch % cfg.env.num_envs == 0, "collector.frames_per_batch",
             cfg.collector.frames_per_batch, f"a multiple of env.num_envs={cfg.env.num_envs}")
    _check_collector(cfg)
    # load_config and apply_overrides round it up; a TrainConfig built in code must be whole batches
    _require(cfg.collector.total_frames % cfg.collector.frames_per_batch == 0, "collector.total_frames",
             cfg.collector.total_frames, f"a multiple of collector.frames_per_batch={cfg.collector.frames_per_batch}")
    _require(cfg.estimator.windows in WINDOWS, "estimator.windows", cfg.estimator.windows, f"one of {WINDOWS}")
    _require(cfg.seed >= 0, "seed", cfg.seed, "an integer >= 0")
    for key in ("entropy_coeff", "critic_coeff"):
        value = getattr(cfg.loss, key)
        _require(value is None or value >= 0, f"loss.{key}", value, "a value >= 0 or null")
    _check_device(cfg.device)
    _check_run_dir(cfg.logger.run_dir)
    _require(cfg.env.shaping in ("none", *POTENTIALS), "env.shaping", cfg.env.shaping,
             f"one of {('none', *POTENTIALS)}")
    _require(cfg.env.shaping == "none" or (cfg.env.id or "").rpartition(":")[2].startswith("MountainCar"),
             "env.shaping", cfg.env.shaping,
             "'none' unless env.id is a MountainCar (the potentials read its (position, velocity))")
    _require(cfg.env.backend in BACKENDS, "env.backend", cfg.env.backend, f"one of {BACKENDS}")
    if cfg.env.backend == "envpool" and cfg.env.id is not None:
        try:
            check_envpool_id(cfg.env.id)
        except (ImportError, ValueError) as err:
            raise ConfigError(f"env.backend='envpool' with env.id={cfg.env.id!r}: {err}") from None
    _require(cfg.env.reward_clip > 0, "env.reward_clip", cfg.env.reward_clip, "a value > 0")
    _require(not (cfg.env.normalize_obs and cfg.env.running_obs_norm), "env.running_obs_norm",
             cfg.env.running_obs_norm, "false when env.normalize_obs is true (choose one observation normalization)")
    _require(cfg.optim.name in ("adam", "rmsprop"), "optim.name", cfg.optim.name, "'adam' or 'rmsprop'")
    _require(cfg.optim.eps > 0, "optim.eps", cfg.optim.eps, "a value > 0")
    _require(not cfg.model.shared or cfg.model.critic, "model.shared", cfg.model.shared,
             "false unless model.critic is true (there is no critic to share layers with)")
    algorithm = ALGORITHMS[cfg.algorithm]
    _require(not algorithm.needs_critic or cfg.model.critic, "model.critic", cfg.model.critic,
             f"true: {cfg.algorithm} needs a critic")
    if algorithm.check is not None:
        algorithm.check(cfg, _require)
    _require(not ESTIMATORS[cfg.estimator.name].needs_critic or cfg.model.critic, "model.critic", cfg.model.critic,
             f"true: estimator {cfg.estimator.name!r} bootstraps from a learned V")
    if cfg.env.id is None:  # the env comes from the caller: the trainer checks what it is given
        given = "with env.id=null (the env is given to the Trainer in code, which builds it itself)"
        _require(not cfg.env.kwargs, "env.kwargs", cfg.env.kwargs, f"empty {given}")
        _require(cfg.env.backend == "vector", "env.backend", cfg.env.backend, f"'vector' {given}")
        return
    space = _check_env(cfg.env.id, cfg.env.kwargs)
    _require(cfg.model.exploration == "gaussian" or isinstance(space, gym.spaces.Box), "model.exploration",
             cfg.model.exploration, f"'gaussian' for env.id={cfg.env.id!r}: gSDE needs Box actions, not {space}")


def _check_collector(cfg: TrainConfig) -> None:
    """``collector.*``: the workers, the backend and what they can serve."""
    c = cfg.collector
    _require(c.backend in COLLECTOR_BACKENDS, "collector.backend", c.backend, f"one of {COLLECTOR_BACKENDS}")
    _require(c.sync, "collector.sync", c.sync,
             "true: the updates are on-policy, and an asynchronous collector hands them batches from older "
             "policies, one worker at a time (which also breaks the per-env carry of critic-free returns)")
    _require(c.ray_address is None or c.backend == "ray", "collector.ray_address", c.ray_address,
             "null unless collector.backend is 'ray'")
    if c.backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ConfigError("collector.backend='ray' needs the ray package: "
                              "pip install -c constraints.txt -e '.[ray]'") from None
    if c.num_workers > 1 or c.backend == "ray":
        envs = c.num_workers * cfg.env.num_envs
        _require(c.frames_per_batch % envs == 0, "collector.frames_per_batch", c.frames_per_batch,
                 f"a multiple of collector.num_workers × env.num_envs = {c.num_workers} × {cfg.env.num_envs} "
                 f"(each worker collects an equal share of every batch)")
        workers = "with worker processes (collector.num_workers > 1 or collector.backend=ray)"
        _require(not cfg.env.running_obs_norm, "env.running_obs_norm", cfg.env.running_obs_norm,
                 f"false {workers}: its running statistics would live in each worker, apart from the "
                 "evaluation env and the checkpoint (env.normalize_obs, fitted once, works)")
        _require(cfg.model.exploration == "gaussian", "model.exploration", cfg.model.exploration,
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


def _check_env(env_id: str, kwargs: dict) -> gym.Space:
    """``env_id``'s action space, after checking that the policies can serve it."""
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


def config_differences(a: TrainConfig, b: TrainConfig) -> list[str]:
    """The dotted keys whose values differ between two configs (to check that two arms of an
    experiment differ only where intended)."""

    fa, fb = _flat(to_dict(a)), _flat(to_dict(b))
    return sorted(k for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k))


def _flat(d: dict, prefix: str = "") -> dict:
    """A nested dict as ``{dotted key: value}``."""
    out = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def to_dict(cfg: TrainConfig) -> dict:
    return OmegaConf.to_container(OmegaConf.structured(cfg))


def from_dict(data: dict) -> TrainConfig:
    cfg = OmegaConf.to_object(_merge(OmegaConf.structured(TrainConfig), data, "checkpoint config"))
    validate(cfg)
    return cfg


# What a resumed run cannot change: the networks the checkpoint holds (their kind, shape and inputs), what they
# were trained on, and the rollout shape the collector, the carried episodes and the schedules were built for.
RESUME_FIXED = ("algorithm", "env.id", "env.num_envs", "env.normalize_obs", "env.running_obs_norm",
                "env.normalize_reward", "collector.frames_per_batch", "collector.num_workers", "model.")


def check_resume(saved: TrainConfig, new: TrainConfig, frames: int) -> None:
    """Refuse resume overrides that the checkpoint cannot continue: a change of ``algorithm``, ``env.id``,
    ``env.num_envs``, ``env.normalize_obs``, ``env.running_obs_norm``, ``env.normalize_reward``,
    ``collector.frames_per_batch``, ``collector.num_workers`` or any ``model.*`` key, or a
    ``collector.total_frames`` below the ``frames`` the checkpoint has already trained (equal: the run just
    ends). Raises :class:`ConfigError` naming the keys with their saved and new values."""
    changed = [k for k in config_differences(saved, new)
               if any(k == f or (f.endswith(".") and k.startswith(f)) for f in RESUME_FIXED)]
    if changed:
        old, now = _flat(to_dict(saved)), _flat(to_dict(new))
        what = ", ".join(f"{k} ({old.get(k)!r} in the checkpoint, {now.get(k)!r} asked)" for k in changed)
        raise ConfigError(f"resume cannot change {what}; start a new run with pg-torchrl train instead")
    if new.collector.total_frames < frames:
        raise ConfigError(f"collector.total_frames={new.collector.total_frames} is smaller than the checkpoint's "
                          f"frames ({frames}): refused (a resume continues a run; it cannot shorten it)")
