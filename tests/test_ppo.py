"""PPOClipLoss: where the clip stops the gradient, r = 1 at θ_old, value clipping, parity with TorchRL's
ClipPPOLoss; the PPO update rule (KL early stopping, annealing, advantage recomputation); learning."""
import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torch.distributions import Categorical
from torch.nn.functional import one_hot
from torchrl.collectors import Collector
from torchrl.modules import ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from conftest import CONFIGS, logits_actor

from pg_torchrl.app.config import load_config
from pg_torchrl.envs import make_env
from pg_torchrl.models import make_actor_critic, orthogonal_init_
from pg_torchrl.objectives import PPOClipLoss, ReinforceLoss
from pg_torchrl.optim import flat_grad
from pg_torchrl.app.algorithms import ALGORITHMS, make_estimator, remaining_budget
from pg_torchrl.app.trainer import Trainer

EPS = 0.2


def value_from(key="v_in"):
    """A critic whose V(sₜ) is the leaf tensor stored under ``key``: per-transition gradients are visible."""
    return ValueOperator(nn.Identity(), in_keys=[key])


def ratio_batch(ratios, advantages, A=3, seed=0):
    """A batch whose stored log π_old is chosen so that rₜ(θ) equals ``ratios`` exactly."""
    torch.manual_seed(seed)
    N = len(ratios)
    logits = torch.randn(N, A, requires_grad=True)
    action = torch.randint(A, (N,))
    with torch.no_grad():
        log_pi = Categorical(logits=logits).log_prob(action)
    old = log_pi - torch.tensor(ratios).log()
    td = TensorDict({"logits_in": logits, "action": action, "action_log_prob": old,
                     "advantage": torch.tensor(advantages).unsqueeze(-1)}, [N])
    return td, logits, action


def test_gradient_is_zero_where_the_clip_is_active_and_unclipped_elsewhere():
    ratios = [0.5, 0.79, 0.9, 1.0, 1.1, 1.21, 1.5] * 2
    advantages = [1.5] * 7 + [-0.7] * 7
    td, logits, action = ratio_batch(ratios, advantages)
    out = PPOClipLoss(logits_actor())(td)
    out["loss_objective"].backward()
    N, r, adv = len(ratios), torch.tensor(ratios), torch.tensor(advantages)
    # min(r A, clip(r) A) picks the constant clipped term exactly when the ratio has moved outward,
    # past 1 + ε with A > 0 or below 1 − ε with A < 0; elsewhere ∂/∂logits of −r A / N is
    # −A r (onehot(a) − softmax) / N (∂r = r ∂log π)
    clipped = ((adv > 0) & (r > 1 + EPS)) | ((adv < 0) & (r < 1 - EPS))
    unclipped_grad = -(adv * r).unsqueeze(-1) * (one_hot(action, 3) - logits.detach().softmax(-1)) / N
    expected = torch.where(clipped.unsqueeze(-1), torch.zeros_like(unclipped_grad), unclipped_grad)
    torch.testing.assert_close(logits.grad, expected)
    assert clipped.sum() == 4 and (logits.grad[clipped] == 0).all()
    assert (logits.grad[~clipped].abs().sum(-1) > 0).all()
    # the objective value: −mean min(r A, clip(r, 1 − ε, 1 + ε) A); clip fraction counts |r − 1| > ε
    expected_obj = -torch.minimum(r * adv, r.clamp(1 - EPS, 1 + EPS) * adv).mean()
    torch.testing.assert_close(out["loss_objective"], expected_obj)
    torch.testing.assert_close(out["clip_fraction"], ((r - 1).abs() > EPS).float().mean())
    torch.testing.assert_close(out["kl_approx"], ((r - 1) - r.log()).mean())


def test_inside_the_clip_range_the_gradient_is_the_unclipped_surrogates():
    ratios = [0.85, 0.95, 1.0, 1.05, 1.15]
    td, logits, _ = ratio_batch(ratios, [0.3, -1.0, 2.0, -0.5, 1.0])
    PPOClipLoss(logits_actor())(td)["loss_objective"].backward()
    g_clip = logits.grad.clone()
    logits.grad = None
    # the unclipped surrogate −mean r A with r = exp(log π − log π_old)
    dist = Categorical(logits=logits)
    r = (dist.log_prob(td["action"]) - td["action_log_prob"]).exp()
    (-(r * td["advantage"].squeeze(-1)).mean()).backward()
    torch.testing.assert_close(g_clip, logits.grad)


