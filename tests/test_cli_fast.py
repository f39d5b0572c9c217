"""The CLI answers its help, usage errors and the config's schema errors before torch is imported.

Each case runs ``pg-torchrl`` in a fresh interpreter through a small wrapper that, once ``main`` has answered,
prints which of the heavy modules were imported; none may be.
"""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parent.parent
HEAVY = ("torch", "torchrl", "tensordict", "numpy")
WRAPPER = f"""
import sys
from pg_torchrl.app.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as exit:
    code = exit.code
print("IMPORTED", sorted(m for m in {HEAVY!r} if m in sys.modules), file=sys.stderr)
sys.exit(code)
"""


def run_cli(*args: str) -> tuple[int, str, list]:
    proc = subprocess.run([sys.executable, "-c", WRAPPER, *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=120)
    *rest, last = proc.stderr.strip().splitlines()
    assert last.startswith("IMPORTED "), proc.stderr
    return proc.returncode, proc.stdout + "\n".join(rest), eval(last.removeprefix("IMPORTED "))


@pytest.mark.parametrize("args,code,says", [
    (["--help"], 0, "train | resume | evaluate | plot"),
    (["train", "--help"], 0, "--show"),
    (["config", "--help"], 0, "type, default and meaning"),
    ([], 2, "required: command"),
    (["fly"], 2, "invalid choice: 'fly'"),
])
def test_help_and_usage_errors_answer_without_torch(args, code, says):
    rc, out, imported = run_cli(*args)
    assert (rc, imported) == (code, []), out
    assert says in out


@pytest.mark.parametrize("content,override,says", [
    ("algorithm: ppo\n", "ppo.clip_epsilom=0.1", "did you mean 'ppo.clip_epsilon'?"),
    ("algorithm: ppo\nenv:\n  idd: CartPole-v1\n", None, "env.idd"),
    ("seed: [1, 2]\n", None, "seed"),
    ("collector:\n  total_frames: 1.5e-3\n", None, "collector.total_frames=0.0015: expected an integer"),
    ("env: {id: CartPole-v1\n", None, "cannot parse YAML"),
    ("algorithm: dqn\n", None, "algorithm='dqn'"),
    ("algorithm: ppo\n", "env.id=CartPol-v1", "unknown gymnasium env id 'CartPol-v1'; did you mean"),  # gymnasium alone
    ("algorithm: ppo\n", "env.id=no_such_module_here:Corridor-v0", "its module 'no_such_module_here' does not import"),
])
def test_schema_errors_answer_without_torch(tmp_path, content, override, says):
    path = tmp_path / "c.yaml"
    path.write_text(content)
    for command in ("train", "config"):
        rc, out, imported = run_cli(command, str(path), *([override] if override else []))
        gymnasium = override is not None and override.startswith("env.id")  # the env check: gymnasium (numpy) only
        assert rc == 2 and set(imported) <= ({"numpy"} if gymnasium else set()), (out, imported)
        assert out.startswith("error: ") and says in out and len(out.strip().splitlines()) == 1, out


def test_a_missing_file_and_a_bad_override_answer_without_torch(tmp_path):
    rc, out, imported = run_cli("train", str(tmp_path / "missing.yaml"))
    assert (rc, imported) == (2, []) and "does not exist" in out
    rc, out, imported = run_cli("train", "configs/ppo_cartpole.yaml", "seed")
    assert (rc, imported) == (2, []) and "key=value" in out


def test_the_wrapper_sees_torch_when_it_is_imported(tmp_path):
    """The check can fail: a valid config resolves its defaults from the library, which imports torch."""
    rc, out, imported = run_cli("config", "configs/ppo_cartpole.yaml", "seed=3")
    assert rc == 0 and "torch" in imported, out
    assert "seed: 3  # int; default 0" in out
