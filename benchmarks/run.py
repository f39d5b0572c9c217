"""One benchmark harness: pg_torchrl against Stable-Baselines3 / sb3-contrib (and TorchRL's own ClipPPOLoss where
a pipeline of it exists) per (algorithm, env) cell, several seeds, peers interleaved within each seed.

    python -m benchmarks.run --suite quick            # CartPole cells, 1 seed, short budgets (a few minutes)
    python -m benchmarks.run --suite full             # every cell, 3 seeds, RL Zoo's budgets (~100 min on 2 cores);
                                                      # rewrites docs/benchmarks.md's table and its curves
    python -m benchmarks.run --suite full --cells ppo/CartPole-v1 a2c/MountainCar-v0 --seeds 0 1
    python -m benchmarks.run --suite speed            # training frames/s at RL Zoo's settings, every CartPole cell and
                                                      # the nine MuJoCo cells, 2 rounds, with the collector and
                                                      # minibatch floors; rewrites docs/benchmarks.md's speed table
    python -m benchmarks.run --suite mujoco --jobs 2 --commit --resume  # PPO, TRPO × Hopper, HalfCheetah,
                                                      # Walker2d (-v5; the mujoco extra), 3 seeds, RL Zoo's 1M budgets;
                                                      # queued two at a time, one core each; each run saves every 100k
                                                      # steps and --resume continues it; the records go to
                                                      # docs/results/mujoco.json (the runs it lacks are run), each
                                                      # committed as it finishes (the A2C cells: --cells a2c/Hopper-v5)

Each run is its own subprocess (its peak memory is its own). Per run: training frames/s (collection and
update separately), env steps and training seconds to the cell's threshold (deterministic evaluation, 10
episodes, every ``eval_every`` steps; evaluation time excluded), final evaluation mean ± std, peak RSS, and the
evaluation curve. Results go to ``--json`` (default ``runs/benchmarks/<suite>.json``; ``--suite mujoco``:
``docs/results/mujoco.json``, the saves under ``runs/``), a markdown table to
stdout and ``--markdown`` (RL Zoo's format: mean ± std of the final evaluation, steps; with the ratios to the
peers), into the suite's block of ``--update-doc`` (``docs/benchmarks.md``), and learning
curves with the seed spread to ``--plots``.

``--jobs 2`` runs two runs at a time, each subprocess pinned to its own core (``os.sched_setaffinity``) with one
torch / BLAS thread, so each sees one core as in a one-at-a-time run and the wall time halves. ``--schedule
paired`` (the default but for ``--suite mujoco``) starts the runs of one (cell, seed) — ours and its peer —
together, and the next pair when both are done: frames/s on the same load. ``--schedule queue`` (``--suite
mujoco``'s default) gives a core the next run as soon as its own finishes, the peers' seeds after the first
last. ``--resume`` keeps the saved runs as usual. The MuJoCo cells also show RL Zoo's
published score for the (algorithm, env) (``ZOO_SCORES``: rl-baselines3-zoo ``benchmark.md``, one trained
agent, the -v3 env) as a reference row; their thresholds (Hopper 1000, HalfCheetah 1500, Walker2d 1000) are
our own picks, the final return is what they are judged by.

Settings: ours are the configs named per cell (``configs/``); the peers use RL Zoo's published
hyperparameters for that (algorithm, env) (rl-baselines3-zoo ``hyperparams/{ppo,a2c,trpo}.yml``), with
VecNormalize where RL Zoo sets ``normalize`` (the γ of its return: the algorithm's, as RL Zoo passes it); RL
Zoo's gSDE entries (Pendulum, MountainCarContinuous) run with gSDE on the SB3 side. REINFORCE has no SB3 peer.
Where our config does the peer's computation (``Cell.same_settings``: PPO and A2C on CartPole, and the nine
MuJoCo cells, whose updates tests/test_sb3_parity.py finds equal to the peers') frames/s compares like with
like; elsewhere it compares two tuned setups. Every table row names its env implementation:
ours steps gymnasium's envs through ``VectorGymEnv`` (numpy ``CartPoleVectorEnv`` for CartPole, a ``SyncVectorEnv``
otherwise), SB3 gymnasium's envs through ``DummyVecEnv``, TorchRL-native a ``SerialEnv`` of ``GymEnv``.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from pg_torchrl.app._io import atomic_write
from pg_torchrl.app.algorithms import ALGORITHMS, load

ROOT = Path(__file__).resolve().parents[1]
THRESHOLDS = {"CartPole-v1": 475.0, "MountainCar-v0": -110.0, "Pendulum-v1": -200.0, "MountainCarContinuous-v0": 90.0}
# MuJoCo: our own picks, a gait that gets somewhere (no published source; the final return is the measure there)
THRESHOLDS.update({"Hopper-v5": 1000.0, "HalfCheetah-v5": 1500.0, "Walker2d-v5": 1000.0})
SAVE_EVERY = 100_000  # env steps between the saves of a run that has its own directory (ours and SB3's)
# the records of the suites that run for days (--suite mujoco): committed as runs finish, so a machine lost
# mid-suite loses only its unfinished runs; their saves and curves' plots stay under runs/ (never committed)
RESULTS = ROOT / "docs" / "results"


@dataclass(frozen=True)
class Cell:
    algorithm: str
    env_id: str
    config: str  # ours, under configs/
    eval_every: int  # env steps between evaluations (a multiple of our batch)
    frames: dict  # suite -> env steps per run
    sb3: dict | None = None  # RL Zoo hyperparameters for the peer (None: no peer)
    torchrl_native: bool = False
    same_settings: bool = False  # our config does the peer's computation (frames/s compares like with like)
    variant: str = ""  # a second config of ours for the same (algorithm, env): named <algorithm>/<env>@<variant>

    @property
    def name(self) -> str:
        return f"{self.algorithm}/{self.env_id}" + (f"@{self.variant}" if self.variant else "")


def lin(x: float) -> dict:
    return {"linear": x}


# RL Zoo's policy_kwargs of its tuned PPO MuJoCo entries (Hopper-v4, HalfCheetah-v4)
_ZOO_256 = {"log_std_init": -2, "ortho_init": False, "activation_fn": torch.nn.ReLU,
            "net_arch": {"pi": [256, 256], "vf": [256, 256]}}


CELLS = [
    Cell("ppo", "CartPole-v1", "ppo_cartpole.yaml", 5120, {"quick": 20480, "full": 100096, "speed": 100096},
         dict(n_envs=8, n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.98, n_epochs=20, ent_coef=0.0,
              learning_rate=lin(1e-3), clip_range=lin(0.2)), torchrl_native=True, same_settings=True),
    Cell("a2c", "CartPole-v1", "a2c_cartpole.yaml", 10000, {"quick": 20000, "full": 500000, "speed": 200000},
         dict(n_envs=8, ent_coef=0.0), same_settings=True),
    Cell("trpo", "CartPole-v1", "trpo_cartpole.yaml", 10240, {"quick": 20480, "full": 100352, "speed": 100352},
         dict(n_envs=2, n_steps=512, batch_size=512, cg_damping=1e-3, gae_lambda=0.98, gamma=0.99,
              learning_rate=1e-3, n_critic_updates=20)),
    Cell("reinforce", "CartPole-v1", "reinforce_cartpole.yaml", 8000, {"quick": 24000, "full": 200000,
                                                                          "speed": 200000}),
    Cell("ppo_kl", "CartPole-v1", "ppo_kl_cartpole.yaml", 5120, {"quick": 20480, "full": 100096, "speed": 100096}),
    Cell("ppo", "MountainCar-v0", "ppo_mountaincar.yaml", 10240, {"quick": 10240, "full": 1003520},
         dict(normalize=True, n_envs=16, n_steps=16, gae_lambda=0.98, gamma=0.99, n_epochs=4, ent_coef=0.0)),
    Cell("a2c", "MountainCar-v0", "a2c_mountaincar_rlzoo.yaml", 10240, {"quick": 10240, "full": 1003520},
         dict(normalize=True, n_envs=16, ent_coef=0.0)),
    Cell("trpo", "MountainCar-v0", "trpo_mountaincar_rlzoo.yaml", 10240, {"quick": 10240, "full": 100352},
         dict(normalize=True, n_envs=2, n_steps=1024, n_critic_updates=20)),
    Cell("reinforce", "MountainCar-v0", "reinforce_mountaincar.yaml", 10240, {"quick": 10240, "full": 307200}),
    Cell("ppo", "Pendulum-v1", "ppo_pendulum.yaml", 20480, {"quick": 20480, "full": 102400},
         dict(n_envs=4, n_steps=1024, gae_lambda=0.95, gamma=0.9, n_epochs=10, ent_coef=0.0, learning_rate=1e-3,
              clip_range=0.2, use_sde=True, sde_sample_freq=4)),
    Cell("a2c", "Pendulum-v1", "a2c_pendulum.yaml", 20480, {"quick": 20480, "full": 1003520},
         dict(normalize=True, n_envs=8, ent_coef=0.0, max_grad_norm=0.5, n_steps=8, gae_lambda=0.9, vf_coef=0.4,
              gamma=0.9, use_rms_prop=True, normalize_advantage=False, learning_rate=lin(7e-4), use_sde=True,
              policy_kwargs=dict(log_std_init=-2, ortho_init=False))),
    Cell("trpo", "Pendulum-v1", "trpo_pendulum.yaml", 20480, {"quick": 20480, "full": 102400},
         dict(n_envs=2, n_steps=1024, gamma=0.9, n_critic_updates=15, use_sde=True, sde_sample_freq=4)),
    Cell("reinforce", "Pendulum-v1", "reinforce_pendulum.yaml", 20000, {"quick": 20000, "full": 200000}),
    Cell("ppo", "MountainCarContinuous-v0", "ppo_mountaincar_continuous.yaml", 4096, {"quick": 4096, "full": 20480},
         dict(normalize=True, n_envs=1, batch_size=256, n_steps=8, gamma=0.9999, learning_rate=7.77e-5,
              ent_coef=0.00429, clip_range=0.1, n_epochs=10, gae_lambda=0.9, max_grad_norm=5, vf_coef=0.19,
              use_sde=True, policy_kwargs=dict(log_std_init=-3.29, ortho_init=False))),
    Cell("a2c", "MountainCarContinuous-v0", "a2c_mountaincar_continuous.yaml", 10000, {"quick": 10000, "full": 100000},
         dict(normalize=True, n_envs=4, n_steps=100, ent_coef=0.0, use_sde=True, sde_sample_freq=16,
              policy_kwargs=dict(log_std_init=0.0, ortho_init=False))),
    Cell("trpo", "MountainCarContinuous-v0", "trpo_mountaincar_continuous.yaml", 10240, {"quick": 12288,
         "full": 53248}, dict(normalize=True, n_envs=2, use_sde=True, sde_sample_freq=4)),
    Cell("reinforce", "MountainCarContinuous-v0", "reinforce_mountaincar_continuous.yaml", 10240,
         {"quick": 10240, "full": 102400}),
    # MuJoCo (the mujoco extra), rl-baselines3-zoo @ 22e3ff2 hyperparams/{ppo,trpo,a2c}.yml, the -v4 entries
    *[Cell("ppo", f"{env}-v5", f"ppo_{env.lower()}.yaml", 51200, {"mujoco": 1000448, "speed": 51200},
           dict(normalize=True, n_envs=1, n_steps=512, **zoo), same_settings=True) for env, zoo in (
        ("Hopper", dict(batch_size=32, gamma=0.999, learning_rate=9.80828e-05, ent_coef=0.00229519, clip_range=0.2,
                        n_epochs=5, gae_lambda=0.99, max_grad_norm=0.7, vf_coef=0.835671, policy_kwargs=_ZOO_256)),
        ("HalfCheetah", dict(batch_size=64, gamma=0.98, learning_rate=2.0633e-05, ent_coef=0.000401762,
                             clip_range=0.1, n_epochs=20, gae_lambda=0.92, max_grad_norm=0.8, vf_coef=0.58096,
                             policy_kwargs=_ZOO_256)),
        ("Walker2d", dict(batch_size=32, gamma=0.99, learning_rate=5.05041e-05, ent_coef=0.000585045, clip_range=0.1,
                          n_epochs=20, gae_lambda=0.95, max_grad_norm=1.0, vf_coef=0.871923)))],
    # CleanRL's ppo_continuous_action settings (its benchmark: 2383 ± 272 on Hopper-v4 at 1M), ours only
    Cell("ppo", "Hopper-v5", "ppo_hopper_cleanrl.yaml", 51200, {"mujoco": 1001472}, variant="cleanrl"),
    *[Cell("trpo", f"{env}-v5", f"trpo_{env.lower()}.yaml", 51200, {"mujoco": 1001472, "speed": 51200},
           dict(normalize=True, n_envs=2, n_steps=1024, batch_size=128, gamma=0.99, gae_lambda=0.95,
                sub_sampling_factor=1, cg_max_steps=25, cg_damping=0.1, n_critic_updates=20, learning_rate=1e-3,
                **({"target_kl": 0.04} if env == "HalfCheetah" else {})), same_settings=True)
      for env in ("Hopper", "HalfCheetah", "Walker2d")],
    *[Cell("a2c", f"{env}-v5", f"a2c_{env.lower()}.yaml", 51200, {"mujoco": 1000000, "speed": 51200},
           dict(normalize=True, n_envs=1), same_settings=True)
      for env in ("Hopper", "HalfCheetah", "Walker2d")],
]
CELLS_BY_NAME = {c.name: c for c in CELLS}
_unknown = [c.name for c in CELLS if c.algorithm not in ALGORITHMS]
assert not _unknown, f"cells of algorithms the registry does not have: {_unknown}"
_no_peer = [c.name for c in CELLS if c.sb3 and ALGORITHMS[c.algorithm].peer is None]
assert not _no_peer, f"cells with peer settings for an algorithm that declares no peer: {_no_peer}"


# SB3's MlpPolicy (on-policy) where a cell's policy_kwargs say nothing
SB3_POLICY = {"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": torch.nn.Tanh, "log_std_init": 0.0,
              "ortho_init": True}


def policy_as_sb3(model) -> dict:
    """Our ``model`` section as SB3's ``policy_kwargs`` (the keys of ``SB3_POLICY``): separate networks of
    ``hidden_sizes``, the activation's class, the log-std's start, orthogonal init or PyTorch's."""
    activation = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}.get(model.activation, model.activation)
    return {"net_arch": {"pi": list(model.hidden_sizes), "vf": list(model.hidden_sizes)}, "activation_fn": activation,
            "log_std_init": model.init_log_std, "ortho_init": model.init == "orthogonal"}


