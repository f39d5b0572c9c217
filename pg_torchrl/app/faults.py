"""Runs that survive the world: a fault of the env, the disk or a worker ends the run with one line naming
the cause and where it happened, and the checkpoint it can resume from; nothing hangs, no worker is left.

| fault | what the run does | exit code (``pg-torchrl``) |
|---|---|---|
| the env raises (here, or in a Ray actor: a step or its constructor) | stops; the env's traceback, then the line | 3 |
| an episode never ends (critic-free REINFORCE) | stops once it holds ``max_episode_steps`` steps | 3 |
| the env returns a NaN / infinite observation or reward | stops before the policy sees it, naming key, env, step | 3 |
| a worker process / Ray actor dies or stalls (also while starting) | stops within seconds; the others shut down | 4 |
| a checkpoint, log, config or figure cannot be written | stops; no temporary file is left | 5 |

The last checkpoint on disk stays as it was: a fault never writes one (the state may be halfway through an
iteration). Worker processes are watched by a thread while the run goes on: TorchRL's
``MultiSyncCollector`` notices a dead worker only between two batches (a weight update waits up to
``WEIGHT_SYNC_TIMEOUT`` for its acknowledgement first, 60 s or more), so the watch polls the workers every
:data:`POLL_SECONDS` and interrupts the training thread with ``SIGUSR2`` when one has died, or when no batch
has come for :data:`STALL_FACTOR` × the slowest batch so far (at least :data:`STALL_MIN_SECONDS`). While
the workers start (TorchRL's constructor waits for each in turn to build its envs and report, so a worker that
dies then is noticed only once the ones before it are ready, or never when one of them hangs), the same watch
polls the worker processes this process starts (:func:`starting`) and kills the others when one dies.
"""
from __future__ import annotations

import contextlib
import multiprocessing
import re
import signal
import sys
import threading
import time
import traceback

from pg_torchrl.app._io import WriteError
from pg_torchrl.app.tracebacks import env_traceback, env_traceback_text, raised_in

__all__ = ["RunFault", "EnvFailed", "NonFiniteData", "EpisodeNeverEnds", "WorkerDied", "WriteFailed", "episode_limit",
           "reported", "starting", "watched", "synced", "shutdown", "report"]

POLL_SECONDS = 0.25
START_POLL_SECONDS = 0.05  # while workers start: a process that has exited is no longer among the children
STALL_FACTOR, STALL_MIN_SECONDS = 20.0, 120.0
_WAKE = signal.SIGUSR2
_ARMED: set = set()  # the watches whose signal handler is installed


class RunFault(Exception):
    """A fault that ended the run; ``str(err)`` is its one line, ending with where the run can resume."""

    exit_code = 3


class EnvFailed(RunFault):
    """The env raised while collecting; ``error`` is its exception (its traceback is the user's to see);
    ``traceback``: the text of that traceback where it was raised in another process (a Ray actor)."""

    def __init__(self, message: str, error: BaseException, traceback: str | None = None):
        super().__init__(message)
        self.error, self.traceback = error, traceback


class NonFiniteData(RunFault):
    """The env returned a NaN or infinite observation or reward (``env.check_finite``)."""


class EpisodeNeverEnds(RunFault):
    """Critic-free REINFORCE held an unfinished episode longer than its bound."""


class WorkerDied(RunFault):
    """A collector worker process or Ray actor died (killed, crashed, out of memory) or stalled."""

    exit_code = 4


class WriteFailed(RunFault):
    """A checkpoint, log, config or figure could not be written."""

    exit_code = 5


def episode_limit(cfg) -> tuple[int, str]:
    """``(steps, what sets it)``: the longest episode critic-free REINFORCE may carry over, the env's own
    time limit when it has one, else ``reinforce.max_episode_frames``."""
    steps = cfg.env.kwargs.get("max_episode_steps")
    if steps:
        return int(steps), "env.kwargs.max_episode_steps"
    if cfg.env.id:
        import gymnasium as gym

        with contextlib.suppress(Exception):  # an id gymnasium does not know (envpool's own): no limit of its own
            steps = gym.spec(cfg.env.id).max_episode_steps
        if steps:
            return int(steps), f"the time limit registered for {cfg.env.id} (env.kwargs.max_episode_steps)"
    return cfg.reinforce.max_episode_frames, "reinforce.max_episode_frames"


