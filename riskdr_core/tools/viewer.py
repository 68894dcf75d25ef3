"""``riskdr view``: a local browser viewer of a closed-loop episode, live or replayed.

The viewer is a small HTTP server on ``127.0.0.1`` (Python's ``http.server``; no extra
packages, no network) and one page (``templates/viewer.html``) that draws a top-down view
on a 2D canvas:

* the true model's scene: every visible geom's footprint on the ground plane (convex hull of
  the geom's shape under its world pose), drawn in the geom's colour, highest on top;
* the ``K`` sampled tapes' rollouts in each of the ``R`` domains at that replan: paths of the
  task's trace sites (:attr:`riskdr_core.Task.trace_sites`), coloured by each rollout's total
  cost (green: lowest of its domain, red: highest; non-finite rollouts are not drawn);
* the tape the risk operator picks, drawn thick; bars of its total cost in each domain;
* a time slider over replans and a selector for one domain or all.

Live (``riskdr view`` with ``riskdr run``'s options), each replan's candidate tapes are
re-evaluated by :class:`riskdr_core.tools.traces.Tracer` (outside the timed planner calls), the
page polls for new replans, and at the end the run directory is written as by ``riskdr run``
plus ``traces.npz``. ``riskdr view --replay RUN_DIR`` serves a finished run directory; the
traces are shown when it holds ``traces.npz`` (a run written by ``riskdr view``).

JSON API (what the page reads): ``/api/meta`` (scene, sizes, names), ``/api/status``
(``{"frames": n, "done": bool, "note": str, "phase": str}``: ``phase`` is ``compiling``
until a live episode's first replan, then ``running``, ``finished`` / ``stopped``; or
``replay``), ``/api/frame/<i>`` (one replan).
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Sequence
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from riskdr_core.errors import ConfigError
from riskdr_core.tools.traces import ReplanTraces

# ------------------------------------------------------------------------------ the scene
_GEOM_PLANE, _GEOM_SPHERE, _GEOM_CAPSULE, _GEOM_ELLIPSOID, _GEOM_CYLINDER, _GEOM_BOX = (
    0, 2, 3, 4, 5, 6)


def _circle(n: int = 16) -> np.ndarray:
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.stack([np.cos(a), np.sin(a)], axis=1)


def geom_local_points(gtype: int, size: np.ndarray, rbound: float) -> np.ndarray:
    """Points on a geom's outline in its own frame ``(P, 3)`` (their hull is its shape)."""
    c = _circle()
    if gtype == _GEOM_BOX:
        s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
        return s * size[:3]
    if gtype in (_GEOM_CYLINDER, _GEOM_CAPSULE):
        r, h = size[0], size[1]
        ring = np.concatenate([c * r, np.zeros((len(c), 1))], axis=1)
        lift = np.array([0.0, 0.0, h])
        pts = [ring + lift, ring - lift]
        if gtype == _GEOM_CAPSULE:
            pts.append(np.array([[0, 0, h + r], [0, 0, -h - r]]))
        return np.concatenate(pts)
    if gtype == _GEOM_ELLIPSOID:
        z = np.zeros((len(c), 1))
        rings = [np.concatenate([c, z], 1), np.concatenate([c[:, :1], z, c[:, 1:]], 1),
                 np.concatenate([z, c], 1)]
        return np.concatenate(rings) * size[:3]
    r = size[0] if gtype == _GEOM_SPHERE else rbound
    return np.concatenate([c * r, np.zeros((len(c), 1))], axis=1)


def convex_hull(points: np.ndarray) -> np.ndarray:
    """The 2D convex hull ``(M, 2)`` of ``points (P, 2)``, counter-clockwise."""
    pts = np.unique(np.round(points, 9), axis=0)
    if len(pts) < 3:
        return pts
    pts = pts[np.lexsort((pts[:, 1], pts[:, 0]))]

    def cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    lower: list[np.ndarray] = []
    upper: list[np.ndarray] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


