"""pg-torchrl train | resume | evaluate | plot: policy-gradient training on TorchRL.

    pg-torchrl train configs/ppo_cartpole.yaml seed=3 ppo.target_kl=0.02
    pg-torchrl resume runs/<run>/checkpoint.pt [collector.total_frames=400000] [--schedule stretch]
    pg-torchrl evaluate runs/<run> --episodes 10
    pg-torchrl plot runs/<run>/checkpoint.pt

Exit codes: 0 done; 1 the run or the evaluation went non-finite; 2 a bad config, file or command line (one
line on stderr); 3 the env raised (its traceback, then one line) or an episode never ended; 4 a collector
worker or Ray actor died or stalled; 5 a checkpoint, log or figure could not be written (no space, read-only,
permission); 130 interrupted (Ctrl-C, SIGTERM). After 3, 4 and 5 the line names the last good checkpoint, which
``pg-torchrl resume`` continues once the cause is fixed.
"""
from __future__ import annotations

import argparse
import json
import sys

from pg_torchrl.app.checkpoint import CheckpointError
from pg_torchrl.app.config import ConfigError, load_config

CHECKPOINT_HELP = "a run's checkpoint.pt, e.g. runs/<run>/checkpoint.pt, or its run directory"
# the errors a user can fix (a config, a file, a missing extra): one line, exit code 2, no traceback
USER_ERRORS = (CheckpointError, ConfigError, FileNotFoundError, FileExistsError, ImportError)


def _train(args: argparse.Namespace) -> int:
    from pg_torchrl.app.trainer import Trainer

    return _run(Trainer(load_config(args.config, args.overrides)))


def _resume(args: argparse.Namespace) -> int:
    from pg_torchrl.app.trainer import trainer_from_checkpoint

    trainer, state = trainer_from_checkpoint(args.checkpoint, args.overrides, resume=True, schedule=args.schedule)
    print(f"resuming from iteration {state['iteration']} ({state['frames']} frames)", flush=True)
    if state["frames"] >= trainer.cfg.collector.total_frames:
        print(f"the run has reached collector.total_frames={trainer.cfg.collector.total_frames}: nothing to train "
              "(extend it with collector.total_frames=<more>)", flush=True)
    return _run(trainer)


