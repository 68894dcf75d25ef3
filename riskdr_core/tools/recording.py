"""One episode's replans as ``riskdr view``'s front ends read them: :class:`Recording`.

A recording holds, per replan, a :class:`Frame`: the time, the true model's executed
``qpos`` (each front end poses the model's geoms from it with ``mj_kinematics``: the 3D
scene, :mod:`riskdr_core.tools.viewer_scene`, or the 2D footprints,
:mod:`riskdr_core.tools.footprints`), the candidate tapes' 3D traces
(:class:`~riskdr_core.tools.traces.ReplanTraces`), the task's errors and the replan's wall
time. It also holds the true model itself (``model``), the live tuning log (``tuning``) and
the number of episode compiles so far. A live episode appends while the servers read: every
method is thread-safe, and :meth:`Recording.wait` blocks until something changed.

``traces.npz`` (:func:`write_traces`, :func:`read_traces`) stores the traces of a run
directory; its format is the one riskdr 0.2 wrote.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from riskdr_core.tools.traces import ReplanTraces

COMPILING_NOTE = ("compiling the episode (JAX JIT) before its first replan; the scene "
                  "appears when it is done")  # a live episode's note until its first replan


def finite_or_none(x: Any) -> float | None:
    """``float(x)``, or None where it is not finite (JSON has no NaN)."""
    x = float(x)
    return x if np.isfinite(x) else None


@dataclass
class Frame:
    """One replan.

    Attributes:
      t: time of the replan [s].
      qpos: the true model's executed state at the replan, ``(nq,)``.
      traces: the candidate tapes (positions ``(K, R, H + 1, nsite, 3)``), or None (a
        replayed run directory without ``traces.npz``).
      errors: the task's declared errors at ``qpos`` (None where not finite).
      replan_ms: wall time of this replan period (planner step and execution) [ms]; None
        while unknown and for a period that included compiling.
    """

    t: float
    qpos: np.ndarray
    traces: ReplanTraces | None
    errors: dict[str, float | None]
    replan_ms: float | None = None


class Recording:
    """The replans of one episode (live or replayed), thread-safe.

    Attributes:
      meta: what every front end shows besides the frames: ``mode`` (``live`` /
        ``replay``), ``task``, ``risk``, ``backend``, ``K``, ``R``, ``H``, ``sites``,
        ``replan_period``, ``planner_dt``, ``seconds``, ``errors`` (declared specs) and the
        2D page's ``floor``.
      model: the true model (``mujoco.MjModel``, θ* applied once known) the scene shows.
      phase: ``"compiling"`` (before a live episode's first frame), ``"running"``,
        ``"finished"``, ``"stopped"`` (the episode raised) or ``"replay"``.
      tuning: the tuning log, oldest first (dicts as :mod:`riskdr_core.tools.tuning`
        records them; a restart with new sizes is an entry of kind ``"restart"``).
      compiles: how many times the live episode has compiled (0 in a replay).
    """

    def __init__(self, meta: dict[str, Any], model: Any = None, phase: str = "running"
                 ) -> None:
        self.meta = meta
        self.model = model
        self.frames: list[Frame] = []
        self.done = False
        self.phase = phase
        self.note = COMPILING_NOTE if phase == "compiling" else ""
        self.tuning: list[dict[str, Any]] = []
        self.compiles = 0
        self.version = 0  # bumped by every change
        self._cond = threading.Condition()
        self._json: dict[int, str] = {}
        self._footprints: Any = None

    # ------------------------------------------------------------------ writers
    def _changed(self) -> None:
        self.version += 1
        self._cond.notify_all()

    def add(self, time: float, qpos: np.ndarray, traces: ReplanTraces | None,
            errors: dict[str, Any] | None = None, replan_ms: float | None = None) -> int:
        """Append one replan (``qpos (nq,)``; ``errors``: the task's errors at it);
        returns its index."""
        frame = Frame(round(float(time), 6), np.asarray(qpos, np.float64).copy(), traces,
                      {k: finite_or_none(v) for k, v in (errors or {}).items()}, replan_ms)
        with self._cond:
            self.frames.append(frame)
            if self.phase == "compiling":
                self.phase, self.note = "running", ""
            self._changed()
            return len(self.frames) - 1

    def set_replan_ms(self, i: int, ms: float | None) -> None:
        """Frame ``i``'s replan wall time, once it is known."""
        with self._cond:
            if 0 <= i < len(self.frames):
                self.frames[i].replan_ms = ms
                self._changed()

    def set_model(self, model: Any) -> None:
        """The true model the scene shows (e.g. θ* once the episode drew it)."""
        with self._cond:
            self.model = model
            self._footprints = None
            self._json.clear()
            self._changed()

    def log(self, entry: dict[str, Any]) -> None:
        """Append an entry to the tuning log."""
        with self._cond:
            self.tuning.append(dict(entry))
            self._changed()

    def set_compiles(self, n: int) -> None:
        with self._cond:
            self.compiles = int(n)
            self._changed()

    def restart(self, meta: dict[str, Any], note: str) -> None:
        """The live episode starts over (new static sizes): no frames, ``compiling``."""
        with self._cond:
            self.meta = meta
            self.frames = []
            self._json.clear()
            self.done = False
            self.phase, self.note = "compiling", note
            self._changed()

    def finish(self, phase: str, note: str) -> None:
        """The episode ended (``phase`` ``"finished"``, ``"stopped"`` or ``"replay"``)."""
        with self._cond:
            self.phase, self.note, self.done = phase, note, True
            self._changed()

    # ------------------------------------------------------------------ readers
    def __len__(self) -> int:
        with self._cond:
            return len(self.frames)

    def frame(self, i: int) -> Frame | None:
        with self._cond:
            return self.frames[i] if 0 <= i < len(self.frames) else None

    def status(self) -> dict[str, Any]:
        """``{"frames": n, "done": bool, "note": str, "phase": str}``."""
        with self._cond:
            return {"frames": len(self.frames), "done": self.done, "note": self.note,
                    "phase": self.phase}

    def wait(self, version: int, timeout: float) -> int:
        """Block until :attr:`version` differs from ``version`` (or ``timeout`` s passed);
        returns the current version."""
        with self._cond:
            self._cond.wait_for(lambda: self.version != version, timeout)
            return self.version

    def frame_json(self, i: int) -> str | None:
        """Frame ``i`` as the 2D page reads it (JSON text: ``t``, ``geoms`` footprints,
        ``errors``, and with traces ``traces (K, R, H + 1, nsite, 2)``, ``costs (K, R)``,
        ``scores (K,)``, ``chosen``); None for no such frame."""
        with self._cond:
            if not 0 <= i < len(self.frames):
                return None
            hit = self._json.get(i)
            if hit is None:
                hit = self._json[i] = _frame_json(self.frames[i], self._scene2d())
            return hit

    def _scene2d(self) -> Any:
        from riskdr_core.tools.footprints import Scene

        if self._footprints is None:
            self._footprints = Scene(self.model)
        return self._footprints


def _frame_json(f: Frame, scene: Any) -> str:
    frame: dict[str, Any] = {"t": f.t, "geoms": scene.footprints(f.qpos)}
    if f.errors:
        frame["errors"] = f.errors
    tr = f.traces
    if tr is not None:
        xy = np.round(np.asarray(tr.positions[..., :2], np.float64), 4)  # (K,R,H+1,ns,2)
        frame.update(traces=np.where(np.isfinite(xy), xy, np.nan).tolist(),
                     costs=[[finite_or_none(c) for c in row] for row in tr.costs],
                     scores=[finite_or_none(s) for s in tr.scores], chosen=tr.chosen)
    return json.dumps(frame, allow_nan=True).replace("NaN", "null")


# ------------------------------------------------------------------------------ traces.npz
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


def read_traces(path: Path) -> list[ReplanTraces]:
    """The replans of a ``traces.npz`` (:func:`write_traces`), positions as float64."""
    with np.load(path) as tr:
        sites = tuple(str(s) for s in tr["sites"])
        positions, costs, scores, chosen = (tr[k] for k in ("positions", "costs", "scores",
                                                            "chosen"))
    return [ReplanTraces(positions=positions[i].astype(np.float64), costs=costs[i],
                         scores=scores[i], chosen=int(chosen[i]), sites=sites)
            for i in range(len(chosen))]


__all__ = ["COMPILING_NOTE", "Frame", "Recording", "finite_or_none", "read_traces",
           "write_traces"]
