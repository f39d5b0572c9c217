"""How every tutorial is set up: the budget and where its figures go, read from its environment, and the
overrides that keep its Trainer runs quiet.

    PG_TORCHRL_TUTORIAL_BUDGET=tiny (CI) | full (default)
    PG_TORCHRL_TUTORIAL_OUT=<dir>   figures' directory (default: docs/figures/ for full, a temp dir for tiny)
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Every Trainer run in a tutorial: no logger files, no progress bar, no intermediate checkpoints.
QUIET = ["logger.backend=none", "logger.progress=false", "logger.checkpoint_interval=0"]


def budget_and_output(budgets: dict, tutorial: str):
    """``(budget name, budget, figures directory)``, the directory created."""
    name = os.environ.get("PG_TORCHRL_TUTORIAL_BUDGET", "full")
    if name not in budgets:
        raise SystemExit(f"PG_TORCHRL_TUTORIAL_BUDGET={name!r}: expected one of {sorted(budgets)}")
    out = os.environ.get("PG_TORCHRL_TUTORIAL_OUT")
    if out:
        out_dir = Path(out)
    elif name == "full":
        out_dir = ROOT / "docs" / "figures"
    else:
        out_dir = Path(tempfile.mkdtemp(prefix=f"pg_torchrl_tutorial{tutorial}_"))
    out_dir.mkdir(parents=True, exist_ok=True)
    return name, budgets[name], out_dir
