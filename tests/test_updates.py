"""The config-free update rules: what importing them pulls in, their state for resumes, schedules, the mask
applied once, TRPO's refusal of a shared trunk and its entropy term."""
import copy
import subprocess
import sys

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.objectives.value import GAE

from conftest import run_config
from pg_torchrl.data import FinishedEpisodes
from pg_torchrl.envs import make_env
from pg_torchrl.models import make_actor, make_actor_critic
from pg_torchrl.objectives import PPOClipLoss, ReinforceLoss, TRPOLoss
from pg_torchrl.updates import PPOUpdate, ScoreFunctionUpdate, TRPOUpdate, gradient_step, linear_schedule
from pg_torchrl.updates.common import clip_grad_norm_
from pg_torchrl.value import RewardToGoEstimator


def test_losses_estimators_and_updates_import_nothing_heavier():
    code = ("import sys, pg_torchrl.objectives, pg_torchrl.value, pg_torchrl.updates, pg_torchrl.optim; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('omegaconf', 'matplotlib', 'hydra') "
            "or m in ('pg_torchrl.app.trainer', 'pg_torchrl.app.config', 'pg_torchrl.app.algorithms', 'pg_torchrl.app.cli')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


def batches(n, actor, frames=128, seed=0, env=None):
    env = make_env("CartPole-v1", 4, seed=seed) if env is None else env
    collector = Collector(env, actor, frames_per_batch=frames, total_frames=n * frames,
                          auto_register_policy_transforms=False)
    out = [b.clone() for b in collector]
    collector.shutdown()
    return out


def ppo(actor, critic, **kwargs):
    loss = PPOClipLoss(actor, critic, normalize_advantage=True)
    loss.make_value_estimator(GAE(gamma=0.99, lmbda=0.95, value_network=critic, vectorized=True))
    return PPOUpdate(loss, torch.optim.Adam(loss.parameters(), lr=1e-3), epochs=2, num_minibatches=4, **kwargs)


def test_a_restored_update_continues_exactly():
    torch.manual_seed(0)
    env = make_env("CartPole-v1", 4, seed=0)
    actor, critic = make_actor_critic(env)
    data = batches(3, actor)
    kwargs = dict(lr_schedule=linear_schedule(128, 384), clip_epsilon=lambda i: 0.2 * (1 - i / 3))
    first = ppo(actor, critic, **kwargs)
    for b in data[:2]:
        first(b.clone())
    state = copy.deepcopy(first.state_dict())
    params = copy.deepcopy((actor.state_dict(), critic.state_dict()))
    torch.manual_seed(1)
    logs = first(data[2].clone())
    after = [p.detach().clone() for p in [*actor.parameters(), *critic.parameters()]]
    # a new update on fresh copies of the networks, restored from the state after two batches
    actor2, critic2 = make_actor_critic(env)
    actor2.load_state_dict(params[0]), critic2.load_state_dict(params[1])
    second = ppo(actor2, critic2, **kwargs)
    second.load_state_dict(state)
    assert second.updates == 2
    torch.manual_seed(1)
    logs2 = second(data[2].clone())
    assert logs2 == logs and logs["ppo/lr"] == pytest.approx(1e-3 * (1 - 3 * 128 / 384))
    assert logs["ppo/clip_epsilon"] == pytest.approx(0.2 / 3)
    for a, b in zip(after, [*actor2.parameters(), *critic2.parameters()]):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_ppo_and_trpo_log_the_whole_batchs_explained_variance_before_their_steps():
    """train/explained_variance is 1 − Var[R − V] / Var[R] over the whole batch with the values the estimator
    stored (SB3's), not the mean of the minibatches' figures; without stored values, the minibatches' mean."""
    from pg_torchrl.objectives.functional import explained_variance

    torch.manual_seed(0)
    env = make_env("CartPole-v1", 4, seed=0)
    actor, critic = make_actor_critic(env)
    (data,) = batches(1, actor)
    update = ppo(actor, critic)
    batch = data.clone()
    logs = update(batch)
    whole = float(explained_variance(batch["state_value"], batch["value_target"]))
    assert logs["train/explained_variance"] == whole
    own = data.clone().set("advantage", batch["advantage"]).set("value_target", batch["value_target"])
    assert "train/explained_variance" in ppo(actor, critic)(own)  # no "state_value": the minibatches' mean
    trpo_loss = TRPOLoss(actor, critic).make_value_estimator(GAE(gamma=0.99, lmbda=0.95, value_network=critic,
                                                                 vectorized=True))
    batch = data.clone()
    logs = TRPOUpdate(trpo_loss, torch.optim.Adam(critic.parameters()), epochs=1, num_minibatches=2)(batch)
    assert logs["train/explained_variance"] == float(explained_variance(batch["state_value"], batch["value_target"]))


def test_trpo_logs_the_policys_entropy_after_its_step_where_it_has_a_closed_form():
    torch.manual_seed(0)
    env = make_env("CartPole-v1", 4, seed=0)
    actor, critic = make_actor_critic(env)
    (batch,) = batches(1, actor)

    def update(actor, critic):
        loss = TRPOLoss(actor, critic).make_value_estimator(GAE(gamma=0.99, lmbda=0.95, value_network=critic,
                                                                vectorized=True))
        return TRPOUpdate(loss, torch.optim.Adam(critic.parameters()), epochs=1, num_minibatches=2)

    before = actor.get_dist(batch.select("observation")).entropy().mean()
    logs = update(actor, critic)(batch.clone())
    assert logs["trpo/accepted"] == 1.0
    with torch.no_grad():
        after = actor.get_dist(batch.select("observation")).entropy().mean()
    assert logs["train/entropy"] == pytest.approx(float(after), rel=1e-6) and after != before
    tanh_actor, tanh_critic = make_actor_critic(make_env("Pendulum-v1", 2, seed=0))  # TanhNormal: no closed form
    (pendulum,) = batches(1, tanh_actor, env=make_env("Pendulum-v1", 2, seed=0))
    assert "train/entropy" not in update(tanh_actor, tanh_critic)(pendulum)


@pytest.mark.parametrize("dtypes", ["one", "mixed"])
def test_clip_grad_norm_clips_as_torch_to_the_bit(dtypes):
    """The direct ops give torch's norm and clipped gradients exactly (one device and dtype), and a mix of
    dtypes falls back to torch's own function; a parameter without a gradient is skipped."""
    torch.manual_seed(0)
    nets = [torch.nn.Linear(11, 64), torch.nn.Linear(64, 64), torch.nn.Linear(64, 3), torch.nn.Linear(3, 1)]
    if dtypes == "mixed":
        nets[-1].double()
    params = [p for net in nets for p in net.parameters()]
    for max_norm in (1e-4, 1e6):  # clipped, and left as they are
        grads = [torch.randn_like(p) * 1e-4 for p in params]  # ‖g‖ ≈ 7e-3: the 1e-6 in the scale shows
        for p, g in zip(params, grads):
            p.grad = g.clone()
        params[1].grad = None
        ours = clip_grad_norm_(params, max_norm)
        got = [p.grad for p in params]
        for p, g in zip(params, grads):
            p.grad = g.clone()
        params[1].grad = None
        theirs = torch.nn.utils.clip_grad_norm_(params, max_norm)
        assert torch.equal(ours, theirs)
        assert all((a is None and p.grad is None) or torch.equal(a, p.grad) for a, p in zip(got, params))
        assert (ours > max_norm) == (max_norm == 1e-4)
    for p, g in zip(params, grads):
        p.grad = g.clone()
    assert torch.equal(clip_grad_norm_(params, None), torch.nn.utils.get_total_norm([p.grad for p in params]))
    assert all(torch.equal(p.grad, g) for p, g in zip(params, grads))  # None: the norm alone, nothing scaled


def test_score_function_update_trains_on_the_finished_transitions_without_the_mask():
    torch.manual_seed(0)
    actor = make_actor(make_env("CartPole-v1", 4, seed=0))
    loss = ReinforceLoss(actor, normalize_advantage=True).make_value_estimator(RewardToGoEstimator(gamma=0.99))
    seen = []
    original = type(loss).terms
    update = ScoreFunctionUpdate(loss, torch.optim.Adam(actor.parameters()), episodes=FinishedEpisodes())
    type(loss).terms = lambda self, td, **kwargs: (seen.append(td), original(self, td, **kwargs))[1]
    data = batches(2, actor, frames=256)
    check = FinishedEpisodes()  # the same carries, on copies: what the loss should see
    finished = [f[f["mask"]] for f in (check(b.clone()) for b in data)]
    try:
        logs = [update(b) for b in data]
    finally:
        type(loss).terms = original
    assert all(set(td.keys()) == set(loss.in_keys) for td in seen)  # what the loss reads; no mask
    assert [td.shape[0] for td in seen] == [lg["train/transitions"] for lg in logs] == [f.shape[0] for f in finished]
    for td, f in zip(seen, finished):
        assert f["next", "done"].any()
        assert torch.equal(td["observation"], f["observation"]) and torch.equal(td["action"], f["action"])


def test_trpo_update_refuses_a_shared_trunk_and_steps_with_the_entropy_bonus():
    env = make_env("CartPole-v1", 4, seed=0)
    actor, critic = make_actor_critic(env, shared=True)
    with pytest.raises(ValueError, match="share parameters"):
        TRPOUpdate(TRPOLoss(actor, critic).make_value_estimator(
            GAE(gamma=0.99, lmbda=0.95, value_network=critic, vectorized=True)), torch.optim.Adam(critic.parameters()))
    torch.manual_seed(0)
    actor, critic = make_actor_critic(env)
    (b,) = batches(1, actor)
    GAE(gamma=0.99, lmbda=0.95, value_network=critic, vectorized=True)(b)
    flat = b.reshape(-1)
    plain, bonus = TRPOLoss(actor, critic), TRPOLoss(actor, critic, entropy_coeff=0.1)
    entropy = actor.get_dist(flat.select("observation")).entropy().mean()
    torch.testing.assert_close(bonus.surrogate_loss(flat), plain.surrogate_loss(flat) - 0.1 * entropy)


def test_gradient_step_defaults_to_the_optimizers_parameters():
    p, q = torch.nn.Parameter(torch.ones(2)), torch.nn.Parameter(torch.ones(2))
    opt = torch.optim.SGD([{"params": [p]}, {"params": [q]}], lr=1.0)
    from tensordict import TensorDict

    norm = gradient_step(TensorDict({"loss_objective": (3 * p).sum() + (4 * q).sum()}, []), opt)
    assert norm == pytest.approx((2 * 9 + 2 * 16) ** 0.5)
    torch.testing.assert_close(p.data, torch.full((2,), -2.0))


def test_the_a2c_update_anneals_the_learning_rate_as_rl_zoo_lin(tmp_path):
    """a2c.anneal_lr: the ``i``-th batch steps with lr₀ · (1 − (i + 1)·frames_per_batch / total) (SB3's
    progress_remaining after the rollout), every parameter group; off: constant."""
    from pg_torchrl.app.trainer import Trainer

    common = ["logger.backend=none", "collector.total_frames=200", "eval.episodes=1"]
    seen = []
    for anneal in (True, False):
        t = Trainer(run_config("a2c_cartpole.yaml", tmp_path / str(anneal), *common, f"a2c.anneal_lr={anneal}"))
        step = t.update.step
        groups = t.update.optimizer.param_groups
        t.update.step = lambda b, i, step=step, a=anneal, g=groups: (seen.append((a, [x["lr"] for x in g])),
                                                                      step(b, i))[1]
        t.train()
    lr0 = 7e-4
    annealed = [lrs for a, lrs in seen if a]
    assert [round(lrs[0] / lr0, 6) for lrs in annealed] == [0.8, 0.6, 0.4, 0.2, 0.0]
    assert all(len(set(lrs)) == 1 for lrs in annealed)
    assert all(set(lrs) == {lr0} for a, lrs in seen if not a)


def _compiled_pair(build, n_batches=3):
    """``build(actor, critic)``'s update rule run eagerly and compiled (a counting backend that runs the graphs
    eagerly), each from the same initial networks on the same CartPole batches; returns both runs' logs and the
    counter."""
    from torch._dynamo.testing import CompileCounter

    torch.manual_seed(0)
    actor, critic = make_actor_critic(make_env("CartPole-v1", 4, seed=0))
    data = batches(n_batches, actor)
    start = copy.deepcopy((actor.state_dict(), critic.state_dict()))
    counter, out = CompileCounter(), []
    for compiled in (False, True):
        actor.load_state_dict(start[0]), critic.load_state_dict(start[1])
        torch.manual_seed(0)
        update = build(actor, critic)
        if compiled:
            torch._dynamo.reset()
            update.compile(backend=counter)
        runs = []
        for i, b in enumerate(data):
            torch.manual_seed(i)
            runs.append(update(b.clone()))
        out.append(runs)
    torch._dynamo.reset()
    return out[0], out[1], counter


def test_a_compiled_ppo_update_matches_the_eager_one_and_its_schedules_recompile_nothing():
    eager, compiled, counter = _compiled_pair(  # ε annealed: a new value per batch
        lambda actor, critic: ppo(actor, critic, clip_epsilon=lambda i: 0.2 * (1 - i / 3)))
    for e, c in zip(eager, compiled):
        assert e.keys() == c.keys()
        for k in e:
            assert c[k] == pytest.approx(e[k], rel=1e-5, abs=1e-6), k
    assert [round(r["ppo/clip_epsilon"], 4) for r in compiled] == [0.2, 0.1333, 0.0667]
    assert counter.frame_count == 2  # one graph with the diagnostics, one without; none per ε


@pytest.mark.slow  # three graphs traced: ~25 s on 2 cores (ε's test covers the same mechanism in the default suite)
def test_a_compiled_kl_penalty_update_does_not_recompile_when_beta_adapts():
    from pg_torchrl.objectives import KLPenaltyLoss
    from pg_torchrl.updates import KLPenaltyUpdate

    def make(actor, critic):
        loss = KLPenaltyLoss(actor, critic, beta=1.0)
        loss.make_value_estimator(GAE(gamma=0.99, lmbda=0.95, value_network=critic, vectorized=True))
        return KLPenaltyUpdate(loss, torch.optim.Adam(loss.parameters(), lr=1e-3), epochs=2, num_minibatches=4,
                               target_kl=1e-6)  # d ≫ target: β doubles after every batch

    eager, compiled, counter = _compiled_pair(make)
    assert [r["kl_penalty/beta"] for r in compiled] == [r["kl_penalty/beta"] for r in eager] == [2.0, 4.0, 8.0]
    for e, c in zip(eager, compiled):
        assert c["train/loss_objective"] == pytest.approx(e["train/loss_objective"], rel=1e-5, abs=1e-6)
    # the minibatch graphs with and without diagnostics, and the whole batch's KL: none per β
    assert counter.frame_count == 3


def test_a_compiled_trpo_update_compiles_the_critic_fit_only_and_matches_the_eager_one():
    def make(actor, critic):
        loss = TRPOLoss(actor, critic).make_value_estimator(
            GAE(gamma=0.99, lmbda=0.95, value_network=critic, vectorized=True))
        return TRPOUpdate(loss, torch.optim.Adam(critic.parameters(), lr=1e-3), epochs=2, num_minibatches=2)

    eager, compiled, counter = _compiled_pair(make, n_batches=2)
    for e, c in zip(eager, compiled):
        for k in ("trpo/kl", "trpo/improvement", "train/loss_critic"):
            assert c[k] == pytest.approx(e[k], rel=1e-5, abs=1e-6), k
    assert counter.frame_count == 1  # critic_loss; the trust-region step (a double backward) stays eager


def test_one_parameter_group_at_equal_rates_steps_as_two_and_loads_a_two_group_checkpoint():
    """The trainer's optimizer holds one group when the actor's and critic's rates are equal (two otherwise): the
    same steps, to the bit, as one group per network; and an update saved with one group per network (earlier
    versions) continues exactly in a one-group optimizer."""
    from pg_torchrl.app.algorithms import network_groups
    from pg_torchrl.app.config import load_config
    from conftest import CONFIGS

    torch.manual_seed(0)
    env = make_env("CartPole-v1", 4, seed=0)
    actor, critic = make_actor_critic(env)
    cfg = load_config(CONFIGS / "ppo_cartpole.yaml")
    assert [len(p) for p, _ in network_groups(cfg, actor, critic)] == [len(list(actor.parameters())) +
                                                                       len(list(critic.parameters()))]
    other = load_config(CONFIGS / "ppo_cartpole.yaml", ["optim.critic_lr=5e-4"])
    assert [lr for _, lr in network_groups(other, actor, critic)] == [1e-3, 5e-4]
    data = batches(3, actor)
    start = copy.deepcopy((actor.state_dict(), critic.state_dict()))

    def update(groups: int):
        loss = PPOClipLoss(actor, critic, normalize_advantage=True)
        loss.make_value_estimator(GAE(gamma=0.99, lmbda=0.95, value_network=critic, vectorized=True))
        params = [list(actor.parameters()), list(critic.parameters())]
        pg = [{"params": p} for p in params] if groups == 2 else [{"params": params[0] + params[1]}]
        return PPOUpdate(loss, torch.optim.Adam(pg, lr=1e-3, fused=True), epochs=2, num_minibatches=4)

    finals = []
    for groups in (2, 1):
        actor.load_state_dict(start[0]), critic.load_state_dict(start[1])
        u = update(groups)
        for i, b in enumerate(data[:2]):
            torch.manual_seed(i)
            u(b.clone())
        saved = copy.deepcopy((u.state_dict(), actor.state_dict(), critic.state_dict()))
        torch.manual_seed(2)
        u(data[2].clone())
        finals.append([p.detach().clone() for p in [*actor.parameters(), *critic.parameters()]])
        if groups == 2:
            two_group_save = saved
    assert all(torch.equal(a, b) for a, b in zip(*finals))  # one group steps as two
    actor.load_state_dict(two_group_save[1]), critic.load_state_dict(two_group_save[2])
    merged = update(1)
    merged.load_state_dict(two_group_save[0])
    assert len(merged.optimizer.param_groups) == 1 and merged.updates == 2
    torch.manual_seed(2)
    merged(data[2].clone())
    assert all(torch.equal(a, p) for a, p in zip(finals[0], [*actor.parameters(), *critic.parameters()]))


def test_score_function_update_steps_a_torchrl_loss_through_its_forward():
    """A LossModule that is not ours (TorchRL's A2CLoss, no ``terms``) is stepped through its forward."""
    from torchrl.objectives import A2CLoss as TorchRLA2CLoss

    torch.manual_seed(0)
    actor, critic = make_actor_critic(make_env("CartPole-v1", 4, seed=0))
    loss = TorchRLA2CLoss(actor, critic)
    loss.make_value_estimator(GAE(gamma=0.99, lmbda=0.95, value_network=critic, vectorized=True))
    update = ScoreFunctionUpdate(loss, torch.optim.Adam(loss.parameters(), lr=1e-2))
    before = [p.detach().clone() for p in loss.parameters()]
    logs = update(batches(1, actor)[0])
    assert {"train/loss_objective", "train/loss_critic"} <= set(logs)
    assert all(not torch.equal(b, p) for b, p in zip(before, loss.parameters()))
