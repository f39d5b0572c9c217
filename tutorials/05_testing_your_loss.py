"""Tutorial 5 — testing your own policy-gradient loss: an exact ∇J, an unbiasedness test, a loss contract.

A policy-gradient loss can run, return a finite number and even learn a little while following the wrong
gradient. Learning curves hide that; a small MDP whose gradient is known exactly does not. This script
writes a custom REINFORCE variant the way a user might, and lets :mod:`pg_torchrl.testing` find what is
wrong with it, one fix at a time.

Key equations (numbered as the code below refers to them):

    (1) J(θ) = E[Σ_{t<H} γᵗ rₜ]                   every episode of the TabularMDP lasts exactly H steps
    (2) ∇θJ = E[Σₜ ∇θ log πθ(aₜ|sₜ) Ψₜ]   holds for Ψₜ = R(τ) = Σ_k γᵏ r_k (any γ), for Ψₜ = γᵗ Gₜ with the
        reward-to-go Gₜ = Σ_{k≥t} γ^{k−t} r_k (any γ), and for Ψₜ = Gₜ when γ = 1: rewards before t
        carry no signal about aₜ (their term has zero mean), the ones after do
    (3) Ψₜ = rₜ, the reward of step t alone, drops the effect of aₜ on every later reward: biased
    (4) L(θ) = −(1/(E·H)) Σ_{e,t} log πθ(aₜ|sₜ) Ψₜ  on a batch of E episodes, so ĝ = −H ∇θL estimates (2)
    (5) the test: tᵢ = (mean ĝᵢ − ∇Jᵢ) / (sᵢ/√B) over B batches; reject when min p < α / P (Bonferroni)

Run:  python tutorials/05_testing_your_loss.py
Budget:  PG_TORCHRL_TUTORIAL_BUDGET=tiny (CI, a few seconds) | full (default, the test's defaults, ~5 s);
         PG_TORCHRL_TUTORIAL_OUT=<dir> overrides where the figure goes (full default: docs/figures/).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives import LossModule

from _setup import budget_and_output
from pg_torchrl.testing import TabularMDP, assert_unbiased_gradient, check_loss_contract, t_test_p_value
from pg_torchrl.value.functional import reward_to_go


@dataclass(frozen=True)
class Budget:
    batches: int  # B of eq. (5)
    episodes: int  # E per batch


BUDGETS = {"tiny": Budget(batches=40, episodes=500), "full": Budget(batches=200, episodes=2000)}


# ---------------------------------------------------------------------------------------------------
# Part 1 — an MDP whose J(θ) and ∇J are exact (eq. 1), checked two ways.
# ---------------------------------------------------------------------------------------------------
def check_the_mdp(mdp: TabularMDP) -> None:
    actor = mdp.actor()
    print(f"## Part 1 — the exact objective of TabularMDP.random(4 states, 3 actions, horizon {mdp.horizon}, "
          f"γ={mdp.gamma})\n")
    J = float(mdp.objective(actor).detach())
    td = mdp.sample(actor, 100_000, seed=123)
    discount = mdp.gamma ** torch.arange(mdp.horizon, dtype=torch.float64)
    returns = (td["next", "reward"].squeeze(-1).double() * discount).sum(-1)  # eq. (1), per episode
    se = float(returns.std()) / len(returns) ** 0.5
    print(f"J(θ) by dynamic programming: {J:.4f}; mean return of 100,000 sampled episodes: "
          f"{float(returns.mean()):.4f} ± {se:.4f}")
    assert abs(float(returns.mean()) - J) < 4 * se

    (exact,) = mdp.exact_gradient(actor)
    (weight,) = actor.parameters()
    h = 1e-3
    print("\n| coordinate | ∇J by dynamic programming | central difference (h = 1e-3) |")
    print("|---|---|---|")
    for idx in [(0, 0), (1, 2), (2, 3)]:
        with torch.no_grad():
            weight[idx] += h
            up = float(mdp.objective(actor))
            weight[idx] -= 2 * h
            down = float(mdp.objective(actor))
            weight[idx] += h
        fd = (up - down) / (2 * h)
        print(f"| weight{list(idx)} | {float(exact[idx]):.5f} | {fd:.5f} |")
        assert abs(fd - float(exact[idx])) < 1e-3
    print()


# ---------------------------------------------------------------------------------------------------
# Part 2 — a user's loss, first version: eq. (4) with Ψₜ = rₜ, and two contract slips.
# ---------------------------------------------------------------------------------------------------
def per_step_reward(reward: Tensor, done: Tensor, gamma: float) -> Tensor:
    return reward  # eq. (3): biased


def rewards_to_go(reward: Tensor, done: Tensor, gamma: float) -> Tensor:
    return reward_to_go(reward, done, gamma)  # Gₜ of eq. (2): unbiased at γ = 1 only


def discounted_rewards_to_go(reward: Tensor, done: Tensor, gamma: float) -> Tensor:
    """γᵗ Gₜ of eq. (2), t counted from the start of each episode: unbiased for any γ."""
    idx = torch.arange(done.shape[-2]).reshape(-1, 1).expand_as(done)
    is_start = torch.cat([torch.ones_like(done[..., :1, :]), done[..., :-1, :]], dim=-2)
    start = torch.where(is_start, idx, torch.zeros_like(idx)).cummax(dim=-2).values
    return gamma ** (idx - start).to(reward.dtype) * reward_to_go(reward, done, gamma)


class WeightedScoreLoss(LossModule):
    """``loss_objective = −mean log π(aₜ|sₜ)·Ψₜ`` (eq. 4) with ``Ψ = psi(reward, done, γ)`` computed from an
    ``[E, T]`` batch's own rewards (time at dim −2 of ``("next", "reward")``); ``entropy`` as a diagnostic."""

    @dataclass
    class _AcceptedKeys:
        action: NestedKey = "action"
        reward: NestedKey = "reward"
        done: NestedKey = "done"

    default_keys = _AcceptedKeys

    def __init__(self, actor_network, psi, gamma: float):
        super().__init__()
        self.actor_network, self.psi, self.gamma = actor_network, psi, gamma

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no estimator: Ψ is computed here

    def weights(self, td: TensorDictBase) -> Tensor:
        reward, done = td.get(("next", self.tensor_keys.reward)), td.get(("next", self.tensor_keys.done))
        if td.batch_dims < 2 or reward.shape != (*td.batch_size, 1) or done.shape != reward.shape:
            raise ValueError(f"needs an [E, T] batch with reward and done [E, T, 1], got {list(reward.shape)}")
        return self.psi(reward, done, self.gamma)

    def log_prob(self, td: TensorDictBase):
        dist = self.actor_network.get_dist(td.select(*self.actor_network.in_keys))
        action = td.get(self.tensor_keys.action)
        needed = dist.batch_shape + dist.event_shape
        if action.shape != needed:
            raise ValueError(f"action has shape {list(action.shape)}, needs {list(needed)}")
        return dist, dist.log_prob(action).unsqueeze(-1)  # [E, T, 1], as Ψ

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        psi = self.weights(td)
        dist, log_prob = self.log_prob(td)
        return TensorDict({"loss_objective": -(log_prob * psi).mean(),  # eq. (4)
                           "entropy": dist.entropy().mean().detach()})


