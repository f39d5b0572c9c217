"""pg_torchrl.testing on real losses: ours (dogfood) and TorchRL's, asserting what the checks found.

The TorchRL cases assert the findings written up in docs/testing.md, so a change in TorchRL shows up here.
"""
import warnings

import pytest
import torchrl.objectives as trl
from torchrl.objectives.value import GAE, TD1Estimator

from pg_torchrl.objectives import A2CLoss, PPOClipLoss, ReinforceLoss, TRPOLoss
from pg_torchrl.testing import TabularMDP, assert_unbiased_gradient, check_loss_contract
from pg_torchrl.value import FullReturnEstimator, NStepEstimator, RewardToGoEstimator


def setting(gamma=0.9):
    mdp = TabularMDP.random(4, 3, horizon=5, gamma=gamma, seed=0)
    return mdp, mdp.actor(), mdp.critic()


def estimated_batch(mdp, actor, critic, *, flat=True):
    """A batch with the estimator's outputs, as an update rule sees it: flat [N] (minibatches are)."""
    td = mdp.sample(actor, 4, seed=0)
    FullReturnEstimator(gamma=mdp.gamma, value_network=critic)(td)
    return td.reshape(-1) if flat else td


# ---- our losses keep the contract ------------------------------------------------------------------
OUR_LOSSES = {
    "reinforce": lambda a, v: ReinforceLoss(a),
    "reinforce+critic": lambda a, v: ReinforceLoss(a, v),
    "a2c": lambda a, v: A2CLoss(a, v),
    "trpo": lambda a, v: TRPOLoss(a, v),
    "ppo": lambda a, v: PPOClipLoss(a, v),
    "ppo+clip_value": lambda a, v: PPOClipLoss(a, v, clip_value=0.2),
}


@pytest.mark.parametrize("name", OUR_LOSSES)
def test_our_loss_keeps_the_contract(name):
    mdp, actor, critic = setting()
    check_loss_contract(OUR_LOSSES[name](actor, critic), estimated_batch(mdp, actor, critic))


@pytest.mark.parametrize("name", OUR_LOSSES)
def test_our_loss_keeps_the_contract_when_its_estimator_runs(name):
    mdp, actor, critic = setting()
    loss = OUR_LOSSES[name](actor, critic)
    v = None if name == "reinforce" else critic
    loss.make_value_estimator(FullReturnEstimator(gamma=mdp.gamma, value_network=v))
    check_loss_contract(loss, mdp.sample(actor, 4, seed=0))  # [E, H], no advantage: the loss estimates it


# ---- our estimators: unbiased where the mathematics says so, rejected where it does not ----------------
def our_estimator(name, gamma, critic):
    return {
        "full_return": lambda: FullReturnEstimator(gamma=gamma),
        "full_return+critic": lambda: FullReturnEstimator(gamma=gamma, value_network=critic),
        "reward_to_go": lambda: RewardToGoEstimator(gamma=gamma),
        "reward_to_go+critic": lambda: RewardToGoEstimator(gamma=gamma, value_network=critic),
        "n_step_T+critic": lambda: NStepEstimator(gamma=gamma, n=5, value_network=critic),  # n ≥ H: TD(1)
        "n_step_2+critic": lambda: NStepEstimator(gamma=gamma, n=2, value_network=critic),
    }[name]()


@pytest.mark.parametrize("estimator, gamma, loss", [
    ("full_return", 0.9, "reinforce"),
    ("full_return", 1.0, "reinforce"),
    ("full_return+critic", 0.9, "a2c"),
    ("reward_to_go", 1.0, "reinforce"),
    ("reward_to_go+critic", 1.0, "reinforce+critic"),
    ("n_step_T+critic", 1.0, "a2c"),
    ("full_return+critic", 0.9, "ppo"),  # at θ = θ_old the clipped surrogate's gradient is the score function's
    ("full_return+critic", 0.9, "trpo"),
])
def test_unbiased(estimator, gamma, loss):
    mdp, actor, critic = setting(gamma)
    l = OUR_LOSSES[loss](actor, critic).make_value_estimator(our_estimator(estimator, gamma, critic))
    assert_unbiased_gradient(l, mdp, actor)


@pytest.mark.parametrize("estimator, gamma", [
    ("reward_to_go", 0.9),  # drops the γᵗ weight (docs/architecture.md): not ∇J for γ < 1
    ("reward_to_go+critic", 0.9),
    ("n_step_2+critic", 1.0),  # bootstraps from an arbitrary critic
])
def test_biased_estimators_are_rejected(estimator, gamma):
    mdp, actor, critic = setting(gamma)
    loss = ReinforceLoss(actor, critic if "+critic" in estimator else None)
    loss.make_value_estimator(our_estimator(estimator, gamma, critic))
    with pytest.raises(AssertionError, match="differs from the exact ∇J"):
        assert_unbiased_gradient(loss, mdp, actor)


