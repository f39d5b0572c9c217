"""Loading a config: the YAML and ``key=value`` overrides onto the schema, then the constructors' defaults,
then the rules.

:func:`load_config` runs three stages. (1) :func:`parse_config`, without torch: the YAML is merged onto the
schema (:mod:`pg_torchrl.app.schema`) with OmegaConf, then the overrides, so an unknown key (with a
did-you-mean), a value of the wrong type, bad YAML or a missing file fail at once naming the key; an int field
takes ``1e5`` as the integer it denotes and refuses ``1.5e3``. (2) :func:`resolve_defaults`: each key the
config leaves unset whose default a library constructor owns gets that constructor's default (the
algorithm's loss or update rule for ``optim.epochs`` and the like). (3) :func:`~pg_torchrl.app.validation.validate`
(the rules the types cannot express) and :func:`~pg_torchrl.app.validation.check_runnable` (what this
machine must provide: the env, the device, the run directory). A ``collector.total_frames`` that is not a
whole number of batches is rounded up to one, with a notice on stderr. :func:`check_resume` refuses what a
resumed run cannot change.
"""
from __future__ import annotations

import difflib
import sys
import typing
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

from pg_torchrl.app.algorithms import ALGORITHMS, load
from pg_torchrl.app.schema import ConfigError, TrainConfig, int_keys, keys
from pg_torchrl.app.validation import check_runnable, validate

__all__ = ["TrainConfig", "ConfigError", "load_config", "parse_config", "resolve_defaults", "apply_overrides",
           "validate", "check_runnable", "to_dict", "from_dict", "config_differences", "check_resume"]


def _did_you_mean(key: str) -> str:
    close = difflib.get_close_matches(key, keys(), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def _coerce_ints(data: Any, source: str) -> Any:
    """``data`` with every float given for an int key as that int (``1e5`` → 100000); a float with a
    fractional part there raises naming the key."""
    ints = int_keys()

    def walk(node, prefix):
        if not isinstance(node, dict):
            return node
        out = {}
        for k, v in node.items():
            key = f"{prefix}{k}"
            if key in ints and isinstance(v, float):
                if not v.is_integer():
                    raise ConfigError(f"{source}: {key}={v!r}: expected an integer")
                v = int(v)
            out[k] = walk(v, f"{key}.")
        return out

    return walk(OmegaConf.to_container(data) if isinstance(data, DictConfig) else data, "")


def _merge(base: DictConfig, other: Any, source: str) -> DictConfig:
    try:
        return OmegaConf.merge(base, _coerce_ints(other, source))
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None)
        msg = str(err).split("\n")[0]
        hint = _did_you_mean(key) if isinstance(err, ConfigKeyError) and key else ""
        raise ConfigError(f"{source}: {msg}" + (f" (key: {key})" if key else "") + hint) from None


def parse_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = (),
                 base: TrainConfig | None = None) -> DictConfig:
    """Stage 1, without torch: the YAML at ``path`` (or ``base``, or the schema's defaults) with ``key=value``
    overrides, checked for unknown keys and types; the keys whose defaults the constructors own are still
    missing unless set."""
    cfg = OmegaConf.structured(TrainConfig if base is None else base)
    if path is not None:
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"config file {str(path)!r} does not exist")
        try:
            data = OmegaConf.load(path)
        except Exception as err:  # YAML syntax
            raise ConfigError(f"{path}: cannot parse YAML: {' '.join(str(err).split())}") from None
        cfg = _merge(cfg, data, str(path))
    bad = [o for o in overrides if "=" not in o or o.startswith("=")]
    if bad:
        raise ConfigError(f"overrides must look like key=value, got {bad}")
    if overrides:
        try:
            dotlist = OmegaConf.from_dotlist(list(overrides))
        except OmegaConfBaseException as err:
            raise ConfigError(f"overrides: {str(err).splitlines()[0]}") from None
        cfg = _merge(cfg, dotlist, "override")
    if cfg.algorithm not in ALGORITHMS:
        raise ConfigError(f"algorithm={cfg.algorithm!r}: expected one of {tuple(ALGORITHMS)}")
    backend = None if OmegaConf.is_missing(cfg.env, "backend") else cfg.env.backend  # unset: make_env's default
    if cfg.env.id is not None and backend != "envpool":  # gymnasium alone: before torch is imported
        from pg_torchrl._env_ids import check_env_id

        try:
            check_env_id(cfg.env.id)
        except ValueError as err:
            raise ConfigError(f"env.id: {err}") from None
    return cfg


