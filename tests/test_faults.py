"""Faults injected from outside the code under test — an env that raises (tests/fault_envs.py), a full disk
(a filesystem call that fails with ENOSPC), a worker killed with ``os.kill``, an env whose episodes never
end — each must end the run with one line naming the cause and where, a non-zero exit code, the last good
checkpoint loadable with finite weights, no hang, no process left, and a resume that completes once the
cause is gone."""
from __future__ import annotations

import contextlib
import errno
import math
import os
import re
import threading
import time
from pathlib import Path

import psutil
import pytest
import torch
from tensordict import TensorDict

import fault_envs
from conftest import install_hint
from pg_torchrl.app import cli
from pg_torchrl.app.checkpoint import load_checkpoint
from pg_torchrl.data import FinishedEpisodes

CONFIGS = Path(__file__).parent.parent / "configs"
QUIET = ["logger.progress=false", "eval.interval=0", "eval.episodes=2", "logger.name=run"]


def _train(tmp_path, config, *overrides) -> int:
    return cli.main(["train", str(CONFIGS / config), f"logger.run_dir={tmp_path}", *QUIET, *overrides])


def _error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1, err
    return lines[0]


def _assert_good_checkpoint(path: Path, frames: int) -> None:
    state = load_checkpoint(path)
    assert state["frames"] == frames
    assert all(torch.isfinite(v).all() for v in state["actor"].values())
    assert [p.name for p in path.parent.iterdir() if ".tmp" in p.name] == []  # no temporary file left


def test_an_env_error_shows_its_traceback_then_one_line_and_resumes_once_fixed(tmp_path, monkeypatch, capsys):
    # 4 envs × 16 steps a batch: each env's 56th step is in iteration 4; checkpoints after iterations 2 and 4
    monkeypatch.setenv(fault_envs.RAISE_AT, "56")
    run = ["env.id=fault_envs:Flaky-v0", "env.num_envs=4", "collector.frames_per_batch=64",
           "collector.total_frames=384", "logger.checkpoint_interval=2"]
    assert _train(tmp_path, "ppo_cartpole.yaml", *run) == 3
    err = capsys.readouterr().err
    line = _error_line(err)
    ckpt = tmp_path / "run" / "checkpoint.pt"
    assert "the env (fault_envs:Flaky-v0) raised EnvBug: the physics diverged at step 56" in line
    assert "while collecting iteration 4; stopped after iteration 3 (192 frames)" in line
    assert f"the last good checkpoint is {ckpt} (iteration 2, 128 frames)" in line
    assert f"pg-torchrl resume {ckpt}" in line
    assert "in _physics" in err and "fault_envs.py" in err  # the env's own traceback
    assert "torchrl" not in err.replace(line, "")  # only the env's frames: none of the stack's
    _assert_good_checkpoint(ckpt, 128)
    monkeypatch.delenv(fault_envs.RAISE_AT)  # the env is fixed: the resume unpickles its saved state
    assert cli.main(["resume", str(ckpt)]) == 0
    assert load_checkpoint(ckpt)["frames"] == 384


def _no_space_on(name: str, real):
    """``real`` (os.fsync or open) failing with ENOSPC for files whose name contains ``name``, once armed."""
    armed = threading.Event()

    def fsync(fd):
        if armed.is_set() and name in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    return fsync, armed


def test_a_full_disk_at_a_checkpoint_is_one_line_and_the_last_one_stays_good(tmp_path, monkeypatch, capsys):
    fsync, armed = _no_space_on(".checkpoint.pt.tmp", os.fsync)
    monkeypatch.setattr(os, "fsync", fsync)
    from pg_torchrl.app import trainer as trainer_module

    real_checkpoint = trainer_module.Trainer.checkpoint

    def checkpoint(self):  # the disk fills up after the first checkpoint
        path = real_checkpoint(self)
        armed.set()
        return path

    monkeypatch.setattr(trainer_module.Trainer, "checkpoint", checkpoint)
    run = ["env.num_envs=4", "collector.frames_per_batch=64", "collector.total_frames=384",
           "logger.checkpoint_interval=2"]
    assert _train(tmp_path, "reinforce_cartpole.yaml", *run) == 5
    line = _error_line(capsys.readouterr().err)
    ckpt = tmp_path / "run" / "checkpoint.pt"
    assert line.startswith(f"error: cannot write {ckpt}: No space left on device (ENOSPC); stopped after "
                           "iteration 4 (256 frames); the last good checkpoint is"), line
    assert "(iteration 2, 128 frames)" in line
    _assert_good_checkpoint(ckpt, 128)
    monkeypatch.undo()  # space freed
    assert cli.main(["resume", str(ckpt)]) == 0
    assert load_checkpoint(ckpt)["frames"] == 384


