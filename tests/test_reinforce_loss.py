"""ReinforceLoss: closed-form gradients, the exact policy gradient of a small MDP, contracts."""
import itertools

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torch.distributions import Categorical, Normal, OneHotCategorical
from torchrl.modules import IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator

from conftest import logits_actor

from pg_torchrl.objectives import ReinforceLoss
from pg_torchrl.value import FullReturnEstimator, RewardToGoEstimator


def test_gradient_matches_softmax_closed_form():
    torch.manual_seed(0)
    N, A = 7, 3
    logits = torch.randn(N, A, requires_grad=True)
    action = torch.randint(A, (N,))
    adv = torch.randn(N, 1)
    loss = ReinforceLoss(logits_actor("observation"))
    out = loss(TensorDict({"observation": logits, "action": action, "advantage": adv}, [N]))
    out["loss_objective"].backward()
    # ∂L/∂logits = −(onehot(a) − softmax(logits))·Â/N
    expected = -(nn.functional.one_hot(action, A) - logits.detach().softmax(-1)) * adv / N
    torch.testing.assert_close(logits.grad, expected)


def test_gradient_one_hot_categorical_equals_categorical():
    torch.manual_seed(0)
    logits = torch.randn(5, 4)
    action = torch.randint(4, (5,))
    adv = torch.randn(5, 1)
    grads = []
    for dist, act in [(Categorical, action), (OneHotCategorical, nn.functional.one_hot(action, 4))]:
        x = logits.clone().requires_grad_()
        ReinforceLoss(logits_actor("observation", dist))(
            TensorDict({"observation": x, "action": act, "advantage": adv}, [5])
        )["loss_objective"].backward()
        grads.append(x.grad)
    torch.testing.assert_close(grads[0], grads[1])


class LocScale(nn.Module):
    def __init__(self, dim):
        super().__init__()
        self.log_std = nn.Parameter(torch.full((dim,), -0.3))

    def forward(self, obs):
        return obs, self.log_std.exp().expand_as(obs)


def gaussian_actor(dist_class, **kwargs):
    return ProbabilisticActor(
        TensorDictModule(LocScale(2), ["observation"], ["loc", "scale"]),
        in_keys=["loc", "scale"], distribution_class=dist_class, distribution_kwargs=kwargs, return_log_prob=True,
    )


def test_gaussian_gradient_closed_form():
    torch.manual_seed(0)
    N = 6
    mu = torch.randn(N, 2, requires_grad=True)
    action = torch.randn(N, 2)
    adv = torch.randn(N, 1)
    act = gaussian_actor(IndependentNormal, tanh_loc=False)
    out = ReinforceLoss(act)(TensorDict({"observation": mu, "action": action, "advantage": adv}, [N]))
    out["loss_objective"].backward()
    sigma = act.module[0].module.log_std.exp().detach()
    # ∂/∂μ log N(a; μ, σ²) = (a − μ)/σ²
    torch.testing.assert_close(mu.grad, -(action - mu.detach()) / sigma**2 * adv / N)


def test_plain_normal_sums_over_action_dims():
    torch.manual_seed(0)
    mu = torch.randn(4, 2)
    action, adv = torch.randn(4, 2), torch.randn(4, 1)
    vals = []
    for cls, kw in [(Normal, {}), (IndependentNormal, {"tanh_loc": False})]:
        vals.append(ReinforceLoss(gaussian_actor(cls, **kw))(
            TensorDict({"observation": mu, "action": action, "advantage": adv}, [4]))["loss_objective"])
    torch.testing.assert_close(vals[0], vals[1])


def test_tanh_normal_runs_with_entropy_estimate():
    torch.manual_seed(0)
    act = gaussian_actor(TanhNormal, low=-2.0, high=2.0, tanh_loc=False)
    mu = torch.randn(8, 2)
    action = torch.rand(8, 2) * 3.8 - 1.9
    loss = ReinforceLoss(act, entropy_coeff=0.01)
    out = loss(TensorDict({"observation": mu, "action": action, "advantage": torch.randn(8, 1)}, [8]))
    (out["loss_objective"] + out["loss_entropy"]).backward()
    assert torch.isfinite(act.module[0].module.log_std.grad).all()
    assert torch.isfinite(out["entropy"])


def test_entropy_term_is_mean_entropy_and_off_by_default():
    torch.manual_seed(0)
    logits = torch.randn(5, 3)
    td = TensorDict({"observation": logits, "action": torch.randint(3, (5,)), "advantage": torch.randn(5, 1)}, [5])
    assert "loss_entropy" not in ReinforceLoss(logits_actor("observation"))(td).keys()
    out = ReinforceLoss(logits_actor("observation"), entropy_coeff=0.1)(td)
    torch.testing.assert_close(out["loss_entropy"], -0.1 * Categorical(logits=logits).entropy().mean())


