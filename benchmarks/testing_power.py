"""The power and false-alarm rate of ``pg_torchrl.testing.assert_unbiased_gradient`` at its defaults.

    python -m benchmarks.testing_power [--seeds 200] [--power-seeds 40] [--workers 2] [--time-only]

False alarms: correct (unbiased) estimators, ``--seeds`` independent calls each; the table gives how many
calls reject at the default α = 1e-3 and, from the same calls' smallest p-values, at larger α — a check that
the test's p-values are calibrated, which 0 rejections out of 200 at 1e-3 alone cannot show.
Power: estimators with a known bias, ``--power-seeds`` calls per bias size:
  scaled  Â ← (1 + δ)·Â            E[ĝ] = (1 + δ)·∇J, a bias of δ·∇J
  offset  Â ← Â + c·1[aₜ = 0]      an action-dependent "baseline": E[ĝ] = ∇J + c·E[Σₜ ∇π(0|sₜ)/π(0|sₜ)·1[aₜ=0]]
MDP: ``TabularMDP.random(4, 3, horizon=5, gamma, seed=0)``, ``mdp.actor()`` (12 parameters),
``ReinforceLoss``. First, the seconds per call (median of 3, one process, one thread) for a few losses.
The whole run takes ~15 min on 2 cores; ``--time-only`` prints the timings alone (~15 s).
"""
from __future__ import annotations

import argparse
import math
import statistics
import time
from multiprocessing import Pool

import torch
import torchrl.objectives as trl
from torchrl.objectives.value import GAE

from pg_torchrl.objectives import A2CLoss, PPOClipLoss, ReinforceLoss
from pg_torchrl.testing import TabularMDP, assert_unbiased_gradient
from pg_torchrl.value import FullReturnEstimator, RewardToGoEstimator

ALPHAS = (1e-3, 1e-2, 0.05, 0.2)


class Scaled(FullReturnEstimator):
    def __init__(self, *, delta: float, **kwargs):
        super().__init__(**kwargs)
        self.delta = delta

    def forward(self, tensordict, **kwargs):
        td = super().forward(tensordict, **kwargs)
        return td.set(self.tensor_keys.advantage, (1 + self.delta) * td.get(self.tensor_keys.advantage))


class Offset(FullReturnEstimator):
    def __init__(self, *, c: float, **kwargs):
        super().__init__(**kwargs)
        self.c = c

    def forward(self, tensordict, **kwargs):
        td = super().forward(tensordict, **kwargs)
        bump = self.c * (td.get("action") == 0).unsqueeze(-1)
        return td.set(self.tensor_keys.advantage, td.get(self.tensor_keys.advantage) + bump)


def setting(name: str, arg: float):
    gamma = 1.0 if name == "reward_to_go+critic" else 0.9
    mdp = TabularMDP.random(4, 3, horizon=5, gamma=gamma, seed=0)
    actor, critic = mdp.actor(), mdp.critic()
    estimator = {
        "full_return": lambda: FullReturnEstimator(gamma=gamma),
        "full_return+critic": lambda: FullReturnEstimator(gamma=gamma, value_network=critic),
        "reward_to_go+critic": lambda: RewardToGoEstimator(gamma=gamma, value_network=critic),
        "scaled": lambda: Scaled(gamma=gamma, delta=arg),
        "offset": lambda: Offset(gamma=gamma, c=arg),
    }[name]()
    loss = ReinforceLoss(actor, critic if "critic" in name else None).make_value_estimator(estimator)
    return loss, mdp, actor


def one_call(job):
    """The smallest p-value × P of one call (the Bonferroni-adjusted p), and its seconds."""
    name, arg, seed = job
    torch.set_num_threads(1)
    loss, mdp, actor = setting(name, arg)
    start = time.perf_counter()
    result = assert_unbiased_gradient(loss, mdp, actor, alpha=1e-300, seed=seed)  # never raises: we threshold
    return float(result.p_values.min()) * len(result.names), time.perf_counter() - start


