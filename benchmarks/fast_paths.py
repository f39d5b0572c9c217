"""The fast paths' measurements, run through ``python -m benchmarks.breakdown <part>`` (1 torch thread, rounds
interleaved, medians):

  collector    one Collector step at RL Zoo's MuJoCo setting (Hopper-v5, 1 env, running observation and
               reward normalization, 256×256 tanh-normal policy): the transforms fused into VectorGymEnv's
               step, the same transforms as TorchRL transforms (TransformedEnv), and a plain gymnasium loop
               with the same policy (no normalization)
  collector-parts
               the same fused collector step split inside the running loop (policy, env step, gymnasium's own
               step, TorchRL's rollout) against the plain loop's policy and env
  finite-check one Collector step of CartPole ×8 (64×64 policy) with env.check_finite on and off
  minibatch    one PPO minibatch step (256 of 2048, configs/ppo_cartpole.yaml's loss: slice, loss, backward,
               clip, Adam) as PPOUpdate runs it, against bare torch on the same networks and tensors; and
               Adam fused=True against foreach=True (the same step)
  direct-calls the losses' and estimators' direct network calls (PolicyActor.get_dist, value._base.module_output)
               against the stock TensorDict calls (patched back in, same process): an A2C update
               (configs/a2c_{hopper,cartpole}.yaml, one 5-step batch) and a PPO minibatch step
               (configs/ppo_{hopper,cartpole}.yaml's minibatch size); and each config's optimizer step
               with one parameter group for both networks (equal rates) against one per network
  compile      optim.compile: one whole PPO update (configs/ppo_cartpole.yaml and configs/ppo_hopper.yaml:
               GAE, epochs × minibatches) eager against torch.compile'd (inductor), both from the same
               parameters on the same batches; the first compiled update with an empty code cache and with a
               warm one; from how many frames it pays
"""
from __future__ import annotations

import statistics
import time

import torch

from benchmarks.breakdown import _interleaved
from pg_torchrl.app.trainer import frozen_heap

__all__ = ["part_collector", "part_collector_parts", "part_finite_check", "part_minibatch", "part_direct_calls",
           "part_compile"]


def _collector(env, actor, frames):
    from pg_torchrl.app.collectors import local_collector

    c = local_collector(env, actor, frames_per_batch=frames, total_frames=-1)  # as a run builds it
    return c, iter(c)


def _table(title: str, rows: list[tuple[str, float, float]], ref: str) -> None:
    print(f"## {title}\n\n| what | ms per step | / {ref} |\n|---|---:|---:|")
    for name, ms, base in rows:
        print(f"| {name} | {ms:.3f} | {ms / base:.2f}× |")
    print()


def part_collector(rounds: int, env_id: str = "Hopper-v5", steps: int = 64) -> None:
    import gymnasium as gym

    from pg_torchrl.envs import RewardNormalization, RunningObsNorm, VectorGymEnv, add_run_transforms, make_env
    from pg_torchrl.envs import make_vector_env
    from pg_torchrl.models import make_actor

    torch.manual_seed(0)
    shape = gym.make(env_id).observation_space.shape

    def norms():
        return dict(obs_norm=RunningObsNorm(shape), reward_norm=RewardNormalization(gamma=0.99, num_envs=1))

    fused = make_env(env_id, 1, seed=0, **norms())
    stock = add_run_transforms(VectorGymEnv(make_vector_env(env_id, 1), check_finite=False), **norms())
    stock.set_seed(0)
    actor = make_actor(fused, hidden_sizes=(256, 256))
    collectors = {"fused": _collector(fused, actor, steps), "torchrl": _collector(stock, actor, steps)}
    net = actor.module[0].module  # obs -> (loc, scale) as the actor computes them
    plain_env = gym.make(env_id)
    obs = [plain_env.reset(seed=0)[0]]

    def plain():  # the same policy's forward and tanh-normal sample, gymnasium's step, its reset
        with torch.no_grad():
            for _ in range(steps):
                loc, scale = net(torch.as_tensor(obs[0], dtype=torch.float32)[None])
                dist = torch.distributions.Normal(loc, scale)
                u = dist.sample()
                dist.log_prob(u)
                o, _, te, tr, _ = plain_env.step(torch.tanh(u)[0].numpy())
                obs[0] = plain_env.reset()[0] if te or tr else o

    fns = {name: (lambda it=it: next(it)) for name, (_, it) in collectors.items()}
    with frozen_heap():  # all three as the trainer's loop runs (a plain loop's garbage collection costs too)
        m = _interleaved({**fns, "plain": plain}, rounds, calls=5, per_call=steps)
    for c, _ in collectors.values():
        c.shutdown()
    _table(f"collector step, {env_id} × 1, obs + reward normalization, heap frozen as in the trainer's loop: median "
           f"of {rounds} interleaved rounds",
           [("fused into VectorGymEnv", m["fused"], m["plain"]), ("TorchRL transforms", m["torchrl"], m["plain"]),
            ("plain gymnasium loop, same policy", m["plain"], m["plain"])], "plain")