class FirstDraft(WeightedScoreLoss):
    """The same loss as a first draft: it keeps Ψ in the batch "for logging" and forgets to detach the
    entropy it reports."""

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td.set("psi", self.weights(td))
        dist, log_prob = self.log_prob(td)
        return TensorDict({"loss_objective": -(log_prob * td.get("psi")).mean(), "entropy": dist.entropy().mean()})


def contract(mdp: TabularMDP) -> None:
    print("## Part 2 — check_loss_contract on the first draft, then on the fixed loss\n")
    actor = mdp.actor()
    batch = mdp.sample(actor, 6, seed=0)  # [E, T]: the loss computes Ψ along time
    try:
        check_loss_contract(FirstDraft(actor, per_step_reward, mdp.gamma), batch)
        raise SystemExit("the contract check missed the first draft's slips")
    except AssertionError as err:
        print(f"first draft: {err}\n")
    notes = check_loss_contract(WeightedScoreLoss(actor, per_step_reward, mdp.gamma), batch)
    print("fixed (Ψ kept local, entropy detached): the contract holds; notes:", *notes, sep="\n- ")
    print()


# ---------------------------------------------------------------------------------------------------
# Part 3 — assert_unbiased_gradient (eq. 5): reject, fix, pass.
# ---------------------------------------------------------------------------------------------------
@dataclass
class Row:
    psi: str
    gamma: float
    verdict: str
    worst: str
    t_stats: Tensor
    seconds: float


