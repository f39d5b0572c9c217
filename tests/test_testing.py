"""pg_torchrl.testing: the tabular MDP against brute force, and every check on a good and a bad case.

The losses here are small self-contained LossModules (a reference loss and one broken variant per property),
so that these tests prove the checks, not our losses (tests/test_contracts.py runs the checks on those).
"""
import itertools
import math
from dataclasses import dataclass

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import LossModule

from pg_torchrl.testing import TabularMDP, assert_unbiased_gradient, check_loss_contract, t_test_p_value
from pg_torchrl.value import FullReturnEstimator, RewardToGoEstimator


# ---- TabularMDP -------------------------------------------------------------------------------------
def tiny_mdp(gamma=0.8):
    transition = torch.tensor([[[0.8, 0.2], [0.3, 0.7]], [[0.6, 0.4], [0.1, 0.9]]])
    reward = torch.tensor([[1.0, -0.5], [0.2, 2.0]])
    return TabularMDP(transition, reward, torch.tensor([0.6, 0.4]), horizon=3, gamma=gamma)


def enumerated_objective(mdp, theta):
    """J(θ) = Σ_τ P(τ; θ) Σₜ γᵗ r(sₜ, aₜ) over all (S·A)^H state-action sequences (and the last next state,
    which carries no reward, summed out); the policy is softmax(θᵀ onehot(s)) as in ``mdp.actor()``."""
    S, A, H = mdp.n_states, mdp.n_actions, mdp.horizon
    pi = torch.softmax(theta.T.double(), -1)  # pi[s, a]: the Linear's logits are W @ onehot(s)
    J = 0.0
    for states in itertools.product(range(S), repeat=H):
        for actions in itertools.product(range(A), repeat=H):
            p = mdp.initial[states[0]]
            for t in range(H):
                p = p * pi[states[t], actions[t]]
                if t + 1 < H:
                    p = p * mdp.transition[states[t], actions[t], states[t + 1]]
            J = J + p * sum(mdp.gamma**t * mdp.reward[states[t], actions[t]] for t in range(H))
    return J


@pytest.mark.parametrize("gamma", [1.0, 0.8])
def test_objective_and_gradient_match_enumeration(gamma):
    mdp = tiny_mdp(gamma)
    actor = mdp.actor(seed=3)
    (weight,) = actor.parameters()
    J = enumerated_objective(mdp, weight)
    (grad,) = torch.autograd.grad(J, weight)
    torch.testing.assert_close(mdp.objective(actor), J.detach(), rtol=1e-6, atol=1e-7)  # float32 logits
    (exact,) = mdp.exact_gradient(actor)
    assert exact.shape == weight.shape and exact.dtype == weight.dtype
    torch.testing.assert_close(exact, grad.float(), rtol=1e-5, atol=1e-6)


def test_objective_of_a_deterministic_chain_by_hand():
    # one state, one action, reward 1: J = Σ_{t<H} γᵗ = 1 + 0.5 + 0.25
    mdp = TabularMDP(torch.ones(1, 1, 1), torch.ones(1, 1), torch.ones(1), horizon=3, gamma=0.5)
    assert float(mdp.objective(mdp.actor()).detach()) == pytest.approx(1.75)


@pytest.mark.parametrize("kwargs, match", [
    (dict(transition=torch.full((2, 2, 3), 1 / 3)), r"\[S, A, S\]"),
    (dict(reward=torch.zeros(2, 3)), "reward must have shape"),
    (dict(initial=torch.tensor([1.0])), "initial must have shape"),
    (dict(transition=torch.tensor([[[0.5, 0.6]], [[1.0, 0.0]]])), r"transition\[s, a\] must sum to 1.*\[0, 0\]"),
    (dict(transition=torch.tensor([[[1.5, -0.5]], [[1.0, 0.0]]])), "negative"),
    (dict(initial=torch.tensor([0.3, 0.3])), "initial must sum to 1"),
    (dict(horizon=0), "horizon"),
    (dict(gamma=1.5), "gamma"),
])
def test_constructor_rejects_bad_inputs(kwargs, match):
    args = dict(transition=torch.full((2, 1, 2), 0.5), reward=torch.zeros(2, 1), initial=torch.tensor([0.5, 0.5]),
                horizon=2, gamma=0.9)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        TabularMDP(**args)


def test_random_mdp_is_valid_and_seeded():
    a, b = TabularMDP.random(5, 3, horizon=4, gamma=0.9, seed=7), TabularMDP.random(5, 3, horizon=4, gamma=0.9, seed=7)
    assert a.transition.shape == (5, 3, 5) and a.reward.shape == (5, 3) and a.initial.shape == (5,)
    assert torch.equal(a.transition, b.transition) and torch.equal(a.reward, b.reward)
    assert not torch.equal(a.reward, TabularMDP.random(5, 3, horizon=4, gamma=0.9, seed=8).reward)


