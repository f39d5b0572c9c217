"""What a run saves and restores, and how a file is refused that is not a checkpoint this version reads.

A checkpoint is a ``torch.save`` (zip format) of a dict of tensors, dicts, lists, tuples, strings, numbers,
booleans, None and ``bytes``, stamped ``"format_version": CHECKPOINT_FORMAT``. It is read back with
``torch.load(weights_only=True)``: nothing in the file can name a class or a function to call, so a ``.pt``
from elsewhere cannot run code here; it is refused with :class:`CheckpointError`, one line naming the file
and what is wrong.
"""
from __future__ import annotations

import pickle
import warnings
import zipfile
from pathlib import Path

import torch

from pg_torchrl._io import atomic_write

__all__ = ["CHECKPOINT_FORMAT", "CheckpointError", "save_checkpoint", "load_checkpoint"]

# 2: the exact-resume checkpoints (every RNG, the env state, the carried episodes, ...); 1 (unmarked): before
CHECKPOINT_FORMAT = 2
# what every pg_torchrl checkpoint of any format holds: tells an older one from some other dict
_USUAL_KEYS = ("actor", "config", "frames")


class CheckpointError(ValueError):
    """A file is missing, unreadable, not a pg_torchrl checkpoint, or of a format this version does not read."""


def save_checkpoint(path: str | Path, state: dict) -> None:
    """``torch.save`` through :func:`atomic_write`, stamped with ``format_version`` (unless ``state`` has one)."""
    state = {"format_version": CHECKPOINT_FORMAT, **state}
    atomic_write(path, lambda f: torch.save(state, f))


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
