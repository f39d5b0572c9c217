"""Our update rules and estimator against Stable-Baselines3's / sb3-contrib's own on the same data: SB3 collects
one rollout (Walker2d-v5, Hopper-v5 and CartPole-v1 under a 15-step time limit, so that it holds terminations and
truncations), both start from the same weights, our config maps to the peer's kwargs through the registry
(``Peer.kwargs``), and our minibatches are SB3's (its ``np.random.permutation`` of each epoch, recorded). After
PPO's epochs of minibatch steps (on CartPole with the learning rate and ε annealed), A2C's RMSprop step and
TRPO's trust-region step with its critic fit, every weight agrees with SB3's to float32 rounding (TRPO on
Walker2d once its δ and λ are mapped per action dim: ``trpo.kl_dims``); the configs' estimator (TorchRL's
vectorized GAE) gives SB3's advantages and returns, truncations bootstrapped."""
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from conftest import CONFIGS, install_hint

pytest.importorskip("mujoco", reason=install_hint("mujoco", "mujoco"))
pytest.importorskip("stable_baselines3", reason=install_hint("stable_baselines3", "bench"))

import gymnasium as gym
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

from benchmarks.run import policy_as_sb3
from pg_torchrl.app.algorithms import ALGORITHMS, make_estimator
from pg_torchrl.app.algorithms._base import load
from pg_torchrl.app.build import build_parts
from pg_torchrl.app.config import load_config
from pg_torchrl.updates import linear_schedule

SMALL = {  # small batches of the shipped configs (everything else as shipped)
    "ppo": ("ppo_walker2d.yaml", ["collector.frames_per_batch=64", "optim.num_minibatches=4"]),
    "a2c": ("a2c_walker2d.yaml", []),
    "ppo_hopper": ("ppo_hopper.yaml", ["collector.frames_per_batch=64", "optim.num_minibatches=4"]),  # RL Zoo's
    # [256, 256] ReLU policy, log-std −2, PyTorch's init
    "trpo": ("trpo_walker2d.yaml", ["collector.frames_per_batch=256", "optim.num_minibatches=4", "optim.epochs=3"]),
    # discrete actions; PPO's learning rate and ε annealed (the first batch's factor, 1 − 256/4096, on both sides)
    "ppo_cartpole": ("ppo_cartpole.yaml", []),
    # its critic's Adam at SB3's ε (the config keeps torch's 1e-8; SB3's policies take 1e-5)
    "trpo_cartpole": ("trpo_cartpole.yaml", ["collector.frames_per_batch=256", "optim.num_minibatches=4",
                                             "optim.epochs=3", "optim.eps=1e-5"]),
}


class Recorder(BaseCallback):
    """Each step's reward (before SB3 adds γ·V(terminal) at a truncation), done and truncation flags, and the
    next observation (the terminal one where an episode ended), as VecNormalize hands them out."""

    def __init__(self):
        super().__init__()
        self.steps = []

    def _on_step(self) -> bool:
        infos, dones = self.locals["infos"], self.locals["dones"]
        nxt = [info["terminal_observation"] if done else obs for info, done, obs in
               zip(infos, dones, self.locals["new_obs"])]
        self.steps.append(dict(next_obs=np.stack(nxt).astype(np.float32), reward=self.locals["rewards"].copy(),
                               done=dones.copy(), truncated=np.array([i.get("TimeLimit.truncated", False)
                                                                      for i in infos])))
        return True


