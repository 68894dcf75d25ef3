"""``riskdr view`` in 3D (viser), server-side: real physics at small sizes, no browser.

One live episode (K = 4 → 6, R = 2, 0.2 s, native MuJoCo) is shared by the module: a traced
param is tuned before it starts and, at replan 3, new sizes restart it from t = 0, so its
run directory holds a tuning log and a restart. The browser checks of the same viewer are
in ``test_viewer3d_browser.py``.
"""

from __future__ import annotations

import json
import sys
import time

import mujoco
import numpy as np
import pytest

viser = pytest.importorskip("viser", reason="the 3D viewer needs viser (riskdr[view])")

from riskdr_core.errors import ConfigError  # noqa: E402
from riskdr_core.tools import viewer_lines as lines  # noqa: E402
from riskdr_core.tools.recording import Recording  # noqa: E402
from riskdr_core.tools.traces import ReplanTraces  # noqa: E402
from riskdr_core.tools.viewer3d import INSTALL_HINT, Viewer3D, check_port, viser_missing  # noqa: E402
from riskdr_core.tools.viewer_scene import SceneModel, SceneNodes  # noqa: E402

LIVE = {"backend.name": "mujoco", "planner.samples": 4, "episode.domains": 2,
        "episode.seconds": 0.2, "risk.name": "cvar"}

EVERY_GEOM = """<mujoco>
  <asset><mesh name="tet" vertex="0 0 0  0.05 0 0  0 0.05 0  0 0 0.05"/>
    <material name="teal" rgba="0 0.5 0.5 1"/></asset>
  <worldbody>
    <geom name="floor" type="plane" size="0 0 0.1" rgba="0.5 0.5 0.5 1"/>
    <body pos="0 0 0.1"><freejoint/>
      <geom name="sphere" type="sphere" size="0.02" rgba="1 0 0 1"/>
      <geom name="capsule" type="capsule" size="0.01 0.03" pos="0.1 0 0" rgba="0 1 0 1"/>
      <geom name="ellipsoid" type="ellipsoid" size="0.03 0.02 0.01" pos="0.2 0 0"
                material="teal"/>
      <geom name="cylinder" type="cylinder" size="0.02 0.03" pos="0.3 0 0" euler="90 0 0"/>
      <geom name="box" type="box" size="0.01 0.02 0.03" pos="0.4 0 0" rgba="0 0 1 0.5"/>
      <geom name="mesh" type="mesh" mesh="tet" pos="0.5 0 0"/>
      <geom name="hidden" type="box" size="0.01 0.01 0.01" group="3"/>
      <geom name="clear" type="sphere" size="0.01" rgba="1 1 1 0"/>
    </body>
  </worldbody>
</mujoco>"""


def _gid(m, name):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)


@pytest.fixture(scope="module")
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def live_view(tmp_path_factory):
    """The shared live run: tuned before it starts, restarted with K = 6 at replan 3."""
    from riskdr_core.experiment.runner import load_config
    from riskdr_core.tools.viewer_episode import LiveEpisode

    live = LiveEpisode(load_config(None, [], LIVE))
    view = Viewer3D(live.recording, port=0, live=live).start()
    before = {"status": view.gui["status"].content, "nodes": len(view._nodes.handles),
              "phase": live.recording.status()["phase"], "drawn": view.drawn_polylines()}
    view.gui["risk.alpha"].value = 0.5  # as a person would set the control
    hook = live.on_replan

    def on_replan(i, *args):
        if i == 3 and live.cfg.planner.samples == 4:
            view.gui["samples K"].value = 6
            view.tuning.ask()  # the "recompile?" modal
            assert view.tuning.confirm()
        return hook(i, *args)

    live.on_replan = on_replan
    out = tmp_path_factory.mktemp("view3d") / "run"
    run = live.run(out, log=lambda m: None)
    view.recording.wait(-1, 0)
    deadline = time.monotonic() + 10
    while view.index != len(live.recording) - 1 and time.monotonic() < deadline:
        time.sleep(0.05)  # the viewer follows the live episode to its last replan
    yield live, view, out, run, before
    view.stop()


