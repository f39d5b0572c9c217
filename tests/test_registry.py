"""The registry is the one place that names algorithms and estimators; defaults have one source."""
import inspect
from types import SimpleNamespace

import pytest

import pg_torchrl.app.config as config_module
from conftest import CONFIGS, run_config
from pg_torchrl.app.algorithms import ALGORITHMS, ESTIMATORS, TRPOConfig, make_estimator
from pg_torchrl.app.config import ConfigError, load_config
from pg_torchrl.objectives import A2CLoss, TRPOLoss
from pg_torchrl.optim import trust_region_step
from pg_torchrl.app.trainer import Trainer

def test_config_module_names_no_algorithm_or_estimator():
    source = inspect.getsource(config_module)
    named = [n for n in (*ALGORITHMS, *ESTIMATORS) if f'"{n}"' in source or f"'{n}'" in source]
    assert not named, f"config.py names {named}: that knowledge belongs to the registry"


def test_unknown_estimator_fails_instead_of_falling_through():
    with pytest.raises(ValueError, match=r"unknown estimator 'gea'; expected one of \('reward_to_go'"):
        make_estimator(SimpleNamespace(name="gea", gamma=0.99), None)
    with pytest.raises(ConfigError, match="estimator.name='gea'"):
        load_config(CONFIGS / "ppo_cartpole.yaml", ["estimator.name=gea"])


def test_every_algorithm_has_a_config_section_where_it_has_one_and_a_config_file():
    cfg = load_config(None)
    for name, entry in ALGORITHMS.items():
        if entry.section is not None:
            assert isinstance(getattr(cfg, name), entry.section)
        # sorted: the classic-control configs come first (the MuJoCo ones need the mujoco extra)
        assert any(load_config(p).algorithm == name for p in sorted(CONFIGS.glob(f"{name}_*.yaml"))), name


def test_defaults_come_from_the_signatures(tmp_path):
    sig = inspect.signature(trust_region_step).parameters
    trpo_section = load_config(None).trpo  # the schema leaves them missing; loading resolves them
    assert isinstance(trpo_section, TRPOConfig)
    for key, value in vars(trpo_section).items():
        if key in sig:
            assert value == sig[key].default, key
    # loss.* left null: the loss class's own defaults (A2C: entropy 0.01, critic 0.5; TRPO: critic 1.0)
    a2c = Trainer(run_config(None, tmp_path / "a2c", "algorithm=a2c", "model.critic=true", "estimator.name=n_step",
                             "logger.backend=none")).loss
    assert isinstance(a2c, A2CLoss) and (a2c.entropy_coeff, a2c.critic_coeff) == (0.01, 0.5)
    trpo = Trainer(run_config(None, tmp_path / "trpo", "algorithm=trpo", "model.critic=true", "estimator.name=gae",
                              "logger.backend=none"))
    assert isinstance(trpo.loss, TRPOLoss) and trpo.loss.critic_coeff == 1.0
    assert trpo.update.step_kwargs["max_kl"] == sig["max_kl"].default


def test_algorithm_checks_run_from_the_registry():
    with pytest.raises(ConfigError, match="model.shared=True: expected false for trpo"):
        load_config(CONFIGS / "trpo_cartpole.yaml", ["model.shared=true"])
    with pytest.raises(ConfigError, match="ppo_kl.target_kl=-1.0"):
        load_config(CONFIGS / "ppo_kl_cartpole.yaml", ["ppo_kl.target_kl=-1.0"])
    with pytest.raises(ConfigError, match="model.critic=False: expected true: ppo_kl needs a critic"):
        load_config(CONFIGS / "ppo_kl_cartpole.yaml", ["model.critic=false"])


def test_cli_help_lists_the_registry(capsys):
    from pg_torchrl.app import cli

    with pytest.raises(SystemExit):
        cli.main(["--help"])
    out = capsys.readouterr().out
    assert "train | resume | evaluate | plot" in out and "``" not in out
    for name, entry in ALGORITHMS.items():
        assert f"{name}" in out and entry.summary in out


def test_the_benchmarks_take_the_peers_from_the_declarations():
    from benchmarks.run import CELLS, SPEED_TARGETS, implementation, settings_mismatch

    declared = {f"{n}/CartPole-v1": a.peer.speed_target for n, a in ALGORITHMS.items() if a.peer and a.peer.speed_target}
    cartpole = {c: t for c, t in SPEED_TARGETS.items() if c.endswith("/CartPole-v1")}
    assert cartpole == declared and declared
    assert all(t == 1.2 for c, t in SPEED_TARGETS.items() if c not in cartpole)  # issue 19's MuJoCo target
    for cell in CELLS:
        if cell.sb3:
            assert implementation(cell, "sb3") == ALGORITHMS[cell.algorithm].peer.label
        if cell.same_settings:  # our config does the peer's computation: Peer.kwargs must say the same
            assert settings_mismatch(cell) == {}, cell.name


def test_settings_mismatch_reads_the_peers_policy_against_our_model_section():
    import dataclasses

    from benchmarks.run import CELLS_BY_NAME, settings_mismatch

    cell = CELLS_BY_NAME["ppo/Hopper-v5"]  # RL Zoo's [256, 256] ReLU, log-std −2, no orthogonal init
    assert settings_mismatch(cell) == {}
    policy = dict(cell.sb3["policy_kwargs"], net_arch={"pi": [64, 64], "vf": [64, 64]}, ortho_init=True)
    changed = dataclasses.replace(cell, sb3=dict(cell.sb3, policy_kwargs=policy))
    assert settings_mismatch(changed) == {"policy_kwargs.net_arch": ({"pi": [256, 256], "vf": [256, 256]},
                                                                     {"pi": [64, 64], "vf": [64, 64]}),
                                          "policy_kwargs.ortho_init": (False, True)}
    no_kwargs = dataclasses.replace(cell, sb3={k: v for k, v in cell.sb3.items() if k != "policy_kwargs"})
    assert set(settings_mismatch(no_kwargs)) == {f"policy_kwargs.{k}" for k in ("net_arch", "activation_fn",
                                                                                 "log_std_init", "ortho_init")}
