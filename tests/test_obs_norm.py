"""RunningObsNorm against a direct computation and against SB3's VecNormalize(norm_obs=True, norm_reward=False)
on the same observation stream; in the trainer: updated by the training env only, evaluation reads the same
statistics frozen, the config keys, and exact resume with the statistics in the checkpoint."""

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from conftest import CONFIGS, RESUMABLE, install_hint, run_config, same_logs, same_run, whole_and_resumed
from pg_torchrl.app.config import ConfigError, check_resume, load_config
from pg_torchrl.envs import VectorGymEnv
from pg_torchrl.envs.obs_norm import RunningObsNorm
from pg_torchrl.envs.vector import make_vector_env
from pg_torchrl.app.trainer import Trainer, trainer_from_checkpoint

B, T, D = 3, 40, 4


def stream(seed=0):
    rng = np.random.default_rng(seed)  # coordinates of very different location and scale
    return rng.normal([5.0, -3.0, 0.0, 100.0], [0.5, 2.0, 10.0, 30.0], size=(T + 1, B, D)).astype(np.float32)


def step(norm, obs_t):
    nxt = TensorDict({"observation": torch.from_numpy(obs_t)}, [B])
    return norm._step(TensorDict({}, [B]), nxt)["observation"].double().numpy()


def test_equals_a_direct_computation_and_a_reset_is_normalized_not_counted():
    obs, clip = stream(), 2.0
    norm = RunningObsNorm((D,), clip=clip)
    got = np.stack([step(norm, obs[t]) for t in range(T)])
    expected, n0 = [], 1e-4
    for t in range(T):  # every row seen so far, pooled with the prior (mean 0, variance 1, weight 1e-4)
        x = obs[: t + 1].reshape(-1, D).astype(np.float64)
        n = len(x)
        mean = n * x.mean(0) / (n + n0)
        var = (n0 * 1.0 + n * x.var(0) + x.mean(0) ** 2 * n0 * n / (n + n0)) / (n + n0)
        expected.append(np.clip((obs[t] - mean) / np.sqrt(var + 1e-8), -clip, clip))
    np.testing.assert_allclose(got, np.stack(expected), rtol=1e-5, atol=1e-5)
    assert (np.abs(got) == clip).any() and (np.abs(got) < clip).any()  # the clip is exercised, not everywhere
    count, mean = float(norm.count), norm.mean.clone()
    reset = norm._reset(TensorDict({}, [B]), TensorDict({"observation": torch.from_numpy(obs[T])}, [B]))
    assert float(norm.count) == count and torch.equal(norm.mean, mean)  # not counted
    by_hand = np.clip((obs[T] - mean.numpy()) / np.sqrt(norm.var.numpy() + 1e-8), -clip, clip)
    np.testing.assert_allclose(reset["observation"].numpy(), by_hand, rtol=1e-5, atol=1e-5)


def test_equals_sb3_vecnormalize_on_the_same_stream():
    pytest.importorskip("stable_baselines3", reason=install_hint("stable_baselines3", "bench"))
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    obs = stream(1)

    class Scripted(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (D,), dtype=np.float32)
        action_space = gym.spaces.Discrete(2)

        def __init__(self, i):
            self.i, self.t = i, 0

        def reset(self, *, seed=None, options=None):
            self.t = 0
            return obs[0, self.i], {}

        def step(self, action):
            self.t += 1
            return obs[self.t, self.i], 0.0, False, False, {}

    venv = VecNormalize(DummyVecEnv([lambda i=i: Scripted(i) for i in range(B)]), norm_obs=True, norm_reward=False)
    theirs = [venv.reset()] + [venv.step(np.zeros(B, dtype=np.int64))[0] for _ in range(T)]
    ours_norm = RunningObsNorm((D,))
    ours_norm.update(torch.from_numpy(obs[0]))  # SB3 counts the reset observation; the transform's reset does not
    ours = [ours_norm.normalize(torch.from_numpy(obs[0])).double().numpy()] + [step(ours_norm, obs[t]) for t in
                                                                              range(1, T + 1)]
    np.testing.assert_allclose(np.stack(ours), np.stack(theirs), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ours_norm.var.numpy(), venv.obs_rms.var, rtol=1e-6)  # SB3: float32 batch moments
    assert float(ours_norm.count) == pytest.approx(venv.obs_rms.count, rel=1e-12)


