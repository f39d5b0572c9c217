"""The running mean and variance that both normalizations keep (Chan et al.'s parallel update, as
Stable-Baselines3's ``RunningMeanStd``).

Merging n new rows with mean x̄ and variance s² into (μ, σ², N):

    (1) μ ← μ + δ·n/(N+n),   δ = x̄ − μ
    (2) σ² ← (σ²·N + s²·n + δ²·N·n/(N+n)) / (N+n),   N ← N + n
"""
from __future__ import annotations

import numpy as np
import torch

__all__ = ["update_moments_", "update_moments_np_"]


@torch.no_grad()
def update_moments_(mean: torch.Tensor, var: torch.Tensor, count: torch.Tensor, x: torch.Tensor) -> None:
    """Eqs. (1)–(2) in place: merge the rows of ``x`` (``[n, *mean.shape]``) into ``(mean, var, count)``."""
    batch_mean, batch_var, n = x.mean(0), x.var(0, correction=0), x.shape[0]
    delta, total = batch_mean - mean, count + n
    m2 = var * count + batch_var * n + delta.pow(2) * count * n / total
    mean.copy_(mean + delta * n / total)  # eq. (1)
    var.copy_(m2 / total)  # eq. (2)
    count.copy_(total)


def update_moments_np_(mean: np.ndarray, var: np.ndarray, count: np.ndarray, x: np.ndarray) -> None:
    """Eqs. (1)–(2) in place on numpy arrays (views of the statistics tensors: the vector env's numpy path,
    :mod:`~pg_torchrl.envs.fused`). ``x.mean(0)`` and ``x.var(0)`` spelled as numpy computes them, without
    their Python-level overhead (a third of the cost on one row)."""
    n = x.shape[0]
    if n == 1:  # one row (one env): x̄ = x, s² = 0; the same floats as the general case, in fewer numpy calls
        c = float(count)  # the 0-d count as a Python float: the same float64 products, without 0-d array ops
        delta, total = x[0] - mean, c + 1.0
        m2 = var * c + delta * delta * c / total
        np.add(mean, delta / total, out=mean)  # eq. (1)
        np.divide(m2, total, out=var)  # eq. (2)
        count[...] = total
        return
    batch_mean = np.add.reduce(x, axis=0) / n
    dev = x - batch_mean
    batch_var = np.add.reduce(dev * dev, axis=0) / n
    delta, total = batch_mean - mean, count + n
    m2 = var * count + batch_var * n + delta * delta * count * n / total
    mean[...] = mean + delta * n / total  # eq. (1)
    var[...] = m2 / total  # eq. (2)
    count[...] = total
