"""gSDE (``model.exploration: gsde``) and the box policies: the distribution the losses use against a direct
computation, the held noise, the sampling distribution's marginal, and the config's refusals."""
import math

import pytest
import torch
from torch import nn
from torchrl.envs import ExplorationType, set_exploration_type
from torchrl.modules import IndependentNormal

from conftest import CONFIGS, run_config
from pg_torchrl.app.config import ConfigError, load_config
from pg_torchrl.envs import make_env
from pg_torchrl.models import (
    GSDEActor,
    GSDEHead,
    make_actor,
    make_actor_critic,
    reset_exploration_noise,
)

def head(action_dim=3, obs_dim=5, width=4, init_log_std=-0.7, sample_freq=-1):
    torch.manual_seed(0)
    trunk = nn.Sequential(nn.Linear(obs_dim, width), nn.Tanh())
    h = GSDEHead(trunk, nn.Linear(width, action_dim), init_log_std, sample_freq)
    with torch.no_grad():
        h.log_std.add_(0.3 * torch.randn_like(h.log_std))  # entries differ: the test sees which is which
    return h


def test_log_prob_and_entropy_are_those_of_the_gaussian_over_the_noise_draws():
    h = head()
    obs = torch.randn(7, 5)
    loc, scale, action = h.explore(obs)
    z = h.trunk(obs)
    var = (z**2) @ (h.log_std.exp() ** 2) + 1e-6  # v_j = Σ_i z_i² σ_ij² + ε
    assert torch.allclose(loc, h.mean(z)) and torch.allclose(scale, var.sqrt())
    dist = IndependentNormal(loc, scale, tanh_loc=False)
    direct = (-(action - loc) ** 2 / (2 * var) - 0.5 * torch.log(2 * math.pi * var)).sum(-1)
    torch.testing.assert_close(dist.log_prob(action), direct)
    torch.testing.assert_close(dist.entropy(), (0.5 * torch.log(2 * math.pi * math.e * var)).sum(-1))


def test_the_actor_writes_the_held_noise_action_and_its_log_prob():
    env = make_env("Pendulum-v1", 4, seed=0)
    actor = make_actor(env, continuous_distribution="normal_clipped", exploration="gsde", sde_sample_freq=3,
                       init_log_std=-1.0)
    assert isinstance(actor, GSDEActor)
    td = env.reset()
    torch.manual_seed(0)
    noises = []
    for _ in range(7):
        out = actor(td.clone())
        noises.append(out["action"] - out["loc"])
        expected = actor.get_dist(out).log_prob(out["action"])
        torch.testing.assert_close(out["action_log_prob"], expected)
    same = [torch.equal(noises[i], noises[i + 1]) for i in range(6)]
    assert same == [True, True, False, True, True, False]  # new noise at steps 0, 3, 6
    reset_exploration_noise(actor)
    assert not torch.equal(actor(td.clone())["action"] - out["loc"], noises[-1])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = actor(td.clone())
    assert torch.equal(out["action"], out["loc"])


def test_noise_held_for_the_whole_rollout_by_default():
    h = head(sample_freq=-1)
    obs = torch.randn(2, 5)
    first = h.explore(obs)
    for _ in range(20):
        torch.testing.assert_close(h.explore(obs)[2], first[2])
    h.reset_noise()
    assert not torch.allclose(h.explore(obs)[2], first[2])


def test_the_sampled_actions_have_the_distribution_the_losses_use():
    """Over fresh noise matrices (one per row, the same state), a − μ has mean 0 and variance v."""
    h = head(action_dim=2)
    obs = torch.randn(1, 5).expand(40_000, 5)
    torch.manual_seed(3)
    with torch.no_grad():
        loc, scale, action = h.explore(obs)
    noise = action - loc
    torch.testing.assert_close(noise.mean(0), torch.zeros(2), atol=4 * scale[0].max().item() / 200, rtol=0)
    torch.testing.assert_close(noise.var(0), scale[0] ** 2, rtol=0.04, atol=1e-6)


def test_the_std_is_learned_through_log_std_only():
    """SB3's learn_features=False: the features enter the variance detached."""
    h = head()
    _, scale = h(torch.randn(6, 5))
    scale.sum().backward()
    assert h.log_std.grad.abs().sum() > 0
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in h.trunk.parameters())


def test_refusals():
    env = make_env("Pendulum-v1", 2)
    with pytest.raises(ValueError, match="normal"):
        make_actor(env, exploration="gsde")  # tanh_normal
    with pytest.raises(ValueError, match="shared"):
        make_actor_critic(env, shared=True, continuous_distribution="normal", exploration="gsde")
    with pytest.raises(ValueError, match="Box actions"):
        make_actor(make_env("CartPole-v1", 2), exploration="gsde")
    with pytest.raises(ValueError, match="sample_freq"):
        GSDEHead(nn.Identity(), nn.Linear(3, 1), sample_freq=0)
    gsde = ["model.exploration=gsde", "model.continuous_distribution=normal"]
    for overrides, key in [([*gsde, "model.continuous_distribution=tanh_normal"], "model.continuous_distribution"),
                           ([*gsde, "model.sde_sample_freq=0"], "model.sde_sample_freq"),
                           ([*gsde, "model.shared=true"], "model.shared"),
                           (["model.exploration=noisy"], "model.exploration")]:
        with pytest.raises(ConfigError, match=key):
            load_config(CONFIGS / "ppo_pendulum.yaml", overrides)
    with pytest.raises(ConfigError, match="gSDE needs Box actions"):
        load_config(CONFIGS / "ppo_cartpole.yaml", ["model.exploration=gsde", "model.continuous_distribution=normal"])


@pytest.mark.parametrize("algorithm", ["ppo", "a2c", "trpo"])
def test_every_algorithm_with_a_critic_trains_with_gsde(algorithm, tmp_path):
    from pg_torchrl.app.trainer import Trainer

    cfg = run_config(f"{algorithm}_pendulum.yaml", tmp_path, "logger.backend=none", "eval.episodes=2",
                     "collector.total_frames=2048", "model.exploration=gsde",
                     "model.continuous_distribution=normal_clipped", "model.sde_sample_freq=4", "eval.interval=0")
    trainer = Trainer(cfg)
    before = trainer.actor.module[0].module.log_std.detach().clone()
    out = trainer.train()
    assert math.isfinite(out["eval_return"])
    assert not torch.equal(trainer.actor.module[0].module.log_std.detach(), before)
