"""Runs a user can trust: a run killed at a random moment and resumed ends bit-identical to the same run
uninterrupted; run directories are never shared; signals save the last consistent state; non-finite
parameters stop the run with the last good checkpoint kept; evaluation is a function of the weights."""
import math
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from conftest import CONFIGS, RESUMABLE, run_config, same_logs, same_run, whole_and_resumed
from pg_torchrl.app import cli
from pg_torchrl.app.checkpoint import load_checkpoint
from pg_torchrl.app.config import ConfigError, load_config
from pg_torchrl.app.trainer import Trainer, TrainingInterrupted, trainer_from_checkpoint
from pg_torchrl.updates import NonFiniteLossError

# (config, budget): a few seconds of training each, several checkpoints to be killed between
CELLS = {"ppo": ("ppo_cartpole.yaml", 7680), "a2c": ("a2c_cartpole.yaml", 3000), "trpo": ("trpo_cartpole.yaml", 16384),
         "reinforce": ("reinforce_cartpole.yaml", 32000)}


def train_cmd(config: str, frames: int, run_dir: Path) -> list[str]:
    return [sys.executable, "-m", "pg_torchrl.app.cli", "train", str(CONFIGS / config), f"collector.total_frames={frames}",
            f"logger.run_dir={run_dir}", "logger.name=run", *RESUMABLE]


@pytest.mark.parametrize("algorithm", list(CELLS))
def test_kill_9_at_a_random_moment_then_resume_is_bit_identical(algorithm, tmp_path):
    config, frames = CELLS[algorithm]
    assert cli.main(train_cmd(config, frames, tmp_path / "a")[3:]) == 0  # uninterrupted, here: one start fewer
    rng = random.Random(algorithm)
    proc = subprocess.Popen(train_cmd(config, frames, tmp_path / "b"), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ckpt = tmp_path / "b" / "run" / "checkpoint.pt"
    deadline = time.monotonic() + 120
    while not ckpt.exists() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.005)
    time.sleep(rng.uniform(0.0, 0.5))  # anywhere: collecting, updating, logging, writing a checkpoint
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = load_checkpoint(ckpt)["frames"]
    assert killed_at < frames, "the run finished before it was killed: make the budget larger"
    assert cli.main(["resume", str(ckpt), "logger.progress=false"]) == 0
    same_run(load_checkpoint(tmp_path / "a" / "run" / "checkpoint.pt"), load_checkpoint(ckpt))
    same_logs(tmp_path / "a" / "run", tmp_path / "b" / "run")
    assert not list((tmp_path / "b" / "run").glob(".*.tmp*"))