def test_sample_has_torchrl_keys_and_shapes():
    mdp = TabularMDP.random(4, 3, horizon=5, gamma=0.9, seed=0)
    actor = mdp.actor()
    td = mdp.sample(actor, 6, seed=0)
    assert td.batch_size == (6, 5)
    assert td["observation"].shape == (6, 5, 4) and td["action"].shape == (6, 5)
    assert td["action"].dtype == torch.int64 and td["action_log_prob"].shape == (6, 5)
    for key in ("reward", "done", "terminated", "truncated"):
        assert td["next", key].shape == (6, 5, 1), key
    assert td["next", "done"][:, -1].all() and not td["next", "done"][:, :-1].any()
    assert torch.equal(td["next", "terminated"], td["next", "done"]) and not td["next", "truncated"].any()
    # the next observation of step t is the observation of step t + 1, and rewards are r(s, a)
    assert torch.equal(td["next", "observation"][:, :-1], td["observation"][:, 1:])
    s = td["observation"].argmax(-1)
    torch.testing.assert_close(td["next", "reward"].squeeze(-1), mdp.reward[s, td["action"]].float())
    # the stored log-prob is the actor's
    dist = actor.get_dist(td.select("observation"))
    torch.testing.assert_close(td["action_log_prob"], dist.log_prob(td["action"]))


def test_sample_is_seeded_and_leaves_the_global_rng_alone():
    mdp = TabularMDP.random(4, 3, horizon=5, gamma=0.9, seed=0)
    actor = mdp.actor()
    state = torch.get_rng_state()
    a, b = mdp.sample(actor, 8, seed=1), mdp.sample(actor, 8, seed=1)
    assert torch.equal(torch.get_rng_state(), state)
    assert (a == b).all()
    assert not torch.equal(a["action"], mdp.sample(actor, 8, seed=2)["action"])


def test_sampled_returns_average_to_the_objective():
    mdp = TabularMDP.random(4, 3, horizon=5, gamma=0.9, seed=0)
    actor = mdp.actor()
    td = mdp.sample(actor, 20_000, seed=0)
    discount = mdp.gamma ** torch.arange(mdp.horizon, dtype=torch.float64)
    returns = (td["next", "reward"].squeeze(-1).double() * discount).sum(-1)
    se = returns.std() / math.sqrt(len(returns))
    assert abs(float(returns.mean() - mdp.objective(actor).detach())) < 4 * float(se)


def test_critic_writes_state_value():
    mdp = TabularMDP.random(4, 3, horizon=5, gamma=0.9, seed=0)
    out = mdp.critic()(mdp.sample(mdp.actor(), 2, seed=0))
    assert out["state_value"].shape == (2, 5, 1)


def test_t_test_p_values():
    assert t_test_p_value(0.0, 5) == pytest.approx(1.0)
    assert t_test_p_value(2.228139, 10) == pytest.approx(0.05, abs=1e-6)  # the table's t_{0.975, 10}
    assert t_test_p_value(1.959964, 10**7) == pytest.approx(0.05, abs=1e-5)  # → the normal
    t = 3.0  # one dof is Cauchy: P(|T| > t) = 1 − (2/π) atan t
    assert t_test_p_value(t, 1) == pytest.approx(1 - 2 / math.pi * math.atan(t), rel=1e-9)
    assert t_test_p_value(float("inf"), 3) == 0.0


# ---- a reference loss and its broken variants ---------------------------------------------------------
class GoodLoss(LossModule):
    """−mean(log π(a|s)·Â) + mean((V − R)²), shape-checked, keys settable, estimator on a shallow copy."""

    @dataclass
    class _AcceptedKeys:
        advantage: NestedKey = "advantage"
        value_target: NestedKey = "value_target"
        value: NestedKey = "state_value"
        action: NestedKey = "action"

    default_keys = _AcceptedKeys

    def __init__(self, actor, critic=None):
        super().__init__()
        self.actor_network, self.critic_network = actor, critic

    def _forward_value_estimator_keys(self, **kwargs):
        if self._value_estimator is not None:
            self._value_estimator.set_keys(advantage=self.tensor_keys.advantage,
                                           value_target=self.tensor_keys.value_target, value=self.tensor_keys.value)

    def advantage(self, td):
        if td.get(self.tensor_keys.advantage, None) is None:
            td = td.copy()
            self._value_estimator(td)
        adv = td.get(self.tensor_keys.advantage)
        if adv.shape != (*td.batch_size, 1):
            raise ValueError(f"advantage has shape {list(adv.shape)}")
        return td, adv.detach()

    def log_prob(self, td):
        dist = self.actor_network.get_dist(td.select(*self.actor_network.in_keys))
        action = td.get(self.tensor_keys.action)
        if action.shape != dist.batch_shape + dist.event_shape:
            raise ValueError(f"action has shape {list(action.shape)}")
        return dist, dist.log_prob(action).unsqueeze(-1)

    def critic_term(self, td):
        target = td.get(self.tensor_keys.value_target).detach()
        value = self.critic_network(td.select(*self.critic_network.in_keys)).get(self.tensor_keys.value)
        if target.shape != value.shape:
            raise ValueError(f"value_target has shape {list(target.shape)}")
        return (value - target).pow(2).mean()

    def forward(self, td):
        td, adv = self.advantage(td)
        dist, log_prob = self.log_prob(td)
        out = TensorDict({"loss_objective": -(log_prob * adv).mean(), "entropy": dist.entropy().mean().detach()})
        if self.critic_network is not None:
            out["loss_critic"] = self.critic_term(td)
        return out


