"""The tutorials run end to end on their tiny budget, so they cannot rot."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from conftest import ROOT


def run_tutorial(script: str, tmp_path: Path) -> str:
    """Run ``tutorials/<script>`` on its tiny budget with its outputs in ``tmp_path``; return its stdout."""
    env = {**os.environ, "PG_TORCHRL_TUTORIAL_BUDGET": "tiny", "PG_TORCHRL_TUTORIAL_OUT": str(tmp_path)}
    proc = subprocess.run([sys.executable, str(ROOT / "tutorials" / script)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"stdout:\n{proc.stdout[-4000:]}\nstderr:\n{proc.stderr[-4000:]}"
    return proc.stdout


def assert_title_then_part_1(out: str, number: int) -> None:
    """The report opens with its title, and its first section is Part 1 (it once began at "Part 2")."""
    assert out.startswith(f"# Tutorial {number} — "), out[:200]
    first_section = re.search(r"^## (.*)$", out, re.MULTILINE).group(1)
    assert first_section.startswith("Part 1 — "), first_section


def test_tutorial_01_reinforce_reward_to_go_tiny(tmp_path):
    out = run_tutorial("01_reinforce_reward_to_go.py", tmp_path)
    assert_title_then_part_1(out, 1)
    assert "(3) ∇θJ(θ) ≈ E_τ[ Σₜ ∇θ log πθ(aₜ|sₜ) · (Gₜ − b(sₜ)) ]" in out  # the equations the parts cite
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


def test_tutorial_02_a2c_n_step_tiny(tmp_path):
    out = run_tutorial("02_a2c_n_step.py", tmp_path)
    assert_title_then_part_1(out, 2)
    for png in ("a2c_n_step.png", "a2c_n_step_eval.png", "a2c_n_step_bias_variance.png"):
        assert (tmp_path / png).is_file(), png
    # the hand-worked kernel check, the bias/variance tables (2 critics × 4 n, + the MC reference per batch)
    # and the learning table were printed
    assert "| t | terminated | truncated | V(s'ₜ) | n=1 | by hand |" in out
    assert "n_step_return equals the loop of eq. (1)" in out
    assert "| critic | n | Var[Â⁽ⁿ⁾ \\| s, a] |" in out
    assert "| critic | n | Var of Â over the batch |" in out
    for critic in ("A2C's own", "fitted to G"):
        for n in ("1", "5", "20", "∞"):
            assert out.count(f"| {critic} | {n} |") == 2, (critic, n)
        assert f"| {critic} | MC |" in out
    assert "| n | final eval return, mean ± std over seeds |" in out
    for n in ("1", "5", "20", "∞"):  # one learning-table row per n: "| 5 | 47.2 ± 9.3 | …"
        assert re.search(rf"^\| {n} \| -?[0-9.]+ ± [0-9.]+ \|", out, re.MULTILINE), n


def test_tutorial_03_trpo_mountaincar_tiny(tmp_path):
    out = run_tutorial("03_trpo_mountaincar.py", tmp_path)
    assert_title_then_part_1(out, 3)
    for png in ("trpo_mountaincar.png", "trpo_mountaincar_train.png"):
        assert (tmp_path / png).is_file(), png
    # the telescoping check on a terminated and a truncated episode, the trust-region table and the
    # comparison table (one row per algorithm) were printed
    assert "| policy | steps T | terminated | true Σγᵗrₜ |" in out
    assert re.search(r"^\| pump \| \d+ \| True \|", out, re.MULTILINE)
    assert re.search(r"^\| random \| 200 \| False \|", out, re.MULTILINE)
    assert "| δ | damping λ | line search | accepted | backtracks k |" in out
    assert out.count("| 0.001 | True | True |") == 2  # the small-damping rows with the line search
    assert "| algorithm | final eval return, mean ± std over seeds |" in out
    for algo in ("TRPO", "A2C", "REINFORCE"):  # "| TRPO | -170.7 ± 19.3 | …"
        assert re.search(rf"^\| {algo} \| -?[0-9.]+ ± [0-9.]+ \|", out, re.MULTILINE), algo


def test_tutorial_04_ppo_mountaincar_tiny(tmp_path):
    out = run_tutorial("04_ppo_mountaincar.py", tmp_path)
    assert_title_then_part_1(out, 4)
    for png in ("ppo_mountaincar_unshaped.png", "ppo_mountaincar_shaped.png"):
        assert (tmp_path / png).is_file(), png
    # the clip-at-work table (one row per epoch) and one comparison table per reward setting
    assert "| epoch | clipped: share |rₜ−1|>ε |" in out
    assert re.search(r"^\| 3 \| [0-9.]+ \| [0-9.]+ \|", out, re.MULTILINE)
    for setting in ("unshaped", "shaped"):
        assert f"### {setting} training reward" in out
    for algo in ("PPO", "TRPO", "A2C", "REINFORCE"):  # "| PPO | -126.4 ± 0.0 | …", once per setting
        assert len(re.findall(rf"^\| {algo} \| -?[0-9.]+ ± [0-9.]+ \|", out, re.MULTILINE)) == 2, algo


def test_tutorial_05_testing_your_loss_tiny(tmp_path):
    out = run_tutorial("05_testing_your_loss.py", tmp_path)
    assert out.startswith("# Tutorial 5 — testing your own loss")
    assert (tmp_path / "testing_your_loss.png").is_file()
    # the MDP's exact ∇J against central differences, the contract catching the first draft, the verdicts
    assert "| coordinate | ∇J by dynamic programming | central difference (h = 1e-3) |" in out
    assert "- input unchanged: the loss added 'psi' to its input" in out
    assert "- detached diagnostics: 'entropy' requires grad" in out
    for psi, gamma, verdict in (("rₜ", "1.0", "rejected"), ("Gₜ", "1.0", "passes"), ("Gₜ", "0.9", "rejected"),
                                ("γᵗ Gₜ", "0.9", "passes")):
        assert f"| Ψₜ = {psi} | {gamma} | {verdict} |" in out, (psi, gamma)