def part_finite_check(rounds: int, steps: int = 32) -> None:
    from pg_torchrl.envs import make_env
    from pg_torchrl.models import make_actor

    torch.manual_seed(0)
    env = make_env("CartPole-v1", 8, seed=0)
    actor = make_actor(env)
    c, it = _collector(env, actor, 8 * steps)

    def batch(check: bool):  # one collector over one env: only the flag differs between the two
        env.check_finite = check
        next(it)

    m = _interleaved({"on": lambda: batch(True), "off": lambda: batch(False)}, rounds, calls=20, per_call=steps)
    c.shutdown()
    _table(f"finite check, CartPole × 8 collector step: median of {rounds} interleaved rounds",
           [("check_finite on", m["on"], m["off"]), ("check_finite off", m["off"], m["off"])], "off")


def part_minibatch(rounds: int, n: int = 2048, size: int = 256) -> None:
    from torchrl.objectives.value import GAE

    from pg_torchrl.data import Minibatches
    from pg_torchrl.envs import make_env
    from pg_torchrl.models import make_actor_critic
    from pg_torchrl.objectives import PPOClipLoss
    from pg_torchrl.updates import gradient_step

    torch.manual_seed(0)
    env = make_env("CartPole-v1", 8, seed=0)
    actor, critic = make_actor_critic(env)
    c, it = _collector(env, actor, n)
    batch = next(it)
    c.shutdown()
    GAE(gamma=0.98, lmbda=0.8, value_network=critic, vectorized=True)(batch)
    loss = PPOClipLoss(actor, critic, normalize_advantage=True)
    flat = batch.reshape(-1).select(*loss.in_keys)
    params = list(loss.parameters())
    optims = {kind: torch.optim.Adam(params, lr=1e-5, eps=1e-5, **{kind: True}) for kind in ("fused", "foreach")}
    minibatches = Minibatches(epochs=10**9, num_minibatches=n // size)
    ours_mb = minibatches(flat)
    net, cnet = actor.module[0].module, critic.module
    obs, act, old = flat["observation"], flat["action"], flat["action_log_prob"]
    adv, tgt = flat["advantage"].squeeze(-1), flat["value_target"].squeeze(-1)
    perm, pos = [torch.randperm(n)], [0]

    def plain():
        if pos[0] + size > n:
            perm[0], pos[0] = torch.randperm(n), 0
        idx = perm[0][pos[0]:pos[0] + size]
        pos[0] += size
        o, a_, lp, ad, tg = obs[idx], act[idx], old[idx], adv[idx], tgt[idx]
        logits = net(o)
        logp = torch.log_softmax(logits, -1).gather(-1, a_[:, None]).squeeze(-1)
        r = (logp - lp).exp()
        a = (ad - ad.mean()) / (ad.std() + 1e-8)
        objective = -torch.minimum(r * a, r.clamp(0.8, 1.2) * a).mean()
        entropy = torch.distributions.Categorical(logits=logits).entropy().mean()
        total = objective + 0.5 * (cnet(o).squeeze(-1) - tg).pow(2).mean() - 0.0 * entropy
        optims["fused"].zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(params, 0.5)
        optims["fused"].step()

    def ours(kind="fused"):
        gradient_step(loss.terms(next(ours_mb), diagnostics=False), optims[kind], params, 0.5, 1)

    m = _interleaved({"ours": ours, "plain": plain, "ours_foreach": lambda: ours("foreach")}, rounds, calls=100)
    _table(f"PPO minibatch step ({size} of {n}, CartPole 64×64): median of {rounds} interleaved rounds",
           [("pg_torchrl (Minibatches + loss.terms + gradient_step), Adam fused", m["ours"], m["plain"]),
            ("the same, Adam foreach", m["ours_foreach"], m["plain"]),
            ("bare torch, Adam fused", m["plain"], m["plain"])], "bare torch")


def part_direct_calls(rounds: int, configs=("a2c_hopper.yaml", "a2c_cartpole.yaml", "ppo_hopper.yaml",
                                            "ppo_cartpole.yaml")) -> None:
    import tempfile

    from torchrl.modules import ProbabilisticActor

    from benchmarks.breakdown import CONFIGS, QUIET
    from pg_torchrl import models
    from pg_torchrl.app.collectors import make_collector
    from pg_torchrl.app.config import load_config
    from pg_torchrl.app.trainer import Trainer
    from pg_torchrl.objectives import terms
    from pg_torchrl.updates import gradient_step
    from pg_torchrl.value import _base

    direct = (models.PolicyActor.get_dist, _base.module_output)

    def stock_output(net, td, key):
        return net(td.select(*net.in_keys, strict=False)).get(key)

    def calls(on: bool) -> None:
        models.PolicyActor.get_dist = direct[0] if on else ProbabilisticActor.get_dist
        _base.module_output = terms.module_output = direct[1] if on else stock_output

    rows = []
    try:
        for config in configs:
            cfg = load_config(CONFIGS / config, QUIET)
            t = Trainer(cfg, run_dir=tempfile.mkdtemp())
            fpb = cfg.collector.frames_per_batch
            c = make_collector(cfg, t.env, t.actor, total_frames=fpb, frames=0, make_worker_env=t.parts.make_worker_env)
            batch = next(iter(c))
            c.shutdown()
            u = t.update
            u.lr_schedule = None
            for group in u.optimizer.param_groups:
                group["lr"] = 1e-9  # the parameters stay (nearly) where they are over the timed steps
            if cfg.algorithm == "a2c":
                what = f"A2C update ({fpb} frames)"

                def step():
                    u(batch.clone())
            else:
                u.estimate(batch)
                mb = batch.reshape(-1)[: fpb // cfg.optim.num_minibatches].select(*u.loss.in_keys)
                what = f"PPO minibatch step ({mb.numel()} of {fpb})"

                def step():
                    gradient_step(u.loss.terms(mb, diagnostics=False), u.optimizer, u.params,
                                  cfg.optim.max_grad_norm, 1)

            def with_calls(on):
                def run():
                    calls(on)
                    step()
                return run

            m = _interleaved({"direct": with_calls(True), "stock": with_calls(False)}, rounds, calls=100)
            calls(True)
            step()  # the gradients the optimizer steps below read
            one = u.optimizer
            actor_ids = {id(p) for p in t.actor.parameters()}
            split = [[p for p in u.params if id(p) in actor_ids], [p for p in u.params if id(p) not in actor_ids]]
            settings = {k: v for k, v in one.param_groups[0].items() if k != "params"}
            two = type(one)([{"params": p} for p in split if p], **settings)
            g = _interleaved({"one": one.step, "two": two.step}, rounds, calls=200)
            rows.append((config, what, m, g))
            t.close()
    finally:
        calls(True)
    print(f"## direct network calls and one parameter group: ms, median of {rounds} interleaved rounds\n\n"
          "| config | what | stock calls | direct calls | ratio | optimizer step, one group per network | one group "
          "| ratio |\n|---|---|---:|---:|---:|---:|---:|---:|")
    for config, what, m, g in rows:
        print(f"| {config} | {what} | {m['stock']:.3f} | {m['direct']:.3f} | {m['direct'] / m['stock']:.2f}× | "
              f"{g['two']:.3f} | {g['one']:.3f} | {g['one'] / g['two']:.2f}× |")
    print()


def part_compile(rounds: int, configs=("ppo_cartpole.yaml", "ppo_hopper.yaml"), batches: int = 4) -> None:
    import os
    import tempfile
    import time

    from benchmarks.breakdown import CONFIGS, QUIET
    from pg_torchrl.app.collectors import make_collector
    from pg_torchrl.app.config import load_config
    from pg_torchrl.app.trainer import Trainer

    print(f"## optim.compile: one PPO update (ms), eager and compiled, median of {rounds} interleaved rounds\n\n"
          "| config | frames per batch | eager | compiled | ratio | first compiled update, empty cache / warm "
          "(s) | pays after (frames), empty / warm | saved per 1M frames (s) |\n|---|---:|---:|---:|---:|---:|---:|---:|")
    cache = os.environ.get("TORCHINDUCTOR_CACHE_DIR")
    try:
        for config in configs:
            cfg = load_config(CONFIGS / config, QUIET)
            fpb = cfg.collector.frames_per_batch
            eager, compiled = (Trainer(cfg, run_dir=tempfile.mkdtemp()) for _ in range(2))  # same seed: same nets
            c = make_collector(cfg, eager.env, eager.actor, total_frames=batches * fpb, frames=0,
                               make_worker_env=eager.parts.make_worker_env)
            data = [b.clone() for b in c]
            c.shutdown()
            compiled.update.compile()
            firsts = []
            for _ in ("empty", "warm"):  # a fresh compile each time; the second finds the first's code on disk
                os.environ["TORCHINDUCTOR_CACHE_DIR"] = cache_dir = cache_dir if firsts else tempfile.mkdtemp()
                torch._dynamo.reset()
                start = time.perf_counter()
                compiled.update(data[0].clone())
                firsts.append(time.perf_counter() - start)
            k = [0]

            def batch():
                k[0] += 1
                return data[k[0] % len(data)].clone()

            m = _interleaved({"eager": lambda: eager.update(batch()), "compiled": lambda: compiled.update(batch())},
                             rounds, calls=3)
            saved = (m["eager"] - m["compiled"]) / 1e3  # s per batch
            compile_s = [f - m["compiled"] / 1e3 for f in firsts]
            pays = " / ".join(f"{s_ / saved * fpb:,.0f}" if saved > 0 else "never" for s_ in compile_s)
            print(f"| {config} | {fpb} | {m['eager']:.1f} | {m['compiled']:.1f} | {m['compiled'] / m['eager']:.2f}× | "
                  f"{firsts[0]:.1f} / {firsts[1]:.1f} | {pays} | {saved * 1e6 / fpb:.0f} |")
    finally:
        torch._dynamo.reset()
        if cache is None:
            os.environ.pop("TORCHINDUCTOR_CACHE_DIR", None)
        else:
            os.environ["TORCHINDUCTOR_CACHE_DIR"] = cache
    print()


def _timed(acc: dict, name: str, fn):
    """``fn`` with its wall time added to ``acc[name]`` (seconds) at every call."""
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        out = fn(*args, **kwargs)
        acc[name] = acc.get(name, 0.0) + time.perf_counter() - start
        return out
    return wrapper


def part_collector_parts(rounds: int, env_id: str = "Hopper-v5", batch: int = 512, batches: int = 8) -> None:
    """The collector step of :func:`part_collector` (fused normalizations) split inside the running loop:
    its policy call, its env's ``step_and_maybe_reset`` and, within that, gymnasium's own step of the sub-env,
    each timed where the collector calls it; against the plain loop's policy (forward, ``Normal`` sample and
    log-prob, tanh) and env (gymnasium's step and reset). Timed alone (``timeit``), a call costs 2–4× less than
    here, between two MuJoCo steps."""
    import gymnasium as gym

    from pg_torchrl.envs import RewardNormalization, RunningObsNorm, make_env
    from pg_torchrl.models import make_actor

    torch.manual_seed(0)
    shape = gym.make(env_id).observation_space.shape
    env = make_env(env_id, 1, seed=0, obs_norm=RunningObsNorm(shape),
                   reward_norm=RewardNormalization(gamma=0.99, num_envs=1))
    actor = make_actor(env, hidden_sizes=(256, 256))
    ours: dict = {}
    actor.forward = _timed(ours, "policy", actor.forward)  # instance attributes: the collector calls these
    env.step_and_maybe_reset = _timed(ours, "env", env.step_and_maybe_reset)
    sub = env.vec_env.envs[0]
    sub.step = _timed(ours, "gymnasium step", sub.step)
    c, it = _collector(env, actor, batch)
    net = actor.module[0].module
    plain_env, plain = gym.make(env_id), {}
    obs = [plain_env.reset(seed=0)[0]]

    def plain_batch():
        with torch.no_grad():
            for _ in range(batch):
                start = time.perf_counter()
                loc, scale = net(torch.as_tensor(obs[0], dtype=torch.float32)[None])
                dist = torch.distributions.Normal(loc, scale)
                u = dist.sample()
                dist.log_prob(u)
                action = torch.tanh(u)[0].numpy()
                mid = time.perf_counter()
                o, _, te, tr, _ = plain_env.step(action)
                obs[0] = plain_env.reset()[0] if te or tr else o
                plain["policy"] = plain.get("policy", 0.0) + mid - start
                plain["env"] = plain.get("env", 0.0) + time.perf_counter() - mid

    rows = {name: [] for name in ("policy", "env", "gymnasium step", "the rest", "total", "plain policy",
                                  "plain env", "plain total")}
    next(it)
    plain_batch()  # warm-up
    with frozen_heap():  # both as the trainer's loop runs
        for _ in range(rounds):
            for acc, run, prefix in ((ours, lambda: next(it), ""), (plain, plain_batch, "plain ")):
                acc.clear()
                start = time.perf_counter()
                for _ in range(batches):
                    run()
                total = time.perf_counter() - start
                for name, value in list(acc.items()) + [("total", total)]:
                    rows[prefix + name].append(1e6 * value / (batch * batches))
            rows["the rest"].append(rows["total"][-1] - rows["policy"][-1] - rows["env"][-1])
    c.shutdown()
    m = {name: statistics.median(v) for name, v in rows.items()}
    print(f"## collector step inside the loop, {env_id} × 1, fused normalizations, heap frozen: µs a step, median of "
          f"{rounds} rounds of {batches} × {batch} steps\n\n| part | collector | plain loop |\n|---|---:|---:|")
    print(f"| policy | {m['policy']:.0f} | {m['plain policy']:.0f} |")
    print(f"| env step (and reset) | {m['env']:.0f} | {m['plain env']:.0f} |")
    print(f"| of it, gymnasium's step of the sub-env | {m['gymnasium step']:.0f} | |")
    print(f"| the collector's own (TorchRL's rollout) | {m['the rest']:.0f} | |")
    print(f"| total | {m['total']:.0f} | {m['plain total']:.0f} ({m['total'] / m['plain total']:.2f}×) |\n")
