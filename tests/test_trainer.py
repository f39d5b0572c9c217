"""The trainer and the CLI end to end on tiny budgets; failure paths; a CartPole learning test."""
import json
import math
import subprocess
import sys

import pytest
import torch

from conftest import CONFIGS, run_config
from pg_torchrl.app import cli
from pg_torchrl.app.config import load_config
from pg_torchrl.app.checkpoint import load_checkpoint, save_checkpoint
from pg_torchrl.app.trainer import Trainer, trainer_from_checkpoint
from pg_torchrl.updates import NonFiniteLossError, gradient_step

CONFIG = CONFIGS / "reinforce_cartpole.yaml"


def tiny(tmp_path, *extra):
    return run_config(CONFIG, tmp_path, "collector.frames_per_batch=800", "collector.total_frames=2400",
                      "eval.episodes=3", "eval.interval=2", "logger.checkpoint_interval=1", *extra)


def test_cli_train_then_evaluate(tmp_path, capsys):
    rc = cli.main(["train", str(CONFIG), "collector.frames_per_batch=800", "collector.total_frames=1600",
                   "eval.episodes=2", f"logger.run_dir={tmp_path}", "logger.name=cli", "logger.progress=false",
                   "seed=3", "loss.entropy_coeff=0.01"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "final evaluation return" in out and "learning curve" in out
    run = tmp_path / "cli"
    assert (run / "learning_curve.png").stat().st_size > 1000
    assert (run / "checkpoint.pt").is_file() and (run / "config.yaml").is_file()
    assert any((run / "logs").rglob("*.csv"))
    assert sorted(p.name for p in (run / "logs").iterdir()) == ["scalars"]  # no empty texts/ and videos/
    state = load_checkpoint(run / "checkpoint.pt")
    assert state["config"]["seed"] == 3 and state["config"]["loss"]["entropy_coeff"] == 0.01
    assert state["frames"] == 1600
    rc = cli.main(["evaluate", str(run / "checkpoint.pt"), "--episodes", "3", "--json"])
    result = json.loads(capsys.readouterr().out)
    assert rc == 0 and result["episodes"] == 3 and len(result["returns"]) == 3
    assert cli.main(["plot", str(run / "checkpoint.pt"), "--out", str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").is_file()


def test_cli_errors_exit_2(tmp_path, capsys):
    assert cli.main(["train", str(CONFIG), "bogus.key=1"]) == 2
    assert "bogus" in capsys.readouterr().err
    assert cli.main(["evaluate", str(tmp_path / "none.pt")]) == 2


def test_console_script_is_installed():
    out = subprocess.run([sys.executable, "-m", "pg_torchrl.app.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "train" in out.stdout


def test_checkpoint_restores_the_policy(tmp_path):
    trainer = Trainer(tiny(tmp_path))
    trainer.train()
    restored, state = trainer_from_checkpoint(tmp_path / "run" / "checkpoint.pt")
    for p, q in zip(trainer.actor.parameters(), restored.actor.parameters()):
        assert torch.equal(p, q)
    assert state["iteration"] == 3
    assert "optimizer" in state["update"]
    # evaluated at iterations 2 and at the end (3), not twice at the end
    assert state["history"]["eval_frames"] == [1600, 2400]


def test_full_return_and_critic_variants_run(tmp_path):
    for extra in (["estimator.name=full_return"], ["model.critic=true", "optim.critic_lr=1e-3"],
                  ["model.critic=true", "estimator.name=gae"], ["model.critic=true", "estimator.name=n_step"],
                  ["optim.epochs=2", "optim.num_minibatches=2", "model.critic=true"]):
        summary = Trainer(tiny(tmp_path / "_".join(extra).replace("=", "-"), *extra)).train()
        assert torch.isfinite(torch.tensor(summary["eval_return"]))


def test_continuous_actions_run(tmp_path):
    cfg = load_config(CONFIG, [
        "env.id=Pendulum-v1", "env.num_envs=4", "collector.frames_per_batch=400", "collector.total_frames=800",
        "eval.episodes=2", "logger.progress=false", f"logger.run_dir={tmp_path}", "logger.name=pendulum",
        "env.normalize_obs=true",
    ])
    summary = Trainer(cfg).train()
    assert -2000 < summary["eval_return"] < 0  # Pendulum returns are negative, ≥ −16.3 per step


def test_non_finite_loss_stops_naming_term_and_iteration(tmp_path, monkeypatch):
    trainer = Trainer(tiny(tmp_path))
    loss = trainer.update.loss
    original = type(loss).terms  # what the update rules call
    calls = {"n": 0}

    def poisoned(self, td, **kwargs):
        out = original(self, td, **kwargs)
        calls["n"] += 1
        if calls["n"] >= 2:
            out.set("loss_objective", out["loss_objective"] * float("nan"))
        return out

    monkeypatch.setattr(type(loss), "terms", poisoned)
    ckpt = tmp_path / "run" / "checkpoint.pt"
    with pytest.raises(NonFiniteLossError, match=r"loss_objective is nan at iteration 2"):
        trainer.train()
    # the checkpoint of iteration 1 is intact and holds finite parameters
    state = load_checkpoint(ckpt)
    assert state["iteration"] == 1
    assert all(torch.isfinite(v).all() for v in state["actor"].values() if v.is_floating_point())
    assert all(torch.isfinite(p).all() for p in trainer.actor.parameters())


def test_gradient_step_refuses_non_finite_terms():
    p = torch.nn.Parameter(torch.ones(3))
    opt = torch.optim.Adam([p], lr=0.1)
    from tensordict import TensorDict

    losses = TensorDict({"loss_objective": p.sum(), "loss_critic": p.sum() * float("inf")}, [])
    with pytest.raises(NonFiniteLossError, match="loss_critic is inf at iteration 7"):
        gradient_step(losses, opt, [p], 1.0, 7)
    assert torch.equal(p.data, torch.ones(3))


def test_gradient_step_names_the_sum_when_finite_terms_overflow():
    from tensordict import TensorDict

    p = torch.nn.Parameter(torch.ones(1))
    losses = TensorDict({"loss_objective": p.sum() * 3e38, "loss_critic": p.sum() * 3e38}, [])
    with pytest.raises(NonFiniteLossError, match="the summed loss is inf"):
        gradient_step(losses, torch.optim.Adam([p]), [p], 1.0, 1)


def test_resume_of_a_checkpoint_without_training_time(tmp_path):
    trainer = Trainer(tiny(tmp_path))
    trainer.train()
    state = trainer.state_dict()
    del state["seconds"]
    state["history"]["eval_seconds"] = []  # as written before training time was kept
    resumed = Trainer(tiny(tmp_path, "logger.name=another"))
    resumed.load_state_dict(state)
    h = resumed.history
    assert len(h.eval_seconds) == len(h.eval_return) and all(math.isnan(t) for t in h.eval_seconds)
    assert h.seconds_to(-1e9) is None and h.first_reach(-1e9) is not None  # time unknown, steps known


def test_interrupted_save_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"x": torch.arange(3)})

    def broken_save(obj, f, *args, **kwargs):
        f.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(path, {"x": torch.arange(5)})
    monkeypatch.undo()
    assert torch.equal(load_checkpoint(path)["x"], torch.arange(3))
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]


@pytest.mark.learning  # minutes; the plumbing: the tiny runs above
def test_reinforce_learns_cartpole(tmp_path):
    """Critic-free REINFORCE with reward-to-go: ≥ 250 deterministic return within 48k env steps
    (measured: 325–500 over seeds 0–4)."""
    cfg = load_config(CONFIG, ["collector.total_frames=48000", "eval.interval=0", "logger.checkpoint_interval=0",
                               "logger.backend=none", "logger.progress=false", f"logger.run_dir={tmp_path}"])
    summary = Trainer(cfg).train()
    assert summary["eval_return"] >= 250


def test_interrupt_saves_a_resumable_checkpoint(tmp_path, monkeypatch, capsys):
    """Ctrl-C while collecting: the iteration is finished, its state saved, and the run resumes."""
    trainer = Trainer(tiny(tmp_path, "logger.checkpoint_interval=0", "eval.interval=0", "collector.total_frames=3200"))
    # Ctrl-C while the collector gathers the third batch (outside an update)
    import os
    import signal

    from pg_torchrl import envs
    from pg_torchrl.app.trainer import TrainingInterrupted

    steps = {"n": 0}
    original_step = envs.VectorGymEnv._step

    def step(self, td):
        steps["n"] += 1
        if steps["n"] == 2 * 100 + 50:  # 800 frames / 8 envs = 100 steps per batch
            os.kill(os.getpid(), signal.SIGINT)
        return original_step(self, td)

    monkeypatch.setattr(envs.VectorGymEnv, "_step", step)
    with pytest.raises(TrainingInterrupted, match="SIGINT at 2400 frames") as info:
        trainer.train()
    monkeypatch.undo()
    ckpt = tmp_path / "run" / "checkpoint.pt"
    assert info.value.checkpoint == ckpt and trainer.last_checkpoint == (2400, ckpt)
    state = load_checkpoint(ckpt)
    assert (state["iteration"], state["frames"]) == (3, 2400)
    for k, v in trainer.actor.state_dict().items():
        assert torch.equal(state["actor"][k], v)
    # resume to the original budget, then extend it
    assert cli.main(["resume", str(ckpt), "logger.progress=false"]) == 0
    assert "resuming from iteration 3" in capsys.readouterr().out
    state = load_checkpoint(ckpt)
    assert (state["iteration"], state["frames"]) == (4, 3200)
    assert state["history"]["frames"] == [800, 1600, 2400, 3200]
    assert cli.main(["resume", str(ckpt), "collector.total_frames=4000", "logger.progress=false"]) == 0
    assert load_checkpoint(ckpt)["frames"] == 4000


def test_resume_restores_optimizer_state(tmp_path):
    trainer = Trainer(tiny(tmp_path))
    trainer.train()
    resumed, _ = trainer_from_checkpoint(tmp_path / "run" / "checkpoint.pt", resume=True)
    a = trainer.update.optimizer.state_dict()["state"]
    b = resumed.update.optimizer.state_dict()["state"]
    assert a.keys() == b.keys() and all(torch.equal(a[k]["exp_avg"], b[k]["exp_avg"]) for k in a)
    assert resumed.frames == trainer.frames and resumed.iteration == trainer.iteration


def test_observation_statistics_travel_with_the_checkpoint(tmp_path):
    trainer = Trainer(tiny(tmp_path, "env.normalize_obs=true", "seed=5"))
    trainer.train()
    # statistics that a refit from the same seed would not reproduce
    trainer.parts.obs_norm.loc.add_(1.0)
    trainer.checkpoint()
    restored, _ = trainer_from_checkpoint(tmp_path / "run" / "checkpoint.pt")
    for norm in (restored.parts.obs_norm, restored.parts.eval_obs_norm):
        torch.testing.assert_close(norm.loc, trainer.parts.obs_norm.loc)
        torch.testing.assert_close(norm.scale, trainer.parts.obs_norm.scale)


def test_missing_tensorboard_is_a_clear_error(tmp_path, capsys):
    try:
        import torch.utils.tensorboard  # noqa: F401
        pytest.skip("tensorboard is installed: this checks the error without it (an env without the "
                    "tensorboard extra)")
    except ImportError:
        pass
    rc = cli.main(["train", str(CONFIG), "logger.backend=tensorboard", f"logger.run_dir={tmp_path}"])
    assert rc == 2 and "pip install" in capsys.readouterr().err


def test_gradient_step_refuses_a_non_finite_gradient():
    from tensordict import TensorDict

    p = torch.nn.Parameter(torch.tensor([0.0, 1.0]))
    opt = torch.optim.Adam([p], lr=0.1)
    finite_loss_inf_grad = (p.abs() ** 0.5).sum()  # d/dp √|p| is infinite at p = 0; the loss is finite
    with pytest.raises(NonFiniteLossError, match="gradient norm .* at iteration 3"):
        gradient_step(TensorDict({"loss_objective": finite_loss_inf_grad}, []), opt, [p], 1.0, 3)
    assert torch.equal(p.data, torch.tensor([0.0, 1.0]))


def test_resume_keeps_carried_pieces_with_the_envs_and_refuses_a_splice(tmp_path):
    """Critic-free REINFORCE: the checkpoint holds the carried steps and the envs they come from, so a
    resumed run continues the carried episodes (the continuity check passes); a backend whose envs restart
    drops them; and a batch that does not continue the carry is refused, naming the env."""
    from pg_torchrl.data import FinishedEpisodes

    trainer = Trainer(tiny(tmp_path, "collector.frames_per_batch=128", "collector.total_frames=256",
                           "env.num_envs=2"))
    trainer.train()
    assert trainer.update.episodes.carried_steps > 0  # 64-step rows cut CartPole episodes
    resumed, _ = trainer_from_checkpoint(tmp_path / "run" / "checkpoint.pt", ["collector.total_frames=384"],
                                         resume=True)
    assert resumed.update.episodes.carried_steps == trainer.update.episodes.carried_steps
    resumed.train()  # the restored envs continue the carried episodes: no splice error
    assert resumed.frames == 384
    serial = Trainer(tiny(tmp_path, "collector.frames_per_batch=128", "collector.total_frames=384", "env.num_envs=2",
                          "env.backend=serial", "logger.name=serial"))
    serial.load_state_dict(load_checkpoint(tmp_path / "run" / "checkpoint.pt"))
    assert serial.update.episodes.carried_steps > 0
    serial.train()  # start() drops the carry before the restarted envs' first batch
    assert serial.frames == 384 and serial.update.episodes.carried_steps < 64 * 2
    fe = FinishedEpisodes()
    from pg_torchrl.envs import make_env

    env = make_env("CartPole-v1", 2, seed=0)
    first = env.rollout(30, break_when_any_done=False)
    fe(first[:, :10].clone())
    with pytest.raises(ValueError, match="does not continue the carried episode"):
        fe(first[:, 20:].clone())


def test_history_first_reach_and_finite_curve():
    from pg_torchrl.app.trainer import History
    from pg_torchrl.app.plotting import finite_curve

    h = History(eval_frames=[10, 20, 30], eval_return=[100.0, 480.0, 500.0], eval_std=[0, 0, 0])
    assert h.first_reach(475) == 20 and h.first_reach(501) is None
    xs, ys = finite_curve([30, 10, 20, 20], [3.0, float("nan"), 1.0, 2.0])
    assert xs.tolist() == [20, 30] and ys.tolist() == [2.0, 3.0]


def test_optim_compile_compiles_the_update_and_prints_the_first_updates_time(tmp_path, monkeypatch, capsys):
    """``optim.compile: true`` hands the update to torch.compile (here a counting backend that runs the graphs
    eagerly: inductor's C++ build takes a minute) and prints the first update's time and the code cache."""
    import functools
    import os

    from torch._dynamo.testing import CompileCounter

    counter = CompileCounter()
    monkeypatch.setattr(torch, "compile", functools.partial(torch.compile, backend=counter))
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", "unset by the test")  # restored (to absent) afterwards
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    cfg = run_config("ppo_cartpole.yaml", tmp_path, "optim.compile=true", "collector.total_frames=768",
                     "eval.episodes=2")
    torch._dynamo.reset()
    try:
        summary = Trainer(cfg).train()
    finally:
        torch._dynamo.reset()
    cache = str(tmp_path / "cache" / "pg_torchrl" / "torchinductor")
    out = capsys.readouterr().out
    assert out.count("optim.compile: the first update took") == 1 and f"cached in {cache})" in out
    assert os.environ["TORCHINDUCTOR_CACHE_DIR"] == cache
    assert counter.frame_count == 2 and math.isfinite(summary["eval_return"])  # with / without diagnostics


@pytest.mark.parametrize("frozen_before", [False, True])
def test_the_loop_runs_with_the_heap_frozen_and_gives_it_back(tmp_path, frozen_before):
    """The objects alive when training starts are out of the garbage collector's full collections while the loop
    runs (gc.freeze), back in them afterwards, also after an error; a heap the program froze itself stays frozen."""
    import gc

    trainer = Trainer(tiny(tmp_path))
    seen = []
    original = trainer.update.step

    def step(batch, index):
        seen.append(gc.get_freeze_count())
        return original(batch, index)

    trainer.update.step = step  # what the update's __call__ runs on each batch
    if frozen_before:
        gc.freeze()
    try:
        before = gc.get_freeze_count()
        trainer.train()
        assert len(seen) == 3 and min(seen) > 0
        # (frozen objects freed by their reference counts leave the count: not equal, but not given back)
        assert gc.get_freeze_count() == 0 if not frozen_before else gc.get_freeze_count() > 0.9 * before
        if not frozen_before:  # the same after an error in the loop
            failing = Trainer(tiny(tmp_path / "again"))
            failing.update.step = lambda batch, index: (seen.append(gc.get_freeze_count()), 1 / 0)
            with pytest.raises(ZeroDivisionError):
                failing.train()
            assert seen[-1] > 0 and gc.get_freeze_count() == 0
    finally:
        gc.unfreeze()
