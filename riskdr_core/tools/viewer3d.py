"""``riskdr view`` in 3D: a viser app over a :class:`~riskdr_core.tools.recording.Recording`.

Needs viser (``pip install "riskdr[view]"``), imported only when :meth:`Viewer3D.start`
runs, so ``import riskdr_core`` and the CLI start without it (``riskdr view`` then serves
the 2D page, :mod:`riskdr_core.tools.viewer`).

Scene nodes (stable names):

* ``/geoms/<geom id>``: the true model's visible geoms
  (:mod:`riskdr_core.tools.viewer_scene`), posed at the shown replan's executed ``qpos``;
* ``/traces/d<r>/s<j>``: one ``add_line_segments`` per domain ``r`` and trace site ``j``:
  the drawn tapes' rollouts in that domain, per-segment colours by cost rank
  (:mod:`riskdr_core.tools.viewer_lines`); absent when nothing of it is drawn;
* ``/traces/chosen/s<j>``: the chosen tape in the drawn domains, thick.

:meth:`Viewer3D.drawn_polylines` is the number of rollouts (tape, domain) drawn: ``K·R``
(``all domains``), ``K`` (``one domain``), ``n·R`` (``top-n tapes``), less any non-finite
rollout; each is one polyline per trace site, and the chosen tape's thick lines are not
counted again.

GUI labels (stable; :attr:`Viewer3D.gui` maps each to its handle): folder ``replans``:
slider ``replan``, buttons ``play`` and ``pause``, checkbox ``follow live`` (live only);
folder ``rollouts``: dropdown ``show`` (``all domains`` / ``one domain`` / ``top-n
tapes``), sliders ``domain`` and ``top n``; folder ``camera``: dropdown ``camera``
(``task`` / ``top`` / ``front`` / ``side``); folder ``replan``: markdown ``status``, html
``costs`` (``<div id="riskdr-costs">``), markdown ``tuning log``; live tuning
(:mod:`riskdr_core.tools.viewer_tuning`).
"""

from __future__ import annotations

import contextlib
import io
import socket
import threading
from typing import Any

import numpy as np

from riskdr_core.errors import ConfigError
from riskdr_core.tools import viewer_lines as lines
from riskdr_core.tools.recording import Recording
from riskdr_core.tools.viewer_panels import (
    changes_at,
    costs_html,
    status_markdown,
    tuning_markdown,
)
from riskdr_core.tools.viewer_scene import CAMERA_PRESETS, SceneModel, SceneNodes, camera_presets
from riskdr_core.validation import check_port as check_port_number

INSTALL_HINT = ('riskdr view: the 3D viewer needs viser (pip install "riskdr[view]"); '
                "serving the 2D page instead")
THIN_PX, THICK_PX = 1.5, 4.0  # polyline widths on screen


def viser_missing() -> str | None:
    """None where viser imports, else the one line :data:`INSTALL_HINT`."""
    try:
        import viser  # noqa: F401
    except ImportError:
        return INSTALL_HINT
    return None


def check_port(host: str, port: int) -> None:
    """Refuse a busy ``port`` (one line) before viser would silently take the next one."""
    check_port_number(port)
    if port == 0:
        return
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as exc:
            raise ConfigError(f"--port {port}: cannot listen on {host}:{port} "
                              f"({exc.strerror})") from None


