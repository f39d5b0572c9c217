"""Potential-based shaping: the shaped return telescopes; the true return is left alone."""
import pytest
import torch
from torchrl.envs import TransformedEnv

from pg_torchrl.app.config import load_config
from pg_torchrl.envs import VectorGymEnv, make_env, make_vector_env
from pg_torchrl.app.trainer import Trainer
from pg_torchrl.envs.shaping import PotentialShaping, energy_potential, height_potential, make_potential


def swing(td):
    """Push in the direction of the velocity: reaches MountainCar's goal (a termination) in ~100 steps."""
    v = td["observation"][..., 1]
    td["action"] = torch.where(v >= 0, 2, 0).long()
    return td


@pytest.mark.parametrize("zero_at_termination", [True, False])
@pytest.mark.parametrize("policy", ["swing", "random"])
def test_shaped_return_telescopes(zero_at_termination, policy):
    gamma = 0.97
    phi = make_potential("energy", 3.0)
    env = TransformedEnv(VectorGymEnv(make_vector_env("MountainCar-v0", 1)),
                         PotentialShaping(phi, gamma=gamma, zero_at_termination=zero_at_termination))
    env.set_seed(0)
    r = env.rollout(200, swing if policy == "swing" else None, break_when_any_done=True)[0]
    T = r.shape[0]
    terminated = bool(r["next", "terminated"][-1])
    assert terminated == (policy == "swing")  # one episode of each kind
    disc = gamma ** torch.arange(T, dtype=torch.float64)
    shaped = (disc * r["next", "reward"][:, 0].double()).sum()
    true = (disc * -torch.ones(T, dtype=torch.float64)).sum()  # MountainCar pays −1 per step
    phi_T = 0.0 if terminated and zero_at_termination else float(phi(r["next", "observation"][-1]))
    expected = true + gamma**T * phi_T - float(phi(r["observation"][0]))
    assert float(shaped) == pytest.approx(float(expected), rel=1e-5, abs=1e-4)
    assert float(r["next", "episode_reward"][-1]) == -T  # the true return is untouched


def test_potentials_are_nonnegative_and_reach_one_at_the_goal():
    x = torch.linspace(-1.2, 0.6, 50)
    for v in (0.0, 0.07):
        obs = torch.stack([x, torch.full_like(x, v)], -1)
        assert (energy_potential(obs) >= -1e-6).all() and (height_potential(obs) >= 0).all()
    assert float(energy_potential(torch.tensor([0.5, 0.0]))) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="potential"):
        make_potential("distance")


def test_trainer_shapes_the_training_reward_only(tmp_path):
    cfg = load_config(None, ["env.id=MountainCar-v0", "env.shaping=height", "env.shaping_scale=5.0",
                             "collector.frames_per_batch=400", "collector.total_frames=400", "env.num_envs=2",
                             "eval.episodes=2", "logger.backend=none", "logger.progress=false",
                             f"logger.run_dir={tmp_path}"])
    trainer = Trainer(cfg)
    td = trainer.env.rollout(5, break_when_any_done=False)
    assert not torch.allclose(td["next", "reward"], torch.full_like(td["next", "reward"], -1.0))
    ev = trainer.eval_env.rollout(5, break_when_any_done=False)
    assert torch.equal(ev["next", "reward"], torch.full_like(ev["next", "reward"], -1.0))
    assert trainer.train()["eval_return"] == -200.0  # the true return of a policy that has not learned yet


def test_shaping_is_refused_for_other_envs():
    from pg_torchrl.app.config import ConfigError

    with pytest.raises(ConfigError, match="env.shaping"):
        load_config(None, ["env.shaping=energy"])  # CartPole
    make_env("MountainCar-v0", 2)  # no shaping by default