# ------------------------------------------------------------------------------ the scene
def test_every_geom_type_gets_its_primitive(server):
    m = mujoco.MjModel.from_xml_string(EVERY_GEOM)
    model = SceneModel(m)
    nodes = SceneNodes(server.scene, model)
    kinds = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, s.geom): s.kind
             for s in model.shapes}
    assert kinds == {"floor": "grid", "sphere": "icosphere", "capsule": "capsule",
                     "ellipsoid": "ellipsoid", "cylinder": "cylinder", "box": "box",
                     "mesh": "mesh"}  # group 3 and alpha 0 are skipped
    handle = {k: type(nodes.handles[_gid(m, k)]).__name__ for k in kinds}
    assert handle == {"floor": "GridHandle", "sphere": "IcosphereHandle",
                      "capsule": "MeshHandle", "ellipsoid": "IcosphereHandle",
                      "cylinder": "CylinderHandle", "box": "BoxHandle", "mesh": "MeshHandle"}
    for k in kinds:  # one node per visible geom, by its stable name
        assert server.scene.get_handle_by_name(f"/geoms/{_gid(m, k)}") is not None
    mesh = nodes.handles[_gid(m, "mesh")]
    assert mesh.vertices.shape == (m.mesh_vertnum[0], 3) and mesh.faces.shape == (4, 3)
    assert np.allclose(mesh.vertices, m.mesh_vert)
    box = nodes.handles[_gid(m, "box")]
    assert box.dimensions == pytest.approx((0.02, 0.04, 0.06)) and box.opacity == 0.5
    assert tuple(box.color) == (0, 0, 255)
    # a material's colour where the geom keeps the default rgba (as MuJoCo draws it)
    assert tuple(nodes.handles[_gid(m, "ellipsoid")].color) == (0, 128, 128)
    # posed from qpos by mj_kinematics: move the free body, the nodes follow
    q = m.qpos0.copy()
    q[:3] = (0.3, -0.2, 0.5)
    assert nodes.pose(q) == len(model.shapes) - 1  # all but the (static) floor moved
    d = mujoco.MjData(m)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    cyl = nodes.handles[_gid(m, "cylinder")]
    assert np.allclose(cyl.position, d.geom_xpos[_gid(m, "cylinder")], atol=1e-6)
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, d.geom_xmat[_gid(m, "cylinder")])
    assert np.allclose(cyl.wxyz, quat, atol=1e-6)
    assert nodes.pose(q) == 0  # nothing moved: nothing sent
    nodes.remove()


@pytest.mark.parametrize("name", ["cube_rotate", "mjcf", "pivot", "pusht", "pusht_floor"])
def test_scene_of_every_registered_task(server, name):
    from riskdr_core import registry
    from riskdr_core.tools.traces import resolve_sites
    from riskdr_core.tools.viewer_scene import camera_presets

    assert name in registry.names("tasks")
    task = registry.load("tasks", name)
    m = task.make_model(0.001)
    visible = [g for g in range(m.ngeom) if m.geom_group[g] < 3 and m.geom_rgba[g, 3] > 0]
    nodes = SceneNodes(server.scene, SceneModel(m))
    assert sorted(nodes.handles) == visible
    presets = camera_presets(task.camera, *nodes.model.bounds())
    assert list(presets) == ["task", "top", "front", "side"]
    if name != "mjcf":  # the built-in tasks declare a viewpoint; mjcf gets a fitted one
        assert presets["task"] == task.camera
    assert resolve_sites(m, task.trace_sites)  # no trace sites: every body's origin
    nodes.remove()


def test_camera_preset_is_checked():
    import riskdr_core as rd
    from riskdr_core import PluginLoadError
    from riskdr_core.camera import check_camera

    cam = rd.CameraPreset((0, -1, 1), look_at=(0, 0, 0))
    assert cam.position == (0.0, -1.0, 1.0) and cam.up == (0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="equals look_at"):
        rd.CameraPreset((0, 0, 0))
    with pytest.raises(ValueError, match="along the line of sight"):
        rd.CameraPreset((0, 0, 1), up=(0, 0, 2))
    with pytest.raises(ValueError, match="three finite numbers"):
        rd.CameraPreset((0, float("nan"), 1))
    with pytest.raises(PluginLoadError, match="task 'x': camera must be"):
        check_camera("x", "top")


