"""``riskdr run`` end to end on CPU: the run directory, headless frames, and the no-GL path."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from riskdr_core.cli.main import app
from riskdr_core.experiment import render

TINY = ["--samples", "4", "--set", "planner.horizon=0.1", "--set", "planner.knots=2",
        "--seconds", "0.1"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    res = CliRunner().invoke(app, ["run", "--risk", "min", "--domains", "2", "--seed", "1",
                                   *TINY, "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out, res.output


def test_run_dir_has_every_artifact(run_dir):
    out, output = run_dir
    for name in ("config.json", "trajectory.npz", "metrics.json", "errors.png", "errors.pdf"):
        assert (out / name).is_file(), name
    video = [p for p in out.iterdir() if p.suffix in (".mp4", ".gif")]
    assert video or "video skipped" in output  # rendered, or said why in one line
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["config"]["risk"]["name"] == "min" and cfg["config"]["episode"]["domains"] == 2
    assert cfg["environment"]["versions"]["jax"]
    m = json.loads((out / "metrics.json").read_text())
    assert np.isfinite(m["time_avg_cost"]) and m["replans"] == 5
    traj = np.load(out / "trajectory.npz")
    assert traj["qpos"].shape[0] == 5 and traj["ctrl"].shape == (5, 2)
    assert np.all(np.abs(traj["ctrl"]) <= 1.0 + 1e-6)  # clipped to the actuator limits


def test_a_few_frames_render_headless(tmp_path):
    qpos = np.zeros((3, 5))  # pusht: block x, y, yaw, pusher x, y
    qpos[:, 3] = [0.1, 0.12, 0.14]
    msg = render.render_video("pusht", {}, qpos, tmp_path / "v.mp4", fps=10)
    if msg is not None:
        pytest.skip(msg)  # no software GL on this machine: the one-line message is the contract
    files = list(tmp_path.glob("v.*"))
    assert files and files[0].stat().st_size > 0
    import imageio.v2 as imageio

    with imageio.get_reader(files[0]) as reader:
        frame = reader.get_data(0)
    assert frame.shape == (render.HEIGHT, render.WIDTH, 3)
    assert frame.std() > 1  # not a blank image


def test_no_gl_gives_one_line_and_keeps_going(tmp_path, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "no-such-backend")
    msg = render.render_video("pusht", {}, np.zeros((2, 5)), tmp_path / "v.mp4")
    assert msg is not None and msg.startswith("video skipped") and "\n" not in msg
    assert not (tmp_path / "v.mp4").exists()


def test_write_video_is_atomic(tmp_path, monkeypatch):
    import imageio.v2 as imageio
    import numpy as np

    from riskdr_core.experiment.render import write_video

    frames = [np.full((16, 16, 3), i * 40, np.uint8) for i in range(3)]
    path = write_video(frames, tmp_path / "v.mp4", fps=10)
    before = path.read_bytes()
    assert before and not list(tmp_path.glob(".*"))

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(imageio, "mimwrite", full_disk)
    with pytest.raises(OSError):
        write_video(frames, tmp_path / "v.mp4", fps=10)
    assert path.read_bytes() == before and not list(tmp_path.glob(".*"))
