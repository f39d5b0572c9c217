"""``pg-torchrl record``: a checkpoint's deterministic policy rendered episode by episode into an MP4 or a
GIF, the true return of each episode printed; and the videos ``eval.record_every`` writes during training.

The policy is the one ``pg-torchrl export`` writes (:func:`~pg_torchrl.app.export.exported_policy`): the run's
observation normalization, frozen, then the deterministic action as the env receives it — so the video shows
what ``pg-torchrl evaluate`` measures. Episode ``i`` is seeded ``seed + 10000 + i``, as evaluation seeds its
envs.
"""
from __future__ import annotations

import copy
import os
import re
import sys
from pathlib import Path

__all__ = ["record", "RecordError", "EvalVideos", "check_renders", "headless_gl"]


class RecordError(RuntimeError):
    """The env cannot render here, or a package the video needs is missing: one line saying which."""


def headless_gl() -> None:
    """MuJoCo renders off-screen through EGL when no ``MUJOCO_GL`` is set and there is no display (call before
    mujoco is imported)."""
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"


def record(checkpoint: str | Path, *, episodes: int = 1, out: str | Path | None = None, fps: int | None = None,
           max_steps: int = 10_000, max_frames: int | None = None, every: int = 1, width: int | None = None,
           camera: str | None = None) -> tuple[Path, list[float]]:
    """Render ``episodes`` episodes of ``checkpoint``'s policy into ``out`` (``.mp4`` or ``.gif``; default
    ``agent.mp4`` beside the checkpoint) at ``fps`` frames per second (default: the env's ``render_fps``);
    returns the path and the true return of each episode. Smaller files: ``every`` keeps every k-th frame
    (played at fps / k: the same speed), ``max_frames`` stops the video there (the episodes still run to their
    end for their returns), ``width`` scales the frames to that width. ``camera``: the env's camera to render
    from (MuJoCo's ``camera_name``, e.g. ``track``, which follows the robot: gymnasium 1.4's default view stays
    where the episode starts)."""
    import torch

    from pg_torchrl.app.trainer import trainer_from_checkpoint

    run_dir = Path(checkpoint) if Path(checkpoint).is_dir() else Path(checkpoint).parent
    out = Path(out) if out is not None else run_dir / "agent.mp4"
    if out.suffix.lower() not in (".mp4", ".gif"):
        raise RecordError(f"--out {str(out)!r}: the video must be a .mp4 or a .gif")
    trainer, _ = trainer_from_checkpoint(checkpoint, ["eval.episodes=1"])
    cfg = trainer.cfg
    if cfg.env.id is None:
        raise RecordError("this run's env was given in code (env.id is null): record needs a gymnasium env.id")
    policy = _exported(trainer.actor.cpu(), trainer.parts.eval_obs_norm, cfg)
    env = _render_env(cfg.env.id, {**cfg.env.kwargs, **({"camera_name": camera} if camera else {})})
    fps = fps or int(env.metadata.get("render_fps", 30))
    frames, returns = [], []
    with torch.no_grad():
        for i in range(episodes):
            episode, total = _episode(env, policy, seed=cfg.seed + 10_000 + i, env_id=cfg.env.id, max_steps=max_steps)
            frames += episode
            returns.append(total)
            print(f"episode {i + 1}: return {total:.1f} ({len(episode) - 1} steps)", flush=True)
    env.close()
    frames = frames[::every][:max_frames]
    _write(out, [_scaled(f, width) for f in frames] if width else frames, fps / every)
    return out, returns


class EvalVideos:
    """The videos of ``eval.record_every``: one episode of the deterministic policy (evaluation's first seed,
    ``seed + 10000``), rendered as :func:`record` renders it, into ``<run_dir>/videos/eval_<frames>.mp4``
    (``.gif`` where imageio-ffmpeg is not installed) — named by the frames trained, so a later video never
    takes an earlier one's name. A resumed run first removes the videos past its checkpoint (:meth:`cut`): the
    killed run wrote them after it, and the resumed run writes them again."""

    def __init__(self, cfg, run_dir: str | Path):
        self.cfg, self.dir = cfg, Path(run_dir) / "videos"
        self.env = None  # made at the first video
        self.suffix = ".mp4" if _has_ffmpeg() else ".gif"

    def record(self, actor, obs_norm, frames: int) -> tuple[Path, list, int]:
        """Write the video of ``actor`` (copied to the CPU; the one training is left alone) with ``obs_norm``
        frozen, at ``frames``; returns its path, its frames (``[H, W, 3]`` uint8 arrays) and fps."""
        import torch

        e = self.cfg.env
        if self.env is None:
            headless_gl()
            self.env = _render_env(e.id, e.kwargs)
        policy = _exported(copy.deepcopy(actor).cpu(), obs_norm, self.cfg)
        with torch.no_grad():
            video, _ = _episode(self.env, policy, seed=self.cfg.seed + 10_000, env_id=e.id, max_steps=100_000)
        fps = int(self.env.metadata.get("render_fps", 30))
        self.dir.mkdir(parents=True, exist_ok=True)
        path = self.dir / f"eval_{frames}{self.suffix}"
        _write(path, video, fps, quiet=True)
        return path, video, fps

    def cut(self, frames: int) -> None:
        """Remove the videos past ``frames`` (a resumed run's checkpoint)."""
        for path in self.dir.glob("eval_*"):
            m = re.fullmatch(r"eval_(\d+)\.(mp4|gif)", path.name)
            if m and int(m.group(1)) > frames:
                path.unlink()

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None


