"""PPO on CartPole-v1 with RL Zoo's hyperparameters: pg_torchrl, Stable-Baselines3's PPO, and a pipeline of
TorchRL's own ClipPPOLoss + GAE, in one run.

    python benchmarks/ppo_bench.py [--seeds 0 1 2 3 4] [--frames 100096] [--eval-every 5120]
    python benchmarks/ppo_bench.py --overhead     # collector and update step against plain loops

Settings on all three (RL Zoo hyperparams/ppo.yml CartPole-v1 + SB3's PPO defaults = configs/ppo_cartpole.yaml):
8 envs × 32 steps = 256 frames per batch, 20 epochs × one minibatch of 256, γ 0.98, GAE λ 0.8, lr 1e-3 and
clip ε 0.2 both annealed linearly to 0, Adam ε 1e-5, vf_coef 0.5, ent_coef 0, max_grad_norm 0.5,
per-minibatch advantage normalization, separate 64×64 tanh actor and critic with orthogonal init, 1 torch
thread. Envs: pg_torchrl its default `VectorGymEnv` (gymnasium's numpy CartPoleVectorEnv); SB3 its
DummyVecEnv of gymnasium CartPole-v1; TorchRL-native a `SerialEnv` of 8 `GymEnv("CartPole-v1")`, the way a
TorchRL user would build it, with ``Collector`` and a ``ReplayBuffer``.

Per implementation and seed: training frames/s (collection + updates; evaluation excluded), env steps and
training wall-clock to a deterministic evaluation return ≥ 475 (10 episodes every ``--eval-every`` steps),
and the final evaluation return. The implementations alternate within each seed so that drifts in the
machine's speed hit all of them alike.
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from pg_torchrl.config import load_config
from pg_torchrl.pipeline import Trainer

CONFIG = Path(__file__).parent.parent / "configs" / "ppo_cartpole.yaml"
THRESHOLD = 475.0


def ours(frames: int, seed: int, eval_every: int) -> dict:
    cfg = load_config(CONFIG, ["logger.backend=none", "logger.progress=false", "logger.checkpoint_interval=0",
                               f"collector.total_frames={frames}", f"seed={seed}",
                               f"eval.interval={eval_every // 256}"])
    trainer = Trainer(cfg, run_dir=tempfile.mkdtemp())
    summary = trainer.train()
    h = trainer.history
    return {"fps": summary["fps"], "steps": h.first_reach(THRESHOLD), "seconds": h.seconds_to(THRESHOLD),
            "final": summary["eval_return"]}


def sb3(frames: int, seed: int, eval_every: int) -> dict:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    def linear(start):
        return lambda remaining: remaining * start

    env = make_vec_env("CartPole-v1", n_envs=8, seed=seed)
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=256, n_epochs=20, gamma=0.98, gae_lambda=0.8,
                ent_coef=0.0, learning_rate=linear(1e-3), clip_range=linear(0.2), seed=seed, device="cpu", verbose=0)
    eval_env = make_vec_env("CartPole-v1", n_envs=1, seed=seed + 10_000)

    class Timed(BaseCallback):
        """Evaluate every ``eval_every`` steps, keeping the evaluation's time out of the clock."""

        def __init__(self):
            super().__init__()
            self.evals, self.eval_time, self.next = [], 0.0, eval_every

        def _on_training_start(self):
            self.start = time.perf_counter()

        def _on_step(self):
            if self.num_timesteps >= self.next:
                self.next += eval_every
                self.evaluate()
            return True

        def evaluate(self):
            t = time.perf_counter()
            clock = t - self.start - self.eval_time  # training seconds so far
            mean, _ = evaluate_policy(model, eval_env, n_eval_episodes=10, deterministic=True)
            self.eval_time += time.perf_counter() - t
            self.evals.append((self.num_timesteps, mean, clock))

    cb = Timed()
    model.learn(total_timesteps=frames, callback=cb)
    seconds = time.perf_counter() - cb.start - cb.eval_time
    final, _ = evaluate_policy(model, eval_env, n_eval_episodes=10, deterministic=True)
    reach = next(((s, t) for s, m, t in cb.evals if m >= THRESHOLD), (None, None))
    return {"fps": frames / seconds, "steps": reach[0], "seconds": reach[1], "final": float(final)}


def torchrl_native(frames: int, seed: int, eval_every: int) -> dict:
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.data.replay_buffers import SamplerWithoutReplacement
    from torchrl.envs import GymEnv, SerialEnv
    from torchrl.objectives import ClipPPOLoss
    from torchrl.objectives.value import GAE

    from pg_torchrl.envs import make_env
    from pg_torchrl.models import make_actor_critic, orthogonal_init_
    from pg_torchrl.pipeline import evaluate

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
    reach = next(((s, t) for s, m, t in evals if m >= THRESHOLD), (None, None))
    return {"fps": done_frames / seconds, "steps": reach[0], "seconds": reach[1], "final": final}