# ---- TorchRL's losses --------------------------------------------------------------------------------
TORCHRL_LOSSES = {
    "ReinforceLoss": trl.ReinforceLoss,
    "A2CLoss": trl.A2CLoss,
    "ClipPPOLoss": trl.ClipPPOLoss,
    "KLPENPPOLoss": trl.KLPENPPOLoss,
}
# what check_loss_contract finds on a flat batch with the estimator's outputs (docs/testing.md, "TorchRL")
SILENT_ACTION = "mis-shaped input raises: action with an extra trailing dim ([20, 1] instead of [20])"
SILENT_ADV_N = "mis-shaped input raises: advantage of shape [20] (instead of [20, 1])"
SILENT_ADV_2 = "mis-shaped input raises: advantage of shape [20, 2] (instead of [20, 1])"
ADV_NOT_DETACHED = "inputs treated as constants: with a advantage that carries gradient, loss_objective"
TARGET_NOT_DETACHED = "inputs treated as constants: with a value_target that carries gradient, loss_"
FINDINGS = {
    "ReinforceLoss": {SILENT_ACTION, SILENT_ADV_N, SILENT_ADV_2, TARGET_NOT_DETACHED},
    "A2CLoss": {SILENT_ACTION, SILENT_ADV_N, SILENT_ADV_2, ADV_NOT_DETACHED, TARGET_NOT_DETACHED},
    "ClipPPOLoss": {SILENT_ACTION, SILENT_ADV_2, ADV_NOT_DETACHED, TARGET_NOT_DETACHED},
    "KLPENPPOLoss": {SILENT_ACTION, SILENT_ADV_2, ADV_NOT_DETACHED, TARGET_NOT_DETACHED},
}


@pytest.mark.parametrize("name", TORCHRL_LOSSES)
def test_torchrl_loss_contract_findings(name):
    mdp, actor, critic = setting(1.0)
    td = mdp.sample(actor, 4, seed=0)
    GAE(gamma=1.0, lmbda=1.0, value_network=critic, vectorized=True)(td)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        loss = TORCHRL_LOSSES[name](actor, critic)
    with pytest.raises(AssertionError) as err:
        check_loss_contract(loss, td.reshape(-1))
    lines = str(err.value).splitlines()[1:]
    found = {f for f in FINDINGS[name] if any(line[2:].startswith(f) for line in lines)}
    assert found == FINDINGS[name], str(err.value)
    assert len(lines) == len(FINDINGS[name]), str(err.value)  # nothing else: input unchanged, keys settable, ...


@pytest.mark.parametrize("name", TORCHRL_LOSSES)
def test_torchrl_loss_keeps_the_contract_when_its_estimator_runs(name):
    # no advantage in the batch: the loss runs its GAE; the input keeps its entries (ReinforceLoss adds the
    # estimator's outputs, which the contract allows) and every key present is settable
    mdp, actor, critic = setting(1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        loss = TORCHRL_LOSSES[name](actor, critic)
    loss.make_value_estimator(GAE(gamma=1.0, lmbda=1.0, value_network=critic, vectorized=True))
    notes = check_loss_contract(loss, mdp.sample(actor, 4, seed=0))
    wrote = any("wrote the estimator output 'advantage' into its input" in n for n in notes)
    assert wrote == (name == "ReinforceLoss"), notes


def torchrl_estimator(name, gamma, critic):
    if name == "TD1":
        return TD1Estimator(gamma=gamma, value_network=critic)
    return GAE(gamma=gamma, lmbda=1.0, value_network=critic, vectorized=True)


@pytest.mark.parametrize("loss", ["ReinforceLoss", "A2CLoss"])
@pytest.mark.parametrize("estimator", ["TD1", "GAE"])
def test_torchrl_estimators_unbiased_at_gamma_one(loss, estimator):
    mdp, actor, critic = setting(1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        l = TORCHRL_LOSSES[loss](actor, critic)
    l.make_value_estimator(torchrl_estimator(estimator, 1.0, critic))
    assert_unbiased_gradient(l, mdp, actor)


@pytest.mark.parametrize("estimator", ["TD1", "GAE"])
def test_torchrl_estimators_are_reward_to_go_below_gamma_one(estimator):
    # TD(1) and GAE(λ=1) advantages are Gₜ − V(sₜ): the reward-to-go form, biased for J when γ < 1
    mdp, actor, critic = setting(0.9)
    l = trl.A2CLoss(actor, critic)
    l.make_value_estimator(torchrl_estimator(estimator, 0.9, critic))
    with pytest.raises(AssertionError, match="differs from the exact ∇J"):
        assert_unbiased_gradient(l, mdp, actor)
