"""Return kernels against TorchRL's on [16, 2048, 1]: ms per call and the ratio, in one run.

    python -m benchmarks.estimators [--repeats 30] [--threads 1]

Pairs that compute the same quantity:
  reward_to_go            vs torchrl reward2go
  n_step_return(n = T)    vs torchrl vec_td1_return_estimate   (TD(1): bootstrapped Monte Carlo)
  n_step_return(n = 1)    vs torchrl td0_return_estimate
  full_return             (no TorchRL counterpart; listed for scale)
Each timing is the median over repeats, interleaving ours and theirs so machine noise hits both.
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch
from torchrl.objectives.value.functional import reward2go, td0_return_estimate, vec_td1_return_estimate

from pg_torchrl.value.functional import full_return, n_step_return, reward_to_go


def median_ms(fn, repeats):
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--shape", type=int, nargs=2, default=[16, 2048], metavar=("B", "T"))
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    B, T = args.shape
    reward = torch.randn(B, T, 1)
    value = torch.randn(B, T, 1)
    done = torch.rand(B, T, 1) < 0.01  # episodes of ~100 steps
    terminated = done & (torch.rand(B, T, 1) < 0.5)
    gamma = 0.99

    # the pairs agree before they are timed
    torch.testing.assert_close(reward_to_go(reward, done, gamma), reward2go(reward, done, gamma), atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(
        n_step_return(reward, value, done, terminated, gamma, T),
        vec_td1_return_estimate(gamma, value, reward, done=done, terminated=terminated), atol=1e-3, rtol=1e-4)
    torch.testing.assert_close(
        n_step_return(reward, value, done, terminated, gamma, 1),
        td0_return_estimate(gamma, value, reward, terminated, done=done), atol=1e-5, rtol=1e-5)

    pairs = [
        ("reward-to-go", lambda: reward_to_go(reward, done, gamma), "reward2go", lambda: reward2go(reward, done, gamma)),
        ("n-step, n = T (TD(1))", lambda: n_step_return(reward, value, done, terminated, gamma, T),
         "vec_td1_return_estimate", lambda: vec_td1_return_estimate(gamma, value, reward, done=done, terminated=terminated)),
        ("n-step, n = 1 (TD(0))", lambda: n_step_return(reward, value, done, terminated, gamma, 1),
         "td0_return_estimate", lambda: td0_return_estimate(gamma, value, reward, terminated, done=done)),
        ("n-step, n = 20", lambda: n_step_return(reward, value, done, terminated, gamma, 20), None, None),
        ("full return", lambda: full_return(reward, done, gamma), None, None),
    ]
    print(f"# return kernels on [{B}, {T}, 1], float32, {args.threads} thread(s), median of {args.repeats}")
    print()
    print("| kernel | ours (ms) | TorchRL peer | peer (ms) | peer / ours |")
    print("|---|---:|---|---:|---:|")
    for name, ours, peer_name, peer in pairs:
        ours_ms, peer_ms = [], []
        for _ in range(3):  # interleave
            ours_ms.append(median_ms(ours, args.repeats // 3 or 1))
            if peer is not None:
                peer_ms.append(median_ms(peer, args.repeats // 3 or 1))
        o = statistics.median(ours_ms)
        if peer is None:
            print(f"| {name} | {o:.3f} | — | — | — |")
        else:
            p = statistics.median(peer_ms)
            print(f"| {name} | {o:.3f} | `{peer_name}` | {p:.3f} | {p / o:.1f}× |")


if __name__ == "__main__":
    main()
