"""Environments: the vector env over gymnasium, envpool, the per-step transforms (observation and reward
normalization, reward shaping, action clipping, fused into the vector env's step), the finite check on the env's data, the envs' run state for exact resume, and ``make_env``.

``compat`` holds every reach into a private TorchRL / gymnasium attribute.
"""
from pg_torchrl.envs.envpool import EnvpoolEnv, check_envpool_id
from pg_torchrl.envs.fused import FiniteCheck, NonFiniteEnvData
from pg_torchrl.envs.factory import BACKENDS, ClipAction, add_run_transforms, fit_obs_norm, make_env
from pg_torchrl.envs.obs_norm import RunningObsNorm
from pg_torchrl.envs.reward_norm import RewardNormalization
from pg_torchrl.envs.shaping import POTENTIALS, PotentialShaping, make_potential
from pg_torchrl.envs.vector import VectorGymEnv, check_env_id, make_vector_env

__all__ = ["VectorGymEnv", "EnvpoolEnv", "ClipAction", "RunningObsNorm", "RewardNormalization", "PotentialShaping",
           "make_potential", "POTENTIALS", "make_vector_env", "make_env", "check_env_id", "check_envpool_id",
           "fit_obs_norm", "add_run_transforms", "BACKENDS", "NonFiniteEnvData", "FiniteCheck"]
