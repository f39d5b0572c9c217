"""``env.backend: envpool`` (TorchRL's ``MultiThreadedEnv``) beside the ``vector`` backend: the same keys,
shapes and dtypes, every transition a real step (envpool's own autoreset step is not collected), the same
terminated / truncated / ``episode_reward`` / ``step_count`` rules, and clear errors."""
import sys

import pytest
import torch

from conftest import CONFIGS, install_hint
from pg_torchrl.app.config import ConfigError, load_config
from pg_torchrl.envs import make_env

pytest.importorskip("envpool", reason=install_hint("envpool", "envpool"))

STEPS = 300


def rollout(env_id, backend, steps=STEPS, num_envs=4):
    env = make_env(env_id, num_envs, seed=0, backend=backend)
    torch.manual_seed(0)
    return env, env.rollout(steps, break_when_any_done=False)


def check_semantics(td):
    """What a batch means, whatever the backend: transitions chain within an episode, a done step is
    followed by a fresh episode, and the running return and length follow the rewards."""
    nxt = td["next"]
    done, term, trunc = nxt["done"], nxt["terminated"], nxt["truncated"]
    assert torch.equal(done, term | trunc)
    cont = ~done[:, :-1, 0]
    assert torch.equal(td["observation"][:, 1:][cont], nxt["observation"][:, :-1][cont])
    assert torch.equal(td["step_count"][:, 1:][cont], nxt["step_count"][:, :-1][cont])
    restart = done[:, :-1, 0]
    assert (td["step_count"][:, 1:][restart] == 0).all() and (td["episode_reward"][:, 1:][restart] == 0).all()
    assert torch.equal(nxt["step_count"], td["step_count"] + 1)
    torch.testing.assert_close(nxt["episode_reward"], td["episode_reward"] + nxt["reward"])


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1", "Hopper-v5"])
def test_envpool_batches_mean_what_vector_batches_mean(env_id):
    if env_id.startswith("Hopper"):
        pytest.importorskip("mujoco", reason=install_hint("mujoco", "mujoco"))
    env_v, td_v = rollout(env_id, "vector")
    env_p, td_p = rollout(env_id, "envpool")
    assert {k: (s.shape, s.dtype) for k, s in env_p.observation_spec.items()} == \
        {k: (s.shape, s.dtype) for k, s in env_v.observation_spec.items()}
    assert (env_p.action_spec.shape, env_p.action_spec.dtype) == (env_v.action_spec.shape, env_v.action_spec.dtype)
    keys = sorted(map(str, td_v.keys(True, True)))
    assert sorted(map(str, td_p.keys(True, True))) == keys
    for key in td_v.keys(True, True):
        assert (td_p[key].shape, td_p[key].dtype) == (td_v[key].shape, td_v[key].dtype), key
    for td in (td_v, td_p):
        check_semantics(td)
    if env_id == "CartPole-v1":  # every collected step is a real one: CartPole pays 1 on each
        assert (td_p["next", "reward"] == 1).all()
        starts = td_p["observation"][:, 1:][td_p["next", "done"][:, :-1, 0]]
        assert len(starts) > 10 and (starts.abs() <= 0.05).all()  # CartPole's start states: U(−0.05, 0.05)
        assert not td_p["next", "truncated"].any() and td_p["next", "terminated"].any()
    if env_id == "Pendulum-v1":  # a time limit only: truncated at step 200, never terminated, in both
        assert torch.equal(td_p["next", "truncated"], td_v["next", "truncated"])
        assert td_p["next", "truncated"][:, 199].all() and not td_p["next", "terminated"].any()


def test_envpool_seeds_give_the_same_envs():
    _, a = rollout("CartPole-v1", "envpool", steps=50)
    _, b = rollout("CartPole-v1", "envpool", steps=50)
    assert torch.equal(a["observation"], b["observation"])
    assert len({tuple(row.tolist()) for row in a["observation"][:, 0]}) == 4


def test_unknown_envpool_id_and_missing_envpool_are_clear_errors(tmp_path, monkeypatch):
    with pytest.raises(ConfigError, match=r"env.backend='envpool' with env.id='Hopper-v2'.*envpool has no env 'Hopper-v2'; it has \[.Hopper-v3"):
        load_config(None, ["env.backend=envpool", "env.id=Hopper-v2"])
    with pytest.raises(ValueError, match="envpool has no env 'Taxi-v4'"):
        make_env("Taxi-v4", 2, backend="envpool")
    monkeypatch.setitem(sys.modules, "envpool", None)
    with pytest.raises(ConfigError, match=r"needs the envpool package.*\[envpool\]"):
        load_config(None, ["env.backend=envpool"])


def test_ppo_trains_on_envpool(tmp_path):
    from pg_torchrl.app.trainer import Trainer

    cfg = load_config(CONFIGS / "ppo_cartpole.yaml", ["env.backend=envpool", "collector.total_frames=2560",
                                                    f"logger.run_dir={tmp_path}", "logger.progress=false",
                                                    "eval.interval=0", "eval.episodes=3"])
    summary = Trainer(cfg).train()
    assert summary["frames"] == 2560 and summary["eval_return"] > 0


def test_a_bare_envpool_env_collects_real_steps_only():
    """Without make_env's transforms, the env's own step_and_maybe_reset (which TorchRL's collector and
    rollout call) resets done envs explicitly: no step of envpool's autoreset (reward 0) is collected."""
    from pg_torchrl.envs import EnvpoolEnv

    env = EnvpoolEnv(4, "CartPole-v1")
    env.set_seed(0)
    td = env.rollout(STEPS, break_when_any_done=False)
    assert td["next", "done"].sum() > 10 and (td["next", "reward"] == 1).all()
    cont = ~td["next", "done"][:, :-1, 0]
    assert torch.equal(td["observation"][:, 1:][cont], td["next", "observation"][:, :-1][cont])