def _episodic_vector(obs, period):
    """A SyncVectorEnv (autoreset off) of ``obs.shape[1]`` scripted envs: env i's k-th reset-or-step call returns
    ``obs[k, i]`` and terminates every ``period + i`` calls, so both libraries see one stream, resets included."""
    import gymnasium as gym
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    class Episodic(gym.Env):
        observation_space = gym.spaces.Box(-np.inf, np.inf, (D,), dtype=np.float32)
        action_space = gym.spaces.Discrete(2)

        def __init__(self, i):
            self.i, self.k = i, -1

        def reset(self, *, seed=None, options=None):
            self.k += 1
            return obs[self.k, self.i], {}

        def step(self, action):
            self.k += 1
            return obs[self.k, self.i], 0.0, self.k % (period + self.i) == 0, False, {}

    fns = [lambda i=i: Episodic(i) for i in range(obs.shape[1])]
    return SyncVectorEnv(fns, autoreset_mode=AutoresetMode.DISABLED), fns


@pytest.mark.parametrize("fused", [True, False], ids=["fused", "transform"])
@pytest.mark.parametrize("envs", [1, 3])
def test_counts_policy_is_sb3s_rule_over_episodes(fused, envs):
    """``counts="policy"`` counts what SB3's VecNormalize counts (each reset observation, no terminal one) over
    episodes of 4–8 steps: the same count and statistics; with one env the same normalized observations too
    (with several, SB3 merges a step's rows and the reset ones in one update: see the module docstring)."""
    pytest.importorskip("stable_baselines3", reason=install_hint("stable_baselines3", "bench"))
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
    from torchrl.envs import TransformedEnv

    steps = 60
    obs = np.random.default_rng(3).normal([5.0, -3.0, 0.0, 100.0], [0.5, 2.0, 10.0, 30.0],
                                          size=(2 * steps + 2, envs, D)).astype(np.float32)
    vec, fns = _episodic_vector(obs, period=4)
    venv = VecNormalize(DummyVecEnv(fns), norm_obs=True, norm_reward=False)
    theirs = [venv.reset()] + [venv.step(np.zeros(envs, dtype=np.int64))[0] for _ in range(steps - 1)]
    norm = RunningObsNorm((D,), counts="policy")
    env = VectorGymEnv(vec, transforms=[norm]) if fused else TransformedEnv(VectorGymEnv(vec), norm)
    rollout = env.rollout(steps, break_when_any_done=False)
    ours = rollout["observation"].transpose(0, 1).numpy()
    assert ours.shape == (steps, envs, D) and rollout["next", "done"].sum() >= 7 * envs  # episodes ended, restarted
    venv.step(np.zeros(envs, dtype=np.int64))  # SB3's step `steps` counts what our rollout's last reset did
    assert float(norm.count) == pytest.approx(venv.obs_rms.count, rel=1e-12)
    np.testing.assert_allclose(norm.mean.numpy(), venv.obs_rms.mean, rtol=1e-6, atol=1e-6)  # SB3: float32 moments
    np.testing.assert_allclose(norm.var.numpy(), venv.obs_rms.var, rtol=1e-5)
    if envs == 1:
        np.testing.assert_allclose(ours, np.stack(theirs), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("fused", [True, False], ids=["fused", "transform"])
def test_counts_all_is_gymnasiums_normalize_observation_on_one_env(fused):
    """``counts="all"`` counts every observation the env returns, the terminal and the reset ones: gymnasium's
    ``NormalizeObservation`` on one env (CleanRL's wrapper), in its order, with the same statistics."""
    from gymnasium.wrappers import NormalizeObservation
    from torchrl.envs import TransformedEnv

    steps = 60
    obs = np.random.default_rng(4).normal([5.0, -3.0, 0.0, 100.0], [0.5, 2.0, 10.0, 30.0],
                                          size=(2 * steps + 2, 1, D)).astype(np.float32)
    vec, fns = _episodic_vector(obs, period=5)
    wrapped = NormalizeObservation(fns[0]())
    theirs, terminal = [wrapped.reset()[0]], []
    for _ in range(steps):
        o, _, term, _, _ = wrapped.step(0)
        if term:
            terminal.append(o)
            o = wrapped.reset()[0]
        theirs.append(o)
    norm = RunningObsNorm((D,), counts="all")
    env = VectorGymEnv(vec, transforms=[norm]) if fused else TransformedEnv(VectorGymEnv(vec), norm)
    rollout = env.rollout(steps, break_when_any_done=False)[0]
    done = rollout["next", "done"].reshape(-1)
    assert done.sum() >= 10
    np.testing.assert_allclose(rollout["observation"].numpy(), np.stack(theirs[:steps]), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(rollout["next", "observation"][done].numpy(), np.stack(terminal), rtol=1e-5, atol=1e-5)
    assert float(norm.count) == pytest.approx(wrapped.obs_rms.count, rel=1e-12)
    np.testing.assert_allclose(norm.var.numpy(), wrapped.obs_rms.var, rtol=1e-6)


@pytest.mark.parametrize("fused", [True, False], ids=["fused", "transform"])
@pytest.mark.parametrize("counts", ["step", "policy", "all"])
def test_each_count_rule_merges_exactly_its_rows_with_several_envs(counts, fused):
    """Three envs ending episodes at different steps (partial resets): the statistics are those of exactly the
    rows the rule names, computed directly from the stream (each env's k-th call returns obs[k, i]); env 0's
    last step ends an episode."""
    from torchrl.envs import TransformedEnv

    steps, period, envs = 40, 4, 3
    obs = np.random.default_rng(5).normal(
        [5.0, -3.0, 0.0, 100.0], [0.5, 2.0, 10.0, 30.0], size=(2 * steps + 2, envs, D)).astype(np.float32)
    vec, _ = _episodic_vector(obs, period)
    norm = RunningObsNorm((D,), counts=counts)
    env = VectorGymEnv(vec, transforms=[norm]) if fused else TransformedEnv(VectorGymEnv(vec), norm)
    env.rollout(steps, break_when_any_done=False)
    rows = []
    for i in range(envs):  # replay env i's calls: a reset, then steps, each terminal one followed by a reset
        k, resets, terminal, stepped = 0, {0}, set(), set()
        for t in range(steps):
            k += 1
            stepped.add(k)
            if k % (period + i) == 0:
                terminal.add(k)
                if t < steps - 1:  # the rollout's last step is a plain step: no reset after it
                    k += 1
                    resets.add(k)
        keep = {"step": stepped, "policy": (stepped - terminal) | resets, "all": stepped | resets}[counts]
        rows += [obs[j, i] for j in sorted(keep)]
    x, n0 = np.stack(rows).astype(np.float64), 1e-4
    assert len(terminal) >= 7 and float(norm.count) == pytest.approx(len(x) + n0, rel=1e-12)
    mean = len(x) * x.mean(0) / (len(x) + n0)
    var = (n0 + len(x) * x.var(0) + x.mean(0) ** 2 * n0 * len(x) / (len(x) + n0)) / (len(x) + n0)
    np.testing.assert_allclose(norm.mean.numpy(), mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(norm.var.numpy(), var, rtol=1e-9)


def test_counts_policy_names_a_done_flag_that_does_not_match_the_rows():
    norm = RunningObsNorm((D,), counts="policy")
    nxt = TensorDict({"observation": torch.zeros(B, D), "done": torch.zeros(B + 1, 1, dtype=torch.bool)}, [])
    with pytest.raises(ValueError, match=r"needs one 'done' flag per observation row: got shape \(4, 1\) for 3 rows"):
        norm._step(TensorDict({}, []), nxt)
    with pytest.raises(KeyError, match=r"reads the step's done flag 'done', which the step did not write"):
        norm._step(TensorDict({}, [B]), TensorDict({"observation": torch.zeros(B, D)}, [B]))


def test_counts_policy_skips_the_restored_reset_on_the_transform_path():
    """Over a VectorGymEnv restored from its run state, the transform's first reset counts no row after
    ``skip_next_reset_count``: the statistics continue as the uninterrupted env's."""
    from torchrl.envs import TransformedEnv

    def make():
        norm = RunningObsNorm((3,), counts="policy")
        return TransformedEnv(VectorGymEnv(make_vector_env("Pendulum-v1", 2)), norm), norm

    def run(env, td, n):
        for _ in range(n):  # Pendulum ends its episodes at 200 steps: resets inside both stretches
            td.set("action", torch.full((2, 1), 0.5))
            _, td = env.step_and_maybe_reset(td)
        return td

    env, norm = make()
    env.set_seed(0)
    td = run(env, env.reset(), 150)
    state, stats = env.base_env.run_state(), {k: v.clone() for k, v in norm.state_dict().items()}
    run(env, td, 150)
    again, norm2 = make()
    norm2.load_state_dict(stats)
    again.base_env.set_run_state(state)
    norm2.skip_next_reset_count()
    run(again, again.reset(), 150)
    assert float(norm2.count) == float(norm.count) == pytest.approx(2 * 301 + 1e-4)  # each row the policy acts on
    assert torch.equal(norm2.mean, norm.mean) and torch.equal(norm2.var, norm.var)


def test_the_frozen_twin_reads_the_same_statistics_and_never_updates_them():
    obs = stream(2)
    norm = RunningObsNorm((D,))
    twin = norm.frozen()
    step(twin, obs[0])
    assert float(norm.count) == pytest.approx(1e-4)  # the twin never counts
    step(norm, obs[1])
    np.testing.assert_array_equal(step(twin, obs[2]), norm.normalize(torch.from_numpy(obs[2])).numpy())
    norm.load_state_dict({"mean": torch.zeros(D, dtype=torch.float64), "var": torch.full((D,), 4.0, dtype=torch.float64),
                          "count": torch.tensor(7.0, dtype=torch.float64)})
    assert torch.equal(twin.var, torch.full((D,), 4.0, dtype=torch.float64))  # loading is in place: still shared


def test_config_keys():
    with pytest.raises(ConfigError, match=r"env\.running_obs_norm=True: expected false when env\.normalize_obs"):
        load_config(CONFIGS / "ppo_pendulum.yaml", ["env.normalize_obs=true", "env.running_obs_norm=true"])
    saved = load_config(CONFIGS / "ppo_pendulum.yaml", ["env.normalize_obs=false", "env.running_obs_norm=true"])
    new = load_config(CONFIGS / "ppo_pendulum.yaml", ["env.normalize_obs=false"])
    with pytest.raises(ConfigError, match=r"resume cannot change env\.running_obs_norm \(True in the checkpoint"):
        check_resume(saved, new, 0)
    with pytest.raises(ConfigError, match=r"env\.obs_norm_counts='policy': expected 'step' unless env\.running_obs"):
        load_config(CONFIGS / "ppo_pendulum.yaml", ["env.normalize_obs=false", "env.obs_norm_counts=policy"])
    with pytest.raises(ConfigError, match=r"env\.obs_norm_counts='reset': expected one of \('step', 'policy', 'all'\)"):
        load_config(CONFIGS / "ppo_pendulum.yaml", ["env.normalize_obs=false", "env.running_obs_norm=true",
                                                   "env.obs_norm_counts=reset"])
    policy = load_config(CONFIGS / "ppo_pendulum.yaml", ["env.normalize_obs=false", "env.running_obs_norm=true",
                                                         "env.obs_norm_counts=policy"])
    with pytest.raises(ConfigError, match=r"resume cannot change env\.obs_norm_counts \('step' in the checkpoint"):
        check_resume(saved, policy, 0)


def test_training_env_updates_evaluation_reads_them_frozen(tmp_path):
    cfg = run_config("ppo_pendulum.yaml", tmp_path, "env.normalize_obs=false", "env.running_obs_norm=true",
                     "collector.frames_per_batch=512", "collector.total_frames=1024", "optim.num_minibatches=4",
                     "optim.epochs=1", *RESUMABLE, "logger.name=a")
    trainer = Trainer(cfg)
    assert isinstance(trainer.parts.obs_norm, RunningObsNorm) and trainer.parts.eval_obs_norm.mean is trainer.parts.obs_norm.mean
    trainer.train()  # evaluations ran (eval.interval=2 and at the end) without counting
    assert float(trainer.parts.obs_norm.count) == pytest.approx(1024 + 1e-4)  # the training steps only
    state = trainer.state_dict()
    torch.testing.assert_close(state["obs_norm"]["var"], trainer.parts.obs_norm.var, rtol=0, atol=0)
    again, _ = trainer_from_checkpoint(tmp_path / "a" / "checkpoint.pt")  # evaluate: the statistics come back
    torch.testing.assert_close(again.parts.eval_obs_norm.mean, trainer.parts.obs_norm.mean, rtol=0, atol=0)


def _own_pendulum(num_envs, seed):
    return VectorGymEnv(make_vector_env("Pendulum-v1", num_envs))  # the trainer wraps it with the transforms


@pytest.mark.parametrize("counts,own", [("step", False), ("policy", False), ("all", False), ("policy", True)],
                         ids=["step", "policy", "all", "policy-transform"])
def test_resume_is_exact_with_running_observation_normalization(tmp_path, counts, own):
    """Also with the normalization as a TorchRL transform over an own VectorGymEnv (``own``): the restored
    env's first reset is not counted there either (the checkpoint's ``skip_next_reset_count``)."""
    common = ["env.normalize_obs=false", "env.running_obs_norm=true", "env.normalize_reward=true",
              f"env.obs_norm_counts={counts}", *(["env.id=null"] if own else []),
              "collector.frames_per_batch=1024", "collector.total_frames=4096", "optim.num_minibatches=8",
              "optim.epochs=2", *RESUMABLE]
    whole, resumed = whole_and_resumed(CONFIGS / "ppo_pendulum.yaml", common, tmp_path,
                                       env=_own_pendulum if own else None)
    assert (resumed.parts.obs_norm in resumed.vector_env.transforms) is not own  # fused, or a TorchRL transform
    assert 0 < float(resumed.parts.obs_norm.count) < 4096
    resumed.train()
    same_run(whole.state_dict(), resumed.state_dict())
    same_logs(tmp_path / "whole", tmp_path / "cut")
    torch.testing.assert_close(resumed.parts.obs_norm.var, whole.parts.obs_norm.var, rtol=0, atol=0)
