"""``riskdr view``'s 2D page: the fallback where viser (``riskdr[view]``) is not installed.

The 3D viewer (:mod:`riskdr_core.tools.viewer3d`) needs viser; without it ``riskdr view``
says how to install it and serves this page instead: a small HTTP server on ``127.0.0.1``
(Python's ``http.server``; no extra packages, no network) and one page
(``templates/viewer.html``) that draws a top-down view on a 2D canvas:

* the true model's scene: every visible geom's footprint on the ground plane (convex hull of
  the geom's shape under its world pose, :mod:`riskdr_core.tools.footprints`), drawn in the
  geom's colour, highest on top;
* the ``K`` sampled tapes' rollouts in each of the ``R`` domains at that replan: paths of the
  task's trace sites (:attr:`riskdr_core.Task.trace_sites`), coloured by each rollout's total
  cost (green: lowest of its domain, red: highest; non-finite rollouts are not drawn);
* the tape the risk operator picks, drawn thick; bars of its total cost in each domain;
* a time slider over replans and a selector for one domain or all.

It serves a :class:`~riskdr_core.tools.recording.Recording`, live
(:class:`~riskdr_core.tools.viewer_episode.LiveEpisode`: the page polls for new replans) or
replayed (:func:`~riskdr_core.tools.viewer_episode.replay` of a run directory; the traces are
shown when it holds ``traces.npz``, a run written by ``riskdr view``).

JSON API (what the page reads): ``/api/meta`` (scene, sizes, names), ``/api/status``
(``{"frames": n, "done": bool, "note": str, "phase": str}``: ``phase`` is ``compiling``
until a live episode's first replan, then ``running``, ``finished`` / ``stopped``; or
``replay``), ``/api/frame/<i>`` (one replan).
"""
from __future__ import annotations

import json
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

from riskdr_core.errors import ConfigError
from riskdr_core.tools.footprints import Scene, convex_hull
from riskdr_core.tools.recording import COMPILING_NOTE, Recording, write_traces
from riskdr_core.tools.viewer_episode import LiveEpisode, replay, true_model


def true_scene(cfg: Any, setup: Any | None = None) -> Scene:
    """The 2D scene of the true model (θ* of the seed applied when ``setup`` is given)."""
    return Scene(true_model(cfg, setup))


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


__all__ = ["COMPILING_NOTE", "LiveEpisode", "Recording", "Scene", "ViewerServer", "convex_hull",
           "replay", "true_scene", "write_traces"]
