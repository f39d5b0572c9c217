"""Your own env and networks: gymnasium's ``module:EnvId`` with ``env.kwargs`` through the config and the
CLI (resumed exactly, in another process), and ``Trainer(cfg, env=..., actor=..., critic=...)``."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.modules import MLP, ProbabilisticActor, ValueOperator

import own_envs
from conftest import CONFIGS
from pg_torchrl import Trainer, load_config, trainer_from_checkpoint
from pg_torchrl.app.config import ConfigError

HERE = Path(__file__).parent
OWN = "own_envs:Corridor-v0"
TINY = ["collector.frames_per_batch=256", "collector.total_frames=1024", "env.num_envs=4", "eval.episodes=2",
        "eval.interval=2", "logger.checkpoint_interval=1", "logger.progress=false"]


def test_module_form_and_kwargs_reach_gymnasium(tmp_path):
    cfg = load_config(CONFIGS / "ppo_cartpole.yaml", [f"env.id={OWN}", "env.kwargs.length=3", *TINY,
                                                       f"logger.run_dir={tmp_path}"])
    assert cfg.env.kwargs == {"length": 3}
    trainer = Trainer(cfg)
    assert {e.unwrapped.length for e in trainer.vector_env.vec_env.envs} == {3}
    rollout = trainer.env.rollout(60, break_when_any_done=False)
    assert int(rollout.get(("next", "step_count")).max()) < 50  # a corridor of 3 cells ends early under any policy


@pytest.mark.parametrize("override, message", [
    ("env.id=no_such_module_here:Corridor-v0", r"env.id: env id 'no_such_module_here:Corridor-v0': its module "
                                               r"'no_such_module_here' does not import \(ModuleNotFoundError"),
    ("env.id=own_envs:Hallway-v0", r"module 'own_envs' imported, but it registers no such id"),
    ("env.kwargs.width=3", r"env.id='CartPole-v1': gymnasium cannot build it with env.kwargs=\{'width': 3\}"),
])
def test_bad_own_env_is_one_line_naming_the_key(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config(CONFIGS / "ppo_cartpole.yaml", [override])


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-m", "pg_torchrl.app.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def test_cli_run_of_an_own_env_resumes_exactly_in_another_process(tmp_path):
    """Stopped by a SIGTERM in this process, resumed by the CLI in a fresh one: the env state (the user's
    classes) unpickles, and the result equals the same run trained to the end at once."""
    from pg_torchrl.app import cli
    from pg_torchrl.app.trainer import TrainingInterrupted

    common = [f"env.id={OWN}", "env.kwargs.length=4", *TINY, f"logger.run_dir={tmp_path}"]
    cut = Trainer(load_config(CONFIGS / "ppo_cartpole.yaml", [*common, "logger.name=cut"]))
    step = cut.update.step

    def stop(batch, index):
        if index == 1:  # in the update of the second batch
            os.kill(os.getpid(), signal.SIGTERM)
        return step(batch, index)

    cut.update.step = stop
    with pytest.raises(TrainingInterrupted):
        cut.train()
    done = _cli("resume", str(tmp_path / "cut" / "checkpoint.pt"), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert cli.main(["train", str(CONFIGS / "ppo_cartpole.yaml"), *common, "logger.name=whole"]) == 0
    whole = torch.load(tmp_path / "whole" / "checkpoint.pt", weights_only=True)
    resumed = torch.load(tmp_path / "cut" / "checkpoint.pt", weights_only=True)
    assert resumed["frames"] == whole["frames"] == 1024
    for name, value in whole["actor"].items():
        assert torch.equal(value, resumed["actor"][name]), name
    assert resumed["history"]["eval_return"] == whole["history"]["eval_return"]


def _own_networks(seed: int = 0):
    torch.manual_seed(seed)
    actor = ProbabilisticActor(TensorDictModule(MLP(in_features=2, out_features=2, num_cells=[16]),
                                                ["observation"], ["logits"]),
                               in_keys=["logits"], distribution_class=torch.distributions.Categorical,
                               return_log_prob=True)
    critic = ValueOperator(MLP(in_features=2, out_features=1, num_cells=[16]), in_keys=["observation"])
    return actor, critic


def test_trainer_takes_an_own_torchrl_env_actor_and_critic(tmp_path, capfd):
    cfg = load_config(CONFIGS / "a2c_cartpole.yaml", ["env.id=null", *TINY, f"logger.run_dir={tmp_path}",
                                                       "logger.name=own"])
    actor, critic = _own_networks()
    trainer = Trainer(cfg, env=own_envs.torch_corridor, actor=actor, critic=critic)
    assert trainer.actor is actor and trainer.critic is critic
    before = [p.detach().clone() for p in actor.parameters()]
    summary = trainer.train()
    assert summary["frames"] == 1024
    assert any(not torch.equal(a, b) for a, b in zip(before, actor.parameters()))  # the given actor trained
    state = torch.load(summary["checkpoint"], weights_only=True)
    assert state["config"]["env"]["id"] is None
    # resumed with fresh modules of the same shape: the weights come from the checkpoint, exactly
    actor2, critic2 = _own_networks(seed=1)
    again, _ = trainer_from_checkpoint(summary["checkpoint"], ["collector.total_frames=1280"], resume=True,
                                       env=own_envs.torch_corridor, actor=actor2, critic=critic2)
    for a, b in zip(actor.parameters(), actor2.parameters()):
        assert torch.equal(a, b)
    assert "its envs restart from the config's seed" in capfd.readouterr().err
    assert again.train()["frames"] == 1280


def test_own_env_gets_episode_return_and_length_from_the_trainer(tmp_path):
    cfg = load_config(CONFIGS / "reinforce_cartpole.yaml", ["env.id=null", *TINY, f"logger.run_dir={tmp_path}"])
    trainer = Trainer(cfg, env=own_envs.torch_corridor)  # the config's actor, built from the env's specs
    td = trainer.env.rollout(60, break_when_any_done=False)
    reward, done = td.get(("next", "reward")), td.get(("next", "done"))
    # episode_reward is the running true return, step_count the length, both restarting after a done
    assert torch.allclose(td.get(("next", "episode_reward"))[:, 0], reward[:, 0])
    assert int(td.get(("next", "step_count")).max()) <= 50 and done.any()


@pytest.mark.parametrize("factory, message", [
    (lambda n, seed: own_envs.TorchCorridor(n + 1), r"returned an env of batch size \[5\]; the run needs \[4\]"),
    (lambda n, seed: "not an env", r"returned a str, not a torchrl.envs.EnvBase"),
])
def test_a_bad_env_factory_is_named(tmp_path, factory, message):
    cfg = load_config(CONFIGS / "ppo_cartpole.yaml", ["env.id=null", *TINY, f"logger.run_dir={tmp_path}"])
    with pytest.raises(ConfigError, match=message):
        Trainer(cfg, env=factory)


def test_null_env_id_needs_an_env(tmp_path):
    cfg = load_config(CONFIGS / "ppo_cartpole.yaml", ["env.id=null", *TINY, f"logger.run_dir={tmp_path}"])
    with pytest.raises(ConfigError, match=r"env.id is null"):
        Trainer(cfg)


def test_the_library_imports_no_application():
    code = ("import sys, pg_torchrl.objectives, pg_torchrl.updates, pg_torchrl.value, pg_torchrl.envs, "
            "pg_torchrl.models, pg_torchrl.testing; "
            "bad = sorted(m for m in sys.modules if m.startswith('pg_torchrl.app') or m == 'omegaconf'); "
            "assert not bad, bad; import pg_torchrl; assert pg_torchrl.Trainer.__module__ == 'pg_torchrl.app.trainer'")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_readme_own_env_example_runs(tmp_path, monkeypatch, capsys):
    import re

    readme = (HERE.parent / "README.md").read_text()
    (code,) = [b for b in re.findall(r"```python\n(.*?)```", readme, flags=re.S) if "Trainer(cfg, env=" in b]
    small = code.replace('"collector.total_frames=20480"', ", ".join(f'"{o}"' for o in [
        *TINY, "collector.total_frames=512", f"logger.run_dir={tmp_path}"])).replace("total_frames=40960",
                                                                                    "total_frames=768")
    assert small.count("512") == 1 and "768" in small
    monkeypatch.chdir(HERE.parent)
    exec(compile(small, "README.md", "exec"), {})
    assert "own env:" in capsys.readouterr().out
