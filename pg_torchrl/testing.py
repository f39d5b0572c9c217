"""Test tools for policy-gradient losses and estimators: an MDP whose J(θ) and ∇J are exact, a statistical
test that a loss's gradient is unbiased for ∇J, and a contract check of a ``LossModule``.

Key equations (numbered as referenced below):

    (1) J(θ) = E[Σ_{t<H} γᵗ r(sₜ, aₜ)],  s₀ ~ ρ, aₜ ~ πθ(·|sₜ), sₜ₊₁ ~ P(·|sₜ, aₜ)     every episode lasts H steps
    (2) d₀ = ρ,  dₜ₊₁(s') = Σ_{s,a} dₜ(s) πθ(a|s) P(s'|s, a)                        state distribution at step t
    (3) J(θ) = Σ_{t<H} γᵗ Σ_{s,a} dₜ(s) πθ(a|s) r(s, a)                              exact, differentiable in θ
    (4) ĝ = −H ∇θ L(θ)     the ∇J estimate of a loss L that is a mean over the E·H transitions of E episodes
    (5) tᵢ = (ḡᵢ − ∇Jᵢ) / (sᵢ / √B),  ḡ, s the mean and std of ĝ over B independent batches;
        reject when minᵢ pᵢ < α / P  (two-sided Student-t p-values, B − 1 dof; Bonferroni over P coordinates)

Only torch, tensordict and torchrl are imported: the tools serve any TorchRL loss, ours or not.
See docs/testing.md for what each check proves and the measured power and false-alarm rate of (5).
"""
from __future__ import annotations

import contextlib
import copy
import dataclasses
import math

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import Tensor, nn
from torch.distributions import Categorical
from torchrl.modules import ProbabilisticActor, ValueOperator

__all__ = ["TabularMDP", "GradientComparison", "assert_unbiased_gradient", "check_loss_contract"]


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

    Example:
        >>> mdp = TabularMDP.random(n_states=3, n_actions=2, horizon=4, gamma=0.9, seed=0)
        >>> actor = mdp.actor()
        >>> batch = mdp.sample(actor, episodes=8, seed=0)
        >>> batch.batch_size, batch["next", "reward"].shape
        (torch.Size([8, 4]), torch.Size([8, 4, 1]))
        >>> [g.shape for g in mdp.exact_gradient(actor)]
        [torch.Size([2, 3])]
    """

    def __init__(self, transition: Tensor, reward: Tensor, initial: Tensor, horizon: int, gamma: float):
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
        self.transition, self.reward, self.initial = transition, reward, initial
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


def _check_distribution(name: str, p: Tensor) -> None:
    if (p < 0).any() or not torch.isfinite(p).all():
        raise ValueError(f"{name} must be a probability distribution: it has negative or non-finite entries")
    total = p.sum(-1)
    bad = (total - 1).abs() > 1e-6
    if bad.any():
        idx = [int(i) for i in bad.nonzero()[0]]
        raise ValueError(f"{name} must sum to 1 over the last dim; at index {idx} it sums to "
                         f"{float(total[tuple(idx)]):.6g}")


# ---- assert_unbiased_gradient ---------------------------------------------------------------------------
def _betainc(a: float, b: float, x: float) -> float:
    """The regularized incomplete beta function I_x(a, b) (continued fraction, Numerical Recipes §6.4)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    if x > (a + 1) / (a + b + 2):
        return 1.0 - _betainc(b, a, 1.0 - x)
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x))
    tiny = 1e-300
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 500):
        for num in (m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
                    -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1))):
            d = 1.0 + num * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + num / c
            c = c if abs(c) > tiny else tiny
            h *= c * d
        if abs(c * d - 1.0) < 1e-15:
            break
    return front * h / a


def t_test_p_value(t: float, dof: int) -> float:
    """Two-sided p-value ``P(|T| > |t|)`` of Student's t with ``dof`` degrees of freedom: ``I_{ν/(ν+t²)}(ν/2, ½)``."""
    if math.isinf(t):
        return 0.0
    return _betainc(dof / 2, 0.5, dof / (dof + t * t))


