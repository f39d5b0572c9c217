"""pg-torchrl train | resume | evaluate | plot: policy-gradient training on TorchRL.

    pg-torchrl train configs/ppo_cartpole.yaml seed=3 ppo.target_kl=0.02
    pg-torchrl resume runs/<run>/checkpoint.pt [collector.total_frames=400000]
    pg-torchrl evaluate runs/<run>/checkpoint.pt --episodes 10
    pg-torchrl plot runs/<run>/checkpoint.pt
"""
from __future__ import annotations

import argparse
import json
import sys

from pg_torchrl.config import ConfigError, load_config


def _train(args: argparse.Namespace) -> int:
    from pg_torchrl.trainer import Trainer

    return _run(Trainer(load_config(args.config, args.overrides)))


def _resume(args: argparse.Namespace) -> int:
    from pg_torchrl.trainer import trainer_from_checkpoint

    trainer, state = trainer_from_checkpoint(args.checkpoint, args.overrides, resume=True)
    print(f"resuming from iteration {state['iteration']} ({state['frames']} frames)", flush=True)
    return _run(trainer)


def _run(trainer) -> int:
    from pg_torchrl.updates import NonFiniteLossError

    cfg = trainer.cfg
    print(f"training {cfg.algorithm} ({cfg.estimator.name}) on {cfg.env.id} for {cfg.collector.total_frames} "
          f"frames; run directory: {trainer.run_dir}", flush=True)
    try:
        summary = trainer.train()
    except NonFiniteLossError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"\ninterrupted at {trainer.frames} frames; checkpoint saved: {trainer.run_dir / 'checkpoint.pt'} "
              f"(continue with: pg-torchrl resume {trainer.run_dir / 'checkpoint.pt'})", file=sys.stderr)
        return 130
    print(f"final evaluation return: {summary['eval_return']:.1f} ± {summary['eval_return_std']:.1f} "
          f"over {cfg.eval.episodes} episodes after {summary['frames']} frames "
          f"({summary['fps']:.0f} frames/s)")
    print(f"logs:           {trainer.run_dir}/logs")
    print(f"checkpoint:     {summary['checkpoint']}")
    print(f"learning curve: {summary['learning_curve']}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from pg_torchrl.trainer import evaluate, trainer_from_checkpoint

    trainer, state = trainer_from_checkpoint(args.checkpoint, [f"eval.episodes={args.episodes}"])
    returns = evaluate(trainer.actor, trainer.eval_env)
    result = {
        "env": trainer.cfg.env.id,
        "frames": state["frames"],
        "episodes": len(returns),
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "returns": [float(r) for r in returns],
    }
    print(json.dumps(result) if args.json else
          f"{result['env']}: return {result['return_mean']:.1f} ± {result['return_std']:.1f} over "
          f"{result['episodes']} deterministic episodes (checkpoint at {result['frames']} frames)")
    return 0


def _plot(args: argparse.Namespace) -> int:
    from pathlib import Path

    from pg_torchrl.checkpoint import load_checkpoint
    from pg_torchrl.trainer import History
    from pg_torchrl.plotting import plot_history

    state = load_checkpoint(args.checkpoint)
    out = Path(args.out) if args.out else Path(args.checkpoint).with_name("learning_curve.png")
    cfg = state["config"]
    plot_history(History(**state["history"]),
                 title=f"{cfg['algorithm']} / {cfg['estimator']['name']} on {cfg['env']['id']}", path=out)
    print(out)
    return 0


def main(argv: list[str] | None = None) -> int:
    from pg_torchrl.algorithms import ALGORITHMS

    epilog = "algorithms (the config's `algorithm`):\n" + "\n".join(
        f"  {name:10s} {entry.summary}" for name, entry in ALGORITHMS.items())
    parser = argparse.ArgumentParser(prog="pg-torchrl", description=__doc__.split("\n")[0], epilog=epilog,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("train", help="train from a YAML config with key=value overrides")
    p.add_argument("config", help="a YAML file, e.g. configs/ppo_cartpole.yaml")
    p.add_argument("overrides", nargs="*", help="key=value, e.g. seed=3 loss.entropy_coeff=0.01")
    p.set_defaults(func=_train)
    p = sub.add_parser("resume", help="continue an interrupted or finished run from its checkpoint")
    p.add_argument("checkpoint")
    p.add_argument("overrides", nargs="*", help="key=value, e.g. collector.total_frames=400000")
    p.set_defaults(func=_resume)
    p = sub.add_parser("evaluate", help="deterministic episodes of a checkpoint's policy, true return")
    p.add_argument("checkpoint")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_evaluate)
    p = sub.add_parser("plot", help="redraw a checkpoint's learning curve")
    p.add_argument("checkpoint")
    p.add_argument("--out", default=None)
    p.set_defaults(func=_plot)
    args = parser.parse_args(argv)
    if getattr(args, "episodes", 1) < 1:
        parser.error(f"--episodes must be >= 1, got {args.episodes}")
    try:
        return args.func(args)
    except (ConfigError, FileNotFoundError, ImportError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
