"""One source per setting: the config takes its defaults from the constructors that own them, names the key when
a constructor refuses a value, reads 1e5 as an integer, suggests the key a typo meant, and prints itself."""
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from pg_torchrl._defaults import default_of
from pg_torchrl.app.algorithms import ALGORITHMS
from pg_torchrl.app.config import ConfigError, load_config

CONFIGS = Path(__file__).parent.parent / "configs"
CRITIC = ["model.critic=true", "estimator.name=gae"]


@pytest.mark.parametrize("algorithm", list(ALGORITHMS))
def test_optim_defaults_are_the_update_rules(algorithm):
    """optim.epochs / num_minibatches / max_grad_norm left unset: the algorithm's update rule's defaults."""
    from pg_torchrl.app.algorithms import load

    cfg = load_config(None, [f"algorithm={algorithm}", *CRITIC])
    update = load(ALGORITHMS[algorithm].update_class)
    for key in ("epochs", "num_minibatches", "max_grad_norm"):
        assert getattr(cfg.optim, key) == default_of(update, key), key


def test_ppo_and_reinforce_defaults_differ_as_their_update_rules_do():
    ppo = load_config(None, ["algorithm=ppo", *CRITIC]).optim
    reinforce = load_config(None).optim
    assert (ppo.epochs, ppo.num_minibatches, ppo.max_grad_norm) == (10, 32, 0.5)  # PPOUpdate's signature
    assert (reinforce.epochs, reinforce.num_minibatches, reinforce.max_grad_norm) == (1, 1, None)


def test_model_and_loss_defaults_are_the_constructors():
    from pg_torchrl.models import make_actor, make_actor_critic
    from pg_torchrl.objectives import A2CLoss

    cfg = load_config(None, ["algorithm=a2c", *CRITIC])
    for key in ("activation", "continuous_distribution", "init_log_std", "exploration", "sde_sample_freq"):
        assert getattr(cfg.model, key) == default_of(make_actor, key), key
    assert cfg.model.hidden_sizes == list(default_of(make_actor, "hidden_sizes"))
    assert cfg.model.shared == default_of(make_actor_critic, "shared")
    assert (cfg.loss.entropy_coeff, cfg.loss.critic_coeff) == (default_of(A2CLoss, "entropy_coeff"),
                                                               default_of(A2CLoss, "critic_coeff"))


def test_an_explicit_null_is_kept_and_a_set_value_wins():
    """null for max_grad_norm means no clipping, not the update rule's 0.5; a value set in YAML is kept."""
    cfg = load_config(None, ["algorithm=ppo", *CRITIC, "optim.max_grad_norm=null", "optim.epochs=3"])
    assert cfg.optim.max_grad_norm is None and cfg.optim.epochs == 3
    assert cfg.optim.num_minibatches == 32


def test_every_section_defaults_from_its_own_algorithm():
    """cfg.trpo of a PPO config still takes TRPOUpdate's fisher_subsample (not PPOUpdate's, which has none)."""
    from pg_torchrl.updates import TRPOUpdate

    cfg = load_config(CONFIGS / "ppo_cartpole.yaml")
    assert cfg.trpo.fisher_subsample == default_of(TRPOUpdate, "fisher_subsample")


def test_a_constructors_value_error_names_the_key():
    """A value only the library checks (KLPenaltyUpdate's target_kl): raised as a ConfigError naming the key."""
    from pg_torchrl.app.algorithms import make_estimator
    from pg_torchrl.app.build import build_parts

    cfg = load_config(CONFIGS / "ppo_kl_cartpole.yaml", ["logger.backend=none"])
    parts = build_parts(cfg)
    entry = ALGORITHMS["ppo_kl"]
    loss = entry.loss(parts.actor, parts.critic, cfg).make_value_estimator(make_estimator(cfg.estimator, parts.critic))
    cfg.ppo_kl.target_kl = -1.0  # past validate: what a TrainConfig changed in code can hold
    with pytest.raises(ConfigError, match=r"^ppo_kl\.target_kl=-1\.0: .*target_kl"):
        entry.update(loss, cfg, lambda i: 1.0)


@pytest.mark.parametrize("written", ["1e5", "1.0e5", "100000"])
def test_an_integer_in_e_notation_is_the_integer(tmp_path, written):
    base = ["collector.frames_per_batch=1000"]
    cfg = load_config(CONFIGS / "reinforce_cartpole.yaml", [*base, f"collector.total_frames={written}"])
    assert cfg.collector.total_frames == 100_000 and type(cfg.collector.total_frames) is int
    path = tmp_path / "c.yaml"
    path.write_text(f"collector:\n  frames_per_batch: 1000\n  total_frames: {written}\n")
    assert load_config(path).collector.total_frames == 100_000


@pytest.mark.parametrize("override,key", [("collector.total_frames=1.5e-3", "collector.total_frames"),
                                          ("env.num_envs=2.5", "env.num_envs"), ("estimator.n=4.5e0", "estimator.n")])
def test_a_fractional_value_for_an_int_key_is_refused_naming_it(override, key):
    with pytest.raises(ConfigError, match=rf"{key}=.*expected an integer"):
        load_config(CONFIGS / "reinforce_cartpole.yaml", [override])


@pytest.mark.parametrize("typo,meant", [("ppo.clip_epsilom=0.1", "ppo.clip_epsilon"),
                                        ("optim.epoch=3", "optim.epochs"), ("collector.total_frame=10", "collector.total_frames")])
def test_an_unknown_key_gets_a_did_you_mean(typo, meant):
    with pytest.raises(ConfigError, match=rf"did you mean '{meant}'\?"):
        load_config(CONFIGS / "ppo_cartpole.yaml", [typo])


def test_every_key_has_a_meaning():
    from pg_torchrl.app.schema import describe

    for algorithm in ALGORITHMS:
        cfg = load_config(None, [f"algorithm={algorithm}", *CRITIC])
        blank = [key for key, _, _, _, meaning in describe(cfg) if not meaning]
        assert not blank, f"keys without a comment saying what they mean: {blank}"


def test_show_config_loads_back_and_explains_each_key(tmp_path):
    from pg_torchrl.app.cli import show_config
    from pg_torchrl.app.schema import keys

    cfg = load_config(CONFIGS / "ppo_cartpole.yaml", ["ppo.clip_epsilon=0.1"])
    text = show_config(cfg)
    assert "epochs: 20  # int; default PPOUpdate.epochs: passes over each batch" in text
    assert "clip_epsilon: 0.1  # float; default PPOClipLoss.clip_epsilon: ε of the clipped surrogate" in text
    assert "trpo:" not in text  # another algorithm's section is not this config's
    path = tmp_path / "shown.yaml"
    path.write_text(text)
    assert load_config(path) == cfg
    shown = {k for k in OmegaConf.to_container(OmegaConf.load(path), resolve=True)}
    assert shown == {k.split(".")[0] for k in keys() if k.split(".")[0] not in set(ALGORITHMS) - {"ppo"}}


def test_the_schema_module_leaves_constructor_defaults_missing():
    """The schema holds no copy of a constructor's default: TrainConfig() has them missing until loaded."""
    from pg_torchrl.app.config import TrainConfig

    raw = OmegaConf.structured(TrainConfig)
    assert OmegaConf.is_missing(raw.optim, "epochs") and OmegaConf.is_missing(raw.model, "activation")
    assert OmegaConf.is_missing(raw.ppo, "clip_epsilon")
