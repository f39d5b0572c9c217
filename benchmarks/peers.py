"""Peer pipelines the harness (``benchmarks/run.py``) runs beside pg_torchrl that are not a library call.

``torchrl_native_ppo``: PPO on CartPole-v1 built from TorchRL's own pieces the way a TorchRL user would —
a ``SerialEnv`` of 8 ``GymEnv("CartPole-v1")``, ``Collector``, ``ReplayBuffer`` without replacement,
``GAE(vectorized=True)`` and ``ClipPPOLoss`` — with configs/ppo_cartpole.yaml's settings (RL Zoo's: 8 envs ×
32 steps, 20 epochs × one 256 minibatch, γ 0.98, λ 0.8, lr 1e-3 and ε 0.2 annealed linearly to 0, Adam ε
1e-5, vf_coef 0.5, max_grad_norm 0.5, per-minibatch advantage normalization, orthogonal init).
"""
from __future__ import annotations

import time

import torch


def torchrl_native_ppo(frames: int, seed: int, eval_every: int, threshold: float = 475.0) -> dict:
    """Train; return training frames/s (evaluation excluded), env steps and training seconds to the first
    deterministic evaluation ≥ ``threshold`` (10 episodes every ``eval_every`` steps), final evaluation."""
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.data.replay_buffers import SamplerWithoutReplacement
    from torchrl.envs import GymEnv, SerialEnv
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    from pg_torchrl.envs import make_env
    from pg_torchrl.models import make_actor_critic, orthogonal_init_
    from pg_torchrl.app.trainer import evaluate

    torch.manual_seed(seed)
    env = SerialEnv(8, lambda: GymEnv("CartPole-v1", categorical_action_encoding=True))
    env.set_seed(seed)
    actor, critic = make_actor_critic(env)
    orthogonal_init_(actor, output_gain=0.01)
    orthogonal_init_(critic, output_gain=1.0)
    eval_env = make_env("CartPole-v1", 10, seed=seed + 10_000)
    gae = GAE(gamma=0.98, lmbda=0.8, value_network=critic, vectorized=True)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_bonus=False, critic_coeff=0.5,
                       loss_critic_type="l2", normalize_advantage=True)
    params = list(loss.parameters())
    optim = torch.optim.Adam(params, lr=1e-3, eps=1e-5)
    rb = ReplayBuffer(storage=LazyTensorStorage(256), sampler=SamplerWithoutReplacement(), batch_size=256)
    collector = Collector(env, actor, frames_per_batch=256, total_frames=frames, auto_register_policy_transforms=False)
    done_frames, seconds, evals, next_eval = 0, 0.0, [], eval_every
    tick = time.perf_counter()
    for batch in collector:
        remaining = 1 - (done_frames + batch.numel()) / frames
        for g in optim.param_groups:
            g["lr"] = 1e-3 * remaining
        loss.clip_epsilon.copy_(max(0.2 * remaining, 1e-8))
        with torch.no_grad():
            gae(batch)
        rb.empty()
        rb.extend(batch.reshape(-1))
        for _ in range(20):
            out = loss(rb.sample())
            total = out["loss_objective"] + out["loss_critic"]
            optim.zero_grad()
            total.backward()
            torch.nn.utils.clip_grad_norm_(params, 0.5)
            optim.step()
        collector.update_policy_weights_()
        done_frames += batch.numel()
        seconds += time.perf_counter() - tick
        if done_frames >= next_eval:
            next_eval += eval_every
            evals.append((done_frames, float(evaluate(actor, eval_env).mean()), seconds))
        tick = time.perf_counter()
    collector.shutdown()  # closes the env too
    final = float(evaluate(actor, eval_env).mean())
    reach = next(((s, t) for s, m, t in evals if m >= threshold), (None, None))
    return {"fps": done_frames / seconds, "steps": reach[0], "seconds": reach[1], "final": final,
            "curve": [e[:2] for e in evals]}