def settings_mismatch(cell: Cell) -> dict:
    """``{key: (ours as the peer's kwargs, the cell's)}`` where a ``same_settings`` cell's peer kwargs differ
    from what our config maps to (the algorithm's ``Peer.kwargs``), and ``policy_kwargs.KEY`` where its policy
    (``SB3_POLICY`` updated by the cell's ``policy_kwargs``) differs from our ``model`` section, or ``model.*``
    where SB3's policy has no counterpart (shared layers; a Box action not clipped-Normal); empty when they
    agree."""
    from pg_torchrl.app.config import load_config

    cfg = load_config(ROOT / "configs" / cell.config)
    sb3 = cell.sb3 or {}
    ours = ALGORITHMS[cell.algorithm].peer.kwargs(cfg)
    out = {k: (ours[k], v) for k, v in sb3.items() if k in ours and ours[k] != v}
    policy, theirs = policy_as_sb3(cfg.model), {**SB3_POLICY, **sb3.get("policy_kwargs", {})}
    out.update({f"policy_kwargs.{k}": (policy.get(k), v) for k, v in theirs.items() if policy.get(k) != v})
    if cfg.model.shared:
        out["model.shared"] = (True, False)
    if _box_actions(cell.env_id) and cfg.model.continuous_distribution != "normal_clipped":
        out["model.continuous_distribution"] = (cfg.model.continuous_distribution, "normal_clipped")
    return out


