"""Where a MuJoCo Warp rollout's time goes: kernel GPU time of one planner rollout.

Usage::

    python benchmarks/warp_profile.py [-K 128] [-R 16] [--repeats 20] [--top 25]
                                      [--streams N] [--opt KEY=VALUE ...]
                                      [--no-prune] [--no-fused-solver]
                                      [--no-fused-tail] [--no-fused-velocity]
                                      [--no-fused-position]
                                      [--task NAME]
    python benchmarks/warp_profile.py -R 16 --iterations-sweep 3,4,5,6
    python benchmarks/warp_profile.py -R 16 --compare-solvers
    python benchmarks/warp_profile.py -R 16 --compare-tail
    python benchmarks/warp_profile.py -R 16 --compare-lanes [--solver-lanes 32]
    python benchmarks/warp_profile.py -K 8 -R 2 --count-launches [--task NAME]

The rollout is the one ``riskdr bench --backend warp`` times as its floor: ``K·R`` worlds
(Push-T unless ``--task`` names another registered task; seed 1's state and domains, the
first replan's tapes) × ``H = 50`` steps. Prints
one JSON object with

* ``graph_ms``: median wall time of one rollout replayed from its CUDA graph;
* ``uncaptured_ms``: the same steps launched one by one (no graph);
* ``ffi_ms``: the whole FFI call from JAX (``jax.jit`` of the engine on inputs already
  laid out per world: staging copies, the Python callback and the replay);
  ``ffi_ms - graph_ms`` is the cost of the call around the graph;
* ``graph_event_ms`` / ``ffi_graph_event_ms`` / ``graph_event_ms_after_ffi`` (CUDA): the
  replay's GPU time between CUDA events, alone before any FFI call, inside the FFI call,
  and alone again after the FFI calls (on the H100 it is ~0.9 ms slower once ~20 Warp
  FFI calls of any kind have run, not after one: docs/performance.md);
  ``ffi_tail_ms``: GPU time from the replay's end inside the call to an event recorded
  once ``block_until_ready`` returns;
* ``kernel_gpu_ms``: the sum of the kernel times of one uncaptured rollout (Warp's activity
  timing, CUDA only) and ``launches``: how many kernels it launched;
* ``top``: the ``--top`` kernels by total GPU time (name, launches, ms);
* ``graph_nodes``: the captured graph's nodes by kind (kernels, ``MEM_ALLOC``,
  ``MEM_FREE``, ``MEMSET``, ...; the outer graph, not the solver loop's body).

``--no-prune`` launches every kernel (the backend's ``prune = false``); ``--solver-lanes N``
gives the fused solver ``N`` threads per world (``fused_solver_lanes``; default ``auto``)
and ``--compare-lanes`` prints the rollout's states with them against one lane per world;
``--no-fused-solver``
runs MuJoCo Warp's own constraint solver (``fused_solver = false``); ``--no-fused-tail``
MuJoCo Warp's own integration after the solver (``fused_tail = false``);
``--no-fused-velocity`` MuJoCo Warp's own velocity, actuation and smooth-acceleration
stages (``fused_velocity = false``); ``--no-fused-position`` MuJoCo Warp's own position
stage (``fused_position = false``); ``--no-fused-contact`` MuJoCo Warp's own three
contact-row kernels (``fused_contact = false``). Comparing ``graph_ms`` with and without
``--no-fused-tail --no-fused-velocity --no-fused-position`` on one warm GPU measures what
the fused stages save.

``graph_ms`` far above ``kernel_gpu_ms`` means the rollout is bound by launch latency and
gaps between kernels (fewer kernels help); close to it, by the kernels' work (fewer
solver iterations, fewer constraint rows help). ``--opt`` overrides the rollouts' MuJoCo
Warp ``Model.opt`` (the backend's ``opt`` config), e.g. ``--opt graph_conditional=false``;
``--streams N`` splits the worlds into ``N`` groups replayed concurrently (the backend's
``streams`` config).

``--iterations-sweep CAPS`` instead prints one JSON object per Newton iteration cap (same
worlds and tapes, uncaptured, CPU or GPU): ``sum_max_niter`` (the per-step maximum of
MuJoCo Warp's ``solver_niter`` over all worlds, summed over the steps: what a
graph-conditional solver loop launches; ``sum_max_niter_per_group``: the same per world
group of ``--streams``), ``mean_niter`` (per world and step) and
``max_pos_err_m`` / ``max_yaw_err`` (worst final slide-joint position / hinge angle
error, e.g. Push-T's block and pusher positions / block yaw, against a 50-iteration
solve at tolerance 1e-12).

``--compare-solvers`` instead prints one JSON object: the same rollout (uncaptured) with the
fused constraint solver and with MuJoCo Warp's own, ``max_abs_dqpos`` / ``max_abs_dqvel``
(over all worlds and steps), ``max_final_pos_err_m`` and both solvers' iteration counts.
``--compare-tail`` does the same for the fused integration tail against MuJoCo Warp's
integration (``max_abs_dqpos``, ``max_abs_dqvel``).

``--count-launches`` (CPU or GPU) instead prints one JSON object per engine setting
(MuJoCo Warp's own path; pruning; + the fused solver; + the fused tail; + the fused
velocity stage; + the fused position stage; + the fused contact rows; + the scratch arrays
and the counts reset by the position stage, the default): the kernel launches of one
``mujoco_warp`` step that do work (``launches_per_step``; Warp skips zero-size launches,
which make no graph node), its memsets, copies and allocations (``memsets_per_step``,
``copies_per_step``, ``allocations_per_step``), and the launches by MuJoCo Warp module.
Each launch, memset and copy is one node of the captured graph, each allocation two
(``MEM_ALLOC``, ``MEM_FREE``).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import tempfile
import time

import numpy as np

from riskdr_core.experiment.config import parse_value
from riskdr_core.tools import bench


def _ffi_call(engine: object, b: object) -> tuple[object, list]:
    """The engine's jitted JAX FFI call and ``b``'s inputs as JAX device arrays."""
    import jax

    args = [jax.device_put(a.numpy()) for a in (b.theta, b.qpos0, b.qvel0, b.ctrl)]
    return jax.jit(engine.__call__), args


def _ffi_ms(engine: object, b: object, repeats: int) -> float:
    """Median ms of the engine's JAX FFI call on ``b``'s inputs, as device arrays."""
    import jax

    call, args = _ffi_call(engine, b)
    jax.block_until_ready(call(*args))
    jax.block_until_ready(call(*args))
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(call(*args))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts) * 1e3)


def _event_ms(launch: object, device: object, repeats: int) -> float:
    """Median GPU time (CUDA events around it on the current stream) of ``launch()``."""
    import warp as wp

    stream = wp.get_stream(device)
    e0, e1 = wp.Event(device, enable_timing=True), wp.Event(device, enable_timing=True)
    out = []
    for _ in range(repeats):
        wp.synchronize_device(device)
        stream.record_event(e0)
        launch()
        stream.record_event(e1)
        wp.synchronize_device(device)
        out.append(wp.get_event_elapsed_time(e0, e1))
    return float(np.median(out))


def _ffi_events(engine: object, b: object, device: object, repeats: int) -> dict:
    """Inside the engine's jitted FFI call: the replay's GPU time (events around
    ``engine.run`` on JAX's stream) and the GPU time from the replay's end to an event
    recorded right after ``block_until_ready`` returns (the call's tail: output copies,
    XLA's completion and the host noticing it)."""
    import jax
    import warp as wp

    call, args = _ffi_call(engine, b)
    run, marks = engine.run, []

    def timed_run(buffers: object) -> None:
        stream = wp.get_stream(device)
        ea, eb = (wp.Event(device, enable_timing=True) for _ in range(2))
        stream.record_event(ea)
        run(buffers)
        stream.record_event(eb)
        marks.append((ea, eb))

    engine.run = timed_run  # instance attribute: the FFI callback calls engine.run(b)
    try:
        jax.block_until_ready(call(*args))
        here = wp.get_stream(device)
        span, tail = [], []
        for _ in range(repeats):
            jax.block_until_ready(call(*args))
            ec = wp.Event(device, enable_timing=True)
            here.record_event(ec)
            wp.synchronize_device(device)
            ea, eb = marks[-1]
            span.append(wp.get_event_elapsed_time(ea, eb))
            tail.append(wp.get_event_elapsed_time(eb, ec))
    finally:
        del engine.run
    return {"ffi_graph_event_ms": float(np.median(span)),
            "ffi_tail_ms": float(np.median(tail))}


def _graph_nodes(graph: object, keep: str | None = None) -> dict[str, int]:
    """The nodes of the outer captured graph by kind (kernel names without their hash);
    ``keep``: also write the graph's Graphviz file there."""
    import shutil

    import warp as wp

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "graph.dot")
        wp.capture_debug_dot_print(graph, path, verbose=False)
        with open(path) as f:
            text = f.read()
        if keep:
            shutil.copy(path, keep)
    kinds: collections.Counter[str] = collections.Counter()
    nodes = re.findall(r'"graph_(\d+)_node_\d+"\[[^\]]*label="\d+\n([^\n"]*)', text)
    outer = nodes[0][0] if nodes else None  # the first cluster; a solver loop's body nests
    for graph_id, label in nodes:
        if graph_id == outer:
            kinds[re.sub(r"_[0-9a-f]{8}$", "", label.split("_cuda_kernel")[0])] += 1
    return {"total": sum(kinds.values()), **dict(kinds.most_common())}


def _fresh(engine: object, b: object, W: int, H: int, device: object) -> object:
    """New buffers (own models and data) with ``b``'s inputs."""
    s = engine._allocate(W, H, device)
    for a, src in ((s.theta, b.theta), (s.qpos0, b.qpos0), (s.qvel0, b.qvel0),
                   (s.ctrl, b.ctrl)):
        a.assign(src)
    return s


def _steps_niter(engine: object, s: object, W: int, H: int) -> np.ndarray:
    """Run one uncaptured rollout on ``s``; ``solver_niter`` of every step, ``(H, W)``."""
    niter = np.zeros((H, W), np.int64)

    def record(t: int, g: object) -> None:
        niter[t, g.rows] = g.data.solver_niter.numpy()

    engine._steps(s, after_step=record)
    return niter


def _joint_qpos(engine: object, kind: str) -> list[int]:
    """The qpos indices of the model's ``kind`` ("SLIDE": metres, "HINGE": radians) joints."""
    import mujoco

    m = engine.mj_model
    t = getattr(mujoco.mjtJoint, f"mjJNT_{kind}")
    return [int(m.jnt_qposadr[j]) for j in range(m.njnt) if m.jnt_type[j] == t]


def _slide_qpos(engine: object) -> list[int]:
    return _joint_qpos(engine, "SLIDE")


def _fused_and_not(engine: object, b: object, W: int, H: int, device: object,
                   unfuse: object, niter: bool = False) -> dict[bool, tuple]:
    """``{fused: (niter or None, out_q, out_v)}`` of one rollout with the fused part on
    and one with ``unfuse(group)`` applied to every group (MuJoCo Warp's kernels)."""
    runs = {}
    for fused in (True, False):
        s = _fresh(engine, b, W, H, device)
        if not fused:
            for g in s.groups:
                unfuse(g)
        n = _steps_niter(engine, s, W, H) if niter else engine._steps(s)
        runs[fused] = n, s.out_q.numpy(), s.out_v.numpy()
    return runs


def _unfuse_solver(g: object) -> None:
    g.solve = g.velocity = None  # the fused velocity stage runs only with the fused solver


def _unfuse_tail(g: object) -> None:
    g.tail = None


def _compare_solvers(engine: object, b: object, W: int, H: int, device: object) -> None:
    """One JSON row: the rollout with the fused solver against MuJoCo Warp's solver."""
    if engine.fused_solver_reason is not None:
        raise SystemExit(f"the fused solver is off: {engine.fused_solver_reason}")
    runs = _fused_and_not(engine, b, W, H, device, _unfuse_solver, niter=True)
    (n1, q1, v1), (n0, q0, v0) = runs[True], runs[False]
    print(json.dumps({"worlds": W, "steps": H,
                      "max_abs_dqpos": float(np.abs(q1 - q0).max()),
                      "max_abs_dqvel": float(np.abs(v1 - v0).max()),
                      "max_final_pos_err_m": float(np.abs(q1[:, -1] - q0[:, -1])[
                          :, _slide_qpos(engine)].max()),
                      "sum_max_niter_fused": int(n1.max(axis=1).sum()),
                      "sum_max_niter_mujoco_warp": int(n0.max(axis=1).sum()),
                      "mean_niter_fused": round(float(n1.mean()), 3),
                      "mean_niter_mujoco_warp": round(float(n0.mean()), 3),
                      "worlds_steps_niter_differ": round(float((n1 != n0).mean()), 4)}),
          flush=True)


def _compare_tail(engine: object, b: object, W: int, H: int, device: object) -> None:
    """One JSON row: the rollout with the fused integration tail against MuJoCo Warp's."""
    if engine.fused_tail_reason is not None:
        raise SystemExit(f"the fused tail is off: {engine.fused_tail_reason}")
    runs = _fused_and_not(engine, b, W, H, device, _unfuse_tail)
    (_, q1, v1), (_, q0, v0) = runs[True], runs[False]
    print(json.dumps({"worlds": W, "steps": H,
                      "max_abs_dqpos": float(np.abs(q1 - q0).max()),
                      "max_abs_dqvel": float(np.abs(v1 - v0).max()),
                      "max_abs_qvel": float(np.abs(v0).max())}), flush=True)


def _one_lane(g: object) -> None:
    """One thread per world in the fused solver, one per contact in the contact rows."""
    g.solve.lanes = 1
    if g.contact is not None:
        g.contact.lanes = 1


def _compare_lanes(engine: object, b: object, W: int, H: int, device: object) -> None:
    """One JSON row: the rollout with the fused solver's and contact rows' lanes against
    one lane per world and contact (the same method, its sums over rows in another
    order; the contact rows are the same)."""
    if engine.fused_solver_reason is not None:
        raise SystemExit(f"the fused solver is off: {engine.fused_solver_reason}")
    lanes = b.groups[0].solve.lanes
    contact_lanes = b.groups[0].contact.lanes if b.groups[0].contact is not None else None
    runs = _fused_and_not(engine, b, W, H, device, _one_lane, niter=True)
    (n1, q1, v1), (n0, q0, v0) = runs[True], runs[False]
    print(json.dumps({"worlds": W, "steps": H, "lanes": lanes, "contact_lanes": contact_lanes,
                      "max_abs_dqpos": float(np.abs(q1 - q0).max()),
                      "max_abs_dqvel": float(np.abs(v1 - v0).max()),
                      "max_final_pos_err_m": float(np.abs(q1[:, -1] - q0[:, -1])[
                          :, _slide_qpos(engine)].max()),
                      "mean_niter_lanes": round(float(n1.mean()), 3),
                      "mean_niter_one_lane": round(float(n0.mean()), 3),
                      "worlds_steps_niter_differ": round(float((n1 != n0).mean()), 4)}),
          flush=True)


def _count_step(engine: object, g: object, device: object) -> tuple[dict, dict]:
    """Launches that do work, memsets and copies of one ``mujoco_warp`` step of group
    ``g`` under the engine's filter (which wraps the counters), and launches by module."""
    import mujoco_warp as mjw
    import warp as wp
    from riskdr_backends.warp_engine import _LaunchFilter

    counts = {"launch": 0, "memset": 0, "copy": 0, "alloc": 0}
    by_module: collections.Counter[str] = collections.Counter()
    launch, tiled, zero, copy = wp.launch, wp.launch_tiled, wp.array.zero_, wp.copy
    empty = wp.empty

    def count(kernel: object, args: tuple, kwargs: dict) -> None:
        dim = kwargs.get("dim", args[0] if args else 0)
        if int(np.prod(dim)) > 0:
            counts["launch"] += 1
            by_module[getattr(getattr(kernel, "func", None), "__module__", "?")] += 1

    def counted_launch(kernel: object, *args: object, **kwargs: object) -> object:
        count(kernel, args, kwargs)
        return launch(kernel, *args, **kwargs)

    def counted_tiled(kernel: object, *args: object, **kwargs: object) -> object:
        count(kernel, args, kwargs)  # wp.launch_tiled does not go through wp.launch
        return tiled(kernel, *args, **kwargs)

    def counted_zero(array: object) -> object:
        counts["memset"] += array.size > 0  # Warp makes no node of an empty memset
        return zero(array)

    def counted_copy(*args: object, **kwargs: object) -> object:
        counts["copy"] += 1
        return copy(*args, **kwargs)

    def counted_empty(*args: object, **kwargs: object) -> object:
        counts["alloc"] += 1  # wp.zeros and wp.full allocate through it too
        return empty(*args, **kwargs)

    wp.launch, wp.launch_tiled = counted_launch, counted_tiled
    wp.array.zero_, wp.copy = counted_zero, counted_copy
    pruned = engine.pruned | g.pruned
    wp.empty = counted_empty  # before the filter, whose stand-in for efc_nnz wraps it
    try:
        with wp.ScopedDevice(device), _LaunchFilter(pruned, g.zeroed | g.resets, g.solve,
                                                    g.tail, g.velocity, g.position,
                                                    g.contact, g.scratch):
            mjw.step(g.model, g.data)
    finally:
        wp.launch, wp.launch_tiled, wp.array.zero_, wp.copy = launch, tiled, zero, copy
        wp.empty = empty
    return counts, {k.removeprefix("mujoco_warp._src."): v
                    for k, v in by_module.most_common()}


def _count_launches(engine: object, b: object, W: int, H: int, device: object) -> None:
    """One JSON row per engine setting: real launches, memsets and copies per step."""
    settings = [("mujoco_warp", False, False, False, False, False, False, False),
                ("prune", True, False, False, False, False, False, False),
                ("prune+fused_solver", True, True, False, False, False, False, False),
                ("prune+fused_solver+fused_tail", True, True, True, False, False, False,
                 False),
                ("prune+fused_solver+fused_tail+fused_velocity", True, True, True, True,
                 False, False, False),
                ("+fused_position", True, True, True, True, True, False, False),
                ("+fused_contact", True, True, True, True, True, True, False),
                ("the default (+scratch arrays, counts reset by the position stage)", True,
                 True, True, True, True, True, True)]
    pruned = engine.pruned
    for name, prune, solver, tail, velocity, position, contact, scratch in settings:
        s = _fresh(engine, b, W, H, device)
        g = s.groups[0]
        if ((solver and g.solve is None) or (tail and g.tail is None)
                or (velocity and g.velocity is None) or (position and g.position is None)
                or (contact and g.contact is None)):
            print(json.dumps({"setting": name, "skipped": engine.fused_solver_reason
                              or engine.fused_tail_reason or engine.fused_velocity_reason
                              or engine.fused_position_reason
                              or engine.fused_contact_reason}), flush=True)
            continue
        if not contact:
            g.contact = None
        if not prune:
            engine.pruned, g.zeroed = frozenset(), frozenset()
        if not solver:
            g.solve = None
        if not tail:
            g.tail = None
        if not velocity:
            g.velocity = None
        if not position:
            g.position = None
        if not scratch:  # MuJoCo Warp's own allocations and count resets
            g.scratch, g.resets = None, frozenset()
            if g.position is not None:
                g.position.resets = False
        try:
            counts, by_module = _count_step(engine, g, device)
        finally:
            engine.pruned = pruned
        print(json.dumps({"setting": name, "worlds": W, "launches_per_step": counts["launch"],
                          "allocations_per_step": counts["alloc"],
                          "memsets_per_step": counts["memset"],
                          "copies_per_step": counts["copy"], "by_module": by_module}),
              flush=True)


def _iterations_sweep(engine: object, b: object, W: int, H: int, device: object,
                      caps: list[int]) -> None:
    """One JSON row per iteration cap: solver iterations launched and the states' error."""
    def rollout(iterations: int, tolerance: float | None = None) -> tuple:
        s = _fresh(engine, b, W, H, device)
        for g in s.groups:
            g.model.opt.iterations = iterations
            if tolerance is not None:
                g.model.opt.tolerance.fill_(tolerance)
        return _steps_niter(engine, s, W, H), s.out_q.numpy(), [g.rows for g in s.groups]

    _, ref_q, _ = rollout(50, 1e-12)
    for cap in caps:
        niter, q, groups = rollout(cap)
        err = np.abs(q[:, -1] - ref_q[:, -1])  # final states (W, nq)
        print(json.dumps({"worlds": W, "steps": H, "iterations": cap,
                          "sum_max_niter": int(niter.max(axis=1).sum()),
                          "sum_max_niter_per_group": [int(niter[:, rows].max(axis=1).sum())
                                                      for rows in groups],
                          "mean_niter": round(float(niter.mean()), 3),
                          "max_pos_err_m": float(err[:, _slide_qpos(engine)].max()),
                          "max_yaw_err": float(err[:, _joint_qpos(engine, "HINGE")].max())}),
              flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-K", "--samples", type=int, default=128)
    ap.add_argument("-R", "--domains", type=int, default=16)
    ap.add_argument("--horizon", type=float, default=0.5)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--streams", type=int, default=1)
    ap.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--no-prune", action="store_true", help="backend config prune = false")
    ap.add_argument("--no-fused-solver", action="store_true",
                    help="backend config fused_solver = false (MuJoCo Warp's own solver)")
    ap.add_argument("--no-fused-tail", action="store_true",
                    help="backend config fused_tail = false (MuJoCo Warp's own integration)")
    ap.add_argument("--no-fused-velocity", action="store_true",
                    help="backend config fused_velocity = false (MuJoCo Warp's own stages)")
    ap.add_argument("--no-fused-position", action="store_true",
                    help="backend config fused_position = false (MuJoCo Warp's own stage)")
    ap.add_argument("--no-fused-contact", action="store_true",
                    help="backend config fused_contact = false (MuJoCo Warp's own contact rows)")
    ap.add_argument("--solver-lanes", default="auto", metavar="N[,N...]",
                    help="backend config fused_solver_lanes (1, 2, 4, 8, 16, 32 or auto); "
                         "several: one row each, in one process")
    ap.add_argument("--contact-lanes", default="auto", metavar="N",
                    help="backend config fused_contact_lanes (1, 2, 4, 8, 16 or auto)")
    ap.add_argument("--compare-lanes", action="store_true",
                    help="one JSON row: the rollout with --solver-lanes against one lane")
    ap.add_argument("--task", default="pusht", help="a registered task (default pusht)")
    ap.add_argument("--graph-dot", default=None, metavar="PATH",
                    help="also write the captured graph as Graphviz (CUDA)")
    ap.add_argument("--compare-solvers", action="store_true",
                    help="the rollout's states with the fused solver against MuJoCo Warp's")
    ap.add_argument("--compare-tail", action="store_true",
                    help="the rollout's states with the fused tail against MuJoCo Warp's")
    ap.add_argument("--count-launches", action="store_true",
                    help="launches, memsets and copies per step, per engine setting")
    ap.add_argument("--iterations-sweep", default=None, metavar="CAPS",
                    help="comma-separated Newton iteration caps, e.g. 3,4,5,6")
    args = ap.parse_args()
    opt = {k: parse_value(v) for k, _, v in (o.partition("=") for o in args.opt)}

    import warp as wp
    from riskdr_backends.warp_auto import solver_lanes

    K, R = args.samples, max(args.domains, 1)
    w = bench.workload("warp", K, args.domains, args.horizon, 6,
                        {"opt": opt, "streams": args.streams, "prune": not args.no_prune,
                         "fused_solver": not args.no_fused_solver,
                         "fused_solver_lanes": parse_value(
                             args.solver_lanes.split(",")[0]),
                         "fused_contact": not args.no_fused_contact,
                         "fused_contact_lanes": parse_value(args.contact_lanes),
                         "fused_tail": not args.no_fused_tail,
                         "fused_velocity": not args.no_fused_velocity,
                         "fused_position": not args.no_fused_position}, 1, task=args.task)
    planner = w["planner"]
    engine = planner.rollout.handle
    models = np.asarray(planner.rollout.prepare(w["theta"]))  # (R, P)
    state = planner.init(w["params"])
    keys = bench.call_keys(w["key"], 1)
    u = np.asarray(bench.replan_tapes(planner, state, w["params"], keys)[0],
                   np.float32)  # (K, H, nu)
    H = u.shape[1]
    W = K * R  # world k·R + r: tape k in domain r
    device = wp.get_device("cuda:0" if wp.is_cuda_available() else "cpu")
    b = engine.buffers(W, H, device)
    b.theta.assign(np.tile(models, (K, 1)).astype(np.float32))
    b.qpos0.assign(np.broadcast_to(np.asarray(w["qpos"], np.float32), (W, b.qpos0.shape[1])))
    b.qvel0.assign(np.broadcast_to(np.asarray(w["qvel"], np.float32), (W, b.qvel0.shape[1])))
    b.ctrl.assign(np.repeat(u, R, axis=0))

    if args.compare_solvers:
        _compare_solvers(engine, b, W, H, device)
        return
    if args.compare_tail:
        _compare_tail(engine, b, W, H, device)
        return
    if args.compare_lanes:
        _compare_lanes(engine, b, W, H, device)
        return
    if args.count_launches:
        _count_launches(engine, b, W, H, device)
        return
    if args.iterations_sweep:
        caps = [int(c) for c in args.iterations_sweep.split(",")]
        _iterations_sweep(engine, b, W, H, device, caps)
        return

    lanes = [parse_value(n) for n in args.solver_lanes.split(",")]
    for n in lanes:
        if len(lanes) > 1:  # this setting on the rollout's groups, its graph captured anew
            for g in b.groups:
                if g.solve is not None:
                    g.solve.lanes = solver_lanes(n, engine.mj_model.nv, engine.njmax, W,
                                                 device.is_cpu)
                g.graph = None
            b.graph = None
        _profile(args, engine, b, W, H, device, opt)


def _profile(args: argparse.Namespace, engine: object, b: object, W: int, H: int,
             device: object, opt: dict) -> None:
    """Print one JSON row: the rollout on ``b`` timed (graph, uncaptured, FFI) and, on
    CUDA, its kernels' GPU time."""
    import warp as wp

    def timed(fn: object, n: int) -> float:
        ts = []
        for _ in range(n):
            wp.synchronize_device(device)
            t0 = time.perf_counter()
            fn()
            wp.synchronize_device(device)
            ts.append(time.perf_counter() - t0)
        return float(np.median(ts) * 1e3)

    engine.run(b)  # loads kernels (and captures the graph on CUDA)
    engine.run(b)
    row: dict[str, object] = {"worlds": W, "steps": H, "opt": opt, "device": str(device),
                              "streams": len(b.groups), "graph": bool(b.graph),
                              "prune": not args.no_prune,
                              "fused_solver": engine.fused_solver_reason is None,
                              "solver_lanes": [g.solve.lanes if g.solve is not None
                                               else None for g in b.groups],
                              "fused_contact": engine.fused_contact_reason is None,
                              "fused_tail": engine.fused_tail_reason is None,
                              "fused_velocity": engine.fused_velocity_reason is None,
                              "fused_position": engine.fused_position_reason is None,
                              "task": args.task}
    row["graph_ms"] = timed(lambda: engine.run(b), args.repeats) if b.graph else None
    replay = b.graph and device.is_cuda
    if replay:  # before any FFI call: see graph_event_ms_after_ffi
        row["graph_event_ms"] = _event_ms(lambda: engine.run(b), device, args.repeats)
    row["uncaptured_ms"] = timed(lambda: engine._steps(b), max(3, args.repeats // 4))
    row["ffi_ms"] = _ffi_ms(engine, b, args.repeats)
    if replay:
        row.update(_ffi_events(engine, b, device, args.repeats))
        row["graph_event_ms_after_ffi"] = _event_ms(lambda: engine.run(b), device,
                                                    args.repeats)
    if device.is_cuda:
        wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
        engine._steps(b)
        results = wp.timing_end()
        per = collections.defaultdict(lambda: [0, 0.0])
        for r in results:
            per[r.name][0] += 1
            per[r.name][1] += r.elapsed
        row["kernel_gpu_ms"] = sum(v[1] for v in per.values())
        row["launches"] = sum(v[0] for v in per.values())
        top = sorted(per.items(), key=lambda kv: -kv[1][1])[:args.top]
        row["top"] = [[name[:80], n, round(ms, 4)] for name, (n, ms) in top]
        row["launches_per_kernel"] = {name[:80]: n for name, (n, _) in
                                      sorted(per.items(), key=lambda kv: -kv[1][0])}
        if b.graph:
            row["graph_nodes"] = _graph_nodes(b.groups[0].graph, args.graph_dot)
    else:
        row["kernel_gpu_ms"] = row["launches"] = None
        row["top"] = "kernel timing needs CUDA"
    print(json.dumps(row), flush=True)



if __name__ == "__main__":
    main()
