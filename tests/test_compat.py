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
