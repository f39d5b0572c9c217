"""What a new user tripped over: extending a finished run, the progress output, the learning curve, the run
directory's lock file, the messages of resume / evaluate, and the README's stated CartPole figures."""
import io
import os
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from pg_torchrl.app import cli, plotting, rundir
from pg_torchrl.app.checkpoint import load_checkpoint
from pg_torchrl.app.config import ConfigError, load_config
from pg_torchrl.app.evaluation import History
from pg_torchrl.app.trainer import Trainer, TrainingInterrupted

ROOT = Path(__file__).parent.parent
PPO = ROOT / "configs" / "ppo_cartpole.yaml"


def ppo(tmp_path, *extra, name="run"):
    """PPO on CartPole with lr and ε annealing, 5 batches of 256 frames, 2 epochs each."""
    return load_config(PPO, ["collector.total_frames=1280", "optim.epochs=2", "eval.episodes=2", "eval.interval=3",
                             "logger.progress=false", f"logger.run_dir={tmp_path}", f"logger.name={name}", *extra])


def actor_of(path: Path) -> dict:
    return load_checkpoint(path)["actor"]


def lr_log(run: Path) -> list[tuple[int, float]]:
    rows = (run / "logs" / "scalars" / "ppo" / "lr.csv").read_text().splitlines()
    return [(int(a), float(b)) for a, b in (r.split(",")[:2] for r in rows)]


# ---- extending a finished run --------------------------------------------------------------------------


def test_extending_a_finished_run_trains_with_the_stretched_schedule(tmp_path, capsys):
    Trainer(ppo(tmp_path, "logger.log_interval=1")).train()
    run = tmp_path / "run"
    before = actor_of(run / "checkpoint.pt")
    assert lr_log(run)[-1][1] == 0.0  # the last batch of a budget trains at factor 0 (SB3's schedule)
    assert cli.main(["resume", str(run / "checkpoint.pt"), "collector.total_frames=2560",
                     "logger.progress=false"]) == 0
    after = actor_of(run / "checkpoint.pt")
    assert any(not torch.equal(before[k], after[k]) for k in before), "the extension did not change the policy"
    # stretch (the default): the schedule of a 2560-frame run from the start, 1 − (i+1)·256/2560 for batch i
    lrs = dict(lr_log(run))
    for i in range(5, 10):
        assert lrs[(i + 1) * 256] == pytest.approx(1.0e-3 * (1 - (i + 1) * 256 / 2560))


def test_resume_schedule_choices(tmp_path, capsys):
    Trainer(ppo(tmp_path, "logger.log_interval=1")).train()
    run = tmp_path / "run"
    # continue from the factor reached (0): refused, naming the annealed keys
    assert cli.main(["resume", str(run), "collector.total_frames=2560", "logger.progress=false",
                     "--schedule", "continue"]) == 2
    err = capsys.readouterr().err
    assert "ppo.anneal_lr" in err and "ppo.anneal_clip" in err and "step size 0" in err
    assert cli.main(["resume", str(run), "collector.total_frames=2560", "logger.progress=false",
                     "--schedule", "restart"]) == 0
    lrs = dict(lr_log(run))
    for i in range(5, 10):  # from 1 at the resume to 0 at the new end
        assert lrs[(i + 1) * 256] == pytest.approx(1.0e-3 * (1 - (i + 1 - 5) * 256 / (2560 - 1280)))


def test_a_trainer_refuses_a_zero_annealing_factor(tmp_path):
    with pytest.raises(ConfigError, match=r"ppo\.anneal_lr, ppo\.anneal_clip .*step size 0"):
        Trainer(ppo(tmp_path), schedule=(2, 0.0))
    Trainer(ppo(tmp_path, "ppo.anneal_lr=false", "ppo.anneal_clip=false", name="constant"), schedule=(2, 0.0)).close()


def test_resuming_a_finished_run_at_its_budget_says_nothing_was_trained(tmp_path, capsys):
    Trainer(ppo(tmp_path)).train()
    capsys.readouterr()
    assert cli.main(["resume", str(tmp_path / "run" / "checkpoint.pt"), "logger.progress=false"]) == 0
    out = capsys.readouterr().out
    assert "frames/s" not in out
    assert "nothing to train" in out and "no frames trained" in out


def test_evaluate_takes_a_run_directory(tmp_path, capsys):
    Trainer(ppo(tmp_path)).train()
    capsys.readouterr()
    assert cli.main(["evaluate", str(tmp_path / "run"), "--episodes", "2"]) == 0
    assert "return" in capsys.readouterr().out
    assert cli.main(["evaluate", str(tmp_path), "--episodes", "2"]) == 2  # no checkpoint.pt there: said so
    assert f"{tmp_path}: not a file, and a directory without a checkpoint.pt" in capsys.readouterr().err


# ---- progress output ----------------------------------------------------------------------------------


class FakeTerminal(io.StringIO):
    def isatty(self):
        return True