def overhead(rounds: int = 5) -> None:
    """Where the time goes: our collector step and our PPO minibatch step, each against the plain loop that
    does the same work (gymnasium CartPoleVectorEnv ×8 + the same policy network and sampling; the same
    loss in bare torch + clip + fused Adam on the same tensors), rounds interleaved."""
    import gymnasium as gym
    from torchrl.collectors import Collector
    from torchrl.objectives.value import GAE

    from pg_torchrl.envs import make_env
    from pg_torchrl.models import make_actor_critic
    from pg_torchrl.objectives import PPOClipLoss
    from pg_torchrl.pipeline import gradient_step

    torch.manual_seed(0)
    env = make_env("CartPole-v1", 8, seed=0)
    actor, critic = make_actor_critic(env)
    collector = Collector(env, actor, frames_per_batch=256, total_frames=-1, auto_register_policy_transforms=False)
    batches = iter(collector)
    net = actor.module[0].module
    venv = gym.make_vec("CartPole-v1", num_envs=8, vectorization_mode="vector_entry_point")
    obs_np = [venv.reset(seed=0)[0]]

    def plain_collect():
        with torch.no_grad():
            for _ in range(32):
                logits = net(torch.as_tensor(obs_np[0], dtype=torch.float32))
                dist = torch.distributions.Categorical(logits=logits)
                action = dist.sample()
                dist.log_prob(action)
                obs_np[0] = venv.step(action.numpy())[0]

    batch = next(batches)
    GAE(gamma=0.98, lmbda=0.8, value_network=critic, vectorized=True)(batch)
    loss = PPOClipLoss(actor, critic, normalize_advantage=True, diagnostics=False)
    flat = batch.reshape(-1).select(*loss.in_keys)
    params = list(loss.parameters())
    optim = torch.optim.Adam(params, lr=1e-5, eps=1e-5, fused=True)
    anet = net
    cnet = critic.module
    obs, act, old = flat["observation"], flat["action"], flat["action_log_prob"]
    adv, tgt = flat["advantage"].squeeze(-1), flat["value_target"].squeeze(-1)

    def ours_step():
        gradient_step(loss(flat), optim, params, 0.5, 1)

    def plain_step():
        logp = torch.log_softmax(anet(obs), -1).gather(-1, act[:, None]).squeeze(-1)
        r = (logp - old).exp()
        a = (adv - adv.mean()) / adv.std()
        objective = -torch.minimum(r * a, r.clamp(0.8, 1.2) * a).mean()
        total = objective + 0.5 * (cnet(obs).squeeze(-1) - tgt).pow(2).mean()
        optim.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(params, 0.5)
        optim.step()

    cases = {"collector step (8 envs)": (lambda: next(batches), plain_collect, 32, 10),
             "PPO minibatch step (256)": (ours_step, plain_step, 1, 200)}
    print("\n# Where the time goes (ms; median of interleaved rounds)\n")
    print("| what | pg_torchrl | plain gymnasium + torch | ratio |")
    print("|---|---:|---:|---:|")
    for name, (ours_fn, plain_fn, per_call, calls) in cases.items():
        times = {"ours": [], "plain": []}
        for fn in (ours_fn, plain_fn):
            for _ in range(3):
                fn()
        for _ in range(rounds):
            for key, fn in (("ours", ours_fn), ("plain", plain_fn)):
                start = time.perf_counter()
                for _ in range(calls):
                    fn()
                times[key].append(1e3 * (time.perf_counter() - start) / calls / per_call)
        o, p = statistics.median(times["ours"]), statistics.median(times["plain"])
        print(f"| {name} | {o:.3f} | {p:.3f} | {o / p:.2f}× |")
    collector.shutdown()


IMPLEMENTATIONS = {"pg_torchrl": ours, "Stable-Baselines3 2.9": sb3, "TorchRL-native": torchrl_native}


def _cell(x, fmt="{:.0f}"):
    return "–" if x is None else fmt.format(x)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--frames", type=int, default=100_096, help="env steps per run (a multiple of 256)")
    parser.add_argument("--eval-every", type=int, default=5120, help="env steps between evaluations")
    parser.add_argument("--only", nargs="+", choices=list(IMPLEMENTATIONS), default=list(IMPLEMENTATIONS))
    parser.add_argument("--overhead", action="store_true", help="only the where-the-time-goes table")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.overhead:
        overhead()
        return
    results = {name: [] for name in args.only}
    for seed in args.seeds:
        for name in args.only:
            r = IMPLEMENTATIONS[name](args.frames, seed, args.eval_every)
            results[name].append(r)
            print(f"seed {seed} {name}: {r}", flush=True)
    print(f"\n# PPO on CartPole-v1, RL Zoo settings, {args.frames} steps, evaluation every {args.eval_every} steps\n")
    print("| implementation | seed | frames/s | steps to 475 | seconds to 475 | final eval return |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, rows in results.items():
        for seed, r in zip(args.seeds, rows):
            print(f"| {name} | {seed} | {r['fps']:.0f} | {_cell(r['steps'])} | {_cell(r['seconds'], '{:.1f}')} | "
                  f"{r['final']:.1f} |")
    print("\n| implementation | median frames/s | vs SB3 | median steps to 475 | median seconds to 475 | reached |")
    print("|---|---:|---:|---:|---:|---:|")
    sb3_fps = statistics.median(r["fps"] for r in results.get("Stable-Baselines3 2.9", results[args.only[0]]))
    for name, rows in results.items():
        fps = statistics.median(r["fps"] for r in rows)
        reached = [r for r in rows if r["steps"] is not None]
        # an unreached seed counts as infinitely many steps in the median
        steps = sorted([r["steps"] for r in reached] + [np.inf] * (len(rows) - len(reached)))
        secs = sorted([r["seconds"] for r in reached] + [np.inf] * (len(rows) - len(reached)))
        med_s, med_t = statistics.median(steps), statistics.median(secs)
        print(f"| {name} | {fps:.0f} | {fps / sb3_fps:.2f}× | {_cell(med_s if np.isfinite(med_s) else None)} | "
              f"{_cell(med_t if np.isfinite(med_t) else None, '{:.1f}')} | {len(reached)}/{len(rows)} |")


if __name__ == "__main__":
    main()
