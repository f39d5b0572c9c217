"""Pure return kernels over batches of trajectories.

Shape convention (as in ``torchrl.objectives.value.functional``): every tensor is ``[*B, T, 1]`` with time
at ``time_dim`` (default ``-2``); ``*B`` are any batch dims (parallel envs, ...). Episodes may begin and
end anywhere inside a row: ``done[t]`` (= terminated | truncated) means the episode ended with the
transition at ``t``, so step ``t + 1`` of the same row starts a new one.

Sibling kernels take their arguments in one order: ``reward, [next_state_value,] done, [terminated,]
gamma``. ``done`` and ``terminated`` are always separate arguments.

All kernels are built on one primitive, a discounted window sum with resets computed by doubling
(a Hillis–Steele scan over the linear recurrence ``Sₜ = xₜ + cₜ Sₜ₊₁``): ``⌈log₂ n⌉`` vectorized
steps, no Python loop over time or batch, and only products of discounts ``γ ≤ 1`` (no ``γ⁻ᵗ`` factors
that overflow over thousands of steps). The scan runs in float64 (the products ``γ^{2ᵏ}`` built by
repeated squaring would otherwise lose digits over thousands of steps) and returns the reward's dtype
(the default float dtype for integer rewards). ``gamma`` is a number or a 0-dim tensor in ``[0, 1]``.

Reference: the seed derivation, "Stepping Through Policy Gradients: From REINFORCE to PPO" — REINFORCE
(full return R(τ)), reward-to-go, and the n-step return of A2C.
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["reward_to_go", "full_return", "n_step_return", "check_gamma", "WINDOWS"]


def _check_inputs(reward: Tensor, time_dim: int, **others: Tensor) -> None:
    if reward.ndim < 2:
        raise ValueError(f"reward must have at least 2 dims ([*B, T, 1]), got shape {tuple(reward.shape)}")
    if reward.shape[-1] != 1:
        raise ValueError(
            f"reward must end in a singleton feature dim ([*B, T, 1]), got shape {tuple(reward.shape)}"
        )
    if not -reward.ndim <= time_dim < reward.ndim or time_dim % reward.ndim == reward.ndim - 1:
        raise ValueError(f"time_dim={time_dim} is not a time dimension of a {reward.ndim}-dim reward [*B, T, 1]")
    if reward.shape[time_dim] == 0:
        raise ValueError(f"reward has no time steps (shape {tuple(reward.shape)}, time_dim={time_dim})")
    for name, x in others.items():
        if x.shape != reward.shape:
            raise ValueError(
                f"{name} has shape {tuple(x.shape)} but reward has shape {tuple(reward.shape)}; "
                "all inputs must be [*B, T, 1] with the same shape"
            )


def check_gamma(gamma: float | Tensor) -> float | Tensor:
    """A discount in [0, 1]: a Python number or a 0-dim tensor; otherwise a ``ValueError`` naming ``gamma``.
    The one γ check: every constructor that takes a discount (estimators, reward normalization, shaping)
    calls it. Returns ``gamma``."""
    if torch.is_tensor(gamma):
        if gamma.ndim != 0:
            raise ValueError(f"gamma must be a scalar (a number or a 0-dim tensor), got shape {tuple(gamma.shape)}")
    try:
        value = float(gamma)
    except (TypeError, ValueError):
        raise ValueError(f"gamma must be a number in [0, 1], got {gamma!r}") from None
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"gamma must lie in [0, 1], got {value}")
    return gamma


def _out_dtype(reward: Tensor) -> torch.dtype:
    return reward.dtype if reward.is_floating_point() else torch.get_default_dtype()


def _shift(x: Tensor, k: int) -> Tensor:
    """``y[..., t] = x[..., t + k]`` along the last dim, zero past the end."""
    if k >= x.shape[-1]:
        return torch.zeros_like(x)
    return torch.cat([x[..., k:], x.new_zeros(*x.shape[:-1], k)], dim=-1)


def _window_sum(x: Tensor, carry: Tensor, n: int) -> Tensor:
    """Windowed linear recurrence along the last dim.

    Returns ``Wₜ = Σ_{k=0}^{n-1} (Π_{j<k} c_{t+j}) x_{t+k}`` with ``x`` and ``c`` zero past the end:
    the first ``n`` terms of ``Sₜ = xₜ + cₜ Sₜ₊₁``. With ``cₜ = γ(1 − doneₜ)`` this is the discounted
    sum of at most ``n`` rewards that stops after the step where the episode ends.

    Doubling: a block of length ``p`` (``Bₜ``, its carry ``Pₜ = Π_{j<p} c_{t+j}``) is joined to itself,
    ``B ← B + P·shift(B, p)``, ``P ← P·shift(P, p)``; the blocks whose bit is set in ``n`` are appended to
    the result in turn, ``W ← W + Q·shift(B, L)``, ``Q ← Q·shift(P, L)``, ``L ← L + p``.
    """
    T = x.shape[-1]
    n = min(n, T)
    block, block_carry = x, carry
    out, out_carry, length, p = None, None, 0, 1
    while True:
        if n & p:
            if out is None:
                out, out_carry = block, block_carry
            else:
                out = out + out_carry * _shift(block, length)
                out_carry = out_carry * _shift(block_carry, length)
            length += p
        if 2 * p > n:
            return out
        block = block + block_carry * _shift(block, p)
        block_carry = block_carry * _shift(block_carry, p)
        p *= 2


def _to_last(x: Tensor, time_dim: int) -> Tensor:
    return x.transpose(time_dim, -1)


def reward_to_go(reward: Tensor, done: Tensor, gamma: float | Tensor, *, time_dim: int = -2) -> Tensor:
    """Discounted reward-to-go within each episode.

    ``Gₜ = Σ_{k=0}^{T_ep − t − 1} γᵏ r_{t+k}``, i.e. ``Gₜ = rₜ + γ (1 − doneₜ) Gₜ₊₁``: the sum stops after the
    step where the episode ends and at the end of the batch (no bootstrap; see :func:`n_step_return` for
    the bootstrapped form).

    Args:
        reward: ``[*B, T, 1]`` rewards ``rₜ`` (``("next", "reward")``).
        done: ``[*B, T, 1]`` bool, the episode ended at step ``t`` (terminated or truncated).
        gamma: discount in ``[0, 1]``.
        time_dim: the time dimension.

    Returns:
        ``[*B, T, 1]`` tensor of ``Gₜ``.
    """
    _check_inputs(reward, time_dim, done=done)
    check_gamma(gamma)
    r = _to_last(reward, time_dim).to(torch.float64)
    carry = gamma * (~_to_last(done, time_dim).bool()).to(r.dtype)
    return _to_last(_window_sum(r, carry, r.shape[-1]), time_dim).to(_out_dtype(reward))


def full_return(reward: Tensor, done: Tensor, gamma: float | Tensor, *, time_dim: int = -2) -> Tensor:
    """Discounted return of the whole episode, broadcast to each of its steps.

    ``R(τ) = Σ_{t=0}^{T_ep − 1} γᵗ rₜ`` summed from the episode's first step, which is ``G`` (the
    reward-to-go) at that step: ``Rₜ = G_{start(t)}``. An episode that began before the batch counts from
    the batch's first step.

    Args and returns as :func:`reward_to_go`.
    """
    _check_inputs(reward, time_dim, done=done)
    return _from_episode_start(reward_to_go(reward, done, gamma, time_dim=time_dim), done, time_dim=time_dim)


WINDOWS = ("fixed", "rollout")


def n_step_return(
    reward: Tensor,
    next_state_value: Tensor,
    done: Tensor,
    terminated: Tensor,
    gamma: float | Tensor,
    n: int,
    *,
    time_dim: int = -2,
    windows: str = "fixed",
) -> Tensor:
    """n-step bootstrapped return.

    ``Rₜ⁽ⁿ⁾ = Σ_{k=0}^{m−1} γᵏ r_{t+k} + γᵐ (1 − terminated_e) V(s'_e)``, ``e = t + m − 1``,

    where the window of ``m ≤ n`` steps ends at step ``e``. ``V(s'_e)`` is ``next_state_value`` at ``e``,
    the value of the observation that followed step ``e``: the bootstrap is dropped when the window ends
    on a termination and kept on truncation, at the batch end, and where the horizon ends it.

    ``windows`` says where the horizon ends a window:

    - ``"fixed"`` (default): every step looks ``n`` steps ahead, ``e = min(t + n − 1, episode end,
      T − 1)``, so ``s'_e = s_{t+n}`` inside an episode. ``n = 1`` is TD(0), ``n ≥ T`` is TD(1).
    - ``"rollout"``: the batch is cut into consecutive segments of ``n`` steps (``[0, n)``, ``[n, 2n)``,
      ...) and each step's window runs to the end of its segment (or episode), as in A3C and
      Stable-Baselines3's A2C (GAE with λ = 1 over an ``n_steps`` rollout). The first step of a segment
      gets an n-step return, the last one a 1-step return: horizons vary from ``n`` down to 1, so the
      bias–variance trade-off differs from step to step, where ``"fixed"`` gives every step the same one.

    Args:
        reward: ``[*B, T, 1]`` rewards.
        next_state_value: ``[*B, T, 1]`` ``V(s'ₜ)``, the value of the next observation of each step.
        done: ``[*B, T, 1]`` bool, terminated or truncated.
        terminated: ``[*B, T, 1]`` bool, the episode ended in a terminal state.
        gamma: discount in ``[0, 1]``.
        n: horizon ``≥ 1``.
        time_dim: the time dimension.
        windows: ``"fixed"`` or ``"rollout"``.
    """
    _check_inputs(
        reward, time_dim, next_state_value=next_state_value, done=done, terminated=terminated
    )
    check_gamma(gamma)
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if windows not in WINDOWS:
        raise ValueError(f"windows must be one of {WINDOWS}, got {windows!r}")
    if n == 1:  # TD(0): rₜ + γ (1 − terminatedₜ) V(s'ₜ), no window to sum
        return (reward + next_state_value.masked_fill(terminated.bool(), 0.0).mul_(gamma)).to(_out_dtype(reward))
    r = _to_last(reward, time_dim).to(torch.float64)
    v = _to_last(next_state_value, time_dim).to(r.dtype)
    d = _to_last(done, time_dim).bool()
    term = _to_last(terminated, time_dim).bool()
    T = r.shape[-1]
    n = min(n, T)
    gamma_t = torch.as_tensor(gamma, dtype=r.dtype, device=r.device)
    if windows == "rollout":
        # every window ends at the first cut ≥ t — its episode's end, its segment's or the batch's, at most n
        # steps on — and bootstraps there unless the episode terminated: one recurrence,
        # Rₜ = xₜ + γ(1 − cutₜ) Rₜ₊₁ with xₜ = rₜ + γ·cutₜ(1 − terminatedₜ) V(s'ₜ)
        idx = torch.arange(T, device=r.device)
        cut = d | ((idx + 1) % n == 0) | (idx == T - 1)
        x = r + gamma_t * v.masked_fill(~cut | term, 0.0)
        return _to_last(_window_sum(x, gamma_t * (~cut).to(r.dtype), n), time_dim).to(_out_dtype(reward))
    # fixed windows: n steps, cut short where the episode ends (a window never crosses it) or the batch does
    idx = torch.arange(T, device=r.device).expand(r.shape)
    rewards = _window_sum(r, gamma_t * (~d).to(r.dtype), n)

    # e = min(t + n − 1, the episode's end ≥ t, T − 1): the last step of each window.
    last = torch.full_like(idx, T - 1)
    next_cut = torch.where(d, idx, last).flip(-1).cummin(dim=-1).values.flip(-1)
    end = torch.minimum(next_cut, (idx + n - 1).clamp(max=T - 1))
    m = (end - idx + 1).to(r.dtype)
    bootstrap = torch.where(term, torch.zeros_like(v), v).gather(-1, end)
    return _to_last(rewards + gamma_t**m * bootstrap, time_dim).to(_out_dtype(reward))


def _from_episode_start(x: Tensor, done: Tensor, *, time_dim: int = -2) -> Tensor:
    """``yₜ = x_{start(t)}``: each step takes the value at the first step of its episode (or of the batch)."""
    x_, d = _to_last(x, time_dim), _to_last(done, time_dim).bool()
    idx = torch.arange(x_.shape[-1], device=x_.device).expand(x_.shape)
    is_start = torch.cat([torch.ones_like(d[..., :1]), d[..., :-1]], dim=-1)
    start = torch.where(is_start, idx, torch.zeros_like(idx)).cummax(dim=-1).values
    return _to_last(x_.gather(-1, start), time_dim)
