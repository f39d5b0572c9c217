"""A thin TorchRL ``EnvBase`` over gymnasium's vector envs.

Why not ``GymEnv(num_envs=...)``: on a 2-core machine its subprocesses are the slowest way to batch envs
(docs/benchmarks.md); the collector costs a roughly fixed time per step, so throughput comes from stepping
many envs per call in one process. :class:`VectorGymEnv` steps a gymnasium ``VectorEnv`` — CartPole's
numpy-vectorized ``CartPoleVectorEnv``, or a ``SyncVectorEnv`` for any other id (stepped by its own step
without merging the sub-envs' infos, which are not used: :func:`~pg_torchrl.envs.compat.sync_vector_step`) —
with autoreset disabled, so TorchRL's collector drives the (partial) resets as it does for any batched env,
and ``terminated`` / ``truncated`` are kept apart. It also keeps each episode's running true return and length
(``"episode_reward"``, ``"step_count"``, what TorchRL's ``RewardSum`` and ``StepCounter`` transforms write)
in numpy, which is cheaper than the two transforms (docs/benchmarks.md, "The fast paths and what they were
measured to save"). The run's per-step transforms (shaping, reward and observation normalization) run
inside its step on the same numpy arrays (:mod:`~pg_torchrl.envs.fused`), so its fast
``step_and_maybe_reset`` stays, and a NaN or infinite observation or reward stops it there
(:class:`~pg_torchrl.envs.fused.NonFiniteEnvData`).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase, Transform

from pg_torchrl._checks import check_bool, check_int
from pg_torchrl._env_ids import check_env_id
from pg_torchrl.envs.compat import (MaskedResetCartPoleVectorEnv, generic_step_needed, lean_steppable, new_tensordict,
                                    sync_vector_step)
from pg_torchrl.envs.fused import StepArrays, changes_observation, check_finite, numpy_step
from pg_torchrl.envs.state import load_envs, save_envs

__all__ = ["VectorGymEnv", "make_vector_env", "check_env_id", "CLIP_ACTIONS"]

# The one default of ``clip_actions`` (VectorGymEnv, EnvpoolEnv, make_env, add_run_transforms): continuous
# actions reach the env clipped to its box. A sample outside the box (an unsquashed Normal's) is then never
# charged an action cost the env could not apply; a TanhNormal's samples are inside it anyway.
CLIP_ACTIONS = True


def make_vector_env(env_id: str, num_envs: int, **kwargs) -> gym.vector.VectorEnv:
    """A gymnasium vector env of ``num_envs`` copies with autoreset disabled (resets by ``reset_mask``)."""
    check_env_id(env_id)
    check_int("num_envs", num_envs, low=1)
    if env_id == "CartPole-v1" and not kwargs:
        return MaskedResetCartPoleVectorEnv(num_envs=num_envs)
    return gym.make_vec(
        env_id,
        num_envs=num_envs,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": AutoresetMode.DISABLED},
        **kwargs,
    )


def _space_to_spec(space: gym.Space, batch: tuple[int, ...], *, name: str):
    if isinstance(space, gym.spaces.Discrete):
        if space.start != 0:
            raise ValueError(f"{name} space {space} starts at {space.start}; only Discrete(n) from 0 is supported")
        return Categorical(int(space.n), shape=batch, dtype=torch.int64)
    if isinstance(space, gym.spaces.Box):
        shape = batch + tuple(space.shape)
        dtype = torch.float32
        if np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high)):
            low = torch.as_tensor(space.low, dtype=dtype).expand(shape)
            high = torch.as_tensor(space.high, dtype=dtype).expand(shape)
            return Bounded(low, high, shape=shape, dtype=dtype)
        return Unbounded(shape=shape, dtype=dtype)
    raise ValueError(
        f"{name} space {space} is not supported: the policies serve Discrete and Box spaces only"
    )


class VectorGymEnv(EnvBase):
    """A batched TorchRL env over a gymnasium ``VectorEnv`` whose autoreset is disabled.

    Batch size ``[num_envs]``; keys ``"observation"``, ``"action"``, ``("next", "reward")`` ``[N, 1]``,
    ``done`` = ``terminated | truncated``, ``terminated``, ``truncated`` ``[N, 1]``, and the episode's
    running true return ``"episode_reward"`` (float ``[N, 1]``, including the step's reward) and length
    ``"step_count"`` (int64 ``[N, 1]``), both 0 after a reset. Partial resets (the ``"_reset"`` mask the
    collector passes) map onto ``reset(options={"reset_mask": mask})``.

    Args:
        vec_env: e.g. from :func:`make_vector_env`.
        clip_actions: continuous actions reach the env clipped to its box (the batch keeps the sampled
            action, whose log-probability the losses use); ``False``: as they are. Default
            :data:`CLIP_ACTIONS` (True).
        transforms: the run's per-step transforms, applied in this order on the whole numpy batch inside
            the step (:mod:`~pg_torchrl.envs.fused`; the fast ``step_and_maybe_reset`` stays): any of
            ``PotentialShaping``, ``RewardNormalization``, ``RunningObsNorm`` and TorchRL's
            ``ObservationNorm``. Their statistics stay in the transform objects.
        check_finite: a NaN or infinite observation or reward raises
            :class:`~pg_torchrl.envs.fused.NonFiniteEnvData` (naming the key, env index, step and
            ``env_id``) before any transform or the policy sees it.
        env_id: named in that error (default: the vector env's spec id, if any).
    """

    def __init__(self, vec_env: gym.vector.VectorEnv, *, device: str | torch.device = "cpu",
                 clip_actions: bool = CLIP_ACTIONS, transforms: Sequence[Transform] = (), check_finite: bool = True,
                 env_id: str | None = None):
        check_bool("clip_actions", clip_actions)
        check_bool("check_finite", check_finite)
        mode = vec_env.metadata.get("autoreset_mode")
        if mode != AutoresetMode.DISABLED:
            raise ValueError(f"VectorGymEnv needs a vector env with autoreset_mode=DISABLED, got {mode}; "
                             "build it with make_vector_env()")
        n = vec_env.num_envs
        super().__init__(device=device, batch_size=torch.Size([n]))
        self.vec_env = vec_env
        self.transforms = list(transforms)
        self._pipeline = [numpy_step(t) for t in self.transforms]  # raises naming one without a numpy twin
        self.observation_spec, self.action_spec, self.reward_spec, self.done_spec = _specs(
            vec_env, normalized=any(changes_observation(t) for t in self.transforms))
        self.check_finite = bool(check_finite)
        self.env_id = env_id if env_id is not None else getattr(getattr(vec_env, "spec", None), "id", None)
        self._steps = 0  # steps taken since construction (what a non-finite error names)
        self._seed: int | None = None
        self._return = np.zeros(n, dtype=np.float64)
        self._length = np.zeros(n, dtype=np.int64)
        self._last_obs: np.ndarray | None = None  # what the envs show now (after any reset): resume needs it
        self._restore: dict | None = None  # a saved run state the next full reset returns (see set_run_state)
        space, self._discrete = vec_env.single_action_space, isinstance(vec_env.single_action_space, gym.spaces.Discrete)
        self._bounds = None if self._discrete or not clip_actions else (space.low, space.high)  # see _env_action

    def _obs(self, obs: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(obs, dtype=torch.float32, device=self.device)

    def _episode_stats(self) -> dict[str, torch.Tensor]:
        return {"episode_reward": torch.from_numpy(self._return.astype(np.float32).reshape(-1, 1)),
                "step_count": torch.from_numpy(self._length.reshape(-1, 1).copy())}

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        zeros = np.zeros(self.batch_size[0], dtype=bool)
        if mask is None and self._restore is not None:  # no row starts an episode: they go on
            obs, fresh = self._load_run_state(self._restore), zeros
        elif mask is None or self._seed is not None:
            obs, _ = self.vec_env.reset(seed=self._seed)
            fresh = ~zeros
            self._seed = None
            self._return[:] = 0.0
            self._length[:] = 0
        else:
            fresh = mask = mask.reshape(-1).cpu().numpy()
            obs, _ = self.vec_env.reset(options={"reset_mask": mask})
            self._return[mask] = 0.0
            self._length[mask] = 0
        _check(self, obs, None)
        self._last_obs = obs
        out = np.asarray(obs, dtype=np.float32)
        for twin in self._pipeline:  # the transforms' reset (observation statistics: the fresh rows, if any)
            out = twin.reset(out, fresh)
        return TensorDict({"observation": self._obs(out), **_flags(zeros, zeros), **self._episode_stats()},
                          batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, reward, terminated, truncated = _vector_step(self.vec_env, _env_action(self, tensordict.get("action")))
        attrs = self.__dict__  # plain attributes, written past EnvBase's and nn.Module's __setattr__ (~4 µs each)
        attrs["_steps"] = self._steps + 1
        _check(self, obs, reward)  # before anything (statistics, policy) sees them
        prev = attrs["_last_obs"]
        attrs["_last_obs"] = obs
        np.add(self._return, reward, out=self._return)
        np.add(self._length, 1, out=self._length)
        out, r = np.array(obs, dtype=np.float32), np.array(reward, dtype=np.float32)  # copies, as above
        if self._pipeline:  # shaping, reward and observation normalization on the whole batch, in order
            s = StepArrays(prev, out, r, np.asarray(terminated, dtype=bool),
                           np.logical_or(terminated, truncated))
            for twin in self._pipeline:
                twin.step(s)
            out, r = s.obs, s.reward
        return _tensordict(self, {"observation": torch.from_numpy(out), "reward": torch.from_numpy(r.reshape(-1, 1)),
                                  **_flags(terminated, truncated), **self._episode_stats()})  # fresh arrays

    def step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """``EnvBase.step_and_maybe_reset`` without its generic machinery: step, write ``"next"``, build the
        next root (the input's root entries updated with the next observation, flags and episode
        statistics) and reset the done sub-envs in place. The same outputs as the stock method (tested
        against it: tests/test_envs.py); faster (docs/benchmarks.md, "The fast paths"). Falls back to the
        stock method when hooks, compilation or native autoreset are in play."""
        if generic_step_needed(self) or self.run_type_checks or \
                tensordict.device != self.device or "next" in tensordict.keys() or "_step" in tensordict.keys():
            return super().step_and_maybe_reset(tensordict)
        return _fast_step_and_maybe_reset(self, tensordict)

    def run_state(self) -> dict:
        """What the envs' future depends on, between two steps: the gymnasium envs pickled (their physical
        state, step counters and generators: gymnasium's classic-control envs pickle; MuJoCo envs do not, so their
        simulations and generators are saved beside them: :func:`~pg_torchrl.envs.state.save_envs`), the running episode
        returns and lengths, and the current observation. Tensors, ints and ``bytes`` only (a
        ``torch.load(weights_only=True)`` checkpoint can hold it)."""
        if self._last_obs is None:
            raise RuntimeError("run_state() before the first reset: there is no state to save yet")
        return {
            **save_envs(self.vec_env),  # the gymnasium envs pickled, MuJoCo's simulations beside them
            "return": torch.from_numpy(self._return.copy()),
            "length": torch.from_numpy(self._length.copy()),
            "observation": torch.from_numpy(np.array(self._last_obs, copy=True)),
            "seed": self._seed,
        }

    def set_run_state(self, state: dict) -> None:
        """Arm a :meth:`run_state` for the next full reset, which then returns the saved observation instead
        of resetting: a collector built afterwards continues the envs exactly where they were. The gymnasium
        envs are unpickled with an allow-list: gymnasium and numpy classes, and those of the modules this
        env's own classes come from (a user's env module, which building the env already imported)."""
        self._restore = state

    def _load_run_state(self, state: dict) -> np.ndarray:
        self.vec_env = load_envs(self.vec_env, state)
        self._return[:] = state["return"].numpy()
        self._length[:] = state["length"].numpy()
        self._seed, self._restore = state["seed"], None
        return state["observation"].numpy()

    def _set_seed(self, seed: int | None) -> None:
        # seeds the next full reset; gymnasium derives one seed per sub-env from it
        self._seed = seed
        if seed is not None:
            self.vec_env.action_space.seed(seed)


def _specs(vec_env: gym.vector.VectorEnv, *, normalized: bool):
    """The observation, action, reward and done specs of a :class:`VectorGymEnv` over ``vec_env`` (normalized
    observations leave the box: unbounded)."""
    n = vec_env.num_envs
    obs = _space_to_spec(vec_env.single_observation_space, (n,), name="observation")
    if normalized:
        obs = Unbounded(shape=obs.shape, dtype=obs.dtype)
    observation = Composite(observation=obs, episode_reward=Unbounded(shape=(n, 1), dtype=torch.float32),
                            step_count=Unbounded(shape=(n, 1), dtype=torch.int64), shape=(n,))
    flag = Categorical(2, shape=(n, 1), dtype=torch.bool)
    done = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=(n,))
    return (observation, _space_to_spec(vec_env.single_action_space, (n,), name="action"),
            Unbounded(shape=(n, 1), dtype=torch.float32), done)


def _fast_step_and_maybe_reset(env: VectorGymEnv, tensordict: TensorDictBase):
    """:meth:`VectorGymEnv.step_and_maybe_reset`'s fast path: step, write ``"next"``, build the next root and
    reset the done sub-envs in place, with the outputs of ``EnvBase.step_and_maybe_reset``."""
    next_td = env._step(tensordict)
    tensordict.set("next", next_td)
    # tensordict.exclude("next") updated with next_td.exclude("reward"), as one dict (next_td is flat: _step)
    entries = {key: value for key, value in tensordict.items() if key != "next"}
    entries.update((key, value) for key, value in next_td.items() if key != "reward")
    root = new_tensordict(entries, tensordict.batch_size, tensordict.device)
    done = next_td.get("done")
    if done.any():
        fresh = env._reset(TensorDict({"_reset": done}, batch_size=env.batch_size, device=env.device))
        if done.all():  # as EnvBase: a full reset updates the root, other keys kept
            root.update(fresh)
        else:  # as EnvBase's partial reset: reset rows take the reset values, other root keys 0 there
            rows = done.reshape(-1)  # (every key of `fresh` is in `root`: both hold the next step's keys)
            for key in root.keys(True, True):
                old, new = root.get(key), fresh.get(key, None)
                new = torch.zeros((), dtype=old.dtype) if new is None else new
                root.set(key, torch.where(rows.reshape(-1, *[1] * (old.ndim - 1)), new, old))
    return tensordict, root


def _vector_step(vec: gym.vector.VectorEnv, action: np.ndarray):
    """``vec.step(action)``'s observations, rewards, ``terminated`` and ``truncated``; a plain ``SyncVectorEnv``
    takes its own step without merging the sub-envs' infos, which are dropped here (compat.py)."""
    return sync_vector_step(vec, action) if lean_steppable(vec) else vec.step(action)[:4]