# ------------------------------------------------------------------------------ rollouts
def _traces(K=5, R=3, H=4, nsite=2, seed=0):
    rng = np.random.default_rng(seed)
    return ReplanTraces(positions=rng.normal(size=(K, R, H + 1, nsite, 3)),
                        costs=rng.uniform(1, 2, (K, R)), scores=rng.uniform(1, 2, K),
                        chosen=0, sites=("a", "b")[:nsite])


def test_selection_counts_and_colors():
    tr = _traces()
    K, R = tr.costs.shape
    count = lambda *a: lines.count_drawn(tr.positions, tr.costs,  # noqa: E731
                                         lines.selection(*a))
    assert count("all domains", K, R, tr.scores) == K * R
    assert count("one domain", K, R, tr.scores, 1) == K
    assert count("top-n tapes", K, R, tr.scores, 0, 2) == 2 * R
    top = lines.selection("top-n tapes", K, R, tr.scores, 0, 2).tapes
    assert list(top) == list(np.argsort(tr.scores)[:2])
    # non-finite: a rollout's cost, a position, a score
    tr.costs[1, 2] = np.nan
    tr.positions[2, 0, 3, 1, 0] = np.inf
    tr.scores[np.argsort(tr.scores)[0]] = np.inf  # never among the top n
    assert count("all domains", K, R, tr.scores) == K * R - 2
    assert count("one domain", K, R, tr.scores, 2) == K - 1
    assert np.isinf(tr.scores[lines.selection("top-n tapes", K, R, tr.scores, 0, 2).tapes]
                    ).sum() == 0
    pts, cols, n = lines.domain_segments(tr.positions, tr.costs, np.arange(K), 2, 0)
    assert n == K - 1 and pts.shape == ((K - 1) * 4, 2, 3) == cols.shape
    # colours: green for the cheapest rollout of the domain, red for the dearest
    rgb = lines.rank_colors(np.array([3.0, 1.0, np.nan, 2.0]))
    assert tuple(rgb[1]) == (0, 200, 40) and tuple(rgb[0]) == (255, 0, 40)
    assert rgb[3, 0] > 200 and rgb[3, 1] > 150  # the middle one: yellow


def test_viewer_draws_kr_polylines_by_view():
    tr = _traces()
    rec = Recording({"mode": "replay", "task": "t", "risk": "mean", "backend": "mujoco",
                     "K": 5, "R": 3, "H": 4, "replan_period": 0.02},
                    model=mujoco.MjModel.from_xml_string(EVERY_GEOM))
    rec.add(0.0, rec.model.qpos0, tr)
    rec.add(0.02, rec.model.qpos0, None)  # a replan without traces
    view = Viewer3D(rec, port=0).start()
    try:
        assert view.index == 0 and view.drawn_polylines() == 5 * 3
        assert view.trace_nodes() == {f"/traces/{d}/s{j}" for d in ("d0", "d1", "d2",
                                                                    "chosen")
                                      for j in (0, 1)}
        view.gui["show"].value = "one domain"
        view.gui["domain"].value = 2
        assert view.drawn_polylines() == 5
        assert view.trace_nodes() == {"/traces/d2/s0", "/traces/d2/s1", "/traces/chosen/s0",
                                      "/traces/chosen/s1"}
        view.gui["show"].value = "top-n tapes"
        view.gui["top n"].value = 2
        assert view.drawn_polylines() == 2 * 3
        assert 'data-polylines="6"' in view.gui["costs"].content
        view.show(1)
        assert view.drawn_polylines() == 0 and view.trace_nodes() == set()
        assert "no traces" in view.gui["costs"].content
    finally:
        view.stop()


# ------------------------------------------------------------------------------ live / replay
def test_static_scene_and_compiling_note_before_the_first_replan(live_view):
    live, _, *_, before = live_view
    m = live.recording.model
    visible = [g for g in range(m.ngeom) if m.geom_group[g] < 3 and m.geom_rgba[g, 3] > 0]
    assert before["phase"] == "compiling" and before["nodes"] == len(visible)
    assert "compiling" in before["status"] and before["drawn"] == 0


