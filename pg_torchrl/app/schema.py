"""The config schema: every key, its type and its meaning — importable without torch.

A field's meaning is the comment beside it (or the comment lines just above it); :func:`describe` reads them
for ``pg-torchrl config``. A field whose default belongs to a library constructor is declared with ``ctor``
(the constructor and parameter that own it) or ``from_loss`` / ``from_update`` (the algorithm's loss class or
update rule: the default then differs per algorithm), from :mod:`pg_torchrl.app.schema_fields`; its schema
default is OmegaConf's ``MISSING`` until :func:`pg_torchrl.app.config.resolve_defaults` reads the signature,
after the keys and types have been checked. A config built here has those keys missing: build one with
``load_config`` / ``apply_overrides``.

Adding a field: one line in its section below with a comment saying what it means (``env.check_finite`` in
:class:`EnvConfig`, ``logger.print_every`` in :class:`LoggerConfig`); an algorithm's own setting goes in its
section in its declaration module (``reinforce.max_episode_frames``: a ``ReinforceConfig`` dataclass in
``pg_torchrl/app/algorithms/reinforce.py``, passed as ``section=``); a default a constructor owns is
``ctor(...)`` / ``from_update()``, not a copy; a value rule goes in :func:`pg_torchrl.app.validation.validate`
(or the algorithm's ``check``).
"""
from __future__ import annotations

import inspect
import re
import typing
from dataclasses import MISSING as _NO_DEFAULT, dataclass, field, fields, is_dataclass, make_dataclass
from typing import Any, Optional

from pg_torchrl.app.algorithms import ALGORITHMS, ESTIMATORS, sections
from pg_torchrl.app.schema_fields import MISSING, ctor, from_loss, from_update

__all__ = ["TrainConfig", "ConfigError", "MISSING", "describe", "field_docs", "keys",
           "LOGGERS", "COLLECTOR_BACKENDS", "INITS", "OPTIMIZERS"]

LOGGERS = ("csv", "tensorboard", "wandb", "mlflow", "none")
COLLECTOR_BACKENDS = ("local", "ray")
INITS = ("default", "orthogonal")  # how build.py initializes the config's networks
OPTIMIZERS = ("adam", "rmsprop")


class ConfigError(ValueError):
    """A config value is missing, unknown, of the wrong type or out of range."""


@dataclass
class EnvConfig:
    # a gymnasium id, or gymnasium's module:EnvId (the module, imported first, registers the env); null: the
    # env is given to the Trainer in code (Trainer(cfg, env=...))
    id: Optional[str] = "CartPole-v1"
    kwargs: dict[str, Any] = field(default_factory=dict)  # gymnasium.make(id, **kwargs): the env's own arguments
    num_envs: int = ctor("pg_torchrl.envs:make_env")  # envs stepped together by the collector
    backend: str = ctor("pg_torchrl.envs:make_env")  # vector (one process) | serial | parallel | gym | envpool
    normalize_obs: bool = False  # ObservationNorm fitted on random-policy steps, shared with evaluation
    running_obs_norm: bool = False  # running mean/std of the training observations (SB3's VecNormalize; obs_norm.py)
    # which observations env.running_obs_norm counts: step (each step's, the terminal one included) | policy
    # (those the policy acts on: each reset one, no terminal one; SB3's rule) | all (steps' and resets')
    obs_norm_counts: str = ctor("pg_torchrl.envs:RunningObsNorm", "counts")
    shaping: str = "none"  # potential-based reward shaping for training: none | height | energy (MountainCar)
    # Φ = shaping_scale · potential; γ is the estimator's
    shaping_scale: float = ctor("pg_torchrl.envs:make_potential", "scale")
    normalize_reward: bool = False  # training rewards ÷ running std of the discounted return (SB3's VecNormalize)
    # the normalized reward is clipped to ±reward_clip
    reward_clip: float = ctor("pg_torchrl.envs:RewardNormalization", "clip")
    # a NaN/inf observation or reward from the env stops the run, naming key, env, step
    check_finite: bool = True


@dataclass
class CollectorConfig:
    frames_per_batch: int = 4000  # env steps per iteration, over all envs of all workers
    total_frames: int = 200_000  # training budget in env steps (1e5 and 1.0e5 read as 100000)
    # worker processes, each stepping its own env.num_envs envs (1: the envs run in this process, fastest for
    # small envs); > 1: TorchRL's MultiSyncCollector (backend local) or RayCollector (backend ray)
    num_workers: int = 1
    sync: bool = True  # workers collect in lockstep with the updates (on-policy); false (async) is refused
    backend: str = "local"  # local (this machine) | ray (TorchRL's RayCollector; the ray extra)
    # backend ray: an existing cluster (e.g. "auto", "ray://head:10001"); null: the run starts a local Ray and
    # shuts it down at the end
    ray_address: Optional[str] = None


