"""A2C on CartPole-v1: pg_torchrl against Stable-Baselines3's A2C with the same settings, in one run.

    python benchmarks/a2c_fps.py [--part all|backends|fps|learning] [--frames 100000] [--rounds 3]

Settings on both sides (SB3's A2C defaults with RL Zoo's CartPole entry, = configs/a2c_cartpole.yaml):
8 envs, 5-step rollouts (an update every 40 frames), γ 0.99, advantages Rₜ⁽⁵⁾ − V(sₜ) bootstrapped at
the end of each rollout (SB3: GAE with λ = 1), RMSprop lr 7e-4 α 0.99 ε 1e-5, vf_coef 0.5, ent_coef 0,
max_grad_norm 0.5, separate 64×64 tanh actor and critic, 1 torch thread. SB3 runs its DummyVecEnv of
gymnasium CartPole-v1 envs; pg_torchrl its default `VectorGymEnv` (gymnasium's numpy CartPoleVectorEnv).

Parts:
  backends  pg_torchrl A2C training frames/s with each way of batching the 8 envs (env.backend)
  fps       training frames/s, ours vs SB3, rounds interleaved (evaluation off on both sides)
  learning  env steps to a deterministic evaluation return ≥ 475 (10 episodes every 10k steps), per seed
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from pg_torchrl.config import load_config
from pg_torchrl.pipeline import Trainer

CONFIG = Path(__file__).parent.parent / "configs" / "a2c_cartpole.yaml"
QUIET = ["logger.backend=none", "logger.progress=false", "logger.checkpoint_interval=0"]


def ours(frames: int, seed: int, *extra: str) -> tuple[dict, Trainer]:
    cfg = load_config(CONFIG, [*QUIET, f"collector.total_frames={frames}", f"seed={seed}", *extra])
    start = time.perf_counter()
    trainer = Trainer(cfg, run_dir=tempfile.mkdtemp())
    build = time.perf_counter() - start
    summary = trainer.train()
    summary["build_seconds"] = build
    return summary, trainer


def sb3_model(seed: int):
    from stable_baselines3 import A2C
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env("CartPole-v1", n_envs=8, seed=seed)
    # SB3's A2C defaults are the settings above (n_steps=5, RMSprop 7e-4, gae_lambda=1, vf_coef=0.5, ...)
    return A2C("MlpPolicy", env, ent_coef=0.0, seed=seed, device="cpu", verbose=0)


def sb3_fps(frames: int, seed: int) -> float:
    model = sb3_model(seed)
    start = time.perf_counter()
    model.learn(total_timesteps=frames)
    return frames / (time.perf_counter() - start)


def sb3_steps_to(threshold: float, frames: int, seed: int, every: int = 10_000) -> int | None:
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.env_util import make_vec_env

    model = sb3_model(seed)
    eval_env = make_vec_env("CartPole-v1", n_envs=1, seed=seed + 10_000)
    cb = EvalCallback(eval_env, eval_freq=every // 8, n_eval_episodes=10, deterministic=True, verbose=0,
                      log_path=tempfile.mkdtemp())  # SB3 records evaluations only with a log_path
    model.learn(total_timesteps=frames, callback=cb)
    for steps, returns in zip(cb.evaluations_timesteps, cb.evaluations_results):
        if np.mean(returns) >= threshold:
            return int(steps)
    return None


def part_backends(frames: int) -> None:
    print(f"## env.backend: pg_torchrl A2C on CartPole-v1, 8 envs, {frames} frames\n")
    print("| env.backend | build + first reset (s) | training frames/s |")
    print("|---|---:|---:|")
    for backend in ("vector", "serial", "gym", "parallel"):
        summary, _ = ours(frames, 0, f"env.backend={backend}", "eval.interval=0", "eval.episodes=1")
        print(f"| {backend} | {summary['build_seconds']:.1f} | {summary['fps']:.0f} |", flush=True)
    print()


def part_fps(frames: int, rounds: int) -> None:
    rows = {"pg_torchrl": [], "Stable-Baselines3 2.9": []}
    for r in range(rounds):
        rows["pg_torchrl"].append(ours(frames, r, "eval.interval=0", "eval.episodes=1")[0]["fps"])
        rows["Stable-Baselines3 2.9"].append(sb3_fps(frames, r))
    print(f"## training frames/s, {frames} frames per run, {rounds} interleaved rounds\n")
    print("| implementation | frames/s per round | median | vs SB3 |")
    print("|---|---|---:|---:|")
    sb3 = statistics.median(rows["Stable-Baselines3 2.9"])
    for name, values in rows.items():
        med = statistics.median(values)
        print(f"| {name} | {', '.join(f'{v:.0f}' for v in values)} | {med:.0f} | {med / sb3:.2f}× |")
    print()


def part_learning(frames: int, seeds: list[int]) -> None:
    print(f"## env steps to a deterministic evaluation return ≥ 475 (every 10k steps, {frames} steps max)\n")
    print("| implementation | " + " | ".join(f"seed {s}" for s in seeds) + " |")
    print("|---|" + "---:|" * len(seeds))
    ours_steps = []
    for s in seeds:
        _, trainer = ours(frames, s, "eval.interval=250")  # 250 iterations × 40 frames = 10k steps
        ours_steps.append(trainer.history.first_reach(475))
    sb3_steps = [sb3_steps_to(475, frames, s) for s in seeds]
    for name, steps in (("pg_torchrl", ours_steps), ("Stable-Baselines3 2.9", sb3_steps)):
        print(f"| {name} | " + " | ".join("not reached" if x is None else str(x) for x in steps) + " |")
    print()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--part", default="all", choices=["all", "backends", "fps", "learning"])
    parser.add_argument("--frames", type=int, default=100_000, help="frames per fps run")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--learning-frames", type=int, default=300_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print("# A2C on CartPole-v1, pg_torchrl vs Stable-Baselines3 (same settings; see the module docstring)\n")
    if args.part in ("all", "backends"):
        part_backends(min(args.frames, 20_000))
    if args.part in ("all", "fps"):
        part_fps(args.frames, args.rounds)
    if args.part in ("all", "learning"):
        part_learning(args.learning_frames, args.seeds)


if __name__ == "__main__":
    main()
