"""Live tuning: change the planner's traced params between replans, record, replay.

Every float hyper-parameter of a run lives in
:class:`~riskdr_core.spc.planner.PlannerParams` (the active risk operator's, the SPC
algorithm's, the task's cost weights), so changing one between two replans of a running
episode never recompiles. This module names those params, checks a new value against the
plugin's declared config, applies it before a replan and records it:

* :func:`tunables` (from :mod:`riskdr_core.tools.tunables`) lists the scalar float leaves
  of the params that a plugin's config declares (:class:`Tunable`: path, bounds and
  description from the config's JSON schema); :func:`static_sizes` the sizes that change
  shapes (K, R, horizon: changing one recompiles);
* :class:`Tuner` takes :meth:`~Tuner.request` from any thread (a GUI's), applies the
  pending ones in :meth:`~Tuner.apply` before replan ``i`` (the ``params_hook`` of
  :func:`riskdr_core.experiment.runner.simulate`), records each change and appends it to
  ``tuning.jsonl``; replaying that file (:func:`read_log`, ``riskdr run --tuning FILE``)
  applies every change at its recorded replan, so the same config reproduces the tuned run
  exactly. :attr:`Tuner.compiles` counts the compilations of the replan.

``tuning.jsonl`` has one JSON object per applied change::

    {"replan": 2, "time": 0.04, "wall": "2026-12-24T10:00:00.123+00:00",
     "path": "risk.alpha", "value": 0.5, "previous": 1.0}

``replan`` is the index of the replan the change was applied before, ``time`` its episode
time [s], ``wall`` the UTC clock, ``previous`` the value it replaced (float32, as the
planner held it). A replay reads ``replan``, ``path`` and ``value`` only.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Mapping, Sequence
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import jax

from riskdr_core.errors import ConfigError
from riskdr_core.experiment.resolve import ResolvedRun
from riskdr_core.experiment.results import output_error
from riskdr_core.spc.planner import PlannerParams, plugin_params
from riskdr_core.tools.tunables import StaticSize, Tunable, held_value, static_sizes, tunables
from riskdr_core.user_paths import os_reason, path_kind, shown

TUNING_FILE = "tuning.jsonl"
"""The run directory's log of applied changes."""

MAX_LOG_BYTES = 64 << 20
"""The largest ``tuning.jsonl`` :func:`read_log` reads."""


