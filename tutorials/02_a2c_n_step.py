"""Tutorial 2 — A2C: the bias–variance trade-off of the n-step horizon, measured.

Source: the seed derivation, "Stepping Through Policy Gradients: From REINFORCE to PPO" (May 2025),
section "A2C" → "n-Step Returns and Bias-Variance Tradeoff". The seed claims: "as n increases, variance
grows but bias shrinks; in practice n is chosen (e.g., 5 or 20) to balance stable learning and sample
efficiency". It gives no measurement. This script measures bias and variance for n ∈ {1, 5, 20, ∞} at one
fixed policy with two fixed critics: A2C's own, imperfect one, and a more accurate one fitted to Monte
Carlo returns. It then trains A2C on CartPole-v1 with each n over several seeds.

Key equations (numbered as the code below refers to them):

    (1) Rₜ⁽ⁿ⁾ = Σ_{k=0}^{n−1} γᵏ r_{t+k} + γⁿ V_φ(s_{t+n})                              n-step return
        If the episode or the batch ends first, at step e < t+n, the window stops there:
        Rₜ⁽ⁿ⁾ = Σ_{k=0}^{e−t} γᵏ r_{t+k} + γ^{e−t+1} (1 − terminated_e) V_φ(s'_e).
        n = 1 is TD(0). n = ∞ (any n ≥ the batch length) is the Monte Carlo return Gₜ, bootstrapped
        only where the episode is cut without terminating.
    (2) Âₜ = Rₜ⁽ⁿ⁾ − V_φ(sₜ)                                                         advantage
    (3) Inside an episode the Monte Carlo return obeys Gₜ = Σ_{k<n} γᵏ r_{t+k} + γⁿ G_{t+n}, so
            Rₜ⁽ⁿ⁾ − Gₜ = γⁿ (V_φ(s_{t+n}) − G_{t+n})                   (0 if the episode ends first)
        and, given (sₜ, aₜ) = (s, a), with Q^π(s, a) = E[Gₜ | s, a]:
            bias_n(s, a) = E[Rₜ⁽ⁿ⁾ | s, a] − Q^π(s, a) = γⁿ E[V_φ(s_{t+n}) − V^π(s_{t+n}) | s, a]
            var_n(s, a)  = Var[Rₜ⁽ⁿ⁾ | s, a] = Var[Σ_{k<n} γᵏ r_{t+k} + γⁿ V_φ(s_{t+n}) | s, a]
        The bias is the critic's error n steps ahead, discounted by γⁿ. It shrinks with n if that error
        does not grow with distance, and it is exactly 0 for n = ∞. The variance comes from the n − 1
        random actions after aₜ (and from the dynamics, which are deterministic in CartPole). So
        var_1 = 0 exactly in CartPole, and var_n grows with n. Âₜ has the same conditional variance as
        Rₜ⁽ⁿ⁾, since V_φ(sₜ) is fixed given sₜ. Its bias differs from bias_n by V^π(s) − V_φ(s), a
        state-only term that does not bias the policy gradient (the seed's "Baselines" argument).
    (4) ĝ = ∇θ L(θ),  L(θ) = −(1/N) Σₜ log πθ(aₜ|sₜ) Âₜ     (A2CLoss.loss_objective, N steps per batch)
        Over K independent batches: total variance tr Σ̂ = 1/(K−1) Σₖ ‖ĝₖ − ḡ‖², SNR = ‖ḡ‖² / tr Σ̂.
        Bias of the gradient: ḡ_n − ḡ_MC, paired on the same batches. Its squared norm is debiased by the
        noise of the paired differences: ‖E[ĝ_n − ĝ_MC]‖² ≈ ‖d̄‖² − tr Σ̂_d / K.

What is measured (Part 3), defined once:

- One fixed policy: the shipped A2C config (``configs/a2c_cartpole.yaml``, SB3's settings) trained
  briefly. Two fixed critics for it: A2C's own critic from that run, and a critic fitted by least
  squares to Monte Carlo returns of the same policy, so it is more accurate. The bias term in (3) is
  the critic's error, so the trade-off depends on which critic is used. Nothing is updated during the
  measurement.
- Per state–action pair. We take states s from the policy's own rollouts. For each s and each action
  a ∈ {0, 1}, we run K rollouts that start in the same CartPole state s, take a first, and then follow
  the stochastic policy to the end of the episode. We record R⁽ⁿ⁾ at the first step for every n, and the
  Monte Carlo return G of the same rollout. Q^π(s, a) is estimated by the mean of G over the K
  rollouts. Then:
  - Var = Var_k[Â⁽ⁿ⁾], with ddof = 1.
  - bias = mean_k[R⁽ⁿ⁾ − G], paired as in (3).
  - RMS bias = √mean(bias² − Var_k[R⁽ⁿ⁾ − G]/K). Subtracting Var/K removes the noise of the K-sample mean.
  - MSE = Var + bias², the mean squared error of R⁽ⁿ⁾ against Q^π(s, a). It is also Â's error, up to
    the baseline term.
  Every quantity is averaged over a ~ π(·|s) and over the sampled states; the ± is the standard error
  over states.
- Per batch (the learning-curve batch shape, 8 envs × 100 steps): K independent batches. Each comes
  from its own 8 envs, after a burn-in, so the batches share nothing. They give (4) for each n, with the
  Monte Carlo reference Gₜ − V_φ(sₜ) computed from the same episodes run to their end.

Facts that shape the comparison (read these before the numbers):

- The shipped config (8 envs × 5 steps = 40 frames per batch, ``windows: rollout``) cuts every window
  at the end of its 5-step batch. There, n = 20 and n = ∞ would be the same as n = 5. The learning
  curves (Part 4) therefore use 8 envs × 100 steps = 800 frames per batch and ``windows=fixed``, so that
  every step looks n steps ahead. The ∞ arm is ``estimator.name=reward_to_go`` with the critic: it
  bootstraps at time-limit truncations and at the batch end, so it is n = 100 for the first step of a
  batch and shorter for later steps. Everything else is the shipped config, equal in every arm (RMSprop
  7e-4, γ = 0.99, no advantage standardization). 800-frame batches mean 20× fewer updates per frame
  than SB3's A2C.
- CartPole's dynamics and rewards (+1 per step) are deterministic given the actions. Setting several
  envs to one state therefore gives independent rollouts of the policy from exactly that state. The
  CartPole time limit counts from the cloned state (500 steps). G stops there, without
  a bootstrap, so G differs from the infinite-horizon value by at most γ⁵⁰⁰ V ≈ 0.0066 V. R⁽∞⁾ does
  bootstrap there, so its "bias" is not exactly 0.

Run:  python tutorials/02_a2c_n_step.py
Budget:  PG_TORCHRL_TUTORIAL_BUDGET=tiny (CI, < 1 min, outputs to a temp dir) | full (default);
         PG_TORCHRL_TUTORIAL_OUT=<dir> overrides where the figures go (full default: docs/figures/).
"""
from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.envs import ExplorationType, set_exploration_type

