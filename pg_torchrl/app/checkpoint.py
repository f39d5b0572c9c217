"""What a run saves and restores, and how a file is refused that is not a checkpoint this version reads.

A checkpoint is a ``torch.save`` (zip format) of a dict of tensors, dicts, lists, tuples, strings, numbers,
booleans, None and ``bytes``, stamped ``"format_version": CHECKPOINT_FORMAT``. It is read back with
``torch.load(weights_only=True)``: nothing in the file can name a class or a function to call, so a ``.pt``
from elsewhere cannot run code here; it is refused with :class:`CheckpointError`, one line naming the file
and what is wrong.
"""
from __future__ import annotations

import io
import pickle
import warnings
import zipfile
from pathlib import Path

import torch

from pg_torchrl.app._io import atomic_write
from pg_torchrl.envs.obs_norm import RunningObsNorm

__all__ = ["CHECKPOINT_FORMAT", "CheckpointError", "save_checkpoint", "load_checkpoint"]

# 2: the exact-resume checkpoints (every RNG, the env state, the carried episodes, ...); 1 (unmarked): before
CHECKPOINT_FORMAT = 2
# what every pg_torchrl checkpoint of any format holds: tells an older one from some other dict
_USUAL_KEYS = ("actor", "config", "frames")


class CheckpointError(ValueError):
    """A file is missing, unreadable, not a pg_torchrl checkpoint, or of a format this version does not read."""


def save_checkpoint(path: str | Path, state: dict) -> None:
    """``torch.save`` through :func:`atomic_write`, stamped with ``format_version`` (unless ``state`` has one).
    The state is serialized in memory first, so that a full disk or a read-only directory is an ``OSError``
    of the write itself (:class:`~pg_torchrl.app._io.WriteError`, naming ``path``), not an error inside
    torch's zip writer; the previous checkpoint stays intact."""
    state = {"format_version": CHECKPOINT_FORMAT, **state}
    buffer = io.BytesIO()
    torch.save(state, buffer)
    atomic_write(path, lambda f: f.write(buffer.getbuffer()))


def load_checkpoint(path: str | Path) -> dict:
    """The state dict saved at ``path``, loaded with ``weights_only=True`` onto the CPU; a file that is not a
    checkpoint this version reads raises :class:`CheckpointError` (missing, empty, truncated, foreign,
    older or newer format)."""
    path = Path(path)
    state = _load(path)
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: not a pg_torchrl checkpoint (it holds a {type(state).__name__}, "
                              "not a run's state dict)")
    version = state.get("format_version")
    if version == CHECKPOINT_FORMAT:
        return state
    if isinstance(version, int) and version > CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {version} was written by a newer pg_torchrl (this "
                              f"version reads format {CHECKPOINT_FORMAT}); upgrade pg_torchrl")
    if all(key in state for key in _USUAL_KEYS):
        raise CheckpointError(f"{path}: older format (written before pg_torchrl's exact-resume checkpoints); "
                              "retrain or evaluate with the version that wrote it")
    keys = ", ".join(repr(k) for k in list(state)[:5]) + (", ..." if len(state) > 5 else "")
    raise CheckpointError(f"{path}: not a pg_torchrl checkpoint (a dict with keys {keys or 'none'}; a run's "
                          f"checkpoint has 'format_version', {', '.join(map(repr, _USUAL_KEYS))}, ...)")


def _load(path: Path):
    """``torch.load(path, weights_only=True)``, each way it can fail as one :class:`CheckpointError` line."""
    if not path.exists():
        raise CheckpointError(f"{path}: no such file")
    if not path.is_file():
        raise CheckpointError(f"{path}: not a file")
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as err:
        raise CheckpointError(f"{path}: cannot read it: {err.strerror or err}") from None
    if not head:
        raise CheckpointError(f"{path}: empty file (0 bytes), not a checkpoint")
    # torch.save writes a zip archive whose directory is at its end: a cut-off write or copy loses it
    if not zipfile.is_zipfile(path):
        what = ("truncated or corrupted (a zip archive without its end)" if head == b"PK\x03\x04"
                else "not a checkpoint (not the zip archive that torch.save writes)")
        raise CheckpointError(f"{path}: {what}")
    try:
        with warnings.catch_warnings():  # e.g. torch's note on the pickle protocol: the error says it all
            warnings.simplefilter("ignore")
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        raise CheckpointError(
            f"{path}: not a pg_torchrl checkpoint: it holds objects other than tensors and plain containers "
            "(e.g. a pickled module); refused without loading them (weights_only), as they could run code"
        ) from None
    except Exception as err:  # a damaged archive: zip members, CRCs, storages
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise CheckpointError(f"{path}: corrupted checkpoint ({type(err).__name__}: {first[:200]})") from None


