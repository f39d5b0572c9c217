"""Tutorial 4 — PPO vs TRPO vs A2C vs REINFORCE on MountainCar-v0 (the seed's Figure 3), measured.

Source: the seed derivation, "Stepping Through Policy Gradients: From REINFORCE to PPO" (May 2025),
section "PPO" and Figure 3: "I implemented PPO on the MountainCar environment and compared it [to] the
TRPO, A2C, and REINFORCE algorithms. The plot below shows that after enough training, PPO is able to reach
far better performance than the other algorithms." and the caption "PPO is able to learn from the sparse
reward signal and eventually reaches much higher performance than TRPO and A2C." This script reruns the
comparison over several seeds, with and without the reward shaping of Figure 2, and reports the true
return.

Key equations (numbered as the code below refers to them):

    (1) rₜ(θ) = πθ(aₜ|sₜ) / π_old(aₜ|sₜ)                                   rₜ(θ_old) = 1
    (2) L^CLIP(θ) = (1/N) Σₜ min(rₜ(θ) Âₜ, clip(rₜ(θ), 1 − ε, 1 + ε) Âₜ)    the clipped surrogate
    (3) L(θ, φ) = L^CLIP(θ) − c₁ (1/N) Σₜ (V_φ(sₜ) − Rₜ)² + c₂ (1/N) Σₜ H[πθ(·|sₜ)]   maximized per minibatch
    (4) where min(·) takes the clipped term — Âₜ > 0 with rₜ > 1 + ε, or Âₜ < 0 with rₜ < 1 − ε — its
        gradient is zero: the objective stops paying for moving πθ further from π_old on that transition.
        This is the "soft trust region": no constraint is enforced, but the incentive to leave it ends.
    (5) KL(π_old ‖ πθ) ≈ (1/N) Σₜ [(rₜ − 1) − log rₜ]   (k3; what PPOClipLoss reports as ``kl_approx``)

Facts that shape the comparison (read these before the numbers):

- MountainCar-v0 gives −1 per step until the car reaches x ≥ 0.5, with a 200-step time limit; "solved" is
  an average return ≥ −110. The deterministic evaluation (10 episodes, the mode of π) reports the true
  return in every arm.
- Two reward settings, the same for all four algorithms inside each: **unshaped** (the true reward, with
  observation normalization — what ``configs/ppo_mountaincar.yaml`` ships) and **shaped** (Figure 2's
  potential-based height shaping ×30 with observation normalization — what the TRPO, A2C and REINFORCE
  MountainCar configs ship; tutorial 3 explains it). Each arm otherwise keeps its shipped config (its
  batch shape, estimator, optimizer); the script asserts that the reward settings are identical.
- PPO runs RL Zoo's MountainCar settings (16 envs × 16 steps, 4 epochs × 4 minibatches of 64, GAE
  λ 0.98, Adam 3e-4, orthogonal init); the others their tutorial-3 settings. None was tuned for this
  comparison. Evaluations every 10,240 env steps (a multiple of every arm's batch).
- Part 1 looks at one PPO update on one real batch: per epoch, the clip fraction and the KL (5) with the
  clip and without it (the same epochs on the unclipped surrogate Σ rₜÂₜ), to see eq. (4) at work. At
  the config's learning rate the first update on MountainCar never reaches the clip; Part 1 uses 10× it.

Run:  python tutorials/04_ppo_mountaincar.py
Budget:  PG_TORCHRL_TUTORIAL_BUDGET=tiny (CI, < 1 min, outputs to a temp dir) | full (default);
         PG_TORCHRL_TUTORIAL_OUT=<dir> overrides where the figures go (full default: docs/figures/);
         PG_TORCHRL_TUTORIAL_WORKERS=<k> trains k runs at a time in separate processes (default 1).
"""
from __future__ import annotations

import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torchrl.collectors import Collector

from _common import eval_curves, eval_means_table, results_table
from _setup import QUIET, budget_and_output
from pg_torchrl.app.config import TrainConfig, apply_overrides, load_config, to_dict
from pg_torchrl.objectives.functional import importance_weighted_surrogate_loss, standardize
from pg_torchrl.app.trainer import History, Trainer
from pg_torchrl.app.plotting import plot_curves

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = {  # the four arms, in the seed's order
    "PPO": ROOT / "configs" / "ppo_mountaincar.yaml",
    "TRPO": ROOT / "configs" / "trpo_mountaincar.yaml",
    "A2C": ROOT / "configs" / "a2c_mountaincar.yaml",
    "REINFORCE": ROOT / "configs" / "reinforce_mountaincar.yaml",
}
SETTINGS = {  # the reward setting, applied to every arm alike
    "unshaped": ["env.shaping=none", "env.shaping_scale=1.0", "env.normalize_obs=true"],
    "shaped": ["env.shaping=height", "env.shaping_scale=30.0", "env.normalize_obs=true"],
}
SOLVED = -110.0  # MountainCar-v0's reward threshold
EVAL_EVERY = 10_240  # env steps between evaluations: a multiple of 2048, 256 and 40