def _box_actions(env_id: str) -> bool:
    import gymnasium as gym

    env = gym.make(env_id)
    box = isinstance(env.action_space, gym.spaces.Box)
    env.close()
    return box
SUITES = {
    "quick": dict(cells=[c.name for c in CELLS if c.env_id == "CartPole-v1"], seeds=[0]),
    "full": dict(cells=[c.name for c in CELLS if "full" in c.frames], seeds=[0, 1, 2]),
    # training frames/s at RL Zoo's settings: every CartPole cell and the nine MuJoCo cells, 2 rounds (seeds),
    # the runner order reversed in the second; then the collector and minibatch floors (benchmarks.fast_paths)
    "speed": dict(cells=[c.name for c in CELLS if "speed" in c.frames], seeds=[0, 1]),
    # the mujoco extra; PPO and TRPO (the A2C cells run with --cells a2c/Hopper-v5 ...)
    "mujoco": dict(cells=[c.name for c in CELLS if "mujoco" in c.frames and c.algorithm != "a2c"], seeds=[0, 1, 2]),
}
# RL Zoo's published scores (rl-baselines3-zoo @ 22e3ff2, benchmark.md, last changed in 61a0d13: one trained agent
# per row, its deterministic policy over ~150k steps): (mean, std over episodes, the env version it was trained on)
ZOO_SCORES = {
    "ppo/Hopper-v5": (2410.435, 10.026, "Hopper-v3"), "ppo/HalfCheetah-v5": (5819.099, 663.530, "HalfCheetah-v3"),
    "ppo/Walker2d-v5": (3478.798, 821.708, "Walker2d-v3"),
    "trpo/Hopper-v5": (3618.386, 356.768, "Hopper-v3"), "trpo/HalfCheetah-v5": (1785.476, 68.672, "HalfCheetah-v3"),
    "trpo/Walker2d-v5": (4933.148, 1452.538, "Walker2d-v3"),
    "a2c/Hopper-v5": (733.454, 376.574, "Hopper-v3"), "a2c/HalfCheetah-v5": (3041.174, 157.265, "HalfCheetah-v3"),
    "a2c/Walker2d-v5": (581.835, 127.597, "Walker2d-v3"),
}


@dataclass
class Result:
    cell: str
    implementation: str
    env_impl: str
    seed: int
    frames: int
    fps: float  # training frames/s, evaluation excluded
    collect_fps: float
    update_ms_per_batch: float
    steps_to_threshold: int | None
    seconds_to_threshold: float | None
    final_mean: float
    final_std: float
    peak_rss_mb: float
    curve: list = field(default_factory=list)  # [(env steps, mean eval return)]
    resumed_at: list = field(default_factory=list)  # env steps at which the run was continued from its save


def _first(curve, threshold):
    return next(((s, t) for s, m, t in curve if m >= threshold), (None, None))


def run_ours(cell: Cell, frames: int, seed: int, overrides: tuple[str, ...] = (), run_dir: str | None = None) -> Result:
    """Our config of ``cell`` (with ``overrides``, e.g. an ablation's) for ``frames`` steps at ``seed``.
    ``run_dir``: the run's own directory, checkpointed every ~``SAVE_EVERY`` steps; a checkpoint already there
    is resumed (exactly: the trainer's resume), so a killed suite continues its long runs with ``--resume``."""
    from pg_torchrl.app.config import load_config
    from pg_torchrl.app.trainer import Trainer, trainer_from_checkpoint

    resumed_at = []
    if run_dir is not None and (Path(run_dir) / "checkpoint.pt").is_file():
        trainer, state = trainer_from_checkpoint(run_dir, resume=True)
        resumed_at = [*json.loads((Path(run_dir) / "resumed_at.json").read_text() or "[]"), state["frames"]] \
            if (Path(run_dir) / "resumed_at.json").is_file() else [state["frames"]]
        atomic_write(Path(run_dir) / "resumed_at.json", lambda f: f.write(json.dumps(resumed_at).encode()))
        print(f"resuming {cell.name} seed {seed} at {state['frames']} frames from {run_dir}", file=sys.stderr,
              flush=True)
        cfg = trainer.cfg
    else:
        path = ROOT / "configs" / cell.config
        fpb = load_config(path, list(overrides)).collector.frames_per_batch
        every = max(1, round(SAVE_EVERY / fpb)) if run_dir is not None else 0
        # a directory without a checkpoint holds a run killed before its first save: nothing to continue
        fresh = ["logger.overwrite=true"] if run_dir is not None and Path(run_dir).exists() else []
        cfg = load_config(path, [
            *overrides, *fresh, "logger.backend=none", "logger.progress=false", f"logger.checkpoint_interval={every}",
            "eval.episodes=10", f"collector.total_frames={frames}", f"seed={seed}",
            f"eval.interval={cell.eval_every // fpb}"])
        trainer = Trainer(cfg, run_dir=run_dir or tempfile.mkdtemp())
    s = trainer.train()
    h = trainer.history
    # the whole run's training time and its updates' share, across resumes (evaluations excluded)
    train_seconds, update_seconds = trainer.seconds, trainer.update_seconds
    batches = s["frames"] / cfg.collector.frames_per_batch
    curve = [(f, r, t) for f, r, t in zip(h.eval_frames, h.eval_return, h.eval_seconds)]
    steps, secs = _first(curve, THRESHOLDS[cell.env_id])
    env_impl = "CartPoleVectorEnv (numpy)" if cell.env_id == "CartPole-v1" else "SyncVectorEnv"
    return Result(cell.name, "pg_torchrl", env_impl, seed, s["frames"], s["frames"] / train_seconds,
                  s["frames"] / max(train_seconds - update_seconds, 1e-9), 1e3 * update_seconds / batches,
                  steps, secs, s["eval_return"], s["eval_return_std"], _peak_mb(), [c[:2] for c in curve],
                  resumed_at)