class Tuner:
    """Pending changes of traced params, applied before replans, recorded. Thread-safe.

    :meth:`request` may be called from any thread; :meth:`apply` is the episode loop's
    ``params_hook``; :meth:`count_compile` its ``on_compile`` (:meth:`hooks` gives both:
    ``run_episode(cfg, out, **tuner.hooks())``). One tuner serves one run.

    Args:
      tunables: what may change (:func:`tunables`).
      schedule: recorded changes to replay, ``{"replan", "path", "value"}`` each
        (:func:`read_log`); each is applied before its replan.
      log: the file each applied change is appended to (``out / TUNING_FILE``), one JSON
        line, flushed per line; created (emptied) at the first :meth:`apply`.
      static: the run's static sizes (:func:`static_sizes`), refused by :meth:`request`
        with a note that they recompile.
      notes: lines for the user about what is not tunable and why (a plugin whose config
        schema cannot be read; :func:`tunables`' ``notes``), kept as :attr:`notes`.
    """

    def __init__(self, tunables: Sequence[Tunable], *,
                 schedule: Sequence[Mapping[str, Any]] = (), log: str | Path | None = None,
                 static: Sequence[StaticSize] = (), notes: Sequence[str] = ()) -> None:
        self.notes = tuple(notes)
        self._tunables = {t.path: t for t in tunables}
        self._values = {t.path: t.value for t in tunables}
        self.static = tuple(static)
        self._schedule: dict[int, dict[str, float]] = {}
        for change in schedule:
            path = str(change["path"])
            value = self.tunable(path).check(change["value"])
            self._schedule.setdefault(int(change["replan"]), {})[path] = value
        self._pending: dict[str, float] = {}
        self._changes: list[dict[str, Any]] = []
        self._compiles = 0
        self._lock = threading.Lock()
        self._log = Path(log) if log is not None else None
        self._started = False

    # ------------------------------------------------------------------ what may change
    def tunable(self, path: str) -> Tunable:
        """The :class:`Tunable` at ``path`` (with its value when the tuner was made).

        Raises:
          ConfigError: a static size (it recompiles) or an unknown path (one line listing
            the tunable paths).
        """
        t = self._tunables.get(path)
        if t is not None:
            return t
        static = next((s for s in self.static if s.path == path), None)
        if static is not None:
            raise ConfigError(f"{path} is static: changing it recompiles; set it before the "
                              f"run (--set {path}=...)")
        raise ConfigError(f"unknown tunable {path!r}; tunable paths: "
                          f"{', '.join(self._tunables) or 'none'}")

    def tunables(self) -> list[Tunable]:
        """Every :class:`Tunable`, with its current value (the last applied one)."""
        with self._lock:
            return [replace(t, value=self._values[p]) for p, t in self._tunables.items()]

    # ------------------------------------------------------------------ changes
    def request(self, path: str, value: Any) -> float:
        """Ask for ``path = value`` from the next replan on (any thread); returns the value.

        A second request for the same path before that replan replaces the first (the
        planner sees, and the log records, the last one).

        Raises:
          ConfigError: as :meth:`tunable` and :meth:`Tunable.check` (one line).
        """
        v = self.tunable(path).check(value)
        with self._lock:
            self._pending.pop(path, None)
            self._pending[path] = v
        return v

    def apply(self, i: int, t: float, params: PlannerParams) -> PlannerParams:
        """The params of replan ``i`` (episode time ``t`` s): ``params`` with the changes
        scheduled for ``i`` and then the pending requests applied, each recorded in
        :attr:`changes` and the log. Same pytree structure, shapes and dtypes (each leaf is
        ``jax.lax.full_like`` of the old one), so the jitted replan does not recompile."""
        with self._lock:
            todo = dict(self._schedule.pop(i, {}))
            todo.update(self._pending)
            self._pending = {}
            if not self._started:
                self._started = True
                self._write(None)
            if not todo:
                return params
            flat, treedef = jax.tree_util.tree_flatten_with_path(params)
            where = {jax.tree_util.keystr(k): j for j, (k, _) in enumerate(flat)}
            leaves = [leaf for _, leaf in flat]
            wall = wall_clock()
            for path, value in todo.items():
                j = where.get(self._tunables[path].leaf)
                if j is None:
                    raise ConfigError(f"{path}: these planner params have no such leaf "
                                      f"({self._tunables[path].leaf})")
                previous = held_value(leaves[j])
                leaves[j] = jax.lax.full_like(leaves[j], value)
                self._values[path] = value
                record = {"replan": int(i), "time": float(t), "wall": wall, "path": path,
                          "value": value, "previous": previous}
                self._changes.append(record)
                self._write(record)
            return treedef.unflatten(leaves)

    def _write(self, record: dict[str, Any] | None) -> None:
        """Append ``record`` to the log as one line (None: create the log, empty)."""
        if self._log is not None:
            append_line(self._log, record, create=record is None)

    @property
    def changes(self) -> list[dict[str, Any]]:
        """Every applied change, in order (the log's records)."""
        with self._lock:
            return [dict(c) for c in self._changes]

    # ------------------------------------------------------------------ compile count
    def count_compile(self) -> None:
        """Count one compilation of the replan (the episode loop's ``on_compile``)."""
        with self._lock:
            self._compiles += 1

    @property
    def compiles(self) -> int:
        """How many times the episode's replan was compiled so far (1 after the first
        replan; a change of a traced value keeps it there)."""
        with self._lock:
            return self._compiles

    def hooks(self) -> dict[str, Any]:
        """``{"params_hook": self.apply, "on_compile": self.count_compile}``: the keywords of
        :func:`~riskdr_core.experiment.runner.run_episode` and ``simulate``."""
        return {"params_hook": self.apply, "on_compile": self.count_compile}


