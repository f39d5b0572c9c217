"""Issue 11, files and the CLI: bad checkpoint files get one line and exit code 2 (and never run code), budgets
round up to whole batches, non-finite or impossible settings are refused, a resume cannot change what its
checkpoint fixes, the CLI's help, usage errors, interrupt messages and exit codes, and a quiet stdout."""
from __future__ import annotations

import json
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import CONFIGS
from pg_torchrl.app import cli
from pg_torchrl.app.checkpoint import CHECKPOINT_FORMAT, CheckpointError, load_checkpoint, save_checkpoint
from pg_torchrl.app.config import ConfigError, apply_overrides, check_resume, load_config

PPO = CONFIGS / "ppo_cartpole.yaml"  # batches of 256 frames
TINY = ["eval.episodes=2", "logger.progress=false", "logger.name=run"]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A real checkpoint: PPO on CartPole, one batch of 256 frames."""
    runs = tmp_path_factory.mktemp("runs")
    assert cli.main(["train", str(PPO), "collector.total_frames=256", f"logger.run_dir={runs}", *TINY]) == 0
    return runs / "run" / "checkpoint.pt"


class _Payload:
    """A pickle that runs code when loaded without ``weights_only``: it creates the file ``marker``."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').close()",))


def _bad_file(kind: str, tmp_path: Path, checkpoint: Path) -> Path:
    path = tmp_path / f"{kind}.pt"
    if kind == "missing":
        return path
    if kind == "empty":
        path.write_bytes(b"")
    elif kind == "truncated":  # a write or copy cut off half-way
        data = checkpoint.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif kind == "text":
        path.write_text("algorithm: ppo\nthis is not a checkpoint\n")
    elif kind == "module":  # a plain torch.save of a model
        torch.save(torch.nn.Linear(2, 2), path)
    elif kind == "code_torch":  # torch.save of an object whose unpickling runs code
        torch.save(_Payload(tmp_path / "ran"), path)
    elif kind == "code_pickle":  # the same, as a plain pickle
        path.write_bytes(pickle.dumps(_Payload(tmp_path / "ran")))
    elif kind == "foreign_dict":  # tensors only, but not ours
        torch.save({"weights": torch.zeros(2)}, path)
    elif kind == "older_format":  # what pg_torchrl wrote before format_version
        state = torch.load(checkpoint, weights_only=True)
        del state["format_version"]
        torch.save(state, path)
    elif kind == "directory":
        path.mkdir()
    return path


BAD_FILES = ["missing", "empty", "truncated", "text", "module", "code_torch", "code_pickle", "foreign_dict",
             "older_format", "directory"]
WHAT = {"missing": "no such file", "empty": "empty file", "truncated": "truncated", "text": "not a checkpoint",
        "module": "not a pg_torchrl checkpoint", "code_torch": "could run code", "code_pickle": "not a checkpoint",
        "foreign_dict": "not a pg_torchrl checkpoint", "older_format": "older format", "directory": "not a file"}


