"""The README's "compose it yourself" example runs as written (on a smaller budget)."""
import re
from pathlib import Path

README = Path(__file__).parent.parent / "README.md"


def test_compose_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README has no python example"
    code = blocks[0].replace("total_frames=40_000", "total_frames=8_000")
    assert "total_frames=8_000" in code
    exec(compile(code, "README.md", "exec"), {})
    lines = [l for l in capsys.readouterr().out.splitlines() if l.startswith("iteration")]
    assert len(lines) == 2


def test_ppo_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    (code,) = [b for b in blocks if "PPOClipLoss" in b]
    code = code.replace("total_frames=51_200", "total_frames=12_800")
    assert "total_frames=12_800" in code
    exec(compile(code, "README.md", "exec"), {})
    lines = [l for l in capsys.readouterr().out.splitlines() if l.startswith("iteration")]
    assert len(lines) == 1
