"""Where the time goes: pg_torchrl's pieces against the plain loops (or the peer's pieces) that do the same
work, rounds interleaved within one run. The head-to-head training runs live in ``benchmarks/run.py``; these
are the measurements behind its "what remains and why".

    python -m benchmarks.breakdown                      # every part
    python -m benchmarks.breakdown overhead trpo-update # some parts

Parts (1 torch thread, CartPole-v1):
  overhead     one Collector step of 8 envs (as the trainer builds it, and with TorchRL's default trajectory
               ids) and one PPO minibatch step (256) against a plain gymnasium + torch loop doing the same work
               (same network and sampling; the same loss in bare torch, clip and Adam on the same tensors)
  plain-loop   REINFORCE training frames/s (configs/reinforce_cartpole.yaml: 4000-frame batches,
               reward-to-go, one Adam step per batch) against the minimal gymnasium + torch loop, 8 and 32 envs
  backends     A2C training frames/s (configs/a2c_cartpole.yaml) with each way of batching the 8 envs
               (``env.backend``) and the build + first reset time (one run each)
  trpo-update  one TRPO update on the same 2048-transition batch (configs/trpo_cartpole.yaml: 15 CG
               iterations, δ 0.01, damping 0.1, backtracking 0.8 × 10, 10 critic epochs of 128) against
               sb3-contrib's ``TRPO.train`` on its own 2048-step rollout, both restored to the same
               parameters before every timed update (needs the ``bench`` extra)
  shape-checks what the losses' shape checks cost: a PPO minibatch step (256, configs/ppo_cartpole.yaml's
               loss) and an A2C update (40 transitions, configs/a2c_cartpole.yaml) with the losses as they
               are against the same losses with every check skipped
  trpo-fps     TRPO training frames/s on CartPole-v1 with configs/trpo_cartpole.yaml's settings on both
               sides (8 envs × 256 steps per update; the harness's TRPO cell runs each side's own tuned
               settings instead), 51,200 frames, rounds interleaved
  collector, collector-parts, finite-check, minibatch, direct-calls, compile
               the fast paths against their references (benchmarks/fast_paths.py: the fused transforms on
               Hopper × 1 against TorchRL's and a plain loop, and split inside the loop; the finite check on
               CartPole × 8; the PPO minibatch step against bare torch, Adam fused against foreach; the losses'
               direct network calls and one parameter group against the stock calls and one group per
               network; optim.compile's PPO update against the eager one on CartPole and Hopper)
"""
from __future__ import annotations

import argparse
import copy
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

from pg_torchrl.app.config import load_config
from pg_torchrl.app.trainer import Trainer

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
QUIET = ["logger.backend=none", "logger.progress=false", "logger.checkpoint_interval=0"]


def _interleaved(fns: dict, rounds: int, calls: int, per_call: int = 1) -> dict:
    """Median ms per unit of work of each zero-argument function, rounds alternating between them (and which
    goes first)."""
    for fn in fns.values():
        for _ in range(3):  # warm-up
            fn()
    times = {name: [] for name in fns}
    for r in range(rounds):
        for name, fn in list(fns.items())[:: 1 if r % 2 == 0 else -1]:  # alternate who goes first
            start = time.perf_counter()
            for _ in range(calls):
                fn()
            times[name].append(1e3 * (time.perf_counter() - start) / calls / per_call)
    return {name: statistics.median(t) for name, t in times.items()}


