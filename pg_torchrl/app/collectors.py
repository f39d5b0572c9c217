"""TorchRL's collector for a run: in this process, in worker processes, or in Ray actors."""
from __future__ import annotations

import functools
import os
import signal
from collections.abc import Callable

import numpy as np
import torch
from torchrl.collectors import Collector
from torchrl.envs import EnvBase

__all__ = ["make_collector"]

_RAY_INIT = {"ignore_reinit_error": False, "include_dashboard": False, "log_to_driver": False}


def make_collector(cfg, env: EnvBase, actor, *, total_frames: int, frames: int,
                   make_worker_env: Callable[[], EnvBase]):
    """TorchRL's collector for this run. One worker on this machine: a ``Collector`` over ``env`` in this
    process. More: ``Collector(num_collectors=N, sync=True)`` (a ``MultiSyncCollector``) whose worker
    processes each build their ``env.num_envs`` envs with ``make_worker_env`` (picklable), their batches
    concatenated along the env dimension (``[N·B, T]``, worker ``i``'s envs always in rows
    ``i·B … i·B + B − 1``, so per-env carries stay valid); or, with ``collector.backend: ray``, TorchRL's
    ``RayCollector`` with the same workers as Ray actors. Workers get their weights after every update,
    their own seeds (TorchRL's ``set_seed`` chain from ``seed``, renewed on resume — ``frames`` > 0 — so
    that the envs do not replay the run's start); worker processes ignore SIGINT (the training process
    decides what a Ctrl-C does, and shuts them down)."""
    c = cfg.collector
    # the envs step on the CPU; the policy, and the batches the updates read, are on cfg.device
    devices = {"env_device": "cpu", "policy_device": cfg.device, "storing_device": cfg.device}
    if c.num_workers == 1 and c.backend == "local":
        # no ("collector", "traj_ids"): nothing reads it, and it costs ~15% of a step
        return Collector(env, actor, frames_per_batch=c.frames_per_batch, total_frames=total_frames,
                         auto_register_policy_transforms=False, track_traj_ids=False, **devices)
    seed = cfg.seed if not frames else int(np.random.SeedSequence([cfg.seed, frames]).generate_state(1)[0])
    if c.backend == "ray":
        from torchrl.collectors.distributed import RayCollector

        # RayCollector.set_seed seeds the actors' envs only (the process workers' torch and numpy too):
        # each actor's env factory seeds its process's generators, which sample the actions
        factories = [functools.partial(_seeded, int(np.random.SeedSequence([seed, i]).generate_state(1)[0]),
                                       make_worker_env) for i in range(c.num_workers)]
        init = {"address": c.ray_address} if c.ray_address else {"num_cpus": max(os.cpu_count() or 1, c.num_workers)}
        collector = RayCollector(
            factories, actor, num_collectors=c.num_workers, sync=True,
            frames_per_batch=c.frames_per_batch, total_frames=total_frames,
            ray_init_config={**_RAY_INIT, **init},
            remote_configs={"num_cpus": 1},  # one CPU per actor
            collector_kwargs={"auto_register_policy_transforms": False},
            **devices,
        )
        collector.update_policy_weights_()  # initializes the weight sync (TorchRL warns without it)
    else:
        from torchrl.weight_update import SharedMemWeightSyncScheme

        collector = Collector(
            make_worker_env, actor, num_collectors=c.num_workers, sync=True, cat_results=0,
            use_buffers=True, frames_per_batch=c.frames_per_batch, total_frames=total_frames,
            num_threads=cfg.num_threads, init_fn=_ignore_sigint, auto_register_policy_transforms=False,
            # workers keep a private copy of the weights, replaced by update_policy_weights_() only
            weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
            **devices,
        )
    collector.set_seed(seed)
    return collector


def _seeded(seed: int, make) -> EnvBase:
    """``make()`` after seeding this process's torch and numpy generators (a Ray actor's env factory)."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    return make()


def _ignore_sigint() -> None:
    """In a collector worker: a Ctrl-C at the terminal reaches the whole process group; the training process
    alone handles it (finish the iteration, save, then shut the workers down)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
