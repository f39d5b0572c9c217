"""Tutorial 3 — TRPO vs A2C vs REINFORCE on MountainCar-v0 with potential-based reward shaping, measured.

Source: the seed derivation, "Stepping Through Policy Gradients: From REINFORCE to PPO" (May 2025),
section "TRPO" and Figure 2. The seed says: "Since the reward signal is sparse, I used some reward shaping
tricks for all the algorithms. TRPO is able to learn faster than A2C and REINFORCE, but eventually my A2C
implementation performs similarly." It shows one curve per algorithm and does not say which shaping it
used. This script reruns the comparison with one potential-based shaping, the same for all three
algorithms, over several seeds, and reports the true (unshaped) return.

Key equations (numbered as the code below refers to them):

    (1) rₜ(θ) = πθ(aₜ|sₜ) / π_old(aₜ|sₜ),   L(θ) = (1/N) Σₜ rₜ(θ) Âₜ            the surrogate (TRPOLoss)
        L is the seed's L_{π_old}(π) up to the constant J(π_old): it is tangent to J at θ_old, and
        ∇L(θ_old) = (1/N) Σₜ ∇θ log πθ(aₜ|sₜ) Âₜ, the ordinary policy gradient.
    (2) maximize L(θ)   s.t.   D̄_KL(θ) = (1/N) Σₜ KL(π_old(·|sₜ) ‖ πθ(·|sₜ)) ≤ δ     the trust region
    (3) D̄_KL(θ_old + Δ) ≈ ½ Δᵀ F Δ,   F = ∇²θ D̄_KL at θ_old (the Fisher matrix; the zeroth- and
        first-order terms vanish at θ_old)
    (4) the natural-gradient direction x = F⁻¹ g, g = ∇θ L(θ_old), solved by conjugate gradient with
        Fisher-vector products F v = ∇θ(∇θ D̄_KL · v) (F is never formed; F + λI with damping λ)
    (5) the full step Δ = √(2δ / xᵀFx) · x puts ½ ΔᵀFΔ exactly on the boundary δ; backtracking tries
        θ_old + βᵏ Δ, k = 0, 1, …, and accepts the first with D̄_KL ≤ δ and L(θ) − L(θ_old) > 0.
        The quadratic model predicts D̄_KL(θ_old + βᵏΔ) ≈ β²ᵏ δ.
    (6) shaping (Ng, Harada & Russell 1999):  r'ₜ = rₜ + γ Φ(s'ₜ) − Φ(sₜ),  Φ := 0 at termination
    (7) along one episode of T steps the shaping terms telescope:
            Σₜ γᵗ r'ₜ = Σₜ γᵗ rₜ + γᵀ Φ(s_T) (1 − terminated) − Φ(s₀)
        If the episode terminates, every policy's shaped return is its true return minus Φ(s₀), a
        constant of the start state. The same holds for Q: Q'(s, a) = Q(s, a) − Φ(s). So the argmax over
        actions, the optimal policy, is unchanged. Only the speed of learning can change.

Facts that shape the comparison (read these before the numbers):

- MountainCar-v0 gives −1 per step until the car reaches x ≥ 0.5, with a 200-step time limit; "solved"
  is an average return ≥ −110. A policy that never reaches the flag sees a constant −200, so an
  unshaped policy gradient has no signal. We use ``env.shaping=height``: Φ(s) = 30 · (sin(3x) + 1) / 2,
  the hill's height, 0 at the valley floor (``pg_torchrl.envs.shaping``). The config
  ``configs/trpo_mountaincar.yaml`` ships with it, and the A2C and REINFORCE configs copy the ``env``
  section unchanged (the script asserts that it is identical in all three arms).
- The 200-step time limit is a truncation, not a termination. There Φ(s_T) is not zeroed, and (7)
  leaves the extra term γᵀ Φ(s_T) ≤ 0.99²⁰⁰ · 30 ≈ 4.0 in the shaped return. It depends on where the car
  is at step 200. The invariance argument of (7) is exact only for episodes that terminate. Part 2
  shows both cases.
- Only the training reward is shaped. ``episode_reward`` (the curve's training return) and the
  evaluation env report the true return. Evaluation uses the deterministic policy (the mode of π),
  10 episodes.
- The three configs share the env section (shaping, observation normalization, 8 envs), γ = 0.99,
  64×64 tanh networks and the env-steps budget. Each keeps its algorithm's usual settings: TRPO
  2048-step batches, GAE λ = 0.98, δ = 0.01 and 10×16 critic minibatches. A2C uses SB3's settings
  (40-step batches, n = 5, RMSprop 7e-4). REINFORCE uses reward-to-go on 2048-step batches with Adam
  3e-3. None of them was tuned for this comparison.
- Evaluations happen every 10,240 env steps in every arm (the least common multiple of the 2048- and
  40-step batches), so "env steps to first eval ≥ −110" has that resolution.

Run:  python tutorials/03_trpo_mountaincar.py
Budget:  PG_TORCHRL_TUTORIAL_BUDGET=tiny (CI, < 1 min, outputs to a temp dir) | full (default);
         PG_TORCHRL_TUTORIAL_OUT=<dir> overrides where the figures go (full default: docs/figures/).
"""
from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDictBase
from torch.nn.utils import parameters_to_vector
from torchrl.collectors import Collector

