"""The env-id check, with gymnasium alone (no torch): the CLI answers an unknown id at once."""
from __future__ import annotations

import difflib
import importlib

import gymnasium as gym

__all__ = ["check_env_id"]


def check_env_id(env_id: str) -> None:
    """Raise a ValueError naming ``env_id`` if gymnasium does not know it. gymnasium's ``module:EnvId`` form
    imports ``module`` first (where the user's env registers itself), as ``gymnasium.make`` does."""
    module, _, name = env_id.rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except Exception as err:  # the user's module: any error of its own, named
            raise ValueError(f"env id {env_id!r}: its module {module!r} does not import "
                             f"({type(err).__name__}: {err})") from None
    if name not in gym.registry:
        close = [k for k in gym.registry if k.split("-")[0].lower() == name.split("-")[0].lower()] or \
            difflib.get_close_matches(name, list(gym.registry), n=3)
        hint = f"; did you mean one of {close}?" if close else ""
        where = f" (module {module!r} imported, but it registers no such id)" if module else ""
        raise ValueError(f"unknown gymnasium env id {env_id!r}{where}{hint}")