def resume_hint(trainer) -> str:
    last = trainer.last_checkpoint
    if last is None:
        return "no checkpoint was saved before it (logger.checkpoint_interval): nothing to resume"
    frames, path = last
    iteration = frames // trainer.cfg.collector.frames_per_batch
    return (f"the last good checkpoint is {path} (iteration {iteration}, {frames} frames): once the cause is "
            f"fixed, continue with: pg-torchrl resume {path}")


@contextlib.contextmanager
def reported(trainer):
    """Around a run: a fault raised inside becomes a :class:`RunFault` whose line says where it happened
    and which checkpoint the run resumes from; the logs written so far are flushed (resume cuts them back
    to the checkpoint)."""
    from pg_torchrl.data import EpisodeTooLongError
    from pg_torchrl.envs import NonFiniteEnvData

    def where() -> str:
        return f"; stopped after iteration {trainer.iteration} ({trainer.frames} frames); {resume_hint(trainer)}"

    try:
        yield
    except RunFault as err:
        if not getattr(err, "placed", False):
            err.args = (f"{err}{where()}",)
            err.placed = True
        _flush(trainer)
        raise
    except WriteError as err:
        raise WriteFailed(f"{err}{where()}") from err
    except NonFiniteEnvData as err:  # our check, not the env's code: one line, no traceback
        _flush(trainer)
        raise NonFiniteData(f"{err}{where()}") from None
    except EpisodeTooLongError as err:
        steps, key = episode_limit(trainer.cfg)
        _flush(trainer)
        raise EpisodeNeverEnds(
            f"{trainer.cfg.env.id or type(trainer.env).__name__}: env {err.env}'s episode reached {err.steps} "
            f"steps without ending, past the limit of {steps} ({key}); critic-free REINFORCE trains on an "
            f"episode only once it ends: give the env a termination or a time limit, or raise {key}"
            f"{where()}") from None


def _flush(trainer) -> None:
    from pg_torchrl.app import logs

    with contextlib.suppress(OSError):
        logs.flush(trainer.logger)


@contextlib.contextmanager
def starting(trainer):
    """Around starting the collector: a worker process that dies while it starts (its env raised in its
    constructor, it was killed, it ran out of memory) becomes :class:`WorkerDied` naming it and its exit
    code or signal, at once (see the module docstring); any other error of the start names the workers'
    failure in one line. On a fault every worker process started meanwhile is killed and reaped."""
    if trainer.in_process:
        yield
        return
    if trainer.cfg.collector.backend == "ray":
        import ray

        ours = not ray.is_initialized()
        try:
            yield
        except Exception as err:
            fault = err if isinstance(err, RunFault) else _ray_fault(err, trainer, " while starting")
            # the half-built RayCollector in the traceback's frames kills its actors once they let it go (at
            # exit, after Ray's shutdown, that would start a new Ray); then the Ray it started goes
            traceback.clear_frames(err.__traceback__)
            if ours:
                ray.shutdown()
            raise fault from None
        return
    watch = _Watch((), starting=True)
    started = False
    try:
        with watch:
            try:
                yield
                started = True
            except RunFault:
                raise
            except Exception as err:
                cause = watch.cause or watch.dead()
                if cause is None:
                    cause = (f"the collector's worker processes failed to start ({type(err).__name__}: "
                             f"{_first_line(err)})")
                raise WorkerDied(cause) from err
    finally:
        if not started:
            _reap(watch.procs)


def watched(collector, trainer):
    """The collector's batches, watched: an exception while collecting becomes :class:`EnvFailed` (in this
    process) or :class:`WorkerDied` (a worker or actor), and worker processes are watched while the run goes
    on (see the module docstring)."""
    from pg_torchrl.envs import NonFiniteEnvData

    procs = list(getattr(collector, "procs", None) or ())
    watch = _Watch(procs)
    batches = iter(collector)
    with watch:
        while True:
            try:
                with watch.waiting():
                    batch = next(batches)
            except StopIteration:
                return
            except (RunFault, NonFiniteEnvData):  # NonFiniteEnvData: placed by reported()
                raise
            except Exception as err:
                raise _collection_fault(err, watch, trainer) from err
            yield batch


