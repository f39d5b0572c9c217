"""``pg-torchrl tune`` on a tiny budget: it samples the space, prunes on the evaluation returns, resumes from
its storage to the total asked, runs trials in several processes, and writes a best.yaml that trains."""
from __future__ import annotations

import csv
from pathlib import Path

import pytest

optuna = pytest.importorskip("optuna", reason="tuning: pip install -c constraints.txt -e '.[tune]'")

from pg_torchrl.app.config import ConfigError, load_config  # noqa: E402
from pg_torchrl.app.trainer import Trainer  # noqa: E402
from pg_torchrl.app.tune import ROOT_SPACES, load_space, tune  # noqa: E402

CONFIG = Path(__file__).parent.parent / "configs" / "ppo_cartpole.yaml"
TINY = ["collector.total_frames=1024", "eval.interval=1", "eval.episodes=2", "logger.checkpoint_interval=0",
        "logger.backend=none"]


def _space(tmp_path, text: str) -> Path:
    path = tmp_path / "space.yaml"
    path.write_text(text)
    return path


def _rows(path: Path) -> list[dict]:
    return list(csv.DictReader(path.open()))


def test_a_study_prunes_resumes_and_writes_a_config_that_trains(tmp_path):
    space = _space(tmp_path, "optim.lr: {type: categorical, choices: [3.0e-3, 1.0e-8]}\n"
                             "estimator.gamma: {type: float, low: 0.01, high: 0.05, one_minus: true}\n"
                             "model.hidden_sizes: {type: categorical, choices: [[16], [32, 32]]}\n")
    common = [*TINY, f"logger.run_dir={tmp_path}", "logger.name=study"]
    first = tune(CONFIG, common, trials=3, space=space)
    assert first.trials == 3
    again = tune(CONFIG, common, trials=6, space=space)  # continues the study to 6: three more
    rows = _rows(again.table)
    assert [int(r["number"]) for r in rows] == list(range(6)) and again.trials == 6
    assert {r["state"] for r in rows} <= {"COMPLETE", "PRUNED"} and any(r["state"] == "PRUNED" for r in rows)
    assert all(0.95 <= float(r["estimator.gamma"]) <= 0.99 for r in rows)  # the table shows γ = 1 − x
    assert (tmp_path / "study" / "trials" / "trial_0005").is_dir()
    # best.yaml is the best trial's config: pg-torchrl train takes it
    cfg = load_config(again.best_config, ["collector.total_frames=256", "eval.interval=0", "eval.episodes=2",
                                          f"logger.run_dir={tmp_path}", "logger.name=best", "logger.backend=none"])
    best = max((r for r in rows if r["state"] == "COMPLETE"), key=lambda r: float(r["value"]))
    assert cfg.optim.lr == pytest.approx(float(best["optim.lr"]))
    assert cfg.estimator.gamma == pytest.approx(float(best["estimator.gamma"]))
    assert Trainer(cfg).train()["frames"] == 256


def test_trials_in_two_processes_share_the_study(tmp_path):
    space = _space(tmp_path, "optim.lr: {type: float, low: 1.0e-4, high: 3.0e-3, log: true}\n")
    result = tune(CONFIG, [*TINY, "collector.total_frames=512", f"logger.run_dir={tmp_path}", "logger.name=s"],
                  trials=2, jobs=2, space=space)
    rows = _rows(result.table)
    assert len(rows) == 2 and {r["state"] for r in rows} <= {"COMPLETE", "PRUNED"}


@pytest.mark.parametrize("text, message", [
    ("optim.lr: {type: loguniform, low: 1, high: 2}", r"optim.lr: type must be one of"),
    ("optim.lr: {type: float, low: 2.0, high: 1.0}", r"optim.lr: float needs numbers low < high"),
    ("optim.lr: {type: float, low: 0.0, high: 1.0, log: true}", r"log needs low > 0"),
    ("optim.lr: {type: float, low: 0.1, high: 1.0, lg: true}", r"unknown field\(s\) \['lg'\]"),
    ("optim.epochs: {type: categorical, choices: []}", r"categorical needs a non-empty list"),
])
def test_a_bad_space_is_one_line_naming_the_key(tmp_path, text, message):
    with pytest.raises(ConfigError, match=message):
        load_space(_space(tmp_path, text))


def test_a_space_key_the_config_lacks_is_named(tmp_path):
    space = _space(tmp_path, "optim.learning_rate: {type: float, low: 0.1, high: 1.0}\n")
    with pytest.raises(ConfigError, match=r"'optim.learning_rate' is not a config key"):
        tune(CONFIG, [*TINY, f"logger.run_dir={tmp_path}"], trials=1, space=space)


@pytest.mark.parametrize("algorithm", ["ppo", "a2c", "trpo"])
def test_the_shipped_spaces_load(algorithm):
    assert load_space(ROOT_SPACES / f"{algorithm}.yaml")
