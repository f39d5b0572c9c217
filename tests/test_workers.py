"""Collection in worker processes (``collector.num_workers > 1``, TorchRL's ``MultiSyncCollector``): the batch
layout the per-env carries rely on, weights synced after every update, the workers' own seeds, reward
normalization kept in the training process, learning, resume, and no process left behind on a signal."""
import itertools
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import torch

from conftest import CONFIGS, install_hint, run_config
from pg_torchrl.app.checkpoint import load_checkpoint
from pg_torchrl.app.config import ConfigError, check_resume
from pg_torchrl.envs.reward_norm import RewardNormalization
from pg_torchrl.app.trainer import Trainer, trainer_from_checkpoint



def cfg(tmp_path, config, *extra):
    return run_config(config, tmp_path, "eval.episodes=3", *extra)


@pytest.mark.parametrize("override, key", [
    ("collector.num_workers=0", "collector.num_workers=0"),
    ("collector.sync=false", "collector.sync=False"),
    ("collector.backend=slurm", "collector.backend='slurm'"),
    ("collector.ray_address=auto", "collector.ray_address='auto'"),
    ("collector.frames_per_batch=264", "collector.frames_per_batch=264"),  # 264 = 33 × 8: not a multiple of 2 × 8
])
def test_bad_collector_settings_are_named(tmp_path, override, key):
    with pytest.raises(ConfigError, match=key.replace("[", r"\[")):
        cfg(tmp_path, "ppo_cartpole.yaml", "collector.num_workers=2", override)


@pytest.mark.parametrize("override, key", [
    ("env.running_obs_norm=true", "env.running_obs_norm"),  # its statistics would stay in each worker
    ("model.exploration=gsde", "model.exploration"),  # the workers' copies would never draw new noise
])
def test_what_workers_cannot_serve_is_refused(tmp_path, override, key):
    with pytest.raises(ConfigError, match=f"{key}.*worker processes"):
        cfg(tmp_path, "ppo_pendulum.yaml", "collector.num_workers=2", "model.exploration=gaussian", override)


def test_ray_backend_without_ray_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(ConfigError, match=r"collector.backend='ray' needs the ray package.*\[ray\]"):
        cfg(tmp_path, "ppo_cartpole.yaml", "collector.backend=ray")


def test_resume_cannot_change_the_number_of_workers(tmp_path):
    saved = cfg(tmp_path, "ppo_cartpole.yaml", "collector.num_workers=2")
    with pytest.raises(ConfigError, match="collector.num_workers"):
        check_resume(saved, cfg(tmp_path, "ppo_cartpole.yaml"), 0)


class Recorder:
    """An update rule that trains nothing: it keeps each batch and, after the first, makes the policy pick
    action 1 always, which the workers must see from the next batch on."""

    def __init__(self, actor):
        self.actor, self.batches = actor, []

    def __call__(self, batch):
        self.batches.append(batch.clone())
        if len(self.batches) == 1:
            with torch.no_grad():
                last = [m for m in self.actor.modules() if isinstance(m, torch.nn.Linear)][-1]
                last.weight.zero_()
                last.bias.copy_(torch.tensor([-50.0, 50.0]))
        return {}

    def start(self):
        pass

    def state_dict(self):
        return {}


def test_two_workers_layout_seeds_weight_sync_and_reward_normalization(tmp_path):
    """[W·B, T] with each row one env throughout (step counts continue across batches), distinct envs in
    every row (each worker seeded on its own), the policy updated after batch 1 used from batch 2 on, and
    reward normalization applied in the training process, its statistics fed by all the workers' envs
    together (the rewards are what the transform gives on the raw batches; CartPole's reward is 1)."""
    c = cfg(tmp_path, "ppo_cartpole.yaml", "collector.num_workers=2", "env.num_envs=3", "collector.frames_per_batch=24",
            "collector.total_frames=96", "eval.interval=0", "env.normalize_reward=true", "estimator.gamma=0.9")
    trainer = Trainer(c)
    trainer.update = recorder = Recorder(trainer.actor)
    trainer.train()
    batches = recorder.batches
    assert len(batches) == 4 and all(b.batch_size == torch.Size([6, 4]) for b in batches)
    first = batches[0]["observation"][:, 0]
    assert len({tuple(row.tolist()) for row in first}) == 6  # six different envs, none a copy of another's
    for before, after in itertools.pairwise(batches):
        done = before["next", "done"][:, -1, 0]
        carried = before["next", "step_count"][:, -1, 0]
        assert torch.equal(after["step_count"][:, 0, 0], torch.where(done, 0, carried))
    assert (batches[0]["action"] == 1).float().mean() < 0.9  # the initial policy: both actions
    for b in batches[1:]:
        assert (b["action"] == 1).all()
    reference = RewardNormalization(gamma=0.9, num_envs=6, clip=c.env.reward_clip)
    for b in batches:
        raw = b.clone()
        raw.set(("next", "reward"), torch.ones_like(b["next", "reward"]))
        assert torch.equal(reference.apply_to_batch(raw)["next", "reward"], b["next", "reward"])
    assert not (batches[-1]["next", "reward"] == 1).all()
    assert float(trainer.parts.reward_norm.count) == pytest.approx(1e-4 + 4 * 4 * 6)  # 4 batches × 4 steps × 6 envs
    state = load_checkpoint(tmp_path / "run" / "checkpoint.pt")
    assert torch.equal(state["reward_norm"]["count"], trainer.parts.reward_norm.count)