def synced(collector, trainer) -> None:
    """``collector.update_policy_weights_()``, where a worker or Ray actor that died meanwhile (the weights
    wait for each one's acknowledgement) is a fault as it is while collecting."""
    try:
        collector.update_policy_weights_()
    except RunFault:
        raise
    except Exception as err:
        if trainer.in_process:
            raise
        watch = _Watch(getattr(collector, "procs", None) or ())
        raise _collection_fault(err, watch, trainer, f" while its weights were sent after iteration "
                                                      f"{trainer.iteration + 1}") from err


def _collection_fault(err: Exception, watch: "_Watch", trainer, when: str | None = None) -> Exception:
    dead = watch.cause or watch.dead()  # the watch's own finding: TorchRL may have closed the workers since
    if dead:
        return WorkerDied(dead)
    if trainer.cfg.collector.backend == "ray":
        return _ray_fault(err, trainer, when or f" while collecting iteration {trainer.iteration + 1}")
    first = _first_line(err)
    if trainer.in_process:
        return EnvFailed(f"the env ({trainer.cfg.env.id or type(trainer.env).__name__}) raised "
                         f"{type(err).__name__}: {first} while collecting iteration {trainer.iteration + 1}", err)
    return WorkerDied(f"the collector's worker processes failed ({type(err).__name__}: {first})")


def _first_line(err: BaseException) -> str:
    return (str(err).strip().splitlines() or [""])[0][:300]


def _ray_fault(err: Exception, trainer, when: str) -> RunFault:
    """A Ray error of the collector as a fault: the env's exception in an actor (raised by a step, or by
    its constructor, which ends the actor) is :class:`EnvFailed` with the actor's traceback; an actor whose
    process died is :class:`WorkerDied`."""
    from ray.exceptions import RayActorError, RayTaskError

    env, text = trainer.cfg.env.id or "the env", str(err)  # Ray's text: the actor's header and traceback
    pid = re.search(r"^\s*pid: (\d+)$", text, re.MULTILINE) or re.search(r"\bpid=(\d+)", text)
    if isinstance(err, RayTaskError):  # the env raised in an actor's task: the actor goes on
        cause = err.cause if err.cause is not None else err
        return EnvFailed(f"{env} raised {type(cause).__name__}: {_first_line(cause)} in the collector's Ray "
                         f"actor" + (f" (pid {pid[1]})" if pid else "") + when, cause, text)
    if isinstance(err, RayActorError):
        actor = f"the collector's Ray actor {err.actor_id}" + (f" (pid {pid[1]})" if pid else "")
        if err.actor_init_failed:  # its constructor (the env's factory) raised: the text holds its traceback
            return EnvFailed(f"{env} raised {raised_in(text) or _first_line(err)} in {actor}{when}", err, text)
        return WorkerDied(f"{actor} died{when}: its process ended without an error of its own (killed, out "
                          f"of memory or crashed: Ray does not say which)")
    return WorkerDied(f"the collector's Ray actors failed{when} ({type(err).__name__}: {_first_line(err)})")


