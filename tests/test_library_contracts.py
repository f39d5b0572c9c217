"""The library's own contracts: every loss has TorchRL's default value estimator and uses a batch's own
advantages as they are; an update sets a loss's hyperparameter through one method of the loss; one γ check;
one ``clip_actions`` default; every constructor range-checks its arguments with a ValueError naming them."""
import copy
import math
import re

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torch.distributions import Categorical
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives.utils import ValueEstimators
from torchrl.objectives.value import GAE

from pg_torchrl._defaults import default_of
from pg_torchrl.data import FinishedEpisodes
from pg_torchrl.envs import (EnvpoolEnv, PotentialShaping, RewardNormalization, RunningObsNorm, VectorGymEnv,
                             add_run_transforms, make_env, make_vector_env)
from pg_torchrl.envs.vector import CLIP_ACTIONS
from pg_torchrl.models import GSDEHead, make_actor, make_actor_critic, make_critic, orthogonal_init_
from pg_torchrl.objectives import A2CLoss, KLPenaltyLoss, PPOClipLoss, ReinforceLoss, TRPOLoss
from pg_torchrl.updates import KLPenaltyUpdate, PPOUpdate, ScoreFunctionUpdate, TRPOUpdate, linear_schedule
from pg_torchrl.value import FullReturnEstimator, NStepEstimator, RewardToGoEstimator


def actor_critic(seed=0):
    torch.manual_seed(seed)
    actor = ProbabilisticActor(TensorDictModule(nn.Linear(4, 2), ["observation"], ["logits"]), in_keys=["logits"],
                               distribution_class=Categorical, return_log_prob=True)
    return actor, ValueOperator(nn.Linear(4, 1), in_keys=["observation"])


def rollout(actor, envs=4, steps=16, seed=1):
    """A collector-like [envs, steps] batch: the actor's action, log-prob and logits, with episode ends
    (terminations and truncations) inside the rows."""
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(envs, steps + 1, 4, generator=g)
    terminated = torch.rand(envs, steps, 1, generator=g) < 0.1
    truncated = ~terminated & (torch.rand(envs, steps, 1, generator=g) < 0.05)
    td = TensorDict({"observation": obs[:, :-1],
                     "next": {"observation": obs[:, 1:], "reward": torch.rand(envs, steps, 1, generator=g),
                              "terminated": terminated, "truncated": truncated, "done": terminated | truncated}},
                    [envs, steps])
    with torch.no_grad():
        torch.manual_seed(seed)
        return actor(td)


LOSSES = {
    "reinforce": lambda a, c: ReinforceLoss(a),
    "reinforce_baseline": lambda a, c: ReinforceLoss(a, c),
    "a2c": lambda a, c: A2CLoss(a, c),
    "trpo": lambda a, c: TRPOLoss(a, c),
    "ppo": lambda a, c: PPOClipLoss(a, c),
    "ppo_kl": lambda a, c: KLPenaltyLoss(a, c),
}


# ---- 1. TorchRL's estimator convention -----------------------------------------------------------------

@pytest.mark.parametrize("name", LOSSES)
def test_every_loss_has_torchrls_default_estimator(name):
    actor, critic = actor_critic()
    loss = LOSSES[name](actor, critic)
    est = loss.value_estimator
    if loss.critic_network is None:  # critic-free: the reward-to-go (GAE has no V to bootstrap from)
        assert type(est) is RewardToGoEstimator and est.value_network is None
        assert float(est.gamma) == 0.99
    else:
        assert type(est) is GAE and est.value_network is critic
        assert float(est.gamma) == pytest.approx(0.99) and float(est.lmbda) == pytest.approx(0.95)


