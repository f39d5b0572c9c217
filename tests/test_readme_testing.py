"""The README's "Test your own loss" example runs as written and finds what it says it finds."""
import re

from conftest import ROOT

README = ROOT / "README.md"


def test_testing_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    (code,) = [b for b in blocks if "assert_unbiased_gradient" in b]
    exec(compile(code, "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "differs from the exact ∇J at module.0.module.weight[" in out  # the reward-to-go rejection
    assert "± " in out and "(standard error), exact" in out