class _Watch:
    """Polls worker processes from a thread; on a death or a stall, wakes the training thread with an
    exception (a signal handler raising :class:`WorkerDied`). ``starting``: the processes are those this
    process starts while the watch runs (multiprocessing's children), in the order they were started."""

    def __init__(self, procs, *, starting: bool = False):
        self.procs, self.cause, self.armed, self.starting = list(procs), None, False, starting
        self._before = set(multiprocessing.active_children()) if starting else set()
        self.waiting_since, self.slowest, self.batches = None, 0.0, 0
        self._stop = threading.Event()

    def __enter__(self):
        if not (self.procs or self.starting) or threading.current_thread() is not threading.main_thread():
            return self
        self._previous = signal.signal(_WAKE, self._raise)
        self.armed = True
        _ARMED.add(self)
        self._thread = threading.Thread(target=self._poll, name="pg_torchrl-worker-watch", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        if self in _ARMED:
            self.armed = False
            _ARMED.discard(self)
            self._stop.set()
            self._thread.join()
            signal.signal(_WAKE, self._previous)

    @contextlib.contextmanager
    def waiting(self):
        self.waiting_since = time.monotonic()
        try:
            yield
        finally:
            seconds = time.monotonic() - self.waiting_since
            self.waiting_since = None
            if self.batches:  # the first batch includes starting the workers
                self.slowest = max(self.slowest, seconds)
            self.batches += 1

    def _discover(self) -> None:
        # multiprocessing's children that are alive: a worker is seen if it lives for START_POLL_SECONDS (a
        # worker whose env failed waits that long before it exits); pids grow with the start order
        if self.starting:
            known = self._before | set(self.procs)
            self.procs.extend(sorted((p for p in multiprocessing.active_children() if p not in known),
                                     key=lambda p: p.pid or 0))

    def dead(self) -> str | None:
        self._discover()
        when = " while starting" if self.starting else ""
        for i, proc in enumerate(self.procs):
            try:
                code = proc.exitcode
            except ValueError:  # closed by TorchRL after it found another one dead
                continue
            if code is not None:
                return f"collector worker {i} (pid {proc.pid}) {_exit_reason(code, when)}"
        return None

    def _poll(self) -> None:
        while not self._stop.wait(START_POLL_SECONDS if self.starting else POLL_SECONDS):
            cause = self.dead()
            since = self.waiting_since
            limit = max(STALL_MIN_SECONDS, STALL_FACTOR * self.slowest)
            if cause is None and since is not None and self.batches > 1 and time.monotonic() - since > limit:
                cause = (f"the collector workers sent no batch for {limit:.0f} s ({STALL_FACTOR:.0f} × the "
                         f"slowest batch so far, {self.slowest:.1f} s): a worker is stuck")
            if cause is not None:
                self.cause = cause
                break
        # until the exception leaves the watched code (its exit disarms the watch, before the shutdown): TorchRL
        # swallows it in places (a weight update's wait for each worker's acknowledgement catches any exception
        # and waits for the next, up to 60 s for a dead one)
        while self.armed:
            signal.pthread_kill(threading.main_thread().ident, _WAKE)
            if self._stop.wait(POLL_SECONDS):
                return

    def _raise(self, signum, frame):
        if self.armed and self.cause is not None:
            if self.starting:  # the others have nothing to save: TorchRL would wait for each to answer first
                _reap(self.procs, join=False)
            raise WorkerDied(self.cause)


def _exit_reason(code: int, when: str = "") -> str:
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        hint = " (out of memory, or kill -9)" if -code == signal.SIGKILL else ""
        return f"was killed by {name}{when}{hint}"
    return f"exited with code {code}{when}" + (" (it raised: its traceback is above)" if code == 1 else "")


def shutdown(collector) -> None:
    """``collector.shutdown()``, then any worker process still alive is killed and reaped: no process is
    left behind, also when a worker died and the shutdown could not talk to it."""

    procs = list(getattr(collector, "procs", None) or ())
    for watch in list(_ARMED):  # a fault's exception has left the watched code: the shutdown goes uninterrupted
        watch.armed = False
    try:
        collector.shutdown()
    except Exception:
        if not procs:
            raise
    finally:
        _reap(procs)


def _reap(procs, *, join: bool = True) -> None:
    """Kill the processes of ``procs`` still alive; ``join``: and wait for each (5 s at most)."""
    for proc in procs:
        with contextlib.suppress(ValueError, OSError, AttributeError):
            if proc.exitcode is None:
                proc.kill()
            if join:
                proc.join(timeout=5)


def report(err: RunFault) -> int:
    """Print ``err`` for the command line (the env's traceback first, for an env error) and return its
    exit code."""
    if isinstance(err, EnvFailed):
        text = env_traceback(err.error) if err.traceback is None else env_traceback_text(err.traceback)
        print(text, end="", file=sys.stderr)
    print(f"error: {err}", file=sys.stderr)
    return err.exit_code
