"""The per-step transforms on the whole ``[num_envs, ...]`` numpy batch, inside :class:`~pg_torchrl.envs.VectorGymEnv`'s
step, and the check that the env's data are finite.

A TorchRL ``TransformedEnv`` runs each transform as a few torch ops on a batch of one to eight rows, between
TensorDict gets and sets, and it loses the vector env's fast ``step_and_maybe_reset``: on one MuJoCo env
that is more than the simulation (docs/benchmarks.md). Here each transform of the library has a numpy twin
that does the same arithmetic on the arrays the gymnasium vector env returned, before they become tensors:

- :class:`~pg_torchrl.envs.shaping.PotentialShaping`: r ← r + γ Φ(s') − Φ(s), Φ on the raw observations;
- :class:`~pg_torchrl.envs.reward_norm.RewardNormalization`: its eqs. (1)–(4);
- :class:`~pg_torchrl.envs.obs_norm.RunningObsNorm`: its eqs. (1)–(3) (a frozen twin: eq. (3) only);
- TorchRL's ``ObservationNorm`` on ``"observation"`` (the fitted ``env.normalize_obs``).

The twins read and write the transforms' own buffers through numpy views (``Tensor.numpy()`` shares
memory), so the statistics stay where the checkpoint, the frozen evaluation twin and ``load_state_dict``
find them. Dtypes follow the torch path: observations and rewards are cast to float32 first, statistics are
float64, outputs float32. The other backends keep the transforms as TorchRL transforms
(:func:`~pg_torchrl.envs.factory.add_run_transforms`).

:class:`NonFiniteEnvData` is what a NaN or an infinity in an observation or a reward raises, before it
reaches the statistics, the policy or the weights: :func:`check_finite` on the numpy batch (VectorGymEnv),
:class:`FiniteCheck` as a TorchRL transform on the other backends.
"""
from __future__ import annotations

import math
import operator

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs import ObservationNorm, Transform

from pg_torchrl.envs.compat import module_buffers
from pg_torchrl.envs.obs_norm import RunningObsNorm
from pg_torchrl.envs.reward_norm import RewardNormalization
from pg_torchrl.envs.running_stats import update_moments_np_
from pg_torchrl.envs.shaping import PotentialShaping

__all__ = ["NonFiniteEnvData", "check_finite", "FiniteCheck", "numpy_step", "can_fuse", "StepArrays"]


class NonFiniteEnvData(ValueError):
    """An env returned a NaN or infinite observation or reward (names the key, the env index, the step and,
    where known, the env id)."""


def _raise(key: str, values: np.ndarray, step: int, env_id: str | None, episode_step=None) -> None:
    rows = ~np.isfinite(values.reshape(values.shape[0], -1)).all(1)
    i = int(np.flatnonzero(rows)[0])
    bad = values.reshape(values.shape[0], -1)[i]
    value = bad[~np.isfinite(bad)][0]
    env = f"env {env_id!r}" if env_id else "the env"
    ep = "" if episode_step is None else f", episode step {int(episode_step[i])}"
    raise NonFiniteEnvData(
        f"{env} returned a non-finite {key} ({value}) at env index {i}, step {step}{ep} "
        f"({int(rows.sum())} of {values.shape[0]} envs); stopped before it reached the policy "
        "(check_finite=False turns this check off)")


def check_finite(obs: np.ndarray, reward: np.ndarray | None, *, step: int, env_id: str | None = None,
                 episode_step: np.ndarray | None = None) -> None:
    """Raise :class:`NonFiniteEnvData` if ``obs`` (``[num_envs, ...]``) or ``reward`` (``[num_envs]``)
    holds a NaN or an infinity. One vectorized test per array on the finite path."""
    if not np.isfinite(obs).all():
        _raise("observation", np.asarray(obs), step, env_id, episode_step)
    if reward is not None and not np.isfinite(reward).all():
        _raise("reward", np.asarray(reward), step, env_id, episode_step)


