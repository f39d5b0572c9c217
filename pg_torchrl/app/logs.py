"""A run's logs through TorchRL's loggers (``torchrl.record.loggers``), flushed before each checkpoint and
cut back to it on resume."""
from __future__ import annotations

from pathlib import Path

from pg_torchrl.app._io import WriteError, atomic_write
from pg_torchrl.envs.compat import flush_logger

__all__ = ["make_logger", "log_scalars", "flush", "cut_csv_logs"]


def make_logger(backend: str, run_dir: Path):
    """``logger.backend``: ``csv`` (TorchRL's ``CSVLogger``), ``tensorboard`` or ``none`` (None)."""
    if backend == "csv":
        from torchrl.record.loggers import CSVLogger

        logger = CSVLogger(exp_name="logs", log_dir=str(run_dir))
        for sub in ("texts", "videos"):  # made by TorchRL's CSV logger, never written by a run
            d = run_dir / "logs" / sub
            if d.is_dir() and not any(d.iterdir()):
                d.rmdir()
        return logger
    if backend == "tensorboard":
        from torchrl.record.loggers import TensorboardLogger

        try:
            return TensorboardLogger(exp_name="logs", log_dir=str(run_dir))
        except ImportError:
            raise ImportError(
                "logger.backend=tensorboard needs the tensorboard package: "
                "pip install -c constraints.txt -e '.[tensorboard]' (or use logger.backend=csv)"
            ) from None
    return None


def log_scalars(logger, scalars: dict[str, float], step: int) -> None:
    """Each scalar at ``step``; a log that cannot be written raises :class:`~pg_torchrl.app._io.WriteError`."""
    if logger is not None:
        try:
            for key, value in scalars.items():
                logger.log_scalar(key, value, step=step)
        except OSError as err:
            raise WriteError(err.filename or _where(logger), err) from None


def flush(logger) -> None:
    """Everything logged so far on disk (a checkpoint is never ahead of its logs)."""
    if logger is not None:
        try:
            flush_logger(logger)
        except OSError as err:
            raise WriteError(err.filename or _where(logger), err) from None


def _where(logger) -> Path:
    return Path(getattr(logger, "log_dir", ".")) / getattr(logger, "exp_name", "logs")


def cut_csv_logs(run_dir: Path, frames: int) -> None:
    """A resumed run's CSV logs, cut back to the checkpoint: rows past its ``frames`` were written after it
    by the run that was killed, and will be written again (TensorBoard's event files cannot be cut). A line
    cut short (a write that stopped at a full disk or a kill) is dropped with them."""
    for csv in (run_dir / "logs" / "scalars").rglob("*.csv"):
        lines = csv.read_text().splitlines(keepends=True)
        kept = [line for line in lines if _step(line) is not None and _step(line) <= frames]
        if len(kept) != len(lines):
            atomic_write(csv, lambda f: f.write("".join(kept).encode()))


def _step(line: str) -> int | None:
    """The step of a whole ``step,value`` line; None for a partial or malformed one."""
    step, sep, value = line.partition(",")
    if not line.endswith("\n") or not sep:
        return None
    try:
        float(value)
        return int(float(step))
    except ValueError:
        return None