def _tensordict(env: VectorGymEnv, entries: dict[str, torch.Tensor]) -> TensorDict:
    """The step's TensorDict from fresh ``[N, ...]`` CPU tensors: without per-entry checks on a CPU env."""
    if env.device.type == "cpu":
        return new_tensordict(entries, env.batch_size, env.device)
    return TensorDict(entries, batch_size=env.batch_size, device=env.device)


def _flags(terminated: np.ndarray, truncated: np.ndarray) -> dict[str, torch.Tensor]:
    te = np.array(terminated, dtype=bool).reshape(-1, 1)  # copies: the tensors share their memory
    tr = np.array(truncated, dtype=bool).reshape(-1, 1)
    return {"done": torch.from_numpy(te | tr), "terminated": torch.from_numpy(te), "truncated": torch.from_numpy(tr)}


def _env_action(env: VectorGymEnv, action: torch.Tensor) -> np.ndarray:
    """The action the gymnasium envs get: continuous ones in the env's dtype, clipped to the box when
    ``clip_actions`` (an unsquashed Normal sample may leave it; the batch keeps the sampled action, whose
    log-probability the losses use)."""
    action = action.numpy(force=True)  # detached, on the CPU: one call
    dtype = env.vec_env.single_action_space.dtype
    if env._bounds is not None:  # np.clip's value, without its Python-level dispatch
        return np.minimum(np.maximum(action, env._bounds[0]), env._bounds[1]).astype(dtype, copy=False)
    return action if env._discrete else action.astype(dtype, copy=False)


def _check(env: VectorGymEnv, obs: np.ndarray, reward: np.ndarray | None) -> None:
    """Raise :class:`~pg_torchrl.envs.fused.NonFiniteEnvData` on a NaN or ±inf observation or reward."""
    # one float64 sum over both: NaN or ±inf anywhere makes it non-finite (a finite sum that overflows
    # only costs the exact check, which raises on a non-finite entry alone)
    if not env.check_finite:
        return
    total = np.add.reduce(obs, axis=None, dtype=np.float64) + (0.0 if reward is None else np.add.reduce(reward))
    if not math.isfinite(total):
        # the error: after a step, each env's episode step is one more than its length so far
        check_finite(obs, reward, step=env._steps, env_id=env.env_id,
                     episode_step=env._length + (reward is not None))