def test_a_log_that_cannot_be_written_is_one_line_naming_it(tmp_path, monkeypatch, capsys):
    import builtins

    real_open = builtins.open

    def full_disk_open(file, mode="r", *args, **kwargs):  # the eval log, first opened at iteration 3
        if "eval" in str(file) and str(file).endswith(".csv") and "a" in mode:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(file))
        return real_open(file, mode, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", full_disk_open)
    run = ["env.num_envs=4", "collector.frames_per_batch=64", "collector.total_frames=384",
           "logger.checkpoint_interval=2", "eval.interval=3"]
    assert _train(tmp_path, "reinforce_cartpole.yaml", *run) == 5
    line = _error_line(capsys.readouterr().err)
    assert "error: cannot write " in line and "eval" in line and ".csv: No space left on device" in line, line
    assert "; stopped after iteration 3 (192 frames); " in line and "(iteration 2, 128 frames)" in line, line
    _assert_good_checkpoint(tmp_path / "run" / "checkpoint.pt", 128)


def test_a_partial_log_line_is_cut_on_resume(tmp_path):
    from pg_torchrl.app.logs import cut_csv_logs

    csv = tmp_path / "logs" / "scalars" / "train" / "fps.csv"
    csv.parent.mkdir(parents=True)
    csv.write_text("64,1.0\n128,2.0\n192,3")  # the write of 192 stopped at a full disk
    cut_csv_logs(tmp_path, 192)
    assert csv.read_text() == "64,1.0\n128,2.0\n"


def test_an_episode_that_never_ends_stops_the_run_naming_the_limit(tmp_path, capsys):
    run = ["env.id=fault_envs:Endless-v0", "env.num_envs=2", "collector.frames_per_batch=64",
           "collector.total_frames=640", "logger.checkpoint_interval=1", "reinforce.max_episode_frames=100"]
    assert _train(tmp_path, "reinforce_cartpole.yaml", *run) == 3
    line = _error_line(capsys.readouterr().err)
    assert "fault_envs:Endless-v0: env 0's episode reached 128 steps without ending, past the limit of 100 " \
           "(reinforce.max_episode_frames)" in line, line
    assert "(iteration 3, 192 frames)" in line, line  # iteration 4 (256 frames: 128 steps of each env) stopped
    _assert_good_checkpoint(tmp_path / "run" / "checkpoint.pt", 192)


def test_the_episode_limit_is_checked_and_named():
    from pg_torchrl.app.config import ConfigError, load_config

    with pytest.raises(ConfigError, match=r"reinforce.max_episode_frames=0.*an integer >= 1"):
        load_config(CONFIGS / "reinforce_cartpole.yaml", ["reinforce.max_episode_frames=0"])


def test_finished_episodes_bound_their_carry():
    from pg_torchrl.data import EpisodeTooLongError

    episodes = FinishedEpisodes(max_episode_steps=5)
    batch = TensorDict({"next": {"done": torch.zeros(2, 3, 1, dtype=torch.bool),
                                 "terminated": torch.zeros(2, 3, 1, dtype=torch.bool),
                                 "reward": torch.zeros(2, 3, 1)}}, batch_size=[2, 3])
    episodes(batch.clone())  # 3 steps carried
    with pytest.raises(EpisodeTooLongError, match="env 0: an episode reached 6 steps without ending"):
        episodes(batch.clone())


def _workers(me: psutil.Process) -> list[psutil.Process]:
    """The worker processes below this one: not multiprocessing's helpers, its resource tracker and the
    forkserver the workers start from (they stay until this process exits; the workers, forked from the
    forkserver, share its command line)."""
    workers = []
    for child in me.children(recursive=True):
        with contextlib.suppress(psutil.NoSuchProcess):
            command = " ".join(child.cmdline())
            server = "multiprocessing.forkserver" in command and child.ppid() == me.pid
            if not (server or "multiprocessing.resource_tracker" in command):
                workers.append(child)
    return workers


def _wait_for(path: Path, timeout: float) -> None:
    """Until ``path`` exists (a run's first checkpoint), at most ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not path.exists():
        time.sleep(0.1)


def _gone(pids) -> bool:
    """No process of ``pids`` is running (a zombie is not)."""
    for pid in pids:
        with contextlib.suppress(psutil.NoSuchProcess):
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                return False
    return True


@pytest.mark.parametrize("swallowed", [False, True])
def test_the_watch_wakes_a_wait_that_a_dead_worker_would_block_forever(swallowed):
    """A wait on a dead worker's queue ends at once with WorkerDied. ``swallowed``: as TorchRL's weight update,
    which waits for each worker's acknowledgement, catches any exception and goes on with the next wait (60 s
    for a dead worker): the watch wakes the training thread until its exception gets out."""
    import multiprocessing

    from pg_torchrl.app import faults

    ctx = multiprocessing.get_context("fork")
    worker, queue = ctx.Process(target=time.sleep, args=(60,), daemon=True), ctx.Queue()
    worker.start()
    threading.Timer(0.5, os.kill, (worker.pid, 9)).start()
    start = time.monotonic()
    try:
        with pytest.raises(faults.WorkerDied, match=r"collector worker 0 \(pid \d+\) was killed by SIGKILL"):
            with faults._Watch([worker]):
                if swallowed:
                    with contextlib.suppress(Exception):  # the first one, swallowed
                        queue.get(timeout=20)
                queue.get(timeout=20)  # nothing will ever come
    finally:
        worker.kill()
        worker.join()
    assert time.monotonic() - start < 5


def test_a_killed_worker_ends_the_run_within_seconds_and_leaves_no_process(tmp_path, capsys):
    me = psutil.Process()
    before = {c.pid for c in _workers(me)}
    ckpt = tmp_path / "run" / "checkpoint.pt"
    killed: dict = {}

    def kill_a_worker():  # once the first checkpoint is on disk
        _wait_for(ckpt, 120)
        workers = [c for c in _workers(me) if c.pid not in before]
        killed.update(pids=[w.pid for w in workers], at=time.monotonic())
        os.kill(workers[0].pid, 9)

    threading.Thread(target=kill_a_worker, daemon=True).start()
    run = ["collector.num_workers=2", "env.num_envs=2", "collector.frames_per_batch=64",
           "collector.total_frames=64000", "logger.checkpoint_interval=2"]
    assert _train(tmp_path, "ppo_cartpole.yaml", *run) == 4
    assert time.monotonic() - killed["at"] < 30
    line = _error_line(capsys.readouterr().err)
    assert "collector worker " in line and "was killed by SIGKILL" in line, line
    assert " (iteration " in line and f"pg-torchrl resume {ckpt}" in line, line
    assert _gone(killed["pids"])
    assert {c.pid for c in _workers(me)} <= before
    frames = load_checkpoint(ckpt)["frames"]
    _assert_good_checkpoint(ckpt, frames)
    assert cli.main(["resume", str(ckpt), f"collector.total_frames={frames + 128}"]) == 0
    assert load_checkpoint(ckpt)["frames"] == frames + 128
    assert math.isfinite(load_checkpoint(ckpt)["history"]["eval_return"][-1])


def test_an_env_error_in_a_worker_shows_its_traceback_and_names_the_worker(tmp_path, capfd):
    # the env's kwargs reach the workers with its factory: iteration 3 of 16 steps an env
    run = ["env.id=fault_envs:Flaky-v0", "env.kwargs.raise_at=40", "collector.num_workers=2", "env.num_envs=2",
           "collector.frames_per_batch=64", "collector.total_frames=640", "logger.checkpoint_interval=2"]
    me = psutil.Process()
    before = {c.pid for c in _workers(me)}
    assert _train(tmp_path, "ppo_cartpole.yaml", *run) == 4
    err = capfd.readouterr().err
    line = _error_line(err)
    assert "EnvBug: the physics diverged at step 40" in err and "in _physics" in err  # printed by the worker
    assert "collector worker " in line and "exited with code 1 (it raised: its traceback is above)" in line, line
    assert "(iteration 2, 128 frames)" in line, line
    assert {c.pid for c in _workers(me)} <= before
    _assert_good_checkpoint(tmp_path / "run" / "checkpoint.pt", 128)


WORKERS = ["env.id=fault_envs:Flaky-v0", "collector.num_workers=2", "env.num_envs=2", "collector.frames_per_batch=64",
           "collector.total_frames=640"]


def test_an_env_that_cannot_be_built_in_a_worker_is_its_traceback_then_one_line(tmp_path, capfd):
    """The env's constructor raises in the worker processes only (the training process builds it): the
    workers print the env's own traceback, the run names the worker and ends with exit code 4 before any
    batch, and no worker is left."""
    me = psutil.Process()
    before = {c.pid for c in _workers(me)}
    start = time.monotonic()
    assert _train(tmp_path, "ppo_cartpole.yaml", *WORKERS, f"env.kwargs.home_pid={os.getpid()}") == 4
    err = capfd.readouterr().err
    line = _error_line(err)
    assert re.search(r"error: collector worker [01] \(pid \d+\) exited with code 1 while starting \(it raised: "
                     r"its traceback is above\); stopped after iteration 0 \(0 frames\); no checkpoint was saved",
                     line), line
    assert "Traceback (the env's code; most recent call last)" in err and "in _load_assets" in err, err
    assert "EnvBug: the assets are not there in process" in err
    assert "torchrl" not in err.replace(line, ""), err  # the env's frames only, no TorchRL traceback
    assert {c.pid for c in _workers(me)} <= before
    assert time.monotonic() - start < 60


def test_a_worker_killed_while_starting_ends_the_run_at_once_naming_it(tmp_path, capsys):
    """Both workers take a minute to build their envs; the second one is killed meanwhile. TorchRL waits for
    worker 0 first (it would wait a minute, forever for one that hangs): the run ends within seconds of the
    kill, names worker 1 and its signal, and leaves neither worker behind."""
    me = psutil.Process()
    before = {c.pid for c in _workers(me)}
    killed: dict = {}

    def kill_the_second_worker():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            workers = sorted((c for c in _workers(me) if c.pid not in before), key=lambda c: c.pid)
            if len(workers) == 2:
                time.sleep(0.5)  # both are starting
                killed.update(pids=[w.pid for w in workers], at=time.monotonic())
                os.kill(workers[1].pid, 9)
                return
            time.sleep(0.05)

    threading.Thread(target=kill_the_second_worker, daemon=True).start()
    assert _train(tmp_path, "ppo_cartpole.yaml", *WORKERS, f"env.kwargs.home_pid={os.getpid()}",
                  "env.kwargs.away=hang") == 4
    assert time.monotonic() - killed["at"] < 15
    line = _error_line(capsys.readouterr().err)
    assert f"error: collector worker 1 (pid {killed['pids'][1]}) was killed by SIGKILL while starting" in line, line
    assert _gone(killed["pids"]) and {c.pid for c in _workers(me)} <= before


# -- Ray actors (collector.backend=ray): each run starts a local Ray, ~30-60 s here -------------------------------

RAY = ["env.id=fault_envs:Flaky-v0", "collector.backend=ray", "collector.num_workers=2", "env.num_envs=2",
       "collector.frames_per_batch=64", "logger.checkpoint_interval=2"]


@pytest.fixture
def ray(monkeypatch):
    """Ray, its actors able to import this directory's env modules (``fault_envs``): they import what the
    PYTHONPATH that the run's Ray starts with names, not pytest's sys.path."""
    ray = pytest.importorskip("ray", reason=install_hint("ray", "ray"))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    return ray


def _ray_actor_pids(ray) -> list[int]:
    """The pids of the collector's live Ray actors, from Ray's actor table (its state API needs the dashboard,
    which a run does not start)."""
    from ray._private import state

    return sorted(a["Pid"] for a in state.actors().values()
                  if a["State"] == "ALIVE" and "Collector" in a["ActorClassName"])


def _ray_left(me: psutil.Process, before: set[int], timeout: float = 20.0) -> list[str]:
    """The processes below this one that Ray started and that are still there ``timeout`` s after the run."""
    deadline = time.monotonic() + timeout
    while True:
        left = []
        for child in _workers(me):
            with contextlib.suppress(psutil.NoSuchProcess):
                if child.pid not in before and child.status() != psutil.STATUS_ZOMBIE:
                    left.append(" ".join(child.cmdline())[:80])
        if not left or time.monotonic() > deadline:
            return left
        time.sleep(0.2)


@pytest.mark.slow  # a local Ray: ~40 s
def test_an_env_error_in_a_ray_actor_shows_its_traceback_then_one_line(tmp_path, capfd, ray):
    me = psutil.Process()
    before = {c.pid for c in _workers(me)}
    assert _train(tmp_path, "ppo_cartpole.yaml", *RAY, "env.kwargs.raise_at=40", "collector.total_frames=640") == 3
    err = capfd.readouterr().err
    line = _error_line(err)
    assert re.search(r"error: fault_envs:Flaky-v0 raised EnvBug: the physics diverged at step 40 in the collector's "
                     r"Ray actor \(pid \d+\) while collecting iteration 3; stopped after iteration 2 \(128 frames\)",
                     line), line
    assert "(iteration 2, 128 frames)" in line, line
    tb = err[err.index("Traceback (the env's code; most recent call last):"):err.index(line)]
    assert "in _physics" in tb and "fault_envs.EnvBug: the physics diverged at step 40" in tb, tb
    assert "torchrl" not in tb and "ray" not in tb.replace("Traceback", ""), tb  # the env's frames only
    assert not ray.is_initialized() and _ray_left(me, before) == []
    _assert_good_checkpoint(tmp_path / "run" / "checkpoint.pt", 128)


@pytest.mark.slow  # a local Ray: ~40 s
def test_an_env_that_cannot_be_built_in_a_ray_actor_is_its_traceback_then_one_line(tmp_path, capfd, ray):
    me = psutil.Process()
    before = {c.pid for c in _workers(me)}
    assert _train(tmp_path, "ppo_cartpole.yaml", *RAY, f"env.kwargs.home_pid={os.getpid()}",
                  "collector.total_frames=640") == 3
    err = capfd.readouterr().err
    line = _error_line(err)
    assert re.search(r"error: fault_envs:Flaky-v0 raised EnvBug: the assets are not there in process \d+ in the "
                     r"collector's Ray actor \w+ \(pid \d+\) while starting; stopped after iteration 0", line), line
    tb = err[err.index("Traceback (the env's code; most recent call last):"):err.index(line)]
    assert "in _load_assets" in tb and "torchrl" not in tb, tb
    assert not ray.is_initialized() and _ray_left(me, before) == []


@pytest.mark.slow  # two starts of a local Ray: ~90 s
def test_a_killed_ray_actor_ends_the_run_within_seconds_and_the_checkpoint_resumes(tmp_path, capsys, ray):
    me = psutil.Process()
    before = {c.pid for c in _workers(me)}
    ckpt = tmp_path / "run" / "checkpoint.pt"
    killed: dict = {}

    def kill_an_actor():  # once the first checkpoint is on disk
        _wait_for(ckpt, 240)
        pids = _ray_actor_pids(ray)
        killed.update(pids=pids, at=time.monotonic())
        os.kill(pids[0], 9)

    threading.Thread(target=kill_an_actor, daemon=True).start()
    assert _train(tmp_path, "ppo_cartpole.yaml", *RAY, "collector.total_frames=64000") == 4
    assert time.monotonic() - killed["at"] < 30
    line = _error_line(capsys.readouterr().err)
    assert re.search(rf"error: the collector's Ray actor \w+ \(pid {killed['pids'][0]}\) died while (collecting "
                     r"iteration \d+|its weights were sent after iteration \d+): its process ended without an "
                     r"error of its own \(killed, out of memory or crashed", line), line
    assert f"pg-torchrl resume {ckpt}" in line, line
    assert not ray.is_initialized() and _ray_left(me, before) == [] and _gone(killed["pids"])
    frames = load_checkpoint(ckpt)["frames"]
    _assert_good_checkpoint(ckpt, frames)
    assert cli.main(["resume", str(ckpt), f"collector.total_frames={frames + 128}"]) == 0
    assert load_checkpoint(ckpt)["frames"] == frames + 128
    assert not ray.is_initialized() and _ray_left(me, before) == []
