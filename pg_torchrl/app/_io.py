"""Files written so that an interruption or a full disk never leaves a partial one."""
from __future__ import annotations

import errno
import os
from pathlib import Path

__all__ = ["WriteError", "atomic_write"]


class WriteError(OSError):
    """A run's file (checkpoint, log, config, figure) could not be written: one line naming the file and the
    OS error (no space, read-only filesystem, permission, ...)."""

    def __init__(self, path: str | Path, err: OSError):
        code = errno.errorcode.get(err.errno, "") if err.errno else ""
        reason = err.strerror or str(err) or type(err).__name__
        super().__init__(err.errno, f"cannot write {path}: {reason}" + (f" ({code})" if code else ""))
        self.path = Path(path)

    def __str__(self) -> str:
        return self.strerror


def atomic_write(path: str | Path, write) -> Path:
    """``write(file)`` into a temporary file beside ``path``, fsync, then an atomic rename: an interrupted
    write leaves the previous file intact, never a partial one. Any ``OSError`` on the way (no space,
    read-only, permission) removes the temporary file — the space it took is freed — and is raised as
    :class:`WriteError` naming ``path``; the previous file stays as it was."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as err:
        if isinstance(err, WriteError):
            raise
        raise WriteError(path, err) from None
    finally:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:  # the directory itself is gone or read-only: nothing was created there
            pass
    return path