def part_overhead(rounds: int) -> None:
    import gymnasium as gym
    from torchrl.collectors import Collector
    from torchrl.objectives.value import GAE

    from pg_torchrl.app.collectors import local_collector
    from pg_torchrl.envs import make_env
    from pg_torchrl.models import make_actor_critic
    from pg_torchrl.objectives import PPOClipLoss
    from pg_torchrl.updates import gradient_step

    torch.manual_seed(0)
    env = make_env("CartPole-v1", 8, seed=0)
    actor, critic = make_actor_critic(env)
    # as the trainer builds it (no trajectory ids, the devices named), and TorchRL's default beside it
    collector = local_collector(env, actor, frames_per_batch=256, total_frames=-1)
    batches = iter(collector)
    stock_env = make_env("CartPole-v1", 8, seed=0)
    stock = Collector(stock_env, actor, frames_per_batch=256, total_frames=-1, auto_register_policy_transforms=False)
    stock_batches = iter(stock)
    net, cnet = actor.module[0].module, critic.module
    venv = gym.make_vec("CartPole-v1", num_envs=8, vectorization_mode="vector_entry_point")
    obs_np = [venv.reset(seed=0)[0]]

    def plain_collect():  # 32 steps of 8 envs, like one 256-frame Collector batch
        with torch.no_grad():
            for _ in range(32):
                dist = torch.distributions.Categorical(logits=net(torch.as_tensor(obs_np[0], dtype=torch.float32)))
                action = dist.sample()
                dist.log_prob(action)
                obs_np[0] = venv.step(action.numpy())[0]

    batch = next(batches)
    GAE(gamma=0.98, lmbda=0.8, value_network=critic, vectorized=True)(batch)
    loss = PPOClipLoss(actor, critic, normalize_advantage=True, diagnostics=False)
    flat = batch.reshape(-1).select(*loss.in_keys)
    params = list(loss.parameters())
    optim = torch.optim.Adam(params, lr=1e-5, eps=1e-5, fused=True)
    obs, act, old = flat["observation"], flat["action"], flat["action_log_prob"]
    adv, tgt = flat["advantage"].squeeze(-1), flat["value_target"].squeeze(-1)

    def plain_step():
        logp = torch.log_softmax(net(obs), -1).gather(-1, act[:, None]).squeeze(-1)
        r = (logp - old).exp()
        a = (adv - adv.mean()) / adv.std()
        objective = -torch.minimum(r * a, r.clamp(0.8, 1.2) * a).mean()
        total = objective + 0.5 * (cnet(obs).squeeze(-1) - tgt).pow(2).mean()
        optim.zero_grad()
        total.backward()
        torch.nn.utils.clip_grad_norm_(params, 0.5)
        optim.step()

    collect = _interleaved({"ours": lambda: next(batches), "plain": plain_collect, "stock": lambda: next(stock_batches)},
                           rounds, calls=10, per_call=32)
    update = _interleaved({"ours": lambda: gradient_step(loss(flat), optim, params, 0.5, 1), "plain": plain_step},
                          rounds, calls=200)
    collector.shutdown()
    stock.shutdown()
    print(f"## overhead: ms per step, median of {rounds} interleaved rounds\n")
    print("| what | pg_torchrl | plain gymnasium + torch | ratio |")
    print("|---|---:|---:|---:|")
    for name, m in (("collector step (8 envs)", collect), ("PPO minibatch step (256)", update)):
        print(f"| {name} | {m['ours']:.3f} | {m['plain']:.3f} | {m['ours'] / m['plain']:.2f}× |")
    print(f"| collector step, TorchRL's default (trajectory ids) | {collect['stock']:.3f} | {collect['plain']:.3f} | "
          f"{collect['stock'] / collect['plain']:.2f}× |")
    print()


