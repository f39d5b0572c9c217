"""pg-torchrl train | resume | evaluate | plot | config | record | export | tune: policy-gradient training on TorchRL.

    pg-torchrl train configs/ppo_cartpole.yaml seed=3 ppo.target_kl=0.02
    pg-torchrl config configs/ppo_cartpole.yaml ppo.clip_epsilon=0.1   # the resolved config, every key explained
    pg-torchrl resume runs/<run>/checkpoint.pt [collector.total_frames=400000] [--schedule stretch]
    pg-torchrl evaluate runs/<run> --episodes 10
    pg-torchrl plot runs/<run>/checkpoint.pt
    pg-torchrl record runs/<run> --episodes 3 --out agent.gif
    pg-torchrl export runs/<run> --format onnx
    pg-torchrl tune configs/ppo_cartpole.yaml --trials 50 --jobs 2

Exit codes: 0 done; 1 the run or the evaluation went non-finite; 2 a bad config, file or command line (one
line on stderr); 3 the env raised (its traceback, then one line) or an episode never ended; 4 a collector
worker or Ray actor died or stalled; 5 a checkpoint, log or figure could not be written (no space, read-only,
permission); 130 interrupted (Ctrl-C, SIGTERM). After 3, 4 and 5 the line names the last good checkpoint, which
``pg-torchrl resume`` continues once the cause is fixed.
"""
# The help, the usage errors and the config's schema errors (unknown key, wrong type, bad YAML, missing file)
# answer before torch is imported: this module and the schema import none of the library at the top.
from __future__ import annotations

import argparse
import json
import sys

from pg_torchrl.app.config import ConfigError, load_config, parse_config

CHECKPOINT_HELP = "a run's checkpoint.pt, e.g. runs/<run>/checkpoint.pt, or its run directory"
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


def _export(args: argparse.Namespace) -> int:
    from pg_torchrl.app.export import export_policy

    path, _ = export_policy(args.checkpoint, args.format, args.out)
    print(path)
    return 0


def _record(args: argparse.Namespace) -> int:
    from pg_torchrl.app.record import RecordError, headless_gl, record

    headless_gl()  # before mujoco is imported
    try:
        _, returns = record(args.checkpoint, episodes=args.episodes, out=args.out, fps=args.fps,
                            every=args.every, max_frames=args.max_frames, width=args.width, camera=args.camera)
    except RecordError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"mean return {sum(returns) / len(returns):.1f} over {len(returns)} episode(s)")
    return 0


def _tune(args: argparse.Namespace) -> int:
    parse_config(args.config, args.overrides)  # the schema errors, before torch is imported
    from pg_torchrl.app.tune import tune

    tune(args.config, args.overrides, trials=args.trials, jobs=args.jobs, storage=args.storage, space=args.space)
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
    p = commands["record"] = sub.add_parser("record", help="render a checkpoint's deterministic policy to MP4 / GIF")
    p.add_argument("checkpoint", help=CHECKPOINT_HELP)
    p.add_argument("--episodes", type=_positive_int, default=1, help="episodes to record (default: 1)")
    p.add_argument("--out", default=None, help="agent.mp4 or agent.gif (default: agent.mp4 beside the checkpoint)")
    p.add_argument("--fps", type=_positive_int, default=None, help="frames per second (default: the env's)")
    p.add_argument("--every", type=_positive_int, default=1,
                   help="keep every k-th frame, played at fps / k (the same speed; a smaller file)")
    p.add_argument("--max-frames", type=_positive_int, default=None,
                   help="stop the video after this many frames (the episodes still run to their end)")
    p.add_argument("--width", type=_positive_int, default=None, help="scale the frames to this width in pixels")
    p.add_argument("--camera", default=None, help="the env's camera (MuJoCo: e.g. track, which follows the robot)")
    p.set_defaults(func=_record)
    p = commands["export"] = sub.add_parser("export", help="a standalone deterministic policy: raw observation in, "
                                                           "the env's action out")
    p.add_argument("checkpoint", help=CHECKPOINT_HELP)
    p.add_argument("--format", choices=("torchscript", "onnx", "exported"), default="torchscript",
                   help="torchscript (torch.jit.load), exported (torch.export.load), onnx (onnxruntime)")
    p.add_argument("--out", default=None, help="the file (default: policy.pt / .pt2 / .onnx beside the checkpoint)")
    p.set_defaults(func=_export)
    p = commands["tune"] = sub.add_parser("tune", help="an Optuna study over a config (TPE, median pruning)")
    p.add_argument("config", help="a YAML file, e.g. configs/ppo_cartpole.yaml")
    p.add_argument("overrides", nargs="*", help="key=value, applied to every trial as train applies them")
    p.add_argument("--trials", type=_positive_int, required=True, help="the study's total number of trials")
    p.add_argument("--jobs", type=_positive_int, default=1, help="processes running trials (default: 1)")
    p.add_argument("--storage", default=None, help="an Optuna storage URL (sqlite:///study.db) or a journal file "
                                                   "path (default: study.log in the study's directory)")
    p.add_argument("--space", default=None, help="a search space YAML (default: configs/search/<algorithm>.yaml)")
    p.set_defaults(func=_tune)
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
