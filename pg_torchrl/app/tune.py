"""``pg-torchrl tune``: an Optuna study over a config — TPE sampling, median pruning on the evaluation returns
as training goes, trials in one or several processes, resumable from its storage.

A search space is a YAML mapping of config keys to Optuna's ``suggest_*`` arguments::

    optim.lr: {type: float, low: 1.0e-5, high: 2.0e-3, log: true}
    optim.epochs: {type: categorical, choices: [1, 5, 10, 20]}
    estimator.gamma: {type: float, low: 1.0e-4, high: 0.03, log: true, one_minus: true}   # γ = 1 − x
    model.hidden_sizes: {type: categorical, choices: [[64], [64, 64], [256, 256]]}

``type: int | float`` take ``low``, ``high`` and optionally ``log`` or ``step``; ``categorical`` takes
``choices`` (any YAML values; lists are offered to Optuna by their text). ``one_minus: true`` samples x and sets
the key to 1 − x (RL Zoo's way of searching γ and λ near 1). A trial's value is its final evaluation return;
at every evaluation (``eval.interval``) the trial reports its mean return and the median pruner may stop it.

The study's directory (``<logger.run_dir>/<logger.name or tune_<config>>``) holds ``trials/trial_NNNN/``
(each trial's run), ``trials.csv`` (one row a trial), ``best.yaml`` (the best trial's config, which
``pg-torchrl train`` takes) and, unless ``--storage`` says otherwise, ``study.log`` (Optuna's journal file).
``--trials N`` is the study's total: run again, it continues to N.
"""
from __future__ import annotations

import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from pg_torchrl.app.config import ConfigError

__all__ = ["load_space", "tune", "TuneResult"]

ROOT_SPACES = Path(__file__).resolve().parents[2] / "configs" / "search"
_FIELDS = {"float": {"type", "low", "high", "log", "step", "one_minus"}, "int": {"type", "low", "high", "log", "step"},
           "categorical": {"type", "choices"}}


def load_space(path: str | Path) -> dict[str, dict]:
    """A search space file, checked: one line naming the key and what is wrong."""
    from omegaconf import OmegaConf

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"search space {str(path)!r} does not exist")
    try:
        space = OmegaConf.to_container(OmegaConf.load(path))
    except Exception as err:
        raise ConfigError(f"{path}: cannot parse YAML: {err}") from None
    if not isinstance(space, dict) or not space:
        raise ConfigError(f"{path}: a search space is a non-empty mapping of config keys to suggest arguments")
    flat = {}
    for key, spec in _flatten(space).items():
        kind = spec.get("type") if isinstance(spec, dict) else None
        if kind not in _FIELDS:
            raise ConfigError(f"{path}: {key}: type must be one of {tuple(_FIELDS)}, got {kind!r}")
        unknown = set(spec) - _FIELDS[kind]
        if unknown:
            raise ConfigError(f"{path}: {key}: unknown field(s) {sorted(unknown)} for type {kind} "
                              f"(allowed: {sorted(_FIELDS[kind])})")
        if kind == "categorical":
            if not isinstance(spec.get("choices"), list) or not spec["choices"]:
                raise ConfigError(f"{path}: {key}: categorical needs a non-empty list of choices")
        else:
            low, high = spec.get("low"), spec.get("high")
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in (low, high)) or not low < high:
                raise ConfigError(f"{path}: {key}: {kind} needs numbers low < high, got low={low!r} high={high!r}")
            if spec.get("log") and spec.get("step") is not None:
                raise ConfigError(f"{path}: {key}: log and step cannot be combined (Optuna's rule)")
            if spec.get("log") and low <= 0:
                raise ConfigError(f"{path}: {key}: log needs low > 0, got {low}")
        flat[key] = spec
    return flat