def _reinforce_plain_loop(total_frames: int, num_envs: int, seed: int, frames_per_batch: int = 4000) -> dict:
    """The minimum REINFORCE loop: numpy env steps, a torch forward per step, returns by a backward loop, one
    loss. It trains on the cut pieces of episodes at the batch ends instead of carrying them over (slightly
    less work than ours)."""
    from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv

    torch.manual_seed(seed)
    env = CartPoleVectorEnv(num_envs=num_envs)  # NEXT_STEP autoreset: the step after a done is a reset
    policy = nn.Sequential(nn.Linear(4, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, 2))
    optim = torch.optim.Adam(policy.parameters(), lr=1e-2)
    obs, _ = env.reset(seed=seed)
    steps = frames_per_batch // num_envs
    frames, collect_s = 0, 0.0
    prev_done = np.zeros(num_envs, dtype=bool)
    start = time.perf_counter()
    while frames < total_frames:
        t0 = time.perf_counter()
        obs_buf = np.zeros((steps, num_envs, 4), np.float32)
        act_buf = np.zeros((steps, num_envs), np.int64)
        rew_buf = np.zeros((steps, num_envs), np.float32)
        done_buf = np.zeros((steps, num_envs), bool)
        valid = np.zeros((steps, num_envs), bool)
        for t in range(steps):
            with torch.no_grad():
                action = torch.distributions.Categorical(logits=policy(torch.from_numpy(obs))).sample().numpy()
            obs_buf[t], act_buf[t], valid[t] = obs, action, ~prev_done
            obs, r, te, tr, _ = env.step(action)
            rew_buf[t], done_buf[t] = r, te | tr
            prev_done = te | tr
        collect_s += time.perf_counter() - t0
        ret = np.zeros_like(rew_buf)
        acc = np.zeros(num_envs, np.float32)
        for t in reversed(range(steps)):  # G_t = r_t + γ G_{t+1} (1 − done_t)
            acc = rew_buf[t] + 0.99 * acc * (~done_buf[t])
            ret[t] = acc
        m = valid.reshape(-1)
        adv = torch.from_numpy(ret.reshape(-1)[m])
        adv = (adv - adv.mean()) / adv.std().clamp_min(1e-8)
        logp = torch.distributions.Categorical(logits=policy(torch.from_numpy(obs_buf.reshape(-1, 4)[m]))).log_prob(
            torch.from_numpy(act_buf.reshape(-1)[m]))
        loss = -(logp * adv).mean()
        optim.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        optim.step()
        frames += steps * num_envs
    wall = time.perf_counter() - start
    return {"fps": frames / wall, "collect_fps": frames / collect_s,
            "update_ms": 1e3 * (wall - collect_s) / (frames / frames_per_batch)}


def _reinforce_ours(total_frames: int, num_envs: int, seed: int) -> dict:
    cfg = load_config(CONFIGS / "reinforce_cartpole.yaml", [
        *QUIET, f"collector.total_frames={total_frames}", f"seed={seed}", f"env.num_envs={num_envs}",
        "eval.interval=0", "eval.episodes=1"])
    s = Trainer(cfg, run_dir=tempfile.mkdtemp()).train()
    return {"fps": s["fps"], "collect_fps": total_frames / (s["train_seconds"] - s["update_seconds"]),
            "update_ms": 1e3 * s["update_seconds"] / (total_frames / cfg.collector.frames_per_batch)}


def part_plain_loop(rounds: int, frames: int = 200_000, envs=(8, 32)) -> None:
    results: dict[tuple[str, int], list[dict]] = {}
    for r in range(rounds):
        for n in envs:
            results.setdefault(("pg_torchrl Trainer", n), []).append(_reinforce_ours(frames, n, r))
            results.setdefault(("plain gymnasium + torch", n), []).append(_reinforce_plain_loop(frames, n, r))
    print(f"## plain-loop: REINFORCE on CartPole-v1, {frames} frames per run, median of {rounds} rounds\n")
    print("| implementation | envs | training frames/s | collection frames/s | update ms / batch | ours / plain |")
    print("|---|---:|---:|---:|---:|---:|")
    for (name, n), rs in results.items():
        m = {k: statistics.median(x[k] for x in rs) for k in rs[0]}
        plain = statistics.median(x["fps"] for x in results[("plain gymnasium + torch", n)])
        ratio = f"{m['fps'] / plain:.2f}" if name.startswith("pg_torchrl") else ""
        print(f"| {name} | {n} | {m['fps']:.0f} | {m['collect_fps']:.0f} | {m['update_ms']:.1f} | {ratio} |")
    print()


def part_backends(rounds: int, frames: int = 20_000) -> None:
    print(f"## backends: pg_torchrl A2C on CartPole-v1, 8 envs, {frames} frames\n")
    print("| env.backend | build + first reset (s) | training frames/s |")
    print("|---|---:|---:|")
    for backend in ("vector", "serial", "gym", "parallel"):
        cfg = load_config(CONFIGS / "a2c_cartpole.yaml", [
            *QUIET, f"collector.total_frames={frames}", f"env.backend={backend}", "eval.interval=0",
            "eval.episodes=1"])
        start = time.perf_counter()
        trainer = Trainer(cfg, run_dir=tempfile.mkdtemp())
        build = time.perf_counter() - start
        print(f"| {backend} | {build:.1f} | {trainer.train()['fps']:.0f} |", flush=True)
    print()