class FiniteCheck(Transform):
    """:func:`check_finite` as a TorchRL transform (the backends other than VectorGymEnv): ``"observation"``
    and ``"reward"`` after every step, ``"observation"`` after every reset, on the raw data (place it first).
    ``step``: the steps this transform has seen."""

    def __init__(self, env_id: str | None = None, observation_key="observation", reward_key="reward"):
        super().__init__(in_keys=[], out_keys=[])
        self.env_id, self.observation_key, self.reward_key = env_id, observation_key, reward_key
        self.steps = 0

    def _check(self, td: TensorDictBase, keys) -> None:
        for key in keys:
            value = td.get(key, None)
            if value is not None and value.is_floating_point() and not bool(torch.isfinite(value).all()):
                flat = value.detach().cpu().reshape(td.batch_size.numel(), -1).numpy()
                count = td.get("step_count", None)
                _raise(key, flat, self.steps, self.env_id,
                       None if count is None else count.detach().cpu().reshape(-1).numpy())

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self.steps += 1
        self._check(next_tensordict, (self.observation_key, self.reward_key))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._check(tensordict_reset, (self.observation_key,))
        return tensordict_reset


def _clip(x: np.ndarray, bound: float) -> np.ndarray:
    """``np.clip(x, -bound, bound)``'s value without its Python-level dispatch (a few µs a call, per step)."""
    return np.minimum(np.maximum(x, -bound), bound)


class StepArrays:
    """One step of the whole batch as the numpy twins see it: ``prev_obs`` (raw, before the step), ``obs``
    (float32, raw until an observation transform replaces it), ``reward`` (float32 ``[n]``), ``terminated``
    and ``done`` (bool ``[n]``)."""

    __slots__ = ("prev_obs", "obs", "reward", "terminated", "done")

    def __init__(self, prev_obs, obs, reward, terminated, done):
        self.prev_obs, self.obs, self.reward, self.terminated, self.done = prev_obs, obs, reward, terminated, done


class _Shaping:
    def __init__(self, t: PotentialShaping):
        self.t = t

    def step(self, s: StepArrays) -> None:
        t = self.t  # Φ is the user's torch function: called on zero-copy views
        phi = t.potential(torch.from_numpy(np.asarray(s.prev_obs, dtype=np.float32)))
        phi_next = t.potential(torch.from_numpy(s.obs))
        if t.zero_at_termination:
            phi_next = phi_next.masked_fill(torch.from_numpy(s.terminated).reshape(phi_next.shape), 0.0)
        s.reward = s.reward + (t.gamma * phi_next - phi).numpy().astype(np.float32).reshape(s.reward.shape)

    def reset(self, obs: np.ndarray, fresh: np.ndarray) -> np.ndarray:
        return obs


class _Views:
    """Numpy views of a transform's statistics buffers, taken again if a buffer was replaced (loading a
    state_dict copies in place and keeps them)."""

    names: tuple[str, ...] = ()

    def __init__(self, t: Transform):
        self.t, self._tensors, self._arrays = t, None, None
        # one C-level lookup of all the buffers (a tuple: 2+ names) in the module's buffer dict: getattr goes
        # through nn.Module.__getattr__, ~1 µs a buffer
        self._get = operator.itemgetter(*self.names)

    def views(self) -> tuple[np.ndarray, ...]:
        tensors = self._get(module_buffers(self.t))
        if self._tensors is None or not all(map(operator.is_, tensors, self._tensors)):
            self._tensors, self._arrays = tensors, tuple(x.numpy() for x in tensors)
        return self._arrays


class _RewardNorm(_Views):
    names = ("returns", "mean", "var", "count")

    def step(self, s: StepArrays) -> None:
        t = self.t
        returns, mean, var, count = self.views()
        if s.reward.shape[0] != returns.shape[0]:
            raise ValueError(f"RewardNormalization was built for {returns.shape[0]} envs, the reward has "
                             f"{s.reward.shape[0]} entries")
        if returns.shape[0] == 1:
            return self._step_one(s, returns, mean, var, count)
        r = s.reward.astype(np.float64)
        returns *= t.gamma  # eq. (1)
        returns += r
        update_moments_np_(mean, var, count, returns)  # eq. (2)
        s.reward = _clip(r / np.sqrt(var + t.epsilon), t.clip).astype(np.float32)  # eq. (3)
        returns[s.done] = 0.0  # eq. (4)

    def _step_one(self, s: StepArrays, returns, mean, var, count) -> None:
        """Eqs. (1)–(4) for one env on Python floats: float64 arithmetic as numpy's, in the same order
        (the one-row update of :func:`~pg_torchrl.envs.running_stats.update_moments_np_`), without a numpy
        call per operation on 0-d and one-element arrays."""
        t = self.t
        r = float(s.reward[0])
        ret = float(returns[0]) * t.gamma + r  # eq. (1)
        m, v, c = float(mean), float(var), float(count)
        delta, total = ret - m, c + 1.0  # eq. (2)
        m2 = v * c + delta * delta * c / total
        mean[...], var[...], count[...] = m + delta / total, m2 / total, total
        scaled = r / math.sqrt(m2 / total + t.epsilon)  # eq. (3)
        s.reward = np.array([min(max(scaled, -t.clip), t.clip)], dtype=np.float32)
        returns[0] = 0.0 if s.done[0] else ret  # eq. (4)

    def reset(self, obs: np.ndarray, fresh: np.ndarray) -> np.ndarray:
        return obs