class MutatesInput(GoodLoss):
    def forward(self, td):
        out = super().forward(td)
        td.get(self.tensor_keys.advantage).mul_(2.0)  # "normalizes" the stored advantage in place
        return out


class AddsToInput(GoodLoss):
    def forward(self, td):
        td.set("log_prob_cache", self.log_prob(td)[1].detach())
        return super().forward(td)


class AttachedDiagnostic(GoodLoss):
    def forward(self, td):
        out = super().forward(td)
        out["entropy"] = self.actor_network.get_dist(td.select(*self.actor_network.in_keys)).entropy().mean()
        return out


class PerTransitionLoss(GoodLoss):
    def forward(self, td):
        td, adv = self.advantage(td)
        return TensorDict({"loss_objective": -(self.log_prob(td)[1] * adv)})  # no mean: [N, 1]


class HardcodedAdvantage(GoodLoss):
    def advantage(self, td):
        adv = td["advantage"]  # ignores tensor_keys.advantage
        if adv.shape != (*td.batch_size, 1):
            raise ValueError(f"advantage has shape {list(adv.shape)}")
        return td, adv.detach()


class CriticOnActorFeatures(GoodLoss):
    """The critic's head adds the actor's logits, not detached: loss_critic trains the actor."""

    def critic_term(self, td):
        target = td.get(self.tensor_keys.value_target).detach()
        logits = self.actor_network.module[0](td.select("observation").copy())["logits"]
        value = self.critic_network(td.select(*self.critic_network.in_keys)).get(self.tensor_keys.value)
        value = value + logits.mean(-1, keepdim=True)
        if target.shape != value.shape:
            raise ValueError(f"value_target has shape {list(target.shape)}")
        return (value - target).pow(2).mean()


class UndetachedAdvantage(GoodLoss):
    def advantage(self, td):
        adv = td.get(self.tensor_keys.advantage)
        if adv.shape != (*td.batch_size, 1):
            raise ValueError(f"advantage has shape {list(adv.shape)}")
        return td, adv  # not detached


class Broadcasting(GoodLoss):
    def advantage(self, td):
        return td, td.get(self.tensor_keys.advantage).detach()  # no shape check: [N] broadcasts to [N, N]


def setting(gamma=0.9, critic=True, flat=True, estimate=True):
    mdp = TabularMDP.random(4, 3, horizon=5, gamma=gamma, seed=0)
    actor = mdp.actor()
    v = mdp.critic() if critic else None
    td = mdp.sample(actor, 4, seed=0)
    if estimate:
        FullReturnEstimator(gamma=gamma, value_network=v)(td)
    return mdp, actor, v, td.reshape(-1) if flat else td


@pytest.mark.parametrize("critic", [False, True])
def test_contract_passes_on_the_reference_loss(critic):
    _, actor, v, td = setting(critic=critic)
    notes = check_loss_contract(GoodLoss(actor, v), td)
    if not critic:
        assert any("no critic" in n for n in notes)


def test_contract_runs_the_estimator_path_and_allows_its_outputs():
    _, actor, v, td = setting(flat=False, estimate=False)
    loss = GoodLoss(actor, v)
    loss.make_value_estimator(FullReturnEstimator(gamma=0.9, value_network=v))
    check_loss_contract(loss, td)


def test_contract_leaves_loss_and_batch_alone():
    _, actor, v, td = setting()
    before, weight = td.clone(), actor.module[0].module.weight.clone()
    with pytest.raises(AssertionError):
        check_loss_contract(MutatesInput(actor, v), td)
    assert (td == before).all() and torch.equal(actor.module[0].module.weight, weight)