def setup(case: str, mapping=None):
    """(cfg, our actor, critic, loss, update, the SB3 model) with SB3's weights copied into ours (so neither
    side's initialization matters), and one SB3 rollout collected (its recorder's steps)."""
    config, overrides = SMALL[case]
    cfg = load_config(CONFIGS / config, [*overrides, "collector.total_frames=4096"])
    entry = ALGORITHMS[cfg.algorithm]
    kwargs = (mapping or entry.peer.kwargs)(cfg)
    n_envs = kwargs.pop("n_envs")
    kwargs.pop("clip_range_vf", None)
    for key, value in list(kwargs.items()):  # {"linear": x}: SB3's schedule of the remaining progress
        if isinstance(value, dict):
            kwargs[key] = lambda progress, start=value["linear"]: progress * start
    venv = VecNormalize(DummyVecEnv([lambda: gym.make(cfg.env.id, max_episode_steps=15)] * n_envs),
                        gamma=cfg.estimator.gamma)
    assert not cfg.model.shared  # SB3's MlpPolicy: separate networks
    if isinstance(venv.action_space, gym.spaces.Box):
        assert cfg.model.continuous_distribution == "normal_clipped"  # SB3's default Box policy
    model = load(entry.peer.cls)("MlpPolicy", venv, seed=0, device="cpu", policy_kwargs=policy_as_sb3(cfg.model),
                                 **kwargs)
    parts = build_parts(cfg)
    loss = entry.loss(parts.actor, parts.critic, cfg).make_value_estimator(make_estimator(cfg.estimator,
                                                                                          parts.critic))
    update = entry.update(loss, cfg, linear_schedule(cfg.collector.frames_per_batch, cfg.collector.total_frames))
    with torch.no_grad():
        for ours, theirs in layers(parts.actor, parts.critic, model.policy):
            ours.copy_(theirs)
    recorder = Recorder()
    model._setup_learn(cfg.collector.total_frames, None)
    model.collect_rollouts(model.env, model._init_callback(recorder), model.rollout_buffer,
                           n_rollout_steps=kwargs["n_steps"])
    model._update_current_progress_remaining(model.num_timesteps, cfg.collector.total_frames)  # as learn() does
    return cfg, parts.actor, parts.critic, loss, update, model, recorder.steps


def layers(actor, critic, policy) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """(ours, SB3's) for every weight and bias, and the log-std of a Gaussian policy."""
    head = actor.module[0].module  # a Gaussian head (its MLP .net, .log_std) or the logits' MLP
    linears = lambda m: [x for x in m.modules() if isinstance(x, torch.nn.Linear)]
    theirs = [*linears(policy.mlp_extractor.policy_net), policy.action_net,
              *linears(policy.mlp_extractor.value_net), policy.value_net]
    pairs = [(o, t) for a, b in zip(linears(head) + linears(critic.module), theirs)
             for o, t in ((a.weight, b.weight), (a.bias, b.bias))]
    return pairs + ([(head.log_std, policy.log_std)] if hasattr(head, "log_std") else [])


def flat(x: np.ndarray) -> torch.Tensor:
    """SB3's ``[n_steps, n_envs, ...]`` buffer array in the order its minibatch indices address (env-major)."""
    return torch.as_tensor(x.swapaxes(0, 1).reshape(-1, *x.shape[2:]), dtype=torch.float32)


def buffer_batch(model, actor) -> TensorDict:
    """SB3's rollout buffer as our batch (its advantages and returns: the update uses them as they are), with
    the policy's distribution parameters at collection (the analytic KL reads them)."""
    rb = model.rollout_buffer
    n = rb.buffer_size * rb.n_envs
    discrete = isinstance(model.action_space, gym.spaces.Discrete)
    action = flat(rb.actions).reshape(n).long() if discrete else flat(rb.actions)  # SB3 stores floats
    batch = TensorDict({"observation": flat(rb.observations), "action": action,
                        "action_log_prob": flat(rb.log_probs), "advantage": flat(rb.advantages).reshape(n, 1),
                        "value_target": flat(rb.returns).reshape(n, 1), "state_value": flat(rb.values).reshape(n, 1)},
                       [n])
    with torch.no_grad():
        params = actor.module[0]  # obs -> (loc, scale) or logits, under its own out_keys
        out = params.module(batch["observation"])
        for key, value in zip(params.out_keys, out if isinstance(out, tuple) else (out,)):
            batch[key] = value
    return batch


def train_both(model, update, batch, size: int, skip: int = 0) -> None:
    """SB3's ``train()`` with its permutations recorded, then our update on the same minibatches."""
    perms, permutation = [], np.random.permutation

    def recorded(n):
        perms.append(permutation(n))
        return perms[-1]

    np.random.permutation = recorded
    try:
        model.train()
    finally:
        np.random.permutation = permutation

    def minibatches(data):
        for perm in perms[skip:]:
            for start in range(0, len(perm), size):
                yield data[torch.as_tensor(perm[start:start + size])]

    update.minibatches = minibatches
    update(batch.unsqueeze(0))