def timings() -> None:
    torch.set_num_threads(1)
    mdp = TabularMDP.random(4, 3, horizon=5, gamma=1.0, seed=0)
    actor, critic = mdp.actor(), mdp.critic()

    def torchrl_a2c():
        loss = trl.A2CLoss(actor, critic)
        loss.make_value_estimator(GAE(gamma=1.0, lmbda=1.0, value_network=critic, vectorized=True))
        return loss

    cases = {
        "ReinforceLoss + FullReturnEstimator": lambda: ReinforceLoss(actor).make_value_estimator(
            FullReturnEstimator(gamma=1.0)),
        "A2CLoss + FullReturnEstimator(value_network=critic)": lambda: A2CLoss(actor, critic).make_value_estimator(
            FullReturnEstimator(gamma=1.0, value_network=critic)),
        "PPOClipLoss + FullReturnEstimator(value_network=critic)": lambda: PPOClipLoss(
            actor, critic).make_value_estimator(FullReturnEstimator(gamma=1.0, value_network=critic)),
        "torchrl A2CLoss + GAE(λ=1, vectorized=True)": torchrl_a2c,
    }
    print("| loss + estimator (defaults: 200 batches × 2000 episodes) | seconds per call |")
    print("|---|---|")
    for name, make in cases.items():
        times = []
        for seed in range(3):
            loss = make()
            start = time.perf_counter()
            assert_unbiased_gradient(loss, mdp, actor, seed=seed)
            times.append(time.perf_counter() - start)
        print(f"| {name} | {statistics.median(times):.2f} |")
    print()


def wilson(k: int, n: int) -> str:
    """95% Wilson interval of a proportion k/n."""
    z = 1.96
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return f"[{max(0.0, centre - half):.3f}, {min(1.0, centre + half):.3f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=200)
    parser.add_argument("--power-seeds", type=int, default=40)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--time-only", action="store_true")
    args = parser.parse_args()
    timings()
    if args.time_only:
        return

    correct = ["full_return", "full_return+critic", "reward_to_go+critic"]
    biased = [("scaled", d) for d in (0.005, 0.01, 0.0125, 0.015, 0.02)]
    biased += [("offset", c) for c in (0.015, 0.02, 0.025, 0.03, 0.04)]
    jobs = [(n, 0.0, s) for n in correct for s in range(args.seeds)]
    jobs += [(n, a, s) for n, a in biased for s in range(args.power_seeds)]
    with Pool(args.workers) as pool:
        results = pool.map(one_call, jobs, chunksize=4)
    by = {}
    for (name, arg, _), r in zip(jobs, results):
        by.setdefault((name, arg), []).append(r)

    mdp = TabularMDP.random(4, 3, horizon=5, gamma=0.9, seed=0)
    td = mdp.sample(mdp.actor(), 100_000, seed=10**6)
    ret = (td["next", "reward"].squeeze(-1).double() * 0.9 ** torch.arange(5)).sum(-1)
    print(f"defaults: 200 batches × 2000 episodes, α = 1e-3 (Bonferroni over 12 coordinates); "
          f"std of R(τ) at γ=0.9: {ret.std():.2f}; median seconds per call in the pool: "
          f"{statistics.median(t for rs in by.values() for _, t in rs):.2f} ({args.workers} workers)\n")
    print("| correct estimator | calls | " + " | ".join(f"rejected at α={a:g}" for a in ALPHAS) + " |")
    print("|---|---|" + "---|" * len(ALPHAS))
    for name in correct:
        p = [r for r, _ in by[(name, 0.0)]]
        cells = [f"{sum(x < a for x in p)} {wilson(sum(x < a for x in p), len(p))}" for a in ALPHAS]
        print(f"| {name} | {len(p)} | " + " | ".join(cells) + " |")
    print("\n| biased estimator | size | calls | rejected at α=1e-3 (power) |")
    print("|---|---|---|---|")
    for name, arg in biased:
        p = [r for r, _ in by[(name, arg)]]
        k = sum(x < 1e-3 for x in p)
        label = f"δ = {arg:g}" if name == "scaled" else f"c = {arg:g}"
        print(f"| {name} | {label} | {len(p)} | {k / len(p):.2f} {wilson(k, len(p))} |")


if __name__ == "__main__":
    main()