def _run(trainer) -> int:
    from pg_torchrl.app import faults
    from pg_torchrl.app.trainer import TrainingInterrupted
    from pg_torchrl.updates import NonFiniteLossError

    cfg = trainer.cfg
    print(f"training {cfg.algorithm} ({cfg.estimator.name}) on {cfg.env.id} for {cfg.collector.total_frames} "
          f"frames; run directory: {trainer.run_dir}", flush=True)
    try:
        summary = trainer.train()
    except NonFiniteLossError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except faults.RunFault as err:  # the env, a worker or the disk: one line (after the env's own traceback)
        return faults.report(err)
    except TrainingInterrupted as err:  # a first Ctrl-C / SIGTERM: train() saved the last consistent state
        print(f"\ninterrupted ({err.signal}); checkpoint saved at {err.frames} frames: {err.checkpoint} "
              f"(continue with: pg-torchrl resume {err.checkpoint})", file=sys.stderr)
        return 130
    except KeyboardInterrupt:  # a second signal: train() saved nothing new
        last = trainer.last_checkpoint
        if last is None:
            print(f"\ninterrupted at {trainer.frames} frames; no checkpoint was saved", file=sys.stderr)
        else:
            frames, path = last
            print(f"\ninterrupted at {trainer.frames} frames; nothing new was saved: the last checkpoint is "
                  f"{path} at {frames} frames (continue with: pg-torchrl resume {path})", file=sys.stderr)
        return 130
    speed = f"{summary['fps']:.0f} frames/s" if summary["trained_frames"] else "no frames trained"
    print(f"final evaluation return: {summary['eval_return']:.1f} ± {summary['eval_return_std']:.1f} "
          f"over {cfg.eval.episodes} episodes after {summary['frames']} frames ({speed})")
    if cfg.logger.backend == "none":
        print("logs:           none (logger.backend=none)")
    else:
        print(f"logs:           {trainer.run_dir}/logs")
    print(f"checkpoint:     {summary['checkpoint']}")
    print(f"learning curve: {summary['learning_curve']}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    import numpy as np

    from pg_torchrl.app.trainer import evaluate, trainer_from_checkpoint

    trainer, state = trainer_from_checkpoint(args.checkpoint, [f"eval.episodes={args.episodes}"])
    # the evaluation seeds of training: the same weights and episodes give the numbers the run logged
    returns = evaluate(trainer.actor, trainer.eval_env, seed=trainer.eval_seed)
    if not np.isfinite(returns).all():
        print(f"error: {trainer.cfg.env.id}: non-finite evaluation returns {[float(r) for r in returns]} from "
              f"{args.checkpoint} (checkpoint at {state['frames']} frames)", file=sys.stderr)
        return 1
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

    from pg_torchrl.app.checkpoint import load_checkpoint
    from pg_torchrl.app.trainer import History
    from pg_torchrl.app.plotting import plot_history

    state = load_checkpoint(args.checkpoint)
    if "history" not in state:
        raise CheckpointError(f"{args.checkpoint}: the checkpoint has no learning history to plot")
    out = Path(args.out) if args.out else Path(args.checkpoint).with_name("learning_curve.png")
    cfg = state["config"]
    plot_history(History(**state["history"]), episodes=cfg["eval"]["episodes"],
                 title=f"{cfg['algorithm']} / {cfg['estimator']['name']} on {cfg['env']['id']}", path=out)
    print(out)
    return 0


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def _parser() -> tuple[argparse.ArgumentParser, dict[str, argparse.ArgumentParser]]:
    from pg_torchrl.app.algorithms import ALGORITHMS

    epilog = "algorithms (the config's algorithm: key):\n" + "\n".join(
        f"  {name:10s} {entry.summary}" for name, entry in ALGORITHMS.items())
    parser = argparse.ArgumentParser(prog="pg-torchrl", description=__doc__.split("\n")[0], epilog=epilog,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    commands = {}
    p = commands["train"] = sub.add_parser("train", help="train from a YAML config with key=value overrides")
    p.add_argument("config", help="a YAML file, e.g. configs/ppo_cartpole.yaml")
    p.add_argument("overrides", nargs="*", help="key=value, e.g. seed=3 loss.entropy_coeff=0.01")
    p.set_defaults(func=_train)
    p = commands["resume"] = sub.add_parser("resume",
                                            help="continue an interrupted or finished run from its checkpoint")
    p.add_argument("checkpoint", help=CHECKPOINT_HELP)
    p.add_argument("overrides", nargs="*", help="key=value, e.g. collector.total_frames=400000 (a larger budget, "
                                                "rounded up to whole batches)")
    p.add_argument("--schedule", choices=("stretch", "restart", "continue"), default=None,
                   help="the lr / clip annealing when the budget changes: stretch (default; as if the new budget had "
                        "been planned from the start), restart (from 1 at the resume to 0 at the new end), continue "
                        "(from the factor reached, to 0 at the new end; refused if it reached 0)")
    p.set_defaults(func=_resume)
    p = commands["evaluate"] = sub.add_parser("evaluate",
                                              help="deterministic episodes of a checkpoint's policy, true return")
    p.add_argument("checkpoint", help=CHECKPOINT_HELP)
    p.add_argument("--episodes", type=_positive_int, default=10, help="episodes to run, one per env (default: 10)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_evaluate)
    p = commands["plot"] = sub.add_parser("plot", help="redraw a checkpoint's learning curve")
    p.add_argument("checkpoint", help=CHECKPOINT_HELP)
    p.add_argument("--out", default=None, help="the PNG to write (default: learning_curve.png beside the checkpoint)")
    p.set_defaults(func=_plot)
    return parser, commands


def main(argv: list[str] | None = None) -> int:
    parser, commands = _parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # reported by the subcommand, with its usage (argparse would print the top-level one)
        commands[args.command].error(f"unrecognized arguments: {' '.join(unknown)}")
    try:
        return args.func(args)
    except USER_ERRORS as err:
        print(f"error: {_one_line(err)}", file=sys.stderr)
        return 2


def _one_line(err: BaseException) -> str:
    return " ".join(line.strip() for line in str(err).strip().splitlines()) or type(err).__name__


if __name__ == "__main__":
    sys.exit(main())
