"""Training frames/s against the number of envs and of worker processes: pg_torchrl against Stable-Baselines3
(``DummyVecEnv``: one process; ``SubprocVecEnv``: one process per env) at the same PPO settings, and the plain
gymnasium + torch collection loop as the limit. Each measurement runs in a fresh process, one at a time.

    python -m benchmarks.scaling                          # CartPole-v1, 8 / 64 / 256 / 1024 envs (minutes)
    python -m benchmarks.scaling --envs 8 64 --mujoco     # also HalfCheetah-v5 (gymnasium[mujoco], envpool)
    python -m benchmarks.scaling --resume scaling.json    # continue an interrupted run (results kept there)
    python -m benchmarks.scaling --rounds 3               # each measurement 3 times, the order alternating

PPO settings, the same on both sides (RL Zoo's CartPole-v1 settings with the batch scaled by the envs): 32
steps per env per batch, 20 epochs of 256-sample minibatches, γ 0.98, λ 0.8, lr 1e-3 and clip 0.2 annealed
linearly, Adam ε 1e-5, vf_coef 0.5, max_grad_norm 0.5, 64×64 tanh nets (a Normal policy for continuous
actions, as SB3's), 1 torch thread. ``num_envs`` is the
total: with 2 workers each steps half of them. A run is at least ``--frames`` frames and 2 batches; its
frames/s counts collection and updates (start-up, evaluation excluded on both sides). The plain loop only
collects (the policy samples, the vector env steps): it bounds what any training loop reaches.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SB3_MAX_SUBPROC = 64  # SubprocVecEnv starts one process per env: beyond this it does not fit 2 cores


def _frames(num_envs: int, frames: int, steps: int = 32) -> tuple[int, int]:
    fpb = steps * num_envs
    return fpb, max(2, -(-frames // fpb)) * fpb


def job_ours(env_id: str, num_envs: int, workers: int, frames: int, backend: str = "vector") -> dict:
    from pg_torchrl.app.config import load_config
    from pg_torchrl.app.trainer import Trainer

    fpb, total = _frames(num_envs, frames)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = load_config(CONFIGS / "ppo_cartpole.yaml", [
            f"env.id={env_id}", f"env.num_envs={num_envs // workers}", f"env.backend={backend}",
            f"collector.num_workers={workers}", f"collector.frames_per_batch={fpb}",
            f"collector.total_frames={total}", f"optim.num_minibatches={fpb // 256}", "eval.interval=0",
            "eval.episodes=1", "logger.backend=none", "logger.progress=false", "logger.checkpoint_interval=0",
            f"logger.run_dir={tmp}", *(["model.continuous_distribution=normal"] if env_id != "CartPole-v1" else [])])
        summary = Trainer(cfg).train()
    return {"fps": summary["fps"], "frames": summary["frames"]}


def job_sb3(env_id: str, num_envs: int, vec: str, frames: int) -> dict:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    torch.set_num_threads(1)
    _, total = _frames(num_envs, frames)
    env = make_vec_env(env_id, n_envs=num_envs, seed=0,
                       vec_env_cls=SubprocVecEnv if vec == "subproc" else DummyVecEnv)
    lin = lambda x: (lambda p: p * x)
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=256, n_epochs=20, gamma=0.98, gae_lambda=0.8,
                ent_coef=0.0, learning_rate=lin(1e-3), clip_range=lin(0.2), vf_coef=0.5, max_grad_norm=0.5,
                policy_kwargs={"optimizer_kwargs": {"eps": 1e-5}}, device="cpu", seed=0, verbose=0)

    class Clock(BaseCallback):
        def _on_training_start(self):
            self.start = time.perf_counter()

        def _on_step(self):
            return True

    clock = Clock()
    model.learn(total, callback=clock)
    seconds = time.perf_counter() - clock.start
    env.close()
    return {"fps": model.num_timesteps / seconds, "frames": model.num_timesteps}


def job_plain(env_id: str, num_envs: int, frames: int) -> dict:
    """The limit: a vector env and the same 64×64 policy sampling, nothing else."""
    import gymnasium as gym
    import torch
    from torch import nn

    torch.set_num_threads(1)
    env = gym.make_vec(env_id, num_envs=num_envs,
                       vectorization_mode="vector_entry_point" if env_id == "CartPole-v1" else "sync")
    n_obs = env.single_observation_space.shape[0]
    discrete = isinstance(env.single_action_space, gym.spaces.Discrete)
    n_out = env.single_action_space.n if discrete else env.single_action_space.shape[0]
    net = nn.Sequential(nn.Linear(n_obs, 64), nn.Tanh(), nn.Linear(64, 64), nn.Tanh(), nn.Linear(64, n_out))
    obs, _ = env.reset(seed=0)
    steps = max(64, frames // num_envs)
    start = time.perf_counter()
    with torch.no_grad():
        for _ in range(steps):
            out = net(torch.as_tensor(obs, dtype=torch.float32))
            dist = torch.distributions.Categorical(logits=out) if discrete else torch.distributions.Normal(out, 1.0)
            action = dist.sample()
            dist.log_prob(action)
            obs = env.step(action.numpy())[0]
    return {"fps": steps * num_envs / (time.perf_counter() - start), "frames": steps * num_envs}


JOBS = {"ours": job_ours, "sb3": job_sb3, "plain": job_plain}


def plan(envs: list[int], workers: list[int], mujoco: bool) -> list[dict]:
    specs = []
    for env_id, sizes in [("CartPole-v1", envs)] + ([("HalfCheetah-v5", [8])] if mujoco else []):
        for n in sizes:
            for w in workers:
                if n % w == 0:
                    specs.append({"kind": "ours", "env_id": env_id, "num_envs": n, "workers": w})
            if env_id != "CartPole-v1":
                specs.append({"kind": "ours", "env_id": env_id, "num_envs": n, "workers": 1, "backend": "envpool"})
            specs.append({"kind": "sb3", "env_id": env_id, "num_envs": n, "vec": "dummy"})
            if n <= SB3_MAX_SUBPROC:
                specs.append({"kind": "sb3", "env_id": env_id, "num_envs": n, "vec": "subproc"})
            specs.append({"kind": "plain", "env_id": env_id, "num_envs": n})
    return specs


def _key(spec: dict, round_: int) -> str:
    return json.dumps({**spec, "round": round_}, sort_keys=True)


def run_job(spec: dict, frames: int) -> dict:
    out = subprocess.run([sys.executable, "-m", "benchmarks.scaling", "--job", json.dumps({**spec, "frames": frames})],
                         capture_output=True, text=True, check=False)
    if out.returncode:
        raise RuntimeError(f"{spec} failed:\n{out.stderr[-3000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _label(spec: dict) -> str:
    if spec["kind"] == "ours":
        extra = f", {spec['backend']}" if spec.get("backend", "vector") != "vector" else ""
        return f"pg_torchrl, {spec['workers']} worker{'s' if spec['workers'] > 1 else ''}{extra}"
    if spec["kind"] == "sb3":
        return f"SB3 {'SubprocVecEnv' if spec['vec'] == 'subproc' else 'DummyVecEnv'}"
    return "plain loop (collection only)"


def markdown(results: dict[str, dict]) -> str:
    """One table per env id: the median over rounds of each measurement."""
    fps: dict[str, list[float]] = {}
    for key, value in results.items():
        spec = json.loads(key)
        spec.pop("round")
        fps.setdefault(json.dumps(spec, sort_keys=True), []).append(value["fps"])
    median = {k: statistics.median(v) for k, v in fps.items()}
    rounds = max(len(v) for v in fps.values())
    specs = [json.loads(k) for k in median]
    lines = [f"median of {rounds} round{'s' if rounds > 1 else ''} (the order reversed every other round)", ""]
    for env_id in dict.fromkeys(s["env_id"] for s in specs):
        mine = [s for s in specs if s["env_id"] == env_id]
        columns = list(dict.fromkeys(_label(s) for s in mine))
        sizes = sorted({s["num_envs"] for s in mine})
        lines += [f"### {env_id}: PPO training frames/s", "",
                  "| envs | " + " | ".join(columns) + " | best ours / best SB3 |",
                  "|---:|" + "---:|" * (len(columns) + 1)]
        for n in sizes:
            cells, ours, sb3 = {}, [], []
            for s in (s for s in mine if s["num_envs"] == n):
                value = median[json.dumps(s, sort_keys=True)]
                cells[_label(s)] = f"{value:,.0f}"
                (ours if s["kind"] == "ours" else sb3 if s["kind"] == "sb3" else []).append(value)
            ratio = f"{max(ours) / max(sb3):.2f}×" if ours and sb3 else "—"
            lines.append(f"| {n} | " + " | ".join(cells.get(c, "—") for c in columns) + f" | {ratio} |")
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", type=int, nargs="+", default=[8, 64, 256, 1024])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--frames", type=int, default=20_480, help="at least this many frames a run (default 20480)")
    parser.add_argument("--mujoco", action="store_true", help="also HalfCheetah-v5 with 8 envs")
    parser.add_argument("--rounds", type=int, default=2, help="each measurement this many times (default 2)")
    parser.add_argument("--resume", type=Path, help="a JSON file: results are saved there and kept on a rerun")
    parser.add_argument("--job", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.job:
        spec = json.loads(args.job)
        kind = spec.pop("kind")
        print(json.dumps(JOBS[kind](**spec)))
        return
    results = json.loads(args.resume.read_text()) if args.resume and args.resume.exists() else {}
    specs = plan(args.envs, args.workers, args.mujoco)
    for r in range(args.rounds):
        for spec in specs[:: 1 if r % 2 == 0 else -1]:
            key = _key(spec, r)
            if key in results:
                continue
            results[key] = run_job(spec, args.frames)
            print(f"round {r}: {_label(spec)}, {spec['env_id']} × {spec['num_envs']}: "
                  f"{results[key]['fps']:,.0f} frames/s", file=sys.stderr, flush=True)
            if args.resume:
                args.resume.write_text(json.dumps(results, indent=1))
    print(markdown(results))


if __name__ == "__main__":
    main()
