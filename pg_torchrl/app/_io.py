"""Files written so that an interruption never leaves a partial one."""
from __future__ import annotations

import os
from pathlib import Path


def atomic_write(path: str | Path, write) -> Path:
    """``write(file)`` into a temporary file beside ``path``, fsync, then an atomic rename: an interrupted
    write leaves the previous file intact, never a partial one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path