@pytest.mark.parametrize("name", LOSSES)
def test_a_batch_without_advantage_gets_the_default_estimate_and_is_not_modified(name):
    actor, critic = actor_critic()
    loss = LOSSES[name](actor, critic)
    batch = rollout(actor)
    keys = set(batch.keys(True, True))
    explicit = (GAE(gamma=0.99, lmbda=0.95, value_network=critic, vectorized=True)
                if loss.critic_network is not None else RewardToGoEstimator(gamma=0.99))
    estimated = explicit(batch.clone())
    got, want = loss(batch), loss(estimated)
    assert set(batch.keys(True, True)) == keys
    for key in want.keys():
        torch.testing.assert_close(got[key], want[key], rtol=0, atol=0)


def test_ppo_update_constructs_without_an_estimator_and_trains_on_the_batchs_own_advantages():
    """PPOUpdate(PPOClipLoss(actor, critic), optim) on a batch whose advantages the test computed equals
    the update given that estimator explicitly, on the batch without them."""
    actor, critic = actor_critic()
    batch = rollout(actor)
    own = GAE(gamma=0.9, lmbda=0.8, value_network=critic, vectorized=True)(batch.clone())
    own_advantage = own["advantage"].clone()

    def run(with_own: bool):
        a, c = copy.deepcopy(actor), copy.deepcopy(critic)
        loss = PPOClipLoss(a, c)
        kwargs = {} if with_own else {"estimator": GAE(gamma=0.9, lmbda=0.8, value_network=c, vectorized=True)}
        update = PPOUpdate(loss, torch.optim.Adam(loss.parameters(), lr=1e-2), epochs=3, num_minibatches=4, **kwargs)
        torch.manual_seed(0)  # the minibatch order
        logs = update(own.clone() if with_own else batch.clone())
        return logs, [p.detach().clone() for p in loss.parameters()]

    (logs_own, params_own), (logs_explicit, params_explicit) = run(True), run(False)
    assert logs_own == logs_explicit
    for p, q in zip(params_own, params_explicit):
        torch.testing.assert_close(p, q, rtol=0, atol=0)
    assert any(not torch.equal(p, q) for p, q in zip(params_own, actor_critic()[0].parameters()))
    torch.testing.assert_close(own["advantage"], own_advantage)


def test_recompute_advantage_reestimates_even_a_batch_with_its_own():
    actor, critic = actor_critic()
    loss = PPOClipLoss(actor, critic)
    batch = GAE(gamma=0.9, lmbda=0.8, value_network=critic, vectorized=True)(rollout(actor))
    stale = batch["advantage"].clone()
    PPOUpdate(loss, torch.optim.Adam(loss.parameters(), lr=1e-2), epochs=2, num_minibatches=2,
              recompute_advantage=True)(batch)
    assert not torch.allclose(batch["advantage"], stale)  # the default GAE (γ 0.99, λ 0.95) wrote it


def test_score_function_and_trpo_updates_construct_without_an_estimator():
    actor, critic = actor_critic()
    loss = ReinforceLoss(actor)
    update = ScoreFunctionUpdate(loss, torch.optim.Adam(actor.parameters(), lr=1e-2), episodes=FinishedEpisodes())
    logs = update(rollout(actor))
    assert logs["train/transitions"] > 0 and math.isfinite(logs["train/loss_objective"])
    trpo = TRPOUpdate(TRPOLoss(actor, critic), torch.optim.Adam(critic.parameters(), lr=1e-3))
    assert trpo.estimator is trpo.loss.value_estimator and isinstance(trpo.estimator, GAE)
    logs = trpo(rollout(actor))
    assert math.isfinite(logs["trpo/kl"])


# ---- 2. one method for a scheduled hyperparameter ------------------------------------------------------