@pytest.mark.parametrize("terminal", [True, False])
def test_the_progress_shows_the_final_evaluation(tmp_path, monkeypatch, capsys, terminal):
    if terminal:
        monkeypatch.setattr(sys, "stderr", FakeTerminal())
    summary = Trainer(ppo(tmp_path, "logger.progress=true", "logger.print_every=1")).train()
    captured = capsys.readouterr()
    text = sys.stderr.getvalue() if terminal else captured.out + captured.err
    shown = re.findall(r"eval[= ](-?\d+\.\d)", text)
    assert shown, text
    assert shown[-1] == f"{summary['eval_return']:.1f}"  # not the evaluation at iteration 3


@pytest.mark.parametrize("progress", ["true", "false"])
def test_plain_lines_when_not_a_terminal(tmp_path, capsys, progress):
    Trainer(ppo(tmp_path, f"logger.progress={progress}", "logger.print_every=2")).train()
    captured = capsys.readouterr()
    assert "\r" not in captured.out + captured.err  # no bar redraws in a file
    lines = [line for line in captured.out.splitlines() if line.startswith("frames ")]
    assert [line.split()[1] for line in lines] == ["512/1280", "1024/1280", "1280/1280"]  # every 2, and the end
    assert all("iteration" in line and "return" in line and "fps" in line for line in lines)
    assert "eval 0" not in lines[0]  # the evaluation shows from iteration 3 on
    assert "eval" in lines[-1]


def test_print_every_zero_is_silent(tmp_path, capsys):
    Trainer(ppo(tmp_path, "logger.print_every=0")).train()
    assert "frames " not in capsys.readouterr().out


# ---- the learning curve -------------------------------------------------------------------------------


def drawn_figure(monkeypatch, history, **kwargs):
    figures = []
    monkeypatch.setattr(plotting, "_save", lambda fig, path: (fig.canvas.draw(), figures.append(fig)))
    monkeypatch.setattr(plotting._pyplot(), "close", lambda fig: None)
    plotting.plot_history(history, title="t", path="unused.png", **kwargs)
    return figures[0]


def test_the_curve_draws_isolated_training_returns(monkeypatch):
    nan = float("nan")
    returns = [nan, -200.0, nan, nan, -180.0, nan, -150.0, -140.0, nan]  # MountainCar: few batches finish one
    history = History(frames=[256 * (i + 1) for i in range(9)], train_return=returns)
    ax = drawn_figure(monkeypatch, history).axes[0]
    drawn = set()
    for line in ax.get_lines():
        x, y = np.asarray(line.get_xdata(), float), np.asarray(line.get_ydata(), float)
        ok = np.isfinite(y)
        marked = line.get_marker() not in (None, "None", "", " ")
        for j in np.flatnonzero(ok):  # a point shows if it has a marker or a finite neighbour to join
            if marked or (j > 0 and ok[j - 1]) or (j + 1 < len(y) and ok[j + 1]):
                drawn.add((int(x[j]), float(y[j])))
    expected = {(f, r) for f, r in zip(history.frames, returns) if np.isfinite(r)}
    assert expected <= drawn, expected - drawn


def test_the_legend_covers_no_curve(monkeypatch):
    history = History(frames=[256 * (i + 1) for i in range(40)], train_return=[500.0] * 40)
    history.record_eval(5120, 500.0, 0.0, 1.0)
    history.record_eval(10240, 500.0, 0.0, 2.0)
    fig = drawn_figure(monkeypatch, history, episodes=10)
    ax = fig.axes[0]
    renderer = fig.canvas.get_renderer()
    legend, axes = ax.get_legend().get_window_extent(renderer), ax.get_window_extent(renderer)
    assert not legend.overlaps(axes), (legend, axes)
    assert fig.bbox.contains(legend.x0, legend.y0) and fig.bbox.contains(legend.x1, legend.y1)  # not cut off


def test_an_interrupted_run_writes_its_learning_curve(tmp_path):
    trainer = Trainer(ppo(tmp_path))
    original = trainer.update.step

    def stop_after_two(batch, index):
        out = original(batch, index)
        if index == 1:
            os.kill(os.getpid(), signal.SIGTERM)
        return out

    trainer.update.step = stop_after_two
    with pytest.raises(TrainingInterrupted):
        trainer.train()
    assert (tmp_path / "run" / "learning_curve.png").stat().st_size > 1000


# ---- the run directory's lock -------------------------------------------------------------------------


def test_a_finished_run_leaves_no_lock_file(tmp_path):
    Trainer(ppo(tmp_path)).train()
    assert not (tmp_path / "run" / ".lock").exists()
    assert (tmp_path / "run" / "checkpoint.pt").is_file()