def collected(env_id, frames=128, seed=0, **model):
    torch.manual_seed(seed)
    env = make_env(env_id, 4, seed=seed)
    actor, critic = make_actor_critic(env, **model)
    collector = Collector(env, actor, frames_per_batch=frames, total_frames=frames, auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    GAE(gamma=0.99, lmbda=0.95, value_network=critic, vectorized=True)(batch)  # also stores "state_value"
    return actor, critic, batch.reshape(-1)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "Pendulum-v1"])
def test_ratio_is_one_at_theta_old_and_the_gradient_is_the_policy_gradient(env_id):
    actor, critic, batch = collected(env_id, continuous_distribution="normal")
    out = PPOClipLoss(actor, critic)(batch)
    assert abs(float(out["ratio_mean"]) - 1) < 1e-5 and float(out["clip_fraction"]) == 0
    assert abs(float(out["kl_approx"])) < 1e-6
    torch.testing.assert_close(-out["loss_objective"], batch["advantage"].mean(), rtol=1e-5, atol=1e-6)
    params = list(actor.parameters())
    g_ppo = flat_grad(out["loss_objective"], params)
    g_pg = flat_grad(ReinforceLoss(actor)(batch)["loss_objective"], params)
    torch.testing.assert_close(g_ppo, g_pg, rtol=1e-4, atol=1e-6)


def test_value_clipping_takes_the_pessimistic_loss():
    old = torch.tensor([0.0, 0.0, 0.0, 0.0, 1.0])
    value = torch.tensor([1.0, 1.0, 0.1, -0.5, 1.1], requires_grad=True)
    target = torch.tensor([2.0, 0.0, 1.0, -2.0, 3.0])
    N, cv = 5, 0.2
    td = TensorDict({"logits_in": torch.zeros(N, 2), "action": torch.zeros(N, dtype=torch.long),
                     "action_log_prob": Categorical(logits=torch.zeros(N, 2)).log_prob(torch.zeros(N)),
                     "advantage": torch.zeros(N, 1), "value_target": target.unsqueeze(-1),
                     "state_value": old.unsqueeze(-1), "v_in": value.unsqueeze(-1)}, [N])
    out = PPOClipLoss(logits_actor(), value_from(), critic_coeff=0.5, clip_value=cv)(td)
    out["loss_critic"].backward()
    clipped_value = old + (value.detach() - old).clamp(-cv, cv)
    per = torch.maximum((value.detach() - target) ** 2, (clipped_value - target) ** 2)
    torch.testing.assert_close(out["loss_critic"], 0.5 * per.mean())
    # 0: clipped to 0.2, and the clipped loss (3.24) beats the plain one (1): no gradient;
    # 1: clipped, but the plain loss (1) beats the clipped one (0.04): the ordinary 2(V − R) c₁ / N;
    # 2: inside the radius, both agree; 3: clipped to −0.2, 3.24 beats 2.25: no gradient;
    # 4: inside the radius around V_old = 1
    expected = 0.5 * 2 * (value.detach() - target) / N
    expected[0] = expected[3] = 0.0
    torch.testing.assert_close(value.grad, expected)
    torch.testing.assert_close(out["value_clip_fraction"], torch.tensor(3 / 5))


def test_value_clipping_needs_the_stored_values():
    td = TensorDict({"logits_in": torch.zeros(2, 2), "action": torch.zeros(2, dtype=torch.long),
                     "action_log_prob": torch.zeros(2), "advantage": torch.zeros(2, 1),
                     "value_target": torch.zeros(2, 1), "v_in": torch.zeros(2, 1)}, [2])
    with pytest.raises(KeyError, match="state_value"):
        PPOClipLoss(logits_actor(), value_from(), clip_value=0.2)(td)
    with pytest.raises(ValueError, match="no critic_network"):
        PPOClipLoss(logits_actor(), clip_value=0.2)
    with pytest.raises(ValueError, match="clip_epsilon"):
        PPOClipLoss(logits_actor(), clip_epsilon=1.5)
    with pytest.raises(KeyError, match="action_log_prob"):
        PPOClipLoss(logits_actor())(td.exclude("action_log_prob"))


