"""Experiment loggers through TorchRL's own: wandb (offline) and mlflow (a local SQLite store) get the run's
config as hyperparameters and its scalars; a resumed wandb run continues the same run id."""
from __future__ import annotations

from pathlib import Path

import pytest

from pg_torchrl.app.config import load_config
from pg_torchrl.app.trainer import Trainer, trainer_from_checkpoint

CONFIG = Path(__file__).parent.parent / "configs" / "ppo_cartpole.yaml"
TINY = ["collector.total_frames=512", "eval.interval=1", "logger.log_interval=1", "eval.episodes=2", "logger.checkpoint_interval=1",
        "logger.progress=false", "logger.name=run"]


def test_wandb_offline_logs_the_config_and_resume_continues_the_run(tmp_path, monkeypatch):
    pytest.importorskip("wandb", reason="logger.backend=wandb: pip install -c constraints.txt -e '.[wandb]'")
    monkeypatch.setenv("WANDB_SILENT", "true")
    monkeypatch.setenv("WANDB_MODE", "offline")
    cfg = load_config(CONFIG, [*TINY, "logger.backend=wandb", "logger.offline=true", f"logger.run_dir={tmp_path}"])
    summary = Trainer(cfg).train()
    run_id = cfg.logger.run_id
    assert run_id and len(run_id) == 12
    runs = sorted((tmp_path / "run" / "logs" / "wandb").glob(f"offline-run-*-{run_id}"))
    assert len(runs) == 1 and any(runs[0].glob("*.wandb"))
    again, state = trainer_from_checkpoint(summary["checkpoint"], ["collector.total_frames=768"], resume=True)
    assert state["config"]["logger"]["run_id"] == run_id == again.cfg.logger.run_id
    again.train()
    assert len(sorted((tmp_path / "run" / "logs" / "wandb").glob(f"offline-run-*-{run_id}"))) == 2  # same id


def test_mlflow_file_store_gets_params_and_metrics(tmp_path):
    pytest.importorskip("mlflow", reason="logger.backend=mlflow: pip install -c constraints.txt -e '.[mlflow]'")
    cfg = load_config(CONFIG, [*TINY, "logger.backend=mlflow", f"logger.run_dir={tmp_path}"])
    Trainer(cfg).train()
    import mlflow

    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'run' / 'mlflow.db'}")
    experiment = mlflow.get_experiment_by_name("pg_torchrl")
    (run,) = mlflow.search_runs([experiment.experiment_id], output_format="list")
    assert run.data.params["algorithm"] == "ppo" and run.data.params["env.id"] == "CartPole-v1"
    assert "eval/episode_return" in run.data.metrics and "train/fps" in run.data.metrics


def test_a_missing_logger_package_is_one_line(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "wandb", None)  # `import wandb` raises ImportError, as without the package
    cfg = load_config(CONFIG, [*TINY, "logger.backend=wandb", f"logger.run_dir={tmp_path}"])
    with pytest.raises(ImportError, match=r"logger.backend=wandb needs the wandb package: pip install .*\[wandb\]"):
        Trainer(cfg)
