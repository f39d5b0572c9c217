"""A config's training diagnostics over its run, for arms that each override some keys: why a run learns or
stands still, not only whether.

    python -m benchmarks.diagnose configs/ppo_hopper.yaml --frames 300032 --seeds 0 \\
        --arm config= --arm no-reward-norm=env.normalize_reward=false --arm log-std-0=model.init_log_std=0
    python -m benchmarks.diagnose configs/trpo_hopper.yaml --frames 1001472 --seeds 0 1 --eval-every 51200 \\
        --peer --arm config=

Each arm is one ``pg-torchrl train`` run per seed with the CSV logger, in ``runs/diagnose/<config>/<arm>_s<seed>/``;
two run side by side, one core each (``--jobs``). A finished run is kept (``--resume`` continues an interrupted
one from its checkpoint, exactly). The table gives, per arm and seed, the deterministic evaluation return at
each evaluation, and over each third of the run the means of what the update logged on its last epoch:

- σ̄, the policy's geometric-mean standard deviation, from the Gaussian's entropy
  H = Σⱼ (½ log 2πe + log σⱼ) over the d action dims: σ̄ = exp(H/d − ½ log 2πe) (state-independent log-std);
- PPO: KL, the k3 estimate of D_KL(π_old ‖ π_θ) (``train/kl_approx``); the clip fraction
  (``train/clip_fraction``); the critic's explained variance (``train/explained_variance``: the whole batch's,
  before the update's steps);
- TRPO: the accepted step's D_KL(π_old ‖ π_θ) per action dim (``trpo/kl`` / d; 0 where the line search
  rejected every candidate), the fraction of steps accepted (``trpo/accepted``), the explained variance.

``--peer`` adds the config's peer (the ``benchmarks.run`` cell that runs this config: Stable-Baselines3 /
sb3-contrib at RL Zoo's settings) on each seed as one more arm, ``sb3_s<seed>``, with SB3's CSV logger: its
evaluation curve is the harness's, its columns SB3's own records of the same quantities (``train/approx_kl``,
``train/clip_fraction``; ``train/kl_divergence_loss`` — per action dim already —,
``train/is_line_search_success``; ``train/explained_variance``) and σ̄ from its log-std parameter. SB3 writes an
update's records into the next rollout's row, one batch later than ours, and the last update's nowhere. SB3's
PPO KL and clip fraction are means over all the epochs' minibatches, ours over the last epoch's (larger, as the
policy has moved further by then): for like with like, give our arm ``ppo.target_kl=1e9``, which computes the
diagnostics on every step and never stops early. That is the same run where the policy's entropy has a closed
form (the Gaussian configs); a TanhNormal's is sampled, a draw per diagnosed step.
"""
from __future__ import annotations

import argparse
import csv
import json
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
# per algorithm, each column's (our key, its divisor: 1 or the action dims "d", the peer's SB3 key)
LOGGED = {
    "ppo": {"KL": ("train/kl_approx", 1, "train/approx_kl"),
            "clip fraction": ("train/clip_fraction", 1, "train/clip_fraction"),
            "explained var.": ("train/explained_variance", 1, "train/explained_variance")},
    "trpo": {"KL per action dim": ("trpo/kl", "d", "train/kl_divergence_loss"),
             "accepted": ("trpo/accepted", 1, "train/is_line_search_success"),
             "explained var.": ("train/explained_variance", 1, "train/explained_variance")},
}
PEER = "sb3"


def _progress_parts(run: Path) -> list[Path]:
    """SB3's CSV logs of a peer run: one part per start (a continued run writes a new one), oldest first."""
    logs = run / "logs"
    return sorted(logs.glob("progress_*.csv"), key=lambda p: int(p.stem.split("_")[1])) + \
        ([logs / "progress.csv"] if (logs / "progress.csv").is_file() else [])


def _series(run: Path, name: str) -> list[tuple[int, float]]:
    """Ours: ``logs/scalars/<name>.csv``; a peer run's: column ``name`` of SB3's CSV logs, a continued part
    replacing the rows of the earlier one from its first step on."""
    parts = _progress_parts(run)
    if parts:
        out: list[tuple[int, float]] = []
        for part in parts:
            with part.open() as f:
                rows = [(int(float(r["time/total_timesteps"])), r.get(name) or "") for r in csv.DictReader(f)]
            if rows:
                out = [x for x in out if x[0] < rows[0][0]]
            out += [(step, float(v)) for step, v in rows if v]
        return out
    path = run / "logs" / "scalars" / f"{name}.csv"
    if not path.is_file():
        return []
    rows = (line.split(",") for line in path.read_text().splitlines() if line.strip())
    return [(int(float(step)), float(value)) for step, value in rows]


def _evaluations(run: Path) -> list[tuple[int, float]]:
    """The deterministic evaluation return at each evaluation, the final one last."""
    result = run / "result.json"
    if result.is_file():  # a peer run: the harness's curve and final evaluation
        r = json.loads(result.read_text())
        return [(int(s), float(v)) for s, v in r["curve"]] + [(int(r["frames"]), float(r["final_mean"]))]
    return _series(run, "eval/episode_return")


