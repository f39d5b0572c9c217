"""A run's directory: claimed (named, created, never overwritten by accident) and locked for one process."""
from __future__ import annotations

import fcntl
import os
import shutil
import time
from pathlib import Path

from pg_torchrl.app.config import ConfigError

__all__ = ["RunDir"]

# what a run writes into its directory (logger.overwrite=true removes them before a new run)
RUN_FILES = ("checkpoint.pt", "config.yaml", "learning_curve.png")


class RunDir:
    """``path``: the run's directory, created. A default name (``<algorithm>_<env>_<estimator>_s<seed>_<time>``
    under ``logger.run_dir``) is made unique (``_2``, ``_3``, ... for runs started in the same second); a named
    one that already holds a run is refused unless ``logger.overwrite``. ``existing``: the directory of a
    checkpoint (resume, evaluate), which must exist.

    :meth:`lock` holds an exclusive lock on ``<path>/.lock`` (released by :meth:`release`, or by the OS if the
    process dies), refusing a second process; then it removes what a replaced run or a killed write left."""

    def __init__(self, cfg, path: str | Path | None = None, *, existing: bool = False):
        self._replace = False
        self._lock_file = None
        if existing:
            self.path = Path(path)
            if not self.path.is_dir():
                raise ConfigError(f"run directory {str(self.path)!r} does not exist")
        elif path is None and not cfg.logger.name:
            self.path = _unique(Path(cfg.logger.run_dir) / (
                f"{cfg.algorithm}_{_env_name(cfg)}_{cfg.estimator.name}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}"))
        else:
            self.path = Path(path) if path is not None else Path(cfg.logger.run_dir) / cfg.logger.name
            held = [p.name for p in (self.path / "checkpoint.pt", self.path / "config.yaml", self.path / "logs")
                    if p.exists()]
            self._replace = bool(held)
            if held and not cfg.logger.overwrite:
                raise ConfigError(
                    f"run directory {str(self.path)!r} already holds a run ({', '.join(held)}): choose another "
                    f"logger.name, continue it with `pg-torchrl resume {self.path / 'checkpoint.pt'}`, or replace "
                    "it with logger.overwrite=true")
            self.path.mkdir(parents=True, exist_ok=True)

    @property
    def locked(self) -> bool:
        return self._lock_file is not None

    def lock(self) -> None:
        f = open(self.path / ".lock", "a+")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            pid = f.read().strip() or "?"
            f.close()
            raise ConfigError(f"run directory {str(self.path)!r} is in use by another process (pid {pid})") from None
        f.seek(0), f.truncate(), f.write(str(os.getpid())), f.flush()
        self._lock_file = f
        for stale in self.path.glob(".*.tmp*"):  # an atomic write killed before its rename
            stale.unlink()
        if self._replace:  # logger.overwrite=true on a directory that held a run
            self._replace = False
            for name in RUN_FILES:
                (self.path / name).unlink(missing_ok=True)
            shutil.rmtree(self.path / "logs", ignore_errors=True)

    def release(self) -> None:
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None


def _env_name(cfg) -> str:
    return cfg.env.id.replace(":", "_").replace("/", "_") if cfg.env.id else "own-env"


def _unique(base: Path) -> Path:
    base.parent.mkdir(parents=True, exist_ok=True)
    for k in range(1, 10_000):
        path = base if k == 1 else base.with_name(f"{base.name}_{k}")
        try:
            path.mkdir()  # atomic: two processes never get the same directory
            return path
        except FileExistsError:
            continue
    raise ConfigError(f"no free run directory name beside {str(base)!r}")
