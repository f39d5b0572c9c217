"""Episodes cut by the collector's batch boundary: carried over, not dropped or truncated."""
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torch.distributions import Categorical
from torchrl.modules import ProbabilisticActor, ValueOperator

from pg_torchrl.data import FinishedEpisodes, minibatches
from pg_torchrl.objectives import ReinforceLoss
from pg_torchrl.value import RewardToGoEstimator
from pg_torchrl.value.functional import reward_to_go


def stream(episode_lengths, obs_dim=3, seed=0):
    """One env's consecutive episodes as a [1, T] tensordict; every reward is 1, so a cut episode's
    return is visibly smaller than its true one. Each transition carries its global index in "t"."""
    g = torch.Generator().manual_seed(seed)
    T = sum(episode_lengths)
    done = torch.zeros(1, T, 1, dtype=torch.bool)
    ends = torch.tensor(episode_lengths).cumsum(0) - 1
    done[0, ends] = True
    return TensorDict({
        "observation": torch.randn(1, T, obs_dim, generator=g),
        "action": torch.randint(2, (1, T), generator=g),
        "t": torch.arange(T)[None],
        "next": {"reward": torch.ones(1, T, 1), "done": done, "terminated": done.clone()},
    }, [1, T])


def actor(obs_dim=3):
    torch.manual_seed(0)
    return ProbabilisticActor(TensorDictModule(nn.Linear(obs_dim, 2), ["observation"], ["logits"]),
                              in_keys=["logits"], distribution_class=Categorical, return_log_prob=True)


def grad_of(act, td):
    act.zero_grad()
    ReinforceLoss(act)(td)["loss_objective"].backward()
    return torch.cat([p.grad.flatten() for p in act.parameters()])


def test_carry_over_reconstructs_the_uncut_episodes():
    # episodes of 3, 6, 2, 5 steps; batches of 4 steps cut the second and fourth episodes (and more)
    full = stream([3, 6, 2, 5])
    est = RewardToGoEstimator(gamma=0.9)
    reference = full.clone()
    est(reference)  # returns over the uncut stream
    fe = FinishedEpisodes()
    seen = []
    for k in range(4):
        out = fe(full[:, 4 * k : 4 * (k + 1)].clone())
        est(out)
        seen.append(out[out["mask"]])
    trained = torch.cat(seen)
    # every transition is trained on exactly once, with its uncut return
    assert trained["t"].sort().values.tolist() == list(range(16))
    order = trained["t"].argsort()
    torch.testing.assert_close(trained["advantage"][order], reference["advantage"][0])
    assert fe.carried_steps == 0


def test_dropping_or_truncating_cut_episodes_changes_the_gradient():
    full = stream([3, 6, 2, 5])
    act = actor()
    est = RewardToGoEstimator(gamma=0.99)
    # correct: finished episodes only, the cut one carried over (reconstructed above)
    ref = full.clone()
    est(ref)
    g_true = grad_of(act, ref.reshape(-1))
    fe = FinishedEpisodes()
    parts = []
    for k in range(4):
        out = fe(full[:, 4 * k : 4 * (k + 1)].clone())
        est(out)
        parts.append(out[out["mask"]])
    g_carry = grad_of(act, torch.cat(parts))
    torch.testing.assert_close(g_carry, g_true)
    # truncated: each batch treated as if its end finished the episode
    parts = []
    for k in range(4):
        b = full[:, 4 * k : 4 * (k + 1)].clone()
        b["next", "done"][:, -1] = True
        est(b)
        parts.append(b.reshape(-1))
    g_trunc = grad_of(act, torch.cat(parts))
    # dropped: only the episodes that fit inside one batch ([0, 2] and [9, 10]) are trained on
    flat = ref.reshape(-1)
    g_drop = grad_of(act, flat[torch.isin(flat["t"], torch.tensor([0, 1, 2, 9, 10]))])
    for g in (g_trunc, g_drop):
        assert (g - g_true).norm() > 0.1 * g_true.norm()


def test_multiple_envs_and_padding():
    # two envs: env 0 finishes often, env 1 runs one long episode across three batches
    e0 = stream([2, 2, 2, 2, 2, 2], seed=1)
    e1 = stream([12], seed=2)
    full = torch.cat([e0, e1], 0)
    fe = FinishedEpisodes()
    counts = []
    for k in range(3):
        out = fe(full[:, 4 * k : 4 * (k + 1)].clone())
        RewardToGoEstimator(gamma=1.0)(out)
        # padding never leaks into the mask and never joins an episode
        sel = out[out["mask"]]
        counts.append(sel.numel())
        if k < 2:
            assert not out["mask"][1].any()
    assert counts == [4, 4, 4 + 12]
    env1 = out[1][out["mask"][1]]
    # the long episode got its full reward-to-go 12, 11, ..., 1 although it spanned three batches
    assert env1["t"].tolist() == list(range(12))
    assert env1["advantage"].flatten().tolist() == [float(12 - i) for i in range(12)]


def test_with_a_critic_the_cut_bootstraps_instead():
    # the pipeline carries over only without a critic: with one, the batch end bootstraps from V(s')
    b = stream([3, 6])[:, :5].clone()
    b["next", "observation"] = torch.randn(1, 5, 3)
    v = ValueOperator(nn.Linear(3, 1), in_keys=["observation"])
    RewardToGoEstimator(gamma=0.9, value_network=v)(b)
    with torch.no_grad():
        v_last = v(b["next"][:, -1:].select("observation"))["state_value"].item()
        v_now = b["state_value"][0, 3:, 0]
    expected_target = torch.tensor([1 + 0.9 * (1 + 0.9 * v_last), 1 + 0.9 * v_last])
    torch.testing.assert_close(b["value_target"][0, 3:, 0], expected_target)
    torch.testing.assert_close(b["advantage"][0, 3:, 0], expected_target - v_now)


def test_minibatches_cover_the_batch_without_replacement():
    td = TensorDict({"i": torch.arange(12)}, [12])
    seen = [mb["i"] for mb in minibatches(td, epochs=2, num_minibatches=3)]
    assert len(seen) == 6 and all(s.numel() == 4 for s in seen)
    for epoch in (seen[:3], seen[3:]):
        assert sorted(torch.cat(epoch).tolist()) == list(range(12))
    (only,) = list(minibatches(td, epochs=1, num_minibatches=1))
    assert torch.equal(only["i"], td["i"])
    reference = reward_to_go(torch.ones(1, 3, 1), torch.zeros(1, 3, 1, dtype=torch.bool), 1.0)
    assert reference.flatten().tolist() == [3.0, 2.0, 1.0]
