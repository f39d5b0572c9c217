"""Actor and critic builders from an env's specs.

- Discrete actions (``Categorical`` spec): an MLP to logits, ``torch.distributions.Categorical``.
- Box actions (``Bounded`` spec): an MLP to the mean, a state-independent log-std parameter, and either
  a ``TanhNormal`` squashed into the action bounds (default) or an ``IndependentNormal``.

Actors are TorchRL ``ProbabilisticActor``s that write ``"action"`` and ``"action_log_prob"``; critics
are ``ValueOperator``s that write ``"state_value"``.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, TensorDictModule, interaction_type, skip_existing
from torchrl.data import Bounded, Categorical as CategoricalSpec
from torchrl.envs import EnvBase
from torchrl.modules import MLP, ActorValueOperator, IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.modules.distributions.utils import sample_and_log_prob

__all__ = ["make_actor", "make_critic", "make_actor_critic", "orthogonal_init_", "PolicyActor", "ACTIVATIONS", "INITS"]

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
CONTINUOUS_DISTRIBUTIONS = ("tanh_normal", "normal")
INITS = ("default", "orthogonal")  # PyTorch's default (Kaiming-uniform) | SB3 / CleanRL's orthogonal


@torch.no_grad()
def orthogonal_init_(module: nn.Module, *, output_gain: float, hidden_gain: float = 2**0.5) -> nn.Module:
    """Orthogonal weights and zero biases for every ``nn.Linear`` of ``module``: gain √2 on the hidden
    layers and ``output_gain`` on the last one (SB3 and CleanRL use 0.01 for the policy's output, so that
    the initial policy is near uniform / near its mean, and 1 for the value's). In place; returns it."""
    linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
    for i, layer in enumerate(linears):
        nn.init.orthogonal_(layer.weight, gain=output_gain if i == len(linears) - 1 else hidden_gain)
        nn.init.zeros_(layer.bias)
    return module


class _GaussianHead(nn.Module):
    """``(loc, scale)`` with ``loc = net(s)`` and ``scale = exp(log_std)``, one log-std per action dim."""

    def __init__(self, net: nn.Module, action_dim: int, init_log_std: float = 0.0):
        super().__init__()
        self.net = net
        self.log_std = nn.Parameter(torch.full((action_dim,), float(init_log_std)))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc = self.net(obs)
        return loc, self.log_std.exp().expand_as(loc)


class PolicyActor(ProbabilisticActor):
    """A ``ProbabilisticActor`` (observation → distribution parameters → sampled action and its
    log-probability) whose forward takes a short path in the collector's case: sampling
    (``ExplorationType.RANDOM``) with no ``tensordict_out``. There it calls the network on the observation
    tensor directly and samples with TorchRL's own ``sample_and_log_prob``, skipping the generic
    dispatch of ``TensorDictSequential`` (docs/benchmarks.md, "The fast paths"). Same keys, same values and
    the same random draws as the stock forward (tested: tests/test_envs.py); every other
    call (deterministic evaluation, ``get_dist`` in the losses) is the stock one."""

    def forward(self, *args, **kwargs):
        params_module, prob = self.module[0], self.module[-1]
        kind = interaction_type() or prob.default_interaction_type
        plain = (len(args) == 1 and not kwargs and isinstance(args[0], TensorDictBase) and len(self.module) == 2
                 and type(params_module) is TensorDictModule and isinstance(params_module.in_keys, list)
                 and not skip_existing())
        if not plain or kind is not InteractionType.RANDOM or not prob.return_log_prob:
            return super().forward(*args, **kwargs)  # the stock path (dispatch, skip_existing, tensordict_out)
        tensordict = args[0]
        out = params_module.module(*(tensordict.get(k) for k in params_module.in_keys))
        for key, value in zip(params_module.out_keys, out if isinstance(out, tuple) else (out,)):
            tensordict.set(key, value)
        dist = prob.get_dist(tensordict)
        sample, log_prob = sample_and_log_prob(dist, torch.Size(), reparameterize=dist.has_rsample)
        tensordict.set(prob.dist_sample_keys[0], sample)
        tensordict.set(prob.log_prob_key, log_prob)
        return tensordict


def _mlp(in_features: int, out_features: int, hidden_sizes: Sequence[int], activation: str) -> MLP:
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    return MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(hidden_sizes),
        activation_class=ACTIVATIONS[activation],
    )