def _thirds(series: list[tuple[int, float]], frames: int, fmt: str) -> str:
    parts = []
    for k in range(3):
        vals = [v for s, v in series if k * frames / 3 < s <= (k + 1) * frames / 3 and math.isfinite(v)]
        parts.append(format(statistics.fmean(vals), fmt) if vals else "–")
    return " / ".join(parts)


def summary(runs: dict[str, Path], frames: int, action_dim: int, algorithm: str = "ppo") -> str:
    c = 0.5 * math.log(2 * math.pi * math.e)
    columns = LOGGED.get(algorithm, LOGGED["ppo"])
    out = ["| arm, seed | evaluation return at each evaluation (steps) | final | σ̄ by thirds | "
           + " | ".join(f"{k} by thirds" for k in columns) + " |", "|---|---|---:|---|" + "---|" * len(columns)]
    for name, run in runs.items():
        peer = run.name.startswith(PEER + "_s")
        ev = _evaluations(run)
        sigma = _series(run, "diag/sigma") if peer else \
            [(s, math.exp(h / action_dim - c)) for s, h in _series(run, "train/entropy")]
        curve = ", ".join(f"{v:.0f}" for _, v in ev) + (f" (every {ev[0][0]:,})" if ev else "")
        out.append(f"| {name} | {curve or '–'} | {ev[-1][1]:.1f} | " if ev else f"| {name} | – | – | ")
        cells = []
        for label, (key, divisor, peer_key) in columns.items():
            d = 1 if peer or divisor == 1 else action_dim
            series = [(s, v / d) for s, v in _series(run, peer_key if peer else key)]
            cells.append(_thirds(series, frames, ".4f" if label.startswith("KL") else ".3f"))
        out[-1] += _thirds(sigma, frames, ".3f") + " | " + " | ".join(cells) + " |"
    return "\n".join(out)


def _peer_command(config: Path, seed: int, frames: int, run: Path) -> list[str]:
    """The harness's peer run of the cell that runs ``config`` (``benchmarks.run --job``), saving into ``run``
    and logging into ``run/logs``; an earlier start's log is kept as ``progress_<k>.csv``."""
    from benchmarks.run import CELLS

    cell = next((c for c in CELLS if c.config == config.name and c.sb3 and not c.variant), None)
    if cell is None:
        raise SystemExit(f"--peer: no benchmarks.run cell runs {config.name} with a peer")
    logs = run / "logs"
    if (logs / "progress.csv").is_file():
        (logs / "progress.csv").rename(logs / f"progress_{len(_progress_parts(run)) - 1}.csv")
    spec = {"cell": cell.name, "runner": "sb3", "frames": frames, "seed": seed, "cpu": None, "run_dir": str(run),
            "save_every": None, "log_dir": str(logs)}
    return [sys.executable, "-m", "benchmarks.run", "--job", json.dumps(spec)]


def _peer_result(run: Path, log: Path) -> None:
    """The finished peer run's harness result (its log's last ``RESULT`` line) into ``run/result.json``."""
    lines = [line for line in log.read_text().splitlines() if line.startswith("RESULT ")]
    if not lines:
        raise SystemExit(f"{run.name}: finished without a result (see {log})")
    (run / "result.json").write_text(lines[-1][len("RESULT "):])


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
    parser.add_argument("--peer", action="store_true",
                        help="also run the config's SB3 / sb3-contrib peer on each seed (arm sb3), with its logs")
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
    if PEER in arms:  # its runs' directories are read as the peer's
        raise SystemExit(f"--arm {PEER}: the name of the peer's arm (--peer); name the arm otherwise")
    runs, jobs = {}, []
    for seed in args.seeds:
        for name, overrides in [*arms.items(), *([(PEER, None)] if args.peer else [])]:
            run = out / f"{name}_s{seed}"
            runs[f"{name}, {seed}"] = run
            if (run / "finished").is_file():
                continue
            if run.exists() and not args.resume:
                raise SystemExit(f"{run} holds an unfinished run: pass --resume to continue it, or remove it")
            saved = (run / "clock.json") if overrides is None else (run / "checkpoint.pt")
            if run.exists() and not saved.is_file():
                shutil.rmtree(run)  # stopped before its first save: nothing to continue
            if overrides is None:
                run.mkdir(parents=True, exist_ok=True)
                jobs.append((run, _peer_command(args.config, seed, args.frames, run)))
                continue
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
            proc = subprocess.Popen(["taskset", "-c", str(core), *cmd], stdout=log, stderr=subprocess.STDOUT, cwd=ROOT,
                                    env={**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})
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
            if run.name.startswith(PEER + "_s"):
                _peer_result(run, out / f"{run.name}.log")
            (run / "finished").write_text("")
        print(f"{run.name}: exit {rc}" + ("" if rc == 0 else f" (see {out / (run.name + '.log')})"), flush=True)
    print(summary(runs, args.frames, action_dim, cfg.algorithm))


if __name__ == "__main__":
    main()
