"""Every config in configs/ loads; bad keys, types and values fail naming them."""
import gymnasium as gym
import pytest
from omegaconf import OmegaConf

from conftest import CONFIGS as CONFIG_DIR, install_hint
from pg_torchrl.app.config import ConfigError, TrainConfig, from_dict, load_config, to_dict

CONFIGS = sorted(CONFIG_DIR.glob("*.yaml"))
BASE = CONFIG_DIR / "reinforce_cartpole.yaml"


def test_there_are_configs():
    assert len(CONFIGS) >= 2


@pytest.mark.parametrize("path", CONFIGS, ids=[p.name for p in CONFIGS])
def test_every_config_loads(path):
    if "mujoco" in gym.spec(OmegaConf.load(path).env.id).entry_point:  # Hopper-v5, ...: the mujoco extra
        pytest.importorskip("mujoco", reason=install_hint("mujoco", "mujoco"))
    cfg = load_config(path)
    assert isinstance(cfg, TrainConfig)
    assert from_dict(to_dict(cfg)) == cfg


def test_overrides_apply():
    cfg = load_config(BASE, ["seed=3", "loss.entropy_coeff=0.01", "optim.lr=3e-4"])
    assert (cfg.seed, cfg.loss.entropy_coeff, cfg.optim.lr) == (3, 0.01, 3e-4)


@pytest.mark.parametrize(
    "override,match",
    [
        ("bogus=1", "bogus"),
        ("loss.entropy=0.1", "loss.entropy"),
        ("seed=abc", "seed"),
        ("env.num_envs=2.5", "env.num_envs"),
        ("env.id=CartPole-v9", "CartPole-v9"),
        ("env.id=Taxi-v3", "Taxi-v3"),
        ("env.id=FrozenLake-v1", "observation space"),
        ("estimator.name=td7", "estimator.name"),
        ("estimator.gamma=1.5", "estimator.gamma"),
        ("algorithm=dqn", "algorithm"),
        ("collector.frames_per_batch=4001", "multiple of env.num_envs"),
        ("estimator.name=n_step", "model.critic"),
        ("optim.lr=-1.0", "optim.lr"),
        ("logger.backend=wandb2", "logger.backend"),
        ("noequals", "key=value"),
        ("seed=-1", "seed"),
        ("loss.entropy_coeff=-0.1", "loss.entropy_coeff"),
        ("device=banana", "device"),
        ("optim.eps=0.0", "optim.eps"),
        ("env.backend=ray", "env.backend"),
        ("estimator.windows=sliding", "estimator.windows"),
        ("model.shared=true", "model.shared"),
        ("algorithm=a2c", "model.critic"),
    ],
)
def test_errors_name_the_key(override, match):
    with pytest.raises(ConfigError, match=match):
        load_config(BASE, [override])


@pytest.mark.parametrize("override,match", [
    ("ppo.clip_epsilon=1.0", "ppo.clip_epsilon"), ("ppo.target_kl=0.0", "ppo.target_kl"),
    ("optim.num_minibatches=200", "optim.num_minibatches"), ("model.init=xavier", "model.init"),
    ("model.critic=false", "model.critic")])
def test_ppo_errors_name_the_key(override, match):
    with pytest.raises(ConfigError, match=match):
        load_config(BASE.parent / "ppo_cartpole.yaml", [override])


def test_unknown_key_in_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("algorithm: reinforce\nenv:\n  idd: CartPole-v1\n")
    with pytest.raises(ConfigError, match="env.idd"):
        load_config(p)
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "missing.yaml")


class _MultiDiscreteEnv:
    """A registered env whose action space the policies cannot serve."""

    def __new__(cls, **kwargs):
        import gymnasium as gym
        import numpy as np

        class Env(gym.Env):
            observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
            action_space = gym.spaces.MultiDiscrete([2, 3])

            def reset(self, *, seed=None, options=None):
                return np.zeros(3, np.float32), {}

            def step(self, action):
                return np.zeros(3, np.float32), 0.0, True, False, {}

        return Env()


def test_unservable_action_space():
    import gymnasium as gym

    gym.register("PgTorchrlTestMultiDiscrete-v0", entry_point=_MultiDiscreteEnv)
    with pytest.raises(ConfigError, match="action space MultiDiscrete"):
        load_config(BASE, ["env.id=PgTorchrlTestMultiDiscrete-v0"])


def test_config_differences_names_the_changed_keys():
    from pg_torchrl.app.config import config_differences

    a = load_config(BASE)
    assert config_differences(a, load_config(BASE, ["seed=4", "optim.lr=0.5"])) == ["optim.lr", "seed"]
    assert config_differences(a, a) == []
