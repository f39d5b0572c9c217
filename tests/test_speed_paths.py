"""The fast paths: the run's transforms fused into VectorGymEnv's numpy step (the same numbers as the TorchRL
transforms, on the same statistics, with the fast step_and_maybe_reset kept), the finite check on the env's
data (NonFiniteEnvData naming key, env index, step and env id; off with check_finite=False / env.check_finite),
and the PPO minibatch path."""
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import EnvBase

from pg_torchrl.app.config import load_config
from pg_torchrl.app.trainer import Trainer
from pg_torchrl.envs import (
    NonFiniteEnvData,
    PotentialShaping,
    RewardNormalization,
    RunningObsNorm,
    VectorGymEnv,
    add_run_transforms,
    fit_obs_norm,
    make_env,
    make_potential,
    make_vector_env,
)

CONFIGS = Path(__file__).parent.parent / "configs"


class NaNAtStep(gym.Env):
    """Observations of ones, reward 1; the ``bad``-th instance seeded (0-based, counted in ``seeded``) returns
    a NaN (or ``value``) ``key`` at its ``at``-th step (1-based) of each episode."""

    seeded = 0

    def __init__(self, at: int = 3, bad: int = 1, key: str = "observation", value: float = float("nan")):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.at, self.bad, self.key, self.value, self.t, self.index = at, bad, key, value, 0, None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:  # the vector env and SerialEnv seed their sub-envs in order
            self.index, NaNAtStep.seeded = NaNAtStep.seeded, NaNAtStep.seeded + 1
        self.t = 0
        return np.ones(3, np.float32), {}

    def step(self, action):
        self.t += 1
        hit = self.index == self.bad and self.t == self.at
        obs = np.ones(3, np.float32)
        if hit and self.key == "observation":
            obs[1] = self.value
        return obs, self.value if hit and self.key == "reward" else 1.0, False, False, {}


gym.register("NaNAtStep-v0", entry_point=NaNAtStep, max_episode_steps=20)


def _rollout(env, steps, seed=0):
    torch.manual_seed(seed)
    return env.rollout(steps, break_when_any_done=False)


def _same(a, b):
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in b.keys(True, True):
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0, msg=str(key))


@pytest.mark.parametrize("n", [4, 1])  # one env: the statistics' one-row update (running_stats.py)
def test_fused_normalizations_equal_the_torchrl_transforms_bit_for_bit(n):
    """Pendulum (truncations every 200 steps: resets inside): running observation and reward normalization
    fused into VectorGymEnv give the TransformedEnv's observations, rewards and statistics exactly."""
    def build(fused):
        obs_norm, reward_norm = RunningObsNorm((3,)), RewardNormalization(gamma=0.99, num_envs=n)
        if fused:
            env = make_env("Pendulum-v1", n, seed=0, obs_norm=obs_norm, reward_norm=reward_norm)
        else:
            env = add_run_transforms(VectorGymEnv(make_vector_env("Pendulum-v1", n), check_finite=False),
                                     reward_norm=reward_norm, obs_norm=obs_norm, check_finite=False)
            env.set_seed(0)
        return env, obs_norm, reward_norm

    (fused, on1, rn1), (stock, on2, rn2) = build(True), build(False)
    assert isinstance(fused, VectorGymEnv) and fused.transforms == [rn1, on1]
    _same(_rollout(fused, 450), _rollout(stock, 450))
    for a, b in ((on1, on2), (rn1, rn2)):
        for name, value in b.state_dict().items():
            torch.testing.assert_close(a.state_dict()[name], value, rtol=0, atol=0, msg=name)
    assert float(on1.count) == pytest.approx(450 * n + 1e-4)


def test_fused_frozen_twin_normalizes_with_the_training_statistics_and_never_counts():
    train = RunningObsNorm((3,))
    env = make_env("Pendulum-v1", 2, seed=0, obs_norm=train)
    _rollout(env, 50)
    mean, count = train.mean.clone(), float(train.count)
    eval_env = make_env("Pendulum-v1", 2, seed=1, obs_norm=train.frozen())
    raw_env = make_env("Pendulum-v1", 2, seed=1)
    ours, raw = _rollout(eval_env, 30), _rollout(raw_env, 30)
    assert float(train.count) == count and torch.equal(train.mean, mean)
    torch.testing.assert_close(ours["next", "observation"], train.normalize(raw["next", "observation"]))
    train.load_state_dict({"mean": mean + 1.0, "var": train.var.clone(), "count": train.count.clone()})
    again = eval_env.reset()  # loading copies in place: the fused twin reads the new statistics
    torch.testing.assert_close(again["observation"], train.normalize(raw_env.reset()["observation"]))