# ---- the exact policy gradient of a small MDP ------------------------------------------------------
# Two states, two actions, horizon 3, stochastic transitions, start in state 0. ∇J comes from
# pg_torchrl.testing.TabularMDP (dynamic programming, itself checked against enumeration in
# tests/test_testing.py); E[ĝ] = Σ_τ P(τ) ĝ(τ) is enumerated exactly over all 32 trajectories.
P_NEXT = torch.tensor([[[0.8, 0.2], [0.3, 0.7]], [[0.6, 0.4], [0.1, 0.9]]])  # P[s, a, s']
REWARD = torch.tensor([[1.0, -0.5], [0.2, 2.0]])  # r(s, a)
H = 3


def trajectories():
    for actions in itertools.product([0, 1], repeat=H):
        for nexts in itertools.product([0, 1], repeat=H - 1):
            yield [0, *nexts], list(actions)


def exact_and_expected_gradient(estimator, gamma, critic=None):
    from pg_torchrl.testing import TabularMDP

    mdp = TabularMDP(P_NEXT, REWARD, torch.tensor([1.0, 0.0]), horizon=H, gamma=gamma)
    act = mdp.actor(seed=0, scale=0.5)
    (theta,) = act.parameters()
    (grad_J,) = mdp.exact_gradient(act)
    loss = ReinforceLoss(act, critic)
    pi = torch.softmax(theta.detach().T, -1)  # pi[s, a] (Linear: logits = W @ onehot(s))
    expected = torch.zeros_like(theta)
    for states, actions in trajectories():
        p = 1.0  # P(τ)
        for t in range(H):
            p *= pi[states[t], actions[t]].item()
            if t + 1 < H:
                p *= P_NEXT[states[t], actions[t], states[t + 1]].item()
        obs = nn.functional.one_hot(torch.tensor(states), 2).float()
        next_obs = nn.functional.one_hot(torch.tensor(states[1:] + [0]), 2).float()
        done = torch.tensor([False] * (H - 1) + [True]).reshape(1, H, 1)
        td = TensorDict({
            "observation": obs[None], "action": torch.tensor(actions)[None],
            "next": {"observation": next_obs[None], "done": done, "terminated": done.clone(),
                     "reward": torch.stack([REWARD[s, a] for s, a in zip(states, actions)]).reshape(1, H, 1)},
        }, [1, H])
        estimator(td)
        out = loss(td.reshape(-1))
        (g,) = torch.autograd.grad(out["loss_objective"], theta)
        expected += p * (-g * H)  # the loss is a mean over the H transitions of the episode
    return grad_J, expected


@pytest.mark.parametrize("gamma", [1.0, 0.7])
def test_full_return_is_unbiased(gamma):
    grad_J, expected = exact_and_expected_gradient(FullReturnEstimator(gamma=gamma), gamma)
    torch.testing.assert_close(expected, grad_J, atol=1e-5, rtol=1e-5)


def test_reward_to_go_is_unbiased_at_gamma_one():
    grad_J, expected = exact_and_expected_gradient(RewardToGoEstimator(gamma=1.0), 1.0)
    torch.testing.assert_close(expected, grad_J, atol=1e-5, rtol=1e-5)


def test_reward_to_go_is_biased_for_gamma_below_one():
    # Σₜ ∇log π Gₜ drops the γᵗ weight: not the gradient of the discounted objective (docs/architecture.md)
    grad_J, expected = exact_and_expected_gradient(RewardToGoEstimator(gamma=0.7), 0.7)
    assert (expected - grad_J).abs().max() > 1e-2


def test_baseline_keeps_the_gradient_unbiased():
    torch.manual_seed(3)
    v = ValueOperator(nn.Linear(2, 1), in_keys=["observation"])  # an arbitrary baseline b(s)
    grad_J, expected = exact_and_expected_gradient(RewardToGoEstimator(gamma=1.0, value_network=v), 1.0)
    torch.testing.assert_close(expected, grad_J, atol=1e-5, rtol=1e-5)


# ---- contracts ------------------------------------------------------------------------------------
def batch(N=6):
    torch.manual_seed(0)
    return TensorDict({
        "observation": torch.randn(N, 4), "action": torch.randint(2, (N,)),
        "advantage": torch.randn(N, 1), "value_target": torch.randn(N, 1),
    }, [N])


def linear_actor():
    return ProbabilisticActor(TensorDictModule(nn.Linear(4, 2), ["observation"], ["logits"]), in_keys=["logits"],
                              distribution_class=Categorical, return_log_prob=True)


def test_critic_gradient_reaches_only_the_critic():
    a, v = linear_actor(), ValueOperator(nn.Linear(4, 1), in_keys=["observation"])
    td = batch()
    # inputs that carry gradient: the loss must treat the advantage and the target as constants
    td["advantage"] = v(td.select("observation").clone())["state_value"]
    td["value_target"] = a.module[0](td.select("observation").clone())["logits"][:, :1]
    out = ReinforceLoss(a, v)(td)
    out["loss_critic"].backward()
    assert all(p.grad is None for p in a.parameters())
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in v.parameters())
    a.zero_grad(), v.zero_grad()
    out = ReinforceLoss(a, v)(td)
    out["loss_objective"].backward()
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in v.parameters())


