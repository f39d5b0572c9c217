"""The README's "compose it yourself" examples run as written (on smaller budgets)."""
import re

from conftest import ROOT

README = ROOT / "README.md"


def block(marker: str) -> str:
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    (code,) = [b for b in blocks if marker in b]
    return code


def run(code: str, capsys) -> list[str]:
    exec(compile(code, "README.md", "exec"), {})
    return [line for line in capsys.readouterr().out.splitlines() if line.startswith("iteration")]


def test_compose_example_runs(capsys):
    code = block("ReinforceLoss").replace("total_frames=40_000", "total_frames=8_000")
    assert "total_frames=8_000" in code
    assert len(run(code, capsys)) == 2


def test_ppo_update_example_runs(capsys):
    code = block("PPOUpdate").replace("total_frames = 256, 51_200", "total_frames = 256, 12_800")
    assert "12_800" in code
    (line,) = run(code, capsys)
    assert "steps" in line and "lr" in line


def test_trpo_update_example_runs(capsys):
    code = block("TRPOUpdate(").replace("total_frames=40_960", "total_frames=10_240")
    assert "10_240" in code
    (line,) = run(code, capsys)
    assert "accepted 1" in line
