"""An MDP whose J(θ) and ∇J are exact: the reference the gradient test (:mod:`pg_torchrl.testing.gradient`)
compares a loss's gradient estimate with.

    (1) J(θ) = E[Σ_{t<H} γᵗ r(sₜ, aₜ)],  s₀ ~ ρ, aₜ ~ πθ(·|sₜ), sₜ₊₁ ~ P(·|sₜ, aₜ)     every episode lasts H steps
    (2) d₀ = ρ,  dₜ₊₁(s') = Σ_{s,a} dₜ(s) πθ(a|s) P(s'|s, a)                        state distribution at step t
    (3) J(θ) = Σ_{t<H} γᵗ Σ_{s,a} dₜ(s) πθ(a|s) r(s, a)                              exact, differentiable in θ

Only torch, tensordict and torchrl are imported.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import Tensor, nn
from torch.distributions import Categorical
from torchrl.modules import ProbabilisticActor, ValueOperator

__all__ = ["TabularMDP"]

class TabularMDP:
    """A finite MDP with a fixed horizon: every episode lasts exactly ``horizon`` steps and its last step is
    a termination. ``J(θ)`` (eq. 1) and ``∇θJ`` are computed exactly by dynamic programming (eq. 2, 3).

    Args:
        transition: ``[S, A, S]``, ``transition[s, a, s'] = P(s'|s, a)``; each ``transition[s, a]`` sums to 1.
        reward: ``[S, A]``, ``r(s, a)``.
        initial: ``[S]``, the initial-state distribution ρ.
        horizon: ``H ≥ 1``, the length of every episode.
        gamma: γ in ``[0, 1]`` of the objective (1).

    The tensors are kept (as float64) under the attributes of those names. Observations are one-hot
    ``[S]`` float vectors under ``"observation"``; actions are indices.

    Examples:
        >>> mdp = TabularMDP.random(n_states=3, n_actions=2, horizon=4, gamma=0.9, seed=0)
        >>> actor = mdp.actor()
        >>> batch = mdp.sample(actor, episodes=8, seed=0)
        >>> batch.batch_size, batch["next", "reward"].shape
        (torch.Size([8, 4]), torch.Size([8, 4, 1]))
        >>> [g.shape for g in mdp.exact_gradient(actor)]
        [torch.Size([2, 3])]
    """

    def __init__(self, transition: Tensor, reward: Tensor, initial: Tensor, horizon: int, gamma: float):
        self.transition, self.reward, self.initial = _checked(transition, reward, initial, horizon, gamma)
        self.horizon, self.gamma = horizon, float(gamma)

    @classmethod
    def random(cls, n_states: int = 4, n_actions: int = 3, horizon: int = 5, gamma: float = 0.9,
               seed: int = 0) -> TabularMDP:
        """Transitions and ρ drawn from a flat Dirichlet, rewards from N(0, 1), all from ``seed``."""
        g = torch.Generator().manual_seed(seed)

        def dirichlet(*shape):
            x = -torch.rand(*shape, generator=g, dtype=torch.float64).log()
            return x / x.sum(-1, keepdim=True)

        return cls(dirichlet(n_states, n_actions, n_states),
                   torch.randn(n_states, n_actions, generator=g, dtype=torch.float64),
                   dirichlet(n_states), horizon, gamma)

    @property
    def n_states(self) -> int:
        return self.transition.shape[0]

    @property
    def n_actions(self) -> int:
        return self.transition.shape[1]

    def actor(self, *, seed: int = 0, scale: float = 1.0) -> ProbabilisticActor:
        """A tabular softmax policy: ``logits = W·onehot(s)``, ``W`` ``[A, S]`` drawn ``scale·N(0, 1)`` from
        ``seed`` (``scale=0``: uniform). A ``ProbabilisticActor`` over a ``Categorical``, writing
        ``"logits"``, ``"action"`` and ``"action_log_prob"``."""
        net = nn.Linear(self.n_states, self.n_actions, bias=False)
        g = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            net.weight.copy_(scale * torch.randn(self.n_actions, self.n_states, generator=g))
        return ProbabilisticActor(TensorDictModule(net, ["observation"], ["logits"]), in_keys=["logits"],
                                  distribution_class=Categorical, return_log_prob=True)

    def critic(self, *, seed: int = 1, scale: float = 1.0) -> ValueOperator:
        """A tabular ``V(s) = w·onehot(s)`` writing ``"state_value"``, ``w`` drawn ``scale·N(0, 1)`` from ``seed``:
        an arbitrary state-dependent baseline."""
        net = nn.Linear(self.n_states, 1, bias=False)
        g = torch.Generator().manual_seed(seed)
        with torch.no_grad():
            net.weight.copy_(scale * torch.randn(1, self.n_states, generator=g))
        return ValueOperator(net, in_keys=["observation"])

    def _policy(self, actor) -> Tensor:
        """``π(a|s)`` for every state, ``[S, A]`` float64, differentiable in the actor's parameters."""
        obs = torch.eye(self.n_states, dtype=torch.get_default_dtype())
        dist = actor.get_dist(TensorDict({"observation": obs}, [self.n_states]))
        probs = getattr(dist, "probs", None)
        if probs is None or probs.shape != (self.n_states, self.n_actions):
            raise ValueError(
                f"the actor must map a one-hot observation [S] = [{self.n_states}] to a categorical distribution "
                f"over A = {self.n_actions} actions (probs [S, A]); got {type(dist).__name__} with probs "
                f"{None if probs is None else list(probs.shape)}"
            )
        return probs.to(torch.float64)

    def objective(self, actor) -> Tensor:
        """``J(θ)`` by eq. (2)-(3): a 0-dim float64 tensor, differentiable in the actor's parameters."""
        pi = self._policy(actor)
        r_pi = (pi * self.reward).sum(-1)  # E_a[r(s, a)], [S]
        p_pi = torch.einsum("sa,sat->st", pi, self.transition)  # P_π(s'|s), [S, S]
        d, J = self.initial, pi.new_zeros(())
        for t in range(self.horizon):
            J = J + self.gamma**t * (d @ r_pi)  # eq. (3)
            d = d @ p_pi  # eq. (2)
        return J

    def exact_gradient(self, actor) -> list[Tensor]:
        """``∇θJ``, one tensor per ``actor.parameters()`` (zeros for those that do not require grad)."""
        params = list(actor.parameters())
        trainable = [p for p in params if p.requires_grad]
        grads = iter(torch.autograd.grad(self.objective(actor), trainable, allow_unused=True))
        out = []
        for p in params:
            g = next(grads) if p.requires_grad else None
            out.append(torch.zeros_like(p) if g is None else g.to(p.dtype))
        return out

    @torch.no_grad()
    def sample(self, actor, episodes: int, *, seed: int) -> TensorDict:
        """``episodes`` episodes of the actor, a TensorDict ``[E, H]`` with TorchRL's keys: ``"observation"``
        ``[E, H, S]``, ``"action"`` ``[E, H]``, the actor's out keys (``"logits"``), ``"action_log_prob"``
        ``[E, H]``, and under ``"next"``: ``"observation"``, ``"reward"``, ``"done"``, ``"terminated"``,
        ``"truncated"`` ``[E, H, 1]`` (done and terminated at the last step only; never truncated).

        Vectorized over episodes (a loop over the H steps only). Draws from a ``torch.Generator`` seeded with
        ``seed``: the global RNG is not used, and the same seed gives the same batch."""
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
        g = torch.Generator().manual_seed(seed)
        E, H, S = episodes, self.horizon, self.n_states
        pi_cdf = self._policy(actor).cumsum(-1)
        p_cdf = self.transition.cumsum(-1)

        def draw(cdf: Tensor) -> Tensor:  # one index per row of a [E, K] CDF, by inversion
            u = torch.rand(cdf.shape[0], 1, generator=g, dtype=cdf.dtype)
            return (cdf < u).sum(-1).clamp_max(cdf.shape[-1] - 1)

        state = draw(self.initial.cumsum(-1).expand(E, S))
        states, actions = [], []
        for _ in range(H):
            action = draw(pi_cdf[state])
            states.append(state)
            actions.append(action)
            state = draw(p_cdf[state, action])
        states.append(state)
        s = torch.stack(states, 1)  # [E, H + 1]
        a = torch.stack(actions, 1)  # [E, H]
        obs = nn.functional.one_hot(s, S).to(torch.get_default_dtype())
        last = torch.zeros(E, H, 1, dtype=torch.bool)
        last[:, -1] = True
        td = TensorDict({
            "observation": obs[:, :-1],
            "next": {"observation": obs[:, 1:], "reward": self.reward[s[:, :-1], a].unsqueeze(-1).to(obs.dtype),
                     "done": last, "terminated": last.clone(), "truncated": torch.zeros_like(last)},
        }, [E, H])
        dist = actor.get_dist(td)  # writes the distribution's parameters ("logits"), as a collector stores them
        action = nn.functional.one_hot(a, self.n_actions) if dist.event_shape == (self.n_actions,) else a
        td.set("action", action)
        td.set(getattr(actor, "log_prob_key", "action_log_prob"), dist.log_prob(action))
        return td