def run_sb3(cell: Cell, frames: int, seed: int, run_dir: str | None = None, log_dir: str | None = None) -> Result:
    """The peer at RL Zoo's settings. ``run_dir``: saved every ~``SAVE_EVERY`` steps (after an update: the
    model, its VecNormalize, the clock and the curve) and continued from there when it holds a save. SB3 saves
    no env state, so a continued run restarts its envs' episodes (and is not identical to an uninterrupted
    one); its schedules continue from its step count. ``log_dir``: SB3's CSV logger there (``progress.csv``:
    what the algorithm records per update, and ``diag/sigma``, the policy's geometric-mean σ =
    exp(mean log σ) as it starts each rollout, where its log-std is a parameter; ``benchmarks.diagnose``)."""
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecNormalize

    if cell.same_settings and (mismatch := settings_mismatch(cell)):
        raise ValueError(f"{cell.name}: same_settings, but the peer's kwargs differ from our config's "
                         f"{{key: (ours, the cell's)}}: {mismatch}")
    kwargs = dict(cell.sb3)
    normalize, n_envs = kwargs.pop("normalize", False), kwargs.pop("n_envs")
    for key, value in list(kwargs.items()):
        if isinstance(value, dict) and "linear" in value:
            kwargs[key] = (lambda start: (lambda remaining: remaining * start))(value["linear"])
    Algo = load(ALGORITHMS[cell.algorithm].peer.cls)  # the algorithm's declared peer
    saved = Path(run_dir) if run_dir is not None else None
    state = _sb3_saved(saved)
    env = make_vec_env(cell.env_id, n_envs=n_envs, seed=seed if state is None else seed + state["num_timesteps"])
    eval_env = make_vec_env(cell.env_id, n_envs=1, seed=seed + 10_000)
    if normalize:  # RL Zoo passes the algorithm's γ to VecNormalize's return (exp_manager.py)
        env = (VecNormalize(env, gamma=kwargs.get("gamma", 0.99)) if state is None
               else VecNormalize.load(str(saved / "vecnormalize.pkl"), env))
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False)
    if state is None:
        model = Algo("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kwargs)
    else:  # the schedules are the cell's functions again (not unpickled code)
        custom = {k: kwargs[k] for k in ("learning_rate", "clip_range") if k in kwargs}
        model = Algo.load(str(saved / "model.zip"), env=env, device="cpu", custom_objects=custom)
        model.set_random_seed(seed + model.num_timesteps)
        print(f"resuming {cell.name} {Algo.__name__} seed {seed} at {model.num_timesteps} steps from {saved}",
              file=sys.stderr, flush=True)
    if log_dir is not None:  # draws nothing: the run is the same
        from stable_baselines3.common.logger import configure

        model.set_logger(configure(log_dir, ["csv"]))

    class Clock(BaseCallback):
        """Evaluations every ``eval_every`` steps and saves with their time kept out; collection time per
        rollout; what a continued run needs of them in ``clock.json``."""

        def __init__(self, state: dict | None):
            super().__init__()
            state = state or {}
            self.curve = [tuple(c) for c in state.get("curve", [])]
            self.before = state.get("seconds", 0.0)  # training seconds of the run's earlier parts
            self.collect_time = state.get("collect_time", 0.0)
            self.next = state.get("next_eval", cell.eval_every)
            self.next_save = state.get("next_save", SAVE_EVERY)
            self.excluded = 0.0  # evaluations and saves, this part
            self.resumed_at = [*state.get("resumed_at", []), state["num_timesteps"]] if state else []

        def _on_training_start(self):
            self.start = time.perf_counter()

        def _on_rollout_start(self):  # after the previous rollout's update: a consistent point to save
            if saved is not None and self.model.num_timesteps >= self.next_save:
                self.save()
            self.rollout_start, self.excluded_at_rollout_start = time.perf_counter(), self.excluded
            if log_dir is not None and not model.use_sde and isinstance(getattr(model.policy, "log_std", None),
                                                                          torch.nn.Parameter):
                self.logger.record("diag/sigma", float(model.policy.log_std.detach().mean().exp()))

        def _on_rollout_end(self):
            excluded = self.excluded - self.excluded_at_rollout_start
            self.collect_time += time.perf_counter() - self.rollout_start - excluded

        def _on_step(self):
            if self.num_timesteps >= self.next:
                self.next += cell.eval_every
                self.curve.append((self.num_timesteps, self.evaluate(), self.clock()))
            return True

        def clock(self):
            return self.before + time.perf_counter() - self.start - self.excluded

        def evaluate(self):
            t = time.perf_counter()
            if normalize:
                eval_env.obs_rms = env.obs_rms
            mean, std = evaluate_policy(model, eval_env, n_eval_episodes=10, deterministic=True)
            self.excluded += time.perf_counter() - t
            self.last_std = float(std)
            return float(mean)

        def save(self):
            t = time.perf_counter()
            while self.next_save <= self.model.num_timesteps:
                self.next_save += SAVE_EVERY
            record = {"num_timesteps": self.model.num_timesteps, "curve": self.curve, "seconds": self.clock(),
                      "collect_time": self.collect_time, "next_eval": self.next, "next_save": self.next_save,
                      "resumed_at": self.resumed_at}
            model.save(str(saved / "model.tmp.zip"))
            os.replace(saved / "model.tmp.zip", saved / "model.zip")
            if normalize:
                env.save(str(saved / "vecnormalize.tmp.pkl"))
                os.replace(saved / "vecnormalize.tmp.pkl", saved / "vecnormalize.pkl")
            # written last: a save killed halfway leaves a clock.json that does not match model.zip
            atomic_write(saved / "clock.json", lambda f: f.write(json.dumps(record).encode()))
            self.excluded += time.perf_counter() - t

    cb = Clock(state)
    model.learn(total_timesteps=frames - model.num_timesteps, callback=cb, reset_num_timesteps=state is None)
    frames = model.num_timesteps  # SB3 finishes its last rollout (the cells' budgets are whole rollouts)
    seconds = cb.clock()
    final = cb.evaluate()
    steps, secs = _first(cb.curve, THRESHOLDS[cell.env_id])
    n_updates = max(frames / (n_envs * model.n_steps), 1)
    env_impl = "DummyVecEnv" + (" + VecNormalize" if normalize else "")
    return Result(cell.name, implementation(cell, "sb3"), env_impl, seed, frames, frames / seconds,
                  frames / max(cb.collect_time, 1e-9), 1e3 * (seconds - cb.collect_time) / n_updates,
                  steps, secs, final, cb.last_std, _peak_mb(), [c[:2] for c in cb.curve], cb.resumed_at)


def _sb3_saved(saved: Path | None) -> dict | None:
    """The clock state of a complete SB3 save in ``saved`` (None: none there, or one killed halfway)."""
    if saved is None or not (saved / "clock.json").is_file() or not (saved / "model.zip").is_file():
        return None
    import zipfile

    state = json.loads((saved / "clock.json").read_text())
    with zipfile.ZipFile(saved / "model.zip") as z:
        data = json.loads(z.read("data"))
    return state if data.get("num_timesteps") == state["num_timesteps"] else None


def run_torchrl_native(cell: Cell, frames: int, seed: int) -> Result:
    from benchmarks.peers import torchrl_native_ppo

    r = torchrl_native_ppo(frames, seed, cell.eval_every, THRESHOLDS[cell.env_id])
    return Result(cell.name, implementation(cell, "torchrl_native"), "SerialEnv(GymEnv)", seed, frames, r["fps"],
                  float("nan"), float("nan"), r["steps"], r["seconds"], r["final"], float("nan"), _peak_mb(),
                  r["curve"])


RUNNERS = {"pg_torchrl": run_ours, "sb3": run_sb3, "torchrl_native": run_torchrl_native}


def implementation(cell: Cell, runner: str) -> str:
    """The name a runner's results carry in the table (and by which ``--resume`` recognizes them)."""
    if runner == "sb3":
        return ALGORITHMS[cell.algorithm].peer.label
    return {"pg_torchrl": "pg_torchrl", "torchrl_native": "TorchRL-native"}[runner]


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def _job(spec: str) -> None:
    """Child process: run one (cell, implementation, seed) and print its Result as the last line."""
    job = json.loads(spec)
    if job.get("cpu") is not None:  # --jobs > 1: one core each, so that side-by-side runs do not share one
        os.sched_setaffinity(0, {job["cpu"]})
    torch.set_num_threads(1)
    cell = next(c for c in CELLS if c.name == job["cell"])
    global SAVE_EVERY
    SAVE_EVERY = job.get("save_every") or SAVE_EVERY
    kwargs = {"run_dir": job["run_dir"]} if job.get("run_dir") and job["runner"] != "torchrl_native" else {}
    if job.get("log_dir") and job["runner"] == "sb3":
        kwargs["log_dir"] = job["log_dir"]
    result = RUNNERS[job["runner"]](cell, job["frames"], job["seed"], **kwargs)
    print("RESULT " + json.dumps(asdict(result)), flush=True)


def runners_of(cell: Cell, peers: list[str], round_: int) -> list[str]:
    """The runs of ``cell`` in one seed (a round): ours and its peers, in an order reversed every other
    round, so that neither side always goes first."""
    runners = ["pg_torchrl"] + (["sb3"] if cell.sb3 and "sb3" in peers else []) + \
              (["torchrl_native"] if cell.torchrl_native and "torchrl_native" in peers else [])
    return runners[::-1] if round_ % 2 else runners


def _spawn(cell: Cell, runner: str, frames: int, seed: int) -> Result:
    (result,) = _spawn_side_by_side(cell, [runner], frames, seed, jobs=1)
    if isinstance(result, RuntimeError):
        raise result
    return result


def _start(cell: Cell, runner: str, frames: int, seed: int, *, cpu: int | None, run_dir: Path | None,
           save_every: int | None, **popen) -> subprocess.Popen:
    """One run's subprocess (``benchmarks.run --job``), pinned to ``cpu`` when given, one torch / BLAS thread."""
    if run_dir is not None:
        run_dir.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}
    spec = json.dumps({"cell": cell.name, "runner": runner, "frames": frames, "seed": seed, "cpu": cpu,
                       "run_dir": str(run_dir) if run_dir else None, "save_every": save_every})
    return subprocess.Popen([sys.executable, "-m", "benchmarks.run", "--job", spec], cwd=ROOT, text=True, env=env,
                            **popen)