def resolve_defaults(cfg: DictConfig) -> DictConfig:
    """Stage 2: every key still missing gets the default of the constructor that owns it (the field's
    ``default_from``: a ``"module:callable"``, or the algorithm's loss class / update rule); a loss class
    without such a parameter gives ``None`` (the key is not passed)."""
    from pg_torchrl._defaults import default_of

    def owners(name: str) -> dict:
        entry = ALGORITHMS[name]
        return {"@loss": entry.loss_class, "@update": entry.update_class}

    def fill(node: DictConfig, cls: type, owner: dict) -> None:
        hints = typing.get_type_hints(cls)
        for f in fields(cls):
            if is_dataclass(hints[f.name]):  # an algorithm's own section: its own loss and update rule
                fill(node[f.name], hints[f.name], owners(f.name) if f.name in ALGORITHMS else owner)
                continue
            source = f.metadata.get("default_from")
            if source is None or not OmegaConf.is_missing(node, f.name):
                continue
            try:
                value = default_of(load(owner.get(source, source)), f.metadata.get("param") or f.name)
            except KeyError:
                if source != "@loss":
                    raise
                value = None  # this loss class has no such coefficient
            node[f.name] = list(value) if isinstance(value, tuple) else value

    fill(cfg, TrainConfig, owners(cfg.algorithm))
    return cfg


def load_config(path: str | Path | None = None, overrides: list[str] | tuple[str, ...] = ()) -> TrainConfig:
    """Load a YAML config onto the schema, apply ``key=value`` overrides, fill the constructors' defaults,
    validate; returns a TrainConfig."""
    return _finish(parse_config(path, overrides))


def apply_overrides(cfg: TrainConfig, overrides: list[str] | tuple[str, ...] = ()) -> TrainConfig:
    """``cfg`` with ``key=value`` overrides applied, validated."""
    return _finish(parse_config(None, overrides, base=cfg))


def _finish(cfg: DictConfig) -> TrainConfig:
    out: TrainConfig = OmegaConf.to_object(resolve_defaults(cfg))
    _round_up_budget(out)
    validate(out)
    check_runnable(out)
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


def config_differences(a: TrainConfig, b: TrainConfig) -> list[str]:
    """The dotted keys whose values differ between two configs (to check that two arms of an
    experiment differ only where intended)."""

    fa, fb = flat_dict(to_dict(a)), flat_dict(to_dict(b))
    return sorted(k for k in fa.keys() | fb.keys() if fa.get(k) != fb.get(k))


def flat_dict(d: dict, prefix: str = "") -> dict:
    """A nested dict as ``{dotted key: value}``."""
    out = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(flat_dict(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def to_dict(cfg: TrainConfig) -> dict:
    return OmegaConf.to_container(OmegaConf.structured(cfg))


def from_dict(data: dict) -> TrainConfig:
    """A saved config (a checkpoint's): keys it lacks take today's defaults."""
    return _finish(_merge(OmegaConf.structured(TrainConfig), data, "checkpoint config"))


# What a resumed run cannot change: the networks the checkpoint holds (their kind, shape and inputs), what they
# were trained on, and the rollout shape the collector, the carried episodes and the schedules were built for.
RESUME_FIXED = ("algorithm", "env.id", "env.num_envs", "env.normalize_obs", "env.running_obs_norm",
                "env.obs_norm_counts", "env.normalize_reward", "collector.frames_per_batch", "collector.num_workers",
                "model.")


def check_resume(saved: TrainConfig, new: TrainConfig, frames: int) -> None:
    """Refuse resume overrides that the checkpoint cannot continue: a change of ``algorithm``, ``env.id``,
    ``env.num_envs``, ``env.normalize_obs``, ``env.running_obs_norm``, ``env.obs_norm_counts``,
    ``env.normalize_reward``, ``collector.frames_per_batch``, ``collector.num_workers`` or any ``model.*`` key, or a
    ``collector.total_frames`` below the ``frames`` the checkpoint has already trained (equal: the run just
    ends). Raises :class:`ConfigError` naming the keys with their saved and new values."""
    changed = [k for k in config_differences(saved, new)
               if any(k == f or (f.endswith(".") and k.startswith(f)) for f in RESUME_FIXED)]
    if changed:
        old, now = flat_dict(to_dict(saved)), flat_dict(to_dict(new))
        what = ", ".join(f"{k} ({old.get(k)!r} in the checkpoint, {now.get(k)!r} asked)" for k in changed)
        raise ConfigError(f"resume cannot change {what}; start a new run with pg-torchrl train instead")
    if new.collector.total_frames < frames:
        raise ConfigError(f"collector.total_frames={new.collector.total_frames} is smaller than the checkpoint's "
                          f"frames ({frames}): refused (a resume continues a run; it cannot shorten it)")