class _RunningObsNorm(_Views):
    names = ("mean", "var", "count")

    def _normalize(self, x: np.ndarray, mean: np.ndarray, var: np.ndarray) -> np.ndarray:  # eq. (3), x float64
        t = self.t
        out = np.subtract(x, mean)
        return _clip(np.divide(out, np.sqrt(var + t.epsilon), out=out), t.clip).astype(np.float32)

    def step(self, s: StepArrays) -> None:
        t = self.t
        mean, var, count = self.views()
        x = s.obs.astype(np.float64)  # one float64 copy for the statistics and eq. (3)
        if t.update_stats:  # eqs. (1)–(2): "step" every row, "policy" the rows whose episode goes on
            rows = x.reshape(-1, *mean.shape)
            if t.counts == "policy" and s.done.any():
                rows = rows[~s.done]
            if rows.shape[0]:
                update_moments_np_(mean, var, count, rows)
        s.obs = self._normalize(x, mean, var)

    def reset(self, obs: np.ndarray, fresh: np.ndarray) -> np.ndarray:
        """``fresh``: the rows that start an episode (none when a saved run state was restored)."""
        t = self.t
        mean, var, count = self.views()
        x = obs.astype(np.float64)
        if t.update_stats and t.counts != "step" and not t.skip_reset_count and fresh.any():
            update_moments_np_(mean, var, count, x.reshape(-1, *mean.shape)[fresh])  # the reset rows counted
        t.skip_reset_count = False
        return self._normalize(x, mean, var)  # "step": normalized, not counted


class _FixedObsNorm:
    def __init__(self, t: ObservationNorm):
        self.t = t

    def step(self, s: StepArrays) -> None:
        s.obs = self.reset(s.obs, None)

    def reset(self, obs: np.ndarray, fresh: np.ndarray | None) -> np.ndarray:  # TorchRL's own affine map,
        return self.t._apply_transform(torch.from_numpy(obs)).numpy()  # on a zero-copy view


_TWINS = {PotentialShaping: _Shaping, RewardNormalization: _RewardNorm, RunningObsNorm: _RunningObsNorm,
          ObservationNorm: _FixedObsNorm}


def can_fuse(transform: Transform) -> bool:
    """Whether :func:`numpy_step` has a twin for ``transform`` (exactly these classes, on their default keys)."""
    kind = type(transform)
    if kind not in _TWINS:
        return False
    if kind in (RunningObsNorm, ObservationNorm):  # (the twin reads the step's "done")
        return list(transform.in_keys) == ["observation"] and list(transform.out_keys) == ["observation"] \
            and (transform.initialized if kind is ObservationNorm else transform.done_key == "done")
    if kind is PotentialShaping:
        return transform.observation_key == "observation" and transform.reward_key == "reward"
    return transform.reward_key == "reward" and transform.done_key == "done"


def numpy_step(transform: Transform):
    """The numpy twin of ``transform`` (``step(StepArrays)`` in place, ``reset(obs, fresh) -> obs``; ``fresh``:
    bool ``[n]``, the rows that start an episode)."""
    if not can_fuse(transform):
        raise ValueError(f"{type(transform).__name__} has no numpy twin (the fusable ones: "
                         f"{sorted(k.__name__ for k in _TWINS)} on their default keys)")
    return _TWINS[type(transform)](transform)


def changes_observation(transform: Transform) -> bool:
    return isinstance(transform, (RunningObsNorm, ObservationNorm))
