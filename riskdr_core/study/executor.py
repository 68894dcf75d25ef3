"""Executors: where a study's work runs.

:func:`~riskdr_core.study.run_study` hands an :class:`~riskdr_core.protocols.Executor` the
study's unfinished work as :class:`WorkUnit` records (one per compile group, holding the
group's unfinished cells) and a ``commit`` callback. The executor runs the units wherever
it likes (this process, Ray actors, a batch scheduler) with :func:`run_unit` and calls
``commit(result)`` **in the driver process** with each finished :class:`CellResult`. The
driver writes each cell with the atomic, resumable protocol of
:mod:`riskdr_core.study.store`; a result for a cell that is already committed is dropped
(``commit`` returns False), so an executor may retry a unit whose worker died without
duplicating cells.

A unit may be split into one unit per call (:meth:`WorkUnit.calls`): the same cells in the
same calls as the ``local`` executor runs them, so any executor that runs the calls of a
unit with :func:`run_unit` gives the same results, bit for bit on the same device type.

Everything in a :class:`WorkUnit` and a :class:`CellResult` pickles (pydantic configs,
Python numbers and NumPy arrays), so units can cross process and machine boundaries.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from riskdr_core.experiment.grid import Cell
from riskdr_core.plugin import plugin
from riskdr_core.protocols import ErrorSpec, Executor
from riskdr_core.study.groups import Group, GroupRunner


@dataclass(frozen=True)
class WorkUnit:
    """Cells of one compile group to compute, with everything a worker needs.

    Attributes:
      group_index: the group's index in the study (``study.json``'s ``groups``).
      group: the compile group (all of its cells: the risk bank must not depend on which
        cells are left).
      cells: the cells to compute, in grid order.
      seeds: the trial seeds of every cell (``S``).
      seed_batch: seeds per call (``study.seed_batch``; None: all ``S``).
      cells_per_call: ``study.cells_per_call``.
      devices: local devices to split each call's seeds over (``study.devices``; None: all).
      jittable: whether the group's backend is jittable (as the driver resolved it; None:
        :meth:`calls` loads the backend to ask).
    """

    group_index: int
    group: Group
    cells: tuple[Cell, ...]
    seeds: tuple[int, ...]
    seed_batch: int | None = None
    cells_per_call: int = 1
    devices: int | None = None
    jittable: bool | None = None

    def calls(self) -> list[WorkUnit]:
        """This unit split into one unit per call, as :func:`run_unit` would run it.

        Cells per call is ``cells_per_call`` for jittable backends and 1 otherwise (host
        backends and realtime episodes run one cell per call), decided from the group's
        backend without building anything.
        """
        jittable = self.jittable
        if jittable is None:  # not resolved by the driver: the backend plugin says
            from riskdr_core import registry

            ref = self.group.cells[0].config.backend
            jittable = (registry.load("backends", ref.name, **ref.config).jittable
                        and self.group.cells[0].config.episode.mode == "lockstep")
        n = max(1, min(self.cells_per_call, len(self.group.cells))) if jittable else 1
        return [replace(self, cells=self.cells[i:i + n]) for i in range(0, len(self.cells), n)]


@dataclass(frozen=True)
class CellResult:
    """One finished cell, as a worker returns it.

    Attributes:
      group_index: the compile group it belongs to.
      cell: the cell.
      trials: one metrics dict per seed (``S``), with ``seed``.
      curves: ``{"time": (N,), "cost" | "<name>_error": (S, N)}``.
      timing: ``{wall_s, compile_s, num_replans, planning_ms, devices, ...}``.
      errors: the errors the cell's task declares (``final_<name>_error`` in ``trials``,
        ``<name>_error`` in ``curves``).
    """

    group_index: int
    cell: Cell
    trials: list[dict[str, Any]]
    curves: dict[str, np.ndarray]
    timing: dict[str, Any]
    errors: tuple[ErrorSpec, ...] = ()


def run_unit(unit: WorkUnit) -> Iterator[CellResult]:
    """Run a unit in this process and yield its cells as they finish.

    The group's compiled episode is kept in the in-process cache
    (:class:`~riskdr_core.study.GroupRunner`), so a long-lived worker that runs several
    units of one group compiles it once.
    """
    runner = GroupRunner(unit.group, list(unit.seeds), unit.seed_batch, unit.cells_per_call,
                         devices=unit.devices)
    pending = list(unit.cells)
    while pending:
        call = pending[:runner.cells_per_call]
        done = runner.run_many(call)  # the first len(done) cells of call
        pending = pending[len(done):]
        for c, (trials, curves, timing) in zip(call, done, strict=False):
            yield CellResult(unit.group_index, c, trials, curves, timing,
                             tuple(runner.task.error_specs))


Commit = Callable[[CellResult], bool]
Log = Callable[[str], None]


def _run_local(units: Sequence[WorkUnit], commit: Commit, log: Log) -> None:
    """Run the units one after another; a unit that fails (a plugin that breaks at run
    time, a group too large for the device) is logged in one line and the other units still
    run; the first failure is raised once all have run (what ``commit`` raises stops at
    once)."""
    from riskdr_core.experiment.plugin_checks import plugin_names
    from riskdr_core.faults import describe_exception
    from riskdr_core.registry import as_plugin_error

    failures: list[Exception] = []
    for unit in units:
        results, done = run_unit(unit), 0
        while True:
            try:
                result = next(results)
            except StopIteration:
                break
            except Exception as exc:  # this group only: the others' cells still count
                where = f"group {unit.group_index + 1} (risk bank " \
                        f"{[r.name for r in unit.group.bank]})"
                err = as_plugin_error(exc, plugin_names(unit.group.cells[0].config,
                                                        unit.group.bank), where)
                failures.append(err)
                what = err if err is not exc else f"{where} failed: {describe_exception(exc)}"
                log(f"{what}; {len(unit.cells) - done} of its {len(unit.cells)} cell(s) are "
                    "not computed, the other groups go on")
                break
            done += 1
            commit(result)
    if failures:
        raise failures[0]


@plugin(summary="Run the study in this process, one compile group after another "
                "(the default)")
def local(config: Any) -> Executor:
    """Run the study in this process, one compile group after another (the default)."""
    return Executor(name="local", run=_run_local,
                    summary="in this process, group after group")
