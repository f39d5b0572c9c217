"""A run's logs through TorchRL's loggers (``torchrl.record.loggers``), flushed before each checkpoint and
cut back to it on resume."""
from __future__ import annotations

from pathlib import Path

from pg_torchrl.app._io import WriteError, atomic_write
from pg_torchrl.envs.compat import flush_logger

__all__ = ["make_logger", "log_scalars", "log_video", "flush", "close", "cut_csv_logs", "VIDEO_NEEDS"]


def make_logger(cfg, run_dir: Path):
    """``logger.backend`` through TorchRL's loggers: ``csv`` (``CSVLogger``), ``tensorboard``, ``wandb``
    (``WandbLogger``; ``logger.project``, ``logger.offline``, the run ``logger.run_id`` — set on a new run, so
    that a resume logs to the same one), ``mlflow`` (``MLFlowLogger``; the experiment ``logger.project`` on
    ``logger.tracking_uri``, by default a SQLite store ``mlflow.db`` in the run directory; a resume starts a new MLflow run
    in the same experiment, as TorchRL's logger cannot reopen one) or ``none`` (None). wandb and mlflow get the
    run's config as hyperparameters."""
    backend, run_dir = cfg.logger.backend, Path(run_dir)
    if backend == "csv":
        from torchrl.record.loggers import CSVLogger

        logger = CSVLogger(exp_name="logs", log_dir=str(run_dir))
        for sub in ("texts", "videos"):  # made by TorchRL's CSV logger, never written by a run
            d = run_dir / "logs" / sub
            if d.is_dir() and not any(d.iterdir()):
                d.rmdir()
        return logger
    if backend == "none":
        return None
    extra = {"tensorboard": "tensorboard", "wandb": "wandb", "mlflow": "mlflow"}[backend]
    try:
        if backend == "tensorboard":
            from torchrl.record.loggers import TensorboardLogger

            return TensorboardLogger(exp_name="logs", log_dir=str(run_dir))
        import importlib

        importlib.import_module(extra)  # TorchRL's loggers raise a bare ImportError without it
    except ImportError:
        raise ImportError(f"logger.backend={backend} needs the {extra} package: "
                          f"pip install -c constraints.txt -e '.[{extra}]' (or use logger.backend=csv)") from None
    from pg_torchrl.app.config import flat_dict, to_dict

    if backend == "wandb":
        import uuid

        from torchrl.record.loggers import WandbLogger

        if cfg.logger.run_id is None:  # saved in the config (and the checkpoint): a resume continues this run
            cfg.logger.run_id = uuid.uuid4().hex[:12]
        logger = WandbLogger(exp_name=run_dir.name, offline=cfg.logger.offline, save_dir=str(run_dir / "logs"),
                             id=cfg.logger.run_id, project=cfg.logger.project, log_env_packages=False)
    else:
        from torchrl.record.loggers import MLFlowLogger

        # a local SQLite store by default (MLflow 3 refuses its old file store), artifacts beside it
        uri = cfg.logger.tracking_uri or f"sqlite:///{(run_dir / 'mlflow.db').resolve()}"
        logger = MLFlowLogger(exp_name=cfg.logger.project, tracking_uri=uri, tags={"run_dir": str(run_dir)},
                              artifact_location=(run_dir / "mlartifacts").resolve().as_uri())
    logger.log_hparams({k: v if isinstance(v, (int, float, str, bool)) else str(v)
                        for k, v in flat_dict(to_dict(cfg)).items()})
    return logger


def close(logger) -> None:
    """End a wandb / mlflow run (the CSV and TensorBoard files are flushed at each checkpoint)."""
    experiment = getattr(logger, "experiment", None)
    if type(logger).__name__ == "WandbLogger" and hasattr(experiment, "finish"):
        experiment.finish()
    elif type(logger).__name__ == "MLFlowLogger":
        import mlflow

        mlflow.end_run()


def log_scalars(logger, scalars: dict[str, float], step: int) -> None:
    """Each scalar at ``step``; a log that cannot be written raises :class:`~pg_torchrl.app._io.WriteError`."""
    if logger is not None:
        try:
            for key, value in scalars.items():
                logger.log_scalar(key, value, step=step)
        except OSError as err:
            raise WriteError(err.filename or _where(logger), err) from None


# what a backend needs beyond the video extra to take a video: TorchRL's TensorboardLogger and WandbLogger
# encode the frames again with moviepy (torch's add_video imports moviepy.editor, which moviepy 2 removed)
VIDEO_NEEDS = {"tensorboard": ("moviepy.editor", "'moviepy<2'"), "wandb": ("moviepy", "moviepy")}


def log_video(logger, name: str, path: Path, frames: list, step: int, fps: int) -> None:
    """The video at ``path`` (its ``frames``: ``[H, W, 3]`` uint8 arrays) to the backends that take videos:
    tensorboard and wandb through TorchRL's ``log_video``; mlflow as an artifact of the run under ``videos/``
    (what TorchRL's ``MLFlowLogger.log_video`` does after encoding with torchcodec, which the file spares);
    csv: the file itself (TorchRL's ``CSVLogger.log_video`` would ``torch.save`` the raw frames, some 350 MB for a
    500-step CartPole episode)."""
    kind = type(logger).__name__
    if kind in ("TensorboardLogger", "WandbLogger"):
        import numpy as np
        import torch

        video = torch.from_numpy(np.stack(frames)).permute(0, 3, 1, 2).unsqueeze(0)  # [1, T, C, H, W]
        extra = {"format": path.suffix[1:]} if kind == "WandbLogger" else {}
        logger.log_video(name, video, step=step, fps=fps, **extra)
    elif kind == "MLFlowLogger":
        import mlflow

        mlflow.set_experiment(experiment_id=logger.id)
        mlflow.log_artifact(str(path), "videos")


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
