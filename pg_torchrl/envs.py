"""Environments: a thin TorchRL ``EnvBase`` over gymnasium's vector envs, and ``make_env``.

Why not ``GymEnv(num_envs=...)``: on this 2-core machine its subprocesses are the slowest way to batch
envs (see DESIGN.md's measured facts); the collector costs a roughly fixed time per step, so throughput
comes from stepping many envs per call in one process. :class:`VectorGymEnv` steps a gymnasium
``VectorEnv`` — CartPole's numpy-vectorized ``CartPoleVectorEnv``, or a ``SyncVectorEnv`` for any other
id — with autoreset disabled, so TorchRL's collector drives the (partial) resets as it does for any
batched env, and ``terminated`` / ``truncated`` are kept apart. It also keeps each episode's running
true return and length (``"episode_reward"``, ``"step_count"``, what TorchRL's ``RewardSum`` and
``StepCounter`` transforms write) in numpy, which is cheaper than the two transforms (docs/benchmarks.md,
"The fast paths and what they were measured to save").
"""
from __future__ import annotations

import functools
import io
import os
import pickle
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv
from gymnasium.vector import AutoresetMode
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import (
    Compose,
    EnvBase,
    MultiThreadedEnv,
    ObservationNorm,
    Transform,
    TransformedEnv,
)

__all__ = ["VectorGymEnv", "EnvpoolEnv", "ClipAction", "make_vector_env", "make_env", "check_env_id",
           "check_envpool_id", "fit_obs_norm", "BACKENDS"]


class _MaskedResetCartPoleVectorEnv(CartPoleVectorEnv):
    """``CartPoleVectorEnv`` with ``reset(options={"reset_mask": m})`` resetting only the envs in ``m``.

    The parent only autoresets on the step after a done (``NEXT_STEP``). Resetting the done envs here
    clears their pending autoreset, so when every done env is reset before the next step (as TorchRL
    does) the dynamics and start-state distribution are exactly the parent's.
    """

    metadata = {**CartPoleVectorEnv.metadata, "autoreset_mode": AutoresetMode.DISABLED}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        mask = None if options is None else options.get("reset_mask")
        if mask is None or seed is not None:
            return super().reset(seed=seed, options=options)
        mask = np.asarray(mask, dtype=bool)
        self.state[:, mask] = self.np_random.uniform(low=self.low, high=self.high, size=(4, int(mask.sum())))
        self.steps[mask] = 0
        self.prev_done[mask] = False
        self.steps_beyond_terminated = None
        return self.state.T.astype(np.float32), {}


class _AllowList(pickle.Unpickler):
    """Unpickles gymnasium envs only: classes from gymnasium and numpy (and the builtins pickle uses), and
    our CartPole vector env."""

    PACKAGES = ("gymnasium", "numpy", "collections", "copyreg")
    BUILTINS = ("getattr", "set", "frozenset", "slice", "range", "complex", "bytearray", "object", "dict", "list",
                "tuple", "float")

    def find_class(self, module: str, name: str):
        if module == __name__ and name == "_MaskedResetCartPoleVectorEnv":
            return _MaskedResetCartPoleVectorEnv
        if module == "builtins":
            if name not in self.BUILTINS:
                raise pickle.UnpicklingError(f"refused builtins.{name} in a saved env state")
        elif not any(module == p or module.startswith(p + ".") for p in self.PACKAGES):
            raise pickle.UnpicklingError(f"refused {module}.{name} in a saved env state (gymnasium/numpy only)")
        return super().find_class(module, name)


def _safe_unpickle(data: bytes):
    return _AllowList(io.BytesIO(data)).load()


def _physics_state(envs: list) -> bytes | None:
    """MuJoCo envs pickle as their constructor arguments (gymnasium's ``EzPickle``), not their simulation: per
    sub-env, the integration state (``mj_getState(mjSTATE_INTEGRATION)``: time, qpos, qvel, act, warm start,
    controls, ...) and the env's generator, pickled; None when no sub-env is a MuJoCo env."""
    states = []
    for env in envs:
        u = env.unwrapped
        if not type(getattr(u, "data", None)).__module__.startswith("mujoco"):
            states.append(None)
            continue
        import mujoco

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        vec = np.empty(mujoco.mj_stateSize(u.model, spec))
        mujoco.mj_getState(u.model, u.data, vec, spec)
        states.append((vec, u.np_random))
    return pickle.dumps(states) if any(x is not None for x in states) else None