class Viewer3D:
    """The 3D viewer of one recording (``live``: the
    :class:`~riskdr_core.tools.viewer_episode.LiveEpisode` feeding it, for new sizes and
    live tuning; None for a replay)."""

    def __init__(self, recording: Recording, *, host: str = "127.0.0.1", port: int = 0,
                 live: Any = None) -> None:
        self.recording = recording
        self.live = live
        self.host, self.port = host, port
        self.gui: dict[str, Any] = {}
        self.server: Any = None
        self.index: int | None = None  # the replan shown
        self.playing = False
        self.presets: dict[str, Any] = {}
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._nodes: SceneNodes | None = None
        self._model: Any = None
        self._meta: Any = None
        self._traces: set[str] = set()
        self._drawn = 0
        self._notes: dict[int, Any] = {}  # client id -> its "compiling" notification
        self._seen = -1  # recording version drawn
        self._fitted = False  # the fitted camera views saw a replan's state
        self.tuning: Any = None
        self.message = ""  # the last message of the live controls

    # ------------------------------------------------------------------ life cycle
    def start(self) -> Viewer3D:
        """Serve on ``host:port`` (0: any free port), the static scene first."""
        import viser

        check_port(self.host, self.port)
        with contextlib.redirect_stdout(io.StringIO()):  # viser's banner: we print the URL
            self.server = viser.ViserServer(host=self.host, port=self.port, verbose=False,
                                            label="riskdr view")
        self.server.scene.set_up_direction("+z")
        with self._lock:
            self._build_gui()
            self._sync()
        self.server.on_client_connect(self._on_connect)
        self._thread = threading.Thread(target=self._watch, name="riskdr-view3d",
                                        daemon=True)
        self._thread.start()
        return self

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.server.get_port()}/"

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self.server is not None:
            with contextlib.redirect_stdout(io.StringIO()):
                self.server.stop()

    # ------------------------------------------------------------------ the GUI
    def _build_gui(self) -> None:
        gui, rec = self.server.gui, self.recording
        live = rec.meta["mode"] == "live"
        with gui.add_folder("replans"):
            g = self.gui
            g["replan"] = gui.add_slider("replan", min=0, max=1, step=1, initial_value=0,
                                         disabled=True)
            g["play"] = gui.add_button("play")
            g["pause"] = gui.add_button("pause")
            if live:
                g["follow live"] = gui.add_checkbox("follow live", True)
        with gui.add_folder("rollouts"):
            g["show"] = gui.add_dropdown("show", lines.SHOW_MODES, initial_value="all domains")
            g["domain"] = gui.add_slider("domain", min=0, max=1, step=1, initial_value=0)
            g["top n"] = gui.add_slider("top n", min=1, max=2, step=1, initial_value=1)
        with gui.add_folder("camera"):
            g["camera"] = gui.add_dropdown("camera", CAMERA_PRESETS, initial_value="task")
        with gui.add_folder("replan"):
            g["status"] = gui.add_markdown("")
            g["costs"] = gui.add_html(costs_html(None, 0))
            g["tuning log"] = gui.add_markdown(tuning_markdown([]))
        if live and self.live is not None:
            from riskdr_core.tools.viewer_tuning import TuningPanel

            self.tuning = TuningPanel(self, gui)
        g["replan"].on_update(self._on_slider)
        g["play"].on_click(lambda _: self.play())
        g["pause"].on_click(lambda _: self.pause())
        for name in ("show", "domain", "top n"):
            g[name].on_update(lambda _: self.redraw())
        g["camera"].on_update(lambda _: self.select_camera(g["camera"].value))

    def _on_slider(self, event: Any) -> None:
        follow = self.gui.get("follow live")
        if event.client is not None and follow is not None:  # a person moved it
            follow.value = int(self.gui["replan"].value) >= len(self.recording) - 1
        self.show(int(self.gui["replan"].value))

    def _on_connect(self, client: Any, camera: bool = True) -> None:
        if camera:
            self._apply_camera(client, self.presets.get(self.gui["camera"].value))
        if self.recording.status()["phase"] == "compiling" \
                and client.client_id not in self._notes:
            self._notes[client.client_id] = client.add_notification(
                "compiling…", self.recording.note, loading=True, with_close_button=False)

    # ------------------------------------------------------------------ camera
    def _fit_presets(self) -> None:
        qpos = None
        f = self.recording.frame(0)
        if f is not None:
            qpos = f.qpos
        assert self._nodes is not None
        self._fitted = f is not None
        lo, hi = self._nodes.model.bounds(qpos)
        self.presets = camera_presets(self.recording.meta.get("camera"), lo, hi)
        cam = self.presets["task"]
        ini = self.server.initial_camera
        ini.look_at, ini.position, ini.up = cam.look_at, cam.position, cam.up

    @staticmethod
    def _apply_camera(client: Any, cam: Any) -> None:
        if cam is None:
            return
        # viser moves look_at along with a new position (keeping the orientation): set the
        # position first, then the point it looks at
        client.camera.up_direction = cam.up
        client.camera.position = cam.position
        client.camera.look_at = cam.look_at

    def select_camera(self, name: str) -> None:
        """Show every client the preset ``name`` (one of :data:`CAMERA_PRESETS`); new
        clients start with it too."""
        cam = self.presets[name]
        if self.gui["camera"].value != name:
            self.gui["camera"].value = name  # its callback comes back here
            return
        ini = self.server.initial_camera
        ini.look_at, ini.position, ini.up = cam.look_at, cam.position, cam.up
        for client in self.server.get_clients().values():
            self._apply_camera(client, cam)

    # ------------------------------------------------------------------ playback
    def play(self) -> None:
        """Advance one replan per tick (live: and wait at the newest for the next)."""
        self.playing = True
        follow = self.gui.get("follow live")
        if follow is not None:
            follow.value = False
        if self.index is not None and self.index >= len(self.recording) - 1 \
                and self.recording.done:
            self.show(0)  # replay from the start

    def pause(self) -> None:
        self.playing = False

    def _watch(self) -> None:
        period = max(float(self.recording.meta.get("replan_period", 0.02)), 0.05)
        version = -1
        while not self._stop.is_set():
            version = self.recording.wait(version, period if self.playing else 0.5)
            try:
                with self._lock:
                    self._sync()
                    if self.playing:
                        n = len(self.recording)
                        if self.index is not None and self.index < n - 1:
                            self.show(self.index + 1)
                        elif self.recording.done and n:
                            self.playing = False
            except Exception as exc:  # a drawing error must not kill the viewer
                self._note(f"viewer error: {type(exc).__name__}: {exc}")

    def _note(self, text: str) -> None:
        self.gui["status"].content = text

    def say(self, text: str) -> None:
        """Show ``text`` in the status panel (until the next message)."""
        with self._lock:
            self.message = text
            self._panels()

    # ------------------------------------------------------------------ syncing
    def _sync(self) -> None:
        """Bring the scene and the GUI up to the recording (new model, sizes, frames)."""
        rec = self.recording
        if rec.version == self._seen:
            return
        self._seen = rec.version
        if rec.model is not self._model:
            if self._nodes is not None:
                self._nodes.remove()
            self._model = rec.model
            f = rec.frame(0)
            self._nodes = SceneNodes(self.server.scene, SceneModel(rec.model),
                                     None if f is None else f.qpos)
            self._fit_presets()
        if rec.meta is not self._meta:  # a new episode (sizes): new ranges, no old traces
            self._meta = rec.meta
            K, R = int(rec.meta["K"]), int(rec.meta["R"])
            g = self.gui
            g["domain"].max = max(R - 1, 1)
            g["domain"].disabled = R <= 1
            g["top n"].max = max(K, 2)
            g["domain"].value = min(int(g["domain"].value), R - 1)
            self._clear_traces()
            self.index = None
            if self.tuning is not None:
                self.tuning.on_meta(rec.meta)
        n = len(rec)
        slider = self.gui["replan"]
        slider.max, slider.disabled = max(n - 1, 1), n <= 1
        follow = self.gui.get("follow live")
        if n and (self.index is None or (follow is not None and follow.value
                                         and not self.playing)):
            self.show(n - 1 if follow is not None and follow.value else 0)
        if n and not self._fitted:  # the fitted views: the scene at the first replan
            self._fit_presets()
        if rec.status()["phase"] == "compiling":
            for client in self.server.get_clients().values():
                if client.client_id not in self._notes:
                    self._on_connect(client, camera=False)
        else:
            for h in self._notes.values():
                h.remove()
            self._notes.clear()
        self._panels()

    def _panels(self) -> None:
        rec = self.recording
        frame = None if self.index is None else rec.frame(self.index)
        changes = [] if self.index is None else changes_at(rec.tuning, self.index)
        self.gui["status"].content = status_markdown(rec.meta, rec.status(), self.index,
                                                     frame, rec.compiles, self.message,
                                                     changes)
        self.gui["costs"].content = costs_html(frame, self._drawn)
        self.gui["tuning log"].content = tuning_markdown(rec.tuning)

    # ------------------------------------------------------------------ one replan
    def show(self, i: int) -> None:
        """Draw replan ``i`` (clipped to the recorded ones)."""
        with self._lock:
            n = len(self.recording)
            if n == 0:
                return
            i = min(max(int(i), 0), n - 1)
            slider = self.gui["replan"]
            if slider.max < i:
                slider.max = i
            if int(slider.value) != i:
                self.gui["replan"].value = i  # its callback draws
                return
            self.index = i
            self.redraw()

    def redraw(self) -> None:
        """Draw the shown replan again (after a change of the view's controls)."""
        with self._lock:
            frame = None if self.index is None else self.recording.frame(self.index)
            if frame is None:
                return
            assert self._nodes is not None
            self._nodes.pose(frame.qpos)
            self._draw_traces(frame)
            self._panels()

    def _clear_traces(self) -> None:
        for name in self._traces:
            self.server.scene.remove_by_name(name)
        self._traces = set()
        self._drawn = 0

    def _draw_traces(self, frame: Any) -> None:
        tr = frame.traces
        if tr is None:
            self._clear_traces()
            return
        g = self.gui
        K, R = tr.costs.shape
        sel = lines.selection(g["show"].value, K, R, tr.scores, int(g["domain"].value),
                              int(g["top n"].value))
        scene, keep = self.server.scene, set()
        nsite = tr.positions.shape[3]
        for j in range(nsite):
            for r in sel.domains:
                pts, cols, n = lines.domain_segments(tr.positions, tr.costs, sel.tapes,
                                                     int(r), j)
                if n:
                    name = f"/traces/d{int(r)}/s{j}"
                    scene.add_line_segments(name, pts, lines.vertex_rgb(cols),
                                            thickness=THIN_PX, thickness_units="screen")
                    keep.add(name)
            pts = lines.chosen_segments(tr.positions, tr.costs, tr.chosen, sel.domains, j)
            if len(pts):
                name = f"/traces/chosen/s{j}"
                scene.add_line_segments(name, pts, np.array(lines.CHOSEN_RGB, np.uint8),
                                        thickness=THICK_PX, thickness_units="screen")
                keep.add(name)
        for name in self._traces - keep:
            scene.remove_by_name(name)
        self._traces = keep
        self._drawn = lines.count_drawn(tr.positions, tr.costs, sel)

    def drawn_polylines(self) -> int:
        """Rollouts (tape, domain) drawn at the shown replan (see the module's doc)."""
        with self._lock:
            return self._drawn

    def trace_nodes(self) -> set[str]:
        """The scene names of the trace nodes drawn now."""
        with self._lock:
            return set(self._traces)


__all__ = ["INSTALL_HINT", "THICK_PX", "THIN_PX", "Viewer3D", "check_port", "viser_missing"]