def part_trpo_update(rounds: int) -> None:
    from sb3_contrib import TRPO
    from stable_baselines3.common.env_util import make_vec_env
    from torchrl.collectors import Collector

    trainer = Trainer(load_config(CONFIGS / "trpo_cartpole.yaml", QUIET), run_dir=tempfile.mkdtemp())
    collector = Collector(trainer.env, trainer.actor, frames_per_batch=2048, total_frames=2048,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    model = TRPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=8, seed=0), n_steps=256, seed=0, device="cpu",
                 verbose=0, batch_size=128, n_critic_updates=10, learning_rate=1e-3, gae_lambda=0.95,
                 cg_max_steps=15, cg_damping=0.1, target_kl=0.01, line_search_shrinking_factor=0.8,
                 line_search_max_iter=10)
    _, callback = model._setup_learn(2048, None)
    callback.on_training_start(locals(), globals())
    model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)
    # every timed update starts from the same parameters: a drifted policy would change the line search's work
    ours_state = copy.deepcopy((trainer.actor.state_dict(), trainer.critic.state_dict(), trainer.update.state_dict()))
    sb3_state = copy.deepcopy((model.policy.state_dict(), model.policy.optimizer.state_dict()))

    def ours():
        trainer.actor.load_state_dict(ours_state[0])
        trainer.critic.load_state_dict(ours_state[1])
        trainer.update.load_state_dict(ours_state[2])
        trainer.update(batch.clone())

    def sb3():
        model.policy.load_state_dict(sb3_state[0])
        model.policy.optimizer.load_state_dict(sb3_state[1])
        model.train()

    m = _interleaved({"ours": ours, "sb3": sb3}, rounds, calls=1)
    print(f"## trpo-update: one TRPO update on a 2048-transition CartPole batch, median of {rounds}\n")
    print("| implementation | ms per update | speed vs sb3-contrib |")
    print("|---|---:|---:|")
    print(f"| pg_torchrl | {m['ours']:.0f} | {m['sb3'] / m['ours']:.2f}× |")
    print(f"| sb3-contrib 2.9 | {m['sb3']:.0f} | 1.00× |\n")


def part_trpo_fps(rounds: int, frames: int = 51_200) -> None:
    from sb3_contrib import TRPO
    from stable_baselines3.common.env_util import make_vec_env

    ours, theirs = [], []
    for r in range(rounds):
        cfg = load_config(CONFIGS / "trpo_cartpole.yaml", [*QUIET, f"collector.total_frames={frames}", f"seed={r}",
                                                            "eval.interval=0", "eval.episodes=1"])
        ours.append(Trainer(cfg, run_dir=tempfile.mkdtemp()).train()["fps"])
        model = TRPO("MlpPolicy", make_vec_env("CartPole-v1", n_envs=8, seed=r), n_steps=256, seed=r, device="cpu",
                     verbose=0, batch_size=128, n_critic_updates=10, learning_rate=1e-3, gae_lambda=0.95,
                     cg_max_steps=15, cg_damping=0.1, target_kl=0.01, line_search_shrinking_factor=0.8,
                     line_search_max_iter=10)
        t = time.perf_counter()
        model.learn(total_timesteps=frames)
        theirs.append(model.num_timesteps / (time.perf_counter() - t))
    o, s = statistics.median(ours), statistics.median(theirs)
    print(f"## trpo-fps: TRPO training frames/s on CartPole-v1, same settings, {frames} frames, {rounds} rounds\n")
    print("| implementation | frames/s per round | median | vs sb3-contrib |")
    print("|---|---|---:|---:|")
    print(f"| pg_torchrl | {', '.join(f'{x:.0f}' for x in ours)} | {o:.0f} | {o / s:.2f}× |")
    print(f"| sb3-contrib 2.9 | {', '.join(f'{x:.0f}' for x in theirs)} | {s:.0f} | 1.00× |\n")