def _set_physics_state(envs: list, data: bytes) -> None:
    """Put :func:`_physics_state`'s saved simulations and generators back into freshly unpickled envs."""
    import mujoco

    for env, saved in zip(envs, _safe_unpickle(data)):
        if saved is not None:
            u, (vec, rng) = env.unwrapped, saved
            mujoco.mj_setState(u.model, u.data, vec, mujoco.mjtState.mjSTATE_INTEGRATION)
            mujoco.mj_forward(u.model, u.data)
            u._np_random = rng


def check_env_id(env_id: str) -> None:
    """Raise a ValueError naming ``env_id`` if gymnasium does not know it."""
    if env_id not in gym.registry:
        close = [k for k in gym.registry if k.split("-")[0].lower() == env_id.split("-")[0].lower()]
        hint = f"; did you mean one of {close}?" if close else ""
        raise ValueError(f"unknown gymnasium env id {env_id!r}{hint}")


def make_vector_env(env_id: str, num_envs: int, **kwargs) -> gym.vector.VectorEnv:
    """A gymnasium vector env of ``num_envs`` copies with autoreset disabled (resets by ``reset_mask``)."""
    check_env_id(env_id)
    if env_id == "CartPole-v1" and not kwargs:
        return _MaskedResetCartPoleVectorEnv(num_envs=num_envs)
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
            action, whose log-probability the losses use); ``False``: as they are.
    """

    def __init__(self, vec_env: gym.vector.VectorEnv, *, device: str | torch.device = "cpu",
                 clip_actions: bool = True):
        mode = vec_env.metadata.get("autoreset_mode")
        if mode != AutoresetMode.DISABLED:
            raise ValueError(
                f"VectorGymEnv needs a vector env with autoreset_mode=DISABLED, got {mode}; "
                "build it with make_vector_env()"
            )
        n = vec_env.num_envs
        super().__init__(device=device, batch_size=torch.Size([n]))
        self.vec_env = vec_env
        self.observation_spec = Composite(
            observation=_space_to_spec(vec_env.single_observation_space, (n,), name="observation"),
            episode_reward=Unbounded(shape=(n, 1), dtype=torch.float32),
            step_count=Unbounded(shape=(n, 1), dtype=torch.int64),
            shape=(n,),
        )
        self.action_spec = _space_to_spec(vec_env.single_action_space, (n,), name="action")
        self.reward_spec = Unbounded(shape=(n, 1), dtype=torch.float32)
        flag = Categorical(2, shape=(n, 1), dtype=torch.bool)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=(n,))
        self._seed: int | None = None
        self._return = np.zeros(n, dtype=np.float64)
        self._length = np.zeros(n, dtype=np.int64)
        self._last_obs: np.ndarray | None = None  # what the envs show now (after any reset): resume needs it
        self._restore: dict | None = None  # a saved run state the next full reset returns (see set_run_state)
        self._discrete = isinstance(vec_env.single_action_space, gym.spaces.Discrete)
        space = vec_env.single_action_space
        # continuous actions clipped to the box before the env sees them (an unsquashed Normal sample may
        # leave it); the batch keeps the sampled action, whose log-probability the losses use
        self._bounds = None if self._discrete or not clip_actions else (space.low, space.high)

    def _flags(self, terminated: np.ndarray, truncated: np.ndarray) -> dict[str, torch.Tensor]:
        te = torch.as_tensor(terminated, dtype=torch.bool).reshape(-1, 1)
        tr = torch.as_tensor(truncated, dtype=torch.bool).reshape(-1, 1)
        return {"done": te | tr, "terminated": te, "truncated": tr}

    def _obs(self, obs: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(obs, dtype=torch.float32, device=self.device)

    def _episode_stats(self) -> dict[str, torch.Tensor]:
        return {
            "episode_reward": torch.as_tensor(self._return, dtype=torch.float32).reshape(-1, 1),
            "step_count": torch.as_tensor(self._length).reshape(-1, 1).clone(),
        }

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None and self._restore is not None:
            obs = self._load_run_state(self._restore)
        elif mask is None or self._seed is not None:
            obs, _ = self.vec_env.reset(seed=self._seed)
            self._seed = None
            self._return[:] = 0.0
            self._length[:] = 0
        else:
            mask = mask.reshape(-1).cpu().numpy()
            obs, _ = self.vec_env.reset(options={"reset_mask": mask})
            self._return[mask] = 0.0
            self._length[mask] = 0
        self._last_obs = obs
        zeros = np.zeros(self.batch_size[0], dtype=bool)
        return TensorDict(
            {"observation": self._obs(obs), **self._flags(zeros, zeros), **self._episode_stats()},
            batch_size=self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().numpy()
        if self._bounds is not None:
            action = np.clip(action, *self._bounds).astype(self.vec_env.single_action_space.dtype, copy=False)
        elif not self._discrete:
            action = action.astype(self.vec_env.single_action_space.dtype, copy=False)
        obs, reward, terminated, truncated, _ = self.vec_env.step(action)
        self._last_obs = obs
        self._return += reward
        self._length += 1
        return TensorDict(
            {
                "observation": self._obs(obs),
                "reward": torch.as_tensor(reward, dtype=torch.float32).reshape(-1, 1),
                **self._flags(terminated, truncated),
                **self._episode_stats(),
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """``EnvBase.step_and_maybe_reset`` without its generic machinery: step, write ``"next"``, build the
        next root (the input's root entries updated with the next observation, flags and episode
        statistics) and reset the done sub-envs in place. The same outputs as the stock method (tested
        against it: tests/test_envs.py); faster (docs/benchmarks.md, "The fast paths"). Falls back to the
        stock method when hooks, compilation or native autoreset are in play."""
        d = self.__dict__
        if d.get("_compiled_step_and_maybe_reset") or d.get("_torchrl_native_autoreset") or \
                self._post_step_mdp_hooks is not None or self.run_type_checks or \
                tensordict.device != self.device or "next" in tensordict.keys() or "_step" in tensordict.keys():
            return super().step_and_maybe_reset(tensordict)
        next_td = self._step(tensordict)
        tensordict.set("next", next_td)
        root = tensordict.exclude("next")
        root.update(next_td.exclude("reward"))
        done = next_td.get("done")
        if done.any():
            fresh = self._reset(TensorDict({"_reset": done}, batch_size=self.batch_size, device=self.device))
            if done.all():  # as EnvBase: a full reset updates the root, other keys kept
                root.update(fresh)
            else:  # as EnvBase's partial reset: reset rows take the reset values, other root keys 0 there
                rows = done.reshape(-1)  # (every key of `fresh` is in `root`: both hold the next step's keys)
                for key in root.keys(True, True):
                    old, new = root.get(key), fresh.get(key, None)
                    new = torch.zeros((), dtype=old.dtype) if new is None else new
                    root.set(key, torch.where(rows.reshape(-1, *[1] * (old.ndim - 1)), new, old))
        return tensordict, root

    def run_state(self) -> dict:
        """What the envs' future depends on, between two steps: the gymnasium envs pickled (their physical
        state, step counters and generators: gymnasium's classic-control envs pickle; MuJoCo envs do not, so their
        simulations and generators are saved beside them: :func:`_physics_state`), the running episode
        returns and lengths, and the current observation. Tensors, ints and ``bytes`` only (a
        ``torch.load(weights_only=True)`` checkpoint can hold it)."""
        if self._last_obs is None:
            raise RuntimeError("run_state() before the first reset: there is no state to save yet")
        envs = getattr(self.vec_env, "envs", None)  # SyncVectorEnv: its sub-envs (it holds a local function)
        return {
            "envs": pickle.dumps(self.vec_env if envs is None else envs),
            "physics": None if envs is None else _physics_state(envs),  # MuJoCo: the simulations themselves
            "return": torch.from_numpy(self._return.copy()),
            "length": torch.from_numpy(self._length.copy()),
            "observation": torch.from_numpy(np.array(self._last_obs, copy=True)),
            "seed": self._seed,
        }

    def set_run_state(self, state: dict) -> None:
        """Arm a :meth:`run_state` for the next full reset, which then returns the saved observation instead
        of resetting: a collector built afterwards continues the envs exactly where they were. The gymnasium
        envs are unpickled with an allow-list (gymnasium and numpy classes only)."""
        self._restore = state

    def _load_run_state(self, state: dict) -> np.ndarray:
        envs = _safe_unpickle(state["envs"])
        if hasattr(self.vec_env, "envs"):
            if not isinstance(envs, list) or len(envs) != len(self.vec_env.envs):
                raise ValueError(f"the saved envs do not match this env ({len(self.vec_env.envs)} sub-envs)")
            self.vec_env.envs = envs
            if state.get("physics") is not None:
                _set_physics_state(envs, state["physics"])
        else:
            if type(envs) is not type(self.vec_env) or envs.num_envs != self.vec_env.num_envs:
                raise ValueError(f"the saved envs ({type(envs).__name__}) do not match this env")
            self.vec_env = envs
        self._return[:] = state["return"].numpy()
        self._length[:] = state["length"].numpy()
        self._seed, self._restore = state["seed"], None
        return state["observation"].numpy()

    def _set_seed(self, seed: int | None) -> None:
        # seeds the next full reset; gymnasium derives one seed per sub-env from it
        self._seed = seed
        if seed is not None:
            self.vec_env.action_space.seed(seed)


class ClipAction(Transform):
    """The env receives ``"action"`` clipped to the action spec's box, ``clamp(a, low, high)``; the
    tensordict the collector stores keeps the unclipped sample (an inverse transform works on a copy)."""

    def __init__(self):
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=["action"], out_keys_inv=["action"])

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        space = self.parent.base_env.action_spec.space
        return torch.maximum(torch.minimum(action, space.high.to(action)), space.low.to(action))


class EnvpoolEnv(MultiThreadedEnv):
    """TorchRL's ``MultiThreadedEnv`` (envpool's C++ thread pool) with :class:`VectorGymEnv`'s semantics.

    What it changes in ``MultiThreadedEnv`` (torchrl 0.15), and why:

    - Explicit resets. envpool resets a finished env on its *next* step, which returns the new episode's first
      observation with reward 0 and ignores the action; ``MultiThreadedEnv.step_and_maybe_reset`` keeps that
      step as a transition (from the final observation, with done cleared), so a batch holds one step per
      episode that no policy took. Here ``EnvBase.step_and_maybe_reset`` resets the done envs through
      ``envpool.reset(env_ids)``, as for any batched env: every transition is a real step and the root after a
      done holds the new episode's first observation.
    - Specs built with gymnasium: ``MultiThreadedEnv`` builds them under ``set_gym_backend("gym")``, which
      needs the legacy ``gym`` package (``ModuleNotFoundError: No module named 'gym'`` without it), while
      envpool 1.2 hands out gymnasium spaces.
    - Shapes and dtypes as :class:`VectorGymEnv`: ``"reward"``, ``"done"``, ``"terminated"`` and
      ``"truncated"`` ``[N, 1]`` (``MultiThreadedEnv``: ``[N]``), float32 observations (envpool's MuJoCo
      envs return float64), continuous actions clipped to the box before the env sees them (unless
      ``clip_actions`` is off).
    - Flat observations without ``treevalue``: ``MultiThreadedEnv``'s reset imports it (``No module named
      'treevalue'``), and envpool 1.2 does not install it; the ids served here all have one flat
      ``"observation"``.

    ``terminated`` / ``truncated`` are envpool's (the time limit is envpool's ``max_episode_steps``, the same
    as gymnasium's registered one for the ids it shares). Seeding rebuilds the pool (envpool takes its seed
    at construction only); sub-env ``i`` gets envpool's seed ``seed + i``.
    """

    clip_actions = True  # continuous actions reach envpool clipped to the box (make_env sets it per policy)

    def _make_specs(self, env) -> None:
        from torchrl.envs.libs.gym import set_gym_backend

        with set_gym_backend("gymnasium"):
            action_spec = self._get_action_spec()
            output_spec = self._get_output_spec()
        # float32 actions (as the policies give them): cast to envpool's dtype in _step
        self.action_spec = action_spec.to(torch.float32) if action_spec.dtype == torch.float64 else action_spec
        obs = output_spec["full_observation_spec"]
        for key in list(obs.keys()):
            if obs[key].dtype == torch.float64:
                obs[key] = obs[key].to(torch.float32)
        self.observation_spec = obs
        self.reward_spec = output_spec["full_reward_spec"]
        self.done_spec = output_spec["full_done_spec"]
        space = self._env.spec.action_space
        self._bounds = None if isinstance(space, gym.spaces.Discrete) else (space.low, space.high, space.dtype)

    def _get_reward_spec(self):
        return Unbounded(device=self.device, shape=(*self.batch_size, 1), dtype=torch.float32)

    def _get_done_spec(self):
        flag = Categorical(2, device=self.device, shape=(*self.batch_size, 1), dtype=torch.bool)
        return Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=self.batch_size,
                         device=self.device)

    def _obs(self, obs: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(obs, dtype=torch.float32, device=self.device)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is None:
            obs, _ = self._env.reset()
            self.obs = TensorDict({"observation": self._obs(obs)}, self.batch_size, device=self.device)
        else:  # the done envs only; the others keep their current observation
            rows = mask.reshape(-1).cpu().numpy()
            obs, _ = self._env.reset(np.flatnonzero(rows))
            self.obs.get("observation")[torch.as_tensor(rows)] = self._obs(obs)
        out = self.obs.clone()
        out.update(self.full_done_spec.zero())
        self.is_closed = False
        return out

    @torch.no_grad()
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key).detach().cpu().numpy()
        if self._bounds is not None:
            low, high, dtype = self._bounds
            action = (np.clip(action, low, high) if self.clip_actions else action).astype(dtype, copy=False)
        obs, reward, terminated, truncated, _ = self._env.step(action)
        flags = {k: torch.as_tensor(v, dtype=torch.bool).reshape(-1, 1)
                 for k, v in (("terminated", terminated), ("truncated", truncated))}
        out = TensorDict(
            {"observation": self._obs(obs),
             "reward": torch.as_tensor(reward, dtype=torch.float32).reshape(-1, 1),
             "done": flags["terminated"] | flags["truncated"], **flags},
            batch_size=self.batch_size, device=self.device,
        )
        self.obs = out.select("observation")
        return out

    def step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        return EnvBase.step_and_maybe_reset(self, tensordict)


def check_envpool_id(env_id: str) -> None:
    """Raise a ValueError naming ``env_id`` if envpool lacks it (or an ImportError if envpool is missing)."""
    try:
        import envpool
    except ImportError:
        raise ImportError("env.backend='envpool' needs the envpool package: "
                          "pip install -c constraints.txt -e '.[envpool]'") from None
    known = envpool.list_all_envs()
    if env_id not in known:
        close = sorted(k for k in known if k.split("-")[0].lower() == env_id.split("-")[0].lower())
        hint = f"; it has {close}" if close else ""
        raise ValueError(f"envpool has no env {env_id!r}{hint} (env.backend='vector' serves every gymnasium id)")


BACKENDS = ("vector", "serial", "parallel", "gym", "envpool")


def make_env(
    env_id: str,
    num_envs: int = 8,
    *,
    seed: int | None = None,
    obs_norm: ObservationNorm | None = None,
    reward_shaping: Transform | None = None,
    reward_norm: Transform | None = None,
    backend: str = "vector",
    device: str | torch.device = "cpu",
    clip_actions: bool = False,
) -> EnvBase:
    """``num_envs`` copies of ``env_id`` stepped together, wrapped in a ``TransformedEnv`` with
    ``reward_shaping`` (e.g. :class:`~pg_torchrl.shaping.PotentialShaping`, on raw observations), then
    ``reward_norm`` (e.g. :class:`~pg_torchrl.reward_norm.RewardNormalization`) and then ``obs_norm`` when
    given (share one ``ObservationNorm``'s statistics between training and evaluation envs). ``"episode_reward"`` is always the true, unshaped return.

    ``backend`` (how the envs are batched; measured by ``python -m benchmarks.breakdown backends``):

    - ``"vector"`` (default, the fastest here): :class:`VectorGymEnv`, gymnasium's vector env in this
      process — numpy-vectorized for CartPole.
    - ``"serial"``: TorchRL's ``SerialEnv`` of ``GymEnv``s, stepped one after another in this process.
    - ``"parallel"``: TorchRL's ``ParallelEnv``, one subprocess per env.
    - ``"gym"``: TorchRL's ``GymEnv(env_id, num_envs=...)``, gymnasium's async vector env in subprocesses.
    - ``"envpool"``: :class:`EnvpoolEnv`, TorchRL's ``MultiThreadedEnv`` over envpool's C++ thread pool (the
      ``envpool`` extra; the ids envpool has: classic control, MuJoCo), one thread per env up to the cores.

    The last four get ``StepCounter`` and ``RewardSum`` to provide ``"step_count"`` and
    ``"episode_reward"`` as :class:`VectorGymEnv` does.

    ``clip_actions`` (Box actions; the ``normal_clipped`` policy): the env receives the action clipped to its
    box, on every backend (:class:`VectorGymEnv`'s and :class:`EnvpoolEnv`'s own clip, :class:`ClipAction` on
    TorchRL's); the batch
    keeps the sample. Otherwise the env receives the sample as it is (gymnasium's classic-control and MuJoCo
    envs then apply their own bounds, but MountainCarContinuous and MuJoCo charge their action cost on the
    unclipped value).
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    check_env_id(env_id)
    if backend == "vector":
        env: EnvBase = VectorGymEnv(make_vector_env(env_id, num_envs), device=device, clip_actions=clip_actions)
        transforms = []
    else:
        from torchrl.envs import GymEnv, ParallelEnv, RewardSum, SerialEnv, StepCounter

        if backend == "envpool":
            check_envpool_id(env_id)
            threads = min(num_envs, os.cpu_count() or 1)
            env = EnvpoolEnv(num_envs, env_id, device=device, create_env_kwargs={"num_threads": threads})
            env.clip_actions = clip_actions
        elif backend == "gym":
            env = GymEnv(env_id, num_envs=num_envs, device=device, categorical_action_encoding=True)
        else:
            batched = SerialEnv if backend == "serial" else ParallelEnv
            env = batched(num_envs, functools.partial(GymEnv, env_id, device=device, categorical_action_encoding=True))
        transforms = [StepCounter(), RewardSum()]
        if clip_actions and backend != "envpool" and isinstance(env.action_spec, Bounded):
            transforms.append(ClipAction())  # (EnvpoolEnv clips in its own step)
    if reward_shaping is not None:  # after RewardSum: "episode_reward" stays the true return
        transforms.append(reward_shaping)
    if reward_norm is not None:  # e.g. pg_torchrl.reward_norm.RewardNormalization, on the (shaped) reward
        transforms.append(reward_norm)
    if obs_norm is not None:
        transforms.append(obs_norm)
    if transforms:
        env = TransformedEnv(env, Compose(*transforms))
    if seed is not None:
        env.set_seed(seed)
    return env


def fit_obs_norm(env_id: str, *, num_envs: int = 8, steps: int = 200, seed: int = 0) -> ObservationNorm:
    """An ``ObservationNorm`` with loc/scale estimated from ``steps`` × ``num_envs`` random-policy steps."""
    env = make_env(env_id, num_envs, seed=seed)
    obs = env.rollout(steps, break_when_any_done=False).get("observation")
    obs = obs.reshape(-1, obs.shape[-1])
    loc, scale = obs.mean(0), obs.std(0).clamp_min(1e-3)
    env.close()
    return ObservationNorm(loc=loc, scale=scale, in_keys=["observation"], standard_normal=True)
