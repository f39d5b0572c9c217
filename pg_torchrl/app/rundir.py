"""A run's directory: claimed (named, created, never overwritten by accident) and locked for one process."""
from __future__ import annotations

import fcntl
import os
import shutil
import time
from pathlib import Path

from pg_torchrl.app.config import ConfigError

__all__ = ["RunDir"]

# what a run writes into its directory (logger.overwrite=true removes them, logs/ and videos/ before a new run)
RUN_FILES = ("checkpoint.pt", "config.yaml", "learning_curve.png")


class RunDir:
    """``path``: the run's directory, created. A default name (``<algorithm>_<env>_<estimator>_s<seed>_<time>``
    under ``logger.run_dir``) is made unique (``_2``, ``_3``, ... for runs started in the same second); a named
    one that already holds a run is refused unless ``logger.overwrite``. ``existing``: the directory of a
    checkpoint (resume, evaluate), which must exist.

    :meth:`lock` holds an exclusive ``flock`` on ``<path>/.lock``, refusing a second process; then it removes
    what a replaced run or a killed write left. :meth:`release` deletes the file and drops the lock (a killed
    process's lock is dropped by the OS; its file stays, and the next :meth:`lock` takes it over).

    Deleting a lock file races with a process that opened it just before: it would then lock a file that no
    longer has a name while a third process locks a new one. So the file is deleted while the lock is held,
    and :meth:`lock` accepts its lock only if ``.lock`` still names the file it locked (same inode), and
    otherwise tries again. :meth:`discard` removes the directory again if this object created it and nothing
    but the lock was ever written there (a run refused while it was being built)."""

    def __init__(self, cfg, path: str | Path | None = None, *, existing: bool = False):
        self._replace = False
        self._lock_file = None
        self._created = False  # this object made the directory (discard() may remove it)
        if existing:
            self.path = Path(path)
            if not self.path.is_dir():
                raise ConfigError(f"run directory {str(self.path)!r} does not exist")
        elif path is None and not cfg.logger.name:
            self.path = _unique(Path(cfg.logger.run_dir) / (
                f"{cfg.algorithm}_{_env_name(cfg)}_{cfg.estimator.name}_s{cfg.seed}_{time.strftime('%Y%m%d-%H%M%S')}"))
            self._created = True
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
            self._created = not self.path.exists()
            self.path.mkdir(parents=True, exist_ok=True)

    @property
    def locked(self) -> bool:
        return self._lock_file is not None

    def lock(self) -> None:
        path = self.path / ".lock"
        while True:
            f = open(path, "a+")
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                f.seek(0)
                pid = f.read().strip() or "?"
                f.close()
                raise ConfigError(f"run directory {str(self.path)!r} is in use by another process (pid {pid})") from None
            try:
                if os.stat(path).st_ino == os.fstat(f.fileno()).st_ino:
                    break  # the lock is on the file that .lock names
            except FileNotFoundError:
                pass
            f.close()  # its holder deleted it after we opened it: lock the file that is there now
        f.seek(0), f.truncate(), f.write(str(os.getpid())), f.flush()
        self._lock_file = f
        for stale in self.path.glob(".*.tmp*"):  # an atomic write killed before its rename
            stale.unlink()
        if self._replace:  # logger.overwrite=true on a directory that held a run
            self._replace = False
            for name in RUN_FILES:
                (self.path / name).unlink(missing_ok=True)
            for name in ("logs", "videos"):
                shutil.rmtree(self.path / name, ignore_errors=True)

    def release(self) -> None:
        """Delete ``.lock`` (still holding the lock: see the class docstring), then drop the lock."""
        if self._lock_file is not None:
            (self.path / ".lock").unlink(missing_ok=True)
            self._lock_file.close()
            self._lock_file = None

    def discard(self) -> None:
        """Release, and remove the directory if this object created it and it is empty."""
        self.release()
        if self._created:
            try:
                self.path.rmdir()  # only an empty directory: never a file of the user's
            except OSError:
                pass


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
