"""The env's own traceback: an exception raised by the user's env, with the frames of Python, of the stack
(torch, TorchRL, tensordict, gymnasium, numpy, Ray) and of pg_torchrl left out: what is left is the user's
code, the part of a traceback that is theirs to read. From a traceback object (this process) or from a
traceback's text (formatted in a worker process or a Ray actor)."""
from __future__ import annotations

import re
import traceback
from pathlib import Path

__all__ = ["env_traceback", "env_traceback_text", "raised_in"]

_STDLIB = str(Path(traceback.__file__).parent)
_PACKAGES = ("torch", "torchrl", "tensordict", "gymnasium", "numpy", "pg_torchrl", "ray")


def _is_library(filename: str) -> bool:
    """A frame of Python's, of the stack's (torch, TorchRL, gymnasium, ...) or of pg_torchrl."""
    parts = Path(filename).parts
    if any(p in parts for p in _PACKAGES):
        return True
    return filename.startswith(_STDLIB) and not {"site-packages", "dist-packages"} & set(parts)


def env_traceback(error: BaseException) -> str:
    """The traceback of ``error`` from the env's own code: the frames in TorchRL, gymnasium, torch and
    pg_torchrl left out (all of them when every frame is there)."""
    frames = traceback.extract_tb(error.__traceback__)
    own = [f for f in frames if not _is_library(f.filename)]
    lines = ["Traceback (the env's code; most recent call last):\n", *traceback.format_list(own or frames)]
    return "".join(lines + traceback.format_exception_only(type(error), error))


_FRAME = re.compile(r'^\s*File "(?P<file>[^"]+)", line \d+')
# carets left from frames Ray took out; Ray's header of a task ("ray::Class.method() (pid=..., ...)")
_NOISE = re.compile(r"^\s*[\^~]+\s*$|\bray::\S+\(\) \(pid=")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def env_traceback_text(text: str) -> str:
    """:func:`env_traceback` of a traceback as text (formatted in another process): from each traceback in
    it, the frames of the libraries left out (all of them kept when every frame is one), and the exception
    lines."""
    blocks, block = [], None  # [(frame lines, library?)], per traceback
    other: list[str] = []
    for line in _ANSI.sub("", text).splitlines(keepends=True):
        if _NOISE.search(line):
            continue
        frame = _FRAME.match(line)
        if frame:
            block = [line]
            blocks.append((block, _is_library(frame["file"])))
        elif block is not None and line.startswith("    "):
            block.append(line)
        else:
            if blocks:
                other.append(_own(blocks))
                blocks = []
            block = None
            if line.strip() and not line.startswith("Traceback ("):
                other.append(line)
    if blocks:
        other.append(_own(blocks))
    body = "".join(other)
    return "Traceback (the env's code; most recent call last):\n" + body + ("" if body.endswith("\n") else "\n")


def _own(blocks) -> str:
    own = [lines for lines, library in blocks if not library] or [lines for lines, _ in blocks]
    return "".join(line for lines in own for line in lines)


def raised_in(text: str) -> str | None:
    """The exception that ends the last traceback in ``text``, as ``"Type: message"`` (its module left out),
    or None when ``text`` holds no traceback."""
    line, after_frame = None, False
    for row in _ANSI.sub("", text).splitlines():
        if _FRAME.match(row):
            after_frame = True
        elif after_frame and row.strip() and not row.startswith(" "):
            line, after_frame = row, False
    if line is None:
        return None
    name, _, message = line.partition(": ")
    return f"{name.rsplit('.', 1)[-1]}: {message[:300]}" if message else name.rsplit(".", 1)[-1]
