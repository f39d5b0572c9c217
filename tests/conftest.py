"""What every test shares: paths, config builders, small actors, the exact-resume helpers, the skip reasons, the
test tiers, and two guards that run around every test.

Tiers (``pyproject.toml`` registers them; ``--strict-markers`` refuses any other):

- ``unit``: one function or module in this process; no run directory, no subprocess. Seconds.
- ``integration``: the trainer, the CLI, run directories, env backends, subprocesses, tutorials, the README's
  examples. A test is ``integration`` when its file is one of :data:`INTEGRATION_FILES` or it asks for
  ``tmp_path``; otherwise ``unit``, unless it is marked.
- ``learning``: a real env improves past a threshold (minutes); out of the default suite.
- ``slow``: everything out of the default suite: the ``learning`` runs (marked ``slow`` here too) and long
  multi-process integration runs. ``python -m pytest -m slow`` runs them all.

In parallel (pytest-xdist: ``python -m pytest -q -n 2 --dist loadgroup``, as CI runs it; plain
``python -m pytest -q`` runs one test at a time, and the addopts name no xdist option): each worker is a process
of its own with these guards, its own ``tmp_path`` tree and its own copy of a module-scoped fixture, and gives
torch ``cores // workers`` intra-op threads (a ``Trainer`` sets its own), so that two workers do not
oversubscribe two cores. Tests that must run on one worker in their file's order carry
``pytest.mark.xdist_group`` (``--dist loadgroup`` honours it; ``test_isolation.py``'s pair).

Guards (autouse): every test runs in its own ``tmp_path`` as the working directory (what a library writes to
the working directory, such as MuJoCo's ``MUJOCO_LOG.TXT``, lands there), and subprocesses import the code
under test (``PYTHONPATH`` starts with the repository); the global RNGs (torch, numpy, ``random``), torch's
thread count and default dtype, and the working directory are restored after every test (``Trainer`` seeds
and sets threads as a run must); a test that leaves a new or changed file in the repository fails, naming it.
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"

QUIET = ("logger.backend=none", "logger.progress=false", "logger.checkpoint_interval=0", "eval.interval=0")
"""A run that only trains: no logs, progress bar, checkpoints or periodic evaluations (one at the end)."""

RESUMABLE = ("logger.progress=false", "logger.checkpoint_interval=1", "eval.interval=2", "eval.episodes=3")
"""A run to stop and resume: CSV logs, a checkpoint every iteration, an evaluation every second one."""

INTEGRATION_FILES = frozenset({
    "test_benchmarks.py", "test_cuda.py", "test_envpool.py", "test_envs.py", "test_files_and_cli.py",
    "test_mujoco.py", "test_own_env.py", "test_readme.py", "test_resume.py", "test_sb3_parity.py", "test_trainer.py",
    "test_tutorials.py", "test_workers.py"})
TIERS = ("unit", "integration", "learning")


# -- helpers ---------------------------------------------------------------------------------------------------

def run_config(config: str | Path | None, tmp_path: Path, *overrides: str):
    """``configs/<config>`` (a path as it is; ``None``: the schema's defaults) with the run in ``tmp_path/run``
    and no progress bar, then ``overrides``."""
    from pg_torchrl.app.config import load_config

    path = None if config is None else CONFIGS / config
    return load_config(path, [f"logger.run_dir={tmp_path}", "logger.name=run", "logger.progress=false", *overrides])


def logits_actor(in_key: str = "logits_in", dist=torch.distributions.Categorical):
    """An actor whose logits are the input ``in_key`` itself, so ∂L/∂input = ∂L/∂logits."""
    from tensordict.nn import TensorDictModule
    from torchrl.modules import ProbabilisticActor

    return ProbabilisticActor(TensorDictModule(torch.nn.Identity(), [in_key], ["logits"]), in_keys=["logits"],
                              distribution_class=dist, return_log_prob=True)


def install_hint(module: str, name: str) -> str:
    """The skip reason of a test that needs ``module``, from the extra ``name``:
    ``pytest.importorskip(module, reason=install_hint(module, name))``."""
    return f"needs {module}: pip install -c constraints.txt -e '.[{name}]'"


def whole_and_resumed(config: Path, overrides: list[str], tmp_path: Path, *, stop_after: int = 1, env=None):
    """``config`` trained to the end in ``tmp_path/whole``, and again in ``tmp_path/cut`` stopped by a SIGTERM
    in the update of batch ``stop_after`` (0-based); returns ``(whole, resumed)``, the second loaded from the
    cut run's checkpoint and not trained yet. ``env``: the Trainer's own env factory (with ``env.id=null``)."""
    from pg_torchrl.app.config import load_config
    from pg_torchrl.app.trainer import Trainer, TrainingInterrupted, trainer_from_checkpoint

    common = [*overrides, f"logger.run_dir={tmp_path}"]
    whole = Trainer(load_config(config, [*common, "logger.name=whole"]), env=env)
    whole.train()
    cut = Trainer(load_config(config, [*common, "logger.name=cut"]), env=env)
    original = cut.update.step

    def stop(batch, index):
        if index == stop_after:
            os.kill(os.getpid(), signal.SIGTERM)
        return original(batch, index)

    cut.update.step = stop
    with pytest.raises(TrainingInterrupted):
        cut.train()
    resumed, _ = trainer_from_checkpoint(tmp_path / "cut" / "checkpoint.pt", resume=True, env=env)
    return whole, resumed


def same_run(a: dict, b: dict) -> None:
    """Two final checkpoints agree bit for bit in everything but wall-clock time."""
    for key in ("actor", "critic", "obs_norm"):
        if a[key] is not None:
            for name in a[key]:
                assert torch.equal(a[key][name], b[key][name]), (key, name)
    opt_a, opt_b = a["update"]["optimizer"]["state"], b["update"]["optimizer"]["state"]
    for i in opt_a:
        for k in opt_a[i]:
            assert torch.equal(opt_a[i][k], opt_b[i][k]), ("optimizer", i, k)
    ha, hb = dict(a["history"]), dict(b["history"])
    ha.pop("eval_seconds"), hb.pop("eval_seconds")
    assert repr(ha) == repr(hb)  # (NaN == NaN is False; their reprs agree)
    assert (a["iteration"], a["frames"]) == (b["iteration"], b["frames"])


def same_logs(a: Path, b: Path) -> None:
    """The CSV logs of two run directories agree row for row (``train/fps``: its steps only), each step once."""
    root_a, root_b = a / "logs" / "scalars", b / "logs" / "scalars"
    files = sorted(str(p.relative_to(root_a)) for p in root_a.rglob("*.csv"))
    assert files == sorted(str(p.relative_to(root_b)) for p in root_b.rglob("*.csv")) and files
    for name in files:
        rows_a = (root_a / name).read_text().splitlines()
        rows_b = (root_b / name).read_text().splitlines()
        steps = [int(r.split(",")[0]) for r in rows_b]
        assert steps == sorted(set(steps)), f"{name}: a step logged twice or out of order after the resume"
        if name != "train/fps.csv":  # the one clock-dependent value
            assert rows_a == rows_b, name
        else:
            assert [r.split(",")[0] for r in rows_a] == [r.split(",")[0] for r in rows_b]


# -- tiers -----------------------------------------------------------------------------------------------------

@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects by these markers
def pytest_collection_modifyitems(items):
    for item in items:
        if item.get_closest_marker("learning"):
            item.add_marker(pytest.mark.slow)
        if not any(item.get_closest_marker(tier) for tier in TIERS):
            integration = item.path.name in INTEGRATION_FILES or "tmp_path" in item.fixturenames
            item.add_marker(pytest.mark.integration if integration else pytest.mark.unit)


# -- guards ----------------------------------------------------------------------------------------------------

class GlobalState:
    """The process-wide state a test may change: the torch, numpy and ``random`` RNGs, torch's intra-op thread
    count and default dtype, the working directory (and the CUDA RNGs once CUDA is initialized)."""

    def __init__(self):
        self.torch_rng, self.numpy_rng = torch.get_rng_state(), np.random.get_state()
        self.python_rng = random.getstate()
        self.threads, self.dtype, self.cwd = torch.get_num_threads(), torch.get_default_dtype(), os.getcwd()
        self.cuda_rng = torch.cuda.get_rng_state_all() if torch.cuda.is_initialized() else None

    def restore(self) -> None:
        torch.set_rng_state(self.torch_rng)
        np.random.set_state(self.numpy_rng)
        random.setstate(self.python_rng)
        if torch.get_num_threads() != self.threads:
            torch.set_num_threads(self.threads)
        torch.set_default_dtype(self.dtype)
        if os.getcwd() != self.cwd:
            os.chdir(self.cwd)
        if self.cuda_rng is not None:
            torch.cuda.set_rng_state_all(self.cuda_rng)


def pytest_configure(config):
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))  # set in each pytest-xdist worker
    if workers > 1:
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // workers))


@pytest.fixture(scope="session", autouse=True)
def _session_state() -> GlobalState:
    """The state before any test or module-scoped fixture ran (a module fixture that trains a run seeds the
    RNGs and sets the thread count outside any test's guard)."""
    return GlobalState()


@pytest.fixture(autouse=True)
def _isolated(request, _session_state):
    """Run the test in its ``tmp_path``; afterwards put back the session's :class:`GlobalState`, so every test
    starts from the same state whatever ran before it."""
    os.chdir(request.getfixturevalue("tmp_path"))
    yield
    _session_state.restore()


_CACHES = {"__pycache__", ".pytest_cache", ".hypothesis"}  # the interpreter's, pytest's and hypothesis' own


def repository_listing(root: Path = ROOT) -> dict[str, int | None] | None:
    """``git status`` of ``root``: a line for each changed, untracked or ignored path (an ignored directory is
    one line) and, for an ignored one, its modification time, so that a new run inside an existing ``runs/``
    shows too; ``None`` outside a git checkout."""
    proc = subprocess.run(["git", "status", "--porcelain", "--ignored=matching", "--untracked-files=all"],
                          cwd=root, capture_output=True, text=True)
    if proc.returncode != 0:
        return None
    listing = {}
    for line in proc.stdout.splitlines():
        path = line[3:].strip('"')
        if _CACHES.isdisjoint(Path(path).parts):
            listing[line] = _mtime(root / path) if line.startswith("!!") else None
    return listing


def _mtime(path: Path) -> int | None:
    try:
        return os.stat(path).st_mtime_ns
    except OSError:  # gone meanwhile
        return None


_last_listing: list = []


@pytest.fixture(autouse=True)
def _repository_unchanged(request):
    """Fail a test that leaves a new or changed file in the repository (compared with the listing after the
    previous test: one ``git status`` a test)."""
    if not _last_listing:
        _last_listing.append(repository_listing())
    yield
    if _last_listing[0] is None:
        return
    now = repository_listing()
    new = sorted(line for line, stamp in now.items() if _last_listing[0].get(line, -1) != stamp)
    _last_listing[0] = now
    if new:
        pytest.fail(f"{request.node.nodeid} wrote into the repository ({ROOT}): {new}; write under tmp_path "
                    "(or was a file edited while it ran?)", pytrace=False)
