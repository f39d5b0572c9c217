"""KLPenaltyLoss (the seed's KL-penalized surrogate): the gradient at θ_old is the vanilla policy gradient,
the KL term, parity with TorchRL's KLPENPPOLoss and the deliberate difference, the adaptive-β update."""
import pytest
import torch
from torch import distributions as d
from torchrl.objectives import KLPENPPOLoss

from conftest import run_config
from pg_torchrl.objectives import KLPenaltyLoss, ReinforceLoss
from pg_torchrl.optim import flat_grad
from pg_torchrl.app.trainer import Trainer
from pg_torchrl.updates import KLPenaltyUpdate
from test_ppo import collected  # noqa: E402  (tests/ is on sys.path under pytest)


def perturb(*modules, scale=0.3, seed=1):
    torch.manual_seed(seed)
    with torch.no_grad():
        for m in modules:
            for p in m.parameters():
                p.add_(scale * torch.randn_like(p))


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_gradient_at_theta_old_is_the_policy_gradient(env_id):
    actor, critic, batch = collected(env_id, continuous_distribution="normal")
    out = KLPenaltyLoss(actor, critic, beta=3.0)(batch)
    assert abs(float(out["kl"])) < 1e-6  # π = π_old
    params = list(actor.parameters())
    g_kl = flat_grad(out["loss_objective"], params)
    g_pg = flat_grad(ReinforceLoss(actor)(batch)["loss_objective"], params)
    torch.testing.assert_close(g_kl, g_pg, rtol=1e-4, atol=1e-6)


def test_the_penalty_is_beta_times_the_analytic_kl_to_the_stored_policy():
    actor, critic, batch = collected("CartPole-v1")
    perturb(actor)
    kl = d.kl_divergence(d.Categorical(logits=batch["logits"]),
                         actor.get_dist(batch.select("observation"))).mean()
    a = KLPenaltyLoss(actor, critic, beta=0.0)(batch)
    b = KLPenaltyLoss(actor, critic, beta=2.5)(batch)
    torch.testing.assert_close(b["kl"], kl.detach())
    torch.testing.assert_close(b["loss_objective"] - a["loss_objective"], 2.5 * kl, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_parity_with_torchrl_klpen_ppo_loss(env_id):
    actor, critic, batch = collected(env_id, continuous_distribution="normal")
    perturb(actor, critic)
    ours = KLPenaltyLoss(actor, critic, beta=1.0, critic_coeff=0.5)
    a = ours(batch)
    params = [*actor.parameters(), *critic.parameters()]

    def torchrl_loss(dtarg):
        loss = KLPENPPOLoss(actor, critic, beta=1.0, dtarg=dtarg, entropy_bonus=False, critic_coeff=0.5,
                            loss_critic_type="l2", normalize_advantage=False, functional=False)
        return loss, loss(batch.clone())

    # d_targ = this batch's KL: TorchRL leaves β alone, and the two losses agree in value and gradient
    theirs, b = torchrl_loss(float(a["kl"]))
    assert float(theirs.beta) == 1.0
    for key in ("loss_objective", "loss_critic"):
        torch.testing.assert_close(a[key], b[key], rtol=1e-5, atol=1e-6, msg=key)
        torch.testing.assert_close(flat_grad(a[key], params, retain_graph=True),
                                   flat_grad(b[key], params, retain_graph=True), rtol=1e-4, atol=1e-6, msg=key)
    torch.testing.assert_close(a["kl"], b["kl"].mean(), rtol=1e-5, atol=1e-7)
    # the deliberate difference: TorchRL adapts β inside forward, on every call (KL > 1.5 · 0.01 here: β
    # doubles); our loss never changes β — the update rule does, once per batch. And a finding: TorchRL
    # rescales β in place (.data) after the graph saved it, so its loss_objective has the value of β = 1
    # but the gradient of β = 2 — the gradient of our loss at β = 2
    theirs, b = torchrl_loss(0.01)
    assert float(b["kl"].mean()) > 1.5 * 0.01 and float(theirs.beta) == 2.0 and ours.beta == 1.0
    torch.testing.assert_close(a["loss_objective"], b["loss_objective"], rtol=1e-5, atol=1e-6)
    at_two = KLPenaltyLoss(actor, critic, beta=2.0)(batch)["loss_objective"]
    g_theirs = flat_grad(b["loss_objective"], params, retain_graph=True)
    torch.testing.assert_close(g_theirs, flat_grad(at_two, params, retain_graph=True), rtol=1e-4, atol=1e-6)
    assert not torch.allclose(g_theirs, flat_grad(a["loss_objective"], params, retain_graph=True), rtol=1e-2)


def update_and_batch(tmp_path, *overrides):
    cfg = run_config("ppo_kl_cartpole.yaml", tmp_path, "collector.frames_per_batch=128", "collector.total_frames=1280",
                     "logger.backend=none", *overrides)
    trainer = Trainer(cfg)
    _, _, batch = collected("CartPole-v1")
    return trainer.update, batch.reshape(8, 16)


@pytest.mark.parametrize("target,beta", [(1e-9, 2.0), (10.0, 0.5), ("null", 1.0)])
def test_adaptive_beta_doubles_above_and_halves_below_the_target(target, beta, tmp_path):
    update, batch = update_and_batch(tmp_path, "optim.epochs=4", f"ppo_kl.target_kl={target}", "ppo_kl.beta=1.0")
    assert isinstance(update, KLPenaltyUpdate)
    logs = update(batch)
    assert logs["kl_penalty/beta"] == beta and update.loss.beta == beta and logs["kl_penalty/kl"] > 0
    assert update.state_dict()["beta"] == beta


def test_ppo_kl_config_trains(tmp_path):
    cfg = run_config("ppo_kl_cartpole.yaml", tmp_path, "collector.total_frames=2560", "eval.episodes=2",
                     "logger.backend=none")
    summary = Trainer(cfg).train()
    assert summary["frames"] == 2560 and summary["eval_return"] > 0
