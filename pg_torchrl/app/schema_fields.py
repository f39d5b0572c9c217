"""Markers for config fields whose default a library constructor owns (no imports: the algorithms'
declarations and the schema both use them).

``ctor("module:callable", param)``: the default is that callable's parameter ``param`` (default: the field's
name); ``from_loss()`` / ``from_update()``: the algorithm's loss class's / update rule's, so it differs per
algorithm. The schema default is OmegaConf's ``MISSING`` (``"???"``) until
:func:`pg_torchrl.app.config.resolve_defaults` reads the signature, after the keys and types are checked.
"""
from __future__ import annotations

from dataclasses import field
from typing import Any

MISSING = "???"  # OmegaConf's marker of a missing value (omegaconf.MISSING)

__all__ = ["ctor", "from_loss", "from_update", "MISSING"]


def ctor(target: str, param: str | None = None, *, factory: bool = False) -> Any:
    """A field whose default is ``target``'s parameter ``param``; ``factory``: a list field."""
    meta = {"default_from": target, "param": param}
    if factory:
        return field(default_factory=lambda: MISSING, metadata=meta)
    return field(default=MISSING, metadata=meta)


def from_loss(param: str | None = None) -> Any:
    """A field whose default is the algorithm's loss class's (``None`` where the class has no such parameter)."""
    return ctor("@loss", param)


def from_update(param: str | None = None) -> Any:
    """A field whose default is the algorithm's update rule's."""
    return ctor("@update", param)
