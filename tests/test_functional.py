"""Return kernels against naive reference loops and against TorchRL's kernels."""

import pytest
import torch
from hypothesis import assume, given, settings, strategies as st
from torchrl.objectives.value.functional import reward2go, td0_return_estimate, vec_td1_return_estimate

from pg_torchrl.value.functional import full_return, n_step_return, reward_to_go


# ---- naive references: loops over every row and step, float64 -------------------------------------
def ref_reward_to_go(reward, done, gamma):
    r, d = reward.double().reshape(-1, reward.shape[-2]), done.reshape(-1, done.shape[-2])
    out = torch.zeros_like(r)
    for b in range(r.shape[0]):
        for t in range(r.shape[1]):
            g, k = 0.0, 0
            while t + k < r.shape[1]:
                g += gamma**k * r[b, t + k].item()
                if d[b, t + k]:
                    break
                k += 1
            out[b, t] = g
    return out.reshape(reward.shape)


def ref_full_return(reward, done, gamma):
    r, d = reward.double().reshape(-1, reward.shape[-2]), done.reshape(-1, done.shape[-2])
    out = torch.zeros_like(r)
    for b in range(r.shape[0]):
        start = 0
        for t in range(r.shape[1]):
            if d[b, t] or t == r.shape[1] - 1:
                ret = sum(gamma ** (k - start) * r[b, k].item() for k in range(start, t + 1))
                out[b, start : t + 1] = ret
                start = t + 1
    return out.reshape(reward.shape)


def ref_n_step(reward, value, done, terminated, gamma, n, windows="fixed"):
    shape = reward.shape
    r, v = reward.double().reshape(-1, shape[-2]), value.double().reshape(-1, shape[-2])
    d, te = done.reshape(-1, shape[-2]), terminated.reshape(-1, shape[-2])
    out = torch.zeros_like(r)
    T = r.shape[1]
    for b in range(r.shape[0]):
        for t in range(T):
            g = 0.0
            horizon = n if windows == "fixed" else n - t % n  # rollout: to the end of t's segment
            for k in range(horizon):
                e = t + k
                g += gamma**k * r[b, e].item()
                if d[b, e] or k == horizon - 1 or e == T - 1:
                    if not te[b, e]:
                        g += gamma ** (k + 1) * v[b, e].item()
                    break
            out[b, t] = g
    return out.reshape(shape)


@st.composite
def batches(draw, max_batch_dims=2, min_batch_dims=0, min_T=1):
    nb = draw(st.integers(min_batch_dims, max_batch_dims))
    bshape = tuple(draw(st.lists(st.integers(1, 3), min_size=nb, max_size=nb)))
    T = draw(st.integers(min_T, 12))
    seed = draw(st.integers(0, 2**31 - 1))
    p_done = draw(st.sampled_from([0.0, 0.2, 0.5, 1.0]))
    g = torch.Generator().manual_seed(seed)
    shape = (*bshape, T, 1)
    reward = torch.randn(shape, generator=g)
    done = torch.rand(shape, generator=g) < p_done
    terminated = done & (torch.rand(shape, generator=g) < 0.5)
    value = torch.randn(shape, generator=g)
    gamma = draw(st.sampled_from([0.0, 0.5, 0.9, 0.99, 1.0]))
    return reward, value, done, terminated, gamma


@settings(max_examples=150, deadline=None)
@given(batches())
def test_reward_to_go_matches_loop(data):
    reward, _, done, _, gamma = data
    torch.testing.assert_close(reward_to_go(reward, done, gamma).double(), ref_reward_to_go(reward, done, gamma),
                               atol=1e-5, rtol=1e-5)


@settings(max_examples=150, deadline=None)
@given(batches())
def test_full_return_matches_loop(data):
    reward, _, done, _, gamma = data
    torch.testing.assert_close(full_return(reward, done, gamma).double(), ref_full_return(reward, done, gamma),
                               atol=1e-5, rtol=1e-5)


@settings(max_examples=150, deadline=None)
@given(batches(), st.integers(1, 15))
def test_n_step_matches_loop(data, n):
    reward, value, done, terminated, gamma = data
    torch.testing.assert_close(
        n_step_return(reward, value, done, terminated, gamma, n).double(),
        ref_n_step(reward, value, done, terminated, gamma, n),
        atol=1e-5, rtol=1e-5,
    )


@settings(max_examples=150, deadline=None)
@given(batches(), st.integers(1, 15))
def test_rollout_windows_match_loop(data, n):
    reward, value, done, terminated, gamma = data
    torch.testing.assert_close(
        n_step_return(reward, value, done, terminated, gamma, n, windows="rollout").double(),
        ref_n_step(reward, value, done, terminated, gamma, n, windows="rollout"),
        atol=1e-5, rtol=1e-5,
    )