@dataclass(frozen=True)
class Budget:
    seeds: tuple[int, ...]  # training seeds per algorithm and setting
    total_frames: int  # env steps per training run (a multiple of EVAL_EVERY)


BUDGETS = {
    "tiny": Budget(seeds=(0,), total_frames=EVAL_EVERY),
    "full": Budget(seeds=(0, 1, 2), total_frames=30 * EVAL_EVERY),
}

# ---------------------------------------------------------------------------------------------------
# Part 1 — one PPO update on one batch, with and without the clip (eqs. 2, 4, 5).
# ---------------------------------------------------------------------------------------------------
def log_ratio(actor, td) -> torch.Tensor:
    """ρₜ = log πθ(aₜ|sₜ) − log π_old(aₜ|sₜ), ``[N, 1]`` (Categorical: one action dim)."""
    lp = actor.get_dist(td.select(*actor.in_keys)).log_prob(td["action"])
    return (lp - td["action_log_prob"]).unsqueeze(-1)


def clip_at_work(cfg: TrainConfig, work: Path, epochs: int, lr_factor: float = 10.0) -> None:
    fpb = 2048
    cfg = apply_overrides(cfg, [f"optim.lr={cfg.optim.lr * lr_factor}", f"optim.critic_lr={cfg.optim.lr * lr_factor}"])
    rows = {}
    for clipped in (True, False):
        torch.manual_seed(0)
        trainer = Trainer(cfg, run_dir=work / f"clip_{clipped}")
        collector = Collector(trainer.env, trainer.actor, frames_per_batch=fpb, total_frames=fpb,
                              auto_register_policy_transforms=False)
        batch = next(iter(collector))
        collector.shutdown()
        update = trainer.update
        update.estimator(batch)
        flat = batch.reshape(-1)
        per_epoch = []
        mb_size = fpb // cfg.optim.num_minibatches
        for _ in range(epochs):
            for i in range(cfg.optim.num_minibatches):
                mb = flat[i * mb_size:(i + 1) * mb_size]
                if clipped:
                    out = update.loss(mb)  # −L^CLIP (2) + the critic term
                    loss = out["loss_objective"] + out["loss_critic"]
                else:  # −(1/N) Σ rₜÂₜ, the same normalized advantages, the same critic term
                    adv = standardize(mb["advantage"])
                    loss = importance_weighted_surrogate_loss(log_ratio(trainer.actor, mb), adv)
                    loss = loss + update.loss.critic_loss(mb)
                update.optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(update.params, cfg.optim.max_grad_norm)
                update.optimizer.step()
            with torch.no_grad():  # measured on the whole batch with the real ε, after the epoch
                cfg_eps = cfg.ppo.clip_epsilon
                log_r = log_ratio(trainer.actor, flat)
                r = log_r.exp()
                adv = flat["advantage"]
                outward = ((adv > 0) & (r > 1 + cfg_eps)) | ((adv < 0) & (r < 1 - cfg_eps))  # eq. (4)
                per_epoch.append((float(((r - 1).abs() > cfg_eps).float().mean()), float(outward.float().mean()),
                                  float(((r - 1) - log_r).mean()), float(r.min()), float(r.max())))
        rows[clipped] = per_epoch
    print(f"## Part 1 — one update on one batch ({fpb} env steps of the initial policy, "
          f"{cfg.optim.num_minibatches} minibatches per epoch, ε = {cfg.ppo.clip_epsilon}, Adam lr "
          f"{cfg.optim.lr:g} = {lr_factor:g}× the config's, so that ratios reach the clip within a few epochs)\n")
    print("| epoch | clipped: share |rₜ−1|>ε | clipped: share with zero gradient (4) | clipped: KL (5) | "
          "clipped: rₜ range | unclipped: share |rₜ−1|>ε | unclipped: KL (5) | unclipped: rₜ range |")
    print("|---|---|---|---|---|---|---|---|")
    for e, (c, u) in enumerate(zip(rows[True], rows[False]), start=1):
        print(f"| {e} | {c[0]:.3f} | {c[1]:.3f} | {c[2]:.2e} | [{c[3]:.2f}, {c[4]:.2f}] | {u[0]:.3f} | {u[2]:.2e} | "
              f"[{u[3]:.2f}, {u[4]:.2f}] |")
    print("\n(both runs start from the same θ_old and batch; the unclipped one maximizes Σ rₜÂₜ with the same "
          "optimizer, the TRPO surrogate without a trust region.)\n")


