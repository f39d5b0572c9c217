"""How much the observation statistics' count rule (``env.obs_norm_counts``) moves them, on one training run.

    python -m benchmarks.obs_counts configs/trpo_hopper.yaml --frames 100352 --seed 0

Trains the config as it is (its own rule drives the run) and, beside it, keeps the raw observation rows that
each rule counts (``pg_torchrl/envs/obs_norm.py``): ``step`` (every observation a step returns, terminal ones
included), ``policy`` (those the policy acts on: each reset one, no terminal one; SB3's VecNormalize) and
``all`` (both). At each quarter of the run it prints, against ``policy``, the largest per-coordinate ratio of
the standard deviations, max_j |σ_rule,j / σ_policy,j − 1|, and the largest shift of the means in the policy
rule's standard deviations, max_j |μ_rule,j − μ_policy,j| / σ_policy,j (the moments of the rows, without the
statistics' 1e-4 prior); at the end, the per-coordinate ratios. The rows come from the training env's own
step and reset (a :class:`~pg_torchrl.envs.VectorGymEnv`: the config's ``env.backend: vector``).
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from pg_torchrl.app.config import load_config
from pg_torchrl.app.trainer import Trainer

RULES = ("step", "policy", "all")


class Shadow:
    """The raw rows of each rule, taken from ``env``'s step and reset (instance attributes over its methods)."""

    def __init__(self, env, on_step=lambda frames: None):
        self.rows = {"stepped": [], "continuing": [], "reset": []}  # continuing: a step's rows but the done ones
        self.frames = 0
        step, reset = env._step, env._reset

        def shadow_step(tensordict):
            out = step(tensordict)
            raw = np.asarray(env._last_obs, dtype=np.float32)  # the step's raw observations
            done = out.get("done").reshape(-1).numpy()
            self.rows["stepped"].append(raw.copy())
            self.rows["continuing"].append(raw[~done])
            self.frames += len(raw)
            on_step(self.frames)
            return out

        def shadow_reset(tensordict=None, **kwargs):
            restoring = env._restore is not None and (tensordict is None or "_reset" not in tensordict.keys())
            out = reset(tensordict, **kwargs)
            if not restoring:  # a restored env's first reset starts no episode
                mask = None if tensordict is None else tensordict.get("_reset", None)
                raw = np.asarray(env._last_obs, dtype=np.float32)
                self.rows["reset"].append((raw if mask is None else raw[mask.reshape(-1).numpy()]).copy())
            return out

        env._step, env._reset = shadow_step, shadow_reset

    def counted(self, rule: str) -> np.ndarray:
        parts = {"step": ("stepped",), "policy": ("continuing", "reset"), "all": ("stepped", "reset")}[rule]
        return np.concatenate([row for k in parts for row in self.rows[k]]).astype(np.float64)

    def episodes(self) -> int:
        """The episodes ended so far (the done rows of the steps)."""
        return sum(map(len, self.rows["stepped"])) - sum(map(len, self.rows["continuing"]))


def compare(shadow: Shadow) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per rule: (σ_rule / σ_policy, (μ_rule − μ_policy) / σ_policy), per coordinate."""
    base = shadow.counted("policy")
    mu, sd = base.mean(0), base.std(0)
    out = {}
    for rule in RULES:
        x = shadow.counted(rule)
        out[rule] = (x.std(0) / sd, (x.mean(0) - mu) / sd)
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config", type=Path)
    parser.add_argument("--frames", type=int, required=True, help="env steps of the run (whole batches)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--run-dir", type=Path, default=Path("runs") / "obs_counts")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    cfg = load_config(args.config, [f"seed={args.seed}", f"collector.total_frames={args.frames}",
                                    f"logger.run_dir={args.run_dir}", f"logger.name={args.config.stem}_s{args.seed}",
                                    "logger.backend=none", "logger.overwrite=true", "eval.interval=0"])
    if not cfg.env.running_obs_norm:
        raise SystemExit(f"{args.config}: env.running_obs_norm is false; there are no statistics to compare")
    trainer = Trainer(cfg)
    if trainer.vector_env is None:
        raise SystemExit(f"{args.config}: the training env is not a VectorGymEnv (env.backend={cfg.env.backend!r})")
    quarters = {args.frames * k // 4 for k in (1, 2, 3, 4)}
    print(f"{args.config.name}, seed {args.seed}, the run's own rule {cfg.env.obs_norm_counts!r}; against 'policy':")
    print("| frames | episodes | " + " | ".join(f"{r}: max σ ratio − 1, max μ shift / σ" for r in RULES) + " |")
    print("|---:|---:|" + "---|" * len(RULES))

    def report(batch_frames: int) -> None:
        if batch_frames not in quarters:
            return
        cmp = compare(shadow)
        cells = [f"{np.abs(cmp[r][0] - 1).max():.4f}, {np.abs(cmp[r][1]).max():.4f}" for r in RULES]
        print(f"| {batch_frames} | {shadow.episodes()} | " + " | ".join(cells) + " |", flush=True)

    shadow = Shadow(trainer.vector_env, report)
    trainer.train()
    np.set_printoptions(precision=4, suppress=True, linewidth=160)
    for rule, (ratio, shift) in compare(shadow).items():
        print(f"{rule:>6}: σ ratio {ratio}\n        μ shift / σ {shift}")
    counts = {r: len(shadow.counted(r)) for r in RULES}
    print(f"rows counted: {counts}; the run's statistics: {float(trainer.parts.obs_norm.count):.0f} "
          f"(its rule: {cfg.env.obs_norm_counts})")


if __name__ == "__main__":
    main()