def test_critic_loss_closed_form():
    v = ValueOperator(nn.Linear(4, 1), in_keys=["observation"])
    td = batch()
    out = ReinforceLoss(linear_actor(), v, critic_coeff=0.5)(td)
    value = v(td.clone())["state_value"]
    torch.testing.assert_close(out["loss_critic"], 0.5 * (value - td["value_target"]).pow(2).mean())


def test_input_is_not_modified():
    td = batch()
    before = td.clone()
    ReinforceLoss(linear_actor(), ValueOperator(nn.Linear(4, 1), in_keys=["observation"]))(td)
    assert set(td.keys(True, True)) == set(before.keys(True, True))
    assert (td == before).all()


def test_input_not_modified_when_estimator_runs():
    td = TensorDict({
        "observation": torch.randn(2, 5, 4), "action": torch.randint(2, (2, 5)),
        "next": {"observation": torch.randn(2, 5, 4), "reward": torch.randn(2, 5, 1),
                 "done": torch.zeros(2, 5, 1, dtype=torch.bool), "terminated": torch.zeros(2, 5, 1, dtype=torch.bool)},
    }, [2, 5])
    keys = set(td.keys(True, True))
    loss = ReinforceLoss(linear_actor()).make_value_estimator(RewardToGoEstimator(gamma=0.9))
    out = loss(td)
    assert set(td.keys(True, True)) == keys
    assert torch.isfinite(out["loss_objective"])


def test_missing_advantage_names_what_to_call():
    td = batch().exclude("advantage")
    with pytest.raises(KeyError, match="make_value_estimator"):
        ReinforceLoss(linear_actor())(td)


def test_every_key_is_settable():
    td = batch()
    renamed = TensorDict({"obs_in": td["observation"], "act": td["action"], "adv": td["advantage"],
                          "vt": td["value_target"]}, [6])
    a = ProbabilisticActor(TensorDictModule(nn.Linear(4, 2), ["obs_in"], ["logits"]), in_keys=["logits"],
                           distribution_class=Categorical, return_log_prob=True)
    v = ValueOperator(nn.Linear(4, 1), in_keys=["obs_in"], out_keys=["v"])
    loss = ReinforceLoss(a, v)
    loss.set_keys(action="act", advantage="adv", value_target="vt", value="v")
    out = loss(renamed)
    assert {"loss_objective", "loss_critic"} <= set(out.keys())
    for key in loss._AcceptedKeys.__dataclass_fields__:
        loss.set_keys(**{key: f"custom_{key}"})
        assert getattr(loss.tensor_keys, key) == f"custom_{key}"
    with pytest.raises(ValueError, match="not an accepted"):
        loss.set_keys(bogus="x")


def test_keys_forward_to_the_estimator():
    loss = ReinforceLoss(linear_actor()).make_value_estimator(RewardToGoEstimator(gamma=0.9))
    loss.set_keys(advantage="adv", reward="r")
    assert loss.value_estimator.tensor_keys.advantage == "adv"
    assert loss.value_estimator.tensor_keys.reward == "r"


def test_bad_constructor_arguments():
    with pytest.raises(TypeError, match="get_dist"):
        ReinforceLoss(nn.Linear(2, 2))
    with pytest.raises(ValueError, match="loss_critic_type"):
        ReinforceLoss(linear_actor(), loss_critic_type="l3")
    with pytest.raises(ValueError, match="entropy_coeff"):
        ReinforceLoss(linear_actor(), entropy_coeff=-1.0)
    with pytest.raises(TypeError):
        ReinforceLoss(linear_actor(), entropy_coef=0.1)  # TorchRL's spelling only


def test_make_value_estimator_accepts_torchrl_enum_and_warns_on_missing_critic():
    from torchrl.objectives.utils import ValueEstimators
    from torchrl.objectives.value import GAE

    v = ValueOperator(nn.Linear(4, 1), in_keys=["observation"])
    loss = ReinforceLoss(linear_actor(), v).make_value_estimator(ValueEstimators.GAE, gamma=0.9, lmbda=0.8)
    assert isinstance(loss.value_estimator, GAE) and loss.value_estimator.value_network is v
    with pytest.warns(UserWarning, match="no value_network"):
        ReinforceLoss(linear_actor(), v).make_value_estimator(RewardToGoEstimator(gamma=0.9))
    with pytest.raises(TypeError, match="ValueEstimatorBase"):
        ReinforceLoss(linear_actor()).make_value_estimator("gae")


def test_a_mask_entry_is_not_filtered_callers_index_the_batch():
    td = batch(6)
    mask = torch.tensor([True, False, True, True, False, True])
    loss = ReinforceLoss(linear_actor())
    with_mask = loss(td.clone().set("mask", mask))["loss_objective"]
    torch.testing.assert_close(with_mask, loss(td)["loss_objective"])
    assert not torch.allclose(with_mask, loss(td[mask])["loss_objective"])


def test_normalize_advantage_standardizes_over_the_input():
    td = batch(6)
    adv = td["advantage"]
    act = linear_actor()
    standardized = td.clone().set("advantage", (adv - adv.mean()) / adv.std())
    torch.testing.assert_close(ReinforceLoss(act, normalize_advantage=True)(td)["loss_objective"],
                               ReinforceLoss(act)(standardized)["loss_objective"])