def test_live_run_tunes_restarts_and_records(live_view):
    live, view, out, _, _ = live_view
    rec = live.recording
    assert rec.status()["phase"] == "finished" and len(rec) == 10
    assert (rec.meta["K"], rec.meta["R"]) == (6, 2)  # the restarted episode
    assert json.loads((out / "config.json").read_text())["config"]["planner"]["samples"] == 6
    # the viewer follows to the last replan, drawing K·R rollouts
    assert view.index == 9 and view.drawn_polylines() == 6 * 2
    # one compile per episode, shown on the page
    assert live.compiles == 2 and "compiles: **2**" in view.gui["status"].content
    # the tuning log: the change, the restart, the change re-applied at the new replan 0
    text = view.gui["tuning log"].content
    assert "replan 0: risk.alpha 0.25 → 0.5" in text
    assert "replan 3: restart from t = 0 (recompiled): planner.samples 4 → 6" in text
    kinds = [e.get("kind", "change") for e in rec.tuning]
    assert kinds == ["change", "restart", "change"]
    logged = [json.loads(x) for x in (out / "tuning.jsonl").read_text().splitlines()]
    assert [(e["replan"], e["path"], e["value"]) for e in logged] == [(0, "risk.alpha", 0.5)]
    restart = json.loads((out / "restarts.jsonl").read_text())
    assert restart["sizes"]["planner.samples"] == [4, 6] and restart["replan"] == 3
    # a value the plugin refuses: named in one line, the control back at the value in force
    view.gui["risk.alpha"].value = 2.0
    assert view.message.startswith("refused: risk.alpha=2.0 is out of range")
    assert "(0, 1]" in view.message and view.gui["risk.alpha"].value == 0.5


def test_replay_shows_the_run_and_its_changes(live_view):
    from riskdr_core.tools.viewer_episode import replay

    live, _, out, _, _ = live_view
    rec = replay(out)
    assert rec.status() == {"frames": 10, "done": True, "note": "replay", "phase": "replay"}
    assert [e.get("kind", "change") for e in rec.tuning] == ["change", "restart", "change"]
    first, again = live.recording.frame(3), rec.frame(3)
    assert again.traces.chosen == first.traces.chosen
    assert np.allclose(again.qpos, first.qpos)
    assert again.errors == pytest.approx(first.errors, rel=1e-5)
    view = Viewer3D(rec, port=0).start()
    try:
        assert view.index == 0 and view.drawn_polylines() == 6 * 2
        assert "changed here: risk.alpha 0.25 → 0.5" in view.gui["status"].content
        assert "restart from t = 0" in view.gui["tuning log"].content
        view.gui["camera"].value = "top"
        cam = view.presets["top"]
        assert np.allclose(view.server.initial_camera.position, cam.position)
        assert view.presets["task"] == live.task.camera
        view.play()
        deadline = time.monotonic() + 10
        while view.index < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert view.index >= 3  # playing
        view.pause()
        stopped = view.index
        time.sleep(0.3)
        assert view.index == stopped
    finally:
        view.stop()


def test_cli_view_replay_and_missing_viser(live_view, cli_main, monkeypatch):
    _, _, out, _, _ = live_view
    code, stdout, err = cli_main(["view", "--replay", str(out), "--port", "0", "--no-hold"])
    assert code == 0, err
    assert "viewer: http://127.0.0.1:" in stdout and "pip install" not in stdout
    monkeypatch.setitem(sys.modules, "viser", None)  # `import viser` fails
    assert viser_missing() == INSTALL_HINT
    code, stdout, err = cli_main(["view", "--replay", str(out), "--port", "0", "--no-hold"])
    assert code == 0, err
    hint = [ln for ln in stdout.splitlines() if "viser" in ln]
    assert hint == [INSTALL_HINT] and 'pip install "riskdr[view]"' in hint[0]
    assert "viewer: http://127.0.0.1:" in stdout  # the 2D page, served instead


def test_busy_port_is_one_line(live_view, cli_main):
    import socket

    _, _, out, _, _ = live_view
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        code, _, err = cli_main(["view", "--replay", str(out), "--port", str(port),
                                 "--no-hold"])
    assert code == 2 and f"--port {port}: cannot listen" in err and "Traceback" not in err
    for bad in ("99999", "-5"):  # out of range: one line, not bind()'s OverflowError
        code, _, err = cli_main(["view", "--replay", str(out), "--port", bad, "--no-hold"])
        assert code == 2 and "--port" in err and "Traceback" not in err, err
    with pytest.raises(ConfigError, match="--port 70000: a port is 0-65535"):
        check_port("127.0.0.1", 70000)
