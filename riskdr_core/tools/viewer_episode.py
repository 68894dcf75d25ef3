"""Where ``riskdr view``'s frames come from: a live episode or a finished run directory.

:class:`LiveEpisode` runs ``riskdr run``'s episode
(:func:`~riskdr_core.experiment.runner.run_episode`) and, before each replan, re-evaluates
its candidate tapes with :class:`~riskdr_core.tools.traces.Tracer` (outside the timed
planner calls) into a :class:`~riskdr_core.tools.recording.Recording`; at the end it writes
the run directory plus ``traces.npz``. A request for new static sizes (``K``, ``R``, the
horizon: :meth:`LiveEpisode.request_sizes`) restarts the episode from ``t = 0`` with them
(a new compile), logged in the tuning log as a ``restart``.

:func:`replay` reads a run directory (``config.json``, ``trajectory.npz``, optional
``traces.npz``) into the same kind of recording. Both front ends (the 3D viewer,
:mod:`riskdr_core.tools.viewer3d`, and the 2D page, :mod:`riskdr_core.tools.viewer`) read
either.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from riskdr_core.errors import ConfigError
from riskdr_core.tools.recording import Recording, read_traces, write_traces
from riskdr_core.tools.tuning import TUNING_FILE, append_line, wall_clock


def sizes(cfg: Any) -> tuple[int, int, int]:
    """``(K, R, H)`` of a run config (``R = 0`` plans on one domain, shown as ``R = 1``)."""
    return (int(cfg.planner.samples), max(1, int(cfg.episode.domains)),
            round(cfg.planner.horizon / cfg.planner.dt))


def true_model(cfg: Any, setup: Any | None = None) -> Any:
    """The task's model at the execution step (``mujoco.MjModel``), with the seed's true
    model θ* applied when ``setup`` is given."""
    from riskdr_core import registry
    from riskdr_core.tools.traces import domain_mjmodels

    task = registry.load("tasks", cfg.task.name, **cfg.task.config)
    m = task.make_model(cfg.episode.exec_dt)
    if setup is not None and setup.theta_true:
        m = domain_mjmodels(m, {k: np.asarray(v)[None] for k, v in setup.theta_true.items()})[0]
    return m


def viewer_meta(cfg: Any, model: Any, sites: Sequence[str], mode: str,
                errors: Sequence[Any] = (), camera: Any = None) -> dict[str, Any]:
    """:attr:`Recording.meta` of a run config (``camera``: the task's
    :class:`~riskdr_core.CameraPreset` or None)."""
    from riskdr_core.tools.footprints import Scene

    K, R, H = sizes(cfg)
    return {"mode": mode, "task": cfg.task.name, "risk": cfg.risk.name,
            "backend": cfg.backend.name, "K": K, "R": R, "H": H, "sites": list(sites),
            "replan_period": cfg.episode.replan_period, "planner_dt": cfg.planner.dt,
            "horizon": cfg.planner.horizon, "seconds": cfg.episode.seconds,
            "floor": Scene(model).floor, "errors": [e.as_dict() for e in errors],
            "camera": None if camera is None else dataclasses.asdict(camera)}


def _task_sites(task: Any, dt: float) -> tuple[str, ...]:
    from riskdr_core.tools.traces import resolve_sites, site_names

    m = task.make_model(dt)
    return site_names(m, resolve_sites(m, task.trace_sites))


class _SizesChangedError(Exception):
    """Raised from ``on_replan`` to stop the episode for a restart with new sizes."""


def resized(cfg: Any, samples: int | None = None, domains: int | None = None,
            horizon: float | None = None) -> Any:
    """``cfg`` with new static sizes, validated as a run config (raises
    :class:`~riskdr_core.errors.RiskdrError`, one line naming the field)."""
    from riskdr_core.experiment.config import validate_run

    data = cfg.model_dump(mode="json")
    for section, key, value in (("planner", "samples", samples),
                                ("episode", "domains", domains),
                                ("planner", "horizon", horizon)):
        if value is not None:
            data[section][key] = value
    return validate_run(data)


class LiveEpisode:
    """Runs one episode and feeds each replan's state and candidate tapes to
    :attr:`recording`.

    Live tuning: :meth:`request` changes a traced param from the next replan on
    (:class:`~riskdr_core.tools.tuning.Tuner`, whose log is the run directory's
    ``tuning.jsonl``); :meth:`request_sizes` restarts the episode from ``t = 0`` with new
    static sizes. Every change reaches :attr:`Recording.tuning` with its replan.
    """

    def __init__(self, cfg: Any, *, force: bool = False, comps: Any = None,
                 tuning: str | Path | None = None) -> None:
        from riskdr_core.experiment.runner import check_config

        self.cfg = cfg
        self.replay = tuning  # a tuning.jsonl replayed by the first episode (riskdr view --tuning)
        self.force = force  # as riskdr view --force, for the checks of new sizes
        self.comps = comps if comps is not None else check_config(cfg)
        task = self.task = self.comps.task
        self.sites = _task_sites(task, cfg.planner.dt)
        # the static scene, from the nominal model, before anything compiles
        self.recording = Recording(self._meta(cfg), model=true_model(cfg), phase="compiling")
        import jax

        self.errors = jax.jit(task.errors)  # shown per replan
        self.tracer: Any = None
        self.wanted: dict[str, float] = {}  # every requested value, by path (kept over restarts)
        self.tuner = self._new_tuner(None)
        self._compiled = 0  # compiles of the episodes before a restart
        self._logged = 0  # tuner changes already in the recording
        self._pending: Any = None  # a resized config, waiting for the next replan
        self._last: float | None = None  # when the previous on_replan returned

    def _meta(self, cfg: Any) -> dict[str, Any]:
        return viewer_meta(cfg, true_model(cfg), self.sites, "live", self.task.error_specs,
                           self.task.camera)

    def _new_tuner(self, out: Path | None) -> Any:
        """A tuner of the current config (its log in ``out``) holding every value asked
        for so far that differs from the plugins' own (applied at the next replan 0)."""
        from riskdr_core.tools.tuning import run_tuner

        tuner = run_tuner(self.comps, out=out, replay=self.replay)
        start = {t.path: t.value for t in tuner.tunables()}
        for path, value in self.wanted.items():
            if path in start and start[path] != value:
                tuner.request(path, value)
        return tuner

    @property
    def saved(self) -> list[Any]:
        """The :class:`~riskdr_core.tools.traces.ReplanTraces` of every replan so far."""
        return [f.traces for f in self.recording.frames]

    def request(self, path: str, value: Any) -> float:
        """``path = value`` (a traced param, e.g. ``risk.alpha``) from the next replan on,
        without recompiling; returns the value. Raises
        :class:`~riskdr_core.ConfigError` (one line: the path, the plugin, the allowed
        range) for a static size, an unknown path or a value the plugin refuses."""
        v = self.tuner.request(path, value)
        self.wanted[path] = v
        return v

    def request_sizes(self, samples: int | None = None, domains: int | None = None,
                      horizon: float | None = None) -> Any:
        """Restart the episode from ``t = 0`` with new static sizes at its next replan
        (a new compile). Returns the new config; raises
        :class:`~riskdr_core.RiskdrError` (one line) for sizes the run refuses,
        leaving the episode as it is."""
        from riskdr_core.experiment import memory
        from riskdr_core.experiment.runner import check_config

        cfg = resized(self.cfg, samples, domains, horizon)
        comps = check_config(cfg)
        memory.check_run(cfg, force=self.force, resolved=comps)
        self._pending = (cfg, comps)
        return cfg

    @property
    def compiles(self) -> int:
        """The episode's compiles so far, over restarts."""
        return self._compiled + self.tuner.compiles

    def _sync_tuning(self) -> None:
        rec, changes = self.recording, self.tuner.changes
        for entry in changes[self._logged:]:
            rec.log(entry)
        self._logged = len(changes)
        rec.set_compiles(self.compiles)

    def on_replan(self, i: int, episode: Any, carry: Any, params: Any, setup: Any) -> None:
        """``run_episode``'s hook: record replan ``i`` (raises ``_SizesChangedError`` when
        new sizes wait)."""
        from riskdr_core.tools.traces import Tracer

        rec = self.recording
        if self._last is not None and i >= 2:  # period 0 included compiling
            # the time since the last hook: the previous replan (and its execution)
            rec.set_replan_ms(i - 1, (time.perf_counter() - self._last) * 1e3)
        self._sync_tuning()
        if self._pending is not None:
            raise _SizesChangedError
        if self.tracer is None:
            self.tracer = Tracer(episode)
            rec.set_model(true_model(self.cfg, setup))
        traces = self.tracer(carry, params, setup)
        qpos, qvel = episode.executed_state(carry)
        errors = self.errors(np.asarray(qpos, np.float32), np.asarray(qvel, np.float32))
        rec.add(i * self.cfg.episode.replan_period, np.asarray(qpos), traces, errors)
        self._last = time.perf_counter()

    def _restart(self, out: Path | None) -> None:
        (cfg, comps), old = self._pending, self.cfg
        rec = self.recording
        entry = {"kind": "restart", "replan": len(rec), "time": len(rec) *
                 old.episode.replan_period, "wall": wall_clock(),
                 "sizes": {p: [a, b] for p, a, b in (
                     ("planner.samples", old.planner.samples, cfg.planner.samples),
                     ("episode.domains", old.episode.domains, cfg.episode.domains),
                     ("planner.horizon", old.planner.horizon, cfg.planner.horizon))},
                 "changes": self.tuner.changes}  # those of the episode left off
        if out is not None:
            append_line(out / RESTARTS_FILE, entry)
        self._compiled += self.tuner.compiles
        self.cfg, self.comps, self._pending = cfg, comps, None
        self.replay = None  # its replans were the first episode's
        self.tracer, self._last, self._logged = None, None, 0
        self.tuner = self._new_tuner(out)
        rec.log(entry)
        K, R, H = sizes(cfg)
        rec.restart(self._meta(cfg), f"restarting from t = 0 with K = {K}, R = {R}, H = {H}: "
                                     "compiling the episode (JAX JIT)")

    def run(self, out: Path | None, *, video: bool = False,
            progress: Callable[[int, int], None] | None = None,
            log: Callable[[str], None] = print) -> Any:
        """Run the episode (again from ``t = 0`` after each restart with new sizes); with
        ``out``, write the run directory plus ``traces.npz``, ``tuning.jsonl`` and, after
        restarts, ``restarts.jsonl``."""
        from riskdr_core.experiment.runner import run_episode

        try:
            if out is not None:
                (out / RESTARTS_FILE).unlink(missing_ok=True)  # an earlier run's
                self.tuner = self._new_tuner(out)  # the same values, logged in out
            while True:
                try:
                    run = run_episode(self.cfg, out, video=video, progress=progress,
                                      log=log, on_replan=self.on_replan, comps=self.comps,
                                      **self.tuner.hooks())
                    break
                except _SizesChangedError:
                    self._restart(out)
            self._sync_tuning()
            for i, ms in enumerate(run.planning_ms):  # the runner's own timings
                self.recording.set_replan_ms(i, float(ms) if np.isfinite(ms) else None)
            if out is not None:
                write_traces(out / "traces.npz", self.saved)
            self.recording.finish("finished", "episode finished")
            return run
        except BaseException as exc:
            self.recording.finish("stopped", f"episode stopped: {exc}")
            raise


