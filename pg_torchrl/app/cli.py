"""pg-torchrl train | resume | evaluate | plot | config: policy-gradient training on TorchRL.

    pg-torchrl train configs/ppo_cartpole.yaml seed=3 ppo.target_kl=0.02
    pg-torchrl config configs/ppo_cartpole.yaml ppo.clip_epsilon=0.1   # the resolved config, every key explained
    pg-torchrl resume runs/<run>/checkpoint.pt [collector.total_frames=400000]
    pg-torchrl evaluate runs/<run>/checkpoint.pt --episodes 10
    pg-torchrl plot runs/<run>/checkpoint.pt

Exit codes: 0 done; 1 the run or the evaluation went non-finite; 2 a bad config, file or command line (one
line on stderr); 130 interrupted (Ctrl-C, SIGTERM).
"""
# The help, the usage errors and the config's schema errors (unknown key, wrong type, bad YAML, missing file)
# answer before torch is imported: this module and the schema import none of the library at the top.
from __future__ import annotations

import argparse
import json
import sys

from pg_torchrl.app.config import ConfigError, load_config, parse_config

CHECKPOINT_HELP = "a run's checkpoint.pt, e.g. runs/<run>/checkpoint.pt"
# the errors a user can fix (a config, a file, a missing extra): one line, exit code 2, no traceback;
# plus CheckpointError, once pg_torchrl.app.checkpoint (which imports torch) is loaded
USER_ERRORS = (ConfigError, FileNotFoundError, FileExistsError, ImportError)


def _user_errors() -> tuple[type[BaseException], ...]:
    checkpoint = sys.modules.get("pg_torchrl.app.checkpoint")
    return USER_ERRORS + ((checkpoint.CheckpointError,) if checkpoint is not None else ())


def _train(args: argparse.Namespace) -> int:
    parse_config(args.config, args.overrides)  # the schema errors, before torch is imported
    cfg = load_config(args.config, args.overrides)
    if args.show:
        print(show_config(cfg))
        return 0
    from pg_torchrl.app.trainer import Trainer

    return _run(Trainer(cfg))


def _config(args: argparse.Namespace) -> int:
    if args.config is not None and "=" in args.config and not args.config.endswith((".yaml", ".yml")):
        args.overrides, args.config = [args.config, *args.overrides], None  # overrides of the defaults only
    print(show_config(load_config(args.config, args.overrides)))
    return 0


def show_config(cfg) -> str:
    """The resolved config as YAML (it loads back), each key with its type, its default (the schema's, or the
    constructor parameter that owns it) and its meaning, as comments."""
    import yaml

    from pg_torchrl.app.schema import describe, field_docs, TrainConfig

    sections = field_docs(TrainConfig)
    lines, current = [], None
    for key, kind, default, value, meaning in describe(cfg):
        section, _, name = key.rpartition(".")
        if section != current:
            current = section
            if section:
                lines.append(f"{section}:  # {sections.get(section, '')}".rstrip(" #"))
        text = yaml.safe_dump(value, default_flow_style=True, allow_unicode=True).strip()
        text = text.removesuffix("\n...").removesuffix("...").strip()
        indent = "  " if section else ""
        lines.append(f"{indent}{name}: {text}  # {kind}; default {default}" + (f": {meaning}" if meaning else ""))
    return "\n".join(lines)


def _resume(args: argparse.Namespace) -> int:
    from pg_torchrl.app.trainer import trainer_from_checkpoint

    trainer, state = trainer_from_checkpoint(args.checkpoint, args.overrides, resume=True)
    print(f"resuming from iteration {state['iteration']} ({state['frames']} frames)", flush=True)
    return _run(trainer)


def _run(trainer) -> int:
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
    print(f"final evaluation return: {summary['eval_return']:.1f} ± {summary['eval_return_std']:.1f} "
          f"over {cfg.eval.episodes} episodes after {summary['frames']} frames "
          f"({summary['fps']:.0f} frames/s)")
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

    from pg_torchrl.app.checkpoint import CheckpointError, load_checkpoint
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
    p.add_argument("--show", action="store_true", help="print the resolved config (as pg-torchrl config) and exit")
    p.set_defaults(func=_train)
    about = "print the resolved config: every key with its value, type, default and meaning (YAML that loads back)"
    p = commands["config"] = sub.add_parser("config", help=about, description=about)
    p.add_argument("config", nargs="?", default=None,
                   help="a YAML file, e.g. configs/ppo_cartpole.yaml (none: the schema's defaults)")
    p.add_argument("overrides", nargs="*", help="key=value, e.g. ppo.clip_epsilon=0.1")
    p.set_defaults(func=_config)
    p = commands["resume"] = sub.add_parser("resume",
                                            help="continue an interrupted or finished run from its checkpoint")
    p.add_argument("checkpoint", help=CHECKPOINT_HELP)
    p.add_argument("overrides", nargs="*", help="key=value, e.g. collector.total_frames=400000 (a larger budget, "
                                                "rounded up to whole batches)")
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
    except _user_errors() as err:
        print(f"error: {_one_line(err)}", file=sys.stderr)
        return 2


def _one_line(err: BaseException) -> str:
    return " ".join(line.strip() for line in str(err).strip().splitlines()) or type(err).__name__


if __name__ == "__main__":
    sys.exit(main())
