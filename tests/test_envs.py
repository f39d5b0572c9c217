"""VectorGymEnv against gymnasium's own envs, step for step."""
import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs

from pg_torchrl.envs import VectorGymEnv, fit_obs_norm, make_env, make_vector_env


@pytest.mark.parametrize("env_id", ["CartPole-v1", "MountainCar-v0", "Pendulum-v1", "Acrobot-v1"])
def test_specs(env_id):
    check_env_specs(make_env(env_id, 3, seed=0))


def test_cartpole_matches_gymnasium_step_for_step_across_resets():
    """One sub-env against gymnasium's CartPoleEnv: same seed, same actions, same observations, rewards,
    terminations and resets (the masked reset draws the start state from the same generator)."""
    env = make_env("CartPole-v1", 1, seed=123)
    ref = gym.make("CartPole-v1")
    obs_ref, _ = ref.reset(seed=123)
    td = env.reset()
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(400):
        np.testing.assert_allclose(td["observation"][0].numpy(), obs_ref, rtol=0, atol=0)
        a = int(rng.integers(2))
        td["action"] = torch.tensor([a])
        td, td_next = env.step_and_maybe_reset(td)
        obs_ref, r, te, tr, _ = ref.step(a)
        assert td["next", "reward"].item() == r
        assert td["next", "terminated"].item() == te and td["next", "truncated"].item() == tr
        np.testing.assert_allclose(td["next", "observation"][0].numpy(), obs_ref, atol=0)
        if te or tr:
            obs_ref, _ = ref.reset()
            episodes += 1
        td = td_next
    assert episodes >= 5


def test_truncation_is_not_termination():
    # a crude controller that pushes against the pole survives to the 500-step time limit
    env = make_env("CartPole-v1", 2, seed=0)

    def policy(td):
        o = td["observation"]
        td["action"] = (o[:, 2] + 0.5 * o[:, 3] > 0).long()
        return td

    r = env.rollout(500, policy, break_when_any_done=False)
    truncated = r["next", "truncated"]
    terminated = r["next", "terminated"]
    assert truncated[:, -1].all() and not terminated.any()
    assert torch.equal(r["next", "done"], truncated | terminated)
    assert r["next", "episode_reward"][:, -1].flatten().tolist() == [500.0, 500.0]


def test_partial_reset_leaves_other_envs_alone():
    env = make_env("CartPole-v1", 4, seed=0)
    r = env.rollout(200, break_when_any_done=False)
    d = r["next", "done"].squeeze(-1)
    b, t = d.nonzero()[0].tolist()
    assert r["step_count"][b, t + 1].item() == 0  # reset
    others = [i for i in range(4) if not d[i, t]]
    for o in others:  # continued from where they were
        torch.testing.assert_close(r["observation"][o, t + 1], r["next", "observation"][o, t])


def test_sync_vector_env_for_other_ids():
    vec = make_vector_env("MountainCar-v0", 2)
    assert isinstance(vec, gym.vector.SyncVectorEnv)
    env = VectorGymEnv(vec)
    r = env.rollout(250, break_when_any_done=False)
    # MountainCar's time limit is 200 steps: a truncation without termination, then a reset
    assert r["next", "truncated"][:, 199].all()
    assert not r["next", "done"][:, :199].any()


def test_autoreset_env_is_refused():
    with pytest.raises(ValueError, match="autoreset_mode"):
        VectorGymEnv(gym.make_vec("CartPole-v1", num_envs=2, vectorization_mode="sync"))


def test_collector_over_vector_env():
    env = make_env("CartPole-v1", 8, seed=0)
    c = Collector(env, None, frames_per_batch=256, total_frames=512, auto_register_policy_transforms=False)
    batches = list(c)
    c.shutdown()
    assert [b.shape for b in batches] == [torch.Size([8, 32])] * 2


def test_obs_norm_standardizes():
    torch.manual_seed(0)  # the rollout's random actions come from the global generator
    norm = fit_obs_norm("MountainCar-v0", steps=100)
    env = make_env("MountainCar-v0", 4, seed=1, obs_norm=norm)
    obs = env.rollout(100, break_when_any_done=False)["observation"].reshape(-1, 2)
    assert obs.mean(0).abs().max() < 1.0 and (obs.std(0) - 1).abs().max() < 0.6


@pytest.mark.parametrize("env_id,dist,closed_form", [
    ("CartPole-v1", "tanh_normal", True), ("Pendulum-v1", "tanh_normal", False),  # Categorical; bounds ±2
    ("Pendulum-v1", "normal", True), ("Pendulum-v1", "normal_clipped", True),  # IndependentNormal
    ("MountainCarContinuous-v0", "tanh_normal", True)])  # TanhNormal on ±1
