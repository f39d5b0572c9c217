"""TRPOLoss: the surrogate and the KL at θ_old, the behaviour policy rebuilt from stored parameters,
and the TRPO update in the trainer."""
import pytest
import torch
from torch import distributions as d
from torchrl.collectors import Collector

from conftest import CONFIGS
from pg_torchrl.app.config import load_config
from pg_torchrl.envs import make_env
from pg_torchrl.models import make_actor_critic
from pg_torchrl.objectives import ReinforceLoss, TRPOLoss
from pg_torchrl.optim import flat_grad, trust_region_step
from pg_torchrl.app.trainer import Trainer
from pg_torchrl.value import NStepEstimator


def collected(env_id, frames=96, seed=0):
    torch.manual_seed(seed)
    env = make_env(env_id, 4, seed=seed)
    actor, critic = make_actor_critic(env)
    collector = Collector(env, actor, frames_per_batch=frames, total_frames=frames, auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    NStepEstimator(gamma=0.99, n=5, value_network=critic)(batch)
    return actor, critic, batch.reshape(-1)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_surrogate_gradient_at_theta_old_is_the_policy_gradient(env_id):
    actor, critic, batch = collected(env_id)
    params = list(actor.parameters())
    loss = TRPOLoss(actor, critic)
    # r(θ_old) = 1, so L(θ_old) = mean A and ∇L(θ_old) = mean ∇log π · A (REINFORCE's loss gradient)
    torch.testing.assert_close(-loss.surrogate_loss(batch), batch["advantage"].mean(), rtol=1e-5, atol=1e-6)
    g_trpo = flat_grad(loss.surrogate_loss(batch), params)
    g_pg = flat_grad(ReinforceLoss(actor)(batch)["loss_objective"], params)
    torch.testing.assert_close(g_trpo, g_pg, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_kl_is_zero_with_zero_gradient_at_theta_old(env_id):
    actor, critic, batch = collected(env_id)
    loss = TRPOLoss(actor, critic)
    kl = loss.mean_kl(batch)
    assert abs(kl.item()) < 1e-6
    assert flat_grad(kl, list(actor.parameters())).abs().max() < 1e-5


def test_kl_is_analytic_for_categorical_and_rebuilt_from_stored_logits():
    actor, critic, batch = collected("CartPole-v1")
    loss = TRPOLoss(actor, critic)
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.1 * torch.randn_like(p))
        new_logits = actor.get_dist(batch.select("observation").clone()).logits
    expected = d.kl_divergence(d.Categorical(logits=batch["logits"]), d.Categorical(logits=new_logits)).mean()
    torch.testing.assert_close(loss.mean_kl(batch), expected)
    # without the stored logits the k3 estimate from the stored actions and log-probs is used instead
    k3 = loss.mean_kl(batch.exclude("logits"))
    assert k3 > 0 and abs(k3 - expected) < 0.5 * expected


def test_tanh_normal_kl_is_the_nonnegative_sampled_estimate():
    actor, critic, batch = collected("Pendulum-v1")
    loss = TRPOLoss(actor, critic)
    with torch.no_grad():
        for p in actor.parameters():
            p.add_(0.1 * torch.randn_like(p))
    assert loss.mean_kl(batch) > 0


def test_accepted_step_respects_the_trust_region_on_a_real_batch():
    actor, critic, batch = collected("CartPole-v1", frames=256)
    loss = TRPOLoss(actor, critic)
    params = list(actor.parameters())
    res = trust_region_step(params, lambda: loss.surrogate_loss(batch), lambda: loss.mean_kl(batch), max_kl=0.01)
    assert res.accepted
    with torch.no_grad():
        assert loss.mean_kl(batch).item() <= 0.01  # the exact KL on the batch after the step
        assert -loss.surrogate_loss(batch).item() > batch["advantage"].mean().item()


def test_forward_and_critic_gradient():
    actor, critic, batch = collected("CartPole-v1")
    out = TRPOLoss(actor, critic)(batch)
    assert out["ratio_mean"].item() == pytest.approx(1.0, abs=1e-5) and not out["kl"].requires_grad
    out["loss_critic"].backward()
    assert all(p.grad is None for p in actor.parameters())
    with pytest.raises(ValueError, match="critic"):
        TRPOLoss(actor, None)


def test_trpo_config_trains_and_logs_the_step(tmp_path):
    cfg = load_config(CONFIGS / "trpo_cartpole.yaml", [
        "collector.frames_per_batch=256", "collector.total_frames=512", "optim.num_minibatches=2", "optim.epochs=2",
        "eval.episodes=2", "logger.progress=false", f"logger.run_dir={tmp_path}", "logger.name=trpo",
        "trpo.fisher_subsample=2"])
    trainer = Trainer(cfg)
    before = [p.clone() for p in trainer.actor.parameters()]
    trainer.train()
    assert any(not torch.equal(a, b) for a, b in zip(before, trainer.actor.parameters()))
    scalars = {p.stem for p in (tmp_path / "trpo" / "logs").rglob("*.csv")}
    assert {"accepted", "kl", "backtracks", "improvement", "cg_residual"} <= scalars


def test_npg_option_and_config_errors():
    from pg_torchrl.app.config import ConfigError

    load_config(CONFIGS / "trpo_cartpole.yaml", ["trpo.line_search=false"])
    with pytest.raises(ConfigError, match="trpo.max_kl"):
        load_config(CONFIGS / "trpo_cartpole.yaml", ["trpo.max_kl=0.0"])
    with pytest.raises(ConfigError, match="model.shared"):
        load_config(CONFIGS / "trpo_cartpole.yaml", ["model.shared=true"])


@pytest.mark.learning  # minutes; the plumbing: test_trpo_config_trains_and_logs_the_step, test_resume.py
def test_trpo_learns_cartpole(tmp_path):
    """configs/trpo_cartpole.yaml: ≥ 300 deterministic return within 60k env steps."""
    cfg = load_config(CONFIGS / "trpo_cartpole.yaml", [
        "collector.total_frames=61440", "eval.interval=0", "logger.checkpoint_interval=0", "logger.backend=none",
        "logger.progress=false", f"logger.run_dir={tmp_path}"])
    assert Trainer(cfg).train()["eval_return"] >= 300


@pytest.mark.parametrize("name", ["trpo_pendulum.yaml", "trpo_mountaincar.yaml"])
def test_continuous_and_shaped_configs_run(name, tmp_path):
    cfg = load_config(CONFIGS / name, ["collector.total_frames=4096", "optim.epochs=1", "eval.episodes=2",
                                       "logger.progress=false", f"logger.run_dir={tmp_path}", "logger.name=run"])
    summary = Trainer(cfg).train()
    assert -2000 < summary["eval_return"] <= 0