def _flatten(space: dict, prefix: str = "") -> dict:
    """``{"optim": {"lr": {...}}}`` and ``{"optim.lr": {...}}`` alike, as dotted keys."""
    out = {}
    for key, value in space.items():
        if isinstance(value, dict) and "type" not in value:
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def suggest(trial, space: dict[str, dict]) -> list[str]:
    """The trial's ``key=value`` overrides for ``space``."""
    overrides = []
    for key, spec in space.items():
        kind = spec["type"]
        if kind == "categorical":
            choices = spec["choices"]
            if all(c is None or isinstance(c, (bool, int, float, str)) for c in choices):
                value = trial.suggest_categorical(key, choices)
            else:  # Optuna stores scalars only: offer the choices by their text
                labels = [json.dumps(c) for c in choices]
                value = choices[labels.index(trial.suggest_categorical(key, labels))]
        elif kind == "int":
            value = trial.suggest_int(key, int(spec["low"]), int(spec["high"]), log=bool(spec.get("log")),
                                      step=int(spec.get("step") or 1))
        else:
            value = trial.suggest_float(key, float(spec["low"]), float(spec["high"]), log=bool(spec.get("log")),
                                        step=spec.get("step"))
            if spec.get("one_minus"):
                value = 1.0 - value
                trial.set_user_attr(key, value)
        overrides.append(f"{key}={_text(value)}")
    return overrides


def _text(value) -> str:
    if value is None:
        return "null"
    return value if isinstance(value, str) else json.dumps(value)


@dataclass
class TuneResult:
    directory: Path
    best_value: float
    best_config: Path
    table: Path
    trials: int