def check_renders(env_id: str, kwargs: dict) -> None:
    """Make ``env_id`` with ``render_mode='rgb_array'`` and render one frame, or raise :class:`RecordError`
    saying why and what to install."""
    headless_gl()
    env = _render_env(env_id, kwargs)
    try:
        env.reset(seed=0)
        _render(env, env_id)
    finally:
        env.close()


def _has_ffmpeg() -> bool:
    import importlib.util

    return importlib.util.find_spec("imageio_ffmpeg") is not None


def _exported(actor, obs_norm, cfg):
    from pg_torchrl.app.export import exported_policy

    return exported_policy(actor, obs_norm, continuous_distribution=cfg.model.continuous_distribution)


def _render_env(env_id: str, kwargs: dict):
    import gymnasium as gym

    try:
        return gym.make(env_id, render_mode="rgb_array", **kwargs)
    except Exception as err:
        raise RecordError(f"env.id={env_id!r} cannot be made with render_mode='rgb_array' "
                          f"({type(err).__name__}: {err})") from None


def _episode(env, policy, *, seed: int, env_id: str, max_steps: int) -> tuple[list, float]:
    """One episode of ``policy`` from ``env.reset(seed=seed)``: its frames (the first, then one a step) and its
    true return."""
    import torch

    obs, _ = env.reset(seed=seed)
    frames = [_render(env, env_id)]
    total, done, steps = 0.0, False, 0
    while not done and steps < max_steps:
        action = policy(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))[0].numpy()
        obs, reward, terminated, truncated, _ = env.step(action.item() if action.ndim == 0 else action)
        total, done, steps = total + float(reward), terminated or truncated, steps + 1
        frames.append(_render(env, env_id))
    return frames, total


def _render(env, env_id: str):
    try:
        frame = env.render()
    except Exception as err:
        gl = os.environ.get("MUJOCO_GL")
        hint = (f" (MUJOCO_GL={gl}: install Mesa's EGL, e.g. apt install libegl1, or set MUJOCO_GL=osmesa with "
                "libosmesa6)" if gl else " (classic-control envs render with pygame: pip install pygame)")
        raise RecordError(f"{env_id} cannot render here: {type(err).__name__}: {err}{hint}") from None
    if frame is None:
        raise RecordError(f"{env_id} renders no rgb_array frames")
    return frame


def _scaled(frame, width: int):
    import numpy as np
    from PIL import Image

    h, w = frame.shape[:2]
    return np.asarray(Image.fromarray(frame).resize((width, max(1, round(h * width / w))), Image.LANCZOS))


def _write(out: Path, frames, fps: float, *, quiet: bool = False) -> None:
    import imageio.v2 as imageio

    from pg_torchrl.app._io import atomic_write

    if out.suffix.lower() == ".mp4":
        if not _has_ffmpeg():
            raise RecordError("an .mp4 needs imageio-ffmpeg: pip install -c constraints.txt -e '.[video]' "
                              "(or write a .gif)")
        tmp = out.with_name(f".{out.stem}.tmp{os.getpid()}{out.suffix}")  # ffmpeg writes a named file
        try:
            imageio.mimwrite(tmp, frames, fps=fps, macro_block_size=1)
            os.replace(tmp, out)
        finally:
            tmp.unlink(missing_ok=True)
    else:
        atomic_write(out, lambda f: imageio.mimwrite(f, frames, format="GIF", duration=1000 / fps, loop=0))
    if not quiet:
        print(f"video: {out} ({len(frames)} frames at {fps:g} fps)", file=sys.stderr)
