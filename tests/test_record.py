"""``pg-torchrl record``: the deterministic policy rendered to MP4 / GIF, each episode's true return printed —
the returns ``pg-torchrl evaluate`` reports for the same seeds; and ``eval.record_every``: a video of every K-th
evaluation during training, in the run directory and to the logger, outside the training clock."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pg_torchrl.app.config import ConfigError, load_config
from pg_torchrl.app.record import EvalVideos, RecordError, headless_gl, record
from pg_torchrl.app.trainer import Trainer, evaluate, trainer_from_checkpoint

CONFIGS = Path(__file__).parent.parent / "configs"
QUIET = ["logger.progress=false", "eval.interval=0", "eval.episodes=2", "logger.checkpoint_interval=0"]


def _trained(tmp_path, config, *extra):
    cfg = load_config(CONFIGS / config, [*QUIET, *extra, f"logger.run_dir={tmp_path}", "logger.name=run"])
    return Trainer(cfg).train()["checkpoint"]


def test_records_the_episodes_evaluate_measures(tmp_path, capsys):
    pytest.importorskip("imageio_ffmpeg", reason="MP4 video: pip install -c constraints.txt -e '.[video]'")
    ckpt = _trained(tmp_path, "ppo_pendulum.yaml", "collector.total_frames=1024")
    out, returns = record(ckpt, episodes=2, out=tmp_path / "agent.mp4")
    assert out.stat().st_size > 1000 and len(returns) == 2
    printed = [line for line in capsys.readouterr().out.splitlines() if line.startswith("episode")]
    assert printed == [f"episode {i + 1}: return {r:.1f} (200 steps)" for i, r in enumerate(returns)]
    trainer, _ = trainer_from_checkpoint(ckpt, ["eval.episodes=2"])  # sub-env i seeded seed + 10000 + i
    np.testing.assert_allclose(returns, evaluate(trainer.actor, trainer.eval_env, seed=trainer.eval_seed),
                               rtol=1e-4)
    import imageio.v2 as imageio

    assert len(imageio.mimread(out, memtest=False)) == 2 * 201  # the first frame of each episode, then a step each


def test_gif_of_cartpole_and_a_bad_suffix(tmp_path, monkeypatch):
    import pg_torchrl.app.record as record_module

    written, write = [], record_module._write

    def kept(out, frames, fps):
        written.append(frames)
        write(out, frames, fps)

    monkeypatch.setattr(record_module, "_write", kept)
    ckpt = _trained(tmp_path, "ppo_cartpole.yaml", "collector.total_frames=256")
    out, returns = record(ckpt, episodes=1, out=tmp_path / "agent.gif", fps=25)
    assert out.read_bytes()[:3] == b"GIF" and returns[0] >= 1
    small, again = record(ckpt, out=tmp_path / "small.gif", fps=50, every=2, max_frames=3, width=120)
    assert again == returns  # the whole episode ran
    from PIL import Image

    full, small_frames = written
    assert [f.shape for f in small_frames] == [(80, 120, 3)] * 3  # frames 0, 2, 4 of 400 × 600 ones, scaled
    for frame, original in zip(small_frames, full[::2]):
        assert np.array_equal(frame, np.asarray(Image.fromarray(original).resize((120, 80), Image.LANCZOS)))
    with Image.open(small) as gif:  # at 25 fps: the same speed (a GIF merges identical consecutive frames,
        durations = []             # adding up their durations)
        for i in range(gif.n_frames):
            gif.seek(i)
            durations.append(gif.info["duration"])
        assert sum(durations) == 3 * 40
    with pytest.raises(RecordError, match=r"must be a .mp4 or a .gif"):
        record(ckpt, out=tmp_path / "agent.avi")


def test_hopper_renders_headless(tmp_path):
    pytest.importorskip("mujoco", reason="MuJoCo envs: pip install -c constraints.txt -e '.[mujoco]'")
    headless_gl()
    ckpt = _trained(tmp_path, "ppo_hopper.yaml", "collector.total_frames=512")
    out, returns = record(ckpt, episodes=1, out=tmp_path / "hopper.gif", camera="track")
    assert out.stat().st_size > 1000 and np.isfinite(returns).all()


# eval.record_every: 256-frame batches, an evaluation of one episode (evaluation's first seed, the video's) each
VIDEOS = ["eval.interval=1", "eval.episodes=1", "logger.progress=false", "logger.name=run"]


def _video_frames(path: Path) -> int:
    import imageio.v2 as imageio

    return len(imageio.mimread(path, memtest=False))


def test_every_second_evaluation_writes_a_video_outside_the_clock_and_resume_keeps_them(tmp_path, monkeypatch):
    # MP4: one frame a step (a GIF merges identical consecutive frames)
    pytest.importorskip("imageio_ffmpeg", reason="eval.record_every: pip install -c constraints.txt -e '.[video]'")
    real, offset = time.perf_counter, [0.0]
    monkeypatch.setattr(time, "perf_counter", lambda: real() + offset[0])
    recorded = EvalVideos.record

    def slow_record(self, *args):  # each video takes 1000 s of the trainer's clock
        out = recorded(self, *args)
        offset[0] += 1000.0
        return out

    monkeypatch.setattr(EvalVideos, "record", slow_record)
    cfg = load_config(CONFIGS / "ppo_cartpole.yaml", [*VIDEOS, "eval.record_every=2", "collector.total_frames=1024",
                                                      "logger.checkpoint_interval=1", f"logger.run_dir={tmp_path}"])
    trainer = Trainer(cfg)
    summary = trainer.train()
    videos = tmp_path / "run" / "videos"
    suffix = ".mp4"
    assert sorted(p.name for p in videos.iterdir()) == [f"eval_1024{suffix}", f"eval_512{suffix}"]
    evals = dict(zip(trainer.history.eval_frames, trainer.history.eval_return))  # CartPole: return = steps
    for frames in (512, 1024):  # the first frame, then one a step: the episode the evaluation measured
        assert _video_frames(videos / f"eval_{frames}{suffix}") == evals[frames] + 1
    assert trainer.seconds < 1000 and summary["fps"] > 1024 / 1000  # the videos' 2000 s are not training time
    assert not (tmp_path / "run" / "logs" / "videos").exists()  # csv: the files are the record, no raw frames
    earlier = {p.name: p.read_bytes() for p in videos.iterdir()}
    for frames in (1280, 1536):  # as a killed run with eval.record_every=1 wrote them after its last checkpoint
        (videos / f"eval_{frames}{suffix}").write_bytes(b"past the checkpoint")
    again, _ = trainer_from_checkpoint(summary["checkpoint"], ["collector.total_frames=2048"], resume=True)
    again.train()
    assert sorted(p.name for p in videos.iterdir()) == sorted([*earlier, f"eval_1536{suffix}", f"eval_2048{suffix}"])
    assert all((videos / name).read_bytes() == data for name, data in earlier.items())  # never rewritten
    evals = dict(zip(again.history.eval_frames, again.history.eval_return))
    for frames in (1536, 2048):
        assert _video_frames(videos / f"eval_{frames}{suffix}") == evals[frames] + 1
    Trainer(load_config(CONFIGS / "ppo_cartpole.yaml", [*VIDEOS, "logger.overwrite=true",
                                                        f"logger.run_dir={tmp_path}"])).close()
    assert not videos.exists()  # a new run in its place starts without the old run's videos


def _tensorboard_videos(run: Path) -> dict[int, bytes]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run / "logs"), size_guidance={"images": 0})
    events.Reload()
    return {e.step: e.encoded_image_string for e in events.Images("eval/video")}


def _wandb_videos(run: Path) -> dict[int, bytes]:
    files = sorted((run / "logs" / "wandb").glob("offline-run-*/files/media/videos/eval/video_*"))
    return {int(p.name.split("_")[1]): p.read_bytes() for p in files}  # video_<wandb step>_<hash>.<format>


def _mlflow_videos(run: Path) -> dict[int, bytes]:
    return {int(p.stem.split("_")[1]): p.read_bytes() for p in (run / "mlartifacts").rglob("videos/eval_*")}


@pytest.mark.parametrize("backend, needs, read", [
    ("tensorboard", ("tensorboard", "moviepy.editor"), _tensorboard_videos),
    ("wandb", ("wandb", "moviepy"), _wandb_videos),
    ("mlflow", ("mlflow",), _mlflow_videos),
])
def test_the_logger_gets_the_eval_videos(tmp_path, monkeypatch, backend, needs, read):
    for module in ("imageio", *needs):
        pytest.importorskip(module, reason=f"eval.record_every with logger.backend={backend}: {module}")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    cfg = load_config(CONFIGS / "ppo_cartpole.yaml", [*VIDEOS, "eval.record_every=1", "collector.total_frames=512",
                                                      f"logger.backend={backend}", "logger.offline=true",
                                                      f"logger.run_dir={tmp_path}"])
    Trainer(cfg).train()
    logged = read(tmp_path / "run")
    assert len(logged) == 2 and all(len(data) > 1000 for data in logged.values())
    if backend != "wandb":  # wandb numbers its own steps
        assert sorted(logged) == [256, 512]


def test_record_every_is_checked_when_the_config_loads(monkeypatch):
    base = [*VIDEOS, "eval.record_every=2"]
    with pytest.raises(ConfigError, match=r"eval.record_every=2: expected 0 with eval.interval=0"):
        load_config(CONFIGS / "ppo_cartpole.yaml", [*base, "eval.interval=0"])
    with pytest.raises(ConfigError, match=r"eval.record_every=2: env.id='own_envs:Corridor-v0' cannot be made "
                                          r"with render_mode='rgb_array'"):
        load_config(CONFIGS / "ppo_cartpole.yaml", [*base, "env.id=own_envs:Corridor-v0"])
    monkeypatch.setitem(sys.modules, "moviepy", None)  # `import moviepy` fails, as without the package
    with pytest.raises(ConfigError, match=r"eval.record_every=2 with logger.backend=tensorboard: .* moviepy.editor: "
                                          r"pip install 'moviepy<2'"):
        load_config(CONFIGS / "ppo_cartpole.yaml", [*base, "logger.backend=tensorboard"])
    monkeypatch.setitem(sys.modules, "imageio", None)
    with pytest.raises(ConfigError, match=r"eval.record_every=2 writes its videos with imageio .*\[video\]"):
        load_config(CONFIGS / "ppo_cartpole.yaml", base)