# ---------------------------------------------------------------------------------------------------
# Part 2 — the comparison: 4 algorithms × 2 reward settings × several seeds, true evaluation return.
# ---------------------------------------------------------------------------------------------------
def arm_config(base: TrainConfig, setting: str, seed: int, budget: Budget) -> TrainConfig:
    fpb = base.collector.frames_per_batch
    assert EVAL_EVERY % fpb == 0 and budget.total_frames % EVAL_EVERY == 0
    return apply_overrides(base, [*SETTINGS[setting], f"collector.total_frames={budget.total_frames}",
                                  f"eval.interval={EVAL_EVERY // fpb}", f"seed={seed}"])


def _train(job: tuple[str, str, TrainConfig, str]) -> tuple[str, str, History, dict]:
    name, setting, cfg, run_dir = job
    torch.set_num_threads(1)
    trainer = Trainer(cfg, run_dir=run_dir)
    summary = trainer.train()
    return name, setting, trainer.history, summary


def run_comparison(bases: dict[str, TrainConfig], budget: Budget, work: Path, out_dir: Path, workers: int):
    print("## Part 2 — PPO vs TRPO vs A2C vs REINFORCE on MountainCar-v0, true evaluation return\n")
    print(f"{budget.total_frames} env steps per run, seeds {list(budget.seeds)}, deterministic evaluation "
          f"(10 episodes, true return) every {EVAL_EVERY} env steps, {workers} run(s) at a time.\n")
    jobs = []
    for setting in SETTINGS:
        reward_keys = {k: v for k, v in to_dict(arm_config(bases["PPO"], setting, 0, budget))["env"].items()
                       if k in ("shaping", "shaping_scale", "normalize_obs")}
        for name, base in bases.items():
            cfg = arm_config(base, setting, 0, budget)
            env = to_dict(cfg)["env"]
            assert {k: env[k] for k in reward_keys} == reward_keys, (name, setting)
            jobs += [(name, setting, arm_config(base, setting, s, budget), str(work / f"{name}_{setting}_s{s}"))
                     for s in budget.seeds]
        print(f"{setting}: {reward_keys} in every arm")
    print()
    start = time.perf_counter()
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            finished = list(pool.map(_train, jobs))
    else:
        finished = [_train(job) for job in jobs]
    print(f"(all {len(jobs)} runs: {time.perf_counter() - start:.0f} s)\n")
    results: dict[str, dict[str, list[tuple[History, dict]]]] = {}
    for name, setting, history, summary in finished:
        results.setdefault(setting, {}).setdefault(name, []).append((history, summary))

    pngs = []
    for setting, by_algo in results.items():
        pngs.append(plot_curves(
            eval_curves(by_algo), grid=np.linspace(EVAL_EVERY, budget.total_frames, 100),
            path=out_dir / f"ppo_mountaincar_{setting}.png",
            title=f"MountainCar-v0, {setting} training reward, true return\ndeterministic evaluation "
                  "(mean, min–max over seeds)", ylabel="true evaluation return (10 episodes)"))
        print(f"### {setting} training reward\n")
        print(results_table({(name,): runs for name, runs in by_algo.items()}, columns=["algorithm"],
                            solved=SOLVED, best=True, fps=True,
                            note="−200: the flag was never reached in any evaluation episode; frames/s while "
                                 f"training, {workers} run(s) sharing the machine"))
        print(eval_means_table(by_algo))
    return pngs


def main() -> None:
    name, budget, out_dir = budget_and_output(BUDGETS, "04")
    workers = int(os.environ.get("PG_TORCHRL_TUTORIAL_WORKERS", "1"))
    if workers < 1:
        raise SystemExit(f"PG_TORCHRL_TUTORIAL_WORKERS={workers}: expected an integer >= 1")
    print(f"# Tutorial 4 — PPO vs TRPO vs A2C vs REINFORCE on MountainCar-v0 (budget={name}, figures in {out_dir})\n")
    start = time.perf_counter()
    bases = {k: load_config(path, QUIET) for k, path in CONFIGS.items()}  # read once
    with tempfile.TemporaryDirectory(prefix="pg_torchrl_runs_") as work:
        clip_at_work(bases["PPO"], Path(work), epochs=10 if name == "full" else 3)
        pngs = run_comparison(bases, budget, Path(work), out_dir, workers)
    for png in pngs:
        print(f"figure: {png}")
    print(f"\ntotal time: {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
