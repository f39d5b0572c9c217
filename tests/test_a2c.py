"""A2CLoss: hand-derived actor and critic gradients, gradient routing, shared trunks, learning."""
import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.modules import ValueOperator

from conftest import CONFIGS, logits_actor

from pg_torchrl.app.config import load_config
from pg_torchrl.envs import make_env
from pg_torchrl.models import make_actor_critic
from pg_torchrl.objectives import A2CLoss
from pg_torchrl.app.trainer import Trainer
from pg_torchrl.value import NStepEstimator

def test_gradients_match_hand_derivation():
    torch.manual_seed(0)
    N, A, D = 6, 3, 4
    logits = torch.randn(N, A, requires_grad=True)
    obs = torch.randn(N, D)
    action = torch.randint(A, (N,))
    adv, target = torch.randn(N, 1), torch.randn(N, 1)
    lin = nn.Linear(D, 1)
    critic = ValueOperator(lin, in_keys=["observation"])
    loss = A2CLoss(logits_actor(), critic, entropy_coeff=0.0, critic_coeff=0.5)
    out = loss(TensorDict({"logits_in": logits, "observation": obs, "action": action, "advantage": adv,
                           "value_target": target}, [N]))
    (out["loss_objective"] + out["loss_critic"]).backward()
    # actor: the score-function form, ∂L/∂logits = −(onehot(a) − softmax)·A/N
    torch.testing.assert_close(logits.grad, -(nn.functional.one_hot(action, A) - logits.detach().softmax(-1)) * adv / N)
    # critic (l2): ∂/∂φ c_V·mean (V − R)² = c_V · (2/N) Σ (V − R) ∂V/∂φ, with ∂V/∂w = s, ∂V/∂b = 1
    with torch.no_grad():
        err = lin(obs) - target
    torch.testing.assert_close(lin.weight.grad, 0.5 * 2 / N * (err * obs).sum(0, keepdim=True))
    torch.testing.assert_close(lin.bias.grad, 0.5 * 2 / N * err.sum(0))


def test_smooth_l1_critic():
    torch.manual_seed(0)
    critic = ValueOperator(nn.Linear(4, 1), in_keys=["observation"])
    td = TensorDict({"logits_in": torch.randn(5, 2), "observation": torch.randn(5, 4),
                     "action": torch.randint(2, (5,)), "advantage": torch.randn(5, 1),
                     "value_target": 3 * torch.randn(5, 1)}, [5])
    out = A2CLoss(logits_actor(), critic, loss_critic_type="smooth_l1", critic_coeff=1.0)(td)
    value = critic(td.clone())["state_value"]
    torch.testing.assert_close(out["loss_critic"], nn.functional.smooth_l1_loss(value, td["value_target"]))


def batch(env, T=6):
    torch.manual_seed(0)
    with torch.no_grad():
        return env.rollout(T, break_when_any_done=False)


@pytest.mark.parametrize("shared", [False, True])
def test_gradient_routing(shared):
    env = make_env("CartPole-v1", 2, seed=0)
    actor, critic = make_actor_critic(env, shared=shared)
    td = batch(env)
    loss = A2CLoss(actor, critic).make_value_estimator(NStepEstimator(gamma=0.9, n=3, value_network=critic))
    actor_only = {id(p) for p in actor.parameters()} - {id(p) for p in critic.parameters()}
    critic_only = {id(p) for p in critic.parameters()} - {id(p) for p in actor.parameters()}
    shared_ids = {id(p) for p in actor.parameters()} & {id(p) for p in critic.parameters()}
    assert bool(shared_ids) == shared
    params = {id(p): p for p in [*actor.parameters(), *critic.parameters()]}

    def grads(term):
        for p in params.values():
            p.grad = None
        loss(td)[term].backward()
        return {i for i, p in params.items() if p.grad is not None and p.grad.abs().sum() > 0}

    got = grads("loss_critic")
    assert got & critic_only == critic_only and not got & actor_only  # the critic term never moves the policy head
    assert (got & shared_ids) == shared_ids  # ... but trains a shared trunk
    got = grads("loss_objective")
    assert got & actor_only == actor_only and not got & critic_only
    got = grads("loss_entropy")
    assert not got & critic_only


def test_critic_is_required():
    env = make_env("CartPole-v1", 2)
    actor, _ = make_actor_critic(env)
    with pytest.raises(ValueError, match="critic"):
        A2CLoss(actor, None)


def test_shared_trunk_config_trains(tmp_path):
    cfg = load_config(CONFIGS / "a2c_cartpole.yaml", [
        "model.shared=true", "collector.total_frames=400", "eval.episodes=2", "logger.backend=none",
        "logger.progress=false", f"logger.run_dir={tmp_path}"])
    trainer = Trainer(cfg)
    before = [p.clone() for p in trainer.critic.parameters()]
    summary = trainer.train()
    assert all(not torch.equal(a, b) for a, b in zip(before, trainer.critic.parameters()))
    assert summary["frames"] == 400
    # shared parameters sit in one optimizer group only
    ids = [id(p) for g in trainer.update.optimizer.param_groups for p in g["params"]]
    assert len(ids) == len(set(ids))


def test_pendulum_runs(tmp_path):
    cfg = load_config(CONFIGS / "a2c_pendulum.yaml", [
        "collector.total_frames=640", "eval.episodes=2", "logger.progress=false", f"logger.run_dir={tmp_path}",
        "logger.name=pendulum"])
    summary = Trainer(cfg).train()
    assert -2000 < summary["eval_return"] < 0


@pytest.mark.learning  # minutes; the plumbing: test_shared_trunk_config_trains, test_resume.py's a2c cell
def test_a2c_learns_cartpole(tmp_path):
    """SB3's A2C settings (configs/a2c_cartpole.yaml): ≥ 300 deterministic return within 100k env steps
    (measured: 500 for seeds 0, 1, 2)."""
    cfg = load_config(CONFIGS / "a2c_cartpole.yaml", [
        "collector.total_frames=100000", "eval.interval=0", "logger.checkpoint_interval=0", "logger.backend=none",
        "logger.progress=false", f"logger.run_dir={tmp_path}"])
    assert Trainer(cfg).train()["eval_return"] >= 300
