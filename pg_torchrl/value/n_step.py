"""n-step bootstrapped return estimator (the seed's A2C section).

Shapes ``[*B, T]`` tensordicts, time last; kernel :func:`pg_torchrl.value.functional.n_step_return`.
"""
from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from pg_torchrl.value._base import ReturnEstimatorBase
from pg_torchrl.value.functional import WINDOWS, n_step_return


class NStepEstimator(ReturnEstimatorBase):
    """``Rₜ⁽ⁿ⁾ = Σ_{k=0}^{m−1} γᵏ r_{t+k} + γᵐ (1 − terminated_e) V(s'_e)``; ``advantage = Rₜ⁽ⁿ⁾ − V(sₜ)``.

    The window of ``m ≤ n`` steps stops at the episode end or the batch end (step ``e``); the bootstrap
    is dropped on termination and kept on truncation, at the batch end and where the horizon ends it.

    - ``windows="fixed"`` (default, the seed's definition): every step looks ``n`` steps ahead.
      ``n = 1`` is TorchRL's ``TD0Estimator``, ``n ≥ T`` its ``TD1Estimator``.
    - ``windows="rollout"``: the batch is cut into ``n``-step segments and every step bootstraps at the
      end of its own segment (A3C; Stable-Baselines3's A2C with ``n_steps = n``): the first step of a
      segment gets an n-step return, the last a 1-step return. With ``frames_per_batch = num_envs · n``
      each collector batch is one segment, as in SB3.

    Keyword Args:
        gamma: discount in ``[0, 1]``.
        n: horizon ``≥ 1``.
        windows: ``"fixed"`` or ``"rollout"``.
        value_network: the critic writing ``"state_value"``; if None, ``"state_value"`` and
            ``("next", "state_value")`` are read from the input.

    Writes ``"advantage"``, ``"value_target"`` (``= Rₜ⁽ⁿ⁾``), and, with a critic, the values it computed.
    """

    def __init__(
        self,
        *,
        gamma: float,
        n: int,
        windows: str = "fixed",
        value_network: TensorDictModuleBase | None = None,
        time_dim: int = -2,
        device=None,
    ):
        super().__init__(
            gamma=gamma,
            value_network=value_network,
            time_dim=time_dim,
            device=device,
        )
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"n must be an integer >= 1, got {n!r}")
        if windows not in WINDOWS:
            raise ValueError(f"windows must be one of {WINDOWS}, got {windows!r}")
        self.n = n
        self.windows = windows

    @property
    def _needs_values(self) -> bool:
        return True

    def _returns(self, td: TensorDictBase, value: Tensor | None, next_value: Tensor | None):
        reward, done, terminated = self._episode_data(td)
        r = n_step_return(reward, next_value, done, terminated, self.gamma, self.n, time_dim=self.time_dim,
                          windows=self.windows)
        return r, r