def test_ppo_update_anneals_clip_epsilon_through_the_loss_method():
    actor, critic = actor_critic()
    loss = PPOClipLoss(actor, critic, clip_epsilon=0.3)
    with pytest.raises(AttributeError):
        loss.clip_epsilon = 0.1  # no attribute writes: set_clip_epsilon is the one way
    update = PPOUpdate(loss, torch.optim.Adam(loss.parameters(), lr=1e-3), epochs=1, num_minibatches=2,
                       clip_epsilon=lambda i: 0.1 * (i + 1))
    logs = update(rollout(actor))
    assert loss.clip_epsilon == pytest.approx(0.1) and logs["ppo/clip_epsilon"] == pytest.approx(0.1)
    update(rollout(actor, seed=2))
    assert loss.clip_epsilon == pytest.approx(0.2)
    fresh = PPOClipLoss(actor, critic)
    restored = PPOUpdate(fresh, torch.optim.Adam(fresh.parameters(), lr=1e-3))
    restored.load_state_dict(update.state_dict())
    assert fresh.clip_epsilon == pytest.approx(0.2)
    with pytest.raises(ValueError, match=r"clip_epsilon must be .*got 1\.5"):
        loss.set_clip_epsilon(1.5)


def test_kl_penalty_update_adapts_beta_through_the_loss_method():
    actor, critic = actor_critic()
    loss = KLPenaltyLoss(actor, critic, beta=1.0)
    with pytest.raises(AttributeError):
        loss.beta = 2.0
    update = KLPenaltyUpdate(loss, torch.optim.SGD(loss.parameters(), lr=1.0), target_kl=1e-9, epochs=1,
                             num_minibatches=1)
    update(rollout(actor))  # any step moves the KL past 1.5 · 1e-9: β doubles
    assert loss.beta == 2.0
    with pytest.raises(ValueError, match=r"beta must be .*got -1"):
        loss.set_beta(-1)


def test_clip_epsilon_on_an_update_of_a_loss_without_one_is_refused():
    actor, critic = actor_critic()
    loss = KLPenaltyLoss(actor, critic)
    with pytest.raises(ValueError, match="clip_epsilon.*KLPenaltyLoss"):
        PPOUpdate(loss, torch.optim.Adam(loss.parameters()), clip_epsilon=0.2)


# ---- 3. one γ check, one clip_actions default -----------------------------------------------------------

GAMMA_TAKERS = {
    "RewardToGoEstimator": lambda g: RewardToGoEstimator(gamma=g),
    "FullReturnEstimator": lambda g: FullReturnEstimator(gamma=g),
    "NStepEstimator": lambda g: NStepEstimator(gamma=g, n=2),
    "RewardNormalization": lambda g: RewardNormalization(gamma=g, num_envs=2),
    "PotentialShaping": lambda g: PotentialShaping(lambda obs: obs[..., :1], gamma=g),
    "make_value_estimator(GAE)": lambda g: ReinforceLoss(actor_critic()[0], actor_critic()[1]).make_value_estimator(
        ValueEstimators.GAE, gamma=g),
    "make_value_estimator(TD0Estimator)": lambda g: A2CLoss(*actor_critic()).make_value_estimator(
        ValueEstimators.TD0, gamma=g),
}


@pytest.mark.parametrize("name", GAMMA_TAKERS)
@pytest.mark.parametrize("gamma", [1.5, -0.1, float("nan")])
def test_every_constructor_that_takes_gamma_checks_it_the_same_way(name, gamma):
    with pytest.raises(ValueError, match=rf"^gamma must lie in \[0, 1\], got {gamma}$"):
        GAMMA_TAKERS[name](gamma)


def test_one_clip_actions_default():
    defaults = {"VectorGymEnv": default_of(VectorGymEnv.__init__, "clip_actions"), "make_env": default_of(make_env, "clip_actions"),
                "add_run_transforms": default_of(add_run_transforms, "clip_actions"),
                "EnvpoolEnv": EnvpoolEnv.clip_actions}
    assert set(defaults.values()) == {CLIP_ACTIONS}, defaults


# ---- 3. range checks -------------------------------------------------------------------------------------

def _ppo_update(**kwargs):
    loss = PPOClipLoss(*actor_critic())
    return PPOUpdate(loss, torch.optim.Adam(loss.parameters()), **kwargs)


def _trpo_update(**kwargs):
    actor, critic = actor_critic()
    return TRPOUpdate(TRPOLoss(actor, critic), torch.optim.Adam(critic.parameters()), **kwargs)