def test_sigterm_saves_the_last_consistent_state_and_says_which(tmp_path):
    config, frames = CELLS["ppo"]
    proc = subprocess.Popen(train_cmd(config, frames * 4, tmp_path) + ["logger.checkpoint_interval=0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = tmp_path / "run" / "logs" / "scalars" / "train" / "episode_return.csv"
    deadline = time.monotonic() + 120
    while not log.exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.3)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    state = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert 0 < state["frames"] < frames * 4
    assert "SIGTERM" in err and f"checkpoint saved at {state['frames']} frames" in err and "pg-torchrl resume" in err


def tiny(tmp_path, *extra):
    return run_config("reinforce_cartpole.yaml", tmp_path, "collector.frames_per_batch=800",
                      "collector.total_frames=3200", "eval.episodes=3", "eval.interval=0",
                      "logger.checkpoint_interval=1", *extra)


def test_a_second_signal_stops_at_once_and_saves_nothing_new(tmp_path, monkeypatch):
    from pg_torchrl import envs

    trainer = Trainer(tiny(tmp_path))
    steps = {"n": 0}
    original = envs.VectorGymEnv._step

    def step(self, td):
        steps["n"] += 1
        if steps["n"] in (250, 260):  # twice while collecting the third batch
            os.kill(os.getpid(), signal.SIGINT)
        return original(self, td)

    monkeypatch.setattr(envs.VectorGymEnv, "_step", step)
    with pytest.raises(KeyboardInterrupt):
        trainer.train()
    ckpt = tmp_path / "run" / "checkpoint.pt"
    assert load_checkpoint(ckpt)["frames"] == 1600 and trainer.last_checkpoint == (1600, ckpt)


def test_run_directories_are_never_shared(tmp_path, monkeypatch):
    cfg = tiny(tmp_path, "logger.name=null")
    monkeypatch.setattr(time, "strftime", lambda fmt: "20261215-120000")  # two runs in the same second
    a, b = Trainer(cfg), Trainer(cfg)
    assert a.run_dir != b.run_dir and b.run_dir.name == a.run_dir.name + "_2"
    a.close(), b.close()
    Trainer(tiny(tmp_path)).train()
    with pytest.raises(ConfigError, match="already holds a run .*logger.overwrite=true"):
        Trainer(tiny(tmp_path))
    first = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    (tmp_path / "run" / ".checkpoint.pt.tmp999").write_bytes(b"partial")  # a write killed before its rename
    replaced = Trainer(tiny(tmp_path, "logger.overwrite=true", "collector.total_frames=1600"))
    assert not (tmp_path / "run" / "checkpoint.pt").exists() and not list((tmp_path / "run").rglob("*.csv"))
    assert not list((tmp_path / "run").glob(".*.tmp*"))
    with pytest.raises(ConfigError, match="in use by another process"):  # locked while its trainer lives
        Trainer(tiny(tmp_path, "logger.overwrite=true"))
    replaced.train()
    assert load_checkpoint(tmp_path / "run" / "checkpoint.pt")["frames"] == 1600 != first["frames"]


def test_non_finite_parameters_stop_the_run_and_the_last_good_checkpoint_stays(tmp_path):
    cfg = run_config("a2c_cartpole.yaml", tmp_path, "optim.lr=1e38", "optim.critic_lr=1e38", "optim.max_grad_norm=null",
                     "collector.total_frames=4000", "logger.checkpoint_interval=1")
    with pytest.raises(NonFiniteLossError, match=r"non-finite in the update of iteration \d+"):
        Trainer(cfg).train()
    ckpt = tmp_path / "run" / "checkpoint.pt"
    if ckpt.exists():
        state = load_checkpoint(ckpt)
        assert all(torch.isfinite(v).all() for net in ("actor", "critic") for v in state[net].values())


def test_evaluation_is_a_function_of_the_weights(tmp_path, monkeypatch):
    trainer = Trainer(run_config("reinforce_cartpole.yaml", tmp_path, "collector.total_frames=8000", "eval.interval=1",
                                 "eval.episodes=4"))
    summary = trainer.train()
    again = [trainer.evaluate() for _ in range(3)]  # however often, whenever: the same numbers
    assert all(r == (summary["eval_return"], summary["eval_return_std"]) for r in again)
    fresh, _ = trainer_from_checkpoint(tmp_path / "run" / "checkpoint.pt", ["eval.episodes=4"])
    assert fresh.evaluate() == again[0]  # what `pg-torchrl evaluate --episodes 4` reports
    import numpy as np

    from pg_torchrl.app import trainer as trainer_module

    monkeypatch.setattr(trainer_module, "evaluate", lambda *a, **k: np.array([1.0, float("nan")]))
    with pytest.raises(NonFiniteLossError, match=r"evaluation returns \[1.0, nan\] on CartPole-v1 .* not finite"):
        trainer.evaluate()


def test_a_larger_budget_continues_the_annealing_without_a_jump(tmp_path):
    cfg = run_config("ppo_cartpole.yaml", tmp_path, "collector.total_frames=2560", "eval.interval=0")
    trainer = Trainer(cfg)
    trainer.train()
    lr_end = trainer.update.optimizer.param_groups[0]["lr"]
    assert lr_end == pytest.approx(0.0, abs=1e-12)  # annealed to 0 at the end of the budget
    ckpt = tmp_path / "run" / "checkpoint.pt"
    with pytest.raises(ConfigError, match="total_frames"):
        trainer_from_checkpoint(ckpt, ["collector.total_frames=1280"], resume=True)
    # stopped halfway instead: 5 of 10 batches, lr factor 0.5; extended to 20 batches, it decays from 0.5
    half = load_config(CONFIGS / "ppo_cartpole.yaml", [
        "collector.total_frames=2560", "logger.progress=false", f"logger.run_dir={tmp_path}", "logger.name=half",
        "eval.interval=0", "logger.checkpoint_interval=5"])
    t = Trainer(half)
    original = t.update.step

    def stop_after_five(batch, index):
        out = original(batch, index)
        if index == 4:
            os.kill(os.getpid(), signal.SIGTERM)
        return out

    t.update.step = stop_after_five
    with pytest.raises(TrainingInterrupted):
        t.train()
    lr0 = half.optim.lr
    assert t.update.optimizer.param_groups[0]["lr"] == pytest.approx(lr0 * 0.5)
    resumed, _ = trainer_from_checkpoint(tmp_path / "half" / "checkpoint.pt", ["collector.total_frames=5120"],
                                         resume=True, schedule="continue")
    logs = resumed.update(resumed_batch(resumed))
    assert logs["ppo/lr"] == pytest.approx(lr0 * 0.5 * (1 - 256 / (5120 - 1280)))
    assert not math.isclose(logs["ppo/lr"], lr0 * (1 - 6 * 256 / 5120))  # not the restarted schedule


def resumed_batch(trainer):
    from torchrl.collectors import Collector

    collector = Collector(trainer.env, trainer.actor, frames_per_batch=256, total_frames=256,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    return batch


@pytest.mark.parametrize("config,frames,stop_after,extra", [
    ("trpo_mountaincar.yaml", 6144, 1, []),  # potential-based shaping and observation normalization
    # gSDE's held noise, clipped box actions, minibatches (ReplayBuffer); 2 of the config's 10 epochs (64
    # minibatches each) are enough to check that a resume is exact, at a fifth of the updates
    ("ppo_pendulum.yaml", 12288, 1, ["optim.epochs=2"]),
    ("a2c_mountaincar_continuous.yaml", 2000, 2, []),  # RMSprop, clipped box actions
    ("reinforce_mountaincar_continuous.yaml", 6144, 1, []),  # carried unfinished episodes
    ("ppo_kl_cartpole.yaml", 1536, 2, []),  # adaptive β
    ("a2c_pendulum.yaml", 1280, 7, ["env.normalize_reward=true"]),  # reward normalization's running statistics
    ("ppo_pendulum.yaml", 12288, 1, ["model.exploration=gaussian", "model.continuous_distribution=tanh_normal",
                                     "optim.epochs=2"]),
])
def test_resume_is_exact_on_the_other_envs_of_the_configs(config, frames, stop_after, extra, tmp_path):
    whole, resumed = whole_and_resumed(CONFIGS / config, [f"collector.total_frames={frames}", *RESUMABLE, *extra],
                                       tmp_path, stop_after=stop_after)
    resumed.train()
    same_run(whole.state_dict(), resumed.state_dict())
    same_logs(tmp_path / "whole", tmp_path / "cut")


@pytest.mark.slow  # inductor compiles the loss: ~1.5 min on 2 cores with an empty cache, seconds once it is warm
def test_resume_is_exact_with_optim_compile(tmp_path):
    """With ``optim.compile`` on, the resumed trainer's loss is compiled again — its kernels come from the cache
    the first run filled — and the run ends bit-identical to the same run uninterrupted."""
    overrides = ["collector.total_frames=2048", "optim.compile=true", *RESUMABLE]
    whole, resumed = whole_and_resumed(CONFIGS / "ppo_cartpole.yaml", overrides, tmp_path, stop_after=2)
    resumed.train()
    same_run(whole.state_dict(), resumed.state_dict())
    same_logs(tmp_path / "whole", tmp_path / "cut")