def _outcome(cell: Cell, runner: str, seed: int, returncode: int, stdout: str, stderr: str):
    """A finished run's Result (its last ``RESULT`` line), or a RuntimeError with the end of its stderr."""
    lines = [line for line in stdout.splitlines() if line.startswith("RESULT ")]
    if returncode != 0 or not lines:
        return RuntimeError(f"{cell.name} {runner} seed {seed} failed (exit {returncode}):\n{stderr[-3000:]}")
    return Result(**json.loads(lines[-1][len("RESULT "):]))


def _cpus(jobs: int) -> list[int]:
    cpus = sorted(os.sched_getaffinity(0))
    if jobs > len(cpus):
        raise SystemExit(f"--jobs {jobs}: only {len(cpus)} CPU(s) available to this process")
    return cpus[:jobs]


def _spawn_side_by_side(cell: Cell, runners: list[str], frames: int, seed: int, *, jobs: int,
                        run_dirs: list[Path] | None = None, save_every: int | None = None) -> list:
    """Run ``runners`` on (cell, seed), ``jobs`` subprocesses at a time, each pinned to its own core when
    ``jobs > 1`` (``os.sched_setaffinity`` in the child, 1 torch thread, 1 BLAS thread); ``run_dirs``: one
    directory per runner where it saves as it goes and continues from. Returns a Result or a RuntimeError per
    runner, in order."""
    cpus = _cpus(jobs)
    out = []
    for start in range(0, len(runners), jobs):
        procs = [(runner, _start(cell, runner, frames, seed, cpu=cpus[k] if jobs > 1 else None,
                                 run_dir=run_dirs[start + k] if run_dirs is not None else None,
                                 save_every=save_every, stdout=subprocess.PIPE, stderr=subprocess.PIPE))
                 for k, runner in enumerate(runners[start:start + jobs])]
        try:
            for runner, proc in procs:
                stdout, stderr = proc.communicate()
                out.append(_outcome(cell, runner, seed, proc.returncode, stdout, stderr))
        finally:  # interrupted (Ctrl-C, SIGTERM): no run outlives the harness
            for _, proc in procs:
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    return out


@dataclass(frozen=True)
class Run:
    """One run of a suite: ``runner`` on ``cell`` with ``seed`` for ``frames`` env steps, saving into ``run_dir``."""
    cell: Cell
    runner: str
    seed: int
    frames: int
    run_dir: Path | None = None


def queue_order(runs: list[Run], first_seed: int) -> list[Run]:
    """The order a queued suite starts its runs in: as given (seed-major), but the peers' runs of every seed
    after ``first_seed`` last: ours on every seed and the peers on one come first."""
    return sorted(runs, key=lambda r: r.runner != "pg_torchrl" and r.seed != first_seed)  # stable