@dataclass
class EstimatorConfig:
    name: str = next(iter(ESTIMATORS))  # reward_to_go | full_return | n_step | gae (the registry's estimators)
    gamma: float = 0.99  # the discount γ
    n: int = 5  # n_step horizon
    # n_step: fixed (every step looks n ahead) | rollout (SB3's A2C: n-step segments)
    windows: str = ctor("pg_torchrl.value:NStepEstimator")
    lmbda: float = 0.95  # gae λ


@dataclass
class ModelConfig:
    hidden_sizes: list[int] = ctor("pg_torchrl.models:make_actor", factory=True)  # hidden layer widths
    activation: str = ctor("pg_torchrl.models:make_actor")  # tanh | relu | elu
    critic: bool = False  # learn V_φ (a baseline for REINFORCE; required by A2C)
    shared: bool = ctor("pg_torchrl.models:make_actor_critic")  # actor and critic share the hidden layers
    # Box actions: tanh_normal (squashed into the box) | normal (the env gets the sample as it is) |
    # normal_clipped (the env gets the sample clipped to the box; the sample's log-prob is trained: SB3's)
    continuous_distribution: str = ctor("pg_torchrl.models:make_actor")
    # log σ at init (gsde: every entry of the d_features × d_action matrix)
    init_log_std: float = ctor("pg_torchrl.models:make_actor")
    # gaussian (state-independent log-std) | gsde (state-dependent; normal*)
    exploration: str = ctor("pg_torchrl.models:make_actor")
    # gsde: new noise every k steps (-1: once per rollout, i.e. per batch)
    sde_sample_freq: int = ctor("pg_torchrl.models:make_actor")
    init: str = "default"  # default (PyTorch's) | orthogonal (gain √2 hidden, 0.01 policy out, 1 value out)


@dataclass
class LossConfig:
    """The loss's coefficients; their defaults are the algorithm's loss class's (its signature)."""

    entropy_coeff: Optional[float] = from_loss()  # weight of the entropy bonus
    critic_coeff: Optional[float] = from_loss()  # weight of the critic's loss
    loss_critic_type: Optional[str] = from_loss()  # l2 | smooth_l1 | l1
    normalize_advantage: Optional[bool] = from_loss()  # standardize Â over what the loss sees (PPO: per minibatch)


@dataclass
class OptimConfig:
    lr: float = 1.0e-2  # Adam, actor
    critic_lr: Optional[float] = None  # Adam, critic (None: same as lr)
    name: str = "adam"  # adam | rmsprop
    eps: float = 1.0e-8  # the optimizer's ε
    rmsprop_alpha: float = 0.99  # RMSprop smoothing constant
    max_grad_norm: Optional[float] = from_update()  # gradient clipping by global norm (null: off)
    epochs: int = from_update()  # passes over each batch (TRPO: the critic's)
    num_minibatches: int = from_update()  # minibatches per pass (through the ReplayBuffer when > 1)
    # torch.compile the loss and its backward (TRPO: the critic's); the first update's time (compiling) is
    # printed; compiled code is cached under $XDG_CACHE_HOME/pg_torchrl (or TORCHINDUCTOR_CACHE_DIR)
    compile: bool = False


@dataclass
class EvalConfig:
    interval: int = 10  # evaluate every k iterations (0: only at the end)
    episodes: int = 10  # deterministic episodes per evaluation, true env return
    # every K-th evaluation (every interval·K iterations) also writes a video of one episode to
    # <run dir>/videos/eval_<frames>.mp4 (.gif without imageio-ffmpeg) and to the logger where it takes videos; 0: off
    record_every: int = 0


@dataclass
class LoggerConfig:
    backend: str = "csv"  # csv | tensorboard | wandb | mlflow | none (TorchRL's loggers)
    project: str = "pg_torchrl"  # wandb: the project; mlflow: the experiment
    # wandb: the run to log to (null: a new one, whose id is saved here so that a resume continues it)
    run_id: Optional[str] = None
    offline: bool = False  # wandb: offline mode (synced later with `wandb sync`)
    tracking_uri: Optional[str] = None  # mlflow: the tracking server or store (null: sqlite <run dir>/mlflow.db)
    run_dir: str = "runs"  # runs go to <run_dir>/<name>
    name: Optional[str] = None  # default: <algorithm>_<env>_<estimator>_s<seed>_<time>
    checkpoint_interval: int = 10  # iterations between checkpoints (0: only at the end)
    log_interval: int = 1  # iterations between logger writes
    progress: bool = True  # tqdm progress bar
    # without a bar (progress=false, or not a terminal): a plain line every N iterations; 0: none
    print_every: int = 10
    overwrite: bool = False  # train into an existing run directory (its checkpoint and logs are replaced)


