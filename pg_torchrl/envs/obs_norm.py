"""Running observation normalization (the observation half of Stable-Baselines3's ``VecNormalize``) as a
TorchRL ``Transform``.

Over the training env's observations (which ones: ``counts``, below) it keeps the running per-coordinate mean
and variance (Chan et al.'s parallel update, :mod:`~pg_torchrl.envs.running_stats`; the count starts at
ε_count = 1e-4 with mean 0 and variance 1), and it hands the policy and the critic

    (1) μ ← μ + δ·n/(N+n),   δ = x̄ − μ                       (x̄, s²: mean and variance of the n new rows)
    (2) σ² ← (σ²·N + s²·n + δ²·N·n/(N+n)) / (N+n),   N ← N + n
    (3) õ = clip((o − μ) / √(σ² + ε), −c, c)                  (ε = 1e-8, c = 10: SB3's defaults)

Eqs. (1)–(2) run in the training env only (``update=True``), before eq. (3) normalizes what they counted.
Which observations they count is ``counts``:

- ``"step"`` (the default): every observation a step returns, each episode's terminal one included; a reset
  observation is normalized but not counted.
- ``"policy"``: every observation the policy acts on, SB3's ``VecNormalize`` rule: each episode's first one
  (counted at its reset: the rows of the reset mask) and the later ones but not its terminal one (a done
  row of a step is not counted).
- ``"all"``: every observation the env returns, from its steps and its resets (gymnasium's
  ``NormalizeObservation`` on one env, as CleanRL uses it).

``"policy"`` counts SB3's rows, in an order one step apart: SB3 merges a step's observations, the done envs'
reset ones in their place, in one update, and then normalizes them and the terminal ones; here the step's rows
are counted and normalized (terminal ones included) before the reset counts the reset rows. With one env the
observations the policy acts on are SB3's (the same one-row merges in the same order) and only each terminal
observation (the bootstrap of a truncated episode) is normalized by statistics one row behind SB3's; with
several, so are the step's observations on a step where an env is done. The gap falls as 1/N.

The rows of the reset mask are the root ``"_reset"`` entry's (one flag per observation row, as the done flag
``counts="policy"`` reads); other layouts raise naming the key. A resumed run never counts an observation
twice: the first reset of a restored env returns the saved observation, which was counted where it first came
(:class:`~pg_torchrl.envs.VectorGymEnv` counts no row at that reset; over another env
:meth:`RunningObsNorm.skip_next_reset_count` does it, which the trainer calls when it restores the envs).

The evaluation env gets :meth:`RunningObsNorm.frozen`: a second transform over the *same* statistics
tensors that never updates them — at every evaluation it normalizes with the training statistics of that
moment, as RL Zoo's evaluation syncs ``obs_rms`` from the training env. The statistics are buffers: they
travel in the transform's ``state_dict``, hence in the checkpoint (loading copies in place, so the frozen
twin follows).
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from pg_torchrl._checks import check_choice, check_number
from pg_torchrl.envs.running_stats import update_moments_

__all__ = ["RunningObsNorm", "COUNTS"]

COUNTS = ("step", "policy", "all")  # which observations eqs. (1)–(2) count (the module docstring)


class RunningObsNorm(Transform):
    """Normalize ``"observation"`` by its running mean and std (eqs. 1–3), clipped to ``±clip``.

    Args:
        shape: the shape of one observation (e.g. ``(11,)`` for Hopper).
        clip: ``c`` (default 10, SB3's ``clip_obs``).
        epsilon: ``ε`` (default 1e-8, SB3's).
        update: whether steps update the statistics (the training env: True; see :meth:`frozen`).
        in_keys: the observation keys normalized (default ``["observation"]``).
        counts: which observations update the statistics: ``"step"`` (default), ``"policy"`` (SB3's rule) or
            ``"all"`` (the module docstring).
        done_key: the step's done flag (``counts="policy"`` leaves its rows out).
    """

    def __init__(self, shape, *, clip: float = 10.0, epsilon: float = 1e-8, update: bool = True,
                 in_keys=("observation",), counts: str = "step", done_key="done"):
        super().__init__(in_keys=list(in_keys), out_keys=list(in_keys))
        check_number("clip", clip, low=0, low_open=True)
        check_number("epsilon", epsilon, low=0, low_open=True)
        check_choice("counts", counts, COUNTS)
        self.clip, self.epsilon, self.update_stats = float(clip), float(epsilon), bool(update)
        self.counts, self.done_key = counts, done_key
        self.skip_reset_count = False  # set by skip_next_reset_count, cleared by the next reset
        shape = torch.Size(shape)
        # float64 statistics, as SB3's RunningMeanStd; the count starts at 1e-4 as SB3's does
        self.register_buffer("mean", torch.zeros(shape, dtype=torch.float64))
        self.register_buffer("var", torch.ones(shape, dtype=torch.float64))
        self.register_buffer("count", torch.full((), 1e-4, dtype=torch.float64))

    @classmethod
    def for_env(cls, env_id: str, **kwargs) -> RunningObsNorm:
        """One for the observation space of gymnasium's ``env_id``."""
        import gymnasium as gym

        env = gym.make(env_id)
        shape = env.observation_space.shape
        env.close()
        return cls(shape, **kwargs)

    def frozen(self) -> RunningObsNorm:
        """A transform for another env (evaluation) that normalizes with these very statistics tensors and
        never updates them."""
        twin = RunningObsNorm(self.mean.shape, clip=self.clip, epsilon=self.epsilon, update=False,
                              in_keys=self.in_keys, counts=self.counts, done_key=self.done_key)
        twin.mean, twin.var, twin.count = self.mean, self.var, self.count  # shared, not copied
        return twin

    def skip_next_reset_count(self) -> None:
        """With ``counts="policy"`` or ``"all"``: the next reset counts no observation. For a resumed run whose
        env's first reset returns the saved observation (counted when it first came) through this transform."""
        self.skip_reset_count = True

    def update(self, obs: torch.Tensor) -> None:
        """Eqs. (1)–(2): merge the rows of ``obs`` (``[..., *shape]``) into (mean, var, count); none: no-op."""
        rows = obs.reshape(-1, *self.mean.shape)
        if rows.shape[0]:
            update_moments_(self.mean, self.var, self.count, rows.to(torch.float64))

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        """Eq. (3), in the observation's dtype."""
        out = (obs.to(torch.float64) - self.mean) / (self.var + self.epsilon).sqrt()
        return out.clamp(-self.clip, self.clip).to(obs.dtype)

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        return self.normalize(obs)

    def _rows(self, obs: torch.Tensor, keep: torch.Tensor | None, key) -> torch.Tensor:
        rows = obs.reshape(-1, *self.mean.shape)
        if keep is None:
            return rows
        if keep.numel() != rows.shape[0]:
            raise ValueError(f"RunningObsNorm(counts={self.counts!r}) needs one {key!r} flag per observation row: "
                             f"got shape {tuple(keep.shape)} for {rows.shape[0]} rows of {self.in_keys}")
        return rows[keep.reshape(-1)]

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        keep = None  # "step": every row; "policy": the rows whose episode goes on
        if self.update_stats and self.counts == "policy":
            done = next_tensordict.get(self.done_key, None)
            if done is None:
                raise KeyError(f"RunningObsNorm(counts='policy') reads the step's done flag {self.done_key!r}, which "
                               f"the step did not write (its keys: {list(next_tensordict.keys())}; set done_key)")
            keep = ~done
        for key in self.in_keys:
            obs = next_tensordict.get(key)
            if self.update_stats:
                self.update(self._rows(obs, keep, self.done_key))
            next_tensordict.set(key, self.normalize(obs))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        count = self.update_stats and self.counts != "step" and not self.skip_reset_count
        self.skip_reset_count = False
        mask = None if tensordict is None else tensordict.get("_reset", None)  # None: every env was reset
        for key in self.in_keys:  # "step": normalized, not counted; otherwise the reset rows counted first
            obs = tensordict_reset.get(key)
            if count:
                self.update(self._rows(obs, mask, "_reset"))
            tensordict_reset.set(key, self.normalize(obs))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        for key in self.in_keys:  # normalized values leave the env's box: unbounded, same shape and dtype
            spec = observation_spec[key]
            observation_spec[key] = Unbounded(shape=spec.shape, dtype=spec.dtype, device=spec.device)
        return observation_spec