@dataclasses.dataclass(frozen=True)
class GradientComparison:
    """What :func:`assert_unbiased_gradient` measured, one entry per actor parameter coordinate (flattened in
    ``actor.parameters()`` order)."""

    names: list[str]  # "module.0.module.weight[2, 1]"
    estimate: Tensor  # ḡ, the mean of ĝ = −H ∇L over the batches (eq. 4)
    stderr: Tensor  # s / √B
    exact: Tensor  # ∇J
    p_values: Tensor  # eq. (5)
    threshold: float  # α / P
    batches: int
    episodes: int

    @property
    def worst(self) -> int:
        return int(self.p_values.argmin())

    def describe(self, i: int | None = None) -> str:
        i = self.worst if i is None else i
        return (f"{self.names[i]}: estimate {self.estimate[i]:.5g} ± {self.stderr[i]:.3g} (standard error), "
                f"exact {self.exact[i]:.5g}, p = {self.p_values[i]:.3g}")


def _coordinate_names(named_params: list[tuple[str, Tensor]]) -> list[str]:
    names = []
    for name, p in named_params:
        for idx in range(p.numel()):
            pos = list(torch.unravel_index(torch.tensor(idx), p.shape)) if p.ndim else []
            names.append(f"{name}[{', '.join(str(int(j)) for j in pos)}]" if pos else name)
    return names


def _policy_term(out: TensorDictBase) -> str:
    """``loss_objective`` (ours, TorchRL's A2C and PPO) or ``loss_actor`` (TorchRL's REINFORCE)."""
    for key in ("loss_objective", "loss_actor"):
        if key in out:
            return key
    raise KeyError(f"the loss returned no 'loss_objective' or 'loss_actor' (it has {sorted(out.keys())}); "
                   "pass objective_key=")


