"""The thin module layer shared by our estimators: read keys, call a kernel, write the outputs."""
from __future__ import annotations

import contextlib
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, skip_existing
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.modules import ValueOperator
from torchrl.objectives.value import ValueEstimatorBase

from pg_torchrl.value.functional import check_gamma


def module_output(net: TensorDictModuleBase, tensordict: TensorDictBase, key: NestedKey) -> Tensor:
    """``net(tensordict)[key]``, ``tensordict`` left as it is. A plain ``TensorDictModule`` or ``ValueOperator``
    (list ``in_keys``, no ``method``, no hooks of its own) has its network called on the input tensors directly:
    the same values, without TensorDict dispatch (docs/benchmarks.md, "The fast paths"); any other module runs on
    ``tensordict.select(*net.in_keys)``."""
    if (type(net) in (TensorDictModule, ValueOperator) and isinstance(net.in_keys, list) and net.method is None
            and not net.method_kwargs and not net._forward_hooks and not net._forward_pre_hooks
            and key in net.out_keys and not skip_existing()):
        out = net.module(*(tensordict.get(k) for k in net.in_keys))
        return out[net.out_keys.index(key)] if isinstance(out, tuple) else out
    return net(tensordict.select(*net.in_keys, strict=False)).get(key)


class ReturnEstimatorBase(ValueEstimatorBase):
    """A return estimator: ``value_target = return``, ``advantage = return − V(sₜ)`` (or the return alone
    when there is no critic). Standardizing the advantage is the loss's job (``normalize_advantage``), on
    the transitions it trains on.

    Subclasses implement :meth:`_returns`. Runs under ``torch.no_grad()``. Reads ``("next", "reward")``,
    ``("next", "done")``, ``("next", "terminated")``; with a ``value_network`` it also writes
    ``"state_value"`` and ``("next", "state_value")``; without one, a subclass that needs values reads
    them from those keys.
    """

    def __init__(
        self,
        *,
        gamma: float,
        value_network: TensorDictModuleBase | None = None,
        time_dim: int = -2,
        device: torch.device | None = None,
    ):
        super().__init__(value_network=value_network, device=device)
        check_gamma(gamma)
        # float64: the kernels scan in float64, a float32 γ would cost digits over long horizons
        self.register_buffer("gamma", torch.tensor(float(gamma), dtype=torch.float64, device=self._device))
        self.time_dim = time_dim

    def _get(self, td: TensorDictBase, key: NestedKey) -> Tensor:
        value = td.get(key, None)
        if value is None:
            raise KeyError(
                f"{type(self).__name__} needs the key {key!r} in the input tensordict "
                f"(it has: {sorted(map(str, td.keys(True, True)))})"
            )
        if value.shape[: td.batch_dims] != td.batch_size or value.ndim != td.batch_dims + 1:
            raise ValueError(
                f"{key!r} must have shape [*B, T, 1] = {[*td.batch_size, 1]}, got {list(value.shape)}"
            )
        return value

    def _values(
        self, td: TensorDictBase, params: TensorDictBase | None, target_params: TensorDictBase | None
    ) -> tuple[Tensor, Tensor]:
        """``V(sₜ)`` and ``V(s'ₜ)``: from the critic when there is one, else read from the tensordict."""
        key = self.tensor_keys.value
        net = self.value_network
        if net is None:
            return self._get(td, key), self._get(td, ("next", key))
        with params.to_module(net) if params is not None else contextlib.nullcontext():
            value = module_output(net, td, key)
        next_params = target_params if target_params is not None else params
        with next_params.to_module(net) if next_params is not None else contextlib.nullcontext():
            next_value = module_output(net, td.get("next"), key)
        td.set(key, value)
        td.set(("next", key), next_value)
        return value, next_value

    def _returns(self, td: TensorDictBase, value: Tensor | None, next_value: Tensor | None) -> tuple[Tensor, Tensor]:
        """Return ``(return used in the advantage, value target)``; both ``[*B, T, 1]``."""
        raise NotImplementedError

    @property
    def _needs_values(self) -> bool:
        return self.value_network is not None

    @property
    def in_keys(self):
        keys = [("next", self.tensor_keys.reward), ("next", self.tensor_keys.done),
                ("next", self.tensor_keys.terminated)]
        net = self.value_network
        if net is not None:
            keys = [*net.in_keys, *keys, *[("next", k) for k in net.in_keys]]
        elif self._needs_values:
            keys = [self.tensor_keys.value, ("next", self.tensor_keys.value), *keys]
        return keys

    def _check(self, td: TensorDictBase) -> None:
        if td.batch_dims < 1:
            raise ValueError(
                f"{type(self).__name__} expects a tensordict of shape [*B, T], got batch_size={list(td.batch_size)}"
            )

    @torch.no_grad()
    def forward(
        self,
        tensordict: TensorDictBase,
        *,
        params: TensorDictBase | None = None,
        target_params: TensorDictBase | None = None,
    ) -> TensorDictBase:
        self._check(tensordict)
        value = next_value = None
        if self._needs_values:
            value, next_value = self._values(tensordict, params, target_params)
        ret, target = self._returns(tensordict, value, next_value)
        advantage = ret if value is None else ret - value
        tensordict.set(self.tensor_keys.advantage, advantage)
        tensordict.set(self.tensor_keys.value_target, target)
        return tensordict

    @torch.no_grad()
    def value_estimate(
        self,
        tensordict: TensorDictBase,
        target_params: TensorDictBase | None = None,
        next_value: Tensor | None = None,
        **kwargs,
    ) -> Tensor:
        self._check(tensordict)
        value = None
        if self._needs_values and next_value is None:
            value, next_value = self._values(tensordict, None, target_params)
        return self._returns(tensordict, value, next_value)[1]

    def _episode_data(self, td: TensorDictBase) -> tuple[Tensor, Tensor, Tensor]:
        reward = self._get(td, ("next", self.tensor_keys.reward))
        done = self._get(td, ("next", self.tensor_keys.done))
        terminated = td.get(("next", self.tensor_keys.terminated), None)
        if terminated is None:
            terminated = done
        for key, flag in ((self.tensor_keys.done, done), (self.tensor_keys.terminated, terminated)):
            if flag.dtype != torch.bool:
                raise TypeError(f"{type(self).__name__}: ('next', {key!r}) must be bool, got {flag.dtype}")
            if flag.shape != reward.shape:
                raise ValueError(f"{type(self).__name__}: ('next', {key!r}) has shape {list(flag.shape)}, "
                                 f"needs that of the reward {list(reward.shape)}")
        return reward, done, terminated