def run_state(trainer) -> dict:
    """Everything the rest of ``trainer``'s run depends on, between two iterations: networks, the update
    rule's state (optimizer, counter, carried episodes, β, ε), observation and reward statistics, every RNG
    (Python, numpy, torch), the envs (a :class:`~pg_torchrl.envs.VectorGymEnv` in this process: the
    gymnasium envs themselves, their episode counters and current observation), counters, the history and
    the annealing anchor. Plain tensors, numbers, strings and bytes: it loads with
    ``torch.load(weights_only=True)``."""
    from torchrl.checkpoint import GlobalRNGState

    from pg_torchrl.app.config import to_dict

    t = trainer
    env = t.vector_env
    return {
        "format_version": CHECKPOINT_FORMAT,
        "actor": t.actor.state_dict(),
        "critic": t.critic.state_dict() if t.critic is not None else None,
        "obs_norm": t.parts.obs_norm.state_dict() if t.parts.obs_norm is not None else None,
        "reward_norm": t.parts.reward_norm.state_dict() if t.parts.reward_norm is not None else None,
        "update": t.update.state_dict(),
        "config": to_dict(t.cfg),
        "iteration": t.iteration,
        "frames": t.frames,
        "seconds": t.seconds,
        "update_seconds": t.update_seconds,
        "history": dict(t.history.__dict__),
        "rng": GlobalRNGState().state_dict(),
        "env": env.run_state() if env is not None and t.frames else None,
        "schedule": {"start": t.schedule[0], "factor": t.schedule[1], "total_frames": t.cfg.collector.total_frames},
    }


def restore_run(trainer, state: dict, *, weights_only: bool = False) -> None:
    """Put :func:`run_state`'s ``state`` back into ``trainer``: the networks and observation statistics;
    unless ``weights_only``, also everything else, so that ``trainer.train()`` continues exactly where the
    checkpoint was taken. An env that cannot restore its state (not a
    :class:`~pg_torchrl.envs.VectorGymEnv` in this process) restarts from the config's seed, said on stderr."""
    import math
    import sys

    from torchrl.checkpoint import GlobalRNGState

    from pg_torchrl.app.evaluation import History

    t, parts = trainer, trainer.parts
    t.actor.load_state_dict(state["actor"])
    if t.critic is not None:
        if state["critic"] is None:
            raise ValueError("the checkpoint has no critic but the config asks for one (model.critic)")
        t.critic.load_state_dict(state["critic"])
    if parts.obs_norm is not None and state["obs_norm"] is not None:
        parts.obs_norm.load_state_dict(state["obs_norm"])
        parts.eval_obs_norm.load_state_dict(state["obs_norm"])
    if weights_only:
        return
    t.update.load_state_dict(state["update"])
    if parts.reward_norm is not None and state.get("reward_norm") is not None:
        parts.reward_norm.load_state_dict(state["reward_norm"])
    t.iteration, t.frames = state["iteration"], state["frames"]
    t.seconds = state.get("seconds", math.nan)  # NaN: a checkpoint from before training time was kept
    t.update_seconds = state.get("update_seconds", math.nan)
    t.history = History(**state["history"])
    missing = len(t.history.eval_return) - len(t.history.eval_seconds)
    t.history.eval_seconds = [math.nan] * missing + t.history.eval_seconds
    GlobalRNGState().load_state_dict(state["rng"])
    if state.get("env") is not None and t.vector_env is not None:
        t.vector_env.set_run_state(state["env"])  # the collector's first reset continues the envs
        if isinstance(parts.obs_norm, RunningObsNorm):  # that reset counts no observation (obs_norm.py)
            parts.obs_norm.skip_next_reset_count()
        t.env_restored = True
    elif t.frames and t.in_process and t.vector_env is None:
        print(f"notice: the env ({type(parts.env).__name__}) has no saved state: its envs restart from the "
              f"config's seed ({t.cfg.seed}); the networks, optimizer and counters continue exactly", file=sys.stderr)
    t.last_checkpoint = (t.frames, t.run_dir / "checkpoint.pt")