def _obs_dim(env: EnvBase) -> int:
    spec = env.observation_spec["observation"]
    if len(spec.shape) - env.batch_dims != 1:
        raise ValueError(f"observation must be a flat vector, got spec shape {tuple(spec.shape)}")
    return int(spec.shape[-1])


def make_actor(
    env: EnvBase,
    *,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    continuous_distribution: str = "tanh_normal",
    init_log_std: float = 0.0,
) -> ProbabilisticActor:
    """A policy for ``env``'s action spec (``Categorical`` or ``Bounded``), reading ``"observation"``."""
    return _actor(env, _obs_dim(env), "observation", hidden_sizes, activation, continuous_distribution, init_log_std)


def _actor(env, in_features, in_key, hidden_sizes, activation, continuous_distribution, init_log_std):
    spec = env.action_spec
    if isinstance(spec, CategoricalSpec):
        net = _mlp(in_features, int(spec.n), hidden_sizes, activation)
        module = TensorDictModule(net, in_keys=[in_key], out_keys=["logits"])
        return PolicyActor(
            module,
            in_keys=["logits"],
            spec=env.full_action_spec,
            distribution_class=torch.distributions.Categorical,
            return_log_prob=True,
            default_interaction_type=InteractionType.RANDOM,
        )
    if isinstance(spec, Bounded):
        action_dim = int(spec.shape[-1])
        head = _GaussianHead(_mlp(in_features, action_dim, hidden_sizes, activation), action_dim, init_log_std)
        module = TensorDictModule(head, in_keys=[in_key], out_keys=["loc", "scale"])
        low, high = spec.space.low[0], spec.space.high[0]
        if continuous_distribution == "tanh_normal":
            dist_class, dist_kwargs = TanhNormal, {"low": low, "high": high, "tanh_loc": False}
        elif continuous_distribution == "normal":
            dist_class, dist_kwargs = IndependentNormal, {"tanh_loc": False}
        else:
            raise ValueError(
                f"continuous_distribution must be 'tanh_normal' or 'normal', got {continuous_distribution!r}"
            )
        return PolicyActor(
            module,
            in_keys=["loc", "scale"],
            spec=env.full_action_spec,
            distribution_class=dist_class,
            distribution_kwargs=dist_kwargs,
            return_log_prob=True,
            default_interaction_type=InteractionType.RANDOM,
        )
    raise ValueError(
        f"action spec {type(spec).__name__} is not supported: the policies serve discrete (Categorical) "
        "and bounded continuous (Bounded) actions"
    )


def make_critic(env: EnvBase, *, hidden_sizes: Sequence[int] = (64, 64), activation: str = "tanh") -> ValueOperator:
    """``V_φ(s)``: an MLP from ``"observation"`` to ``"state_value"`` ``[*B, 1]``."""
    return ValueOperator(_mlp(_obs_dim(env), 1, hidden_sizes, activation), in_keys=["observation"])


def make_actor_critic(
    env: EnvBase,
    *,
    shared: bool = False,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    continuous_distribution: str = "tanh_normal",
    init_log_std: float = 0.0,
):
    """``(actor, critic)``: separate MLPs, or with ``shared=True`` one trunk (the hidden layers, writing
    ``"hidden"``) under a linear policy head and a linear value head — TorchRL's ``ActorValueOperator``.
    Shared parameters appear in both modules' ``parameters()``."""
    if not shared:
        return (
            make_actor(env, hidden_sizes=hidden_sizes, activation=activation,
                       continuous_distribution=continuous_distribution, init_log_std=init_log_std),
            make_critic(env, hidden_sizes=hidden_sizes, activation=activation),
        )
    if not hidden_sizes:
        raise ValueError("a shared trunk needs at least one hidden layer (model.hidden_sizes)")
    width = int(hidden_sizes[-1])
    trunk_net = MLP(in_features=_obs_dim(env), out_features=width, num_cells=list(hidden_sizes[:-1]),
                    activation_class=ACTIVATIONS[activation], activate_last_layer=True)
    trunk = TensorDictModule(trunk_net, in_keys=["observation"], out_keys=["hidden"])
    policy = _actor(env, width, "hidden", (), activation, continuous_distribution, init_log_std)
    value = ValueOperator(nn.Linear(width, 1), in_keys=["hidden"])
    both = ActorValueOperator(trunk, policy, value)
    return both.get_policy_operator(), both.get_value_operator()
