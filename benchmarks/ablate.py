"""With and without: one benchmark cell's config against itself with some keys overridden, on the same seeds.

    python -m benchmarks.ablate ppo/Pendulum-v1 --without model.exploration=gaussian \\
        model.continuous_distribution=tanh_normal --seeds 0 1 2

What a feature is worth on a cell, measured as ``benchmarks.run`` measures the cell (its budget, its evaluation
every ``eval_every`` steps, 10 deterministic episodes): final evaluation return per seed and mean ± std over
the seeds, and env steps to the cell's threshold (median over seeds, an unreached seed counting as infinite).
The two arms alternate within each seed. Runs are saved one by one to ``--json`` (default
``runs/ablations/<cell>.json``); ``--resume`` keeps the saved ones. Prints a markdown table.
"""
from __future__ import annotations

import argparse
import json
import math
import statistics
from dataclasses import asdict
from pathlib import Path

from benchmarks.run import CELLS_BY_NAME, ROOT, THRESHOLDS, Result, run_ours
from pg_torchrl.app._io import atomic_write


def _median_steps(steps: list) -> str:
    ranked = sorted(math.inf if s is None else s for s in steps)
    m = statistics.median(ranked)
    return "–" if math.isinf(m) else f"{m:.0f}"


def table(cell: str, runs: dict[str, list[Result]], without: list[str]) -> str:
    threshold = THRESHOLDS[CELLS_BY_NAME[cell].env_id]
    out = [f"| {cell} | seeds | final eval per seed | mean ± std | steps to {threshold:g} per seed | median (reached) |",
           "|---|---|---|---:|---|---:|"]
    for arm, results in runs.items():
        finals = [r.final_mean for r in results]
        steps = [r.steps_to_threshold for r in results]
        name = "with (the config)" if arm == "with" else f"without: `{' '.join(without)}`"
        out.append(f"| {name} | {[r.seed for r in results]} | {', '.join(f'{f:.1f}' for f in finals)} | "
                   f"{statistics.fmean(finals):.1f} ± {statistics.pstdev(finals):.1f} | "
                   f"{', '.join('–' if s is None else str(s) for s in steps)} | "
                   f"{_median_steps(steps)} ({sum(s is not None for s in steps)}/{len(steps)}) |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("cell", choices=sorted(CELLS_BY_NAME), metavar="CELL", help="e.g. ppo/Pendulum-v1")
    parser.add_argument("--without", nargs="+", required=True, help="key=value overrides of the other arm")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--suite", default="full", help="whose budget (default: full)")
    parser.add_argument("--frames", type=int, help="env steps per run (default: the suite's budget)")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--resume", action="store_true")
    args = parser.parse_args(argv)
    cell = CELLS_BY_NAME[args.cell]
    path = args.json or ROOT / "runs" / "ablations" / f"{args.cell.replace('/', '_')}.json"
    saved = json.loads(path.read_text()) if args.resume and path.exists() else []
    if saved and saved[0]["without"] != args.without:
        raise SystemExit(f"{path} holds an ablation of {saved[0]['without']}, not {args.without}: no --resume")
    for seed in args.seeds:
        for arm, overrides in (("with", ()), ("without", tuple(args.without))):
            if any(r["arm"] == arm and r["seed"] == seed for r in saved):
                continue
            result = run_ours(cell, args.frames or cell.frames[args.suite], seed, overrides)
            saved.append({"arm": arm, "seed": seed, "without": args.without, "result": asdict(result)})
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(path, lambda f: f.write(json.dumps(saved, indent=1).encode()))
            print(f"{args.cell} seed {seed} {arm}: final {result.final_mean:.1f}, "
                  f"steps to threshold {result.steps_to_threshold}", flush=True)
    runs = {arm: [Result(**r["result"]) for r in saved if r["arm"] == arm and r["seed"] in args.seeds]
            for arm in ("with", "without")}
    print(table(args.cell, runs, args.without))


if __name__ == "__main__":
    main()