def test_policy_actor_short_path_equals_the_stock_forward(env_id, dist, closed_form):
    """The collector's call (no grad, sampling) and the others: the same keys, values and draws as the stock
    ProbabilisticActor forward; where the distribution has a closed-form sampler, it is the one used."""
    from torchrl.envs import ExplorationType, set_exploration_type
    from torchrl.modules import ProbabilisticActor

    from pg_torchrl._sampling import closed_form_sampler
    from pg_torchrl.models import PolicyActor, make_actor

    env = make_env(env_id, 4, seed=0)
    actor = make_actor(env, continuous_distribution=dist)
    assert isinstance(actor, PolicyActor)
    assert (closed_form_sampler(actor.module[-1]) is not None) == closed_form
    td = env.reset()
    for kind in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
        for grad in (False, True):
            with set_exploration_type(kind), torch.set_grad_enabled(grad):
                torch.manual_seed(1)
                ours = actor(td.clone())
                after_ours = torch.rand(1)  # the same number of draws from the RNG
                torch.manual_seed(1)
                stock = ProbabilisticActor.forward(actor, td.clone())
                after_stock = torch.rand(1)
            assert set(ours.keys(True)) == set(stock.keys(True)) and torch.equal(after_ours, after_stock)
            for key in stock.keys(True, True):
                assert torch.equal(ours[key], stock[key]), (str(key), kind, grad)


@pytest.mark.parametrize("env_id,dist", [("CartPole-v1", "tanh_normal"), ("Pendulum-v1", "tanh_normal"),
                                         ("Pendulum-v1", "normal_clipped")])
def test_policy_actor_get_dist_equals_the_stock_get_dist(env_id, dist):
    """The losses' call: the same entries written, the same log-probabilities, entropy (where closed) and
    parameter gradients as ProbabilisticActor.get_dist."""
    from torchrl.modules import ProbabilisticActor

    from pg_torchrl.models import make_actor

    env = make_env(env_id, 4, seed=0)
    actor = make_actor(env, continuous_distribution=dist)
    with torch.no_grad():
        td = actor(env.reset())
    results = []
    for get_dist in (actor.get_dist, lambda t: ProbabilisticActor.get_dist(actor, t)):
        written = td.select(*actor.in_keys).clone()
        d = get_dist(written)
        logp = d.log_prob(td["action"])
        actor.zero_grad()
        logp.sum().backward()
        results.append((set(written.keys(True)), logp.detach(), [p.grad.clone() for p in actor.parameters()],
                        type(d), d.entropy().detach() if dist != "tanh_normal" else None))
    (keys, logp, grads, kind, entropy), stock = results
    assert keys == stock[0] and kind is stock[3] and torch.equal(logp, stock[1])
    assert all(torch.equal(a, b) for a, b in zip(grads, stock[2]))
    assert entropy is None or torch.equal(entropy, stock[4])


@pytest.mark.parametrize("loc_shape,scale_shape", [((4, 3), (4, 3)), ((4, 3), (3,)), ((1, 3), (4, 3))])
def test_closed_form_samplers_equal_torchrl_sample_and_log_prob(loc_shape, scale_shape):
    """Both samplers against TorchRL's distributions, with σ as the Gaussian head gives it (the shape of μ)
    and broadcast: the same draws, the same values."""
    from torchrl.modules import IndependentNormal, TanhNormal
    from torchrl.modules.distributions.utils import sample_and_log_prob

    from pg_torchrl._sampling import sample_independent_normal, sample_tanh_normal

    loc, scale = torch.randn(loc_shape), torch.rand(scale_shape) + 0.1
    for ours, dist in ((sample_independent_normal, IndependentNormal), (sample_tanh_normal, TanhNormal)):
        torch.manual_seed(2)
        sample, log_prob = ours(loc, scale)
        torch.manual_seed(2)
        stock, stock_log_prob = sample_and_log_prob(dist(loc, scale), torch.Size(), reparameterize=True)
        assert sample.shape == stock.shape == (4, 3) and log_prob.shape == stock_log_prob.shape == (4,)
        assert torch.equal(sample, stock) and torch.equal(log_prob, stock_log_prob), dist.__name__


@pytest.mark.parametrize("shape", [(5, 2), (4, 3, 6), (3,)])  # a batch; two batch dims; one unbatched row
def test_closed_form_categorical_equals_torch_sample_and_log_prob(shape):
    from torchrl.modules.distributions.utils import sample_and_log_prob

    from pg_torchrl._sampling import sample_categorical

    logits = torch.randn(shape) * 3
    torch.manual_seed(4)
    action, log_prob = sample_categorical(logits)
    after_ours = torch.rand(1)
    torch.manual_seed(4)
    stock, stock_log_prob = sample_and_log_prob(torch.distributions.Categorical(logits=logits), torch.Size())
    assert torch.equal(after_ours, torch.rand(1))  # the same draws from the RNG
    assert action.dtype == stock.dtype and action.shape == stock.shape == shape[:-1]
    assert torch.equal(action, stock) and torch.equal(log_prob, stock_log_prob)