def wall_clock() -> str:
    """The UTC clock as a log records it (ISO 8601, milliseconds)."""
    return datetime.now(UTC).isoformat(timespec="milliseconds")


def append_line(path: Path, record: dict[str, Any] | None, *, create: bool = False) -> None:
    """Append ``record`` to the JSON-lines file ``path``, flushed (``create``: empty the
    file first; a None ``record`` writes nothing). An OS error is one line naming the file."""
    try:
        with open(path, "w" if create else "a", encoding="utf-8") as f:
            if record is not None:
                f.write(json.dumps(record) + "\n")
                f.flush()
    except OSError as exc:
        raise output_error(path, exc) from None


def read_log(path: str | Path, tunables: Sequence[Tunable], num_replans: int, *,
             static: Sequence[StaticSize] = (), what: str = "--tuning") -> list[dict[str, Any]]:
    """The changes recorded in a ``tuning.jsonl``, checked: ``[{"replan", "path", "value"}]``.

    Blank lines are skipped; other keys of a record (``time``, ``wall``, ``previous``) are
    not read.

    Raises:
      ConfigError: one line naming ``what``, the file and (for a bad record) its line
        number: a missing or unreadable file, a line that is not a JSON object with an
        integer ``replan`` and a string ``path``, an unknown path, a value the plugin does
        not allow, a replan outside ``0 .. num_replans - 1``.
    """
    p = Path(path)
    head = f"{what} {shown(p)}"
    kind = path_kind(p, what)
    if kind != "file":
        raise ConfigError(f"{head}: " + ("no such file" if kind == "missing" else
                                         "not a file") + f" (a run directory's {TUNING_FILE})")
    try:
        if p.stat().st_size > MAX_LOG_BYTES:
            raise ConfigError(f"{head} is over {MAX_LOG_BYTES >> 20} MiB")
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{head} cannot be read: {os_reason(exc)}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{head} is not UTF-8 text") from None
    checker = Tuner(tunables, static=static)
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        where = f"{head} line {n}"
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"{where}: not JSON ({exc.msg})") from None
        if (not isinstance(rec, dict) or not isinstance(rec.get("path"), str)
                or isinstance(rec.get("replan"), bool) or not isinstance(rec.get("replan"), int)
                or "value" not in rec):
            raise ConfigError(f"{where}: a record needs \"replan\" (an integer), \"path\" (a "
                              "string) and \"value\" (a number)")
        if not 0 <= rec["replan"] < num_replans:
            raise ConfigError(f"{where}: replan {rec['replan']} is outside this episode "
                              f"(replans 0 to {num_replans - 1})")
        try:
            value = checker.tunable(rec["path"]).check(rec["value"])
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
        out.append({"replan": rec["replan"], "path": rec["path"], "value": value})
    return out


def run_tuner(comps: ResolvedRun, *, replay: str | Path | None = None,
              out: str | Path | None = None) -> Tuner:
    """The :class:`Tuner` of one run of ``comps.config``: its tunables (from the plugins'
    own params, as the episode starts), the changes recorded in ``replay`` (a
    ``tuning.jsonl``, checked now by :func:`read_log`, before any output) and its own log
    ``out / TUNING_FILE`` (the file is read before the log is written, so both may be the
    same).

    Raises:
      ConfigError: a bad ``replay`` file (one line, :func:`read_log`).
    """
    cfg = comps.config
    notes: list[str] = []
    found = tunables(cfg, plugin_params(comps.risks, comps.spc, comps.task), comps,
                     notes=notes)
    static = static_sizes(cfg)
    schedule = (read_log(replay, found, comps.episode_spec.num_replans, static=static)
                if replay is not None else ())
    return Tuner(found, schedule=schedule, static=static, notes=notes,
                 log=Path(out) / TUNING_FILE if out is not None else None)


# static_sizes and tunables come from tools.tunables
__all__ = ["MAX_LOG_BYTES", "TUNING_FILE", "StaticSize", "Tunable", "Tuner", "append_line",
           "read_log", "run_tuner", "static_sizes", "tunables", "wall_clock"]