from _common import eval_curves, eval_means_table, key_equations, results_table, train_curves
from _setup import QUIET, budget_and_output
from pg_torchrl.app.config import TrainConfig, apply_overrides, config_differences, load_config, to_dict
from pg_torchrl.envs import make_env
from pg_torchrl.objectives.functional import standardize
from pg_torchrl.optim import trust_region_step
from pg_torchrl.optim.trust_region import flat_grad
from pg_torchrl.app.trainer import History, Trainer
from pg_torchrl.app.plotting import plot_curves
from pg_torchrl.envs.shaping import PotentialShaping, make_potential

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = {  # the three arms, in the seed's order
    "TRPO": ROOT / "configs" / "trpo_mountaincar.yaml",
    "A2C": ROOT / "configs" / "a2c_mountaincar.yaml",
    "REINFORCE": ROOT / "configs" / "reinforce_mountaincar.yaml",
}
SOLVED = -110.0  # MountainCar-v0's reward threshold
EVAL_EVERY = 10_240  # env steps between evaluations: lcm(2048, 40), the same in every arm


@dataclass(frozen=True)
class Budget:
    seeds: tuple[int, ...]  # training seeds per algorithm
    total_frames: int  # env steps per training run (a multiple of EVAL_EVERY)


BUDGETS = {
    "tiny": Budget(seeds=(0, 1), total_frames=EVAL_EVERY),
    "full": Budget(seeds=(0, 1, 2, 3), total_frames=30 * EVAL_EVERY),
}

# ---------------------------------------------------------------------------------------------------
# Part 2a — the shaping of eqs. (6)–(7), checked on recorded episodes.
# ---------------------------------------------------------------------------------------------------
def record_episode(cfg: TrainConfig, policy: str, seed: int) -> TensorDictBase:
    """One MountainCar episode (≤ 200 steps) through the shaped env the trainer builds (eq. 6)."""
    potential = make_potential(cfg.env.shaping, cfg.env.shaping_scale)
    env = make_env(cfg.env.id, 1, seed=seed,
                   reward_shaping=PotentialShaping(potential, gamma=cfg.estimator.gamma))
    gen = torch.Generator().manual_seed(seed)

    def act(td: TensorDictBase) -> TensorDictBase:
        if policy == "random":
            action = torch.randint(0, 3, (1,), generator=gen)
        else:  # "pump": push in the direction of the velocity (accelerate right if v > 0, else left)
            action = torch.where(td["observation"][:, 1] > 0, 2, 0)
        return td.set("action", action)

    episode = env.rollout(250, policy=act, break_when_any_done=True)
    env.close()
    return episode[0]