@contextlib.contextmanager
def _one_thread():
    """Tiny tensors: intra-op threads only add synchronization (30× slower measured with 2 threads on 2 busy
    cores). The caller's setting is restored."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def assert_unbiased_gradient(loss, mdp: TabularMDP, actor, *, batches: int = 200, episodes: int = 2000,
                             alpha: float = 1e-3, seed: int = 0, objective_key: str | None = None
                             ) -> GradientComparison:
    """Assert that the policy term of ``loss`` is, in expectation, the gradient of the exact objective.

    On ``batches`` fresh batches of ``episodes`` episodes of ``actor`` in ``mdp`` (:meth:`TabularMDP.sample`,
    seeds ``seed·batches + b``), it runs the loss's value estimator (the one set by
    ``loss.make_value_estimator(...)``, ``loss._value_estimator``; none set: the loss gets the raw batch
    and must compute its advantage itself) on the ``[E, H]`` batch, then the loss on that batch, and takes
    ``ĝ = −H ∇θ loss_objective`` (eq. 4): our losses, like TorchRL's, are means over the E·H transitions,
    so with every episode H steps long ``−H ∇L`` is the mean over episodes of ``Σₜ ∇log π(aₜ|sₜ) Âₜ``,
    the REINFORCE form of ∇J. Each coordinate of the mean ``ḡ`` is compared with the exact ∇J of
    :meth:`TabularMDP.exact_gradient` by a t-test over the batches, Bonferroni-corrected over the P
    coordinates (eq. 5; the first step of Holm's procedure, so the two reach the same verdict).

    Raises ``AssertionError`` naming the worst coordinate (parameter name and index), its estimate ± standard
    error and the exact value. A coordinate whose estimate does not vary (standard error 0) fails when it
    differs from the exact value by more than ``1e-5·(1 + max|∇J|)``; a difference below that never fails.
    Runs on one intra-op thread (the caller's setting is restored).

    Measured at the defaults (200 batches × 2000 episodes, α = 1e-3) on ``TabularMDP.random(4, 3, horizon=5,
    seed=0)`` with ``mdp.actor()`` (``python -m benchmarks.testing_power``, docs/testing.md): one call takes
    0.9–1.2 s on one CPU thread; a gradient scaled by 1 + δ (a bias δ·∇J) is flagged 80% of the time from
    δ ≈ 0.014, an action-dependent offset c·1[aₜ = 0] added to the advantage from c ≈ 0.035 (1.4% of the
    return's std); correct estimators were flagged in 0 of 600 calls, and in 4–5.5% of them at α = 0.05
    (the p-values are calibrated; Bonferroni is conservative). Power scales with √(batches · episodes).

    What a pass does not show: unbiasedness beyond this MDP and θ, nor on batches that cut episodes
    (every episode here ends with a termination at step H, inside its batch: no bootstrapping at a batch
    end or a truncation is exercised), nor anything about the critic's training.

    Args:
        loss: a ``LossModule`` whose policy term is ``loss_objective`` (or ``loss_actor``) and whose actor is
            ``actor``.
        mdp: the MDP the batches come from.
        actor: the policy that samples the batches and whose parameters the gradient is taken for.

    Keyword Args:
        batches: B, independent batches (≥ 2). episodes: E, episodes per batch.
        alpha: the family-wise false-alarm rate of one call.
        seed: the seeds of the batches are ``seed·batches + b``.
        objective_key: the policy term's name, if neither ``loss_objective`` nor ``loss_actor``.

    Returns the :class:`GradientComparison` (when it passes).
    """
    if batches < 2:
        raise ValueError(f"batches must be >= 2 (the test needs a variance), got {batches}")
    named = [(n, p) for n, p in actor.named_parameters() if p.requires_grad]
    params = [p for _, p in named]
    exact = torch.cat([g.reshape(-1) for g, p in zip(mdp.exact_gradient(actor), actor.parameters())
                       if p.requires_grad]).double()
    estimator = getattr(loss, "_value_estimator", None)
    grads, reached, key = [], False, objective_key
    with _one_thread():
        for b in range(batches):
            td = mdp.sample(actor, episodes, seed=seed * batches + b)
            if estimator is not None:
                with torch.no_grad():
                    estimator(td)
            out = loss(td)
            key = key or _policy_term(out)
            g = torch.autograd.grad(out[key], params, allow_unused=True)
            reached |= any(x is not None for x in g)
            grads.append(torch.cat([(torch.zeros_like(p) if x is None else x).reshape(-1)
                                    for x, p in zip(g, params)]))
    ghat = -mdp.horizon * torch.stack(grads).double()  # eq. (4), [B, P]
    if not torch.isfinite(ghat).all():
        raise AssertionError("assert_unbiased_gradient: the loss's gradient is not finite on some batch")
    mean, stderr = ghat.mean(0), ghat.std(0) / math.sqrt(batches)
    diff = mean - exact
    tol = 1e-5 * (1.0 + float(exact.abs().max()))
    p_values = []
    for d_i, s_i in zip(diff.tolist(), stderr.tolist()):
        if abs(d_i) <= tol:
            p_values.append(1.0)
        elif s_i == 0.0:  # no variance and a real difference: a degenerate estimate, never right
            p_values.append(0.0)
        else:
            p_values.append(t_test_p_value(d_i / s_i, batches - 1))  # eq. (5)
    result = GradientComparison(_coordinate_names(named), mean, stderr, exact,
                                torch.tensor(p_values, dtype=torch.float64), alpha / len(p_values), batches, episodes)
    if result.p_values[result.worst] < result.threshold:
        hint = "" if reached else (" No gradient reached the actor's parameters: is `actor` the loss's actor and "
                                   "is its log-probability detached somewhere?")
        raise AssertionError(
            f"assert_unbiased_gradient: E[−H·∇{key}] differs from the exact ∇J at "
            f"{result.describe()} < α/P = {alpha:g}/{len(p_values)} (Bonferroni), over {batches} batches × "
            f"{episodes} episodes, horizon {mdp.horizon}, γ = {mdp.gamma}.{hint}"
        )
    return result


# ---- check_loss_contract ------------------------------------------------------------------------------
_CRITIC_TERMS = ("loss_critic", "loss_value")


def _run(loss, td: TensorDictBase, *, clone: bool = True) -> TensorDictBase:
    """One forward of a fresh copy of ``loss`` (stateful losses such as an adaptive KL coefficient are not
    advanced) on a clone of ``td`` (TorchRL's losses write their estimator's outputs into their input), with
    the global RNG forked and seeded (sampled entropies repeat; the caller's RNG is untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        return copy.deepcopy(loss)(td.clone() if clone else td)


def _loss_terms(out: TensorDictBase) -> dict[str, Tensor]:
    return {k: v for k, v in out.items() if isinstance(k, str) and k.startswith("loss_")}


def _same_terms(a: TensorDictBase, b: TensorDictBase) -> bool:
    ta, tb = _loss_terms(a), _loss_terms(b)
    return ta.keys() == tb.keys() and all(
        ta[k].shape == tb[k].shape and torch.allclose(ta[k].detach(), tb[k].detach(), rtol=1e-6, atol=1e-7,
                                                      equal_nan=True) for k in ta)


def _renamed(key, suffix: str = "_renamed"):
    return key + suffix if isinstance(key, str) else (*key[:-1], key[-1] + suffix)


def _locations(batch: TensorDictBase, key) -> list:
    """Where an accepted key lives in the batch: at the root, and/or under ``"next"`` (reward, done, ...)."""
    nested = (key,) if isinstance(key, str) else tuple(key)
    return [k for k in (nested, ("next", *nested)) if batch.get(k, None) is not None]


def _perturbed(x: Tensor) -> Tensor | None:
    if x.dtype == torch.bool:
        return ~x
    if x.is_floating_point():
        return x + 1.0
    return None  # integer entries (actions): no perturbation that is valid for every action space


def _networks(loss) -> tuple[dict[int, tuple[str, Tensor]], dict[int, tuple[str, Tensor]]]:
    """The actor's and critic's trainable tensors by identity: the modules' parameters and, for TorchRL's
    functional losses, their ``*_network_params``."""
    groups = []
    for prefix in ("actor", "critic"):
        found = {}
        net = getattr(loss, f"{prefix}_network", None)
        if isinstance(net, nn.Module):
            for n, p in net.named_parameters():
                found[id(p)] = (f"{prefix}_network.{n}", p)
        params = getattr(loss, f"{prefix}_network_params", None)
        if isinstance(params, TensorDictBase):
            for n, p in params.items(True, True):
                if isinstance(p, Tensor) and p.requires_grad:
                    n = n if isinstance(n, str) else ".".join(n)
                    found.setdefault(id(p), (f"{prefix}_network_params.{n}", p))
        groups.append(found)
    return groups[0], groups[1]


def _leaked(term: Tensor, params: list[tuple[str, Tensor]]) -> list[str]:
    """The names of ``params`` that ``term`` sends a nonzero gradient to."""
    if not params or not term.requires_grad:
        return []
    grads = torch.autograd.grad(term.sum(), [p for _, p in params], allow_unused=True, retain_graph=True)
    return [n for (n, _), g in zip(params, grads) if g is not None and bool(g.abs().sum() > 0)]


def check_loss_contract(loss, batch: TensorDictBase) -> list[str]:
    """Check that a ``LossModule`` keeps the contract a training loop relies on, on one ``batch``.

    Properties (an ``AssertionError`` names each one violated):

    - **input unchanged**: no entry of ``batch`` is modified or removed; new entries are allowed only for the
      estimator outputs (``advantage``, ``value_target``, ``value`` and ``("next", value)`` under the loss's
      key names), which TorchRL's losses write into their input when they run their estimator.
    - **finite scalar terms**: every ``loss_*`` entry is a finite 0-dim floating-point tensor.
    - **detached diagnostics**: no other entry requires grad.
    - **keys settable**: for every accepted key (``loss.tensor_keys``) present in the batch (at the root or
      under ``"next"``), renaming the entry in a copy of the batch and calling ``set_keys`` on a copy of the
      loss gives the same ``loss_*`` terms (the old name is no longer needed), and where changing the entry
      changed a ``loss_*`` term, changing it under the new name does too (it is read from there). A key the
      critic writes (``value``) is renamed in the critic's ``out_keys`` as well. Absent keys are skipped.
    - **critic gradient isolation**: the critic term (``loss_critic`` / ``loss_value``) sends no gradient to
      the actor's own parameters and the other ``loss_*`` terms none to the critic's. Parameters shared by
      actor and critic (a shared trunk) are exempt.
    - **inputs treated as constants**: the same, when the stored advantage carries gradient from the critic
      and the value target from the actor (values unchanged): the loss must detach both, as a hand-computed
      advantage outside ``torch.no_grad()`` would otherwise train the critic through the policy term.
    - **mis-shaped inputs raise**: the loss refuses (any exception) an action with an extra trailing dim
      (``[N, 1]`` for a Categorical ``[N]``), a stored log-probability ``[N, 2]``, an advantage ``[N]`` or
      ``[N, 2]`` instead of ``[N, 1]``, a value target likewise — each only where the loss reads the entry
      (changing it changes a ``loss_*`` term). A silently computed result is a violation. A flat ``[N]``
      batch is the strictest probe: on ``[E, H]`` a broadcast can fail by accident when ``E ≠ H``.

    Every run uses a fresh deep copy of ``loss`` with the global RNG forked and seeded, so neither ``loss``
    nor ``batch`` is changed. Returns notes on what was skipped and why.
    """
    with _one_thread():
        return _check_loss_contract(loss, batch)


def _check_loss_contract(loss, batch: TensorDictBase) -> list[str]:
    notes: list[str] = []
    violations: list[str] = []
    keys = loss.tensor_keys
    fields = {f.name: getattr(keys, f.name) for f in dataclasses.fields(keys)}
    value_key = fields.get("value", "state_value")
    estimator_outputs = {_as_tuple(k) for k in (fields.get("advantage"), fields.get("value_target"), value_key,
                                                ("next", *_as_tuple(value_key))) if k is not None}

    # input unchanged; the reference output
    probe, before = batch.clone(), batch.clone()
    out = _run(loss, probe, clone=False)
    if probe.batch_size != before.batch_size:
        violations.append(f"input unchanged: the batch size changed from {list(before.batch_size)} to "
                          f"{list(probe.batch_size)}")
    old_keys = {_as_tuple(k) for k in before.keys(True, True)}
    new_keys = {_as_tuple(k) for k in probe.keys(True, True)}
    for k in sorted(old_keys, key=str):
        if k not in new_keys:
            violations.append(f"input unchanged: the loss removed {_show(k)} from its input")
        elif not _equal(probe.get(k), before.get(k)):
            violations.append(f"input unchanged: the loss modified {_show(k)} in its input")
    for k in sorted(new_keys - old_keys, key=str):
        if k in estimator_outputs:
            notes.append(f"the loss wrote the estimator output {_show(k)} into its input (allowed)")
        else:
            violations.append(f"input unchanged: the loss added {_show(k)} to its input")

    # finite scalar terms, detached diagnostics
    terms = _loss_terms(out)
    if not terms:
        violations.append(f"finite scalar terms: the loss returned no loss_* entry (it has {sorted(out.keys())})")
    for k, v in terms.items():
        if not (isinstance(v, Tensor) and v.ndim == 0 and v.is_floating_point()):
            violations.append(f"finite scalar terms: {k} is not a 0-dim floating-point tensor "
                              f"(shape {list(getattr(v, 'shape', []))})")
        elif not torch.isfinite(v):
            violations.append(f"finite scalar terms: {k} = {float(v.detach())} is not finite")
    for k in out.keys(True, True):
        if not (isinstance(k, str) and k.startswith("loss_")) and out.get(k).requires_grad:
            violations.append(f"detached diagnostics: {_show(k)} requires grad (diagnostics must be detached)")

    # keys settable, and which entries the loss reads
    reads = {}
    for field, key in fields.items():
        if not isinstance(key, (str, tuple)):
            notes.append(f"key {field!r}: {key!r} is not a single key; skipped")
            continue
        locs = _locations(batch, key)
        if not locs:
            notes.append(f"key {field!r}: {key!r} is not in the batch; skipped")
            continue
        reads[field] = _reads(loss, batch, locs, out)
        renamed_batch = batch.clone()
        for loc in locs:
            renamed_batch.rename_key_(loc, _renamed(loc))
        renamed_loss = copy.deepcopy(loss)
        if field == "value" and _rename_critic_output(renamed_loss, key):
            notes.append("key 'value': renamed in the critic's out_keys too")
        setting = f"set_keys({field}={_renamed(key)!r}) with the entry renamed"
        try:
            renamed_loss.set_keys(**{field: _renamed(key)})
            renamed_out = _run(renamed_loss, renamed_batch)
        except Exception as e:  # noqa: BLE001 - any failure is the finding
            violations.append(f"keys settable: after {setting}, the loss raised {type(e).__name__}: {e}")
            continue
        if not _same_terms(renamed_out, out):
            violations.append(f"keys settable: after {setting}, the loss_* terms differ (the new name is not "
                              "read, or the old one is still needed)")
        elif reads[field] is True and not _reads(renamed_loss, renamed_batch, [_renamed(l) for l in locs], out):
            violations.append(f"keys settable: after {setting}, changing the renamed entry no longer changes "
                              "the loss (the new name is not read)")

    # critic gradient isolation, inputs treated as constants
    if not _networks(loss)[1]:
        notes.append("critic gradient isolation: the loss has no critic; skipped")
    else:
        violations += _isolation(loss, batch, fields, notes)

    # mis-shaped inputs raise
    for field, case, make in _mis_shapes(batch, fields):
        if field != "action" and reads.get(field) is not True:
            continue  # an entry the loss does not read need not be checked
        bad = batch.clone()
        try:
            bad.set(fields[field], make(bad.get(fields[field])))
        except Exception:  # noqa: BLE001 - a shape the batch itself cannot hold
            continue
        try:
            _run(loss, bad)
        except Exception:  # noqa: BLE001 - any refusal is right
            continue
        violations.append(f"mis-shaped input raises: {field} {case} was accepted silently")

    if violations:
        raise AssertionError(f"check_loss_contract({type(loss).__name__}): {len(violations)} violation(s):\n- "
                             + "\n- ".join(violations))
    return notes


def _as_tuple(key) -> tuple:
    return (key,) if isinstance(key, str) else tuple(key)


def _show(key) -> str:
    key = _as_tuple(key)
    return repr(key[0]) if len(key) == 1 else repr(key)


def _equal(a, b) -> bool:
    if isinstance(a, Tensor) and isinstance(b, Tensor):
        return a.shape == b.shape and a.dtype == b.dtype and torch.equal(a, b)
    return a == b


def _reads(loss, batch: TensorDictBase, locs: list, out: TensorDictBase) -> bool | None:
    """Whether changing the entries at ``locs`` changes a ``loss_*`` term (a failure counts as a change);
    None when the entries cannot be changed generically (integers)."""
    changed = batch.clone()
    for loc in locs:
        x = _perturbed(changed.get(loc))
        if x is None:
            return None
        changed.set(loc, x)
    try:
        return not _same_terms(_run(loss, changed), out)
    except Exception:  # noqa: BLE001
        return True


def _rename_critic_output(loss, key) -> bool:
    critic = getattr(loss, "critic_network", None)
    done = False
    if isinstance(critic, nn.Module):
        for m in critic.modules():
            if isinstance(m, TensorDictModuleBase) and key in m.out_keys:
                m.out_keys = [_renamed(k) if k == key else k for k in m.out_keys]
                done = True
    return done


def _isolation(loss, batch: TensorDictBase, fields: dict, notes: list[str]) -> list[str]:
    """Critic gradient isolation on the batch as given, then with the stored advantage (value target)
    carrying gradient from the critic (actor): a loss must treat both as constants."""
    violations = []
    for leaky in (False, True):
        l = copy.deepcopy(loss)
        actor_params, critic_params = _networks(l)
        shared = actor_params.keys() & critic_params.keys()  # a shared trunk: exempt
        if shared and not leaky:
            notes.append(f"critic gradient isolation: {len(shared)} tensors shared by actor and critic are exempt")
        actor_only = [v for k, v in actor_params.items() if k not in shared]
        critic_only = [v for k, v in critic_params.items() if k not in shared]
        td = batch.clone()
        if leaky:
            # same values, gradient attached: x + (f − f.detach()), f the sum of the other network's parameters
            carried = []
            for field, params in (("advantage", critic_only), ("value_target", actor_only)):
                key = fields.get(field)
                if isinstance(key, (str, tuple)) and params and td.get(key, None) is not None:
                    f = sum(p.sum() for _, p in params)
                    td.set(key, td.get(key) + (f - f.detach()))
                    carried.append(field)
            if not carried:
                break
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(0)
                out = l(td)
        except Exception as e:
            if not leaky:
                raise
            notes.append(f"inputs treated as constants: the loss refused inputs that carry gradient "
                         f"({type(e).__name__}); fine")
            break
        for name, term in _loss_terms(out).items():
            critic_term = name in _CRITIC_TERMS
            leaked = _leaked(term, actor_only if critic_term else critic_only)
            if not leaked:
                continue
            to = f"the {'actor' if critic_term else 'critic'}'s {leaked[0]}" + (
                f" (+{len(leaked) - 1} more)" if len(leaked) > 1 else "")
            if leaky:
                through = "value_target" if critic_term else "advantage"
                violations.append(f"inputs treated as constants: with a {through} that carries gradient, {name} "
                                  f"sends gradient to {to} (the loss does not detach {through})")
            else:
                violations.append(f"critic gradient isolation: {name} sends gradient to {to}")
    return violations


def _mis_shapes(batch: TensorDictBase, fields: dict):
    """``(field, description, make)`` for each mis-shaped variant of an entry present in the batch."""
    B = list(batch.batch_size)

    def shape(x):
        return list(x.shape)

    def widen(x):  # [*B, k] or [*B] -> [*B, 2]
        x = x.reshape(*B, -1)[..., :1]
        return torch.cat([x, x], -1)

    cases = []
    if batch.get(fields.get("action", "action"), None) is not None:
        cases.append(("action", "with an extra trailing dim ({got} instead of {want})", lambda x: x.unsqueeze(-1)))
    if "sample_log_prob" in fields:
        cases.append(("sample_log_prob", "of shape {got} (instead of {want})", widen))
    for field in ("advantage", "value_target"):
        cases.append((field, "of shape {got} (instead of {want})", lambda x: x.reshape(*B)))
        cases.append((field, "of shape {got} (instead of {want})", widen))
    for field, text, make in cases:
        key = fields.get(field)
        if not isinstance(key, (str, tuple)):
            continue
        x = batch.get(key, None)
        if x is None:
            continue
        try:
            y = make(x)
        except Exception:  # noqa: BLE001 - e.g. an advantage that is already [N]
            continue
        if y.shape == x.shape:
            continue
        yield field, text.format(got=shape(y), want=shape(x)), (lambda _, y=y: y)