def unbiasedness(budget: Budget) -> list[Row]:
    print(f"## Part 3 — assert_unbiased_gradient, {budget.batches} batches × {budget.episodes} episodes "
          "per call, α = 1e-3\n")
    rows = []
    cases = [("Ψₜ = rₜ", per_step_reward, 1.0), ("Ψₜ = Gₜ", rewards_to_go, 1.0), ("Ψₜ = Gₜ", rewards_to_go, 0.9),
             ("Ψₜ = γᵗ Gₜ", discounted_rewards_to_go, 0.9)]
    for label, psi, gamma in cases:
        mdp = TabularMDP.random(4, 3, horizon=5, gamma=gamma, seed=0)
        actor = mdp.actor()
        loss = WeightedScoreLoss(actor, psi, gamma)
        start = time.perf_counter()
        try:
            result = assert_unbiased_gradient(loss, mdp, actor, batches=budget.batches, episodes=budget.episodes)
            seconds = time.perf_counter() - start
            verdict, worst = "passes", result.describe()
        except AssertionError as err:
            seconds = time.perf_counter() - start
            if not rows:
                print(f"{label}, γ = {gamma}: {err}\n")
            verdict, worst = "rejected", str(err).split(" at ", 1)[1].split(" < ")[0]
            # the same numbers for the table and the figure (α tiny: the call returns instead of raising)
            result = assert_unbiased_gradient(loss, mdp, actor, batches=budget.batches, episodes=budget.episodes,
                                              alpha=1e-300)
        t = (result.estimate - result.exact) / result.stderr
        rows.append(Row(label, gamma, verdict, worst, t, seconds))
    print("| Ψₜ | γ | verdict | worst coordinate: estimate ± standard error, exact, p | seconds |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r.psi} | {r.gamma} | {r.verdict} | {r.worst} | {r.seconds:.1f} |")
    expected = ["rejected", "passes", "rejected", "passes"]
    assert [r.verdict for r in rows] == expected, [r.verdict for r in rows]
    print("\nΨₜ = rₜ ignores how aₜ changes later rewards (eq. 3). The reward-to-go is right at γ = 1 and drops the "
          "γᵗ weight of the discounted objective below it (docs/architecture.md); weighting step t by γᵗ restores it.\n")
    return rows


def figure(rows: list[Row], batches: int, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    lo, hi = 0.0, 50.0  # |t| at which the p-value of eq. (5) meets α/P = 1e-3/12, by bisection
    while hi - lo > 1e-4:
        lo, hi = (lo, (lo + hi) / 2) if t_test_p_value((lo + hi) / 2, batches - 1) < 1e-3 / 12 else ((lo + hi) / 2, hi)
    ax.axhspan(-hi, hi, color="0.9", label=f"passes: |t| < {hi:.2f} (p > α/P)")
    for i, r in enumerate(rows):
        t = r.t_stats.clamp(-40, 40)
        ax.scatter([i] * len(t), t, s=14, zorder=3, color="tab:red" if r.verdict == "rejected" else "tab:green")
    ax.set_xticks(range(len(rows)), [f"{r.psi}\nγ={r.gamma}" for r in rows])
    ax.set_ylabel("t = (mean ĝᵢ − ∇Jᵢ) / SE  (clipped at ±40)")
    ax.set_title("assert_unbiased_gradient: one point per actor parameter (12)")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    name, budget, out_dir = budget_and_output(BUDGETS, "05")
    print(f"# Tutorial 5 — testing your own loss (budget={name}, figure in {out_dir})\n")
    torch.set_num_threads(1)
    start = time.perf_counter()
    mdp = TabularMDP.random(4, 3, horizon=5, gamma=0.9, seed=0)
    check_the_mdp(mdp)
    contract(mdp)
    rows = unbiasedness(budget)
    png = out_dir / "testing_your_loss.png"
    figure(rows, budget.batches, png)
    print(f"figure: {png}")
    print(f"\ntotal time: {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