def run_queue(runs: list[Run], *, jobs: int, save_every: int | None = None, poll_s: float = 0.5):
    """Start ``runs`` in order, ``jobs`` at a time, each pinned to a free core: a core that finishes a run takes
    the next one at once (no run waits for a slower neighbour). Yields ``(run, Result or RuntimeError)`` as each
    finishes. Its output goes to temporary files (a full pipe cannot stall it); interrupted (Ctrl-C, SIGTERM,
    the generator closed), it kills the runs it started."""
    pending, running = list(runs), {}  # cpu -> (run, proc, stdout file, stderr file)
    cpus = _cpus(jobs)
    try:
        while pending or running:
            for cpu in cpus:
                if cpu not in running and pending:
                    run = pending.pop(0)
                    out, err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
                    proc = _start(run.cell, run.runner, run.frames, run.seed, cpu=cpu if jobs > 1 else None,
                                  run_dir=run.run_dir, save_every=save_every, stdout=out, stderr=err)
                    running[cpu] = (run, proc, out, err)
            time.sleep(poll_s)
            for cpu, (run, proc, out, err) in list(running.items()):
                if proc.poll() is None:
                    continue
                del running[cpu]
                with out, err:
                    out.seek(0), err.seek(0)
                    yield run, _outcome(run.cell, run.runner, run.seed, proc.returncode, out.read(), err.read())
    finally:
        for run, proc, out, err in running.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            out.close(), err.close()


def _save(path: Path, results: list[Result]) -> None:
    """Rewrite the JSON after every run, atomically: an interrupt never leaves a truncated file."""
    atomic_write(path, lambda f: f.write(json.dumps([asdict(x) for x in results], indent=1).encode()))


def _commit(path: Path, added: list, runs: int) -> None:
    """``git commit`` the records file ``path`` alone, naming the ``(run, result)`` pairs just added
    (``--commit``); a failure (not a repository, a lock) is printed and the suite goes on: the records are in
    the file either way."""
    if not added:
        return
    message = f"{path.name}: " + "; ".join(f"{run.cell.name} {r.implementation} seed {run.seed}, final "
                                           f"{r.final_mean:.1f}" for run, r in added) + f" ({runs} runs)"
    git = ["git", "-C", str(path.parent)]
    done = subprocess.run(git + ["add", "--", path.name], capture_output=True, text=True)
    if done.returncode == 0:
        done = subprocess.run(git + ["commit", "-q", "-m", message, "--", path.name], capture_output=True, text=True)
    if done.returncode != 0:
        print(f"--commit: could not commit {path}: {(done.stderr or done.stdout).strip()}", file=sys.stderr, flush=True)


def _fmt(x, spec="{:.0f}"):
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else spec.format(x)


