"""One source for each default: read a keyword default from the signature that owns it."""
from __future__ import annotations

import inspect
from typing import Any, Callable


def default_of(fn: Callable, name: str) -> Any:
    """The default value of ``fn``'s parameter ``name`` (a class: its ``__init__``'s)."""
    param = inspect.signature(fn).parameters[name]
    if param.default is inspect.Parameter.empty:
        raise TypeError(f"{getattr(fn, '__qualname__', fn)}'s parameter {name!r} has no default")
    return param.default
