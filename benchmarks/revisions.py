"""Training frames/s of two revisions of pg_torchrl, interleaved in one run: did a change slow anything down?

    python -m benchmarks.revisions --base 3194b26 [--head WORKTREE] [--cells ppo a2c trpo reinforce]
                                   [--rounds 3] [--frames N]

Each round trains every CartPole cell once with the base revision (a temporary ``git worktree``) and once
with the working tree, in alternating order, each in its own subprocess with ``torch.set_num_threads(1)``,
the cell's own config of that revision (``configs/<algorithm>_cartpole.yaml``), no logger, no evaluation
before the end. Frames/s is the trainer's training frames/s (collection and updates; evaluations and
checkpoints excluded). The table gives the median over rounds and the ratio head / base; the machine is
shared and noisy, so only ratios measured in the same run mean anything. A cell missing from the base
revision is run for the head only.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from pg_torchrl.app.algorithms import ALGORITHMS

ROOT = Path(__file__).resolve().parents[1]
# each algorithm's CartPole budget, from its declaration (pg_torchrl.app.algorithms.<name>)
FRAMES = {name: a.benchmark_frames for name, a in ALGORITHMS.items()}

_RUN = """
import json, sys, tempfile, torch
torch.set_num_threads(1)
try:  # the application's package since the two-layer layout
    from pg_torchrl.app.config import load_config
    from pg_torchrl.app.trainer import Trainer
except ImportError:
    from pg_torchrl.config import load_config
    try:
        from pg_torchrl.trainer import Trainer
    except ImportError:  # revisions before the trainer/pipeline split
        from pg_torchrl.pipeline import Trainer
cfg = load_config(sys.argv[1], ["logger.backend=none", "logger.progress=false", "logger.checkpoint_interval=0",
                                "eval.interval=0", "eval.episodes=2", f"collector.total_frames={sys.argv[2]}"])
summary = Trainer(cfg, run_dir=tempfile.mkdtemp()).train()
code = __import__("pg_torchrl").__file__
print("RESULT " + json.dumps({"fps": summary["fps"], "frames": summary["frames"], "code": code}))
"""


def run(tree: Path, algorithm: str, frames: int) -> float:
    config = tree / "configs" / f"{algorithm}_cartpole.yaml"
    env = {**os.environ, "PYTHONPATH": str(tree)}
    proc = subprocess.run([sys.executable, "-c", _RUN, str(config), str(frames)], capture_output=True, text=True,
                          env=env, cwd=tempfile.gettempdir())
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"{algorithm} at {tree} failed:\n{proc.stderr[-3000:]}")
    result = json.loads(lines[-1][len("RESULT "):])
    if not result["code"].startswith(str(tree)):
        raise RuntimeError(f"ran {result['code']}, not the code of {tree}")
    return result["fps"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.revisions", description=__doc__.split("\n")[0])
    parser.add_argument("--base", required=True, help="a git revision (commit, tag, branch)")
    parser.add_argument("--head", default=str(ROOT), help="the tree to compare (default: this working tree)")
    parser.add_argument("--cells", nargs="+", default=list(FRAMES), choices=list(FRAMES))
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--frames", type=int, help="env steps per run for every cell (default: each algorithm's "
                        "CartPole budget); longer runs, less noise")
    args = parser.parse_args(argv)
    budget = {a: args.frames or FRAMES[a] for a in args.cells}
    head = Path(args.head).resolve()
    with tempfile.TemporaryDirectory(prefix="pg_torchrl_base_") as tmp:
        base = Path(tmp) / "base"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base), args.base], check=True)
        try:
            fps: dict[tuple[str, str], list[float]] = {}
            for r in range(args.rounds):
                for algorithm in args.cells:
                    frames = budget[algorithm]
                    trees = [("base", base), ("head", head)]
                    for side, tree in trees if r % 2 == 0 else trees[::-1]:
                        if not (tree / "configs" / f"{algorithm}_cartpole.yaml").is_file():
                            continue
                        fps.setdefault((algorithm, side), []).append(run(tree, algorithm, frames))
                        print(f"round {r + 1}/{args.rounds} {algorithm:9s} {side}: {fps[algorithm, side][-1]:.0f} "
                              "frames/s", flush=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False)
    print(f"\n| cell | frames | base {args.base} frames/s | head frames/s | head / base |")
    print("|---|---:|---:|---:|---:|")
    for algorithm in args.cells:
        b, h = fps.get((algorithm, "base")), fps.get((algorithm, "head"))
        mb = statistics.median(b) if b else None
        mh = statistics.median(h)
        ratio = f"{mh / mb:.3f}" if mb else "– (not in base)"
        print(f"| {algorithm}/CartPole-v1 | {budget[algorithm]} | "
              f"{f'{mb:.0f}' if mb else '–'} | {mh:.0f} | {ratio} |")
    print(f"\n(medians over {args.rounds} rounds, base and head interleaved, one subprocess per run, "
          "torch.set_num_threads(1))")
    return 0


if __name__ == "__main__":
    sys.exit(main())
