"""MuJoCo (the ``mujoco`` extra; skipped without it): Hopper-v5, HalfCheetah-v5 and Walker2d-v5 through our
``make_env`` step exactly as gymnasium's own env on the same seed and actions, and every MuJoCo config trains
a few hundred steps through the Trainer (and one through the CLI) with running observation normalization."""
import gymnasium as gym
import numpy as np
import pytest
import torch

from conftest import CONFIGS, QUIET, RESUMABLE, install_hint, same_logs, same_run, whole_and_resumed

pytest.importorskip("mujoco", reason=install_hint("mujoco", "mujoco"))

from pg_torchrl.app import cli
from pg_torchrl.app.config import load_config
from pg_torchrl.envs import make_env
from pg_torchrl.app.trainer import Trainer

ENVS = {"Hopper-v5": "hopper", "HalfCheetah-v5": "halfcheetah", "Walker2d-v5": "walker2d"}
TINY = {  # a few hundred steps: one or two batches, few epochs, one evaluation episode at the end
    "ppo": ["collector.frames_per_batch=256", "collector.total_frames=512", "optim.epochs=1",
            "optim.num_minibatches=4"],
    "trpo": ["collector.frames_per_batch=256", "collector.total_frames=512", "optim.epochs=1",
             "optim.num_minibatches=2"],
    "a2c": ["collector.total_frames=300"],
}
ONE_EPISODE = [*QUIET, "eval.episodes=1"]


@pytest.mark.parametrize("env_id", list(ENVS))
def test_make_env_steps_as_gymnasium_does(env_id):
    """obs, reward, terminated, truncated for 200 steps (episodes ended by termination are reset on both sides
    and compared too); our observations are float32 copies of gymnasium's float64 ones."""
    seed, rng = 7, np.random.default_rng(0)
    ours, theirs = make_env(env_id, 1, seed=seed), gym.make(env_id)
    td = ours.reset()
    obs, _ = theirs.reset(seed=seed)
    np.testing.assert_allclose(td["observation"][0].numpy(), obs, rtol=1e-6, atol=1e-6)
    assert td["observation"].dtype == torch.float32
    low, high = theirs.action_space.low, theirs.action_space.high
    resets = 0
    for _ in range(200):
        action = rng.uniform(low, high).astype(np.float32)
        td["action"] = torch.from_numpy(action).reshape(1, -1)
        td = ours.step(td)
        obs, reward, terminated, truncated, _ = theirs.step(action)
        nxt = td["next"]
        np.testing.assert_allclose(nxt["observation"][0].numpy(), obs, rtol=1e-6, atol=1e-6)
        assert nxt["reward"].item() == pytest.approx(reward, rel=1e-6, abs=1e-6)
        assert (nxt["terminated"].item(), nxt["truncated"].item()) == (terminated, truncated)
        if terminated or truncated:
            td, resets = ours.reset(), resets + 1
            obs, _ = theirs.reset()
            np.testing.assert_allclose(td["observation"][0].numpy(), obs, rtol=1e-6, atol=1e-6)
        else:
            td = nxt.clone()
    assert resets > 0 or env_id == "HalfCheetah-v5"  # Hopper and Walker2d fall under random actions


@pytest.mark.parametrize("algorithm", list(TINY))
@pytest.mark.parametrize("env_id", list(ENVS))
def test_every_mujoco_config_trains_a_few_hundred_steps(algorithm, env_id, tmp_path):
    cfg = load_config(CONFIGS / f"{algorithm}_{ENVS[env_id]}.yaml",
                      [*TINY[algorithm], *ONE_EPISODE, f"logger.run_dir={tmp_path}", "logger.name=run"])
    assert cfg.env.running_obs_norm and cfg.env.normalize_reward and cfg.env.obs_norm_counts == "policy"  # SB3's
    trainer = Trainer(cfg)
    summary = trainer.train()
    assert summary["frames"] == cfg.collector.total_frames and np.isfinite(summary["eval_return"])
    # every observation the policy acted on, and the one after the last step
    assert float(trainer.parts.obs_norm.count) == pytest.approx(cfg.collector.total_frames + cfg.env.num_envs + 1e-4)
    assert all(torch.isfinite(p).all() for p in trainer.actor.parameters())


def test_the_cli_trains_a_mujoco_config(tmp_path):
    rc = cli.main(["train", str(CONFIGS / "a2c_hopper.yaml"), *TINY["a2c"], *ONE_EPISODE, "logger.backend=csv",
                   f"logger.run_dir={tmp_path}", "logger.name=run"])
    assert rc == 0 and (tmp_path / "run" / "checkpoint.pt").is_file()


def test_resume_is_exact_on_mujoco(tmp_path):
    """The checkpoint holds the simulations (MuJoCo envs pickle as their constructor arguments only), the
    running observation and reward statistics: stopped after its second batch and resumed, a run ends
    bit-identical to the same run uninterrupted."""
    common = ["collector.frames_per_batch=128", "collector.total_frames=512", "optim.epochs=1",
              "optim.num_minibatches=2", *RESUMABLE, "eval.episodes=1"]
    whole, resumed = whole_and_resumed(CONFIGS / "ppo_hopper.yaml", common, tmp_path)
    resumed.train()
    same_run(whole.state_dict(), resumed.state_dict())
    same_logs(tmp_path / "whole", tmp_path / "cut")
