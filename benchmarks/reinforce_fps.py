"""REINFORCE training frames/s on CartPole-v1 (8 envs): pg_torchrl's pipeline against a plain
gymnasium + torch loop doing the same work, in one run.

    python benchmarks/reinforce_fps.py [--frames 200000] [--rounds 3] [--envs 8 32]

Both sides: N CartPole envs in one process (gymnasium's numpy ``CartPoleVectorEnv``), a 64×64 tanh
policy, batches of 4000 frames, reward-to-go with γ = 0.99 and standardized advantages, one Adam step per
batch with gradient clipping, 1 torch thread. pg_torchrl runs ``Trainer`` from
``configs/reinforce_cartpole.yaml`` (TorchRL ``Collector``, ``VectorGymEnv``, ``FinishedEpisodes``,
``RewardToGoEstimator``, ``ReinforceLoss``; logging and evaluation off). The plain loop is the minimum:
numpy env steps, a torch forward per step, returns by a backward loop, one loss — and it trains on the
cut pieces of episodes at the batch ends instead of carrying them over, so it does slightly less work. Rounds alternate the two
so that machine noise hits both; the table reports the median over rounds.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv
from torch import nn

from pg_torchrl.config import load_config
from pg_torchrl.pipeline import Trainer

CONFIG = Path(__file__).parent.parent / "configs" / "reinforce_cartpole.yaml"


def plain_loop(total_frames: int, num_envs: int = 8, frames_per_batch: int = 4000, seed: int = 0) -> dict:
    torch.manual_seed(seed)
    env = CartPoleVectorEnv(num_envs=num_envs)  # NEXT_STEP autoreset: the step after a done is a reset
    policy = nn.Sequential(nn.Linear(4, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, 2))
    optim = torch.optim.Adam(policy.parameters(), lr=1e-2)
    obs, _ = env.reset(seed=seed)
    steps = frames_per_batch // num_envs
    frames, collect_s, update_s = 0, 0.0, 0.0
    prev_done = np.zeros(num_envs, dtype=bool)
    start = time.perf_counter()
    while frames < total_frames:
        t0 = time.perf_counter()
        obs_buf = np.zeros((steps, num_envs, 4), np.float32)
        act_buf = np.zeros((steps, num_envs), np.int64)
        rew_buf = np.zeros((steps, num_envs), np.float32)
        done_buf = np.zeros((steps, num_envs), bool)
        valid = np.zeros((steps, num_envs), bool)
        for t in range(steps):
            with torch.no_grad():
                logits = policy(torch.from_numpy(obs))
                action = torch.distributions.Categorical(logits=logits).sample().numpy()
            obs_buf[t], act_buf[t], valid[t] = obs, action, ~prev_done
            obs, r, te, tr, _ = env.step(action)
            rew_buf[t], done_buf[t] = r, te | tr
            prev_done = te | tr
        t1 = time.perf_counter()
        ret = np.zeros_like(rew_buf)
        acc = np.zeros(num_envs, np.float32)
        for t in reversed(range(steps)):
            acc = rew_buf[t] + 0.99 * acc * (~done_buf[t])
            ret[t] = acc
        m = valid.reshape(-1)
        adv = torch.from_numpy(ret.reshape(-1)[m])
        adv = (adv - adv.mean()) / adv.std().clamp_min(1e-8)
        logp = torch.distributions.Categorical(logits=policy(torch.from_numpy(obs_buf.reshape(-1, 4)[m]))).log_prob(
            torch.from_numpy(act_buf.reshape(-1)[m]))
        loss = -(logp * adv).mean()
        optim.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        optim.step()
        t2 = time.perf_counter()
        collect_s += t1 - t0
        update_s += t2 - t1
        frames += steps * num_envs
    wall = time.perf_counter() - start
    return {"fps": frames / wall, "collect_fps": frames / collect_s, "update_ms": 1e3 * update_s / (frames / frames_per_batch)}


def ours(total_frames: int, num_envs: int = 8, seed: int = 0) -> dict:
    cfg = load_config(CONFIG, [f"collector.total_frames={total_frames}", f"seed={seed}", "logger.backend=none",
                               f"env.num_envs={num_envs}",
                               "logger.progress=false", "eval.interval=0", "logger.checkpoint_interval=0",
                               "eval.episodes=1"])
    summary = Trainer(cfg, run_dir=tempfile.mkdtemp()).train()
    n_batches = total_frames / cfg.collector.frames_per_batch
    collect_s = summary["train_seconds"] - summary["update_seconds"]
    return {"fps": summary["fps"], "collect_fps": total_frames / collect_s,
            "update_ms": 1e3 * summary["update_seconds"] / n_batches}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=200_000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--envs", type=int, nargs="+", default=[8, 32], help="env counts (8 is the config's)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    results: dict[tuple[str, int], list[dict]] = {}
    for r in range(args.rounds):
        for n in args.envs:
            results.setdefault(("pg_torchrl Trainer", n), []).append(ours(args.frames, n, seed=r))
            results.setdefault(("plain gymnasium + torch", n), []).append(plain_loop(args.frames, n, seed=r))
    print(f"# REINFORCE on CartPole-v1, {args.frames} frames per run, 4000-frame batches, median of "
          f"{args.rounds} rounds, 1 torch thread")
    print()
    print("| implementation | envs | training frames/s | collection frames/s | update ms / batch | ours / plain |")
    print("|---|---:|---:|---:|---:|---:|")
    for (name, n), rs in results.items():
        m = {k: statistics.median(x[k] for x in rs) for k in rs[0]}
        plain = statistics.median(x["fps"] for x in results[("plain gymnasium + torch", n)])
        ratio = f"{m['fps'] / plain:.2f}" if name.startswith("pg_torchrl") else ""
        print(f"| {name} | {n} | {m['fps']:.0f} | {m['collect_fps']:.0f} | {m['update_ms']:.1f} | {ratio} |")


if __name__ == "__main__":
    main()
