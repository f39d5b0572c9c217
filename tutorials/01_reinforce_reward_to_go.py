"""Tutorial 1 — REINFORCE: full return vs reward-to-go vs a learned baseline, measured.

Source: the seed derivation, "Stepping Through Policy Gradients: From REINFORCE to PPO" (May 2025),
section "REINFORCE" and "High Variance in the Gradient Estimate", Figure 1. The seed claims that the
reward-to-go estimator "has lower variance" and "provides a much stronger learning signal compared to the
full return, leading to faster policy improvement", but shows only a learning curve. This script
measures the variance claim directly, for a fixed policy, and then reruns Figure 1 with several seeds.

Key equations (numbered as the code below refers to them):

    (1) ∇θJ(θ) = E_τ[ Σₜ ∇θ log πθ(aₜ|sₜ) · R(τ) ],     R(τ) = Σ_{t=0}^{T−1} γᵗ rₜ      full return
    (2) ∇θJ(θ) ≈ E_τ[ Σₜ ∇θ log πθ(aₜ|sₜ) · Gₜ ],        Gₜ = Σ_{k=0}^{T−t−1} γᵏ r_{t+k}  reward-to-go
    (3) ∇θJ(θ) ≈ E_τ[ Σₜ ∇θ log πθ(aₜ|sₜ) · (Gₜ − b(sₜ)) ],  b(s) = V_φ(s),
        V_φ fitted by regression:  min_φ Σᵢ (V_φ(sᵢ) − Gᵢ)²                               baseline
    (4) L(θ) = −(1/N) Σᵢ log πθ(aᵢ|sᵢ) · Âᵢ,   Âᵢ ∈ {R(τ), Gₜ, Gₜ − V_φ(sₜ)}   (ReinforceLoss; N transitions)
    (5) for K independent batches k with gradient ĝₖ = ∇θL on batch k, ḡ = (1/K) Σₖ ĝₖ:
        total variance  tr Σ̂ = 1/(K−1) Σₖ ‖ĝₖ − ḡ‖²,   signal ‖ḡ‖²,   SNR = ‖ḡ‖² / tr Σ̂.

Facts that shape the comparison (read these before the numbers):

- (1) is unbiased for the discounted objective J(θ) = E[Σₜ γᵗ rₜ] for any γ. (2) and (3) drop the γᵗ
  weight of step t, so for γ < 1 they follow a slightly different (the usual) surrogate; they are
  unbiased for J only with γ = 1 (see the docstring of ``RewardToGoEstimator``). The variance
  measurement below is therefore done at both γ = 0.99 (the config's value, what training uses) and
  γ = 1 (where all three estimators have the same expectation).
- With a critic, ``RewardToGoEstimator`` bootstraps where an episode is cut without terminating: at a
  time-limit truncation (step 500 of CartPole-v1) and at the batch end. We only feed it finished
  episodes (``FinishedEpisodes``), so the only bootstrap left is at truncations; the script counts them.
- ``ReinforceLoss`` averages over transitions (4), not episodes; the ratio between estimators is what
  matters, not the absolute scale.
- Standardizing the advantage over the batch (``loss.normalize_advantage: true`` in
  ``configs/reinforce_cartpole.yaml``) subtracts the batch mean: for the full return that is itself a
  baseline, the constant b = mean R(τ). So the Figure 1 rerun is done twice, each time with the setting
  equal in both arms: standardized (the config as shipped) and raw (the seed's plain REINFORCE). SNR is
  scale-free, so standardized and raw estimators can be compared by SNR; their variances cannot.

Run:  python tutorials/01_reinforce_reward_to_go.py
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
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector

from _common import eval_curves, fit_critic, key_equations, results_table, train_curves
from _setup import QUIET, budget_and_output
from pg_torchrl.app.config import TrainConfig, config_differences, load_config
from pg_torchrl.data import FinishedEpisodes
from pg_torchrl.envs import make_env
from pg_torchrl.objectives import ReinforceLoss
from pg_torchrl.app.trainer import History, Trainer
from pg_torchrl.app.plotting import plot_curves
from pg_torchrl.value import FullReturnEstimator, RewardToGoEstimator
from pg_torchrl.value.functional import full_return, reward_to_go

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "reinforce_cartpole.yaml"
FULL_RETURN_CONFIG = ROOT / "configs" / "reinforce_cartpole_full_return.yaml"  # used if it exists
SOLVED = 475.0  # CartPole-v1's reward threshold


@dataclass(frozen=True)
class Budget:
    seeds: tuple[int, ...]  # training seeds per arm
    total_frames: int  # env steps per training run (a multiple of frames_per_batch = 4000)
    eval_interval: int  # evaluate every k iterations (k × 4000 env steps)
    pretrain_frames: int  # training of the fixed policy whose gradient variance we measure
    fit_batches: int  # batches used only to fit the baseline V_φ
    grad_batches: int  # K, independent batches per gradient estimate
    critic_steps: int  # Adam steps of the baseline regression
    bootstrap: int  # resamples for the confidence intervals


BUDGETS = {
    "tiny": Budget(seeds=(0, 1), total_frames=8_000, eval_interval=1, pretrain_frames=8_000,
                   fit_batches=2, grad_batches=4, critic_steps=100, bootstrap=200),
    "full": Budget(seeds=tuple(range(8)), total_frames=160_000, eval_interval=2, pretrain_frames=20_000,
                   fit_batches=10, grad_batches=50, critic_steps=2000, bootstrap=2000),
}

# ---------------------------------------------------------------------------------------------------
# Part 2 — the code that implements (1)–(3), checked on a batch small enough to do by hand.
# ---------------------------------------------------------------------------------------------------
class _Constant(torch.nn.Module):
    """A stand-in critic: V(s) = c for every state."""

    def __init__(self, c: float):
        super().__init__()
        self.c = c

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.full((*obs.shape[:-1], 1), self.c)


def check_kernels() -> None:
    """γ = 0.5, four rewards of 1, one env, the first episode terminates after step 1 and the second is
    cut by the end of the batch (not done).

    By hand, Gₜ = rₜ + γ(1 − doneₜ)Gₜ₊₁ from the back:
        G₃ = 1;  G₂ = 1 + 0.5·1 = 1.5;  G₁ = 1 (done);  G₀ = 1 + 0.5·1 = 1.5   →  [1.5, 1, 1.5, 1]
    and R(τ) is G at the episode's first step:  [G₀, G₀, G₂, G₂] = [1.5, 1.5, 1.5, 1.5].
    With a critic V ≡ 2 the unfinished episode bootstraps at the batch end:
        G₃ = 1 + 0.5·V(s'₃) = 2,  G₂ = 1 + 0.5·G₃ = 2,  so Gₜ − V(sₜ) = [−0.5, −1, 0, 0].
    """
    reward = torch.ones(1, 4, 1)  # [B=1, T=4, 1]
    done = torch.tensor([[[False], [True], [False], [False]]])
    gamma = 0.5
    g = reward_to_go(reward, done, gamma)  # eq. (2)
    r = full_return(reward, done, gamma)  # eq. (1)
    expected_g, expected_r = [1.5, 1.0, 1.5, 1.0], [1.5, 1.5, 1.5, 1.5]
    print("## Part 2 — the kernels on a hand-made batch (γ=0.5, rewards [1,1,1,1], done after step 1)\n")
    print("| step t | done | reward_to_go | by hand | full_return | by hand |")
    print("|---|---|---|---|---|---|")
    for t in range(4):
        print(f"| {t} | {bool(done[0, t, 0])} | {g[0, t, 0]:.2f} | {expected_g[t]:.2f} | "
              f"{r[0, t, 0]:.2f} | {expected_r[t]:.2f} |")
    assert g.flatten().tolist() == expected_g, g.flatten().tolist()
    assert r.flatten().tolist() == expected_r, r.flatten().tolist()

    # The estimator module around the same kernel, with a baseline (eq. 3): note the bootstrap at the cut.
    td = TensorDict(
        {
            "observation": torch.zeros(1, 4, 1),
            "next": {"observation": torch.zeros(1, 4, 1), "reward": reward, "done": done, "terminated": done},
        },
        batch_size=[1, 4],
    )
    critic = TensorDictModule(_Constant(2.0), in_keys=["observation"], out_keys=["state_value"])
    adv = RewardToGoEstimator(gamma=gamma, value_network=critic)(td)["advantage"].flatten().tolist()
    print(f"\nRewardToGoEstimator(gamma=0.5, value_network=V≡2) advantage: {adv} (by hand [-0.5, -1.0, 0.0, 0.0])\n")
    assert adv == [-0.5, -1.0, 0.0, 0.0], adv


# ---------------------------------------------------------------------------------------------------
# Part 3 — the measurement the seed only claims: gradient variance for one fixed policy.
# ---------------------------------------------------------------------------------------------------
def collect_finished_batches(actor, cfg: TrainConfig, n_batches: int, seed: int) -> list[TensorDictBase]:
    """``n_batches`` consecutive collector batches of the fixed policy, each passed through one
    ``FinishedEpisodes`` (as the training pipeline does): every episode is trained on in exactly one batch,
    the one in which it finishes, so the batches are independent samples of the batch gradient."""
    env = make_env(cfg.env.id, cfg.env.num_envs, seed=seed)
    torch.manual_seed(seed)
    fpb = cfg.collector.frames_per_batch
    collector = Collector(env, actor, frames_per_batch=fpb, total_frames=n_batches * fpb,
                          auto_register_policy_transforms=False)
    episodes = FinishedEpisodes()
    batches = [episodes(batch.clone()) for batch in collector]
    collector.shutdown()
    return batches


def finished_returns(batches: list[TensorDictBase], gamma: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The finished steps of ``batches``: their states ``[N, 4]`` and reward-to-go Gₜ (eq. 2) ``[N, 1]``."""
    obs = torch.cat([b["observation"][b["mask"]] for b in batches])
    g = torch.cat([reward_to_go(b["next", "reward"], b["next", "done"], gamma)[b["mask"]] for b in batches])
    return obs, g


def explained_variance(critic, batches: list[TensorDictBase], gamma: float) -> float:
    """1 − Var[G − V] / Var[G] over the finished steps of ``batches``."""
    with torch.no_grad():
        obs, g = finished_returns(batches, gamma)
        v = critic.module(obs)
    return float(1 - (g - v).var() / g.var())


def batch_gradient(loss: ReinforceLoss, estimator, batch: TensorDictBase, params) -> torch.Tensor:
    """ĝ = ∇θ L(θ) (eq. 4) on the finished steps of one batch, flattened over the actor's parameters.
    The estimator writes ``advantage`` into a shallow copy, as the trainer's update does."""
    td = batch.copy()
    estimator(td)
    flat = td[td["mask"]]
    grads = torch.autograd.grad(loss(flat)["loss_objective"], params)
    return torch.cat([g.reshape(-1) for g in grads])


def snr_stats(g: torch.Tensor) -> dict[str, float]:
    """Eq. (5) for a [K, P] stack of gradients; ``‖ḡ‖² − tr Σ̂/K`` is an unbiased estimate of ‖E ĝ‖²."""
    k = g.shape[0]
    mean = g.mean(0)
    total_var = float(g.var(0, correction=1).sum())
    signal = float(mean.pow(2).sum())
    if total_var == 0.0:  # a bootstrap resample that drew one batch K times
        return {"total_var": 0.0, "signal": signal, "snr": float("nan"), "snr_debiased": float("nan")}
    return {"total_var": total_var, "signal": signal, "snr": signal / total_var,
            "snr_debiased": (signal - total_var / k) / total_var}


def measure_gradient_variance(budget: Budget, work: Path) -> None:
    torch.set_num_threads(1)
    # One fixed policy: the config's REINFORCE, trained briefly so that episodes are long enough (~100
    # steps) for the estimators to differ; its parameters do not change during the measurement.
    cfg = load_config(CONFIG, [*QUIET, f"collector.total_frames={budget.pretrain_frames}", "eval.interval=0",
                               "seed=0"])
    trainer = Trainer(cfg, run_dir=work / "fixed_policy")
    summary = trainer.train()
    actor = trainer.actor
    params = [p for p in actor.parameters() if p.requires_grad]
    n_params = sum(p.numel() for p in params)

    batches = collect_finished_batches(actor, cfg, budget.fit_batches + budget.grad_batches, seed=1234)
    fit, measure = batches[: budget.fit_batches], batches[budget.fit_batches:]
    k = len(measure)
    lengths = torch.cat([b["next", "step_count"][b["next", "done"] & b["mask"].unsqueeze(-1)] for b in measure])
    truncated = sum(int((b["next", "truncated"] & b["mask"].unsqueeze(-1)).sum()) for b in measure)
    transitions = [int(b["mask"].sum()) for b in measure]
    print("## Part 3 — variance of the policy-gradient estimate for one fixed policy\n")
    print(f"Fixed policy: the config's REINFORCE after {summary['frames']} env steps (seed 0), deterministic "
          f"eval return {summary['eval_return']:.1f}; {n_params} actor parameters.")
    print(f"K = {k} independent batches of {cfg.collector.frames_per_batch} collected steps "
          f"({cfg.env.num_envs} envs), finished episodes only: {len(lengths)} episodes, mean length "
          f"{lengths.float().mean():.1f}, {np.mean(transitions):.0f} ± {np.std(transitions):.0f} transitions per "
          f"batch, {truncated} truncated at the time limit (the only place the critic bootstraps). "
          f"The baseline V_φ is fitted on {budget.fit_batches} other batches.\n")

    losses = {False: ReinforceLoss(actor), True: ReinforceLoss(actor, normalize_advantage=True)}
    rows = []
    for gamma in (0.99, 1.0):
        # eq. (3): V_φ by least squares on the fit batches' Gₜ, with the config's critic architecture
        critic = fit_critic(*finished_returns(fit, gamma), env_id=cfg.env.id, hidden_sizes=cfg.model.hidden_sizes,
                            activation=cfg.model.activation, steps=budget.critic_steps, seed=0)
        ev_fit, ev_held = explained_variance(critic, fit, gamma), explained_variance(critic, measure, gamma)
        print(f"γ={gamma}: baseline explained variance {ev_fit:.2f} on its fit batches, {ev_held:.2f} on the K "
              "measurement batches")
        estimators = {  # name: (estimator, standardized by the loss)
            "full return R(τ)": (FullReturnEstimator(gamma=gamma), False),  # eq. (1)
            "reward-to-go Gₜ": (RewardToGoEstimator(gamma=gamma), False),  # eq. (2)
            "reward-to-go − V_φ(sₜ)": (RewardToGoEstimator(gamma=gamma, value_network=critic), False),  # eq. (3)
            "full return, standardized": (FullReturnEstimator(gamma=gamma), True),
            "reward-to-go, standardized": (RewardToGoEstimator(gamma=gamma), True),
        }
        grads = {name: torch.stack([batch_gradient(losses[std], est, b, params) for b in measure]).double()
                 for name, (est, std) in estimators.items()}
        # paired bootstrap over batches for SNR ÷ SNR(full return): every estimator saw the same batches
        rng = np.random.default_rng(0)
        idx = rng.integers(k, size=(budget.bootstrap, k))
        snr_boot = {name: np.array([snr_stats(g[i])["snr"] for i in idx]) for name, g in grads.items()}
        base = snr_stats(grads["full return R(τ)"])["snr"]
        for name, g in grads.items():
            st = snr_stats(g)
            if name == "full return R(τ)":
                rows.append((gamma, name, st, "1 (reference)"))
                continue
            lo, hi = np.nanpercentile(snr_boot[name] / snr_boot["full return R(τ)"], [2.5, 97.5])
            rows.append((gamma, name, st, f"{st['snr'] / base:.2f} [{lo:.2f}, {hi:.2f}]"))
    print()
    print("| γ | estimator | total variance tr Σ̂ | ‖ḡ‖² | SNR = ‖ḡ‖²/tr Σ̂ | debiased SNR | "
          "SNR ÷ SNR(full return) [95% CI] |")
    print("|---|---|---|---|---|---|---|")
    for gamma, name, st, ratio in rows:
        print(f"| {gamma} | {name} | {st['total_var']:.4g} | {st['signal']:.4g} | {st['snr']:.4f} | "
              f"{st['snr_debiased']:.4f} | {ratio} |")
    print(f"\ntr Σ̂ and ‖ḡ‖² are per batch, in units of the loss (4); standardized rows are on another scale, so "
          f"compare them by SNR only. E‖ḡ‖² = ‖E ĝ‖² + tr Σ/K, so SNR ≥ ~1/K = {1 / k:.3f} even with no signal; "
          f"the debiased SNR subtracts that floor. CI: {budget.bootstrap} paired bootstrap resamples of the K "
          "batches.\n")


# ---------------------------------------------------------------------------------------------------
# Part 4 — Figure 1 rerun: REINFORCE on CartPole-v1, reward-to-go vs full return, several seeds.
# ---------------------------------------------------------------------------------------------------
def arm_config(estimator: str, seed: int, normalize: bool, budget: Budget) -> TrainConfig:
    overrides = [*QUIET, f"collector.total_frames={budget.total_frames}", f"eval.interval={budget.eval_interval}",
                 f"seed={seed}", f"estimator.name={estimator}", f"loss.normalize_advantage={normalize}"]
    path = FULL_RETURN_CONFIG if estimator == "full_return" and FULL_RETURN_CONFIG.is_file() else CONFIG
    return load_config(path, overrides)


def run_figure1(budget: Budget, work: Path, out_dir: Path) -> list[Path]:
    arms = {"reward-to-go": "reward_to_go", "full return": "full_return"}
    settings = {"standardized": True, "raw": False}
    print("## Part 4 — Figure 1 rerun: REINFORCE on CartPole-v1\n")
    src = FULL_RETURN_CONFIG.name if FULL_RETURN_CONFIG.is_file() else f"{CONFIG.name} + estimator.name=full_return"
    print(f"Config {CONFIG.name} (full-return arm: {src}); {budget.total_frames} env steps per run, seeds "
          f"{list(budget.seeds)}, deterministic evaluation (10 episodes) every {budget.eval_interval * 4000} steps.")
    for setting, normalize in settings.items():
        diff = config_differences(arm_config("reward_to_go", 0, normalize, budget),
                                  arm_config("full_return", 0, normalize, budget))
        note = "" if diff == ["estimator.name"] else "  WARNING: the arms are not otherwise equal"
        print(f"normalize_advantage={normalize} ({setting}): the two arms' configs differ in {diff}{note}")
    print()

    results: dict[tuple[str, str], list[tuple[History, dict]]] = {}
    for setting, normalize in settings.items():
        start = time.perf_counter()
        for label, estimator in arms.items():
            for seed in budget.seeds:
                cfg = arm_config(estimator, seed, normalize, budget)
                trainer = Trainer(cfg, run_dir=work / f"{setting}_{estimator}_s{seed}")
                summary = trainer.train()
                results.setdefault((setting, label), []).append((trainer.history, summary))
        print(f"({setting}: {2 * len(budget.seeds)} runs in {time.perf_counter() - start:.0f} s)")

    pngs = []
    fpb, total = 4000, budget.total_frames
    for setting, normalize in settings.items():
        suffix = "" if normalize else "_raw"
        by_arm = {label: results[(setting, label)] for label in arms}
        train, evals = train_curves(by_arm), eval_curves(by_arm)
        title = f"REINFORCE on CartPole-v1, normalize_advantage={normalize}"
        pngs.append(plot_curves(train, grid=np.linspace(fpb, total, 100), path=out_dir / f"reinforce_reward_to_go{suffix}.png",
                                title=f"{title}\ntraining episodes (mean, min–max over seeds)",
                                ylabel="training episode return"))
        first_eval = fpb * budget.eval_interval
        pngs.append(plot_curves(evals, grid=np.linspace(first_eval, total, 100),
                                path=out_dir / f"reinforce_reward_to_go{suffix}_eval.png",
                                title=f"{title}\ndeterministic evaluation (mean, min–max over seeds)",
                                ylabel="evaluation return (10 episodes)"))

    rows = {(str(normalize), label): results[(setting, label)]
            for setting, normalize in settings.items() for label in arms}
    print()
    print(results_table(rows, columns=["normalize_advantage", "estimator"], solved=SOLVED))
    return pngs


def main() -> None:
    name, budget, out_dir = budget_and_output(BUDGETS, "01")
    print(f"# Tutorial 1 — REINFORCE: full return vs reward-to-go (budget={name}, figures in {out_dir})\n")
    print(key_equations(__doc__))
    start = time.perf_counter()
    check_kernels()
    with tempfile.TemporaryDirectory(prefix="pg_torchrl_runs_") as work:
        measure_gradient_variance(budget, Path(work))
        pngs = run_figure1(budget, Path(work), out_dir)
    for png in pngs:
        print(f"figure: {png}")
    print(f"\ntotal time: {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
