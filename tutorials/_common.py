"""What tutorials 1–4 compute and report alike: a critic fitted to returns by least squares, and the curves
and tables of their training runs. (``_setup`` is how a tutorial runs; this is what it shares.)

A comparison's results are ``{arm: Runs}``, ``Runs`` being one ``(trainer.history, trainer.train())`` per seed.
"""
from __future__ import annotations

import itertools
import textwrap
from collections.abc import Mapping, Sequence

import numpy as np
import torch

from pg_torchrl.envs import make_env
from pg_torchrl.models import make_critic
from pg_torchrl.app.plotting import finite_curve
from pg_torchrl.app.trainer import History

Runs = list[tuple[History, dict]]
Curves = list[tuple[np.ndarray, np.ndarray]]  # one (env steps, returns) per seed, as plot_curves reads them


def key_equations(doc: str) -> str:
    """Part 1 of a tutorial's printed report: the "Key equations" block of its docstring (the indented
    lines after that heading), which the later parts check and cite by number, as a markdown section."""
    lines = doc.split("Key equations", 1)[1].splitlines()[1:]
    block = itertools.takewhile(lambda line: not line.strip() or line.startswith(" "), lines)
    body = textwrap.dedent("\n".join(block)).strip("\n")
    return f"## Part 1 — the key equations\n\n```\n{body}\n```\n"


def fit_critic(obs: torch.Tensor, target: torch.Tensor, *, env_id: str, hidden_sizes: Sequence[int],
               activation: str, steps: int, seed: int):
    """V_φ by least squares on returns, min_φ Σᵢ (V_φ(sᵢ) − Gᵢ)², for states ``obs`` ``[N, obs_dim]`` and
    targets ``target`` ``[N, 1]``: a fresh ``make_critic`` net for ``env_id`` (initialized after
    ``torch.manual_seed(seed)``), ``steps`` Adam steps (lr 3e-3) on random minibatches of 1024. The targets
    are standardized for the fit and the scale is folded back into the last layer, so V_φ is in return
    units, as the estimators need."""
    torch.manual_seed(seed)
    env = make_env(env_id, 1)
    critic = make_critic(env, hidden_sizes=hidden_sizes, activation=activation)
    env.close()
    net = critic.module
    m, s = target.mean(), target.std().clamp_min(1e-6)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    for _ in range(steps):
        idx = torch.randint(len(obs), (1024,))
        loss = (net(obs[idx]) - (target[idx] - m) / s).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        net[-1].weight.mul_(s)
        net[-1].bias.mul_(s).add_(m)
    return critic


def eval_curves(results: Mapping[str, Runs]) -> dict[str, Curves]:
    """Each seed's deterministic-evaluation return against env steps, per arm."""
    return {name: [finite_curve(h.eval_frames, h.eval_return) for h, _ in runs] for name, runs in results.items()}


def train_curves(results: Mapping[str, Runs]) -> dict[str, Curves]:
    """Each seed's training-episode return against env steps, per arm."""
    return {name: [finite_curve(h.frames, h.train_return) for h, _ in runs] for name, runs in results.items()}


def results_table(results: Mapping[tuple[str, ...], Runs], *, columns: Sequence[str], solved: float,
                  best: bool = False, fps: bool = False, note: str = "") -> str:
    """A markdown table, one row per arm: the cells of the arm's key (headed ``columns``), then over its
    seeds the final eval return and the mean eval return over the run (mean ± std, ddof=0), with ``best``
    the best eval return (mean), the env steps to the first eval ≥ ``solved`` per seed and how many seeds
    reached it, with ``fps`` the training frames/s (mean); then the footnote, ``note`` added to it."""
    header = [*columns, "final eval return, mean ± std over seeds", "mean eval return over the run"]
    if best:
        header.append("best eval return, mean over seeds")
    header += [f"env steps to first eval ≥ {solved:.0f}, per seed", "reached"]
    if fps:
        header.append("frames/s")
    lines = ["| " + " | ".join(header) + " |", "|---" * len(header) + "|"]
    for key, runs in results.items():
        final = np.array([s["eval_return"] for _, s in runs])
        over_run = np.array([np.mean(finite_curve(h.eval_frames, h.eval_return)[1]) for h, _ in runs])
        cells = [*key, f"{final.mean():.1f} ± {final.std():.1f}", f"{over_run.mean():.1f} ± {over_run.std():.1f}"]
        if best:
            cells.append(f"{np.array([max(h.eval_return) for h, _ in runs]).mean():.1f}")
        reach = [h.first_reach(solved) for h, _ in runs]
        cells += [", ".join("not reached" if r is None else str(r) for r in reach),
                  f"{sum(r is not None for r in reach)}/{len(reach)}"]
        if fps:
            cells.append(f"{np.mean([s['fps'] for _, s in runs]):.0f}")
        lines.append("| " + " | ".join(cells) + " |")
    footnote = ("(std over seeds with ddof=0; 'mean eval return over the run' averages each seed's evaluations, a "
                "learning-speed summary" + (f"; {note}" if note else "") + ".)")
    return "\n".join([*lines, "", footnote, ""])


def eval_means_table(results: Mapping[str, Runs]) -> str:
    """A markdown table of the mean eval return over seeds at each evaluation (the first arm's first seed's
    evaluation steps; every run here evaluates at the same steps), one column per arm."""
    lines = ["| env steps | " + " | ".join(results) + " |", "|---" * (1 + len(results)) + "|"]
    first_arm = next(iter(results.values()))
    for i, frames in enumerate(first_arm[0][0].eval_frames):
        cells = [f"{np.mean([h.eval_return[i] for h, _ in runs]):.1f}" for runs in results.values()]
        lines.append(f"| {frames} | " + " | ".join(cells) + " |")
    return "\n".join([*lines, "", "(mean eval return over seeds at each evaluation.)", ""])
