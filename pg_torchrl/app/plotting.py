"""Learning-curve figures (matplotlib, headless)."""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from pg_torchrl.app._io import atomic_write


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> None:
    """PNG through a temporary file and a rename, so an interrupted save leaves no partial figure."""
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=120))


def plot_history(history, *, title: str, path: str | Path, episodes: int | None = None) -> Path:
    """One run: training return (mean of the episodes finished in each batch) and deterministic
    evaluation return (mean ± std over the ``episodes`` evaluation episodes) against env steps.

    A batch in which no episode finished has no training return (NaN); the line joins the batches that
    have one, each marked with a dot, so a value that stands alone between such batches is drawn too (a line
    through the NaNs would show only runs of consecutive values: MountainCar's curve would start late).
    Both curves often sit at the same value (CartPole's 500): the training line is drawn on top of the
    evaluation markers and their error bars, so neither hides the other, and the legend goes below the axes,
    where it covers no curve. An empty history gives empty axes."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    if history.eval_frames:
        m, s = np.asarray(history.eval_return), np.asarray(history.eval_std)
        over = f"{episodes} episodes" if episodes is not None else "the evaluation episodes"
        ax.errorbar(history.eval_frames, m, yerr=s, fmt="s--", color="C1", markersize=6, capsize=3, zorder=2,
                    label=f"evaluation (deterministic, mean ± std over {over})")
    frames, train = np.asarray(history.frames, dtype=float), np.asarray(history.train_return, dtype=float)
    finite = np.isfinite(train)
    ax.plot(frames[finite], train[finite], color="C0", linewidth=1.2, marker=".", markersize=3, zorder=3,
            label="training (mean return of the episodes finished in each batch)")
    return _finish(plt, fig, ax, "episode return (true)", title, path)


def finite_curve(x, y) -> tuple[np.ndarray, np.ndarray]:
    """Finite points, one per x (the last one wins), sorted by x, as ``np.interp`` needs."""
    points = {int(a): float(b) for a, b in zip(x, y) if np.isfinite(b)}
    xs = np.array(sorted(points))
    return xs, np.array([points[a] for a in xs])


def plot_curves(
    curves: Mapping[str, Sequence[tuple[np.ndarray, np.ndarray]]],
    *,
    grid: np.ndarray,
    title: str,
    path: str | Path,
    ylabel: str = "episode return",
) -> Path:
    """Several methods, several seeds each: each seed's ``(steps, returns)`` is interpolated onto ``grid``;
    the plot shows the mean and the min–max band over seeds."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, runs in curves.items():
        ys = np.stack([np.interp(grid, x, y) for x, y in runs])
        mean = ys.mean(0)
        ax.plot(grid, mean, label=f"{label} ({len(runs)} seeds)")
        ax.fill_between(grid, ys.min(0), ys.max(0), alpha=0.2)
    return _finish(plt, fig, ax, ylabel, title, path)


def _finish(plt, fig, ax, ylabel: str, title: str, path: str | Path) -> Path:
    """Labels, grid, the legend below the axes; save (atomically) and close."""
    ax.set_xlabel("env steps")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    entries = len(ax.get_legend_handles_labels()[1])
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False, ncol=1 if entries <= 2 else 2)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return Path(path)
