"""Compile groups and their runner.

A *compile group* (:class:`Group`) is the set of cells of a study that share one compiled
episode: same :func:`riskdr_core.experiment.build.static_key` (static sizes and static plugin
options), with every risk operator of the group in one risk bank and every float option as traced
params. :class:`GroupRunner` builds the group's episode once and runs its cells' seeds:
all ``S`` seeds of a cell in one ``vmap``-ed call, or ``study.seed_batch`` seeds per call
(*seed batches*), and with ``study.cells_per_call > 1`` several cells per call.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from riskdr_core.experiment.config import PluginRef
from riskdr_core.experiment.grid import Cell
from riskdr_core.experiment.resolve import PluginCache, resolve


@dataclass(frozen=True)
class Group:
    """Cells that share one compiled episode.

    Attributes:
      key: :func:`riskdr_core.experiment.build.static_key` of its cells.
      cells: in grid order.
      bank: the risk bank (one plugin ref per distinct risk static key, in the order of
        first appearance among *all* cells of the group, so a resumed run compiles the
        same bank).
      risk_index: cell id -> index of its risk operator in ``bank``.
    """

    key: str
    cells: tuple[Cell, ...]
    bank: tuple[PluginRef, ...]
    risk_index: dict[str, int] = field(hash=False)


def group_cells(cells: list[Cell]) -> list[Group]:
    """Group cells by static key (first appearance order)."""
    from riskdr_core.experiment import build
    by_key: dict[str, list[Cell]] = {}
    for c in cells:
        by_key.setdefault(build.static_key(c.config), []).append(c)
    groups = []
    for key, members in by_key.items():
        bank_keys: list[str] = []
        bank: list[PluginRef] = []
        index: dict[str, int] = {}
        for c in members:
            rk = build.risk_static_key(c.config.risk)
            if rk not in bank_keys:
                bank_keys.append(rk)
                bank.append(c.config.risk)
            index[c.id] = bank_keys.index(rk)
        groups.append(Group(key, tuple(members), tuple(bank), index))
    return groups


# ------------------------------------------------------------------------------ running
def _cast(tree: Any) -> Any:
    import jax
    import jax.numpy as jnp

    return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), tree)


def cell_planner_params(planner: Any, cell: Cell, risk_index: int,
                        cache: PluginCache | None = None) -> Any:
    """The :class:`~riskdr_core.spc.planner.PlannerParams` of one cell: its risk operator's
    params at ``risk_index`` and its own SPC and task float params (the plugins loaded
    through ``cache``, each once)."""
    from riskdr_core.experiment import build
    cache = cache if cache is not None else PluginCache()
    cfg = cell.config
    params = build.cell_params(planner, cache.load("risk", cfg.risk), risk_index)
    spc = cache.load("spc", cfg.algorithm)
    task = cache.load("tasks", cfg.task)
    return params._replace(spc=_cast(spc.params), task=_cast(task.params))


def _take(x: Any, index: tuple[Any, ...]) -> np.ndarray:
    """``x[index]`` as a NumPy array; a leaf without those axes (a record field left at its
    scalar default, e.g. ``StepRecord.latency``) as it is."""
    a = np.asarray(x)
    return a[index] if a.ndim >= len(index) else a


_COMPILED: OrderedDict[tuple[Any, ...], tuple[Any, Any, Any, float]] = OrderedDict()
_COMPILED_MAX = 4
_PLUGINS: list[PluginCache] = [PluginCache()]  # the runners' plugins, each loaded once


def clear_compiled() -> None:
    """Drop the in-process caches of compiled episodes and of the plugins they were built
    from."""
    _COMPILED.clear()
    _PLUGINS[0] = PluginCache()


class GroupRunner:
    """Builds (once) and runs the episode of one group.

    With several local devices (GPUs, or CPU devices made with
    ``XLA_FLAGS=--xla_force_host_platform_device_count=N``) the seeds of each call are
    split over them (padded to a multiple of the device count) with a one-axis
    :class:`jax.sharding.Mesh` (axis ``"seeds"``) and a
    :class:`~jax.sharding.NamedSharding` of the keys: XLA partitions the whole episode
    along the seed axis. ``devices`` uses the first ``devices`` local devices only
    (``study.devices``; None: all). With ``planner.shard_rollouts`` the devices split
    each replan's tapes instead (:mod:`riskdr_core.spc.sharding`) and the seeds are not split:
    one axis of parallelism per call, the rollouts'. With ``cells_per_call > 1``
    (jittable backends) several cells of the group run in one call
    (:meth:`~riskdr_core.episode.core.Episode.run_cells`, the last call padded by repeating a
    cell); each cell's ``wall_s`` is then the call's wall time divided by its cells.

    Compiled episodes are kept in a small in-process cache keyed by the group's static key,
    its risk bank, the seed batch size, cells per call and the device count, so calling
    :func:`run_study` again in the same process (a changed float option, ``force=True``)
    does not recompile.
    """

    def __init__(self, group: Group, seeds: list[int], seed_batch: int | None,
                 cells_per_call: int = 1, devices: int | None = None):
        from riskdr_core.experiment import build
        from riskdr_core.spc.sharding import local_devices

        self.group = group
        self.cache = _PLUGINS[0]  # plugins shared by this process's runners, like _COMPILED
        self.seeds = seeds
        self.batch = min(seed_batch or len(seeds), len(seeds))
        self.cpc = max(1, min(cells_per_call, len(group.cells)))
        self.devices = local_devices(devices)
        self.cache_key = (group.key, tuple(build.risk_static_key(r) for r in group.bank),
                          self.batch, self.cpc, len(self.devices))
        self.sharded = False
        self.stacked = False
        self.episode: Any = None
        self.fn: Callable[..., Any] | None = None
        self.compile_s = 0.0
        self._aot = True
        self.task: Any = None
        if self.cache_key in _COMPILED:
            _COMPILED.move_to_end(self.cache_key)
            self.episode, self.fn, self.task, self.sharded, self.stacked = (
                _COMPILED[self.cache_key])

    @property
    def call_size(self) -> int:
        """Seeds per call: the batch, padded to a multiple of the devices when sharded."""
        n = len(self.devices)
        return -(-self.batch // n) * n if self.sharded else self.batch

    def _keys(self, seeds: list[int]) -> Any:
        """Keys of ``seeds`` padded to :attr:`call_size` (repeating the last seed), split
        over the local devices along the seed axis when there are several."""
        import jax

        from riskdr_core.episode.core import seed_keys

        padded = seeds + [seeds[-1]] * (self.call_size - len(seeds))
        keys = seed_keys(padded)
        if self.sharded:
            from jax.sharding import Mesh, NamedSharding, PartitionSpec

            mesh = Mesh(np.array(self.devices), ("seeds",))
            keys = jax.device_put(keys, NamedSharding(mesh, PartitionSpec("seeds")))
        return keys

    def _params(self, planner: Any, cells: list[Cell]) -> Any:
        import jax
        import jax.numpy as jnp

        ps = [cell_planner_params(planner, c, self.group.risk_index[c.id], self.cache)
              for c in cells]
        if not self.stacked:
            return ps[0]
        ps += [ps[-1]] * (self.cpc - len(ps))
        return jax.tree.map(lambda *xs: jnp.stack(xs), *ps)

    def _build(self, cells: list[Cell]) -> None:
        from riskdr_core.experiment import build
        cfg = self.group.cells[0].config
        comps = resolve(cfg, risks=self.group.bank, cache=self.cache)  # the bank, once each
        risks = comps.risks
        t0 = time.perf_counter()
        # a jittable episode is compiled ahead of time; a host or realtime one is a loop
        self.episode = build.build_episode(cfg, risks=risks, comps=comps,
                                           devices=len(self.devices) if comps.backend.jittable
                                           else None)
        self._aot = bool(self.episode.jittable)
        if self._aot:
            # shard_rollouts splits each replan's tapes over the devices: no seed split
            self.sharded = len(self.devices) > 1 and not cfg.planner.shard_rollouts
            self.stacked = self.cpc > 1
            params = self._params(self.episode.planner, cells)
            keys = self._keys(self.seeds[:self.batch])
            import jax

            run = jax.jit(self.episode.run_cells) if self.stacked else self.episode.compiled_run()
            self.fn = run.lower(keys, params).compile()
        else:
            self.fn = self.episode.run
        self.compile_s = time.perf_counter() - t0
        self.task = comps.task
        _COMPILED[self.cache_key] = (self.episode, self.fn, self.task, self.sharded,
                                     self.stacked)
        while len(_COMPILED) > _COMPILED_MAX:
            _COMPILED.popitem(last=False)

    def _split(self) -> str | None:
        """What the devices split: ``"seeds"``, ``"rollouts"`` (planner.shard_rollouts)
        or None (one device)."""
        from riskdr_core.spc.sharding import rollout_mesh

        if self.sharded:
            return "seeds"
        if self.episode is not None and rollout_mesh(self.episode.planner.rollout) is not None:
            return "rollouts"
        return None

    def _used_devices(self) -> list[Any]:
        return list(self.devices) if self._split() else list(self.devices[:1])

    @property
    def cells_per_call(self) -> int:
        """Cells per call: ``cells_per_call`` when stacked, else 1 (known after building)."""
        return self.cpc if self.stacked or self.fn is None else 1

    def run(self, cell: Cell) -> tuple[list[dict[str, Any]], dict[str, np.ndarray],
                                        dict[str, Any]]:
        """Run one cell: (trials, curves, timing)."""
        return self.run_many([cell])[0]

    def run_many(self, cells: list[Cell]
                 ) -> list[tuple[list[dict[str, Any]], dict[str, np.ndarray], dict[str, Any]]]:
        """Run the first cells of ``cells``: all of them in one call per seed batch when
        stacked (at most ``cells_per_call``), else the first one only; returns one
        ``(trials, curves, timing)`` per cell run."""
        import jax

        from riskdr_core.episode import metrics
        compile_s = 0.0
        first = self.fn is None
        if first:
            self._build(cells)
            compile_s = self.compile_s
        # jittable backends compile ahead of time (in compile_s); a host episode compiles
        # its jitted planner functions during its first call, inside the timed wall time
        jit_in_wall = first and not self._aot
        if not self.stacked:
            cells = cells[:1]
        params = self._params(self.episode.planner, cells)
        S, b = len(self.seeds), self.batch
        axis = 1 if self.stacked else 0  # the seed axis of the results
        parts = []
        t0 = time.perf_counter()
        for start in range(0, S, b):
            batch_seeds = self.seeds[start:start + b]
            res = jax.block_until_ready(self.fn(self._keys(batch_seeds), params))
            idx = (slice(None),) * axis + (slice(0, len(batch_seeds)),)
            parts.append(jax.tree.map(lambda x, i=idx: _take(x, i), res))
        wall = (time.perf_counter() - t0) / len(cells)
        result = (parts[0] if len(parts) == 1 else jax.tree.map(
            lambda *xs: np.concatenate(xs, axis=axis) if np.ndim(xs[0]) > axis else xs[0],
            *parts))
        out = []
        for i, cell in enumerate(cells):
            res_i = (jax.tree.map(lambda x, i=i: _take(x, (i,)), result) if self.stacked
                     else result)
            period = cell.config.episode.replan_period
            n = int(np.asarray(res_i.records.cost).shape[1])
            planning_ms = wall * 1e3 / n
            trials = metrics.trial_metrics(res_i, self.task, period, planning_ms)
            for seed, t in zip(self.seeds, trials, strict=True):
                t["seed"] = seed
                t["planning_ms_per_seed"] = planning_ms / S
            curves = {k: np.asarray(v, np.float64)
                      for k, v in metrics.curves(res_i, self.task).items()}
            curves["time"] = np.arange(n) * period
            timing = {"wall_s": wall, "compile_s": compile_s if i == 0 else 0.0,
                      "includes_jit": jit_in_wall,
                      "num_replans": n, "num_seeds": S, "seed_batch": b,
                      "seeds_per_call": self.call_size,
                      "cells_per_call": self.cpc if self.stacked else 1,
                      "planning_ms": planning_ms, "planning_ms_per_seed": planning_ms / S,
                      "devices": [str(d) for d in self._used_devices()],
                      "split": self._split()}
            out.append((trials, curves, timing))
        return out