@pytest.mark.parametrize("env_id", ["CartPole-v1", "MountainCar-v0", "Pendulum-v1"])
def test_fast_step_and_maybe_reset_equals_the_stock_method(env_id, monkeypatch):
    from torchrl.envs import EnvBase

    from pg_torchrl.models import make_actor

    def batches(stock: bool):
        if stock:
            monkeypatch.setattr(VectorGymEnv, "step_and_maybe_reset", EnvBase.step_and_maybe_reset)
        else:
            monkeypatch.undo()
        torch.manual_seed(0)
        env = make_env(env_id, 4, seed=3)
        actor = make_actor(env)
        collector = Collector(env, actor, frames_per_batch=4 * 150, total_frames=4 * 150 * 3,
                              auto_register_policy_transforms=False)
        out = [b.clone() for b in collector]
        collector.shutdown()
        return out

    stock, fast = batches(True), batches(False)
    assert sum(int(b["next", "done"].sum()) for b in stock) > 0  # resets happened
    for a, b in zip(stock, fast):
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):
            torch.testing.assert_close(a[key], b[key], msg=str(key))


@pytest.mark.parametrize("env_id,steps", [("CartPole-v1", 40), ("MountainCar-v0", 410)])
def test_fast_reset_treats_other_root_keys_as_the_stock_method(env_id, steps):
    """CartPole's envs end at different steps (partial resets: other root keys are zeroed in the reset rows),
    MountainCar's all truncate at step 200 together (a full reset: other keys are kept)."""
    from torchrl.envs import EnvBase

    def step_with_extra(stock: bool):
        env = make_env(env_id, 4, seed=0)
        step = (lambda td: EnvBase.step_and_maybe_reset(env, td)) if stock else env.step_and_maybe_reset
        td = env.reset()
        roots = []
        for _ in range(steps):
            td.set("action", torch.ones(4, dtype=torch.int64))  # CartPole: always push right, episodes end early
            td.set("extra", torch.full((4,), 9.0))
            _, td = step(td)
            roots.append(td.clone())
        return roots

    stock, fast = step_with_extra(True), step_with_extra(False)
    if env_id == "CartPole-v1":  # a partial reset happened
        assert any((r["extra"] == 0).any() and (r["extra"] == 9).any() for r in stock)
    else:  # only full resets, which keep the key
        assert sum(bool(r["step_count"].eq(0).all()) for r in stock) == 2 and all((r["extra"] == 9).all() for r in stock)
    for a, b in zip(stock, fast):
        assert set(a.keys(True, True)) == set(b.keys(True, True))
        for key in a.keys(True, True):
            torch.testing.assert_close(a[key], b[key], msg=str(key))


def test_continuous_actions_are_clipped_to_the_box_before_the_env_steps():
    """An unsquashed Normal sample may leave the action box: the env receives it clipped (as SB3 does), the
    batch keeps the sampled value (its log-probability is what the losses use)."""
    class Echo(gym.Env):  # observes the action it was given
        observation_space = gym.spaces.Box(-10.0, 10.0, (1,), np.float32)
        action_space = gym.spaces.Box(-2.0, 1.0, (1,), np.float32)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return np.zeros(1, np.float32), {}

        def step(self, action):
            return np.asarray(action, np.float32).copy(), 0.0, False, False, {}

    env = VectorGymEnv(gym.vector.SyncVectorEnv([Echo, Echo, Echo], autoreset_mode=gym.vector.AutoresetMode.DISABLED))
    td = env.reset()
    td["action"] = torch.tensor([[5.0], [-7.0], [0.5]])
    out, _ = env.step_and_maybe_reset(td)
    assert out["next", "observation"].flatten().tolist() == [1.0, -2.0, 0.5]
    assert out["action"].flatten().tolist() == [5.0, -7.0, 0.5]


@pytest.mark.parametrize("backend", ["vector", "serial"])
def test_clip_actions_on_every_backend(backend):
    """make_env(clip_actions=True) (the normal_clipped policy): the env gets the action clipped to its box,
    the batch keeps the sample; without it the env gets the sample as it is (MountainCarContinuous charges
    0.1·a² on the unclipped action, so the reward shows which one it got)."""
    rewards = {}
    for clip in (True, False):
        env = make_env("MountainCarContinuous-v0", 2, seed=0, backend=backend, clip_actions=clip)
        td = env.reset()
        td["action"] = torch.tensor([[3.0], [-0.5]])
        out = env.step(td)
        assert out["action"].flatten().tolist() == [3.0, -0.5]
        rewards[clip] = out["next", "reward"].flatten()
    assert rewards[True][0].item() == pytest.approx(-0.1 * 1.0**2, abs=1e-6)
    assert rewards[False][0].item() == pytest.approx(-0.1 * 3.0**2, abs=1e-6)
    assert rewards[True][1].item() == pytest.approx(rewards[False][1].item())


def test_a_saved_env_state_unpickles_gymnasium_and_numpy_only():
    import os
    import pickle

    from pg_torchrl.envs.state import safe_unpickle as _safe_unpickle

    class Payload:
        def __reduce__(self):
            return os.system, ("echo pwned",)

    for blob in (pickle.dumps(Payload()), pickle.dumps(eval), pickle.dumps(__import__("subprocess").Popen)):
        with pytest.raises(pickle.UnpicklingError, match="refused"):
            _safe_unpickle(blob)
    env = make_env("Pendulum-v1", 2, seed=0)
    env.reset()
    assert len(_safe_unpickle(env.run_state()["envs"])) == 2  # SyncVectorEnv's sub-envs come back