class Scene:
    """The true model's geoms, posed from ``qpos`` and flattened to top-down footprints."""

    def __init__(self, mj_model: Any) -> None:
        import mujoco

        self.model = mj_model
        self.data = mujoco.MjData(mj_model)
        m = mj_model
        self.geoms = [g for g in range(m.ngeom)
                      if m.geom_group[g] < 3 and m.geom_rgba[g, 3] > 0
                      and m.geom_type[g] != _GEOM_PLANE]
        self.local = {g: geom_local_points(int(m.geom_type[g]), np.asarray(m.geom_size[g]),
                                           float(m.geom_rbound[g])) for g in self.geoms}
        planes = [g for g in range(m.ngeom) if m.geom_type[g] == _GEOM_PLANE
                  and m.geom_size[g, 0] > 0]
        self.floor = None
        if planes:
            g = planes[0]
            self.floor = {"center": [float(x) for x in m.geom_pos[g, :2]],
                          "half": [float(m.geom_size[g, 0]), float(m.geom_size[g, 1])],
                          "rgba": [float(x) for x in m.geom_rgba[g]]}

    def footprints(self, qpos: np.ndarray) -> list[dict[str, Any]]:
        """Per visible geom, lowest first: ``{"poly": [[x, y], ...], "rgba": [4]}``."""
        import mujoco

        d = self.data
        d.qpos[:] = np.asarray(qpos, np.float64)
        mujoco.mj_kinematics(self.model, d)
        out = []
        for g in self.geoms:
            R = d.geom_xmat[g].reshape(3, 3)
            world = self.local[g] @ R.T + d.geom_xpos[g]
            hull = convex_hull(world[:, :2])
            out.append((float(world[:, 2].max()),
                        {"poly": np.round(hull, 5).tolist(),
                         "rgba": [round(float(x), 3) for x in self.model.geom_rgba[g]]}))
        out.sort(key=lambda t: t[0])
        return [o for _, o in out]


# ------------------------------------------------------------------------------ recording
def _finite(x: Any) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


COMPILING_NOTE = ("compiling the episode (JAX JIT) before its first replan; the scene "
                  "appears when it is done")  # a live episode's note until its first replan


class Recording:
    """Replans of one episode as the page sees them (thread-safe: the episode appends while
    the server reads). ``phase``: ``"compiling"`` (before a live episode's first frame),
    ``"running"``, ``"finished"``, ``"stopped"`` (the episode raised) or ``"replay"``."""

    def __init__(self, meta: dict[str, Any], phase: str = "running") -> None:
        self.meta = meta
        self.frames: list[str] = []  # JSON text: a long episode stays compact
        self.done = False
        self.phase = phase
        self.note = COMPILING_NOTE if phase == "compiling" else ""
        self._lock = threading.Lock()

    def finish(self, phase: str, note: str) -> None:
        """The episode ended (``phase`` ``"finished"``, ``"stopped"`` or ``"replay"``)."""
        with self._lock:
            self.phase, self.note, self.done = phase, note, True

    def add(self, time: float, footprints: list[dict[str, Any]],
            traces: ReplanTraces | None, errors: dict[str, Any] | None = None) -> None:
        """One replan's frame; ``errors``: the task's errors at its executed state."""
        frame: dict[str, Any] = {"t": round(float(time), 6), "geoms": footprints}
        if errors:
            frame["errors"] = {k: _finite(v) for k, v in errors.items()}
        if traces is not None:
            xy = np.round(traces.positions[..., :2].astype(np.float64), 4)  # (K,R,H+1,ns,2)
            frame.update(traces=np.where(np.isfinite(xy), xy, np.nan).tolist(),
                         costs=[[_finite(c) for c in row] for row in traces.costs],
                         scores=[_finite(s) for s in traces.scores], chosen=traces.chosen)
        text = json.dumps(frame, allow_nan=True).replace("NaN", "null")
        with self._lock:
            self.frames.append(text)
            if self.phase == "compiling":
                self.phase, self.note = "running", ""

    def frame_json(self, i: int) -> str | None:
        with self._lock:
            if not 0 <= i < len(self.frames):
                return None
            return self.frames[i]

    def status(self) -> dict[str, Any]:
        with self._lock:
            return {"frames": len(self.frames), "done": self.done, "note": self.note,
                    "phase": self.phase}