def markdown(results: list[Result], suite: str) -> str:
    """RL Zoo's table format: per (cell, implementation) the final evaluation return mean ± std over seeds,
    the env steps per run, plus speed, steps/seconds to the threshold and peak memory."""
    out = ["| algorithm | env | implementation | env implementation | final eval return (mean ± std over seeds) | "
           "timesteps | frames/s | collection frames/s | update ms / batch | steps to threshold (median; reached) | "
           "seconds to threshold (median) | peak RSS MB |",
           "|---|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    keys = list(dict.fromkeys((r.cell, r.implementation) for r in _ordered(results)))
    for cell, impl in keys:
        rows = [r for r in results if (r.cell, r.implementation) == (cell, impl)]
        finals = np.array([r.final_mean for r in rows])
        reached = [r for r in rows if r.steps_to_threshold is not None]
        steps, secs = _median_to(rows, "steps_to_threshold"), _median_to(rows, "seconds_to_threshold")
        algo, env_id = cell.split("/")
        out.append(
            f"| {algo} | {env_id} | {impl} | {rows[0].env_impl} | {finals.mean():.1f} ± {finals.std():.1f} | "
            f"{rows[0].frames} | {statistics.median(r.fps for r in rows):.0f} | "
            f"{_fmt(statistics.median(r.collect_fps for r in rows))} | "
            f"{_fmt(statistics.median(r.update_ms_per_batch for r in rows), '{:.1f}')} | "
            f"{_fmt(steps)} ({len(reached)}/{len(rows)}) | {_fmt(secs, '{:.1f}')} | "
            f"{statistics.median(r.peak_rss_mb for r in rows):.0f} |")
        if cell in ZOO_SCORES and impl == [i for c, i in keys if c == cell][-1]:
            mean, std, version = ZOO_SCORES[cell]
            out.append(f"| {algo} | {env_id} | RL Zoo, published ({version}; one agent, std over episodes) | – | "
                       f"{mean:.1f} ± {std:.1f} | 1M | – | – | – | – | – | – |")
    seeds = sorted({r.seed for r in results})
    out.append(f"\n(suite `{suite}`, seeds {seeds}; medians of the steps/seconds to the threshold count an "
               "unreached seed as infinitely many (– when that median is infinite); std over seeds with ddof = 0.)")
    return "\n".join(out)


# issue 6's speed targets: pg_torchrl's training frames/s over the peer's, CartPole-v1 (the algorithms' declarations)
SPEED_TARGETS = {f"{name}/CartPole-v1": a.peer.speed_target for name, a in ALGORITHMS.items()
                 if a.peer is not None and a.peer.speed_target is not None}
SPEED_TARGETS.update({c.name: 1.2 for c in CELLS  # issue 19's target on MuJoCo at RL Zoo's settings
                      if c.sb3 and c.env_id.split("-")[0] in ("Hopper", "HalfCheetah", "Walker2d")})


def _ordered(results: list[Result]) -> list[Result]:
    """In the order of ``CELLS`` (a resumed suite appends its runs at the end), otherwise as run."""
    order = {c.name: i for i, c in enumerate(CELLS)}
    return sorted(results, key=lambda r: order.get(r.cell, len(order)))


def _median_to(rows: list[Result], field: str = "steps_to_threshold") -> float | None:
    """Median over seeds of the steps (or seconds) to the threshold, an unreached seed counting as infinitely
    many; None when that median is infinite (half the seeds or more did not reach it)."""
    m = statistics.median(np.inf if getattr(r, field) is None else getattr(r, field) for r in rows)
    return None if not np.isfinite(m) else m


def ratios(results: list[Result], suite: str | None = None) -> str:
    """Per cell with a peer: median frames/s of pg_torchrl over the peer's (and the target where issue 6 set
    one), median steps to the threshold of each (unreached seeds count as infinite), final returns (means over
    seeds). ``suite="mujoco"``: no speed verdicts (its runs take days, paused and resumed on a shared machine:
    their wall-time frames/s are no speed measurement; ``--suite speed`` is), and the final return judged
    instead: ours ≥ the peer's mean over its seeds."""
    long_runs = suite == "mujoco"
    out = ["| cell | peer | frames/s, ours / peer (" + ("wall time, not a speed verdict" if long_runs else "target")
           + ") | steps to threshold, ours vs peer (median; reached) | final eval return, ours vs peer"
           + (" (seeds; ≥ the peer's mean)" if long_runs else "") + " |", "|---|---|---:|---:|---:|"]
    cells = list(dict.fromkeys(r.cell for r in _ordered(results)))
    for cell in cells:
        ours = [r for r in results if r.cell == cell and r.implementation == "pg_torchrl"]
        for peer in dict.fromkeys(r.implementation for r in results if r.cell == cell):
            theirs = [r for r in results if r.cell == cell and r.implementation == peer]
            if peer == "pg_torchrl" or not ours:
                continue
            ratio = statistics.median(r.fps for r in ours) / statistics.median(r.fps for r in theirs)
            target = SPEED_TARGETS.get(cell) if peer != "TorchRL-native" else None
            verdict = "" if target is None or long_runs else \
                f" (≥ {target:g}×: {'met' if ratio >= target else 'missed'}" + \
                ("" if CELLS_BY_NAME[cell].same_settings else ", different settings") + ")"
            so, sp = _median_to(ours), _median_to(theirs)
            if sp is None:
                steps_verdict = " — met" if so is not None else " — neither"
            else:
                steps_verdict = " — met" if so is not None and so <= sp else " — missed"
            n_o = sum(r.steps_to_threshold is not None for r in ours)
            n_p = sum(r.steps_to_threshold is not None for r in theirs)
            fo, fp = np.mean([r.final_mean for r in ours]), np.mean([r.final_mean for r in theirs])
            zoo = f" (RL Zoo published: {ZOO_SCORES[cell][0]:.1f})" if cell in ZOO_SCORES else ""
            final = f"{fo:.1f} vs {fp:.1f}" + (f" ({len(ours)} vs {len(theirs)}; "
                                              f"{'met' if fo >= fp else 'missed'})" if long_runs else "")
            out.append(f"| {cell} | {peer} | {ratio:.2f}×{verdict} | {_fmt(so)} ({n_o}/{len(ours)}) vs {_fmt(sp)} "
                       f"({n_p}/{len(theirs)}){steps_verdict} | {final}{zoo} |")
    return "\n".join(out)


def floors(rounds: int) -> str:
    """The two floor ratios (benchmarks.fast_paths, in a subprocess of one torch thread): the collector step
    against a plain gymnasium loop (Hopper-v5 × 1, RL Zoo's normalizations) and PPO's minibatch step against
    bare torch; and what env.check_finite costs a CartPole × 8 step; as markdown tables."""
    proc = subprocess.run([sys.executable, "-m", "benchmarks.breakdown", "collector", "minibatch", "finite-check",
                           "--rounds",
                           str(rounds)], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    if proc.returncode != 0:
        raise SystemExit(f"the floor measurements failed:\n{proc.stderr[-3000:]}")
    return proc.stdout.strip()


def update_doc(path: Path, suite: str, table: str) -> None:
    """Replace the text between ``<!-- benchmarks.run SUITE start -->`` and ``... end -->`` in ``path``."""
    start, end = f"<!-- benchmarks.run {suite} start -->", f"<!-- benchmarks.run {suite} end -->"
    text = path.read_text()
    if text.count(start) != 1 or text.count(end) != 1 or text.index(start) > text.index(end):
        raise SystemExit(f"{path} needs exactly one '{start}' ... '{end}' block for --update-doc")
    head, rest = text.split(start)
    path.write_text(head + start + "\n" + table + "\n" + end + rest.split(end, 1)[1])


def plot(results: list[Result], path: Path) -> Path | None:
    from pg_torchrl.app.plotting import plot_curves

    cells = list(dict.fromkeys(r.cell for r in results))
    path.mkdir(parents=True, exist_ok=True)
    for cell in cells:
        curves = {}
        for r in results:
            if r.cell == cell and r.curve:
                curves.setdefault(r.implementation, []).append((np.array([c[0] for c in r.curve]),
                                                                np.array([c[1] for c in r.curve])))
        if curves:
            longest = max(max(c[0][-1] for c in v) for v in curves.values())
            first = min(min(c[0][0] for c in v) for v in curves.values())
            plot_curves(curves, grid=np.linspace(first, longest, 100), path=path / f"{cell.replace('/', '_')}.png",
                        title=f"{cell}\ndeterministic evaluation (mean, min–max over seeds)",
                        ylabel="evaluation return (10 episodes)")
    return path


def schedule(args) -> str:
    """``--schedule``, else ``queue`` for the 1M MuJoCo suite and ``paired`` for the others."""
    return args.schedule or ("queue" if args.suite == "mujoco" else "paired")


def _published(path: Path) -> bool:
    """Whether ``path`` is in the repository's docs/ (tracked, committed): no saves or plots go beside it."""
    return path.resolve().is_relative_to(ROOT / "docs")


def _scratch(out_json: Path) -> Path:
    """Where a suite's generated outputs go: beside its JSON, or runs/benchmarks/ for a JSON under docs/."""
    return ROOT / "runs" / "benchmarks" if _published(out_json) else out_json.parent


def publishes(args) -> bool:
    """``--suite full`` (or ``mujoco``) with its own cells, seeds and budgets: the run behind docs/benchmarks.md."""
    return args.suite in ("full", "mujoco", "speed") and not (args.cells or args.seeds or args.frames)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--suite", choices=list(SUITES), default="quick")
    parser.add_argument("--cells", nargs="+", help="e.g. ppo/CartPole-v1 (default: the suite's)")
    parser.add_argument("--seeds", type=int, nargs="+")
    parser.add_argument("--peers", nargs="+", default=["sb3", "torchrl_native"], choices=["sb3", "torchrl_native"])
    parser.add_argument("--frames", type=int, help="env steps per run for every cell (default: the suite's)")
    parser.add_argument("--json", type=Path, help="the runs' records (default: runs/benchmarks/SUITE.json; "
                        "--suite mujoco: docs/results/mujoco.json, committed as its runs finish)")
    parser.add_argument("--runs-dir", type=Path, help="the runs' own directories, their saves (default: "
                        "SUITE_runs/ beside the JSON; runs/benchmarks/ for a JSON under docs/)")
    parser.add_argument("--commit", action="store_true", help="git commit the JSON (alone) after every finished "
                        "run: the records of a suite longer than the machine's life (docs/results/mujoco.json)")
    parser.add_argument("--runners", nargs="+", choices=["pg_torchrl", "sb3", "torchrl_native"],
                        help="run only these sides of each cell (sb3: SB3 or sb3-contrib), e.g. a peer's seeds")
    parser.add_argument("--markdown", type=Path)
    parser.add_argument("--update-doc", type=Path, help="replace the suite's table block in this markdown file "
                        "(between <!-- benchmarks.run SUITE start/end --> markers), e.g. docs/benchmarks.md")
    parser.add_argument("--plots", type=Path)
    parser.add_argument("--from-json", type=Path, help="only render the table and curves of saved results")
    parser.add_argument("--resume", action="store_true",
                        help="keep the runs already saved in the JSON file and run only the missing ones")
    parser.add_argument("--jobs", type=int, default=1, choices=[1, 2],
                        help="2: ours and the peer of the same (cell, seed) side by side, one core each")
    parser.add_argument("--schedule", choices=["paired", "queue"],
                        help="paired: the runs of one (cell, seed) together, the next when both are done (frames/s "
                        "of ours and the peer on the same load; the default but for --suite mujoco); queue: each "
                        "core takes the next run as soon as its own finishes, the peers' seeds after the first "
                        "last (the default for --suite mujoco, where the returns are what counts)")
    parser.add_argument("--save-every", type=int, default=None, metavar="STEPS",
                        help=f"env steps between a run's saves into its directory (--runs-dir; default {SAVE_EVERY:,})")
    parser.add_argument("--rounds-floors", type=int, default=5,
                        help="--suite speed: interleaved rounds of the collector and minibatch floors (default 5)")
    parser.add_argument("--job", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    # SIGTERM unwinds like Ctrl-C: the running subprocesses are killed, the saved runs stay for --resume
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    if args.job:
        return _job(args.job)
    if args.from_json:
        results = [Result(**r) for r in json.loads(args.from_json.read_text())]
        table = markdown(results, args.suite) + "\n\n" + ratios(results, args.suite)
        print(table)
        if args.markdown:
            args.markdown.write_text(table + "\n")
        if args.update_doc:
            update_doc(args.update_doc, args.suite, table)
        plot(results, args.plots or _scratch(args.from_json) / f"{args.suite}_curves")
        return None
    suite = SUITES[args.suite]
    names = args.cells or suite["cells"]
    unknown = sorted(set(names) - {c.name for c in CELLS})
    if unknown:
        raise SystemExit(f"unknown cells {unknown}; known: {[c.name for c in CELLS]}")
    cells = [c for c in CELLS if c.name in names]
    unbudgeted = [c.name for c in cells if args.suite not in c.frames]
    if unbudgeted and not args.frames:
        raise SystemExit(f"cells {unbudgeted} have no --suite {args.suite} budget (they have "
                         f"{sorted({k for c in cells for k in c.frames})}): pass --frames or another --suite")
    seeds = args.seeds or suite["seeds"]
    out_json = args.json or (RESULTS if args.suite == "mujoco" else ROOT / "runs" / "benchmarks") / f"{args.suite}.json"
    scratch = _scratch(out_json)  # the runs' saves and the curves' plots
    if _published(out_json) and out_json.exists() and not args.resume:
        raise SystemExit(f"{out_json} holds {len(json.loads(out_json.read_text()))} finished runs (committed "
                         "records): pass --resume to keep them and run the missing ones, or --json elsewhere")
    if publishes(args):  # the whole full suite regenerates the published table and curves
        args.update_doc = args.update_doc or ROOT / "docs" / "benchmarks.md"
        if args.suite != "speed":  # the speed suite's short runs make no learning curves worth publishing
            args.plots = args.plots or ROOT / "docs" / "figures" / "benchmarks"
    out_json.parent.mkdir(parents=True, exist_ok=True)
    runs_root = args.runs_dir or scratch / f"{out_json.stem}_runs"
    results: list[Result] = []
    if args.resume and out_json.exists():
        results = [Result(**r) for r in json.loads(out_json.read_text())]
        print(f"resuming: {len(results)} runs kept from {out_json}", flush=True)
    done = {(r.cell, r.implementation, r.seed, r.frames) for r in results}
    failures: list[str] = []
    start = time.perf_counter()
    def run_of(cell: Cell, runner: str, seed: int) -> Run:
        frames = args.frames or cell.frames[args.suite]
        return Run(cell, runner, seed, frames, runs_root / cell.name.replace("/", "_") / f"{runner}_s{seed}_{frames}")

    runs = [run_of(cell, runner, seed) for i, seed in enumerate(seeds)  # seed-major: an interrupted suite leaves
            for cell in cells for runner in runners_of(cell, args.peers, i)]  # whole seeds; runners interleaved
    runs = [r for r in runs if args.runners is None or r.runner in args.runners]
    runs = [r for r in runs if (r.cell.name, implementation(r.cell, r.runner), r.seed, r.frames) not in done]
    for r in runs:  # each run saves into its own directory as it goes; --resume continues a run killed halfway
        if not args.resume:
            shutil.rmtree(r.run_dir, ignore_errors=True)
        elif (r.run_dir / "checkpoint.pt").is_file() or (r.run_dir / "clock.json").is_file():
            print(f"continuing {r.cell.name} {implementation(r.cell, r.runner)} seed {r.seed} from its save in "
                  f"{r.run_dir}", flush=True)

    def finished(run: Run, r) -> None:
        if isinstance(r, RuntimeError):  # keep going; the run stays missing for --resume
            failures.append(str(r))
            print(f"FAILED: {r}", file=sys.stderr, flush=True)
            return
        results.append(r)
        print(f"[{time.perf_counter() - start:6.0f} s] {run.cell.name} {r.implementation} seed {run.seed}: "
              f"{r.fps:.0f} frames/s, final {r.final_mean:.1f}, steps to threshold "
              f"{_fmt(r.steps_to_threshold)}", flush=True)

    if schedule(args) == "queue":
        if args.jobs > 1:
            print(f"queue: {len(runs)} runs, {args.jobs} at a time (cores "
                  f"{', '.join(map(str, _cpus(args.jobs)))}), the peers' seeds after the first last", flush=True)
        with contextlib.closing(run_queue(queue_order(runs, seeds[0]), jobs=args.jobs,
                                          save_every=args.save_every)) as queue:  # closed: its runs are killed
            for run, r in queue:
                finished(run, r)
                _save(out_json, results)
                if args.commit and not isinstance(r, RuntimeError):
                    _commit(out_json, [(run, r)], len(results))
    else:  # paired: the runs of one (cell, seed) together, side by side with --jobs 2, then the next
        groups = list(dict.fromkeys((r.seed, r.cell.name) for r in runs))
        for seed, name in groups:
            group, added = [r for r in runs if (r.seed, r.cell.name) == (seed, name)], []
            cell = group[0].cell
            for run, r in zip(group, _spawn_side_by_side(cell, [r.runner for r in group], group[0].frames, seed,
                                                         jobs=args.jobs, run_dirs=[r.run_dir for r in group],
                                                         save_every=args.save_every)):
                finished(run, r)
                added += [] if isinstance(r, RuntimeError) else [(run, r)]
            if args.jobs > 1 and len(group) > 1:
                cores = ", ".join(map(str, _cpus(args.jobs)))
                print(f"  {cell.name} seed {seed}: {len(group)} runs side by side (cores {cores})", flush=True)
            _save(out_json, results)
            if args.commit:
                _commit(out_json, added, len(results))
    table = markdown(results, args.suite) + "\n\n" + ratios(results, args.suite)
    if args.suite == "speed" and not args.cells:
        table += "\n\n" + floors(args.rounds_floors)
    print("\n" + table)
    if args.markdown:
        args.markdown.write_text(table + "\n")
    if args.update_doc and not failures:
        update_doc(args.update_doc, args.suite, table)
    plot(results, args.plots or scratch / f"{args.suite}_curves")
    print(f"\nresults: {out_json}")
    if failures:
        raise SystemExit(f"{len(failures)} run(s) failed (rerun with --resume to fill them in):\n" +
                         "\n".join(f.splitlines()[0] for f in failures))


if __name__ == "__main__":
    main()
