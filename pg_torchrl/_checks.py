"""Argument checks shared by the library's constructors: each raises a one-line ``ValueError`` naming the
argument, the rule and the value it got (the application turns these into its config errors)."""
from __future__ import annotations

import math
import numbers


def check_number(name: str, value, *, low: float | None = None, high: float | None = None,
                 low_open: bool = False, high_open: bool = False, none_ok: bool = False):
    """``value`` a finite real number in the interval ``low .. high`` (each end closed unless ``*_open``;
    None: unbounded on that side), or None when ``none_ok``. Returns ``value``."""
    if value is None and none_ok:
        return value
    parts = []
    if low is not None:
        parts.append(f"> {low}" if low_open else f">= {low}")
    if high is not None:
        parts.append(f"< {high}" if high_open else f"<= {high}")
    rule = "a finite number" + (" " + " and ".join(parts) if parts else "") + (" or None" if none_ok else "")
    ok = isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)
    if ok and low is not None:
        ok = value > low if low_open else value >= low
    if ok and high is not None:
        ok = value < high if high_open else value <= high
    if not ok:
        raise ValueError(f"{name} must be {rule}, got {value!r}")
    return value


def check_int(name: str, value, *, low: int, none_ok: bool = False):
    """``value`` an integer ``>= low`` (not a bool), or None when ``none_ok``. Returns ``value``."""
    if value is None and none_ok:
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}{' or None' if none_ok else ''}, got {value!r}")
    return value


def check_choice(name: str, value, choices):
    """``value`` one of ``choices``. Returns ``value``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {tuple(choices)}, got {value!r}")
    return value


def check_bool(name: str, value):
    """``value`` a bool. Returns ``value``."""
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return value