# ------------------------------------------------------------------------------ the server
def _page() -> bytes:
    return resources.files("riskdr_core").joinpath("templates/viewer.html").read_bytes()


class ViewerServer:
    """Serves a :class:`Recording` on ``host:port`` (port 0: any free port) in a thread."""

    def __init__(self, recording: Recording, host: str = "127.0.0.1", port: int = 0) -> None:
        rec = recording

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args: Any) -> None:  # quiet
                pass

            def _send(self, body: bytes, ctype: str, code: int = 200) -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self) -> None:
                path = self.path.split("?")[0]
                js = "application/json"
                if path in ("/", "/index.html"):
                    self._send(_page(), "text/html; charset=utf-8")
                elif path == "/api/meta":
                    self._send(json.dumps(rec.meta).encode(), js)
                elif path == "/api/status":
                    self._send(json.dumps(rec.status()).encode(), js)
                elif path.startswith("/api/frame/"):
                    try:
                        body = rec.frame_json(int(path.rsplit("/", 1)[1]))
                    except ValueError:
                        body = None
                    if body is None:
                        self._send(b'{"error": "no such frame"}', js, 404)
                    else:
                        self._send(body.encode(), js)
                else:
                    self._send(b"not found", "text/plain", 404)

        try:
            self.httpd = ThreadingHTTPServer((host, port), Handler)
        except OSError as exc:
            raise ConfigError(f"--port {port}: cannot listen on {host}:{port} "
                              f"({exc.strerror})") from None
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"http://{host}:{port}/"

    def start(self) -> ViewerServer:
        self.thread.start()
        return self

    def stop(self) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()


# ------------------------------------------------------------------------------ live / replay
def _meta(cfg: Any, scene: Scene, sites: Sequence[str], K: int, R: int, H: int,
          mode: str, errors: Sequence[Any] = ()) -> dict[str, Any]:
    return {"mode": mode, "task": cfg.task.name, "risk": cfg.risk.name,
            "backend": cfg.backend.name, "K": K, "R": R, "H": H, "sites": list(sites),
            "replan_period": cfg.episode.replan_period, "planner_dt": cfg.planner.dt,
            "seconds": cfg.episode.seconds, "floor": scene.floor,
            "errors": [e.as_dict() for e in errors]}


def true_scene(cfg: Any, setup: Any | None = None) -> Scene:
    """The scene of the true model (θ* of the seed applied when ``setup`` is given)."""
    from riskdr_core import registry
    from riskdr_core.tools.traces import domain_mjmodels

    task = registry.load("tasks", cfg.task.name, **cfg.task.config)
    m = task.make_model(cfg.episode.exec_dt)
    if setup is not None and setup.theta_true:
        m = domain_mjmodels(m, {k: np.asarray(v)[None] for k, v in setup.theta_true.items()})[0]
    return Scene(m)


class LiveEpisode:
    """Runs one episode (``riskdr run``'s
    :func:`~riskdr_core.experiment.runner.run_episode`) and feeds
    each replan's scene and candidate tapes to a :class:`Recording`."""

    def __init__(self, cfg: Any) -> None:
        self.cfg = cfg
        K = cfg.planner.samples
        R = max(1, cfg.episode.domains)
        H = round(cfg.planner.horizon / cfg.planner.dt)
        from riskdr_core import registry
        from riskdr_core.tools.traces import resolve_sites, site_names

        task = registry.load("tasks", cfg.task.name, **cfg.task.config)
        m = task.make_model(cfg.planner.dt)
        sites = site_names(m, resolve_sites(m, task.trace_sites))
        self.recording = Recording(_meta(cfg, true_scene(cfg), sites, K, R, H, "live",
                                         task.error_specs), phase="compiling")
        import jax

        self.errors = jax.jit(task.errors)  # shown per replan
        self.tracer: Any = None
        self.scene: Scene | None = None
        self.saved: list[ReplanTraces] = []

    def on_replan(self, i: int, episode: Any, carry: Any, params: Any, setup: Any) -> None:
        from riskdr_core.tools.traces import Tracer

        if self.tracer is None:
            self.tracer = Tracer(episode)
            self.scene = true_scene(self.cfg, setup)
        traces = self.tracer(carry, params, setup)
        qpos, qvel = episode.executed_state(carry)
        assert self.scene is not None
        errors = self.errors(np.asarray(qpos, np.float32), np.asarray(qvel, np.float32))
        self.recording.add(i * self.cfg.episode.replan_period, self.scene.footprints(qpos),
                           traces, errors)
        self.saved.append(traces)

    def run(self, out: Path | None, *, video: bool = False,
            progress: Callable[[int, int], None] | None = None,
            log: Callable[[str], None] = print) -> Any:
        """Run the episode; with ``out``, write the run directory plus ``traces.npz``."""
        from riskdr_core.experiment.runner import run_episode

        try:
            run = run_episode(self.cfg, out, video=video, progress=progress, log=log,
                              on_replan=self.on_replan)
            if out is not None:
                write_traces(out / "traces.npz", self.saved)
            self.recording.finish("finished", "episode finished")
            return run
        except BaseException as exc:
            self.recording.finish("stopped", f"episode stopped: {exc}")
            raise


