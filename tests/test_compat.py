"""Pins every private TorchRL / gymnasium attribute that ``pg_torchrl.envs.compat`` reaches for: when a
release renames one, the test that names it fails here rather than a run failing somewhere else."""
from __future__ import annotations

import inspect

import gymnasium as gym
import numpy as np
import pytest
from torchrl.envs import EnvBase, MultiThreadedEnv

from conftest import install_hint
from pg_torchrl.envs import VectorGymEnv, make_vector_env
from pg_torchrl.envs.compat import MaskedResetCartPoleVectorEnv, flush_logger, generic_step_needed, set_np_random


def test_env_base_step_and_maybe_reset_reads_the_attributes_our_fast_path_checks():
    source = inspect.getsource(EnvBase.step_and_maybe_reset) + inspect.getsource(EnvBase)
    for name in ("_compiled_step_and_maybe_reset", "_torchrl_native_autoreset", "_post_step_mdp_hooks"):
        assert name in source, name
    env = VectorGymEnv(make_vector_env("CartPole-v1", 2))
    assert not generic_step_needed(env)
    env.__dict__["_torchrl_native_autoreset"] = True
    assert generic_step_needed(env)


def test_multithreaded_env_has_the_hooks_envpool_env_overrides():
    for name in ("_make_specs", "_get_action_spec", "_get_output_spec", "_get_reward_spec", "_get_done_spec"):
        assert callable(getattr(MultiThreadedEnv, name, None)), name
    assert "self._env = " in inspect.getsource(MultiThreadedEnv)  # envpool_pool(env) reads env._env


def test_cartpole_vector_env_state_arrays():
    env = MaskedResetCartPoleVectorEnv(num_envs=3)
    env.reset(seed=0)
    assert env.state.shape == (4, 3) and env.steps.shape == (3,) and env.prev_done.shape == (3,)
    assert hasattr(env, "steps_beyond_terminated") and np.shape(env.low) == np.shape(env.high)
    obs, _ = env.reset(options={"reset_mask": np.array([True, False, False])})
    assert env.steps[0] == 0 and obs.shape == (3, 4)


def test_a_gymnasium_envs_generator_is_its_np_random():
    env = gym.make("Pendulum-v1")
    env.reset(seed=0)
    rng = np.random.default_rng(5)
    set_np_random(env, rng)
    assert env.unwrapped.np_random is rng


def test_csv_logger_keeps_its_open_files(tmp_path):
    from torchrl.record.loggers import CSVLogger

    logger = CSVLogger(exp_name="logs", log_dir=str(tmp_path))
    logger.log_scalar("x", 1.0, step=0)
    assert isinstance(logger.experiment.files, dict) and logger.experiment.files
    flush_logger(logger)
    assert next((tmp_path / "logs" / "scalars").glob("x.csv")).read_text().strip()


def test_envpool_pool_is_the_multithreaded_envs_env():
    pytest.importorskip("envpool", reason=install_hint("envpool", "envpool"))
    from pg_torchrl.envs import EnvpoolEnv
    from pg_torchrl.envs.compat import envpool_pool

    env = EnvpoolEnv(2, "CartPole-v1")
    assert envpool_pool(env) is env._env and hasattr(envpool_pool(env), "step")
    env.close()


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1", "Hopper-v5"])
def test_sync_vector_step_is_sync_vector_envs_own_step(env_id):
    """The same observations, rewards and flags, and the same buffers and pending-reset flags inside the vector
    env, as ``SyncVectorEnv.step`` (CartPole's sub-envs end at different steps: partial resets between steps;
    Pendulum's all truncate together)."""
    from pg_torchrl.envs.compat import lean_steppable, sync_vector_step

    if env_id == "Hopper-v5":
        pytest.importorskip("mujoco", reason=install_hint("mujoco", "mujoco"))
    own, lean = (make_vector_env(env_id, 3, max_episode_steps=60) for _ in range(2))  # kwargs: a SyncVectorEnv
    assert lean_steppable(lean)
    for env in (own, lean):
        env.reset(seed=4)
        env.action_space.seed(4)
    resets = 0
    for _ in range(150):
        action = own.action_space.sample()
        assert np.array_equal(action, lean.action_space.sample())
        ours, theirs = sync_vector_step(lean, action), own.step(action)[:4]
        for a, b, name in zip(ours, theirs, ("observation", "reward", "terminated", "truncated")):
            assert a.dtype == b.dtype and np.array_equal(a, b), name
        assert np.array_equal(lean._observations, own._observations)
        assert np.array_equal(lean._autoreset_envs, own._autoreset_envs)
        done = ours[2] | ours[3]
        if done.any():
            resets += 1
            for env in (own, lean):
                env.reset(options={"reset_mask": done.copy()})
            assert np.array_equal(lean._observations, own._observations)
    assert resets > 1
    done_now = sync_vector_step(lean, lean.action_space.sample())
    while not (done_now[2] | done_now[3]).any():
        done_now = sync_vector_step(lean, lean.action_space.sample())
    with pytest.raises(RuntimeError, match="done and were not reset"):  # as SyncVectorEnv's own assertion
        sync_vector_step(lean, lean.action_space.sample())


def test_lean_step_only_for_a_plain_sync_vector_env_with_autoreset_disabled():
    from gymnasium.vector import AutoresetMode, SyncVectorEnv

    from pg_torchrl.envs.compat import lean_steppable

    class Custom(SyncVectorEnv):  # may override step: its own step runs
        pass

    make = [lambda: gym.make("Pendulum-v1")] * 2
    assert lean_steppable(SyncVectorEnv(make, autoreset_mode=AutoresetMode.DISABLED))
    assert not lean_steppable(SyncVectorEnv(make, autoreset_mode=AutoresetMode.NEXT_STEP))
    assert not lean_steppable(Custom(make, autoreset_mode=AutoresetMode.DISABLED))
    assert not lean_steppable(make_vector_env("CartPole-v1", 2))  # the numpy-vectorized CartPole


def test_new_tensordict_is_the_checked_constructors_tensordict():
    import torch
    from tensordict import TensorDict

    from pg_torchrl.envs.compat import new_tensordict

    entries = {"observation": torch.randn(3, 4), "done": torch.zeros(3, 1, dtype=torch.bool)}
    ours = new_tensordict(dict(entries), torch.Size([3]), torch.device("cpu"))
    theirs = TensorDict(entries, batch_size=[3], device="cpu")
    assert type(ours) is TensorDict and ours.batch_size == theirs.batch_size and ours.device == theirs.device
    assert set(ours.keys()) == set(theirs.keys()) and all(ours[k] is entries[k] for k in entries)
    ours.set("x", torch.ones(3))  # an ordinary, unlocked TensorDict
    assert (ours["x"] == 1).all()


def test_module_buffers_is_the_dict_a_modules_buffers_live_in():
    import torch

    from pg_torchrl.envs import RunningObsNorm
    from pg_torchrl.envs.compat import module_buffers

    t = RunningObsNorm((3,))
    assert set(module_buffers(t)) == {"mean", "var", "count"} and module_buffers(t)["mean"] is t.mean
    t.mean = torch.ones(3, dtype=torch.float64)  # assigning a registered buffer replaces it there
    t.to(torch.float32)  # so does Module.to
    assert module_buffers(t)["mean"] is t.mean and module_buffers(t)["var"] is t.var
    assert t.mean.dtype == torch.float32
