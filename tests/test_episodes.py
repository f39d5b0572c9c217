"""Episodes cut by the collector's batch boundary: carried over, not dropped or truncated."""
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn
from torch.distributions import Categorical
from torchrl.modules import ProbabilisticActor, ValueOperator

from pg_torchrl.data import FinishedEpisodes, Minibatches
from pg_torchrl.objectives import ReinforceLoss
from pg_torchrl.value import RewardToGoEstimator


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


def through_carry(full, est, batch_len=4):
    """Cut ``full`` into batches, pass them through FinishedEpisodes and ``est``: the trained transitions."""
    fe = FinishedEpisodes()
    seen = []
    for k in range(full.shape[1] // batch_len):
        out = fe(full[:, batch_len * k : batch_len * (k + 1)].clone())
        est(out)
        seen.append(out[out["mask"]])
    return torch.cat(seen), fe


def test_carry_over_reconstructs_the_uncut_episodes():
    # episodes of 3, 6, 2, 5 steps; batches of 4 steps cut the second and fourth episodes (and more)
    full = stream([3, 6, 2, 5])
    est = RewardToGoEstimator(gamma=0.9)
    reference = full.clone()
    est(reference)  # returns over the uncut stream
    trained, fe = through_carry(full, est)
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
    g_carry = grad_of(act, through_carry(full, est)[0])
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
    seen = [mb["i"] for mb in Minibatches(epochs=2, num_minibatches=3)(td)]
    assert len(seen) == 6 and all(s.numel() == 4 for s in seen)
    for epoch in (seen[:3], seen[3:]):
        assert sorted(torch.cat(epoch).tolist()) == list(range(12))
    (only,) = list(Minibatches(epochs=1, num_minibatches=1)(td))
    assert torch.equal(only["i"], td["i"])


class CountdownEnv:
    """A crafted env: episodes of fixed lengths 3, 6, 2, 5, 3, 6, ... steps, reward 1 per step,
    observation (steps left, 1). Built as a TorchRL EnvBase with one sub-env."""

    @staticmethod
    def make():
        from tensordict import TensorDictBase
        from torchrl.data import Categorical as CatSpec, Composite, Unbounded
        from torchrl.envs import EnvBase, RewardSum, TransformedEnv

        lengths = [3, 6, 2, 5]

        class Env(EnvBase):
            def __init__(self):
                super().__init__(batch_size=torch.Size([1]))
                self.observation_spec = Composite(observation=Unbounded(shape=(1, 2)), shape=(1,))
                self.action_spec = CatSpec(2, shape=(1,))
                self.reward_spec = Unbounded(shape=(1, 1))
                self.episode, self.left, self.t = -1, 0, 0

            def _obs(self):
                return torch.tensor([[float(self.left), 1.0]])

            def _reset(self, td=None, **kw):
                self.episode += 1
                self.left = lengths[self.episode % len(lengths)]
                z = torch.zeros(1, 1, dtype=torch.bool)
                return TensorDict({"observation": self._obs(), "done": z, "terminated": z.clone()}, [1])

            def _step(self, td: TensorDictBase):
                self.left -= 1
                self.t += 1
                d = torch.tensor([[self.left == 0]])
                return TensorDict({"observation": self._obs(), "reward": torch.ones(1, 1), "done": d,
                                   "terminated": d.clone()}, [1])

            def _set_seed(self, seed):
                pass

        return TransformedEnv(Env(), RewardSum())


def test_pipeline_trains_on_uncut_episodes_of_a_crafted_env(monkeypatch):
    """Through the ReinforceUpdater and a real Collector with 4-step batches: every episode is trained
    on once, whole, with its true reward-to-go, although the batch ends cut most of them."""
    from torchrl.collectors import Collector

    from pg_torchrl.app.config import load_config
    from pg_torchrl.app.algorithms import ALGORITHMS, remaining_budget

    cfg = load_config(None, ["estimator.gamma=1.0", "loss.normalize_advantage=false"])
    env = CountdownEnv.make()
    act = ProbabilisticActor(TensorDictModule(nn.Linear(2, 2), ["observation"], ["logits"]), in_keys=["logits"],
                             distribution_class=Categorical, return_log_prob=True)
    loss = ReinforceLoss(act).make_value_estimator(RewardToGoEstimator(gamma=1.0))
    updater = ALGORITHMS["reinforce"].update(loss, cfg, remaining_budget(cfg))
    trained = []
    original = ReinforceLoss.terms

    def record(self, td, **kwargs):
        trained.append(td.select("observation", "advantage").clone())
        return original(self, td, **kwargs)

    monkeypatch.setattr(ReinforceLoss, "terms", record)
    collector = Collector(env, act, frames_per_batch=4, total_frames=28, auto_register_policy_transforms=False)
    for i, batch in enumerate(collector):
        updater(batch)
    collector.shutdown()
    data = torch.cat(trained)
    # the observation is (steps left before the step, 1): an uncut episode's reward-to-go equals it
    torch.testing.assert_close(data["advantage"].squeeze(-1), data["observation"][:, 0])
    # 28 steps: episodes 3+6+2+5+3+6+2 = 27 finished steps, the first step of the next one carried over
    assert data.shape[0] == 27 and updater.episodes.carried_steps == 1


def test_minibatches_reuse_one_buffer_across_updates():
    mb = Minibatches(epochs=1, num_minibatches=2)
    buffers = []
    for k in range(3):
        td = TensorDict({"i": torch.arange(8) + 100 * k}, [8])
        seen = torch.cat([b["i"] for b in mb(td)])
        assert sorted(seen.tolist()) == (torch.arange(8) + 100 * k).tolist()  # only this update's data
        buffers.append(mb._rb)
    assert buffers[0] is buffers[1] is buffers[2]
