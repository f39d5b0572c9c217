"""Actor and critic builders from an env's specs.

- Discrete actions (``Categorical`` spec): an MLP to logits, ``torch.distributions.Categorical``.
- Box actions (``Bounded`` spec): an MLP to the mean and a Gaussian around it, as a ``TanhNormal`` squashed
  into the action bounds (``tanh_normal``, default) or an ``IndependentNormal`` (``normal``: the env receives
  the sample as it is; ``normal_clipped``: the env receives it clipped to the box, as SB3 does — see
  :func:`pg_torchrl.envs.make_env`'s ``clip_actions``). The exploration noise is either state-independent (a
  log-std parameter per action dim, ``exploration="gaussian"``) or generalized state-dependent
  (``exploration="gsde"``, :class:`GSDEHead` and :class:`GSDEActor`).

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

from pg_torchrl._checks import check_bool, check_choice, check_int, check_number
from pg_torchrl._sampling import closed_form_sampler

__all__ = ["make_actor", "make_critic", "make_actor_critic", "orthogonal_init_", "PolicyActor", "GSDEHead", "GSDEActor",
           "reset_exploration_noise", "ACTIVATIONS", "INITS", "CONTINUOUS_DISTRIBUTIONS", "EXPLORATIONS"]

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU}
CONTINUOUS_DISTRIBUTIONS = ("tanh_normal", "normal", "normal_clipped")
EXPLORATIONS = ("gaussian", "gsde")  # state-independent log-std | generalized state-dependent exploration
INITS = ("default", "orthogonal")  # PyTorch's default (Kaiming-uniform) | SB3 / CleanRL's orthogonal


@torch.no_grad()
def orthogonal_init_(module: nn.Module, *, output_gain: float, hidden_gain: float = 2**0.5) -> nn.Module:
    """Orthogonal weights and zero biases for every ``nn.Linear`` of ``module``: gain √2 on the hidden
    layers and ``output_gain`` on the last one (SB3 and CleanRL use 0.01 for the policy's output, so that
    the initial policy is near uniform / near its mean, and 1 for the value's). In place; returns it."""
    check_number("output_gain", output_gain, low=0)
    check_number("hidden_gain", hidden_gain, low=0)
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
    tensor directly and samples in closed form (:mod:`pg_torchrl._sampling`; otherwise with TorchRL's own
    ``sample_and_log_prob``), skipping the generic dispatch of ``TensorDictSequential`` (docs/benchmarks.md,
    "The fast paths"); the modules, keys and sampler it uses are looked up once, at the first call. Same keys,
    same values and the same random draws as the stock forward (tested: tests/test_envs.py). ``get_dist`` (the
    losses' call) likewise calls the network on the observation tensor and writes its outputs, then builds the
    distribution as the stock one does. Every other call (deterministic evaluation, a ``tensordict_out``) is
    the stock one."""

    def _plan(self) -> tuple:
        plan = self.__dict__.get("_short_path")
        if plan is None:  # decided once: the modules, their keys and the distribution are fixed at construction
            plan = self.__dict__["_short_path"] = _short_path(self)
        return plan

    def get_dist(self, tensordict: TensorDictBase, tensordict_out: TensorDictBase | None = None, **kwargs):
        plan = self._plan()
        if not plan or tensordict_out is not None or kwargs or self.return_composite or skip_existing():
            return super().get_dist(tensordict, tensordict_out, **kwargs)
        net, in_keys, out_keys, prob = plan[:4]
        out = net(*(tensordict.get(k) for k in in_keys))
        for key, value in zip(out_keys, out if isinstance(out, tuple) else (out,)):
            tensordict.set(key, value)
        return prob.get_dist(tensordict)

    def forward(self, *args, **kwargs):
        plan = self._plan()
        if not plan or len(args) != 1 or kwargs or not isinstance(args[0], TensorDictBase) or skip_existing():
            return super().forward(*args, **kwargs)  # the stock path (dispatch, skip_existing, tensordict_out)
        net, in_keys, out_keys, prob, sampler, dist_keys, sample_key, log_prob_key = plan
        if (interaction_type() or prob.default_interaction_type) is not InteractionType.RANDOM \
                or not prob.return_log_prob:
            return super().forward(*args, **kwargs)
        tensordict = args[0]
        out = net(*(tensordict.get(k) for k in in_keys))
        out = out if isinstance(out, tuple) else (out,)
        for key, value in zip(out_keys, out):
            tensordict.set(key, value)
        if sampler is not None and not torch.is_grad_enabled():  # its arguments in the distribution's key order
            sample, log_prob = sampler(*(out if dist_keys == out_keys else (tensordict.get(k) for k in dist_keys)))
        else:
            dist = prob.get_dist(tensordict)
            sample, log_prob = sample_and_log_prob(dist, torch.Size(), reparameterize=dist.has_rsample)
        tensordict.set(sample_key, sample)
        tensordict.set(log_prob_key, log_prob)
        return tensordict


def _short_path(actor: PolicyActor) -> tuple:
    """What :meth:`PolicyActor.forward`'s short path uses — the network, its in / out keys, the distribution
    module, its closed-form sampler (or None), the keys it reads, the sample and log-prob keys — or ``()``
    when the actor is not a plain (``TensorDictModule``, distribution) pair (then every call is the stock one)."""
    if len(actor.module) != 2:
        return ()
    params, prob = actor.module[0], actor.module[-1]
    if type(params) is not TensorDictModule or not isinstance(params.in_keys, list):
        return ()
    return (params.module, tuple(params.in_keys), tuple(params.out_keys), prob, closed_form_sampler(prob),
            tuple(prob.in_keys), prob.dist_sample_keys[0], prob.log_prob_key)


class GSDEHead(nn.Module):
    """Generalized state-dependent exploration (gSDE; Raffin, Kober & Stulp 2021), SB3's form.

    With features ``z = f(s)`` (the policy's last hidden layer, ``trunk``), the mean ``μ = W_μ z + b``
    (``mean``) and a log-std matrix ``log σ ∈ ℝ^{d_z × d_a}`` (``log_std``, every entry ``init_log_std``):

    - exploring, the action is ``a = μ(s) + ε(s)`` with ``ε(s) = z(s)ᵀ E`` and one noise matrix
      ``E_{ij} ~ N(0, σ_{ij}²)`` per env, held for ``sample_freq`` steps (``-1``: until :meth:`reset_noise`,
      which the trainer calls at the start of every rollout, as SB3);
    - given ``s``, ``a`` is Gaussian over the draws of ``E``: ``a ~ N(μ(s), diag(v(s)))`` with
      ``v_j(s) = Σ_i z_i(s)² σ_{ij}² + 10⁻⁶`` — the distribution whose log-probability and entropy the losses
      use (``forward`` returns ``(μ, √v)``).

    ``z`` enters the variance and the noise detached (SB3's ``learn_features=False``): the std is learned
    through ``log σ`` alone, the features through the mean. ``forward`` is the stock ``(loc, scale)``
    interface; :meth:`explore` also returns the action drawn with the held noise.
    """

    epsilon = 1e-6

    def __init__(self, trunk: nn.Module, mean: nn.Linear, init_log_std: float = 0.0, sample_freq: int = -1):
        super().__init__()
        check_number("init_log_std", init_log_std)
        if sample_freq != -1:
            check_int("sample_freq (-1: once per rollout)", sample_freq, low=1)
        self.trunk, self.mean = trunk, mean
        self.log_std = nn.Parameter(torch.full((mean.in_features, mean.out_features), float(init_log_std)))
        self.sample_freq = sample_freq
        self.reset_noise()

    def reset_noise(self) -> None:
        """Draw fresh noise matrices at the next exploring step (and count ``sample_freq`` from there)."""
        self._noise: torch.Tensor | None = None  # [*B, d_z, d_a]; not state: drawn anew from the torch RNG
        self._steps = 0

    def _scale(self, z: torch.Tensor) -> torch.Tensor:
        variance = z.detach().pow(2) @ self.log_std.exp().pow(2)  # v_j = Σ_i z_i² σ_ij²
        return (variance + self.epsilon).sqrt()

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.trunk(obs)
        return self.mean(z), self._scale(z)

    def explore(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(μ, √v, a = μ + zᵀE)`` with the held noise ``E``, drawn anew every ``sample_freq`` calls."""
        z = self.trunk(obs)
        loc, scale = self.mean(z), self._scale(z)
        shape = (*z.shape[:-1], *self.log_std.shape)
        resample = self.sample_freq > 0 and self._steps % self.sample_freq == 0
        if self._noise is None or self._noise.shape != shape or resample:
            std = self.log_std.detach().exp()
            self._noise = torch.randn(shape, dtype=std.dtype, device=std.device) * std  # E_ij ~ N(0, σ_ij²)
        self._steps += 1
        noise = (z.detach().unsqueeze(-2) @ self._noise).squeeze(-2)  # ε_j = Σ_i z_i E_ij
        return loc, scale, loc + noise


class GSDEActor(ProbabilisticActor):
    """A ``ProbabilisticActor`` over a :class:`GSDEHead`: its distribution is ``IndependentNormal(μ, √v)``
    (the stock path: ``get_dist`` in the losses, deterministic evaluation → ``μ``), and when sampling
    (``ExplorationType.RANDOM``, the collector) the action is the head's ``μ + zᵀE`` with the held noise,
    written with its log-probability under that distribution."""

    def forward(self, *args, **kwargs):
        params_module, prob = self.module[0], self.module[-1]
        kind = interaction_type() or prob.default_interaction_type
        if kind is not InteractionType.RANDOM or len(args) != 1 or kwargs or not isinstance(args[0], TensorDictBase):
            return super().forward(*args, **kwargs)
        tensordict = args[0]
        loc, scale, action = params_module.module.explore(tensordict.get(params_module.in_keys[0]))
        tensordict.set("loc", loc)
        tensordict.set("scale", scale)
        tensordict.set(prob.dist_sample_keys[0], action)
        tensordict.set(prob.log_prob_key, prob.get_dist(tensordict).log_prob(action))
        return tensordict


def reset_exploration_noise(actor: nn.Module) -> None:
    """Start a rollout: every :class:`GSDEHead` in ``actor`` draws new noise at its next step (other actors:
    nothing to do)."""
    for module in actor.modules():
        if isinstance(module, GSDEHead):
            module.reset_noise()


def _activation(activation: str) -> type[nn.Module]:
    return ACTIVATIONS[check_choice("activation", activation, sorted(ACTIVATIONS))]


def _check_mlp(hidden_sizes: Sequence[int], activation: str) -> None:
    """Hidden sizes: a sequence (possibly empty) of integers >= 1; activation: a name in ACTIVATIONS."""
    if isinstance(hidden_sizes, (str, bytes)) or not isinstance(hidden_sizes, Sequence):
        raise ValueError(f"hidden_sizes must be a sequence of integers >= 1, got {hidden_sizes!r}")
    for i, size in enumerate(hidden_sizes):
        check_int(f"hidden_sizes[{i}]", size, low=1)
    _activation(activation)


def _check_policy(continuous_distribution: str, init_log_std: float, exploration: str, sde_sample_freq: int):
    check_choice("continuous_distribution", continuous_distribution, CONTINUOUS_DISTRIBUTIONS)
    check_number("init_log_std", init_log_std)
    check_choice("exploration", exploration, EXPLORATIONS)
    if sde_sample_freq != -1:
        check_int("sde_sample_freq (-1: once per rollout)", sde_sample_freq, low=1)


def _mlp(in_features: int, out_features: int, hidden_sizes: Sequence[int], activation: str) -> MLP:
    return MLP(
        in_features=in_features,
        out_features=out_features,
        num_cells=list(hidden_sizes),
        activation_class=_activation(activation),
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
    exploration: str = "gaussian",
    sde_sample_freq: int = -1,
) -> ProbabilisticActor:
    """A policy for ``env``'s action spec (``Categorical`` or ``Bounded``), reading ``"observation"``.
    ``exploration="gsde"`` (Box actions, ``normal`` or ``normal_clipped``): a :class:`GSDEActor` whose noise
    is drawn anew every ``sde_sample_freq`` steps (``-1``: once per rollout). Every argument is checked: a
    bad one raises a ``ValueError`` naming it."""
    _check_mlp(hidden_sizes, activation)
    _check_policy(continuous_distribution, init_log_std, exploration, sde_sample_freq)
    return _actor(env, _obs_dim(env), "observation", hidden_sizes, activation, continuous_distribution, init_log_std,
                  exploration, sde_sample_freq)


def _actor(env, in_features, in_key, hidden_sizes, activation, continuous_distribution, init_log_std,
           exploration="gaussian", sde_sample_freq=-1):
    spec = env.action_spec
    if isinstance(spec, CategoricalSpec):
        if exploration != "gaussian":
            raise ValueError(f"exploration={exploration!r} needs Box actions; {type(spec).__name__} actions "
                             "explore by sampling their Categorical")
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
        low, high = spec.space.low[0], spec.space.high[0]
        if continuous_distribution == "tanh_normal":
            dist_class, dist_kwargs = TanhNormal, {"low": low, "high": high, "tanh_loc": False}
        else:  # normal | normal_clipped: the same policy; the env wrapper clips (or not) what reaches the env
            dist_class, dist_kwargs = IndependentNormal, {"tanh_loc": False}
        actor_class = PolicyActor
        if exploration == "gsde":
            if continuous_distribution == "tanh_normal":
                raise ValueError("exploration='gsde' needs continuous_distribution 'normal' or 'normal_clipped' "
                                 "(its actions are μ + zᵀE, unsquashed)")
            if hidden_sizes:
                trunk = MLP(in_features=in_features, out_features=int(hidden_sizes[-1]),
                            num_cells=list(hidden_sizes[:-1]), activation_class=_activation(activation),
                            activate_last_layer=True)
                width = int(hidden_sizes[-1])
            else:  # no hidden layer (model.hidden_sizes: []): the features are the input
                trunk, width = nn.Identity(), in_features
            head = GSDEHead(trunk, nn.Linear(width, action_dim), init_log_std, sde_sample_freq)
            actor_class = GSDEActor
        else:
            head = _GaussianHead(_mlp(in_features, action_dim, hidden_sizes, activation), action_dim, init_log_std)
        module = TensorDictModule(head, in_keys=[in_key], out_keys=["loc", "scale"])
        return actor_class(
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
    _check_mlp(hidden_sizes, activation)
    return ValueOperator(_mlp(_obs_dim(env), 1, hidden_sizes, activation), in_keys=["observation"])


def make_actor_critic(
    env: EnvBase,
    *,
    shared: bool = False,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    continuous_distribution: str = "tanh_normal",
    init_log_std: float = 0.0,
    exploration: str = "gaussian",
    sde_sample_freq: int = -1,
):
    """``(actor, critic)``: separate MLPs, or with ``shared=True`` one trunk (the hidden layers, writing
    ``"hidden"``) under a linear policy head and a linear value head — TorchRL's ``ActorValueOperator``.
    Shared parameters appear in both modules' ``parameters()``."""
    check_bool("shared", shared)
    _check_mlp(hidden_sizes, activation)
    _check_policy(continuous_distribution, init_log_std, exploration, sde_sample_freq)
    if not shared:
        return (
            make_actor(env, hidden_sizes=hidden_sizes, activation=activation,
                       continuous_distribution=continuous_distribution, init_log_std=init_log_std,
                       exploration=exploration, sde_sample_freq=sde_sample_freq),
            make_critic(env, hidden_sizes=hidden_sizes, activation=activation),
        )
    if not hidden_sizes:
        raise ValueError("a shared trunk needs at least one hidden layer (model.hidden_sizes)")
    if exploration == "gsde":  # the policy operator of ActorValueOperator would sample past GSDEActor's noise
        raise ValueError("exploration='gsde' needs separate actor and critic networks (shared=False)")
    width = int(hidden_sizes[-1])
    trunk_net = MLP(in_features=_obs_dim(env), out_features=width, num_cells=list(hidden_sizes[:-1]),
                    activation_class=ACTIVATIONS[activation], activate_last_layer=True)
    trunk = TensorDictModule(trunk_net, in_keys=["observation"], out_keys=["hidden"])
    policy = _actor(env, width, "hidden", (), activation, continuous_distribution, init_log_std, exploration,
                    sde_sample_freq)
    value = ValueOperator(nn.Linear(width, 1), in_keys=["hidden"])
    both = ActorValueOperator(trunk, policy, value)
    return both.get_policy_operator(), both.get_value_operator()
