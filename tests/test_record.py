"""``pg-torchrl record``: the deterministic policy rendered to MP4 / GIF, each episode's true return printed —
the returns ``pg-torchrl evaluate`` reports for the same seeds."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pg_torchrl.app.config import load_config
from pg_torchrl.app.record import RecordError, headless_gl, record
from pg_torchrl.app.trainer import Trainer, evaluate, trainer_from_checkpoint

CONFIGS = Path(__file__).parent.parent / "configs"
QUIET = ["logger.progress=false", "eval.interval=0", "eval.episodes=2", "logger.checkpoint_interval=0"]


def _trained(tmp_path, config, *extra):
    cfg = load_config(CONFIGS / config, [*QUIET, *extra, f"logger.run_dir={tmp_path}", "logger.name=run"])
    return Trainer(cfg).train()["checkpoint"]


def test_records_the_episodes_evaluate_measures(tmp_path, capsys):
    pytest.importorskip("imageio_ffmpeg", reason="MP4 video: pip install -c constraints.txt -e '.[video]'")
    ckpt = _trained(tmp_path, "ppo_pendulum.yaml", "collector.total_frames=1024")
    out, returns = record(ckpt, episodes=2, out=tmp_path / "agent.mp4")
    assert out.stat().st_size > 1000 and len(returns) == 2
    printed = [line for line in capsys.readouterr().out.splitlines() if line.startswith("episode")]
    assert printed == [f"episode {i + 1}: return {r:.1f} (200 steps)" for i, r in enumerate(returns)]
    trainer, _ = trainer_from_checkpoint(ckpt, ["eval.episodes=2"])  # sub-env i seeded seed + 10000 + i
    np.testing.assert_allclose(returns, evaluate(trainer.actor, trainer.eval_env, seed=trainer.eval_seed),
                               rtol=1e-4)
    import imageio.v2 as imageio

    assert len(imageio.mimread(out, memtest=False)) == 2 * 201  # the first frame of each episode, then a step each


def test_gif_of_cartpole_and_a_bad_suffix(tmp_path):
    ckpt = _trained(tmp_path, "ppo_cartpole.yaml", "collector.total_frames=256")
    out, returns = record(ckpt, episodes=1, out=tmp_path / "agent.gif", fps=25)
    assert out.read_bytes()[:3] == b"GIF" and returns[0] >= 1
    with pytest.raises(RecordError, match=r"must be a .mp4 or a .gif"):
        record(ckpt, out=tmp_path / "agent.avi")


def test_hopper_renders_headless(tmp_path):
    pytest.importorskip("mujoco", reason="MuJoCo envs: pip install -c constraints.txt -e '.[mujoco]'")
    headless_gl()
    ckpt = _trained(tmp_path, "ppo_hopper.yaml", "collector.total_frames=512")
    out, returns = record(ckpt, episodes=1, out=tmp_path / "hopper.gif")
    assert out.stat().st_size > 1000 and np.isfinite(returns).all()
