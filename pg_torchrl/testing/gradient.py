"""A statistical test that a loss's gradient is an unbiased estimate of ∇J on a :class:`~pg_torchrl.testing.mdp.TabularMDP`.

    (4) ĝ = −H ∇θ L(θ)     the ∇J estimate of a loss L that is a mean over the E·H transitions of E episodes
    (5) tᵢ = (ḡᵢ − ∇Jᵢ) / (sᵢ / √B),  ḡ, s the mean and std of ĝ over B independent batches;
        reject when minᵢ pᵢ < α / P  (two-sided Student-t p-values, B − 1 dof; Bonferroni over P coordinates)

(eqs. 1–3, J and its exact gradient: :mod:`pg_torchrl.testing.mdp`). Only torch, tensordict and torchrl are
imported. See docs/testing.md for the measured power and false-alarm rate of (5).
"""
from __future__ import annotations

import contextlib
import dataclasses
import math

import torch
from tensordict import TensorDictBase
from torch import Tensor

from pg_torchrl.testing.mdp import TabularMDP

__all__ = ["GradientComparison", "assert_unbiased_gradient", "t_test_p_value"]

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
