"""Longer learning runs over several seeds (``python -m pytest -m learning``; excluded by default)."""
import pytest
from conftest import run_config

from pg_torchrl.app.trainer import Trainer

pytestmark = pytest.mark.learning


def steps_to(cfg_name, seed, frames, threshold, tmp_path, *extra):
    cfg = run_config(cfg_name, tmp_path, f"seed={seed}", f"collector.total_frames={frames}", "logger.backend=none",
                     "logger.checkpoint_interval=0", *extra)
    trainer = Trainer(cfg)
    trainer.train()
    return trainer.history.first_reach(threshold)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reinforce_solves_cartpole(seed, tmp_path):
    assert steps_to("reinforce_cartpole.yaml", seed, 160_000, 475, tmp_path, "eval.interval=2") is not None


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a2c_solves_cartpole(seed, tmp_path):
    assert steps_to("a2c_cartpole.yaml", seed, 300_000, 475, tmp_path, "eval.interval=250") is not None


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ppo_solves_cartpole(seed, tmp_path):
    """RL Zoo's settings and budget (configs/ppo_cartpole.yaml, 100k steps): an evaluation ≥ 475."""
    assert steps_to("ppo_cartpole.yaml", seed, 100_096, 475, tmp_path, "eval.interval=20") is not None


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ppo_solves_mountaincar(seed, tmp_path):
    """configs/ppo_mountaincar.yaml (true sparse reward, observation normalization): an evaluation ≥ −110
    within 300k steps (measured: seeds 0–2 at 174k / 143k / 225k)."""
    assert steps_to("ppo_mountaincar.yaml", seed, 300_032, -110, tmp_path, "eval.interval=40") is not None