def write_traces(path: Path, traces: Sequence[ReplanTraces]) -> None:
    """Every replan's candidate tapes: ``positions (N, K, R, H + 1, nsite, 3)`` float16,
    ``costs (N, K, R)``, ``scores (N, K)``, ``chosen (N,)``, ``sites (nsite,)``."""
    if not traces:
        return
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, positions=np.stack([t.positions for t in traces]).astype(
        np.float16), costs=np.stack([t.costs for t in traces]).astype(np.float32),
        scores=np.stack([t.scores for t in traces]).astype(np.float32),
        chosen=np.array([t.chosen for t in traces], np.int32),
        sites=np.array(traces[0].sites, dtype=str))
    tmp.replace(path)


def replay(run_dir: str | Path) -> Recording:
    """A finished run directory (``config.json``, ``trajectory.npz``, optional
    ``traces.npz``) as a :class:`Recording`."""
    from riskdr_core.experiment.config import RunConfig

    d = Path(run_dir)
    if not (d / "config.json").is_file() or not (d / "trajectory.npz").is_file():
        raise ConfigError(f"--replay {str(d)!r} is not a run directory (needs config.json and "
                          "trajectory.npz, as written by riskdr run or riskdr view)")
    cfg = RunConfig.model_validate(json.loads((d / "config.json").read_text())["config"])
    import jax

    from riskdr_core.experiment import build
    from riskdr_core.experiment.resolve import resolve
    comps = resolve(cfg)
    # the seed's true model (θ*), as the episode drew it
    setup = build.build_episode(cfg, comps=comps).setup(jax.random.PRNGKey(cfg.seed))
    scene = true_scene(cfg, setup)
    traj = np.load(d / "trajectory.npz")
    tr = np.load(d / "traces.npz") if (d / "traces.npz").is_file() else None
    K = cfg.planner.samples
    R = max(1, cfg.episode.domains)
    H = round(cfg.planner.horizon / cfg.planner.dt)
    sites = [str(s) for s in tr["sites"]] if tr is not None else []
    specs = comps.task.error_specs
    rec = Recording(_meta(cfg, scene, sites, K, R, H, "replay", specs))
    for i, (t, q) in enumerate(zip(traj["time"], traj["qpos"], strict=True)):
        errors = {e.name: traj[e.curve][i] for e in specs if e.curve in traj.files}
        traces = None
        if tr is not None and i < len(tr["chosen"]):
            traces = ReplanTraces(positions=tr["positions"][i].astype(np.float64),
                                  costs=tr["costs"][i], scores=tr["scores"][i],
                                  chosen=int(tr["chosen"][i]), sites=tuple(sites))
        rec.add(float(t), scene.footprints(q), traces, errors)
    rec.finish("replay", "replay" if tr is not None else
               "replay without traces: this run directory has no traces.npz (record one "
               "with riskdr view)")
    return rec


__all__ = ["LiveEpisode", "Recording", "Scene", "ViewerServer", "convex_hull", "replay",
           "true_scene", "write_traces"]