def test_a_run_refused_at_start_leaves_no_directory(tmp_path):
    cfg = ppo(tmp_path, "logger.name=null")  # a default, unique name: the trainer creates the directory

    def broken_env(num_envs, seed):
        raise ValueError("no such env")

    with pytest.raises(ValueError, match="no such env"):
        Trainer(cfg, env=broken_env)
    assert list(tmp_path.iterdir()) == []
    keep = tmp_path / "mine"
    keep.mkdir()  # a directory the user made is left where it was
    with pytest.raises(ValueError, match="no such env"):
        Trainer(ppo(tmp_path, name="mine"), env=broken_env)
    assert keep.is_dir() and list(keep.iterdir()) == []


def test_a_lock_file_deleted_under_a_waiting_process_is_not_taken(tmp_path, monkeypatch):
    """B opens .lock; its holder A deletes it and releases; C creates and locks a new .lock; then B's
    flock succeeds on A's deleted file. B must see that and be refused (C holds the directory)."""
    cfg = ppo(tmp_path)
    path = tmp_path / "d"
    path.mkdir()
    a = rundir.RunDir(cfg, path, existing=True)
    a.lock()
    b = rundir.RunDir(cfg, path, existing=True)
    c = rundir.RunDir(cfg, path, existing=True)
    flock, calls = rundir.fcntl.flock, []

    def flock_after_a_and_c(f, op):
        if not calls:  # B has opened A's file; before it locks, A lets go and C takes the directory
            calls.append(op)
            a.release()
            c.lock()
        return flock(f, op)

    monkeypatch.setattr(rundir.fcntl, "flock", flock_after_a_and_c)
    with pytest.raises(ConfigError, match=rf"in use by another process \(pid {os.getpid()}\)"):
        b.lock()
    assert c.locked and not b.locked
    c.release()
    b.lock()  # free now
    assert b.locked and (path / ".lock").read_text() == str(os.getpid())
    b.release()


def test_kill_9_leaks_no_semaphore(tmp_path):
    """tqdm's bar (on a terminal) made a multiprocessing lock: the resource tracker warned of it after kill -9."""
    pty = pytest.importorskip("pty")
    import fcntl
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))  # tqdm draws nothing at width 0
    proc = subprocess.Popen(
        [sys.executable, "-m", "pg_torchrl.app.cli", "train", str(PPO), "collector.total_frames=1000192",
         "eval.interval=0", "logger.checkpoint_interval=0", f"logger.run_dir={tmp_path}"],
        stdin=subprocess.DEVNULL, stdout=slave, stderr=slave, env=dict(os.environ, PYTHONPATH=str(ROOT)))
    os.close(slave)
    text, deadline, killed = b"", time.monotonic() + 300, False
    try:
        while time.monotonic() < deadline:  # until every holder of the terminal (the tracker too) has exited
            ready, _, _ = select.select([master], [], [], 1.0)
            if ready:
                try:
                    chunk = os.read(master, 65536)
                except OSError:  # EIO: the terminal has no holder left
                    break
                if not chunk:
                    break
                text += chunk
            if not killed and b"frames/s" in text:  # the bar is drawn: tqdm's lock exists
                proc.send_signal(signal.SIGKILL)
                killed = True
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)
    assert killed, text.decode(errors="replace")[-2000:]
    assert b"leaked semaphore" not in text, text.decode(errors="replace")[-2000:]


# ---- the README's figures -----------------------------------------------------------------------------


def readme_cartpole_claims() -> dict:
    """The numbers the README states for `pg-torchrl train configs/ppo_cartpole.yaml`."""
    text = " ".join((ROOT / "README.md").read_text().split())
    (sentence,) = re.findall(r"\(measured[^)]*\)", text)[:1]
    number = r"(\d[\d,]*(?:\.\d+)?k?)"

    def value(s: str) -> float:
        return float(s.replace(",", "").rstrip("k")) * (1000 if s.endswith("k") else 1)

    claims = {"from": value(re.search(rf"500(?:\.0)? from {number} frames on", sentence).group(1))}
    claims["evals"] = {int(value(f)): value(r) for r, f in re.findall(rf"{number} at {number} frames", sentence)}
    claims["final"] = value(re.search(rf"final {number} ±", sentence).group(1))
    return claims


def first_from_which(history: History, value: float) -> int:
    frames, returns = history.eval_frames, history.eval_return
    k = len(returns)
    while k > 0 and returns[k - 1] >= value:
        k -= 1
    return frames[k] if k < len(frames) else None


@pytest.mark.slow
def test_the_readme_cartpole_figures(tmp_path):
    """`pg-torchrl train configs/ppo_cartpole.yaml` as the README describes it (seed 0, 100k frames)."""
    claims = readme_cartpole_claims()
    trainer = Trainer(load_config(PPO, ["logger.progress=false", "logger.backend=none", f"logger.run_dir={tmp_path}"]))
    summary = trainer.train()
    assert first_from_which(trainer.history, 500.0) == claims["from"]
    got = dict(zip(trainer.history.eval_frames, trainer.history.eval_return))
    for frames, value in claims["evals"].items():
        assert round(got[frames], 1) == value, frames
    assert round(summary["eval_return"], 1) == claims["final"]
