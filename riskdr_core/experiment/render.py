"""Headless rendering of an executed trajectory to MP4 (or GIF).

MuJoCo picks its OpenGL backend when it is first imported, and with ``MUJOCO_GL=egl`` and no
GL present ``import mujoco`` itself fails, so rendering runs in a subprocess with its own
``MUJOCO_GL`` (default ``egl``, falling back to ``osmesa``). When no backend works, the caller
gets one line saying so and everything else of the run is still written.

Run directly: ``python -m riskdr_core.experiment.render TASK QPOS.npy OUT.mp4 [--fps N]``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

WIDTH, HEIGHT = 320, 240


def render_frames(task_name: str, task_config: dict[str, Any], qpos: np.ndarray,
                  width: int = WIDTH, height: int = HEIGHT) -> list[np.ndarray]:
    """Render each row of ``qpos (T, nq)`` from the task's camera: ``T`` frames (H, W, 3)."""
    import mujoco

    from riskdr_core import registry

    task = registry.load("tasks", task_name, **task_config)
    model = task.make_model(0.01)
    data = mujoco.MjData(model)
    frames = []
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        for q in np.asarray(qpos):
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            if task.render_camera:
                renderer.update_scene(data, camera=task.render_camera)
            else:
                renderer.update_scene(data)
            frames.append(renderer.render().copy())
    return frames


def write_video(frames: list[np.ndarray], path: Path, fps: int) -> Path:
    """MP4 through imageio-ffmpeg's bundled ffmpeg, else a GIF next to it.

    Written to a temporary file in the same directory, then renamed: an earlier video at
    ``path`` stays whole until the new one is complete.
    """
    import imageio.v2 as imageio

    def atomic(target: Path, **kw: Any) -> Path:
        tmp = target.with_name(f".{target.stem}.tmp{target.suffix}")
        try:
            imageio.mimwrite(tmp, frames, **kw)
            tmp.replace(target)
        finally:
            tmp.unlink(missing_ok=True)
        return target

    try:
        return atomic(path, fps=fps, macro_block_size=1)
    except Exception:
        return atomic(path.with_suffix(".gif"), duration=1.0 / fps)


def render_video(task_name: str, task_config: dict[str, Any], qpos: np.ndarray, out: Path,
                 fps: int = 50, timeout: float = 600.0) -> str | None:
    """Render in a subprocess; returns ``None`` on success or a one-line message."""
    with tempfile.TemporaryDirectory() as tmp:
        qfile = Path(tmp) / "qpos.npy"
        np.save(qfile, np.asarray(qpos))
        backends = [os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else ["egl",
                                                                                  "osmesa"]
        last = ""
        for gl in backends:
            env = dict(os.environ, MUJOCO_GL=gl, PYOPENGL_PLATFORM=gl)
            cmd = [sys.executable, "-m", "riskdr_core.experiment.render", task_name,
                   str(qfile), str(out),
                   "--fps", str(fps), "--config", json.dumps(task_config)]
            try:
                proc = subprocess.run(cmd, env=env, capture_output=True, text=True,
                                      timeout=timeout)
            except subprocess.TimeoutExpired:
                return f"video skipped: rendering timed out after {timeout:.0f} s"
            if proc.returncode == 0:
                return None
            lines = (proc.stderr or proc.stdout).strip().splitlines()
            last = lines[-1] if lines else f"exit status {proc.returncode}"
        return (f"video skipped: no headless OpenGL (MUJOCO_GL={'/'.join(backends)}): {last}. "
                "Install Mesa's EGL (e.g. apt-get install libegl1 libgl1-mesa-dri) to render.")


def _main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m riskdr_core.experiment.render")
    ap.add_argument("task")
    ap.add_argument("qpos")
    ap.add_argument("out")
    ap.add_argument("--fps", type=int, default=50)
    ap.add_argument("--config", default="{}")
    args = ap.parse_args(argv)
    frames = render_frames(args.task, json.loads(args.config), np.load(args.qpos))
    write_video(frames, Path(args.out), args.fps)
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