@settings(max_examples=60, deadline=None)
@given(batches(min_batch_dims=1, max_batch_dims=1, min_T=2), st.integers(2, 6))  # TorchRL's kernels fail on T = 1
def test_rollout_windows_are_td1_per_segment(data, n):
    """SB3's A2C return: TD(1) (GAE with λ = 1) over each n-step rollout segment."""
    reward, value, done, terminated, gamma = data
    assume(gamma > 0)
    B, T = reward.shape[:2]
    T = T - T % n
    assume(T >= n)
    seg = lambda x: x[:, :T].reshape(B * T // n, n, 1)  # noqa: E731
    theirs = vec_td1_return_estimate(gamma, seg(value), seg(reward), done=seg(done), terminated=seg(terminated))
    ours = n_step_return(reward[:, :T], value[:, :T], done[:, :T], terminated[:, :T], gamma, n, windows="rollout")
    torch.testing.assert_close(ours, theirs.reshape(B, T, 1), atol=1e-4, rtol=1e-4)


def test_rollout_and_fixed_differ_by_hand():
    # 4 steps, no episode end, γ = 0.5, V(s') = 10; n = 2
    reward, value = torch.ones(1, 4, 1), torch.full((1, 4, 1), 10.0)
    never = torch.zeros(1, 4, 1, dtype=torch.bool)
    fixed = n_step_return(reward, value, never, never, 0.5, 2).flatten().tolist()
    rollout = n_step_return(reward, value, never, never, 0.5, 2, windows="rollout").flatten().tolist()
    assert fixed == [1 + 0.5 + 0.25 * 10, 1 + 0.5 + 0.25 * 10, 1 + 0.5 + 0.25 * 10, 1 + 0.5 * 10]
    assert rollout == [1 + 0.5 + 0.25 * 10, 1 + 0.5 * 10, 1 + 0.5 + 0.25 * 10, 1 + 0.5 * 10]


def test_hand_computed_values():
    reward = torch.ones(1, 4, 1)
    done = torch.tensor([0, 1, 0, 0], dtype=torch.bool).reshape(1, 4, 1)
    assert reward_to_go(reward, done, 0.5).flatten().tolist() == [1.5, 1.0, 1.5, 1.0]
    assert full_return(reward, done, 0.5).flatten().tolist() == [1.5, 1.5, 1.5, 1.5]
    # n=2, V(s') = 10 everywhere; done at step 1 is a truncation (bootstrap kept), batch end bootstraps
    value = torch.full((1, 4, 1), 10.0)
    terminated = torch.zeros_like(done)
    out = n_step_return(reward, value, done, terminated, 0.5, 2).flatten().tolist()
    assert out == [1 + 0.5 + 0.25 * 10, 1 + 0.5 * 10, 1 + 0.5 + 0.25 * 10, 1 + 0.5 * 10]
    # the same done as a termination drops the bootstrap of the windows that end there
    out = n_step_return(reward, value, done, done, 0.5, 2).flatten().tolist()
    assert out == [1.5, 1.0, 1 + 0.5 + 0.25 * 10, 1 + 0.5 * 10]


def test_time_first_layout():
    """[T, B, 1] with time_dim=0 gives the [B, T, 1] results transposed, for every kernel."""
    torch.manual_seed(0)
    reward, value = torch.randn(3, 7, 1), torch.randn(3, 7, 1)
    done = torch.rand(3, 7, 1) < 0.3
    term = done & (torch.rand(3, 7, 1) < 0.5)
    tr = lambda x: x.transpose(0, 1)  # noqa: E731
    torch.testing.assert_close(tr(reward_to_go(tr(reward), tr(done), 0.9, time_dim=0)), reward_to_go(reward, done, 0.9))
    torch.testing.assert_close(tr(full_return(tr(reward), tr(done), 0.9, time_dim=0)), full_return(reward, done, 0.9))
    for windows in ("fixed", "rollout"):
        torch.testing.assert_close(
            tr(n_step_return(tr(reward), tr(value), tr(done), tr(term), 0.9, 3, time_dim=0, windows=windows)),
            n_step_return(reward, value, done, term, 0.9, 3, windows=windows),
        )


def test_long_horizon_is_numerically_sound():
    # 5000 steps, no episode end, γ = 0.9: a γ^{-t} formulation overflows float32 (0.9^-5000 = 1e228)
    T = 5000
    reward = torch.rand(2, T, 1)
    done = torch.zeros(2, T, 1, dtype=torch.bool)
    for gamma in (0.9, 0.999, 1.0):
        got = reward_to_go(reward, done, gamma)
        assert torch.isfinite(got).all()
        # float64 backward recursion
        ref = torch.zeros(2, T, dtype=torch.float64)
        acc = torch.zeros(2, dtype=torch.float64)
        for t in reversed(range(T)):
            acc = reward[:, t, 0].double() + gamma * acc
            ref[:, t] = acc
        torch.testing.assert_close(got.squeeze(-1).double(), ref, rtol=1e-6, atol=0)
    g = n_step_return(reward, torch.ones_like(reward), done, done, 0.9, 3000)
    assert torch.isfinite(g).all()


# ---- equivalences with TorchRL's kernels ----------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(batches(min_batch_dims=1, min_T=2))  # TorchRL's kernels fail on T = 1
def test_n1_is_td0(data):
    reward, value, done, terminated, gamma = data
    ours = n_step_return(reward, value, done, terminated, gamma, 1)
    theirs = td0_return_estimate(gamma, value, reward, terminated, done=done)
    torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=1e-5)