from _common import eval_curves, fit_critic, key_equations, results_table, train_curves
from _setup import QUIET, budget_and_output
from pg_torchrl.app.config import TrainConfig, config_differences, apply_overrides, load_config
from pg_torchrl.envs import make_env
from pg_torchrl.objectives import A2CLoss
from pg_torchrl.app.trainer import History, Trainer
from pg_torchrl.app.plotting import plot_curves
from pg_torchrl.value import NStepEstimator, RewardToGoEstimator
from pg_torchrl.value.functional import n_step_return, reward_to_go

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "a2c_cartpole.yaml"
SOLVED = 475.0  # CartPole-v1's reward threshold
INF = math.inf
NS = (1, 5, 20, INF)  # the horizons compared
NUM_ENVS, STEPS_PER_BATCH = 8, 100  # the learning-curve batch: 8 envs × 100 steps = 800 frames
GAMMA = 0.99


@dataclass(frozen=True)
class Budget:
    seeds: tuple[int, ...]  # training seeds per n
    total_frames: int  # env steps per training run (a multiple of 800)
    eval_interval: int  # evaluate every k iterations (k × 800 env steps)
    pretrain_frames: int  # shipped-config A2C training of the fixed policy and critic
    states: int  # M, start states of the per-state measurement
    rollouts: int  # K, rollouts per (state, first action)
    grad_batches: int  # K, independent batches per gradient estimate
    fit_batches: int  # batches (8 envs × 100 steps) of Monte Carlo returns for the fitted critic
    fit_steps: int  # Adam steps of its regression


BUDGETS = {
    "tiny": Budget(seeds=(0, 1), total_frames=8_000, eval_interval=5, pretrain_frames=2_000,
                   states=16, rollouts=8, grad_batches=8, fit_batches=4, fit_steps=100),
    "full": Budget(seeds=tuple(range(5)), total_frames=200_000, eval_interval=10, pretrain_frames=10_000,
                   states=256, rollouts=32, grad_batches=128, fit_batches=64,
                   fit_steps=2000),
}

def label(n: float) -> str:
    return "∞" if n == INF else str(n)


