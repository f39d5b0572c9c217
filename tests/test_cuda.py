"""``device: cuda``: the networks, losses, estimators and batches on the GPU, the envs on the CPU (skipped
without CUDA)."""
import pytest
import torch

from conftest import run_config

from pg_torchrl.app.trainer import Trainer

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(),
                                reason="no CUDA device (on a machine with one: python -m pytest tests/test_cuda.py)")


def cfg(tmp_path, config, *extra):
    return run_config(config, tmp_path, "device=cuda", "eval.interval=0", "eval.episodes=3", *extra)


@pytest.mark.parametrize("config, frames", [("ppo_cartpole.yaml", 2560), ("reinforce_cartpole.yaml", 8000),
                                            ("a2c_cartpole.yaml", 400), ("trpo_cartpole.yaml", 4096),
                                            ("trpo_mountaincar_continuous.yaml", 4096)])
def test_training_on_the_gpu_with_the_envs_on_the_cpu(tmp_path, config, frames):
    trainer = Trainer(cfg(tmp_path, config, f"collector.total_frames={frames}"))
    seen = []
    update = trainer.update

    def record(batch):
        seen.append(batch.device)
        return update(batch)

    trainer.update = record
    trainer.update.state_dict, trainer.update.start = update.state_dict, update.start
    summary = trainer.train()
    assert summary["frames"] == frames
    assert all(d.type == "cuda" for d in seen)
    assert trainer.env.device.type == "cpu"
    assert all(p.device.type == "cuda" for p in trainer.loss.parameters())


def test_two_workers_with_the_policy_on_the_gpu(tmp_path):
    trainer = Trainer(cfg(tmp_path, "ppo_cartpole.yaml", "collector.num_workers=2", "collector.total_frames=2560"))
    assert trainer.train()["frames"] == 2560


def test_resume_on_the_gpu_is_exact(tmp_path):
    from pg_torchrl.app.checkpoint import load_checkpoint
    from pg_torchrl.app.trainer import trainer_from_checkpoint

    a = Trainer(cfg(tmp_path / "a", "ppo_cartpole.yaml", "collector.total_frames=2560"))
    a.train()
    b = Trainer(cfg(tmp_path / "b", "ppo_cartpole.yaml", "collector.total_frames=1280"))
    b.train()
    resumed, _ = trainer_from_checkpoint(tmp_path / "b" / "run" / "checkpoint.pt", ["collector.total_frames=2560"],
                                         resume=True)
    resumed.train()
    sa, sb = (load_checkpoint(p / "run" / "checkpoint.pt") for p in (tmp_path / "a", tmp_path / "b"))
    for k in sa["actor"]:
        assert torch.equal(sa["actor"][k], sb["actor"][k]), k