@settings(max_examples=60, deadline=None)
@given(batches(min_batch_dims=1, min_T=2), st.integers(0, 5))  # TorchRL's kernels fail on T = 1
def test_n_ge_T_is_td1(data, extra):
    reward, value, done, terminated, gamma = data
    assume(gamma > 0)  # TorchRL's vec_td1_return_estimate raises IndexError at gamma = 0
    T = reward.shape[-2]
    ours = n_step_return(reward, value, done, terminated, gamma, T + extra)
    theirs = vec_td1_return_estimate(gamma, value, reward, done=done, terminated=terminated)
    torch.testing.assert_close(ours, theirs, atol=1e-4, rtol=1e-4)


@settings(max_examples=60, deadline=None)
@given(batches(min_batch_dims=1, min_T=2))  # TorchRL's kernels fail on T = 1
def test_reward_to_go_is_reward2go(data):
    reward, _, done, _, gamma = data
    assume(gamma > 0)  # TorchRL's reward2go raises IndexError at gamma = 0
    torch.testing.assert_close(reward_to_go(reward, done, gamma), reward2go(reward, done, gamma),
                               atol=1e-5, rtol=1e-5)


# ---- input checking ------------------------------------------------------------------------------
def test_errors_name_the_bad_input():
    r = torch.zeros(2, 5, 1)
    with pytest.raises(ValueError, match="done has shape"):
        reward_to_go(r, torch.zeros(2, 4, 1, dtype=torch.bool), 0.9)
    with pytest.raises(ValueError, match="gamma"):
        reward_to_go(r, torch.zeros_like(r, dtype=torch.bool), 1.5)
    with pytest.raises(ValueError, match="n must be"):
        n_step_return(r, r, r.bool(), r.bool(), 0.9, 0)
    with pytest.raises(ValueError, match="windows"):
        n_step_return(r, r, r.bool(), r.bool(), 0.9, 2, windows="sliding")
    with pytest.raises(ValueError, match="at least 2 dims"):
        reward_to_go(torch.zeros(5), torch.zeros(5, dtype=torch.bool), 0.9)


def test_kernels_do_not_modify_inputs():
    r = torch.randn(2, 6, 1)
    d = torch.rand(2, 6, 1) < 0.3
    r0, d0 = r.clone(), d.clone()
    n_step_return(r, r, d, d, 0.9, 3)
    n_step_return(r, r, d, d, 0.9, 1)
    full_return(r, d, 0.9)
    assert torch.equal(r, r0) and torch.equal(d, d0)


def test_dtypes_and_scalar_gamma_tensors():
    r = torch.randn(2, 5, 1, dtype=torch.float64)
    d = torch.zeros(2, 5, 1, dtype=torch.bool)
    for gamma in (0.9, torch.tensor(0.9), torch.tensor(0.9, dtype=torch.float64)):
        assert reward_to_go(r, d, gamma).dtype == torch.float64
    # the output has the reward's dtype on every path, also n = 1 with float64 values
    assert n_step_return(r.float(), r, d, d, 0.9, 1).dtype == torch.float32
    assert n_step_return(r.float(), r, d, d, 0.9, 3).dtype == torch.float32
    # integer rewards are not truncated
    ints = torch.ones(1, 3, 1, dtype=torch.long)
    torch.testing.assert_close(reward_to_go(ints, torch.zeros(1, 3, 1, dtype=torch.bool), 0.5),
                               torch.tensor([[[1.75], [1.5], [1.0]]]))


@pytest.mark.parametrize("bad,match", [
    (dict(gamma=torch.full((2, 5, 1), 0.5)), "gamma must be a scalar"),
    (dict(gamma=torch.tensor(1.5)), "gamma must lie"),
    (dict(reward=torch.zeros(2, 5)), "singleton feature dim"),
    (dict(reward=torch.zeros(2, 0, 1)), "no time steps"),
    (dict(time_dim=-1), "time_dim"),
])
def test_more_bad_inputs(bad, match):
    args = {"reward": torch.zeros(2, 5, 1), "gamma": 0.9, "time_dim": -2, **bad}
    done = torch.zeros(args["reward"].shape, dtype=torch.bool)
    with pytest.raises(ValueError, match=match):
        reward_to_go(args["reward"], done, args["gamma"], time_dim=args["time_dim"])