@pytest.mark.learning
@pytest.mark.parametrize("config, frames, threshold", [("ppo_cartpole.yaml", 20480, 200),
                                                       ("reinforce_cartpole.yaml", 40000, 200)])
def test_two_workers_learn_cartpole(tmp_path, config, frames, threshold):
    """2 workers × 8 envs, seed 0: PPO 391.7, REINFORCE 500.0; one process (8 envs), same budgets: 149.5 and
    500.0 (docs/benchmarks.md, "Scaling")."""
    summary = Trainer(cfg(tmp_path, config, "collector.num_workers=2", f"collector.total_frames={frames}",
                          "eval.interval=0", "eval.episodes=10")).train()
    assert summary["eval_return"] >= threshold


@pytest.mark.slow
@pytest.mark.parametrize("config, frames, extra", [
    ("a2c_cartpole.yaml", 1600, ["env.num_envs=4"]),  # 40-frame batches: 2 workers × 4 envs × 5 steps
    ("trpo_cartpole.yaml", 4096, []), ("ppo_kl_cartpole.yaml", 2048, []),
    ("trpo_mountaincar_continuous.yaml", 4096, [])])
def test_every_algorithm_runs_with_two_workers(tmp_path, config, frames, extra):
    summary = Trainer(cfg(tmp_path, config, "collector.num_workers=2", f"collector.total_frames={frames}",
                          "eval.interval=0", *extra)).train()
    assert summary["frames"] == frames


def _children_gone(pids, timeout=15.0):
    deadline = time.monotonic() + timeout
    alive = list(pids)
    while alive and time.monotonic() < deadline:
        alive = [p for p in alive if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]
        time.sleep(0.2)
    return alive


def test_reinforce_with_workers_ctrl_c_leaves_no_process_and_resumes(tmp_path):
    """REINFORCE (the per-env carry across workers) in 2 workers: a Ctrl-C at the terminal (SIGINT to the whole
    process group) saves a checkpoint and leaves no child process; the run then resumes (its parameters,
    optimizer, counters and logs continue; its envs restart: see README)."""
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "pg_torchrl.app.cli", "train", str(CONFIGS / "reinforce_cartpole.yaml"),
           "collector.num_workers=2", "collector.frames_per_batch=1600", "collector.total_frames=400000",
           "logger.checkpoint_interval=1",
           "eval.interval=0", f"logger.run_dir={tmp_path}", "logger.name=run", "logger.progress=false",
           "eval.episodes=3"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).parent.parent)})
    try:
        deadline = time.monotonic() + 120
        while not (run / "checkpoint.pt").exists() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.2)
        children = [p.pid for p in psutil.Process(proc.pid).children(recursive=True)]
        assert len(children) >= 2, children  # the two workers (and multiprocessing's resource tracker)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "interrupted (SIGINT); checkpoint saved" in err
    assert _children_gone(children) == []
    state = load_checkpoint(run / "checkpoint.pt")
    frames = state["frames"]
    assert frames >= 1600 and state["env"] is None  # worker envs are not in the checkpoint
    trainer, _ = trainer_from_checkpoint(run / "checkpoint.pt", [f"collector.total_frames={frames + 3200}",
                                                                  "logger.progress=false"], resume=True)
    trainer.train()
    after = load_checkpoint(run / "checkpoint.pt")
    assert after["frames"] == frames + 3200 and after["iteration"] == state["iteration"] + 2
    assert after["update"]["optimizer"]["state"][0]["step"] > state["update"]["optimizer"]["state"][0]["step"]
    assert after["history"]["frames"][: len(state["history"]["frames"])] == state["history"]["frames"]
    steps = [int(line.split(",")[0]) for line in (run / "logs" / "scalars" / "train" / "episode_return.csv")
             .read_text().splitlines()]
    assert steps == sorted(set(steps)) and steps[-1] == frames + 3200  # each step logged once


def ray_run(tmp_path, name):
    c = cfg(tmp_path, "ppo_cartpole.yaml", "collector.backend=ray", "collector.num_workers=2", "env.num_envs=3",
            "collector.frames_per_batch=24", "collector.total_frames=96", "eval.interval=0", f"logger.name={name}")
    trainer = Trainer(c)
    trainer.update = recorder = Recorder(trainer.actor)
    trainer.train()
    return recorder.batches


@pytest.mark.slow  # (~30 s a run here: Ray's start)
def test_ray_backend_local_two_workers_sync_seeds_and_shutdown(tmp_path):
    """collector.backend=ray, no address: the run starts a local Ray with two collector actors, collects through
    them (the same [W·B, T] layout, weights synced after every update, actors seeded: a second run samples the
    same actions) and shuts Ray down at the end."""
    ray = pytest.importorskip("ray", reason=install_hint("ray", "ray"))
    batches = ray_run(tmp_path, "a")
    assert not ray.is_initialized()
    assert len(batches) == 4 and all(b.batch_size == torch.Size([6, 4]) for b in batches)
    assert len({tuple(row.tolist()) for row in batches[0]["observation"][:, 0]}) == 6
    for before, after in itertools.pairwise(batches):
        done = before["next", "done"][:, -1, 0]
        assert torch.equal(after["step_count"][:, 0, 0], torch.where(done, 0, before["next", "step_count"][:, -1, 0]))
    for b in batches[1:]:
        assert (b["action"] == 1).all()
    assert torch.equal(ray_run(tmp_path, "b")[0]["action"], batches[0]["action"])