RESTARTS_FILE = "restarts.jsonl"
"""A live run directory's restarts with new sizes, one JSON object a line: ``kind``
(``"restart"``), ``replan`` and ``time`` where the episode left off, ``wall`` (UTC),
``sizes`` (``{path: [old, new]}``) and the ``changes`` of the episode left off (as in
``tuning.jsonl``)."""


def read_log_lines(path: Path) -> tuple[list[dict[str, Any]], int]:
    """The JSON objects of a ``.jsonl`` file (for display; no checks) and how many lines
    were not one."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return [], 1
    out, bad = [], 0
    for line in text.splitlines():
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            rec = None
        if isinstance(rec, dict):
            out.append(rec)
        else:
            bad += 1
    return out, bad


def replay(run_dir: str | Path) -> Recording:
    """A finished run directory (``config.json``, ``trajectory.npz``, optional
    ``traces.npz``) as a :class:`~riskdr_core.tools.recording.Recording`."""
    from riskdr_core.experiment.config import RunConfig

    d = Path(run_dir)
    if not (d / "config.json").is_file() or not (d / "trajectory.npz").is_file():
        raise ConfigError(f"--replay {str(d)!r} is not a run directory (needs config.json and "
                          "trajectory.npz, as written by riskdr run or riskdr view)")
    try:
        cfg = RunConfig.model_validate(json.loads((d / "config.json").read_text())["config"])
    except (ValueError, KeyError) as exc:
        raise ConfigError(f"--replay {str(d)!r}: config.json is not a run config "
                          f"({str(exc).splitlines()[0]})") from None
    import jax

    from riskdr_core.experiment import build
    from riskdr_core.experiment.resolve import resolve
    comps = resolve(cfg)
    # the seed's true model (θ*), as the episode drew it
    setup = build.build_episode(cfg, comps=comps).setup(jax.random.PRNGKey(cfg.seed))
    model = true_model(cfg, setup)
    traces = read_traces(d / "traces.npz") if (d / "traces.npz").is_file() else []
    task = comps.task
    sites = list(traces[0].sites) if traces else list(_task_sites(task, cfg.planner.dt))
    rec = Recording(viewer_meta(cfg, model, sites, "replay", task.error_specs, task.camera),
                    model=model)
    with np.load(d / "trajectory.npz") as npz:
        traj = {k: npz[k] for k in npz.files}
    ms = traj.get("planning_ms")
    for i, (t, q) in enumerate(zip(traj["time"], traj["qpos"], strict=True)):
        errors = {e.name: traj[e.curve][i] for e in task.error_specs if e.curve in traj}
        replan_ms = float(ms[i]) if ms is not None and i < len(ms) and np.isfinite(ms[i]) \
            else None
        rec.add(float(t), q, traces[i] if i < len(traces) else None, errors, replan_ms)
    bad = 0
    for name in (RESTARTS_FILE, TUNING_FILE):  # the restarts came before this episode
        if (d / name).is_file():
            entries, n = read_log_lines(d / name)
            bad += n
            for e in entries:  # a restart's changes first, as the live log had them
                inner = e.get("changes") if e.get("kind") == "restart" else None
                for change in inner if isinstance(inner, list) else []:
                    if isinstance(change, dict):
                        rec.log(change)
                rec.log(e)
    note = "replay" if traces else ("replay without traces: this run directory has no "
                                    "traces.npz (record one with riskdr view)")
    if bad:
        note += f"; {bad} line(s) of its tuning logs are not JSON objects (not shown)"
    rec.finish("replay", note)
    return rec


__all__ = ["RESTARTS_FILE", "LiveEpisode", "read_log_lines", "replay", "resized", "sizes",
           "true_model", "viewer_meta"]
