"""Where a run stands, for the person watching it: a tqdm bar on a terminal, plain lines everywhere else."""
from __future__ import annotations

import sys
import threading
import time

__all__ = ["Progress"]


class Progress:
    """A tqdm bar when ``bar`` (``logger.progress``) and stderr, where tqdm draws, is a terminal; otherwise
    one plain line on ``stream`` (default stdout) every ``print_every`` iterations (``logger.print_every``;
    0: none), so that output redirected to a file holds lines, not a bar's redraws::

        frames 2560/100096 (3%) | iteration 10 | return 45.2 | fps 3985 | eval 500.0 | 0:00:12

    :meth:`update` takes the frames done and the fields to show (strings, in order); :meth:`close` draws the
    last state (the bar) or prints it (lines, if not printed already).

    tqdm's first bar creates a ``multiprocessing.RLock`` — a POSIX semaphore, registered with Python's
    resource tracker, which warns of it as leaked when the process is killed (``kill -9``). One process needs
    no inter-process lock: tqdm gets a thread lock instead, unless a lock of its own is set already."""

    def __init__(self, total: int, *, frames: int = 0, bar: bool = True, print_every: int = 0, stream=None):
        self.total, self.frames, self.print_every = total, frames, print_every
        self.stream = stream if stream is not None else sys.stdout
        self.iteration, self.fields, self._printed = 0, {}, None
        self._start = time.perf_counter()
        self.bar = None
        if bar and _is_terminal(sys.stderr):
            from tqdm import tqdm as std_tqdm
            from tqdm.auto import tqdm

            if not hasattr(std_tqdm, "_lock"):
                std_tqdm.set_lock(threading.RLock())
            self.bar = tqdm(total=total, unit="frames", dynamic_ncols=True, initial=frames)

    def update(self, frames: int, fields: dict[str, str], *, iteration: int) -> None:
        if self.bar is not None:
            self.bar.update(frames - self.frames)
            self.bar.set_postfix(fields, refresh=False)  # tqdm redraws at its own pace
        self.frames, self.fields, self.iteration = frames, dict(fields), iteration
        if self.bar is None and self.print_every and iteration % self.print_every == 0:
            self._print()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.set_postfix(self.fields, refresh=False)
            self.bar.close()
        elif self.print_every and self.iteration and self._printed != self.iteration:
            self._print()

    def line(self) -> str:
        share = f" ({100 * self.frames / self.total:.0f}%)" if self.total else ""
        seconds = int(time.perf_counter() - self._start)
        parts = [f"frames {self.frames}/{self.total}{share}", f"iteration {self.iteration}",
                 *(f"{k} {v}" for k, v in self.fields.items()),
                 f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"]
        return " | ".join(parts)

    def _print(self) -> None:
        print(self.line(), file=self.stream, flush=True)
        self._printed = self.iteration


def _is_terminal(stream) -> bool:
    try:
        return stream.isatty()
    except (AttributeError, ValueError):  # no isatty, or closed
        return False
