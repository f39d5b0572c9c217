"""Estimator modules: outputs, critic handling, normalization, and use inside TorchRL's own losses."""
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import A2CLoss, ClipPPOLoss
from torchrl.objectives.value import TD0Estimator, TD1Estimator

from pg_torchrl.value import FullReturnEstimator, NStepEstimator, RewardToGoEstimator
from pg_torchrl.value.functional import full_return, n_step_return, reward_to_go


def make_batch(B=3, T=9, obs_dim=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    done = torch.rand(B, T, 1, generator=g) < 0.25
    terminated = done & (torch.rand(B, T, 1, generator=g) < 0.5)
    return TensorDict(
        {
            "observation": torch.randn(B, T, obs_dim, generator=g),
            "action": torch.randint(2, (B, T), generator=g),
            "action_log_prob": torch.randn(B, T, generator=g),
            "next": {
                "observation": torch.randn(B, T, obs_dim, generator=g),
                "reward": torch.randn(B, T, 1, generator=g),
                "done": done,
                "terminated": terminated,
            },
        },
        [B, T],
    )


def critic(obs_dim=4):
    torch.manual_seed(1)
    return ValueOperator(nn.Linear(obs_dim, 1), in_keys=["observation"])


def actor(obs_dim=4):
    torch.manual_seed(2)
    return ProbabilisticActor(
        TensorDictModule(nn.Linear(obs_dim, 2), ["observation"], ["logits"]),
        in_keys=["logits"],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
    )


def test_reward_to_go_without_critic():
    td = make_batch()
    RewardToGoEstimator(gamma=0.9)(td)
    expected = reward_to_go(td["next", "reward"], td["next", "done"], 0.9)
    torch.testing.assert_close(td["advantage"], expected)
    torch.testing.assert_close(td["value_target"], expected)


def test_full_return_without_critic():
    td = make_batch()
    FullReturnEstimator(gamma=0.9)(td)
    torch.testing.assert_close(td["advantage"], full_return(td["next", "reward"], td["next", "done"], 0.9))
    torch.testing.assert_close(td["value_target"], reward_to_go(td["next", "reward"], td["next", "done"], 0.9))


def test_with_critic_advantage_is_return_minus_value():
    td = make_batch()
    v = critic()
    RewardToGoEstimator(gamma=0.9, value_network=v)(td)
    with torch.no_grad():
        value = v(td.select("observation"))["state_value"]
        next_value = v(td["next"].select("observation"))["state_value"]
    T = td.shape[1]
    ret = n_step_return(td["next", "reward"], next_value, td["next", "done"], td["next", "terminated"], 0.9, T)
    torch.testing.assert_close(td["value_target"], ret)
    torch.testing.assert_close(td["advantage"], ret - value)
    assert not td["advantage"].requires_grad


def test_reward_to_go_with_critic_is_td1():
    td = make_batch()
    v = critic()
    ours = RewardToGoEstimator(gamma=0.95, value_network=v)(td.clone())
    theirs = TD1Estimator(gamma=0.95, value_network=v)(td.clone())
    torch.testing.assert_close(ours["advantage"], theirs["advantage"], atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("n,peer", [(1, TD0Estimator), (100, TD1Estimator)])
def test_n_step_equals_torchrl_td0_td1(n, peer):
    td = make_batch()
    v = critic()
    ours = NStepEstimator(gamma=0.9, n=n, value_network=v)(td.clone())
    theirs = peer(gamma=0.9, value_network=v)(td.clone())
    torch.testing.assert_close(ours["value_target"], theirs["value_target"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(ours["advantage"], theirs["advantage"], atol=1e-5, rtol=1e-5)


def test_n_step_without_network_reads_values():
    td = make_batch()
    td["state_value"] = torch.randn(3, 9, 1)
    td["next", "state_value"] = torch.randn(3, 9, 1)
    NStepEstimator(gamma=0.9, n=3)(td)
    ret = n_step_return(td["next", "reward"], td["next", "state_value"], td["next", "done"], td["next", "terminated"],
                        0.9, 3)
    torch.testing.assert_close(td["advantage"], ret - td["state_value"])
    with pytest.raises(KeyError, match="state_value"):
        NStepEstimator(gamma=0.9, n=3)(make_batch())


def test_done_and_terminated_must_be_bool_and_shaped_like_the_reward():
    td = make_batch()
    bad = td.clone().set(("next", "done"), td["next", "done"].float())
    with pytest.raises(TypeError, match=r"'done'.*must be bool, got torch.float32"):
        RewardToGoEstimator(gamma=0.9)(bad)
    bad = td.clone().set(("next", "terminated"), td["next", "terminated"].float())
    with pytest.raises(TypeError, match=r"'terminated'.*must be bool"):
        FullReturnEstimator(gamma=0.9)(bad)


def test_set_keys_and_bad_input():
    td = make_batch().rename_key_(("next", "reward"), ("next", "r"))
    est = RewardToGoEstimator(gamma=0.9)
    with pytest.raises(KeyError, match="reward"):
        est(td)
    est.set_keys(reward="r", advantage="adv", value_target="vt")
    est(td)
    assert "adv" in td.keys() and "vt" in td.keys()
    with pytest.raises(ValueError, match="gamma"):
        RewardToGoEstimator(gamma=1.5)
    with pytest.raises(ValueError, match="batch_size"):
        RewardToGoEstimator(gamma=0.9)(TensorDict({}, []))


@pytest.mark.parametrize("loss_cls", [A2CLoss, ClipPPOLoss])
@pytest.mark.parametrize("make", ["instance", "class"])
@pytest.mark.parametrize("est_cls", [RewardToGoEstimator, FullReturnEstimator, NStepEstimator])
def test_plugs_into_torchrl_losses(loss_cls, make, est_cls):
    a, v = actor(), critic()
    loss = loss_cls(a, v)
    kwargs = {"gamma": 0.9, **({"n": 3} if est_cls is NStepEstimator else {})}
    if make == "instance":
        loss.make_value_estimator(est_cls(value_network=v, **kwargs))
    else:
        loss.make_value_estimator(est_cls, value_network=v, **kwargs)
    assert isinstance(loss.value_estimator, est_cls)
    td = make_batch()
    out = loss(td)
    total = out["loss_objective"] + out["loss_critic"]
    total.backward()
    assert all(p.grad is not None for p in a.parameters())
    assert all(p.grad is not None for p in v.parameters())
    # the loss consumed our estimator's advantage: precomputing it gives the same objective
    td2 = make_batch()
    est_cls(value_network=v, **kwargs)(td2)
    torch.testing.assert_close(loss(td2)["loss_objective"], loss(make_batch())["loss_objective"])


def test_full_return_with_critic_against_a_loop():
    td = make_batch(B=2, T=10, seed=3)
    v = critic()
    FullReturnEstimator(gamma=0.8, value_network=v)(td)
    with torch.no_grad():
        V = v(td.select("observation"))["state_value"][..., 0]
        Vn = v(td["next"].select("observation"))["state_value"][..., 0]
    r, d, te = td["next", "reward"][..., 0], td["next", "done"][..., 0], td["next", "terminated"][..., 0]
    for b in range(2):
        start = 0
        while start < 10:
            end = start
            while not d[b, end] and end < 9:
                end += 1
            # R(τ) from the episode's (or batch's) first step, bootstrapped unless it terminated
            ret = sum(0.8 ** (k - start) * r[b, k] for k in range(start, end + 1))
            if not te[b, end]:
                ret = ret + 0.8 ** (end - start + 1) * Vn[b, end]
            for t in range(start, end + 1):
                assert abs(td["advantage"][b, t, 0] - (ret - V[b, t])) < 1e-5
            start = end + 1


class _TwoHeads(nn.Module):
    def forward(self, obs):
        return obs.sum(-1, keepdim=True), obs.mean(-1, keepdim=True)


def test_module_output_equals_the_modules_own_call():
    """The direct call (a plain TensorDictModule / ValueOperator: its network on the tensors) gives what the
    module's own call gives, the output picked by key, and leaves the input as it was; a module with a hook
    of its own is called as it is (the hook runs), as is any other module class."""
    from tensordict.nn import TensorDictSequential

    from pg_torchrl.value._base import module_output

    td = make_batch()
    before = td.clone()
    value = critic()
    two = TensorDictModule(_TwoHeads(), ["observation"], ["total", "state_value"])
    seq = TensorDictSequential(value)
    for net, key in ((value, "state_value"), (two, "state_value"), (two, "total"), (seq, "state_value")):
        expected = net(td.select("observation")).get(key)
        assert torch.equal(module_output(net, td, key), expected), (type(net).__name__, key)
    assert (td == before).all() and set(td.keys(True)) == set(before.keys(True))  # nothing written
    calls = []
    value.register_forward_hook(lambda *args: calls.append(1))
    assert torch.equal(module_output(value, td, "state_value"), value(td.select("observation"))["state_value"])
    assert len(calls) == 2  # the hooked module was called as a module both times
