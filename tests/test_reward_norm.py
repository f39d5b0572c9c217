"""RewardNormalization against a direct computation and against SB3's VecNormalize on the same reward
stream; in the trainer: training env only, true evaluation returns, statistics in the checkpoint."""
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from conftest import CONFIGS, install_hint
from pg_torchrl.app.config import load_config
from pg_torchrl.envs.reward_norm import RewardNormalization
from pg_torchrl.app.trainer import Trainer, trainer_from_checkpoint

B, T, GAMMA = 3, 60, 0.9


def stream(seed=0):
    rng = np.random.default_rng(seed)
    rewards = rng.normal(5.0, 3.0, size=(T, B))
    dones = rng.random((T, B)) < 0.1
    return rewards, dones


def transformed(norm, rewards, dones):
    out = []
    for t in range(T):
        nxt = TensorDict({"reward": torch.tensor(rewards[t], dtype=torch.float32).reshape(B, 1),
                          "done": torch.tensor(dones[t]).reshape(B, 1)}, [B])
        out.append(norm._step(TensorDict({}, [B]), nxt)["reward"].reshape(B).double().numpy())
    return np.stack(out)


def test_equals_a_direct_computation():
    rewards, dones = stream()
    clip = 2.0
    got = transformed(RewardNormalization(gamma=GAMMA, num_envs=B, clip=clip), rewards, dones)
    returns, seen, expected = np.zeros(B), [], []
    for t in range(T):  # the running return, then the variance of every return seen so far pooled with
        returns = GAMMA * returns + rewards[t]  # the prior (mean 0, variance 1, weight 1e-4)
        seen.extend(returns)
        x, n0 = np.array(seen), 1e-4
        n = len(x)
        var = (n0 * 1.0 + n * x.var() + x.mean() ** 2 * n0 * n / (n + n0)) / (n + n0)
        expected.append(np.clip(rewards[t] / np.sqrt(var + 1e-8), -clip, clip))
        returns[dones[t]] = 0.0
    np.testing.assert_allclose(got, np.stack(expected), rtol=1e-5, atol=1e-6)
    assert (np.abs(got) == clip).any()  # the clip is exercised


def test_apply_to_batch_equals_the_transform_in_the_env():
    """The batch form (workers' batches, normalized in the training process) gives the rewards and the
    statistics of the transform stepping inside the env."""
    rewards, dones = stream(2)
    in_env = RewardNormalization(gamma=GAMMA, num_envs=B, clip=2.0)
    expected = transformed(in_env, rewards, dones)  # [T, B]
    batch = TensorDict({"next": {"reward": torch.tensor(rewards.T, dtype=torch.float32).unsqueeze(-1),
                                 "done": torch.tensor(dones.T).unsqueeze(-1)}}, [B, T])
    on_batch = RewardNormalization(gamma=GAMMA, num_envs=B, clip=2.0)
    got = on_batch.apply_to_batch(batch)["next", "reward"].squeeze(-1).T.double().numpy()
    np.testing.assert_array_equal(got, expected)
    for name, value in in_env.state_dict().items():
        assert torch.equal(on_batch.state_dict()[name], value), name


def test_equals_sb3_vecnormalize_on_the_same_stream():
    pytest.importorskip("stable_baselines3", reason=install_hint("stable_baselines3", "bench"))
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    rewards, dones = stream(1)

    class Scripted(gym.Env):
        observation_space = gym.spaces.Box(-1, 1, (1,))
        action_space = gym.spaces.Discrete(2)

        def __init__(self, i):
            self.i, self.t = i, 0

        def reset(self, *, seed=None, options=None):
            return np.zeros(1, dtype=np.float32), {}

        def step(self, action):
            r, d = rewards[self.t, self.i], dones[self.t, self.i]
            self.t += 1
            return np.zeros(1, dtype=np.float32), float(r), bool(d), False, {}

    venv = VecNormalize(DummyVecEnv([lambda i=i: Scripted(i) for i in range(B)]), norm_obs=False, gamma=GAMMA,
                        clip_reward=10.0)
    venv.reset()
    theirs = np.stack([venv.step(np.zeros(B, dtype=np.int64))[1] for _ in range(T)])
    ours = transformed(RewardNormalization(gamma=GAMMA, num_envs=B, clip=10.0), rewards, dones)
    np.testing.assert_allclose(ours, theirs, rtol=1e-5, atol=1e-6)


def test_training_env_only_and_its_statistics_resume_exactly(tmp_path):
    common = ["env.normalize_reward=true", "collector.total_frames=1600", "logger.progress=false",
              "logger.checkpoint_interval=1", "eval.interval=1", "eval.episodes=2", f"logger.run_dir={tmp_path}"]
    cfg = load_config(CONFIGS / "a2c_pendulum.yaml", [*common, "logger.name=a"])
    trainer = Trainer(cfg)
    assert trainer.parts.reward_norm is not None
    trainer.train()
    # the trained-on rewards are scaled; evaluation reports Pendulum's true return (≤ 0, of order −1000)
    assert float(trainer.parts.reward_norm.count) > 1000 and trainer.history.eval_return[-1] < -100
    state = trainer.state_dict()
    torch.testing.assert_close(state["reward_norm"]["var"], trainer.parts.reward_norm.var)
    resumed, _ = trainer_from_checkpoint(tmp_path / "a" / "checkpoint.pt", ["collector.total_frames=2560"],
                                         resume=True)
    torch.testing.assert_close(resumed.parts.reward_norm.returns, trainer.parts.reward_norm.returns, rtol=0, atol=0)
    torch.testing.assert_close(resumed.parts.reward_norm.var, trainer.parts.reward_norm.var, rtol=0, atol=0)
    resumed.train()
    assert resumed.frames == 2560