def tune(config: str | Path, overrides: list[str] | tuple[str, ...] = (), *, trials: int, jobs: int = 1,
         storage: str | None = None, space: str | Path | None = None) -> TuneResult:
    """Run (or continue) the study to ``trials`` trials; returns where it went and the best value."""
    import multiprocessing

    from pg_torchrl.app.config import flat_dict, load_config, to_dict

    try:
        import optuna  # noqa: F401
    except ImportError:
        raise ImportError("pg-torchrl tune needs optuna: pip install -c constraints.txt -e '.[tune]'") from None
    if trials < 1 or jobs < 1:
        raise ConfigError(f"--trials and --jobs must be >= 1, got {trials} and {jobs}")
    base = load_config(config, overrides)
    space_path = Path(space) if space is not None else ROOT_SPACES / f"{base.algorithm}.yaml"
    if space is None and not space_path.is_file():
        raise ConfigError(f"no default search space for algorithm {base.algorithm!r} ({space_path}): pass --space")
    spec = load_space(space_path)
    known = set(flat_dict(to_dict(base)))
    for key in spec:
        if key not in known:
            raise ConfigError(f"{space_path}: {key!r} is not a config key")
    directory = Path(base.logger.run_dir) / (base.logger.name or f"tune_{Path(config).stem}")
    directory.mkdir(parents=True, exist_ok=True)
    storage = storage or str(directory / "study.log")
    lock = _lock(directory)  # one tuning command per study directory (its RUNNING trials are its own)
    job = _Job(str(config), list(overrides), spec, storage, directory)
    study = job.study(seed=base.seed)
    _fail_stale(study)
    left = max(trials - len(study.trials), 0)
    shares = [left // jobs + (i < left % jobs) for i in range(jobs)]  # the trials each process runs
    if jobs == 1:
        job.run(0, left)
    else:  # the processes share the study through its storage
        ctx = multiprocessing.get_context("spawn")
        procs = [ctx.Process(target=job.run, args=(i, n)) for i, n in enumerate(shares) if n]
        for p in procs:
            p.start()
        for p in procs:
            p.join()
        bad = [p.exitcode for p in procs if p.exitcode]
        if bad:
            raise RuntimeError(f"{len(bad)} tuning process(es) failed (exit codes {bad}); the study continues "
                               f"with `pg-torchrl tune {config} --trials {trials} --storage {storage}`")
    study = job.study(seed=base.seed)
    table = _write_table(study, directory / "trials.csv")
    done = [t for t in study.trials if t.value is not None and t.state.name == "COMPLETE"]
    if not done:
        raise RuntimeError(f"no trial of {directory} completed (see {table})")
    best = max(done, key=lambda t: t.value)
    cfg = load_config(config, [*overrides, *best.user_attrs["overrides"]])
    cfg.logger.name = None
    best_path = directory / "best.yaml"
    from pg_torchrl.app._io import atomic_write
    from omegaconf import OmegaConf

    header = (f"# pg-torchrl tune: trial {best.number} of {directory}, final evaluation return {best.value:.2f}\n"
              f"# overrides: {' '.join(best.user_attrs['overrides'])}\n")
    atomic_write(best_path, lambda f: f.write((header + OmegaConf.to_yaml(OmegaConf.create(to_dict(cfg)))).encode()))
    print(f"best: trial {best.number}, return {best.value:.2f}; config {best_path}; table {table}", flush=True)
    lock.close()
    return TuneResult(directory, float(best.value), best_path, table, len(study.trials))


class _Job:
    """What each tuning process needs (picklable): the study's storage, the objective."""

    def __init__(self, config: str, overrides: list[str], space: dict, storage: str, directory: Path):
        self.config, self.overrides, self.space, self.storage = config, overrides, space, storage
        self.directory = directory

    def study(self, seed: int):
        import optuna

        storage = self.storage
        if "://" not in storage:  # a path: Optuna's journal file (safe with several processes)
            from optuna.storages import JournalStorage
            from optuna.storages.journal import JournalFileBackend

            storage = JournalStorage(JournalFileBackend(storage))
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        return optuna.create_study(
            study_name=self.directory.name, storage=storage, direction="maximize", load_if_exists=True,
            sampler=optuna.samplers.TPESampler(seed=seed),
            pruner=optuna.pruners.MedianPruner(n_startup_trials=2, n_warmup_steps=0))

    def run(self, worker: int, n_trials: int) -> None:
        from pg_torchrl.app.config import load_config

        base = load_config(self.config, self.overrides)
        if n_trials > 0:  # a sampler seed per process: they draw different trials
            self.study(seed=base.seed + worker).optimize(self.objective, n_trials=n_trials, catch=(ConfigError,))

    def objective(self, trial) -> float:
        from pg_torchrl.app.config import load_config

        sampled = suggest(trial, self.space)
        trial.set_user_attr("overrides", sampled)
        cfg = load_config(self.config, [*self.overrides, *sampled, f"logger.run_dir={self.directory / 'trials'}",
                                        f"logger.name=trial_{trial.number:04d}", "logger.progress=false", "logger.print_every=0",
                                        "logger.overwrite=true"])
        summary = _pruned_trainer(trial)(cfg).train()
        print(f"trial {trial.number}: return {summary['eval_return']:.2f} ({' '.join(sampled)})", flush=True)
        return float(summary["eval_return"])


def _pruned_trainer(trial):
    """A Trainer that reports each evaluation to ``trial`` and stops when the pruner says so."""
    import optuna

    from pg_torchrl.app.trainer import Trainer

    class TrialTrainer(Trainer):
        def evaluate(self):
            mean, std = super().evaluate()
            trial.report(mean, step=self.frames)
            if trial.should_prune():
                raise optuna.TrialPruned(f"pruned at {self.frames} frames (return {mean:.2f})")
            return mean, std

    return TrialTrainer


def _lock(directory: Path):
    import fcntl

    f = open(directory / ".lock", "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise ConfigError(f"study directory {str(directory)!r} is in use by another pg-torchrl tune") from None
    return f


def _fail_stale(study) -> None:
    """Trials left RUNNING by a killed study are failed (they will never report), so the count continues."""
    from optuna.trial import TrialState

    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study.tell(t.number, state=TrialState.FAIL)
        print(f"notice: trial {t.number} was left running by an interrupted study: marked failed", file=sys.stderr)


def _write_table(study, path: Path) -> Path:
    keys = sorted({k for t in study.trials for k in t.params})
    from pg_torchrl.app._io import atomic_write

    def write(f):
        import io

        text = io.StringIO()
        w = csv.writer(text)
        w.writerow(["number", "state", "value", "last_step", *keys])
        for t in study.trials:
            value = "" if t.value is None or (isinstance(t.value, float) and math.isnan(t.value)) else f"{t.value:.4f}"
            w.writerow([t.number, t.state.name, value, t.last_step if t.last_step is not None else "",
                        *[t.user_attrs.get(k, t.params.get(k, "")) for k in keys]])  # one_minus: 1 − x
        f.write(text.getvalue().encode())

    return atomic_write(path, write)