def check_shaping(cfg: TrainConfig) -> None:
    gamma = cfg.estimator.gamma
    potential = make_potential(cfg.env.shaping, cfg.env.shaping_scale)
    print(f"## Part 2a — the telescoping of the shaped return (eq. 7): Φ = {cfg.env.shaping} × "
          f"{cfg.env.shaping_scale}, γ = {gamma}\n")
    print("| policy | steps T | terminated | true Σγᵗrₜ | shaped Σγᵗr'ₜ | −Φ(s₀) | γᵀΦ(s_T)(1 − term) | "
          "Σγᵗrₜ − Φ(s₀) + γᵀΦ(s_T)(1 − term) | difference | undiscounted true / shaped |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for policy, seed in (("pump", 0), ("random", 0)):
        ep = record_episode(cfg, policy, seed)
        shaped = ep["next", "reward"].reshape(-1).double()
        true_cum = ep["next", "episode_reward"].reshape(-1).double()  # running true return
        true = torch.diff(true_cum, prepend=torch.zeros(1, dtype=torch.float64))
        T = shaped.numel()
        disc = gamma ** torch.arange(T, dtype=torch.float64)
        phi0 = float(potential(ep["observation"][0]))
        phiT = float(potential(ep["next", "observation"][-1]))
        term = bool(ep["next", "terminated"][-1])
        lhs = float((disc * shaped).sum())
        tail = 0.0 if term else gamma**T * phiT
        rhs = float((disc * true).sum()) - phi0 + tail
        print(f"| {policy} | {T} | {term} | {float((disc * true).sum()):.4f} | {lhs:.4f} | {-phi0:.4f} | "
              f"{tail:.4f} | {rhs:.4f} | {lhs - rhs:+.1e} | {float(true.sum()):.0f} / {float(shaped.sum()):.2f} |")
        assert abs(lhs - rhs) < 1e-3, (policy, lhs, rhs)
        assert torch.all(true == -1.0), "MountainCar's true reward is −1 every step"
    print("\n(true rₜ is read from the env's running, unshaped `episode_reward`; the shaped r'ₜ is the reward the "
          "learner sees. 'pump' pushes in the direction of the velocity and reaches the flag; 'random' is "
          "cut by the 200-step limit, where the term γᵀΦ(s_T) remains.)\n")


# ---------------------------------------------------------------------------------------------------
# Part 2b — one trust-region step (eqs. 1–5) on a real batch.
# ---------------------------------------------------------------------------------------------------
@torch.no_grad()
def set_flat(params: list[torch.nn.Parameter], vector: torch.Tensor) -> None:
    """Copy a flat vector into the parameters in place. (``vector_to_parameters`` would make them views of
    ``vector``, and the in-place line search would then overwrite our saved θ_old.)"""
    i = 0
    for p in params:
        p.copy_(vector[i : i + p.numel()].view_as(p))
        i += p.numel()


def check_trust_region(cfg: TrainConfig, work: Path) -> None:
    trainer = Trainer(cfg, run_dir=work / "trust_region_check")  # the policy at initialization
    fpb = cfg.collector.frames_per_batch
    collector = Collector(trainer.env, trainer.actor, frames_per_batch=fpb, total_frames=fpb,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    trainer.estimator(batch)  # GAE advantages (the loss standardizes them: loss.normalize_advantage)
    flat = batch.reshape(-1)
    loss = trainer.loss  # TRPOLoss
    params = trainer.update.actor_params
    old = parameters_to_vector(params).detach().clone()
    t = cfg.trpo

    print(f"## Part 2b — one trust-region step on one batch ({fpb} env steps of the initial policy, "
          f"{old.numel()} actor parameters, CG ≤ {t.cg_iterations} iterations, β = {t.backtrack_coeff}, "
          f"≤ {t.max_backtracks} candidates; every row starts from the same θ_old)\n")
    surrogate_old = float(loss.surrogate_loss(flat).detach())
    kl_old = float(loss.mean_kl(flat).detach())
    # eq. (1): at θ_old the surrogate's gradient is the ordinary policy gradient (1/N) Σ ∇log π Â
    g_sur = flat_grad(-loss.surrogate_loss(flat), params)
    log_prob = trainer.actor.get_dist(flat).log_prob(flat["action"]).reshape(-1)
    adv = standardize(flat["advantage"]) if loss.normalize_advantage else flat["advantage"]
    g_pg = flat_grad((log_prob * adv.reshape(-1)).mean(), params)
    rel = float((g_sur - g_pg).norm() / g_pg.norm())
    print(f"At θ_old: L(θ_old) = {-surrogate_old:+.2e} (advantages standardized to mean 0), "
          f"D̄_KL(θ_old) = {kl_old:.1e}; ‖∇L(θ_old) − (1/N)Σ∇log π Â‖ / ‖∇L‖ = {rel:.1e}.\n")
    assert abs(kl_old) < 1e-6 and rel < 1e-4

    print("| δ | damping λ | line search | accepted | backtracks k | step βᵏ | predicted ½Δᵀ(F+λI)Δ = β²ᵏδ | measured D̄_KL | D̄_KL ≤ δ | "
          "predicted gain gᵀ(βᵏΔ) | actual gain L(θ) − L(θ_old) | ratio | CG residual |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    rows = [(0.01, t.damping, True), (0.1, t.damping, True), (1.0, t.damping, True), (10.0, t.damping, True),
            (0.1, 0.001, True), (1.0, 0.001, True), (1.0, 0.001, False)]
    for max_kl, damping, line_search in rows:
        set_flat(params, old)  # every row starts from the same θ_old
        res = trust_region_step(
            params, lambda: loss.surrogate_loss(flat), lambda: loss.mean_kl(flat),
            max_kl=max_kl, cg_iterations=t.cg_iterations, cg_residual_tol=t.cg_residual_tol, damping=damping,
            backtrack_coeff=t.backtrack_coeff, max_backtracks=t.max_backtracks, line_search=line_search,
        )
        with torch.no_grad():  # recompute from scratch what the step reports
            kl = float(loss.mean_kl(flat))
            gain = surrogate_old - float(loss.surrogate_loss(flat))
        assert abs(kl - res.kl) <= 1e-5 * max(1.0, kl) and abs(gain - res.improvement) <= 1e-5 * max(1.0, abs(gain)), \
            (kl, res.kl, gain, res.improvement)
        if line_search:
            assert not res.accepted or (kl <= max_kl and gain > 0), "an accepted TRPO step obeys (5)"
            if not res.accepted:
                assert torch.equal(parameters_to_vector(params), old), "a rejected step restores θ_old exactly"
        print(f"| {max_kl} | {damping} | {line_search} | {res.accepted} | {res.backtracks} | {res.step_fraction:.3f} | "
              f"{res.step_fraction**2 * max_kl:.4f} | {kl:.4f} | {kl <= max_kl} | {res.expected_improvement:.4f} | "
              f"{gain:.4f} | {res.improvement_ratio:.2f} | {res.cg_residual:.1e} |")
    set_flat(params, old)
    print("\n(gain is in units of the standardized advantage. The quadratic model uses the damped F + λI, so it "
          "overestimates ½ΔᵀFΔ. The first four rows use the config's λ; with a small λ the model is "
          "closer to F, the full step overshoots more often, and the line search backtracks. The last row is the "
          "natural policy gradient: the full step, taken without the line search of eq. (5).)\n")


# ---------------------------------------------------------------------------------------------------
# Part 3 — the comparison: 3 algorithms × several seeds, true deterministic evaluation return.
# ---------------------------------------------------------------------------------------------------
def arm_config(base: TrainConfig, seed: int, budget: Budget) -> TrainConfig:
    fpb = base.collector.frames_per_batch
    assert EVAL_EVERY % fpb == 0 and budget.total_frames % EVAL_EVERY == 0
    return apply_overrides(base, [f"collector.total_frames={budget.total_frames}",
                                  f"eval.interval={EVAL_EVERY // fpb}", f"seed={seed}"])


def run_comparison(bases: dict[str, TrainConfig], budget: Budget, work: Path, out_dir: Path) -> list[Path]:
    print("## Part 3 — TRPO vs A2C vs REINFORCE on MountainCar-v0, shaped training reward, true evaluation "
          "return\n")
    print(f"{budget.total_frames} env steps per run, seeds {list(budget.seeds)}, deterministic evaluation "
          f"({bases['TRPO'].eval.episodes} episodes, true return) every {EVAL_EVERY} env steps.")
    ref = arm_config(bases["TRPO"], 0, budget)
    ref_env = to_dict(ref)["env"]
    for name, base in bases.items():
        cfg = arm_config(base, 0, budget)
        assert to_dict(cfg)["env"] == ref_env, f"{name}: the env section (shaping, normalization) differs"
        assert cfg.estimator.gamma == ref.estimator.gamma and cfg.model.hidden_sizes == ref.model.hidden_sizes
        print(f"{name}: {CONFIGS[name].name}; env = {ref_env} (identical in every arm)"
              + ("" if name == "TRPO" else f"; differs from TRPO in {config_differences(ref, cfg)}"))
    print()
    results: dict[str, list[tuple[History, dict]]] = {}
    start = time.perf_counter()
    for name, base in bases.items():
        t0 = time.perf_counter()
        for seed in budget.seeds:
            trainer = Trainer(arm_config(base, seed, budget), run_dir=work / f"{name}_s{seed}")
            summary = trainer.train()
            results.setdefault(name, []).append((trainer.history, summary))
        fps = np.mean([s["fps"] for _, s in results[name]])
        print(f"({name}: {len(budget.seeds)} runs in {time.perf_counter() - t0:.0f} s, {fps:.0f} frames/s while "
              "training)")
    print(f"(all runs: {time.perf_counter() - start:.0f} s)\n")

    total = budget.total_frames
    evals, train = eval_curves(results), train_curves(results)
    title = "MountainCar-v0, height shaping (scale 30) for training, true return"
    pngs = [
        plot_curves(evals, grid=np.linspace(EVAL_EVERY, total, 100), path=out_dir / "trpo_mountaincar.png",
                    title=f"{title}\ndeterministic evaluation (mean, min–max over seeds)",
                    ylabel="true evaluation return (10 episodes)"),
        plot_curves(train, grid=np.linspace(EVAL_EVERY, total, 100), path=out_dir / "trpo_mountaincar_train.png",
                    title=f"{title}\ntraining episodes, stochastic policy (mean, min–max over seeds)",
                    ylabel="true training episode return"),
    ]
    print(results_table({(name,): runs for name, runs in results.items()}, columns=["algorithm"], solved=SOLVED,
                        best=True, note="−200 means the flag was never reached in any evaluation episode"))
    print(eval_means_table(results))
    return pngs


def main() -> None:
    name, budget, out_dir = budget_and_output(BUDGETS, "03")
    print(f"# Tutorial 3 — TRPO vs A2C vs REINFORCE on MountainCar-v0 (budget={name}, figures in {out_dir})\n")
    print(key_equations(__doc__))
    start = time.perf_counter()
    bases = {k: load_config(path, QUIET) for k, path in CONFIGS.items()}  # read once
    check_shaping(bases["TRPO"])
    with tempfile.TemporaryDirectory(prefix="pg_torchrl_runs_") as work:
        check_trust_region(bases["TRPO"], Path(work))
        pngs = run_comparison(bases, budget, Path(work), out_dir)
    for png in pngs:
        print(f"figure: {png}")
    print(f"\ntotal time: {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