# ---------------------------------------------------------------------------------------------------
# Part 2 — the code that implements (1)–(2), checked on a batch small enough to do by hand.
# ---------------------------------------------------------------------------------------------------
def n_step_loop(r, v, done, term, gamma, n, windows="fixed") -> list[float]:
    """Eq. (1) written as a loop over t for one row: the reference the vectorized kernel must match."""
    T, out = len(r), []
    for t in range(T):
        end = (t // n + 1) * n - 1 if windows == "rollout" else t + n - 1  # where the horizon cuts
        e, ret, disc = min(end, T - 1), 0.0, 1.0
        for j in range(t, e + 1):
            ret += disc * r[j]
            disc *= gamma
            if done[j]:  # the episode ends at j: the window stops
                e = j
                break
        out.append(ret + (0.0 if term[e] else disc * v[e]))  # no bootstrap after a termination
    return out


def check_kernels() -> None:
    """γ = 0.5, one env, eight rewards of 1, V(s'ₜ) = 8(t + 1). Episode A (steps 0–3) terminates at step
    3, episode B (steps 4–5) is truncated at step 5, episode C (steps 6–7) is cut by the batch end.

    n = 3, fixed windows (every step looks 3 ahead), from eq. (1):
        t=0: 1 + .5 + .25 + .125·V(s'₂)=.125·24   = 4.75     t=1: 1 + .5 + .25 (terminated at 3) = 1.75
        t=2: 1 + .5 = 1.5     t=3: 1                         t=4: 1 + .5 + .25·V(s'₅)=.25·48 = 13.5
        t=5: 1 + .5·48 = 25   t=6: 1 + .5 + .25·64 = 17.5    t=7: 1 + .5·64 = 33
    n = 3, rollout windows: segments [0, 2], [3, 5], [6, 7]; every step bootstraps at its segment's end:
        t=1: 1 + .5 + .25·V(s'₂) = 7.5    t=2: 1 + .5·24 = 13    (the other steps as fixed)
    n = ∞: t=0: 1 + .5 + .25 + .125 = 1.875 (terminated); from t=1 on as n = 3, fixed.
    """
    T, gamma = 8, 0.5
    reward = torch.ones(1, T, 1)
    next_value = 8.0 * torch.arange(1, T + 1, dtype=torch.float32).reshape(1, T, 1)
    terminated = torch.zeros(1, T, 1, dtype=torch.bool)
    terminated[0, 3] = True
    truncated = torch.zeros_like(terminated)
    truncated[0, 5] = True
    done = terminated | truncated
    by_hand = {
        "n=1": [5.0, 9.0, 13.0, 1.0, 21.0, 25.0, 29.0, 33.0],  # rₜ + γ(1 − termₜ)V(s'ₜ)
        "n=3 fixed": [4.75, 1.75, 1.5, 1.0, 13.5, 25.0, 17.5, 33.0],
        "n=3 rollout": [4.75, 7.5, 13.0, 1.0, 13.5, 25.0, 17.5, 33.0],
        "n=∞": [1.875, 1.75, 1.5, 1.0, 13.5, 25.0, 17.5, 33.0],
    }
    got = {  # eq. (1)
        "n=1": n_step_return(reward, next_value, done, terminated, gamma, 1),
        "n=3 fixed": n_step_return(reward, next_value, done, terminated, gamma, 3, windows="fixed"),
        "n=3 rollout": n_step_return(reward, next_value, done, terminated, gamma, 3, windows="rollout"),
        "n=∞": n_step_return(reward, next_value, done, terminated, gamma, T),  # any n ≥ T
    }
    print("## Part 2 — n_step_return on a hand-made batch (γ=0.5, rewards 1, V(s'ₜ)=8(t+1), "
          "terminated at t=3, truncated at t=5)\n")
    print("| t | terminated | truncated | V(s'ₜ) | " + " | ".join(f"{k} | by hand" for k in by_hand) + " |")
    print("|---" * (4 + 2 * len(by_hand)) + "|")
    for t in range(T):
        cells = " | ".join(f"{got[k][0, t, 0]:.3f} | {by_hand[k][t]:.3f}" for k in by_hand)
        print(f"| {t} | {bool(terminated[0, t, 0])} | {bool(truncated[0, t, 0])} | {next_value[0, t, 0]:.0f} | "
              f"{cells} |")
    for k, expected in by_hand.items():
        assert got[k].flatten().tolist() == expected, (k, got[k].flatten().tolist())

    # The estimator modules around the kernel, eq. (2). A critic that reads its value from the observation
    # (observation = V(s)) lets us choose V(sₜ) by hand: after a reset V(s) = 4, else V(sₜ) = V(s'ₜ₋₁).
    value = torch.tensor([4.0, 8, 16, 24, 4, 40, 4, 56]).reshape(1, T, 1)
    td = TensorDict({"observation": value, "next": {"observation": next_value, "reward": reward, "done": done,
                                                    "terminated": terminated, "truncated": truncated}}, [1, T])
    critic = TensorDictModule(torch.nn.Identity(), in_keys=["observation"], out_keys=["state_value"])
    adv = {
        "NStepEstimator(n=3)": NStepEstimator(gamma=gamma, n=3, value_network=critic)(td.clone())["advantage"],
        f"NStepEstimator(n={T})": NStepEstimator(gamma=gamma, n=T, value_network=critic)(td.clone())["advantage"],
        "RewardToGoEstimator": RewardToGoEstimator(gamma=gamma, value_network=critic)(td.clone())["advantage"],
    }
    print()
    for name, a in adv.items():
        print(f"{name}(gamma=0.5, critic) advantage Rₜ⁽ⁿ⁾ − V(sₜ): {a.flatten().tolist()}")
    assert adv["NStepEstimator(n=3)"].flatten().tolist() == (torch.tensor(by_hand["n=3 fixed"]) - value.flatten()).tolist()
    expected_inf = (torch.tensor(by_hand["n=∞"]) - value.flatten()).tolist()
    assert adv[f"NStepEstimator(n={T})"].flatten().tolist() == expected_inf
    assert adv["RewardToGoEstimator"].flatten().tolist() == expected_inf
    print(f"by hand, n=3: {(torch.tensor(by_hand['n=3 fixed']) - value.flatten()).tolist()}; n=∞: {expected_inf}")
    print("(RewardToGoEstimator with a critic is the n = ∞ estimator: it equals NStepEstimator with n ≥ T.)\n")

    # The loop of eq. (1) against the kernel on a random batch: 4 rows × 64 steps, random rewards, values,
    # terminations and truncations, every n compared below and both window rules.
    g = torch.Generator().manual_seed(0)
    B, L = 4, 64
    r, v = torch.rand(B, L, 1, generator=g), torch.randn(B, L, 1, generator=g)
    term = torch.rand(B, L, 1, generator=g) < 0.04
    trunc = (torch.rand(B, L, 1, generator=g) < 0.03) & ~term
    checked = 0
    for n in (1, 3, 5, 20, L):
        for windows in ("fixed", "rollout"):
            kernel = n_step_return(r, v, term | trunc, term, 0.99, n, windows=windows).double()
            for b in range(B):
                loop = n_step_loop(r[b, :, 0].tolist(), v[b, :, 0].tolist(), (term | trunc)[b, :, 0].tolist(),
                                   term[b, :, 0].tolist(), 0.99, n, windows)
                assert torch.allclose(kernel[b, :, 0], torch.tensor(loop, dtype=torch.float64), atol=1e-5), (n, windows, b)
                checked += L
    print(f"n_step_return equals the loop of eq. (1) on {checked} random steps ({int(term.sum())} terminations, "
          f"{int(trunc.sum())} truncations; n ∈ {{1, 3, 5, 20, {L}}}; fixed and rollout windows).\n")


# ---------------------------------------------------------------------------------------------------
# Part 3 — the measurement the seed only claims: bias and variance of Â at one fixed policy, two critics.
# ---------------------------------------------------------------------------------------------------
def n_horizon(n: float, T: int) -> int:
    return T if n == INF else int(n)


@torch.no_grad()
def run_envs(actor, critics: list, env, td: TensorDictBase, steps: int, *, first_action: torch.Tensor | None = None,
             stop_when_done: bool = False, keep_obs: bool = False) -> TensorDict:
    """Step ``env`` (sub-envs reset when done) with the stochastic policy for ``steps`` steps from ``td``.

    Returns ``[N, T]`` rewards, done, terminated and truncated flags, and ``"next_value"``
    ``[N, T, C]``: V(s'ₜ) under each of the C ``critics``. With ``keep_obs`` it also returns observations
    and actions. With ``first_action`` the first action is set, not sampled. With ``stop_when_done`` it
    stops once every sub-env has finished its first episode."""
    rows: dict[str, list[torch.Tensor]] = {}
    finished = torch.zeros(env.batch_size[0], dtype=torch.bool)
    with set_exploration_type(ExplorationType.RANDOM):
        for t in range(steps):
            td = actor(td)
            if t == 0 and first_action is not None:
                td.set("action", first_action)
            td, next_td = env.step_and_maybe_reset(td)
            nxt = td.get("next")
            step = {"reward": nxt["reward"], "done": nxt["done"], "terminated": nxt["terminated"],
                    "truncated": nxt["truncated"],
                    "next_value": torch.cat([c.module(nxt["observation"]) for c in critics], -1)}
            if keep_obs:
                step.update(observation=td["observation"], action=td["action"], next_observation=nxt["observation"])
            for key, x in step.items():
                rows.setdefault(key, []).append(x)
            finished |= nxt["done"].reshape(-1)
            td = next_td
            if stop_when_done and finished.all():
                break
    return TensorDict({k: torch.stack(v, dim=1) for k, v in rows.items()},
                      batch_size=[env.batch_size[0], len(rows["reward"])])


def clone_state_rollouts(actor, critics: list, states: torch.Tensor, K: int, seed: int) -> dict:
    """K rollouts of the fixed policy from each (state, first action), each to the end of its episode.

    Returns ``R[c][n]``: the n-step return (1) at the first step under critic c. Also returns ``G``, the
    Monte Carlo return of the same rollout, both ``[M, 2, K]``, and the rollouts' ``lengths`` and
    ``truncated`` flags."""
    M = states.shape[0]
    env = make_env("CartPole-v1", M * 2 * K, seed=seed)
    torch.manual_seed(seed)
    td = env.reset()
    s0 = states.repeat_interleave(2 * K, dim=0)  # [N, 4]: state i for rows i·2K … (i+1)·2K − 1
    a0 = torch.arange(2).repeat_interleave(K).repeat(M)  # K rollouts with a=0, then K with a=1
    env.vec_env.state = s0.double().numpy().T.copy()  # CartPole's state is a [4, N] float64 array
    td.set("observation", s0.clone())
    data = run_envs(actor, critics, env, td, 500, first_action=a0, stop_when_done=True)
    env.close()
    r, d, term = data["reward"], data["done"], data["terminated"]
    T = r.shape[1]
    out = {"R": [{n: n_step_return(r, data["next_value"][..., c:c + 1], d, term, GAMMA, n_horizon(n, T))  # eq. (1)
                  [:, 0, 0].reshape(M, 2, K) for n in NS} for c in range(len(critics))]}
    out["G"] = reward_to_go(r, d, GAMMA)[:, 0, 0].reshape(M, 2, K)
    first_done = d[..., 0].float().argmax(dim=1)
    out["lengths"] = (first_done + 1).float()
    out["truncated"] = data["truncated"][..., 0].gather(1, first_done[:, None]).squeeze(1)
    return out


def collect_independent_batches(actor, critics: list, n_batches: int, burn_in: int, tail: int, seed: int) -> TensorDict:
    """``n_batches`` batches of ``NUM_ENVS`` envs × ``STEPS_PER_BATCH`` steps, each from its own envs.

    Each batch starts after ``burn_in`` steps from reset, so the env states are spread over the episode
    as in training. ``tail`` more steps follow, to finish every episode the batch touches (for the Monte
    Carlo reference). The window is the first ``STEPS_PER_BATCH`` steps of the result."""
    env = make_env("CartPole-v1", n_batches * NUM_ENVS, seed=seed)
    torch.manual_seed(seed)
    data = run_envs(actor, critics, env, env.reset(), burn_in + STEPS_PER_BATCH + tail, keep_obs=True)
    env.close()
    return data[:, burn_in:]


def as_batch(data: TensorDict, envs: slice) -> TensorDict:
    """The window's steps of ``envs`` as an env-style ``[8, 100]`` tensordict the estimators read."""
    w = data[envs, :STEPS_PER_BATCH]
    return TensorDict({"observation": w["observation"], "action": w["action"],
                       "next": {"observation": w["next_observation"], "reward": w["reward"], "done": w["done"],
                                "terminated": w["terminated"], "truncated": w["truncated"]}},
                      batch_size=w.batch_size)


def fit_mc_critic(data: TensorDict, steps: int, seed: int):
    """A second critic for the same policy: V(s) by least squares on the Monte Carlo returns Gₜ of the
    windows of separate batches (``collect_independent_batches``: complete episodes)."""
    obs = data["observation"][:, :STEPS_PER_BATCH].reshape(-1, 4)
    target = reward_to_go(data["reward"], data["done"], GAMMA)[:, :STEPS_PER_BATCH].reshape(-1, 1)
    return fit_critic(obs, target, env_id="CartPole-v1", hidden_sizes=[64, 64], activation="tanh", steps=steps,
                      seed=seed)


def trace_stats(g: torch.Tensor) -> tuple[float, float]:
    """tr Σ̂ of a [K, P] stack (eq. 4), and its standard error from the spread of the K terms ‖ĝₖ − ḡ‖²."""
    k = g.shape[0]
    terms = (g - g.mean(0)).pow(2).sum(1) * k / (k - 1)
    return float(terms.mean()), float(terms.std() / math.sqrt(k))


def batch_measurement(actor, critic, c: int, data: TensorDict, K: int) -> list[dict]:
    """Eq. (4) for each n and for the Monte Carlo reference, on K independent batches, with critic c."""
    L = data.shape[1]
    # Gₜ: the episode's own rewards to its end, within the collected steps (every episode touching the
    # window ends within 500 steps); bootstrapped only at time-limit truncations.
    g_mc = n_step_return(data["reward"], data["next_value"][..., c:c + 1], data["done"], data["terminated"],
                         GAMMA, L)[:, :STEPS_PER_BATCH]
    params = [p for p in actor.parameters() if p.requires_grad]
    estimators = {f"n={label(n)}": (NStepEstimator(gamma=GAMMA, n=int(n), windows="fixed", value_network=critic)
                                    if n != INF else RewardToGoEstimator(gamma=GAMMA, value_network=critic))
                  for n in NS}
    loss = A2CLoss(actor, critic)
    grads: dict[str, list[torch.Tensor]] = {name: [] for name in [*estimators, "MC"]}
    advs: dict[str, list[torch.Tensor]] = {name: [] for name in grads}
    for k in range(K):
        envs = slice(k * NUM_ENVS, (k + 1) * NUM_ENVS)
        batch = as_batch(data, envs)
        for name in grads:
            td = batch.clone()
            if name == "MC":  # Gₜ − V(sₜ) from the complete episode: the unbiased reference
                with torch.no_grad():
                    value = critic.module(td["observation"])
                td.set("advantage", g_mc[envs] - value)
                td.set("value_target", g_mc[envs])
            else:
                estimators[name](td)  # eq. (1)–(2)
            advs[name].append(td["advantage"].flatten())
            grad = torch.autograd.grad(loss(td.reshape(-1))["loss_objective"], params)  # eq. (4)
            grads[name].append(torch.cat([x.reshape(-1) for x in grad]).double())
    g_ref = torch.stack(grads["MC"])
    rows = []
    for name in grads:
        g = torch.stack(grads[name])
        tr, tr_se = trace_stats(g)
        signal = float(g.mean(0).pow(2).sum())
        adv = torch.cat(advs[name])
        row = {"name": name, "tr": tr, "tr_se": tr_se, "signal": signal, "snr": signal / tr,
               "adv_mean": float(adv.mean()), "adv_var": float(adv.var())}
        if name != "MC":
            d = g - g_ref  # paired on the same batches
            bias2 = float(d.mean(0).pow(2).sum()) - trace_stats(d)[0] / K  # debiased ‖E[ĝ_n − ĝ_MC]‖²
            row.update(bias2=bias2, mse=tr + max(bias2, 0.0),
                       cos=float(torch.nn.functional.cosine_similarity(g.mean(0), g_ref.mean(0), dim=0)))
        rows.append(row)
    return rows


def state_measurement(ro: dict, c: int, v_s: torch.Tensor, pi: torch.Tensor, K: int) -> list[dict]:
    """Per state–action pair, with critic c: Var[Â | s, a], bias E[R⁽ⁿ⁾ − Q^π | s, a] and MSE, averaged over
    a ~ π(·|s) and the states (± standard error over states)."""
    G, M = ro["G"], v_s.shape[0]
    rows = []
    for n in NS:
        R = ro["R"][c][n]
        adv = R - v_s[:, None, None]  # eq. (2)
        d = R - G  # eq. (3), paired on each rollout
        bias = d.mean(-1)
        per_state = {"var": (pi * adv.var(-1)).sum(-1), "bias": (pi * bias).sum(-1),
                     "bias2": (pi * (bias.pow(2) - d.var(-1) / K)).sum(-1)}  # K-sample noise removed
        per_state["mse"] = per_state["var"] + per_state["bias2"]
        row = {"n": n}
        for key, x in per_state.items():
            row[key], row[key + "_se"] = float(x.mean()), float(x.std() / math.sqrt(M))
        rows.append(row)
    return rows


def measure_bias_variance(base: TrainConfig, budget: Budget, work: Path) -> dict:
    torch.set_num_threads(1)
    # The fixed policy and critic: the shipped config (SB3's A2C: 8 envs × 5 steps, rollout windows, n=5)
    # after a short training run. Neither changes during the measurement.
    cfg = apply_overrides(base, [f"collector.total_frames={budget.pretrain_frames}", "eval.interval=0", "seed=0"])
    trainer = Trainer(cfg, run_dir=work / "fixed_policy")
    summary = trainer.train()
    actor = trainer.actor
    n_params = sum(p.numel() for p in actor.parameters() if p.requires_grad)
    start = time.perf_counter()
    fit_data = collect_independent_batches(actor, [trainer.critic], budget.fit_batches, 500, 500, seed=999)
    critics = {"A2C's own": trainer.critic, "fitted to G": fit_mc_critic(fit_data, budget.fit_steps, seed=0)}
    fit_seconds = time.perf_counter() - start
    print("## Part 3 — bias and variance of the advantage for one fixed policy and two fixed critics\n")
    print(f"Fixed policy: {CONFIG.name} as shipped after {summary['frames']} env steps (seed 0); deterministic eval "
          f"return {summary['eval_return']:.1f}; {n_params} actor parameters; γ = {GAMMA}. Two fixed critics for it: "
          f"\"A2C's own\" (the critic trained with it, n = 5) and \"fitted to G\" (least squares on Monte Carlo "
          f"returns of {budget.fit_batches * NUM_ENVS * STEPS_PER_BATCH} other on-policy steps, {budget.fit_steps} "
          f"Adam steps; {fit_seconds:.1f} s).\n")

    # per batch: the learning-curve batch shape, K independent batches
    start = time.perf_counter()
    K = budget.grad_batches
    data = collect_independent_batches(actor, list(critics.values()), K, burn_in=500, tail=500, seed=1234)
    batch_rows = {name: batch_measurement(actor, critic, c, data, K) for c, (name, critic) in enumerate(critics.items())}
    win = data[:, :STEPS_PER_BATCH]
    batch_seconds = time.perf_counter() - start

    # per state–action pair: rollouts from cloned on-policy states
    start = time.perf_counter()
    M, Kr = budget.states, budget.rollouts
    gen = torch.Generator().manual_seed(0)
    obs = win["observation"].reshape(-1, 4)
    states = obs[torch.randperm(obs.shape[0], generator=gen)[:M]]
    ro = clone_state_rollouts(actor, list(critics.values()), states, Kr, seed=4321)
    with torch.no_grad():
        pi = actor.get_dist(TensorDict({"observation": states}, [M])).probs  # π(a|s), [M, 2]
        v_s = {name: critic.module(states).squeeze(-1) for name, critic in critics.items()}  # V(s), [M]
    q_hat = ro["G"].mean(-1)  # Q̂^π(s, a), [M, 2]
    v_pi = (pi * q_hat).sum(-1)  # V̂^π(s) = Σₐ π(a|s) Q̂(s, a)
    state_rows = {name: state_measurement(ro, c, v_s[name], pi, Kr) for c, name in enumerate(critics)}
    state_seconds = time.perf_counter() - start

    lens, trunc = ro["lengths"], ro["truncated"]
    print(f"Per state–action pair: M = {M} on-policy states (from the batches below) × 2 first actions × K = {Kr} "
          f"rollouts from the cloned state: {2 * M * Kr} rollouts, {state_seconds:.1f} s. Rollout length "
          f"{lens.mean():.1f} ± {lens.std():.1f} steps (max {lens.max():.0f}); {int(trunc.sum())} of {trunc.numel()} "
          f"reached the 500-step time limit. V̂^π(s) = Σₐ π(a|s) Q̂(s, a) has mean {v_pi.mean():.1f} (sd "
          f"{v_pi.std():.1f} over states). The critics at these states:\n")
    print("| critic | mean V(s) − V̂^π(s) | RMS V(s) − V̂^π(s) | explained variance 1 − Var[V̂^π − V]/Var[V̂^π] |")
    print("|---|---|---|---|")
    for name in critics:
        err = v_s[name] - v_pi
        print(f"| {name} | {err.mean():+.1f} | {err.pow(2).mean().sqrt():.1f} | {float(1 - err.var() / v_pi.var()):.2f} |")
    print("\n| critic | n | Var[Â⁽ⁿ⁾ \\| s, a] | mean bias E[R⁽ⁿ⁾ − Q^π \\| s, a] | RMS bias | MSE = Var + bias² | √MSE |")
    print("|---|---|---|---|---|---|---|")
    for name, rows in state_rows.items():
        for row in rows:
            print(f"| {name} | {label(row['n'])} | {row['var']:.2f} ± {row['var_se']:.2f} | {row['bias']:+.2f} ± "
                  f"{row['bias_se']:.2f} | {math.sqrt(max(row['bias2'], 0.0)):.2f} | {row['mse']:.2f} ± "
                  f"{row['mse_se']:.2f} | {math.sqrt(max(row['mse'], 0.0)):.2f} |")
    print("\n(Averages over a ~ π(·|s) and the M states; ± is the standard error over states. Var has ddof = 1 over "
          "the K rollouts. RMS bias = √mean(bias² − Var[R − G]/K). Q^π(s, a) is the mean Monte Carlo return of "
          "the K rollouts. n=∞ is R⁽ⁿ⁾ with n ≥ the rollout length: G, except a γ-discounted bootstrap at the "
          "time limit.)\n")

    print(f"Per batch: K = {K} independent batches of {NUM_ENVS} envs × {STEPS_PER_BATCH} steps. Each comes from its own "
          f"{NUM_ENVS} envs after a 500-step burn-in. They hold {int(win['done'].sum())} episode ends, "
          f"{int(win['truncated'].sum())} of them time-limit truncations ({batch_seconds:.1f} s). n=∞ is "
          f"RewardToGoEstimator with the critic, as in the learning curves' ∞ arm: it bootstraps at the batch "
          f"end. MC is Gₜ − V(sₜ), with Gₜ taken from the complete episode (run up to 500 steps past the batch): "
          f"the unbiased reference, with the same baseline.\n")
    print("| critic | n | Var of Â over the batch | mean Â | tr Σ̂ of ĝ (± se) | ‖ḡ‖² | SNR = ‖ḡ‖²/tr Σ̂ | "
          "‖E[ĝ − ĝ_MC]‖² (debiased) | cos(ḡ, ḡ_MC) | gradient MSE = tr Σ̂ + ‖bias‖² |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for critic_name, rows in batch_rows.items():
        for row in rows:
            extra = (f"{row['bias2']:.4g} | {row['cos']:.3f} | {row['mse']:.4g}" if "bias2" in row
                     else f"0 (reference) | 1 | {row['tr']:.4g}")
            name = row["name"][2:] if row["name"] != "MC" else "MC"
            print(f"| {critic_name} | {name} | {row['adv_var']:.2f} | {row['adv_mean']:+.2f} | {row['tr']:.4g} ± "
                  f"{row['tr_se']:.2g} | {row['signal']:.4g} | {row['snr']:.3f} | {extra} |")
    print(f"\n(tr Σ̂, ‖ḡ‖², bias² and MSE are per batch of {NUM_ENVS * STEPS_PER_BATCH} steps, in units of the loss (4): "
          f"compare them with ‖ḡ_MC‖² of the same critic. E‖ḡ‖² = ‖E ĝ‖² + tr Σ/K, so SNR ≥ ~1/K = {1 / K:.3f} even "
          "with no signal.)\n")
    return {"state_rows": state_rows, "batch_rows": batch_rows}


def plot_bias_variance(results: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(results["state_rows"])
    fig, axes = plt.subplots(len(names), 2, figsize=(11, 4 * len(names)), squeeze=False)
    for i, critic in enumerate(names):
        rows = results["state_rows"][critic]
        x = np.arange(len(rows))
        ticks = [f"n={label(r['n'])}" for r in rows]
        ax = axes[i, 0]
        var = np.array([r["var"] for r in rows])
        bias2 = np.array([max(r["bias2"], 0.0) for r in rows])
        ax.bar(x - 0.2, var, 0.4, yerr=[r["var_se"] for r in rows], label="Var[Â | s, a]", capsize=3)
        ax.bar(x + 0.2, bias2, 0.4, yerr=[r["bias2_se"] for r in rows], label="bias² (debiased)", capsize=3)
        ax.plot(x, var + bias2, "ko-", label="MSE = Var + bias²")
        ax.set_xticks(x, ticks)
        ax.set_ylabel("return units²")
        ax.set_title(f"critic {critic}: per state–action pair (cloned-state rollouts)", fontsize=10)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        ax = axes[i, 1]
        brows = [r for r in results["batch_rows"][critic] if r["name"] != "MC"]
        tr = np.array([r["tr"] for r in brows])
        b2 = np.array([max(r["bias2"], 0.0) for r in brows])
        ax.bar(x - 0.2, tr, 0.4, yerr=[r["tr_se"] for r in brows], label="tr Σ̂ of ĝ", capsize=3)
        ax.bar(x + 0.2, b2, 0.4, label="‖E[ĝ − ĝ_MC]‖² (debiased)")
        ax.plot(x, tr + b2, "ko-", label="gradient MSE")
        ax.axhline(results["batch_rows"][critic][-1]["tr"], color="gray", ls="--", label="tr Σ̂ of the MC reference")
        ax.set_xticks(x, ticks)
        ax.set_ylabel("per batch, loss units²")
        ax.set_title(f"critic {critic}: policy gradient per batch ({NUM_ENVS} envs × {STEPS_PER_BATCH} steps)",
                     fontsize=10)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle("A2C advantage estimates on CartPole-v1 at one fixed policy")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------------
# Part 4 — learning curves: A2C on CartPole-v1 with n ∈ {1, 5, 20, ∞}, several seeds each.
# ---------------------------------------------------------------------------------------------------
def arm_config(base: TrainConfig, n: float, seed: int, budget: Budget) -> TrainConfig:
    estimator = ["estimator.name=reward_to_go"] if n == INF else [f"estimator.n={int(n)}"]
    overrides = [f"collector.frames_per_batch={NUM_ENVS * STEPS_PER_BATCH}", f"env.num_envs={NUM_ENVS}",
                 "estimator.windows=fixed", f"collector.total_frames={budget.total_frames}",
                 f"eval.interval={budget.eval_interval}", f"seed={seed}", *estimator]
    return apply_overrides(base, overrides)


def run_learning_curves(base_cfg: TrainConfig, budget: Budget, work: Path, out_dir: Path) -> list[Path]:
    fpb = NUM_ENVS * STEPS_PER_BATCH
    print("## Part 4 — learning curves: A2C on CartPole-v1, n ∈ {1, 5, 20, ∞}\n")
    print(f"Config {CONFIG.name} with collector.frames_per_batch={fpb} ({NUM_ENVS} envs × {STEPS_PER_BATCH} steps) "
          f"and estimator.windows=fixed; {budget.total_frames} env steps per run, seeds {list(budget.seeds)}, "
          f"deterministic evaluation (10 episodes) every {budget.eval_interval * fpb} steps.")
    base = arm_config(base_cfg, 5, 0, budget)
    for n in NS:
        if n != 5:
            diff = config_differences(base, arm_config(base_cfg, n, 0, budget))
            print(f"n={label(n)}: differs from the n=5 arm in {diff}")
    print()
    results: dict[str, list[tuple[History, dict]]] = {}
    start = time.perf_counter()
    for n in NS:
        t0 = time.perf_counter()
        for seed in budget.seeds:
            trainer = Trainer(arm_config(base_cfg, n, seed, budget), run_dir=work / f"n{label(n)}_s{seed}")
            summary = trainer.train()
            results.setdefault(f"n={label(n)}", []).append((trainer.history, summary))
        fps = np.mean([s["fps"] for _, s in results[f"n={label(n)}"]])
        print(f"(n={label(n)}: {len(budget.seeds)} runs in {time.perf_counter() - t0:.0f} s, {fps:.0f} frames/s "
              "while training)")
    print(f"(all runs: {time.perf_counter() - start:.0f} s)\n")

    total = budget.total_frames
    by_legend = {f"{name[2:]}-step": runs for name, runs in results.items()}  # plot_curves appends "(<k> seeds)"
    train, evals = train_curves(by_legend), eval_curves(by_legend)
    title = f"A2C on CartPole-v1, {NUM_ENVS} envs × {STEPS_PER_BATCH} steps per batch, fixed n-step windows"
    pngs = [
        plot_curves(train, grid=np.linspace(fpb, total, 100), path=out_dir / "a2c_n_step.png",
                    title=f"{title}\ntraining episodes (mean, min–max over seeds; legend n = seeds)",
                    ylabel="training episode return"),
        plot_curves(evals, grid=np.linspace(fpb * budget.eval_interval, total, 100), path=out_dir / "a2c_n_step_eval.png",
                    title=f"{title}\ndeterministic evaluation (mean, min–max over seeds; legend n = seeds)",
                    ylabel="evaluation return (10 episodes)"),
    ]
    print(results_table({(name[2:],): runs for name, runs in results.items()}, columns=["n"], solved=SOLVED))
    return pngs


def main() -> None:
    name, budget, out_dir = budget_and_output(BUDGETS, "02")
    print(f"# Tutorial 2 — A2C: the bias–variance trade-off of n (budget={name}, figures in {out_dir})\n")
    print(key_equations(__doc__))
    start = time.perf_counter()
    check_kernels()
    base = load_config(CONFIG, QUIET)  # read once: every run below starts from this config
    with tempfile.TemporaryDirectory(prefix="pg_torchrl_runs_") as work:
        results = measure_bias_variance(base, budget, Path(work))
        pngs = [plot_bias_variance(results, out_dir / "a2c_n_step_bias_variance.png")]
        pngs += run_learning_curves(base, budget, Path(work), out_dir)
    for png in pngs:
        print(f"figure: {png}")
    print(f"\ntotal time: {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