def _unchecked(loss):
    """A context in which ``loss`` runs without its shape checks (the kernels' and the base class's): the
    same arithmetic, nothing compared."""
    import contextlib

    from pg_torchrl.objectives import functional
    from pg_torchrl.objectives.functional import standardize

    def batch_and_advantage(td):
        adv = td.get(loss.tensor_keys.advantage).detach()
        return td, standardize(adv) if loss.normalize_advantage else adv

    def log_prob(td, dist):
        return dist.log_prob(td.get(loss.tensor_keys.action)).reshape(*td.batch_size, -1).sum(-1, keepdim=True)

    def old_log_prob(td, dist):
        return td.get(loss.tensor_keys.sample_log_prob).reshape(*td.batch_size, -1).sum(-1, keepdim=True)

    def critic_value(td):
        value = loss.critic_network(td.select(*loss.critic_network.in_keys)).get(loss.tensor_keys.value)
        return value, td.get(loss.tensor_keys.value_target).detach()

    @contextlib.contextmanager
    def context():
        check = functional._check_same_shape
        functional._check_same_shape = lambda **_: None
        loss._batch_and_advantage, loss._log_prob = batch_and_advantage, log_prob
        loss._old_log_prob, loss._critic_value = old_log_prob, critic_value
        try:
            yield
        finally:
            functional._check_same_shape = check
            for name in ("_batch_and_advantage", "_log_prob", "_old_log_prob", "_critic_value"):
                delattr(loss, name)

    return context


def part_shape_checks(rounds: int) -> None:
    from torchrl.collectors import Collector

    rows = []
    for name, config, minibatch in (("PPO minibatch step (256)", "ppo_cartpole.yaml", None),
                                    ("A2C update (40 transitions)", "a2c_cartpole.yaml", None)):
        trainer = Trainer(load_config(CONFIGS / config, QUIET), run_dir=tempfile.mkdtemp())
        fpb = trainer.cfg.collector.frames_per_batch
        collector = Collector(trainer.env, trainer.actor, frames_per_batch=fpb, total_frames=fpb,
                              auto_register_policy_transforms=False)
        batch = next(iter(collector))
        collector.shutdown()
        trainer.estimator(batch)
        flat = batch.reshape(-1).select(*trainer.loss.in_keys)
        update, loss = trainer.update, trainer.loss
        for group in update.optimizer.param_groups:
            group["lr"] = 1e-7  # keep the parameters (nearly) where they are over thousands of steps
        unchecked = _unchecked(loss)

        def step():
            from pg_torchrl.updates import gradient_step

            gradient_step(loss.terms(flat, diagnostics=False), update.optimizer, update.params,
                          trainer.cfg.optim.max_grad_norm, 1)

        def step_unchecked():
            with unchecked():
                step()

        rows.append((name, _interleaved({"checked": step, "unchecked": step_unchecked}, rounds, calls=500)))
        trainer.close()
    print(f"## shape-checks: ms per step, median of {rounds} interleaved rounds\n")
    print("| what | with the checks | checks skipped | cost of the checks |")
    print("|---|---:|---:|---:|")
    for name, m in rows:
        print(f"| {name} | {m['checked']:.3f} | {m['unchecked']:.3f} | "
              f"{100 * (m['checked'] / m['unchecked'] - 1):+.1f}% |")
    print()


def _fast_path(name: str):
    def part(rounds: int) -> None:
        from benchmarks import fast_paths

        getattr(fast_paths, name)(rounds)
    return part


PARTS = {"overhead": part_overhead, "plain-loop": part_plain_loop, "backends": part_backends,
         "shape-checks": part_shape_checks, "trpo-update": part_trpo_update, "trpo-fps": part_trpo_fps,
         "collector": _fast_path("part_collector"), "finite-check": _fast_path("part_finite_check"),
         "minibatch": _fast_path("part_minibatch"), "direct-calls": _fast_path("part_direct_calls"),
         "compile": _fast_path("part_compile"), "collector-parts": _fast_path("part_collector_parts")}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("parts", nargs="*", metavar="part", help=f"any of {list(PARTS)} (default: all)")
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args(argv)
    unknown = sorted(set(args.parts) - set(PARTS))
    if unknown:
        parser.error(f"unknown parts {unknown}; known: {list(PARTS)}")
    torch.set_num_threads(1)
    for name in args.parts or PARTS:
        PARTS[name](args.rounds)


if __name__ == "__main__":
    main()