@pytest.mark.parametrize("cls, match", [
    (MutatesInput, r"input unchanged: the loss modified 'advantage'"),
    (AddsToInput, r"input unchanged: the loss added 'log_prob_cache'"),
    (AttachedDiagnostic, r"detached diagnostics: 'entropy' requires grad"),
    (PerTransitionLoss, r"finite scalar terms: loss_objective is not a 0-dim"),
    (HardcodedAdvantage, r"keys settable: after set_keys\(advantage='advantage_renamed'\).*raised KeyError"),
    (CriticOnActorFeatures, r"critic gradient isolation: loss_critic sends gradient to the actor's"),
    (UndetachedAdvantage, r"inputs treated as constants: with a advantage that carries gradient, loss_objective"),
    (Broadcasting, r"mis-shaped input raises: advantage of shape \[20\] \(instead of \[20, 1\]\) was accepted"),
])
def test_contract_names_each_violated_property(cls, match):
    _, actor, v, td = setting()
    with pytest.raises(AssertionError, match=match) as err:
        check_loss_contract(cls(actor, v), td)
    # only the broken property (a critic that trains the actor does so with constant inputs too)
    allowed = {"critic gradient isolation", "inputs treated as constants"} if cls is CriticOnActorFeatures else set()
    broken = {line[2:].split(":")[0] for line in str(err.value).splitlines()[1:]}
    assert broken <= {match.split(":")[0]} | allowed, str(err.value)


def test_contract_rejects_a_non_finite_term():
    _, actor, v, td = setting()
    td["value_target"][0] = float("nan")
    with pytest.raises(AssertionError, match="loss_critic = nan is not finite"):
        check_loss_contract(GoodLoss(actor, v), td)


def test_contract_exempts_a_shared_trunk():
    mdp, _, _, _ = setting()
    trunk = nn.Linear(4, 8)
    actor = ProbabilisticActor(TensorDictModule(nn.Sequential(trunk, nn.Tanh(), nn.Linear(8, 3)), ["observation"],
                                                ["logits"]), in_keys=["logits"],
                               distribution_class=torch.distributions.Categorical, return_log_prob=True)
    critic = ValueOperator(nn.Sequential(trunk, nn.Tanh(), nn.Linear(8, 1)), in_keys=["observation"])
    td = mdp.sample(actor, 4, seed=0)
    FullReturnEstimator(gamma=0.9, value_network=critic)(td)
    notes = check_loss_contract(GoodLoss(actor, critic), td.reshape(-1))
    assert any("2 tensors shared by actor and critic are exempt" in n for n in notes)


# ---- assert_unbiased_gradient -----------------------------------------------------------------------
class ScaledAdvantage(FullReturnEstimator):
    """A biased estimator: Â ← 1.5·R(τ), so E[ĝ] = 1.5·∇J."""

    def forward(self, tensordict, **kwargs):
        td = super().forward(tensordict, **kwargs)
        td.set(self.tensor_keys.advantage, 1.5 * td.get(self.tensor_keys.advantage))
        return td


def test_unbiased_estimator_passes():
    mdp = TabularMDP.random(4, 3, horizon=5, gamma=0.9, seed=0)
    actor = mdp.actor()
    loss = GoodLoss(actor).make_value_estimator(FullReturnEstimator(gamma=0.9))
    result = assert_unbiased_gradient(loss, mdp, actor)
    assert len(result.names) == 12 and result.names[0] == "module.0.module.weight[0, 0]"
    assert float(result.p_values.min()) >= result.threshold == pytest.approx(1e-3 / 12)


@pytest.mark.parametrize("estimator", [ScaledAdvantage(gamma=0.9), RewardToGoEstimator(gamma=0.9)])
def test_biased_estimator_fails_naming_the_worst_coordinate(estimator):
    mdp = TabularMDP.random(4, 3, horizon=5, gamma=0.9, seed=0)
    actor = mdp.actor()
    loss = GoodLoss(actor).make_value_estimator(estimator)
    with pytest.raises(AssertionError, match=r"module\.0\.module\.weight\[\d, \d\]: estimate -?[0-9.e-]+ ± "
                                             r"[0-9.e-]+ \(standard error\), exact -?[0-9.e-]+"):
        assert_unbiased_gradient(loss, mdp, actor, batches=50, episodes=1000)


def test_a_gradient_that_never_varies_fails():
    mdp = TabularMDP.random(4, 3, horizon=5, gamma=0.9, seed=0)
    actor = mdp.actor()

    class Detached(GoodLoss):
        def forward(self, td):
            out = super().forward(td)
            out["loss_objective"] = out["loss_objective"].detach().requires_grad_()
            return out

    loss = Detached(actor).make_value_estimator(FullReturnEstimator(gamma=0.9))
    with pytest.raises(AssertionError, match=r"± 0 \(standard error\).*No gradient reached the actor"):
        assert_unbiased_gradient(loss, mdp, actor, batches=3, episodes=10)
