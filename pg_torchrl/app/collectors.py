"""TorchRL's collector for a run: in this process, in worker processes, or in Ray actors."""
from __future__ import annotations

import contextlib
import functools
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Callable

import numpy as np
import torch
from torchrl.collectors import Collector
from torchrl.envs import EnvBase

__all__ = ["make_collector", "local_collector"]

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
    decides what a Ctrl-C does, and shuts them down).

    Worker processes start from multiprocessing's forkserver (Python's default on Linux from 3.14), not by
    spawn (TorchRL's default, which it sets on import) unless the program chose another start method: a
    spawned worker imports torch, TorchRL and the env's modules anew at every start of a collector; the
    forkserver imports them once per process, then forks each worker. Like spawned ones, its workers share no threads or CUDA state with this process;
    they see the environment variables this process had when it first started workers. An error while a
    worker builds its envs prints the env's traceback there and ends the worker with exit code 1, as an
    error at a later step does (the training process names it: :func:`pg_torchrl.app.faults.starting`)."""
    c = cfg.collector
    # the envs step on the CPU; the policy, and the batches the updates read, are on cfg.device
    devices = {"env_device": "cpu", "policy_device": cfg.device, "storing_device": cfg.device}
    if c.num_workers == 1 and c.backend == "local":
        return local_collector(env, actor, frames_per_batch=c.frames_per_batch, total_frames=total_frames,
                               device=cfg.device)
    seed = cfg.seed if not frames else int(np.random.SeedSequence([cfg.seed, frames]).generate_state(1)[0])
    if c.backend == "ray":
        from torchrl.collectors.distributed import RayCollector

        # RayCollector.set_seed seeds the actors' envs only (the process workers' torch and numpy too):
        # each actor's env factory seeds its process's generators, which sample the actions
        factories = [functools.partial(_seeded, int(np.random.SeedSequence([seed, i]).generate_state(1)[0]),
                                       make_worker_env) for i in range(c.num_workers)]
        init = {"address": c.ray_address} if c.ray_address else {"num_cpus": max(os.cpu_count() or 1, c.num_workers)}
        collector = RayCollector(
            factories, actor, num_collectors=c.num_workers, sync=True, collector_class=_ActorCollector,
            frames_per_batch=c.frames_per_batch, total_frames=total_frames,
            ray_init_config={**_RAY_INIT, **init},
            remote_configs={"num_cpus": 1},  # one CPU per actor
            collector_kwargs={"auto_register_policy_transforms": False},
            **devices,
        )
        collector.update_policy_weights_()  # initializes the weight sync (TorchRL warns without it)
    else:
        from torchrl.weight_update import SharedMemWeightSyncScheme

        scheme = SharedMemWeightSyncScheme(atomic=True)
        try:
            with _from_a_forkserver(make_worker_env):
                collector = Collector(
                    _WorkerEnv(make_worker_env), actor, num_collectors=c.num_workers, sync=True, cat_results=0,
                    use_buffers=True, frames_per_batch=c.frames_per_batch, total_frames=total_frames,
                    num_threads=cfg.num_threads, init_fn=_WorkerInit(), auto_register_policy_transforms=False,
                    # workers keep a private copy of the weights, replaced by update_policy_weights_() only
                    weight_sync_schemes={"policy": scheme},
                    **devices,
                )
        except BaseException:
            scheme.shutdown()  # else its __del__ at exit waits forever to start a queue's feeder thread
            raise
    collector.set_seed(seed)
    return collector


def local_collector(env: EnvBase, policy, *, frames_per_batch: int, total_frames: int, device="cpu") -> Collector:
    """A ``Collector`` in this process, as a run builds it: without ``("collector", "traj_ids")`` (nothing reads
    them; they cost ~15% of a step) and with all three devices named — the envs on the CPU, the policy and the
    stored batches on ``device``. (Given no devices, TorchRL leaves ``storing_device`` None and then copies the
    step's tensordict to the env's device at every step: 5–10% of a Hopper step, docs/benchmarks.md.)"""
    return Collector(env, policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                     auto_register_policy_transforms=False, track_traj_ids=False, env_device="cpu",
                     policy_device=device, storing_device=device)


@contextlib.contextmanager
def _from_a_forkserver(make_worker_env):
    """While TorchRL starts the workers (it takes the process's start method then), the start method is the
    forkserver, whose server imports TorchRL's collectors and the modules of ``make_worker_env`` once (see
    :func:`make_collector`); the process's own start method is restored after. A program that chose fork
    or the forkserver itself keeps its choice."""
    previous = multiprocessing.get_start_method(allow_none=True)
    if previous not in (None, "spawn") or "forkserver" not in multiprocessing.get_all_start_methods():
        yield
        return
    make = make_worker_env.func if isinstance(make_worker_env, functools.partial) else make_worker_env
    modules = ["__main__", "torchrl.collectors", "pg_torchrl.envs", getattr(make, "__module__", None)]
    multiprocessing.set_forkserver_preload(list(dict.fromkeys(m for m in modules if m)))  # read at its start
    multiprocessing.set_start_method("forkserver", force=True)
    try:
        yield
    finally:
        multiprocessing.set_start_method(previous, force=True)


class _WorkerEnv:
    """A worker's env factory (picklable): ``make()``; an exception building the env prints the env's own
    traceback to the worker's stderr and ends the worker with exit code 1, as an error at a later step does
    (TorchRL would carry it into the training process inside a traceback of its own)."""

    def __init__(self, make: Callable[[], EnvBase]):
        self.make = make

    def __call__(self) -> EnvBase:
        try:
            return self.make()
        except Exception as err:
            from pg_torchrl.app.faults import START_POLL_SECONDS
            from pg_torchrl.app.tracebacks import env_traceback

            print(env_traceback(err), end="", file=sys.stderr, flush=True)
            time.sleep(10 * START_POLL_SECONDS)  # the training process's watch sees this worker before it exits
            raise SystemExit(1) from None


class _ActorCollector(Collector):
    """TorchRL's ``Collector`` as a Ray actor runs it, always true: Ray takes the truth of an actor when it
    stores a task's error, and the ``len()`` of an endless collector (an actor's) is infinite, a float; its
    TypeError killed the actor instead of sending the env's error to the training process."""

    def __bool__(self) -> bool:
        return True


def _seeded(seed: int, make) -> EnvBase:
    """``make()`` after seeding this process's torch and numpy generators (a Ray actor's env factory)."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    return make()


class _WorkerInit:
    """A worker process's first code (TorchRL's ``init_fn``). It ignores SIGINT: a Ctrl-C at the terminal
    reaches the whole process group; the training process alone handles it (finish the iteration, save, then
    shut the workers down). And it writes its stdout and stderr where the training process writes its own
    now, as a spawned worker does (a forkserver's workers would write where the training process wrote when
    the server started)."""

    def __init__(self):
        self.stdio: list = []

    def __getstate__(self) -> dict:  # pickled while a worker starts: its copies of this process's stdio
        from multiprocessing.reduction import DupFd

        stdio = []
        for fd in (1, 2):
            with contextlib.suppress(OSError, ValueError):
                os.fstat(fd)
                stdio.append((fd, DupFd(fd)))
        return {"stdio": stdio}

    def __call__(self) -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        sys.stdout.flush()
        sys.stderr.flush()
        for target, copy in self.stdio:
            fd = copy.detach()
            os.dup2(fd, target)
            os.close(fd)
