"""Faults injected from outside the code under test — an env that raises (tests/fault_envs.py), a full disk
(a filesystem call that fails with ENOSPC), a worker killed with ``os.kill``, an env whose episodes never
end — each must end the run with one line naming the cause and where, a non-zero exit code, the last good
checkpoint loadable with finite weights, no hang, no process left, and a resume that completes once the
cause is gone."""
from __future__ import annotations

import errno
import math
import os
import threading
import time
from pathlib import Path

import psutil
import pytest
import torch
from tensordict import TensorDict

import fault_envs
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
    return [c for c in me.children(recursive=True) if "resource_tracker" not in " ".join(c.cmdline())]


def test_the_watch_wakes_a_wait_that_a_dead_worker_would_block_forever():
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
                queue.get()  # nothing will ever come
    finally:
        worker.kill()
        worker.join()
    assert time.monotonic() - start < 5


@pytest.mark.slow  # two starts of two worker processes: ~2 min on this 2-core machine
def test_a_killed_worker_ends_the_run_within_seconds_and_leaves_no_process(tmp_path, capsys):
    me = psutil.Process()
    before = {c.pid for c in _workers(me)}
    ckpt = tmp_path / "run" / "checkpoint.pt"
    killed: dict = {}

    def kill_a_worker():  # once the first checkpoint is on disk
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not ckpt.exists():
            time.sleep(0.1)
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
    assert all(not psutil.pid_exists(p) or psutil.Process(p).status() == psutil.STATUS_ZOMBIE
               for p in killed["pids"])
    assert {c.pid for c in _workers(me)} <= before
    frames = load_checkpoint(ckpt)["frames"]
    _assert_good_checkpoint(ckpt, frames)
    assert cli.main(["resume", str(ckpt), f"collector.total_frames={frames + 128}"]) == 0
    assert load_checkpoint(ckpt)["frames"] == frames + 128
    assert math.isfinite(load_checkpoint(ckpt)["history"]["eval_return"][-1])


@pytest.mark.slow  # a start of two worker processes: ~1 min on this 2-core machine
def test_an_env_error_in_a_worker_shows_its_traceback_and_names_the_worker(tmp_path, monkeypatch, capfd):
    monkeypatch.setenv(fault_envs.RAISE_AT, "40")  # worker processes inherit it: iteration 3 of 16 steps an env
    run = ["env.id=fault_envs:Flaky-v0", "collector.num_workers=2", "env.num_envs=2", "collector.frames_per_batch=64",
           "collector.total_frames=640", "logger.checkpoint_interval=2"]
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