def assert_same_weights(actor, critic, model, start: list[torch.Tensor], atol: float) -> None:
    pairs = layers(actor, critic, model.policy)
    moved = max(float((t.detach() - s).abs().max()) for (_, t), s in zip(pairs, start))
    gap = max(float((o.detach() - t.detach()).abs().max()) for o, t in pairs)
    assert moved > 1e-3, moved  # the update moved the weights: the comparison means something
    assert gap <= atol, f"ours and SB3's weights differ by up to {gap:.2e} after moving by up to {moved:.2e}"


@pytest.mark.parametrize("case", list(SMALL))
def test_our_update_equals_the_peers_on_its_rollout(case):
    cfg, actor, critic, loss, update, model, _ = setup(case)
    start = [t.detach().clone() for _, t in layers(actor, critic, model.policy)]
    size = cfg.collector.frames_per_batch // cfg.optim.num_minibatches
    # TRPO: SB3's first permutation orders the policy step's whole batch (a mean: no order), the rest the critic's
    train_both(model, update, buffer_batch(model, actor), size, skip=1 if cfg.algorithm == "trpo" else 0)
    assert_same_weights(actor, critic, model, start, atol=1e-6)


def test_trpo_with_sb3_contribs_kl_taken_as_ours_takes_another_step():
    """sb3-contrib's KL is the mean over the action dims; mapped one to one (δ_sb3 = δ, λ_sb3 = λ), its step is
    not ours: the parity above needs Peer.kwargs's division by the 6 action dims."""
    def one_to_one(cfg):
        return dict(ALGORITHMS["trpo"].peer.kwargs(cfg), target_kl=cfg.trpo.max_kl, cg_damping=cfg.trpo.damping)

    cfg, actor, critic, loss, update, model, _ = setup("trpo", one_to_one)
    start = [t.detach().clone() for _, t in layers(actor, critic, model.policy)]
    train_both(model, update, buffer_batch(model, actor), cfg.collector.frames_per_batch // cfg.optim.num_minibatches,
               skip=1)
    with pytest.raises(AssertionError, match="weights differ"):
        assert_same_weights(actor, critic, model, start, atol=1e-6)


def test_gae_equals_sb3s_advantages_and_returns_with_truncations_bootstrapped():
    cfg, actor, critic, loss, update, model, steps = setup("ppo")
    rb, n = model.rollout_buffer, len(steps)
    done = torch.tensor(np.stack([s["done"] for s in steps]).T)  # [n_envs, T]: our batch layout
    truncated = torch.tensor(np.stack([s["truncated"] for s in steps]).T)
    assert truncated.any() and (done & ~truncated).any()  # both kinds of episode end are in the rollout
    col = lambda x: torch.as_tensor(x, dtype=torch.float32).unsqueeze(-1)
    batch = TensorDict({
        "observation": flat(rb.observations).reshape(rb.n_envs, n, -1),
        "next": {"observation": torch.as_tensor(np.stack([s["next_obs"] for s in steps]).swapaxes(0, 1)),
                 "reward": col(np.stack([s["reward"] for s in steps]).T), "done": done.unsqueeze(-1),
                 "terminated": (done & ~truncated).unsqueeze(-1), "truncated": truncated.unsqueeze(-1)},
    }, [rb.n_envs, n])
    estimator = make_estimator(cfg.estimator, critic)
    with torch.no_grad():
        estimator(batch)
        # the truncations count: not bootstrapped there (terminated = done), the advantages are not SB3's
        unbootstrapped = estimator(batch.clone().set(("next", "terminated"), done.unsqueeze(-1)))["advantage"]
    theirs = flat(rb.advantages).reshape(-1)
    torch.testing.assert_close(batch["advantage"].reshape(-1), theirs, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(batch["value_target"].reshape(-1), flat(rb.returns).reshape(-1), atol=1e-5, rtol=1e-5)
    assert (unbootstrapped.reshape(-1) - theirs).abs().max() > 1e-2