@pytest.mark.parametrize("env_id,clip_value,normalize", [
    ("CartPole-v1", None, False), ("CartPole-v1", 0.2, True), ("Pendulum-v1", None, True),
    ("Pendulum-v1", 0.5, False)])
def test_parity_with_torchrl_clip_ppo_loss(env_id, clip_value, normalize):
    actor, critic, batch = collected(env_id, continuous_distribution="normal")
    with torch.no_grad():  # move θ and φ away from θ_old so that ratios spread and some clip
        for p in [*actor.parameters(), *critic.parameters()]:
            p.add_(0.3 * torch.randn_like(p))
    kwargs = dict(clip_epsilon=EPS, entropy_coeff=0.01, critic_coeff=0.5, loss_critic_type="l2",
                  clip_value=clip_value, normalize_advantage=normalize)
    ours = PPOClipLoss(actor, critic, **kwargs)(batch)
    theirs = ClipPPOLoss(actor, critic, functional=False, **kwargs)(batch.clone())
    assert 0 < float(ours["clip_fraction"]) < 1
    params = [*actor.parameters(), *critic.parameters()]
    for key in ("loss_objective", "loss_critic", "loss_entropy"):
        torch.testing.assert_close(ours[key], theirs[key], rtol=1e-5, atol=1e-6, msg=key)
        torch.testing.assert_close(flat_grad(ours[key], params, retain_graph=True),
                                   flat_grad(theirs[key], params, retain_graph=True), rtol=1e-4, atol=1e-6, msg=key)
    for key in ["clip_fraction", "entropy", "explained_variance"] + (["value_clip_fraction"] if clip_value else []):
        torch.testing.assert_close(ours[key], theirs[key].reshape(()), rtol=1e-5, atol=1e-6, msg=key)
    # the deliberate difference: TorchRL's kl_approx is k1 = mean(log π_old − log πθ), ours k3 ≥ 0
    log_r = actor.get_dist(batch.select("observation")).log_prob(batch["action"]).reshape(-1) - batch["action_log_prob"]
    torch.testing.assert_close(theirs["kl_approx"], (-log_r).mean(), rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(ours["kl_approx"], (log_r.exp() - 1 - log_r).mean(), rtol=1e-4, atol=1e-6)


def ppo_config(tmp_path, *overrides):
    return load_config(CONFIGS / "ppo_cartpole.yaml", [
        "collector.frames_per_batch=128", "collector.total_frames=1280", "eval.episodes=2", "logger.backend=none",
        "logger.progress=false", f"logger.run_dir={tmp_path}", *overrides])


def updater_and_batch(cfg):
    env = make_env(cfg.env.id, cfg.env.num_envs, seed=0)
    torch.manual_seed(0)
    actor, critic = make_actor_critic(env)
    loss = ALGORITHMS["ppo"].loss(actor, critic, cfg).make_value_estimator(make_estimator(cfg.estimator, critic))
    collector = Collector(env, actor, frames_per_batch=cfg.collector.frames_per_batch, total_frames=-1,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    return ALGORITHMS["ppo"].update(loss, cfg, remaining_budget(cfg)), actor, batch


def test_kl_early_stopping_stops_before_the_step(tmp_path):
    cfg = ppo_config(tmp_path, "optim.epochs=10", "optim.num_minibatches=4", "ppo.target_kl=1e-6")
    updater, _, batch = updater_and_batch(cfg)
    logs = updater(batch)
    # the first minibatch is at θ_old (KL 0): one step; the next one's KL exceeds 1.5 · 1e-6: stop
    assert logs["ppo/steps"] == 1 and logs["ppo/early_stop"] == 1.0 and logs["ppo/stop_kl"] > 1.5e-6
    cfg = ppo_config(tmp_path, "optim.epochs=3", "optim.num_minibatches=4")
    updater, _, batch = updater_and_batch(cfg)
    logs = updater(batch)
    assert logs["ppo/steps"] == 12 and logs["ppo/early_stop"] == 0.0


def test_an_early_stop_before_any_step_logs_no_gradient_norm(tmp_path):
    cfg = ppo_config(tmp_path, "optim.epochs=2", "ppo.target_kl=0.01")
    updater, _, batch = updater_and_batch(cfg)
    batch.set("action_log_prob", batch["action_log_prob"] - 0.5)  # π_old ≠ πθ: KL > 1.5 · 0.01 at once
    logs = updater(batch)
    assert logs["ppo/steps"] == 0 and logs["ppo/early_stop"] == 1.0 and math.isnan(logs["train/grad_norm"])


def test_linear_annealing_of_lr_and_clip(tmp_path):
    cfg = ppo_config(tmp_path, "optim.epochs=1", "ppo.anneal_lr=true", "ppo.anneal_clip=true")
    updater, _, batch = updater_and_batch(cfg)
    updater.updates = 2  # the third batch: 3 × 128 of 1280 frames done with it
    logs = updater(batch)
    remaining = 1 - 3 * 128 / 1280
    assert all(g["lr"] == pytest.approx(1e-3 * remaining) for g in updater.optimizer.param_groups)
    assert logs["ppo/clip_epsilon"] == pytest.approx(0.2 * remaining)


def test_advantages_are_estimated_once_per_batch_unless_asked(tmp_path):
    for recompute, calls in (("false", 1), ("true", 4)):
        cfg = ppo_config(tmp_path, "optim.epochs=4", "optim.num_minibatches=2", f"ppo.recompute_advantage={recompute}")
        updater, _, batch = updater_and_batch(cfg)
        count = []
        estimator = updater.estimator
        updater.estimator = lambda td: (count.append(1), estimator(td))[1]
        logs = updater(batch)
        assert len(count) == calls and logs["ppo/steps"] == 8


def test_orthogonal_init_gains():
    net = nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 3))
    orthogonal_init_(net, output_gain=0.01)
    w0, w1 = net[0].weight, net[2].weight
    # orthogonal with gain g: orthonormal columns (8×4) or rows (3×8), scaled by g
    torch.testing.assert_close(w0.T @ w0, 2 * torch.eye(4), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(w1 @ w1.T, 1e-4 * torch.eye(3), atol=1e-8, rtol=1e-4)
    assert (net[0].bias == 0).all() and (net[2].bias == 0).all()


def test_ppo_config_trains_continuous_and_shared(tmp_path):
    cfg = load_config(CONFIGS / "ppo_pendulum.yaml", [
        "collector.total_frames=1024", "collector.frames_per_batch=512", "eval.episodes=2", "logger.backend=none",
        "logger.progress=false", f"logger.run_dir={tmp_path}"])
    assert -2000 < Trainer(cfg).train()["eval_return"] < 0
    cfg = ppo_config(tmp_path, "model.shared=true", "ppo.clip_value=0.2")
    assert Trainer(cfg).train()["frames"] == 1280


@pytest.mark.learning  # minutes; the plumbing: test_ppo_config_trains_continuous_and_shared, test_resume.py
def test_ppo_learns_cartpole(tmp_path):
    """RL Zoo's settings (configs/ppo_cartpole.yaml), 40k of its 100k steps: ≥ 400 deterministic return
    (measured: 500 at 15k steps for seed 0; ``python -m benchmarks.run --suite full`` has three)."""
    cfg = load_config(CONFIGS / "ppo_cartpole.yaml", [
        "collector.total_frames=40960", "eval.interval=0", "logger.checkpoint_interval=0", "logger.backend=none",
        "logger.progress=false", f"logger.run_dir={tmp_path}"])
    assert Trainer(cfg).train()["eval_return"] >= 400


def test_diagnostics_off_keeps_the_loss_terms():
    actor, critic, batch = collected("CartPole-v1")
    loss = PPOClipLoss(actor, critic, entropy_coeff=0.01)
    full = loss(batch)
    loss.diagnostics = False
    lean = loss(batch)
    # the entropy comes free with its loss term; the rest is skipped
    assert set(lean.keys()) == {"loss_objective", "loss_critic", "loss_entropy", "entropy", "kl_approx"}
    assert {"clip_fraction", "explained_variance", "ratio_mean"} <= set(full.keys())
    for key in lean.keys():
        torch.testing.assert_close(lean[key], full[key])
    loss.entropy_coeff = 0.0
    assert set(loss(batch).keys()) == {"loss_objective", "loss_critic", "kl_approx"}
