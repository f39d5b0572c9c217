"""A config's training diagnostics over its run, for arms that each override some keys: why a run learns or
stands still, not only whether.

    python -m benchmarks.diagnose configs/ppo_hopper.yaml --frames 300032 --seeds 0 \\
        --arm config= --arm no-reward-norm=env.normalize_reward=false --arm log-std-0=model.init_log_std=0

Each arm is one ``pg-torchrl train`` run per seed with the CSV logger, in ``runs/diagnose/<config>/<arm>_s<seed>/``;
two run side by side, one core each (``--jobs``). A finished run is kept (``--resume`` continues an interrupted
one from its checkpoint, exactly). The table gives, per arm and seed, the deterministic evaluation return at
each evaluation, and over each third of the run the means of what the update logged on its last epoch:

- σ̄, the policy's geometric-mean standard deviation, from the Gaussian's entropy
  H = Σⱼ (½ log 2πe + log σⱼ) over the d action dims: σ̄ = exp(H/d − ½ log 2πe) (state-independent log-std);
- KL, the k3 estimate of D_KL(π_old ‖ π_θ) (``train/kl_approx``); the clip fraction (``train/clip_fraction``);
  the critic's explained variance (``train/explained_variance``: the whole batch's, before the update's steps).
"""
from __future__ import annotations

import argparse
import math
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym

from pg_torchrl.app.config import load_config

ROOT = Path(__file__).resolve().parents[1]
LOGGED = {"KL": "train/kl_approx", "clip fraction": "train/clip_fraction",
          "explained var.": "train/explained_variance"}


def _series(run: Path, name: str) -> list[tuple[int, float]]:
    path = run / "logs" / "scalars" / f"{name}.csv"
    if not path.is_file():
        return []
    rows = (line.split(",") for line in path.read_text().splitlines() if line.strip())
    return [(int(float(step)), float(value)) for step, value in rows]


def _thirds(series: list[tuple[int, float]], frames: int, fmt: str) -> str:
    parts = []
    for k in range(3):
        vals = [v for s, v in series if k * frames / 3 < s <= (k + 1) * frames / 3 and math.isfinite(v)]
        parts.append(format(statistics.fmean(vals), fmt) if vals else "–")
    return " / ".join(parts)


def summary(runs: dict[str, Path], frames: int, action_dim: int) -> str:
    c = 0.5 * math.log(2 * math.pi * math.e)
    out = ["| arm, seed | evaluation return at each evaluation (steps) | final | σ̄ by thirds | "
           + " | ".join(f"{k} by thirds" for k in LOGGED) + " |", "|---|---|---:|---|" + "---|" * len(LOGGED)]
    for name, run in runs.items():
        ev = _series(run, "eval/episode_return")
        sigma = [(s, math.exp(h / action_dim - c)) for s, h in _series(run, "train/entropy")]
        curve = ", ".join(f"{v:.0f}" for _, v in ev) + (f" (every {ev[0][0]:,})" if ev else "")
        out.append(f"| {name} | {curve or '–'} | {ev[-1][1]:.1f} | " if ev else f"| {name} | – | – | ")
        out[-1] += _thirds(sigma, frames, ".3f") + " | " + " | ".join(
            _thirds(_series(run, key), frames, ".4f" if label == "KL" else ".3f") for label, key in LOGGED.items()) + " |"
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("config", type=Path)
    parser.add_argument("--arm", action="append", required=True, metavar="NAME=OVERRIDES",
                        help="an arm: its name, '=', then space-separated key=value overrides (none: the config)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--frames", type=int, required=True, help="env steps per run")
    parser.add_argument("--eval-every", type=int, default=25_600, help="env steps between evaluations")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--resume", action="store_true", help="continue interrupted runs from their checkpoints")
    parser.add_argument("--out", type=Path, help="default: runs/diagnose/<config name>")
    args = parser.parse_args(argv)
    cfg = load_config(args.config, [])
    action_dim = math.prod(gym.make(cfg.env.id).action_space.shape or (1,))
    out = args.out or ROOT / "runs" / "diagnose" / args.config.stem
    fpb = cfg.collector.frames_per_batch
    arms = {}
    for spec in args.arm:
        name, sep, overrides = spec.partition("=")
        if not sep or not name:
            raise SystemExit(f"--arm {spec!r}: expected NAME=OVERRIDES (NAME= for the config as it is)")
        arms[name] = overrides.split()
    runs, jobs = {}, []
    for seed in args.seeds:
        for name, overrides in arms.items():
            run = out / f"{name}_s{seed}"
            runs[f"{name}, {seed}"] = run
            if (run / "finished").is_file():
                continue
            if run.exists() and not args.resume:
                raise SystemExit(f"{run} holds an unfinished run: pass --resume to continue it, or remove it")
            if run.exists() and not (run / "checkpoint.pt").is_file():
                shutil.rmtree(run)  # stopped before its first checkpoint: nothing to continue
            cmd = ([sys.executable, "-m", "pg_torchrl.app.cli", "resume", str(run)] if (run / "checkpoint.pt").is_file()
                   else [sys.executable, "-m", "pg_torchrl.app.cli", "train", str(args.config), f"seed={seed}",
                         *overrides, f"collector.total_frames={args.frames}", "logger.backend=csv",
                         f"logger.run_dir={out}", f"logger.name={run.name}", "logger.progress=false",
                         f"eval.interval={max(1, args.eval_every // fpb)}", "logger.checkpoint_interval=10"])
            jobs.append((run, cmd))
    running: list[tuple[Path, subprocess.Popen, int]] = []
    cores = sorted(os.sched_getaffinity(0))
    while jobs or running:
        while jobs and len(running) < args.jobs:
            run, cmd = jobs.pop(0)
            core = next(c for c in cores if c not in {r[2] for r in running})
            run.parent.mkdir(parents=True, exist_ok=True)
            log = open(out / f"{run.name}.log", "a")
            proc = subprocess.Popen(["taskset", "-c", str(core), *cmd], stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
            print(f"started {run.name} on core {core}", flush=True)
            running.append((run, proc, core))
        ended = [r for r in running if r[1].poll() is not None]
        if not ended:
            time.sleep(2)
            continue
        run, proc, core = ended[0]
        rc = proc.returncode
        running.remove((run, proc, core))
        if rc == 0:
            (run / "finished").write_text("")
        print(f"{run.name}: exit {rc}" + ("" if rc == 0 else f" (see {out / (run.name + '.log')})"), flush=True)
    print(summary(runs, args.frames, action_dim))


if __name__ == "__main__":
    main()
