"""``pg-torchrl record``: a checkpoint's deterministic policy rendered episode by episode into an MP4 or a
GIF, the true return of each episode printed.

The policy is the one ``pg-torchrl export`` writes (:func:`~pg_torchrl.app.export.exported_policy`): the run's
observation normalization, frozen, then the deterministic action as the env receives it — so the video shows
what ``pg-torchrl evaluate`` measures. Episode ``i`` is seeded ``seed + 10000 + i``, as evaluation seeds its
envs.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

__all__ = ["record", "RecordError"]


class RecordError(RuntimeError):
    """The env cannot render here, or a package the video needs is missing: one line saying which."""


def headless_gl() -> None:
    """MuJoCo renders off-screen through EGL when no ``MUJOCO_GL`` is set and there is no display (call before
    mujoco is imported)."""
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["MUJOCO_GL"] = "egl"


def record(checkpoint: str | Path, *, episodes: int = 1, out: str | Path | None = None, fps: int | None = None,
           max_steps: int = 10_000) -> tuple[Path, list[float]]:
    """Render ``episodes`` episodes of ``checkpoint``'s policy into ``out`` (``.mp4`` or ``.gif``; default
    ``agent.mp4`` beside the checkpoint) at ``fps`` frames per second (default: the env's ``render_fps``);
    returns the path and the true return of each episode."""
    import gymnasium as gym
    import numpy as np
    import torch

    from pg_torchrl.app.export import exported_policy
    from pg_torchrl.app.trainer import trainer_from_checkpoint

    run_dir = Path(checkpoint) if Path(checkpoint).is_dir() else Path(checkpoint).parent
    out = Path(out) if out is not None else run_dir / "agent.mp4"
    if out.suffix.lower() not in (".mp4", ".gif"):
        raise RecordError(f"--out {str(out)!r}: the video must be a .mp4 or a .gif")
    trainer, _ = trainer_from_checkpoint(checkpoint, ["eval.episodes=1"])
    cfg = trainer.cfg
    if cfg.env.id is None:
        raise RecordError("this run's env was given in code (env.id is null): record needs a gymnasium env.id")
    policy = exported_policy(trainer.actor.cpu(), trainer.parts.eval_obs_norm,
                             continuous_distribution=cfg.model.continuous_distribution)
    try:
        env = gym.make(cfg.env.id, render_mode="rgb_array", **cfg.env.kwargs)
    except Exception as err:
        raise RecordError(f"env.id={cfg.env.id!r} cannot be made with render_mode='rgb_array' "
                          f"({type(err).__name__}: {err})") from None
    fps = fps or int(env.metadata.get("render_fps", 30))
    frames, returns = [], []
    with torch.no_grad():
        for i in range(episodes):
            obs, _ = env.reset(seed=cfg.seed + 10_000 + i)
            frames.append(_render(env, cfg.env.id))
            total, done, steps = 0.0, False, 0
            while not done and steps < max_steps:
                action = policy(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))[0].numpy()
                obs, reward, terminated, truncated, _ = env.step(action.item() if action.ndim == 0 else action)
                total, done, steps = total + float(reward), terminated or truncated, steps + 1
                frames.append(_render(env, cfg.env.id))
            returns.append(total)
            print(f"episode {i + 1}: return {total:.1f} ({steps} steps)", flush=True)
    env.close()
    _write(out, np.stack(frames), fps)
    return out, returns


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


def _write(out: Path, frames, fps: int) -> None:
    import imageio.v2 as imageio

    from pg_torchrl.app._io import atomic_write

    if out.suffix.lower() == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise RecordError("an .mp4 needs imageio-ffmpeg: pip install -c constraints.txt -e '.[video]' "
                              "(or write a .gif)") from None
        tmp = out.with_name(f".{out.stem}.tmp{os.getpid()}{out.suffix}")  # ffmpeg writes a named file
        try:
            imageio.mimwrite(tmp, frames, fps=fps, macro_block_size=1)
            os.replace(tmp, out)
        finally:
            tmp.unlink(missing_ok=True)
    else:
        atomic_write(out, lambda f: imageio.mimwrite(f, frames, format="GIF", duration=1000 / fps, loop=0))
    print(f"video: {out} ({len(frames)} frames at {fps} fps)", file=sys.stderr)
