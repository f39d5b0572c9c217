"""TRPO: pg_torchrl against sb3-contrib's TRPO, in one run.

    python benchmarks/trpo_bench.py [--part all|update|fps|mountaincar] [--rounds 3] [--seeds 0 1 2]

Parts:
  update       time of one TRPO update on the same 2048-transition CartPole batch: the natural-gradient
               actor step (15 CG iterations, δ 0.01, damping 0.1, backtracking 0.8 × 10) and 10 critic
               epochs of 128-sample Adam minibatches — configs/trpo_cartpole.yaml on both sides
  fps          training frames/s on CartPole-v1 with those settings (8 envs × 256 steps per update)
  mountaincar  env steps to a deterministic evaluation return ≥ −110 on MountainCar-v0 (10 episodes every
               ~10k steps): ours with configs/trpo_mountaincar.yaml (shaping + observation normalization),
               sb3-contrib with RL Zoo's MountainCar-v0 entry (VecNormalize, 2 envs × 1024 steps, 20 critic
               updates), 100k steps each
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

CONFIGS = Path(__file__).parent.parent / "configs"
QUIET = ["logger.backend=none", "logger.progress=false", "logger.checkpoint_interval=0"]


def sb3_trpo(env_id: str, n_envs: int, n_steps: int, seed: int, **kwargs):
    from sb3_contrib import TRPO
    from stable_baselines3.common.env_util import make_vec_env

    env = make_vec_env(env_id, n_envs=n_envs, seed=seed)
    if kwargs.pop("normalize", False):
        from stable_baselines3.common.vec_env import VecNormalize

        env = VecNormalize(env)
    return TRPO("MlpPolicy", env, n_steps=n_steps, seed=seed, device="cpu", verbose=0, **kwargs)


CARTPOLE_SB3 = dict(batch_size=128, n_critic_updates=10, learning_rate=1e-3, gae_lambda=0.95, cg_max_steps=15,
                    cg_damping=0.1, target_kl=0.01, line_search_shrinking_factor=0.8, line_search_max_iter=10)


def part_update(rounds: int) -> None:
    from torchrl.collectors import Collector

    cfg = load_config(CONFIGS / "trpo_cartpole.yaml", QUIET)
    trainer = Trainer(cfg, run_dir=tempfile.mkdtemp())
    collector = Collector(trainer.env, trainer.actor, frames_per_batch=2048, total_frames=2048,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    ours, theirs = [], []
    model = sb3_trpo("CartPole-v1", 8, 256, 0, **CARTPOLE_SB3)
    _, callback = model._setup_learn(2048, None)
    callback.on_training_start(locals(), globals())
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)
    for _ in range(rounds):
        t = time.perf_counter()
        trainer.updater(batch.clone(), 1)
        ours.append(time.perf_counter() - t)
        t = time.perf_counter()
        model.train()
        theirs.append(time.perf_counter() - t)
    o, s = 1e3 * statistics.median(ours), 1e3 * statistics.median(theirs)
    print(f"## one TRPO update on a 2048-transition CartPole batch, median of {rounds}\n")
    print("| implementation | ms per update | speed vs sb3-contrib |")
    print("|---|---:|---:|")
    print(f"| pg_torchrl | {o:.0f} | {s / o:.2f}× |")
    print(f"| sb3-contrib 2.9 | {s:.0f} | 1.00× |\n")


def part_fps(rounds: int, frames: int = 51200) -> None:
    ours, theirs = [], []
    for r in range(rounds):
        cfg = load_config(CONFIGS / "trpo_cartpole.yaml", [*QUIET, f"collector.total_frames={frames}", f"seed={r}",
                                                            "eval.interval=0", "eval.episodes=1"])
        ours.append(Trainer(cfg, run_dir=tempfile.mkdtemp()).train()["fps"])
        model = sb3_trpo("CartPole-v1", 8, 256, r, **CARTPOLE_SB3)
        t = time.perf_counter()
        model.learn(total_timesteps=frames)
        theirs.append(frames / (time.perf_counter() - t))
    o, s = statistics.median(ours), statistics.median(theirs)
    print(f"## training frames/s on CartPole-v1, {frames} frames, {rounds} interleaved rounds\n")
    print("| implementation | frames/s per round | median | vs sb3-contrib |")
    print("|---|---|---:|---:|")
    print(f"| pg_torchrl | {', '.join(f'{x:.0f}' for x in ours)} | {o:.0f} | {o / s:.2f}× |")
    print(f"| sb3-contrib 2.9 | {', '.join(f'{x:.0f}' for x in theirs)} | {s:.0f} | 1.00× |\n")


def sb3_mountaincar_steps(seed: int, frames: int, every: int = 10_240) -> tuple[int | None, float]:
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    model = sb3_trpo("MountainCar-v0", 2, 1024, seed, normalize=True, n_critic_updates=20)
    eval_env = VecNormalize(make_vec_env("MountainCar-v0", n_envs=1, seed=seed + 10_000), training=False,
                            norm_reward=False)
    cb = EvalCallback(eval_env, eval_freq=every // 2, n_eval_episodes=10, deterministic=True, verbose=0,
                      log_path=tempfile.mkdtemp())  # SB3 records evaluations only with a log_path
    model.learn(total_timesteps=frames, callback=cb)
    means = [float(np.mean(r)) for r in cb.evaluations_results]
    first = next((int(s) for s, m in zip(cb.evaluations_timesteps, means) if m >= -110), None)
    return first, means[-1]


def part_mountaincar(seeds: list[int], frames: int = 100_352) -> None:
    rows = {"pg_torchrl (trpo_mountaincar.yaml)": [], "sb3-contrib 2.9 (RL Zoo settings)": []}
    for s in seeds:
        cfg = load_config(CONFIGS / "trpo_mountaincar.yaml", [*QUIET, f"collector.total_frames={frames}",
                                                                f"seed={s}", "eval.interval=5"])
        trainer = Trainer(cfg, run_dir=tempfile.mkdtemp())
        summary = trainer.train()
        rows["pg_torchrl (trpo_mountaincar.yaml)"].append((trainer.history.first_reach(-110), summary["eval_return"]))
        rows["sb3-contrib 2.9 (RL Zoo settings)"].append(sb3_mountaincar_steps(s, frames))
    print(f"## MountainCar-v0: env steps to a deterministic evaluation return ≥ −110 ({frames} steps max)\n")
    print("| implementation | " + " | ".join(f"seed {s}: steps (final return)" for s in seeds) + " |")
    print("|---|" + "---:|" * len(seeds))
    for name, results in rows.items():
        cells = [f"{'not reached' if f is None else f} ({r:.0f})" for f, r in results]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print()


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--part", default="all", choices=["all", "update", "fps", "mountaincar"])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print("# TRPO, pg_torchrl vs sb3-contrib (see the module docstring for the settings)\n")
    if args.part in ("all", "update"):
        part_update(args.rounds)
    if args.part in ("all", "fps"):
        part_fps(args.rounds)
    if args.part in ("all", "mountaincar"):
        part_mountaincar(args.seeds)


if __name__ == "__main__":
    main()