@dataclass
class _CommonConfig:
    algorithm: str = next(iter(ALGORITHMS))  # one of the registry's algorithms (pg-torchrl --help lists them)
    seed: int = 0  # seeds torch, numpy, the envs (evaluation: seed + 10000)
    device: str = "cpu"  # the networks' torch device
    num_threads: int = 1  # torch intra-op threads (small nets: 1 is fastest on 2 cores)
    env: EnvConfig = field(default_factory=EnvConfig)  # the environment
    collector: CollectorConfig = field(default_factory=CollectorConfig)  # the rollouts
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)  # returns and advantages
    model: ModelConfig = field(default_factory=ModelConfig)  # the config's networks
    loss: LossConfig = field(default_factory=LossConfig)  # the loss's coefficients
    optim: OptimConfig = field(default_factory=OptimConfig)  # the optimizer (TRPO: the critic's)
    eval: EvalConfig = field(default_factory=EvalConfig)  # deterministic evaluation
    logger: LoggerConfig = field(default_factory=LoggerConfig)  # logs, checkpoints, the run directory


# the schema: the common sections and one section per algorithm that has one (cfg.trpo, cfg.ppo, ...)
TrainConfig = make_dataclass("TrainConfig", sections(), bases=(_CommonConfig,))
TrainConfig.__module__ = __name__
TrainConfig.__doc__ = "A run's whole configuration: the common sections and the algorithms' own (the registry's)."


def field_docs(cls: type) -> dict[str, str]:
    """``{field: meaning}`` from the comments of ``cls``'s source: the comment lines just above a field and
    the one beside it; an algorithm section's fields without one get the section's docstring."""
    if cls is TrainConfig:
        return {**field_docs(_CommonConfig), **{name: (ALGORITHMS[name].section.__doc__ or "").strip()
                                                for name, *_ in sections()}}
    docs, above = {}, []
    for line in inspect.getsource(cls).splitlines()[1:]:
        text = line.strip()
        if text.startswith("#"):
            above.append(text[1:].strip())
            continue
        match = re.match(r"([A-Za-z_]\w*)\s*:[^#]*?(?:#\s*(.*))?$", text)
        if match and not text.startswith(("def ", "@", '"', "'")):
            docs[match[1]] = " ".join([*above, *([match[2]] if match[2] else [])])
        above = []
    return docs


def keys(cls: type = TrainConfig, prefix: str = "") -> list[str]:
    """Every dotted key of the schema (sections recursively)."""
    out = []
    for f in fields(cls):
        sub = _section_type(cls, f)
        out += keys(sub, f"{prefix}{f.name}.") if sub else [f"{prefix}{f.name}"]
    return out


def _section_type(cls: type, f) -> type | None:
    kind = typing.get_type_hints(cls)[f.name]
    return kind if is_dataclass(kind) else None


def int_keys(cls: type = TrainConfig, prefix: str = "") -> set[str]:
    """The dotted keys whose type is ``int`` or ``Optional[int]`` (what 1e5 may be written for)."""
    out, hints = set(), typing.get_type_hints(cls)
    for f in fields(cls):
        kind = hints[f.name]
        if is_dataclass(kind):
            out |= int_keys(kind, f"{prefix}{f.name}.")
        elif kind is int or kind == Optional[int]:
            out.add(f"{prefix}{f.name}")
    return out


def describe(cfg, cls: type = TrainConfig, prefix: str = "", algorithm: str | None = None
             ) -> list[tuple[str, str, str, Any, str]]:
    """``(key, type, default, value, meaning)`` of every key of a resolved config (of the algorithm's own
    section, not the other algorithms'). The default is the
    schema's, or ``<constructor>.<parameter>`` where a library constructor owns it (the algorithm's loss
    class or update rule for :func:`from_loss` / :func:`from_update` fields)."""
    rows, docs, hints = [], field_docs(cls), typing.get_type_hints(cls)
    algorithm = algorithm or cfg.algorithm
    for f in fields(cls):
        value = getattr(cfg, f.name)
        if is_dataclass(hints[f.name]):
            if not prefix and f.name in ALGORITHMS and f.name != algorithm:
                continue  # another algorithm's section: unused by this config
            rows += describe(value, hints[f.name], f"{prefix}{f.name}.", algorithm)
            continue
        source = f.metadata.get("default_from")
        if source:
            if source.startswith("@"):
                entry = ALGORITHMS.get(algorithm)
                source = getattr(entry, f"{source[1:]}_class", source) if entry else source
            default = f"{source.split(':')[-1]}.{f.metadata.get('param') or f.name}"
        elif f.default is not _NO_DEFAULT:
            default = repr(f.default)
        else:
            default = repr(f.default_factory())
        rows.append((f"{prefix}{f.name}", _type_name(hints[f.name]), default, value, docs.get(f.name, "")))
    return rows


def _type_name(kind) -> str:
    return re.sub(r"\btyping\.", "", getattr(kind, "__name__", None) if isinstance(kind, type) else str(kind))