def _checked(transition, reward, initial, horizon: int, gamma: float) -> tuple[Tensor, Tensor, Tensor]:
    """The MDP's tensors as float64, after checking their shapes, that they are distributions where they must
    be, and ``horizon`` and ``gamma``."""
    transition = torch.as_tensor(transition, dtype=torch.float64)
    reward = torch.as_tensor(reward, dtype=torch.float64)
    initial = torch.as_tensor(initial, dtype=torch.float64)
    if transition.ndim != 3 or transition.shape[0] != transition.shape[2]:
        raise ValueError(f"transition must have shape [S, A, S], got {list(transition.shape)}")
    S, A = transition.shape[:2]
    if reward.shape != (S, A):
        raise ValueError(f"reward must have shape [S, A] = {[S, A]}, got {list(reward.shape)}")
    if initial.shape != (S,):
        raise ValueError(f"initial must have shape [S] = {[S]}, got {list(initial.shape)}")
    if not torch.isfinite(reward).all():
        raise ValueError("reward must be finite")
    _check_distribution("transition[s, a]", transition)
    _check_distribution("initial", initial)
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"horizon must be an integer >= 1, got {horizon!r}")
    if not 0.0 <= float(gamma) <= 1.0:
        raise ValueError(f"gamma must lie in [0, 1], got {gamma}")
    return transition, reward, initial


def _check_distribution(name: str, p: Tensor) -> None:
    if (p < 0).any() or not torch.isfinite(p).all():
        raise ValueError(f"{name} must be a probability distribution: it has negative or non-finite entries")
    total = p.sum(-1)
    bad = (total - 1).abs() > 1e-6
    if bad.any():
        idx = [int(i) for i in bad.nonzero()[0]]
        raise ValueError(f"{name} must sum to 1 over the last dim; at index {idx} it sums to "
                         f"{float(total[tuple(idx)]):.6g}")
