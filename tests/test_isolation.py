"""The guard in conftest.py that runs every test in its ``tmp_path`` and restores the process-wide state.

Order-dependent by design: ``test_a_trainer_changes_the_global_state`` changes it as every ``Trainer`` does
(seeds, thread count) and more; ``test_the_next_test_finds_it_restored``, which pytest runs next, checks that
the guard put it back. It compares with the state this module saw when it was imported (at collection, before
any test ran), so run alone it still checks that no earlier test leaked."""
import os
import random
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import GlobalState, run_config

pytestmark = pytest.mark.xdist_group("test_isolation")  # with -n: one worker, in this order

AT_IMPORT = GlobalState()


def same_state(a: GlobalState, b: GlobalState) -> list[str]:
    """The names of what differs between two snapshots."""
    differs = {
        "torch RNG": not torch.equal(a.torch_rng, b.torch_rng),
        "numpy RNG": any(not np.array_equal(x, y) for x, y in zip(a.numpy_rng, b.numpy_rng)),
        "random RNG": a.python_rng != b.python_rng,
        "torch threads": a.threads != b.threads,
        "default dtype": a.dtype != b.dtype,
    }
    return [name for name, changed in differs.items() if changed]


def test_a_trainer_changes_the_global_state(tmp_path):
    from pg_torchrl.app.trainer import Trainer

    threads = torch.get_num_threads() + 1
    trainer = Trainer(run_config("ppo_cartpole.yaml", tmp_path, "logger.backend=none", "seed=123",
                                 f"num_threads={threads}"))
    trainer.close()
    random.seed(123)
    torch.set_default_dtype(torch.float64)
    assert Path.cwd() == tmp_path
    os.chdir(tmp_path.parent)
    assert same_state(AT_IMPORT, GlobalState()) == ["torch RNG", "numpy RNG", "random RNG", "torch threads",
                                                    "default dtype"]


def test_the_next_test_finds_it_restored(tmp_path):
    assert same_state(AT_IMPORT, GlobalState()) == [] and Path.cwd() == tmp_path


def test_restore_puts_back_what_was_saved():
    saved = GlobalState()
    expected = (torch.rand(3), np.random.rand(3), random.random())
    saved.restore()
    torch.manual_seed(7), np.random.seed(7), random.seed(7)
    torch.set_default_dtype(torch.float64)
    saved.restore()
    assert same_state(saved, GlobalState()) == [] and torch.get_default_dtype() == torch.float32
    again = (torch.rand(3), np.random.rand(3), random.random())
    assert torch.equal(again[0], expected[0]) and np.array_equal(again[1], expected[1]) and again[2] == expected[2]