def test_fused_normalizations_read_a_replaced_statistics_buffer():
    """The numpy twins keep views of the transforms' buffers: a buffer replaced by assignment (not copied in
    place) is read from then on, for the observations and the reward scale."""
    obs_norm, reward_norm = RunningObsNorm((3,)), RewardNormalization(gamma=0.99, num_envs=1)
    env, raw_env = make_env("Pendulum-v1", 1, seed=0, obs_norm=obs_norm, reward_norm=reward_norm), \
        make_env("Pendulum-v1", 1, seed=0)
    _rollout(env, 5)
    _rollout(raw_env, 5)
    obs_norm.mean = torch.full((3,), 2.0, dtype=torch.float64)
    obs_norm.var, obs_norm.count = torch.full((3,), 4.0, dtype=torch.float64), torch.tensor(1e9, dtype=torch.float64)
    reward_norm.var, reward_norm.count = torch.tensor(1e6, dtype=torch.float64), torch.tensor(1e12, dtype=torch.float64)
    ours, raw = _rollout(env, 3, seed=1), _rollout(raw_env, 3, seed=1)
    torch.testing.assert_close(ours["next", "observation"], (raw["next", "observation"] - 2.0) / 2.0, atol=1e-5, rtol=0)
    torch.testing.assert_close(ours["next", "reward"], raw["next", "reward"] / 1000.0, atol=1e-5, rtol=1e-4)


def test_fused_shaping_uses_raw_observations_under_observation_normalization():
    """Φ(s) and Φ(s') both of the raw observations, also with a (fitted) ObservationNorm after the shaping;
    the fused path and the TorchRL transforms agree; "episode_reward" is the true return."""
    torch.manual_seed(0)
    phi = make_potential("height", 30.0)
    norm = fit_obs_norm("MountainCar-v0", steps=50)

    def build(fused):
        shaping = PotentialShaping(phi, gamma=0.99)
        if fused:
            return make_env("MountainCar-v0", 3, seed=0, reward_shaping=shaping, obs_norm=norm.clone())
        env = add_run_transforms(VectorGymEnv(make_vector_env("MountainCar-v0", 3)), reward_shaping=shaping,
                                 obs_norm=norm.clone())
        env.set_seed(0)
        return env

    fused, stock, raw_env = build(True), build(False), make_env("MountainCar-v0", 3, seed=0)
    assert isinstance(fused, VectorGymEnv)
    ours, theirs, raw = _rollout(fused, 60), _rollout(stock, 60), _rollout(raw_env, 60)
    _same(ours, theirs)
    s, s_next = raw["observation"], raw["next", "observation"]
    want = raw["next", "reward"] + 0.99 * phi(s_next).masked_fill(raw["next", "terminated"], 0.0) - phi(s)
    torch.testing.assert_close(ours["next", "reward"], want)
    torch.testing.assert_close(ours["next", "episode_reward"], raw["next", "episode_reward"], rtol=0, atol=0)
    torch.testing.assert_close(ours["next", "observation"], norm(raw.get("next").clone())["observation"])


def test_fused_env_keeps_the_fast_step_and_maybe_reset(monkeypatch):
    """A collector over the fused env never takes EnvBase's generic step_and_maybe_reset."""
    env = make_env("Pendulum-v1", 2, seed=0, obs_norm=RunningObsNorm((3,)),
                   reward_norm=RewardNormalization(gamma=0.99, num_envs=2))

    def refuse(*args, **kwargs):
        raise AssertionError("the generic EnvBase.step_and_maybe_reset ran")

    monkeypatch.setattr(EnvBase, "step_and_maybe_reset", refuse)
    collector = Collector(env, None, frames_per_batch=420, total_frames=420, auto_register_policy_transforms=False)
    (batch,) = list(collector)
    collector.shutdown()
    assert batch["next", "done"].any()  # resets inside the batch


