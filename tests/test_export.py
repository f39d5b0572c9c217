"""``pg-torchrl export``: the file's actions equal the trained policy's — deterministic, on the run's
normalization, as the env receives them — on a thousand observations of the env, loaded where pg_torchrl
cannot be imported (TorchScript and torch.export with torch alone, ONNX with onnxruntime)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ExplorationType, set_exploration_type

from pg_torchrl.app.config import load_config
from pg_torchrl.app.export import FORMATS, export_policy
from pg_torchrl.app.trainer import Trainer
from pg_torchrl.envs import make_env

CONFIGS = Path(__file__).parent.parent / "configs"
QUIET = ["logger.progress=false", "eval.interval=0", "eval.episodes=2", "logger.checkpoint_interval=0"]

# what each case covers: Discrete; gSDE + normal_clipped; a shared trunk; tanh_normal on a [-2, 2] box + fitted
# normalization;
# MuJoCo with running observation statistics
CASES = {
    "cartpole": ("ppo_cartpole.yaml", ["collector.total_frames=512"]),
    "pendulum": ("ppo_pendulum.yaml", ["collector.total_frames=2048"]),
    "cartpole_shared": ("a2c_cartpole.yaml", ["model.shared=true", "collector.total_frames=400"]),
    "pendulum_tanh": ("trpo_pendulum.yaml", ["collector.total_frames=2048", "model.exploration=gaussian",
                                             "model.continuous_distribution=tanh_normal", "env.normalize_obs=true",
                                             "env.running_obs_norm=false", "env.normalize_reward=false"]),
    "hopper": ("ppo_hopper.yaml", ["collector.total_frames=512"]),
}

# runs where pg_torchrl cannot be imported: loads each file with torch / onnxruntime alone
LOADER = """
import json, sys
sys.modules["pg_torchrl"] = None
import numpy as np, torch
files, obs_path, out_path = json.loads(sys.argv[1]), sys.argv[2], sys.argv[3]
obs = torch.from_numpy(np.load(obs_path))
out = {}
with torch.no_grad():
    out["torchscript"] = torch.jit.load(files["torchscript"])(obs).numpy()
    out["exported"] = torch.export.load(files["exported"]).module()(obs).numpy()
import onnxruntime
session = onnxruntime.InferenceSession(files["onnx"])
out["onnx"] = session.run(None, {"observation": obs.numpy()})[0]
np.savez(out_path, **out)
"""


@pytest.mark.parametrize("case", list(CASES))
def test_exported_actions_equal_the_trained_policys(case, tmp_path):
    if case == "hopper":
        pytest.importorskip("mujoco", reason="MuJoCo envs: pip install -c constraints.txt -e '.[mujoco]'")
    pytest.importorskip("onnxruntime", reason="ONNX export: pip install -c constraints.txt -e '.[export]'")
    config, extra = CASES[case]
    cfg = load_config(CONFIGS / config, [*QUIET, *extra, f"logger.run_dir={tmp_path}", "logger.name=run"])
    summary = Trainer(cfg).train()
    files = {fmt: str(export_policy(summary["checkpoint"], fmt, tmp_path / f"policy{suffix}")[0])
             for fmt, suffix in FORMATS.items()}
    trainer, _ = __import__("pg_torchrl").trainer_from_checkpoint(summary["checkpoint"])
    raw = make_env(cfg.env.id, 10, seed=3).rollout(100, break_when_any_done=False).get("observation")
    raw = raw.reshape(-1, raw.shape[-1])
    assert raw.shape[0] == 1000
    norm = trainer.parts.eval_obs_norm
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        obs = raw if norm is None else norm._apply_transform(raw)
        expected = trainer.actor(TensorDict({"observation": obs}, [1000])).get("action")
    if cfg.model.continuous_distribution == "normal_clipped":  # the env receives the clipped action
        space = trainer.env.action_spec.space
        expected = expected.clamp(space.low[0], space.high[0])
    np.save(tmp_path / "obs.npy", raw.numpy())
    subprocess.run([sys.executable, "-c", LOADER, json.dumps(files), str(tmp_path / "obs.npy"),
                    str(tmp_path / "out.npz")], check=True, timeout=300)
    got = np.load(tmp_path / "out.npz")
    for fmt in FORMATS:
        if expected.dtype == torch.int64:
            np.testing.assert_array_equal(got[fmt], expected.numpy(), err_msg=fmt)
        else:
            np.testing.assert_allclose(got[fmt], expected.numpy(), atol=1e-5, rtol=0, err_msg=fmt)
    assert not (expected == expected[0]).all()  # the policy is not constant: the comparison means something