@pytest.mark.parametrize("command", ["evaluate", "resume", "plot"])
@pytest.mark.parametrize("kind", BAD_FILES)
def test_a_bad_file_is_one_line_and_exit_code_2(command, kind, tmp_path, checkpoint, capsys):
    path = _bad_file(kind, tmp_path, checkpoint)
    assert cli.main([command, str(path)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in captured.err, captured.err
    assert str(path) in lines[0] and WHAT[kind] in lines[0], lines[0]
    assert not (tmp_path / "ran").exists()  # nothing in the file was executed


def test_the_code_payload_is_live_and_is_not_run(tmp_path, checkpoint):
    """The payload does run code under weights_only=False (what load_checkpoint used): the refusal is real."""
    path = _bad_file("code_torch", tmp_path, checkpoint)
    torch.load(path, weights_only=False)
    assert (tmp_path / "ran").exists()
    (tmp_path / "ran").unlink()
    with pytest.raises(CheckpointError, match="could run code"):
        load_checkpoint(path)
    assert not (tmp_path / "ran").exists()


def test_a_bad_file_from_the_console_has_no_traceback(tmp_path, checkpoint):
    path = _bad_file("code_torch", tmp_path, checkpoint)
    proc = subprocess.run([sys.executable, "-m", "pg_torchrl.app.cli", "evaluate", str(path)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "Traceback" not in proc.stderr and str(path) in proc.stderr
    assert not (tmp_path / "ran").exists()


def test_checkpoints_are_stamped_and_load_weights_only(tmp_path, checkpoint):
    state = load_checkpoint(checkpoint)
    assert state["format_version"] == CHECKPOINT_FORMAT and state["frames"] == 256
    path = tmp_path / "blob.pt"
    save_checkpoint(path, {"actor": {}, "config": {}, "frames": 0, "env": b"\x00pickled env", "rng": (1, 2.0)})
    loaded = load_checkpoint(path)
    assert loaded["env"] == b"\x00pickled env" and loaded["rng"] == (1, 2.0)
    torch.save({**loaded, "format_version": CHECKPOINT_FORMAT + 1}, path)
    with pytest.raises(CheckpointError, match="newer pg_torchrl"):
        load_checkpoint(path)


def test_a_budget_is_rounded_up_to_whole_batches(capsys):
    cfg = load_config(PPO, ["collector.total_frames=400000"])
    assert cfg.collector.total_frames == 400128
    assert capsys.readouterr().err == (
        "notice: collector.total_frames=400000 rounded up to 400128 (whole batches of 256)\n")
    assert load_config(PPO, ["collector.total_frames=512"]).collector.total_frames == 512
    assert capsys.readouterr().err == ""  # whole batches: no notice
    with pytest.raises(ConfigError, match="multiple of env.num_envs"):  # the rollout length: still refused
        load_config(PPO, ["collector.frames_per_batch=260"])


def test_readme_resume_extends_a_run_to_whole_batches(tmp_path, checkpoint, capsys):
    """README: `pg-torchrl resume <checkpoint> collector.total_frames=...` rounds up and trains on."""
    run = tmp_path / "run"
    shutil.copytree(checkpoint.parent, run)
    assert cli.main(["resume", str(run / "checkpoint.pt"), "collector.total_frames=300", "logger.progress=false"]) == 0
    assert "rounded up to 512 (whole batches of 256)" in capsys.readouterr().err
    assert load_checkpoint(run / "checkpoint.pt")["frames"] == 512


@pytest.mark.parametrize("config,override", [
    (PPO, "optim.lr=inf"), (PPO, "optim.critic_lr=nan"), (PPO, "optim.max_grad_norm=inf"),
    (PPO, "loss.entropy_coeff=inf"), (PPO, "loss.critic_coeff=nan"), (PPO, "estimator.gamma=nan"),
    (PPO, "estimator.lmbda=nan"), (PPO, "ppo.target_kl=inf"), (PPO, "ppo.clip_value=inf"),
    (PPO, "ppo_kl.beta=inf"), (CONFIGS / "trpo_cartpole.yaml", "trpo.max_kl=inf"),
    (CONFIGS / "trpo_cartpole.yaml", "trpo.damping=nan"),
])
def test_non_finite_floats_are_refused(config, override):
    key = override.split("=")[0]
    with pytest.raises(ConfigError, match=rf"^{key}=(inf|nan): expected a finite number$"):
        load_config(config, [override])


def test_a_run_dir_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "runs").write_text("")
    with pytest.raises(ConfigError, match=r"logger.run_dir=.*runs' is a file"):
        load_config(PPO, [f"logger.run_dir={tmp_path / 'runs'}"])
    with pytest.raises(ConfigError, match="is under .*runs', which is a file"):
        load_config(PPO, [f"logger.run_dir={tmp_path / 'runs' / 'more'}"])
    assert load_config(PPO, [f"logger.run_dir={tmp_path / 'new' / 'runs'}"]).logger.overwrite is False


@pytest.mark.parametrize("overrides,match", [
    (["algorithm=a2c", "estimator.name=n_step"], r"algorithm \('ppo' in the checkpoint, 'a2c' asked\)"),
    (["env.id=Acrobot-v1"], r"env.id \('CartPole-v1' in the checkpoint, 'Acrobot-v1' asked\)"),
    (["model.hidden_sizes=[32]"], r"model.hidden_sizes \(\[64, 64\] in the checkpoint, \[32\] asked\)"),
    (["model.activation=relu"], r"model.activation"),
    (["model.shared=true"], r"model.shared"),
    (["env.num_envs=4"], r"env.num_envs \(8 in the checkpoint, 4 asked\)"),
    (["collector.frames_per_batch=512"], r"collector.frames_per_batch \(256 in the checkpoint, 512 asked\)"),
    (["env.normalize_obs=true"], r"env.normalize_obs"),
    (["collector.total_frames=768"], r"collector.total_frames=768 is smaller than the checkpoint's frames \(1024\)"),
])
def test_check_resume_refuses_what_the_checkpoint_fixes(overrides, match):
    saved = load_config(PPO)
    with pytest.raises(ConfigError, match=match):
        check_resume(saved, apply_overrides(saved, overrides), 1024)


def test_check_resume_allows_a_longer_or_equal_budget_and_new_hyperparameters():
    saved = load_config(PPO)
    check_resume(saved, apply_overrides(saved, ["collector.total_frames=1024"]), 1024)  # equal: the run ends
    check_resume(saved, apply_overrides(saved, ["collector.total_frames=400000", "optim.lr=3.0e-4", "seed=1",
                                                "eval.episodes=20", "ppo.target_kl=0.02"]), 1024)


@pytest.mark.parametrize("command", ["resume", "evaluate", "plot"])
def test_positionals_have_help_text(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main([command, "--help"])
    out = capsys.readouterr().out
    assert exit_.value.code == 0 and "a run's checkpoint.pt" in out and f"usage: pg-torchrl {command}" in out


@pytest.mark.parametrize("argv,message", [
    (["evaluate", "x.pt", "--bogus"], "unrecognized arguments: --bogus"),
    (["evaluate", "x.pt", "--episodes", "0"], "argument --episodes: expected an integer >= 1, got 0"),
    (["plot"], "the following arguments are required: checkpoint"),
    (["resume", "x.pt", "--bogus"], "unrecognized arguments: --bogus"),
])
def test_usage_errors_print_the_subcommands_usage(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.startswith(f"usage: pg-torchrl {argv[0]} ") and message in err, err


@pytest.fixture(scope="module")
def train_stdout(tmp_path_factory) -> str:
    """The console's stdout of a tiny PPO run with 4 minibatches (through the ReplayBuffer), no logger."""
    runs = tmp_path_factory.mktemp("quiet")
    proc = subprocess.run(
        [sys.executable, "-m", "pg_torchrl.app.cli", "train", str(PPO), "collector.total_frames=512",
         "optim.num_minibatches=4", "logger.backend=none", f"logger.run_dir={runs}", *TINY],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_no_torchrl_storage_info_line_on_stdout(train_stdout):
    assert "LazyTensorStorage" not in train_stdout and "[torchrl][INFO]" not in train_stdout
    assert train_stdout.startswith("training ppo (gae) on CartPole-v1")


def test_logger_none_prints_no_logs_path(train_stdout):
    (logs,) = [line for line in train_stdout.splitlines() if line.startswith("logs:")]
    assert logs.split() == ["logs:", "none", "(logger.backend=none)"]


def test_evaluate_reproduces_the_runs_own_evaluation(checkpoint, capsys):
    """`pg-torchrl evaluate` runs the episodes training evaluated (same seeds): the same numbers."""
    history = load_checkpoint(checkpoint)["history"]
    for _ in range(2):
        assert cli.main(["evaluate", str(checkpoint), "--episodes", "2", "--json"]) == 0
        result = json.loads(capsys.readouterr().out)
        assert (result["return_mean"], result["return_std"]) == (history["eval_return"][-1], history["eval_std"][-1])


def test_non_finite_evaluation_returns_exit_1(checkpoint, monkeypatch, capsys):
    import pg_torchrl.app.trainer

    monkeypatch.setattr(pg_torchrl.app.trainer, "evaluate", lambda actor, env, **kw: np.array([float("nan"), 10.0]))
    assert cli.main(["evaluate", str(checkpoint), "--episodes", "2", "--json"]) == 1
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("error: CartPole-v1: non-finite evaluation returns [nan, 10.0]")
    monkeypatch.setattr(pg_torchrl.app.trainer, "evaluate", lambda actor, env, **kw: np.array([float("inf"), 10.0]))
    assert cli.main(["evaluate", str(checkpoint), "--episodes", "2"]) == 1
    assert "[inf, 10.0]" in capsys.readouterr().err
    monkeypatch.undo()
    assert cli.main(["evaluate", str(checkpoint), "--episodes", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 2


class _StubTrainer:
    """What the CLI reads of a trainer: its config, run directory, frames and last checkpoint; train() raises."""

    def __init__(self, raises: BaseException, last_checkpoint):
        self.cfg = load_config(PPO)
        self.run_dir, self.frames, self.last_checkpoint, self._raises = Path("runs/x"), 768, last_checkpoint, raises

    def train(self):
        raise self._raises


def test_a_first_interrupt_names_the_saved_checkpoint(capsys):
    from pg_torchrl.app.trainer import TrainingInterrupted

    ckpt = Path("runs/x/checkpoint.pt")
    assert cli._run(_StubTrainer(TrainingInterrupted("SIGTERM", 512, ckpt), (512, ckpt))) == 130
    err = capsys.readouterr().err
    assert "interrupted (SIGTERM); checkpoint saved at 512 frames: runs/x/checkpoint.pt" in err
    assert "pg-torchrl resume runs/x/checkpoint.pt" in err


def test_a_second_interrupt_names_the_last_checkpoint_that_exists(capsys):
    ckpt = Path("runs/x/checkpoint.pt")
    assert cli._run(_StubTrainer(KeyboardInterrupt(), (256, ckpt))) == 130
    err = capsys.readouterr().err
    assert "interrupted at 768 frames; nothing new was saved: the last checkpoint is runs/x/checkpoint.pt at " \
           "256 frames" in err
    assert cli._run(_StubTrainer(KeyboardInterrupt(), None)) == 130
    err = capsys.readouterr().err
    assert "no checkpoint was saved" in err and "resume" not in err and "saved:" not in err