@pytest.mark.parametrize("key", ["observation", "reward"])
@pytest.mark.parametrize("backend", ["vector", "serial"])
def test_non_finite_env_data_names_key_env_index_step_and_env_id(key, backend):
    NaNAtStep.seeded = 0
    env = make_env("NaNAtStep-v0", 3, seed=0, backend=backend, gym_kwargs={"at": 4, "bad": 1, "key": key})
    env.reset()
    with pytest.raises(NonFiniteEnvData) as err:
        env.rollout(10, auto_reset=False, tensordict=env.reset())
    message = str(err.value)
    assert "\n" not in message
    for part in (f"non-finite {key} (nan)", "env index 1, step 4, episode step 4", "'NaNAtStep-v0'"):
        assert part in message, (part, message)


def test_non_finite_infinity_and_the_check_off():
    NaNAtStep.seeded = 0
    env = make_env("NaNAtStep-v0", 2, seed=0, gym_kwargs={"at": 2, "bad": 0, "value": float("inf")})
    with pytest.raises(NonFiniteEnvData, match=r"non-finite observation \(inf\) at env index 0, step 2"):
        env.rollout(5, break_when_any_done=False)
    huge = np.full((2, 3), np.finfo(np.float64).max)  # finite values whose sum overflows: not an error
    from pg_torchrl.envs.vector import _check

    _check(make_env("NaNAtStep-v0", 2), huge, np.ones(2))
    NaNAtStep.seeded = 0
    env = make_env("NaNAtStep-v0", 2, seed=0, gym_kwargs={"at": 2, "bad": 0}, check_finite=False)
    obs = env.rollout(5, break_when_any_done=False)["next", "observation"]
    assert torch.isnan(obs[0, 1]).any() and isinstance(NonFiniteEnvData("x"), ValueError)


def test_trainer_stops_on_non_finite_env_data_and_the_config_turns_it_off(tmp_path):
    common = ["env.id=NaNAtStep-v0", "env.num_envs=2", "env.kwargs={at: 5, bad: 1}", "collector.frames_per_batch=16",
              "collector.total_frames=32", "logger.backend=none", "logger.progress=false",
              "logger.checkpoint_interval=0", "eval.interval=0", f"logger.run_dir={tmp_path}"]
    NaNAtStep.seeded = 0
    trainer = Trainer(load_config(CONFIGS / "a2c_cartpole.yaml", [*common, "logger.name=on"]))
    from pg_torchrl.app.faults import NonFiniteData

    with pytest.raises(NonFiniteData, match="non-finite observation .* env index 1, step 5") as err:
        trainer.train()  # a run fault: one line, exit code 3 from the CLI, no traceback of ours
    assert isinstance(err.value.__context__, NonFiniteEnvData) and err.value.exit_code == 3
    trainer.close()
    NaNAtStep.seeded = 0
    off = Trainer(load_config(CONFIGS / "a2c_cartpole.yaml", [*common, "logger.name=off", "env.check_finite=false"]))
    assert off.env.check_finite is False and off.eval_env.check_finite is False
    off.close()


def test_the_runs_collector_steps_the_policys_tensordict_without_a_copy(monkeypatch):
    """local_collector (the trainer's) names its devices, so the env steps the very tensordict the policy wrote;
    TorchRL's Collector given no devices copies it to the env's device at every step."""
    from pg_torchrl.app.collectors import local_collector
    from pg_torchrl.models import make_actor

    env = make_env("CartPole-v1", 2, seed=0)
    actor = make_actor(env)
    seen = {"policy": [], "env": []}
    step, forward = type(env).step_and_maybe_reset, type(actor).forward

    def stepped(self, td):
        seen["env"].append(td)
        return step(self, td)

    def written(self, td):
        seen["policy"].append(forward(self, td))
        return seen["policy"][-1]

    monkeypatch.setattr(type(env), "step_and_maybe_reset", stepped)
    monkeypatch.setattr(type(actor), "forward", written)
    same = {}
    for name, collector in (
            ("ours", local_collector(env, actor, frames_per_batch=16, total_frames=16)),
            ("stock", Collector(env, actor, frames_per_batch=16, total_frames=16, auto_register_policy_transforms=False))):
        seen["policy"].clear(), seen["env"].clear()
        list(collector)
        collector.shutdown(close_env=False)
        assert len(seen["policy"]) == len(seen["env"]) == 8
        same[name] = [a is b for a, b in zip(seen["policy"], seen["env"])]
    assert all(same["ours"]) and not any(same["stock"])