def _score_update(**kwargs):
    loss = ReinforceLoss(actor_critic()[0])
    return ScoreFunctionUpdate(loss, torch.optim.Adam(loss.parameters()), **kwargs)


def _kl_update(**kwargs):
    loss = KLPenaltyLoss(*actor_critic())
    return KLPenaltyUpdate(loss, torch.optim.Adam(loss.parameters()), **kwargs)


def _loss(cls, **kwargs):
    return cls(*actor_critic(), **kwargs)


_ENV = {}


def _cartpole():
    if "env" not in _ENV:
        _ENV["env"] = make_env("CartPole-v1", 1, seed=0)
    return _ENV["env"]


def _pendulum():
    if "pendulum" not in _ENV:
        _ENV["pendulum"] = make_env("Pendulum-v1", 1, seed=0)
    return _ENV["pendulum"]


BAD = [
    # losses: coefficients >= 0 and finite, ε in (0, 1), ε_V > 0, names and flags
    (lambda: _loss(ReinforceLoss, entropy_coeff=-0.1), "entropy_coeff", "-0.1"),
    (lambda: _loss(A2CLoss, critic_coeff=float("nan")), "critic_coeff", "nan"),
    (lambda: _loss(TRPOLoss, critic_coeff=float("inf")), "critic_coeff", "inf"),
    (lambda: _loss(PPOClipLoss, clip_epsilon=0.0), "clip_epsilon", "0.0"),
    (lambda: _loss(PPOClipLoss, clip_epsilon=1.0), "clip_epsilon", "1.0"),
    (lambda: _loss(PPOClipLoss, clip_value=0.0), "clip_value", "0.0"),
    (lambda: _loss(PPOClipLoss, loss_critic_type="l3"), "loss_critic_type", "'l3'"),
    (lambda: _loss(KLPenaltyLoss, beta=-1.0), "beta", "-1.0"),
    (lambda: _loss(KLPenaltyLoss, beta=float("inf")), "beta", "inf"),
    (lambda: _loss(PPOClipLoss, normalize_advantage="yes"), "normalize_advantage", "'yes'"),
    (lambda: _loss(ReinforceLoss, diagnostics=None), "diagnostics", "None"),
    # updates: epochs, minibatches >= 1; max_grad_norm, target_kl > 0 or None; the trust-region step's
    (lambda: _ppo_update(epochs=0), "epochs", "0"),
    (lambda: _ppo_update(epochs=2.5), "epochs", "2.5"),
    (lambda: _ppo_update(num_minibatches=0), "num_minibatches", "0"),
    (lambda: _ppo_update(max_grad_norm=0.0), "max_grad_norm", "0.0"),
    (lambda: _ppo_update(target_kl=-0.01), "target_kl", "-0.01"),
    (lambda: _ppo_update(kl_stop_factor=0.0), "kl_stop_factor", "0.0"),
    (lambda: _ppo_update(clip_epsilon=1.5), "clip_epsilon", "1.5"),
    (lambda: _ppo_update(recompute_advantage=1), "recompute_advantage", "1"),
    (lambda: _ppo_update(lr_schedule=0.5), "lr_schedule", "0.5"),
    (lambda: _kl_update(target_kl=0.0), "target_kl", "0.0"),
    (lambda: _kl_update(num_minibatches=-1), "num_minibatches", "-1"),
    (lambda: _score_update(epochs=0), "epochs", "0"),
    (lambda: _score_update(max_grad_norm=-1.0), "max_grad_norm", "-1.0"),
    (lambda: _score_update(episodes=True), "episodes", "True"),
    (lambda: _trpo_update(max_kl=0.0), "max_kl", "0.0"),
    (lambda: _trpo_update(cg_iterations=0), "cg_iterations", "0"),
    (lambda: _trpo_update(cg_residual_tol=-1e-10), "cg_residual_tol", "-1e-10"),
    (lambda: _trpo_update(damping=-0.1), "damping", "-0.1"),
    (lambda: _trpo_update(backtrack_coeff=1.0), "backtrack_coeff", "1.0"),
    (lambda: _trpo_update(max_backtracks=0), "max_backtracks", "0"),
    (lambda: _trpo_update(fisher_subsample=0), "fisher_subsample", "0"),
    (lambda: _trpo_update(epochs=0), "epochs", "0"),
    (lambda: _trpo_update(line_search="no"), "line_search", "'no'"),
    (lambda: linear_schedule(0, 100), "frames_per_batch", "0"),
    # estimators: γ, λ, n, windows
    (lambda: NStepEstimator(gamma=0.9, n=0), "n", "0"),
    (lambda: NStepEstimator(gamma=0.9, n=2, windows="sliding"), "windows", "'sliding'"),
    (lambda: A2CLoss(*actor_critic()).make_value_estimator(ValueEstimators.GAE, lmbda=1.5), "lmbda", "1.5"),
    (lambda: A2CLoss(*actor_critic()).make_value_estimator(GAE, gamma=0.9, lmbda=-0.5), "lmbda", "-0.5"),
    # models: hidden sizes, activation names, distributions, exploration, noise
    (lambda: make_actor(_cartpole(), hidden_sizes=(64, 0)), r"hidden_sizes\[1\]", "0"),
    (lambda: make_critic(_cartpole(), hidden_sizes="64"), "hidden_sizes", "'64'"),
    (lambda: make_critic(_cartpole(), activation="gelu"), "activation", "'gelu'"),
    (lambda: make_actor_critic(_cartpole(), shared=True, activation="gelu"), "activation", "'gelu'"),
    (lambda: make_actor_critic(_cartpole(), shared="yes"), "shared", "'yes'"),
    (lambda: make_actor(_pendulum(), continuous_distribution="beta"), "continuous_distribution", "'beta'"),
    (lambda: make_actor(_pendulum(), init_log_std=float("nan")), "init_log_std", "nan"),
    (lambda: make_actor(_pendulum(), exploration="ou"), "exploration", "'ou'"),
    (lambda: make_actor(_pendulum(), continuous_distribution="normal", exploration="gsde", sde_sample_freq=0),
     "sde_sample_freq", "0"),
    (lambda: GSDEHead(nn.Identity(), nn.Linear(3, 1), sample_freq=0), "sample_freq", "0"),
    (lambda: orthogonal_init_(nn.Linear(2, 2), output_gain=-1.0), "output_gain", "-1.0"),
    # envs: the normalizations' ranges, batch sizes
    (lambda: RewardNormalization(gamma=0.99, num_envs=0), "num_envs", "0"),
    (lambda: RewardNormalization(gamma=0.99, num_envs=2, clip=0.0), "clip", "0.0"),
    (lambda: RunningObsNorm((3,), epsilon=-1e-8), "epsilon", "-1e-08"),
    (lambda: make_env("CartPole-v1", 0), "num_envs", "0"),
    (lambda: make_env("CartPole-v1", 2, clip_actions="yes"), "clip_actions", "'yes'"),
    (lambda: make_vector_env("CartPole-v1", -2), "num_envs", "-2"),
]


@pytest.mark.parametrize("make, name, value", BAD, ids=[f"{n}={v}" for _, n, v in BAD])
def test_bad_constructor_arguments_raise_a_value_error_naming_them(make, name, value):
    with pytest.raises(ValueError) as err:
        make()
    message = str(err.value)
    assert "\n" not in message
    assert re.search(rf"(?<!\w){name}(?!\w)", message) and value in message, message


def test_the_defaults_pass_their_own_checks():
    """Every default is in its own range: the constructors run with no keyword argument."""
    actor, critic = actor_critic()
    for make in LOSSES.values():
        make(actor, critic)
    _ppo_update(), _kl_update(), _score_update(), _trpo_update()
    make_actor_critic(_cartpole()), make_actor_critic(_cartpole(), shared=True), make_actor(_pendulum())
