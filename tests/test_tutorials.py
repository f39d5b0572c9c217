"""The tutorials run end to end on their tiny budget, so they cannot rot (STYLE.md: tutorials run in CI)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_tutorial_01_reinforce_reward_to_go_tiny(tmp_path):
    env = {**os.environ, "PG_TORCHRL_TUTORIAL_BUDGET": "tiny", "PG_TORCHRL_TUTORIAL_OUT": str(tmp_path)}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "tutorials" / "01_reinforce_reward_to_go.py")],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, f"stdout:\n{proc.stdout[-4000:]}\nstderr:\n{proc.stderr[-4000:]}"
    out = proc.stdout
    assert (tmp_path / "reinforce_reward_to_go.png").is_file()
    assert (tmp_path / "reinforce_reward_to_go_raw.png").is_file()
    # the hand-worked kernel check, the gradient-variance table and the learning table were printed
    assert "| step t | done | reward_to_go | by hand | full_return | by hand |" in out
    assert "| γ | estimator | total variance tr Σ̂ |" in out
    assert out.count("| 0.99 |") == 5 and out.count("| 1.0 |") == 5
    assert "| normalize_advantage | estimator | final eval return" in out
    for row in ("| True | reward-to-go |", "| True | full return |", "| False | reward-to-go |",
                "| False | full return |"):
        assert row in out
