"""Saving and restoring the gymnasium envs themselves, for exact resume: an allow-list unpickler (a
checkpoint's env state may hold gymnasium, numpy and the user's own env module's classes, nothing else) and
MuJoCo's simulation state, which its envs do not pickle."""
from __future__ import annotations

import io
import pickle

import numpy as np

from pg_torchrl.envs.compat import MaskedResetCartPoleVectorEnv, set_np_random

__all__ = ["safe_unpickle", "env_modules", "physics_state", "set_physics_state", "save_envs", "load_envs"]


# our own classes that a saved env state may hold (the second name: checkpoints written before pg_torchrl.envs
# became a package)
_OURS = {("pg_torchrl.envs.compat", "MaskedResetCartPoleVectorEnv"): MaskedResetCartPoleVectorEnv,
         ("pg_torchrl.envs", "_MaskedResetCartPoleVectorEnv"): MaskedResetCartPoleVectorEnv}


class _AllowList(pickle.Unpickler):
    """Unpickles gymnasium envs only: classes from gymnasium and numpy (and the builtins pickle uses), our
    CartPole vector env, and classes from the ``trusted`` modules (and their submodules): the modules the
    env being restored was built from, whose code the run already runs."""

    PACKAGES = ("gymnasium", "numpy", "collections", "copyreg")
    BUILTINS = ("getattr", "set", "frozenset", "slice", "range", "complex", "bytearray", "object", "dict", "list",
                "tuple", "float")

    def __init__(self, file, trusted: tuple[str, ...] = ()):
        super().__init__(file)
        self.trusted = tuple(trusted)

    def find_class(self, module: str, name: str):
        if (module, name) in _OURS:
            return _OURS[module, name]
        if module == "builtins":
            if name not in self.BUILTINS:
                raise pickle.UnpicklingError(f"refused builtins.{name} in a saved env state")
        elif not any(module == p or module.startswith(p + ".") for p in (*self.PACKAGES, *self.trusted)):
            allowed = ", ".join(("gymnasium", "numpy", *self.trusted))
            raise pickle.UnpicklingError(f"refused {module}.{name} in a saved env state (allowed: {allowed})")
        return super().find_class(module, name)


def safe_unpickle(data: bytes, trusted: tuple[str, ...] = ()):
    """``pickle.loads`` through the allow-list: gymnasium, numpy, and the ``trusted`` modules' classes."""
    return _AllowList(io.BytesIO(data), trusted).load()


def env_modules(envs) -> tuple[str, ...]:
    """The modules of the classes that make up gymnasium ``envs`` (each env's wrappers down to the
    unwrapped env), gymnasium's and ours left out: what a saved state of these envs may name besides them."""
    modules = set()
    for env in envs:
        while env is not None:
            modules.add(type(env).__module__)
            env = getattr(env, "env", None)
    return tuple(sorted(m for m in modules if m.split(".")[0] not in ("gymnasium", "numpy", "pg_torchrl")))


def physics_state(envs: list) -> bytes | None:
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


def set_physics_state(envs: list, data: bytes) -> None:
    """Put :func:`physics_state`'s saved simulations and generators back into freshly unpickled envs."""
    import mujoco

    for env, saved in zip(envs, safe_unpickle(data)):
        if saved is not None:
            u, (vec, rng) = env.unwrapped, saved
            mujoco.mj_setState(u.model, u.data, vec, mujoco.mjtState.mjSTATE_INTEGRATION)
            mujoco.mj_forward(u.model, u.data)
            set_np_random(u, rng)


def save_envs(vec_env) -> dict:
    """A gymnasium vector env's sub-envs pickled (a ``SyncVectorEnv``'s list: it holds a local function; a
    numpy-vectorized env whole), and MuJoCo's simulations beside them (:func:`physics_state`)."""
    envs = getattr(vec_env, "envs", None)
    return {"envs": pickle.dumps(vec_env if envs is None else envs),
            "physics": None if envs is None else physics_state(envs)}


def load_envs(vec_env, state: dict):
    """:func:`save_envs`'s envs back, through the allow-list (gymnasium, numpy, and the modules ``vec_env``'s
    own classes come from: a user's env module, which building it already imported); returns the vector env
    to step (``vec_env`` with its sub-envs replaced, or the unpickled numpy-vectorized env)."""
    current = getattr(vec_env, "envs", [vec_env])
    envs = safe_unpickle(state["envs"], trusted=env_modules(current))
    if hasattr(vec_env, "envs"):
        if not isinstance(envs, list) or len(envs) != len(vec_env.envs):
            raise ValueError(f"the saved envs do not match this env ({len(vec_env.envs)} sub-envs)")
        vec_env.envs = envs
        if state.get("physics") is not None:
            set_physics_state(envs, state["physics"])
        return vec_env
    if type(envs) is not type(vec_env) or envs.num_envs != vec_env.num_envs:
        raise ValueError(f"the saved envs ({type(envs).__name__}) do not match this env")
    return envs
