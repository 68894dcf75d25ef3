"""The ``mujoco`` backend: native MuJoCo (C, float64) on CPU threads via ``mujoco.rollout``.

Each planner rollout runs all ``K × R`` (tape, domain) pairs in one ``mujoco.rollout`` call
on a persistent thread pool, with one ``MjModel`` per domain (θ applied by
:func:`riskdr_core.apply_theta`) and one reusable ``MjData`` per thread. The
costs are evaluated afterwards from the returned states by the task's (jnp) cost functions,
``vmap``-ed and jitted once per batch size, with exactly the semantics of
:mod:`riskdr_core.spc.rollout` (running cost on ``x_0 .. x_{H-1}``, terminal on ``x_H``).

Rollouts that diverge (MuJoCo resets the data and warns; ``mujoco.rollout`` then stops
advancing time) get NaN costs from the first bad step on, like MJX's NaNs, so the planner
ranks them last.

The rollout's stepper is a :class:`HostRun` (a :class:`riskdr_core.HostStepper`): besides
the protocol's ``run(models, qpos, qvel, controls, task_params)`` it offers
:meth:`HostRun.run_many`, which rolls out several seeds' batches in one call (used by the
host episode), and :meth:`HostRun.physics`, the bare physics of one call without costs (the
benchmark's floor); :meth:`riskdr_core.Rollout.host` puts them in the rollout's record.
"""

from __future__ import annotations

import copy
import os
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from pydantic import Field, field_validator

from riskdr_core import (
    Backend,
    PluginConfig,
    Rollout,
    apply_theta,
    costs_from_states,
    plugin,
)

DEFAULT_CHUNK = 2  # rollouts per thread-pool task
THREADS_PER_CORE = 4
"""``nthread`` may ask for at most this many threads per usable CPU core
(:func:`max_nthread`): past the cores, threads add no speed, only memory (each has its own
``MjData`` and stack: ``nthread=10000`` took 5.2 GB and 22 s for a 0.1 s episode, and
``nthread=100000`` ran into the machine's process limit)."""


def default_nthread() -> int:
    """Threads used when the config leaves ``nthread`` unset: ``os.cpu_count()``."""
    return max(1, os.cpu_count() or 1)


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask, else ``os.cpu_count()``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no sched_getaffinity (macOS, Windows)
        return max(1, os.cpu_count() or 1)


def max_nthread() -> int:
    """The most rollout threads ``nthread`` may ask for: ``THREADS_PER_CORE`` × the usable
    cores (:func:`usable_cores`), and never fewer than the default (:func:`default_nthread`)."""
    return max(THREADS_PER_CORE * usable_cores(), default_nthread())


def check_nthread(nthread: int, name: str = "nthread") -> int:
    """``nthread`` if it is within ``0 .. max_nthread()``; else a ``ValueError`` that starts
    with ``name`` (``""``: none, where the caller names the option) and names the bound."""
    lead = f"{name} " if name else ""
    if nthread < 0:
        raise ValueError(f"{lead}must be >= 0, got {nthread}")
    bound = max_nthread()
    if nthread > bound:
        raise ValueError(f"{lead}must be at most {bound} ({THREADS_PER_CORE} x the "
                         f"{usable_cores()} CPU core(s) this process may use), got {nthread}: "
                         "more threads than cores add memory, not speed (leave it unset for "
                         "one thread per core)")
    return nthread


@dataclass(frozen=True, eq=False)
class HostModels:
    """``R`` native models, one per domain (what :meth:`HostRun.prepare` returns)."""

    models: tuple[Any, ...]

    @property
    def num_domains(self) -> int:
        return len(self.models)


def make_mjmodels(mj_model: Any, theta: Mapping[str, Any]) -> HostModels:
    """``R`` copies of ``mj_model`` with each domain of ``theta`` (``(R, ...)``) applied."""
    arrays = {k: np.asarray(v, dtype=np.float64) for k, v in theta.items()}
    sizes = {a.shape[0] for a in arrays.values()}
    if len(sizes) != 1:
        raise ValueError(f"theta fields disagree on the number of domains: {sizes}")
    R = sizes.pop()
    models = []
    for r in range(R):
        m = copy.copy(mj_model)  # mj_copyModel: independent arrays
        apply_theta(m, {k: a[r] for k, a in arrays.items()})
        models.append(m)
    return HostModels(tuple(models))


class HostRun:
    """The ``mujoco`` backend's ``run``: one ``mujoco.rollout`` call per batch of rollouts.

    Rows of a call are ordered ``(seed, domain, tape)`` (tape fastest), so that threads that
    take consecutive chunks mostly share one model.
    """

    def __init__(self, task: Any, mj_model: Any, nthread: int | None = None,
                 chunk_size: int | None = None):
        import mujoco
        from mujoco import rollout as mj_rollout

        self.task = task
        self.mj_model = mj_model
        self.nthread = default_nthread() if nthread is None else check_nthread(int(nthread))
        # Small chunks let idle threads take over the work of a descheduled one: on a
        # shared 2-core CPU mujoco.rollout's default (B / (10 nthread) rollouts per task)
        # was up to 2x slower at R = 32 (docs/performance.md); on an idle one it made no
        # difference.
        self.chunk_size = DEFAULT_CHUNK if chunk_size is None else int(chunk_size)
        self.nq, self.nv = int(mj_model.nq), int(mj_model.nv)
        self.dt = float(mj_model.opt.timestep)
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
        self.nstate = int(mujoco.mj_stateSize(mj_model, self._spec))
        self._pool = mj_rollout.Rollout(nthread=self.nthread)
        self._datas = [mujoco.MjData(mj_model) for _ in range(max(1, self.nthread))]
        self._lock = threading.Lock()  # one rollout call at a time per pool / MjData set
        self._buffers: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._model_lists: dict[tuple[int, ...], tuple[list[Any], tuple[Any, ...]]] = {}
        self._costs = jax.jit(self.cost_fn)

    # ------------------------------------------------------------------ models
    def prepare(self, theta: Mapping[str, Any]) -> HostModels:
        """``R`` domain models (host-side copies; do this once per episode)."""
        return make_mjmodels(self.mj_model, theta)

    def _model_list(self, groups: Sequence[HostModels], K: int) -> list[Any]:
        key = (K, *(id(g) for g in groups))
        hit = self._model_lists.get(key)
        if hit is not None and all(a is b for a, b in zip(hit[1], groups, strict=True)):
            return hit[0]
        rows: list[Any] = []
        for g in groups:
            for m in g.models:
                rows.extend([m] * K)
        if len(self._model_lists) > 8:
            self._model_lists.clear()
        self._model_lists[key] = (rows, tuple(groups))  # keeps the groups alive: ids stay valid
        return rows

    def _buffer(self, B: int, H: int) -> tuple[np.ndarray, np.ndarray]:
        key = (B, H)
        buf = self._buffers.get(key)
        if buf is None:
            if len(self._buffers) > 8:
                self._buffers.clear()
            buf = (np.empty((B, H, self.nstate)), np.empty((B, H, 0)))
            self._buffers[key] = buf
        return buf

    # ------------------------------------------------------------------ physics
    def physics(self, groups: Sequence[HostModels], init: np.ndarray, controls: np.ndarray
                ) -> np.ndarray:
        """Bare physics: rows ``(S·R·K)`` of states after each step, ``(B, H, nstate)``.

        ``init`` is ``(S, nstate)`` (one initial state per group), ``controls`` is
        ``(S, K, H, nu)`` float64 (each tape is rolled out in every domain of its group).
        The returned array is a reused buffer: copy it to keep it past the next call.
        """
        S, K, H, nu = controls.shape
        rows = self._model_list(groups, K)
        R = groups[0].num_domains
        if any(g.num_domains != R for g in groups):
            raise ValueError("every group needs the same number of domains")
        B = S * R * K
        ctrl = np.ascontiguousarray(np.broadcast_to(
            controls[:, None], (S, R, K, H, nu)).reshape(B, H, nu), dtype=np.float64)
        x0 = np.ascontiguousarray(np.broadcast_to(
            np.asarray(init, np.float64)[:, None], (S, R * K, self.nstate)).reshape(
                B, self.nstate))
        state, sens = self._buffer(B, H)
        with self._lock:
            datas = self._datas if self.nthread > 0 else self._datas[:1]
            self._pool.rollout(rows, datas, x0, ctrl, skip_checks=True, nstep=H,
                               state=state, sensordata=sens, chunk_size=self.chunk_size)
        return state

    # ------------------------------------------------------------------ costs
    def states(self, groups: Sequence[HostModels], qpos: Any, qvel: Any, controls: Any
               ) -> tuple[np.ndarray, np.ndarray]:
        """Roll out and return ``(traj, ok)`` for :meth:`cost_fn`.

        ``traj (B, H, nq + nv)`` float32 holds the states ``x_1 .. x_H`` of each row
        (rows ordered seed, domain, tape), ``ok (B, H)`` whether each state is valid
        (``False`` from a divergence on: ``mujoco.rollout`` stops advancing time there).
        """
        qpos = np.asarray(qpos, np.float64).reshape(len(groups), self.nq)
        qvel = np.asarray(qvel, np.float64).reshape(len(groups), self.nv)
        ctrl = np.asarray(controls, np.float64)
        H = ctrl.shape[2]
        init = np.zeros((len(groups), self.nstate))
        init[:, 1:1 + self.nq] = qpos
        init[:, 1 + self.nq:1 + self.nq + self.nv] = qvel
        state = self.physics(groups, init, ctrl)
        ok = np.abs(state[..., 0] - self.dt * np.arange(1, H + 1)) <= 0.5 * self.dt
        return state[..., 1:1 + self.nq + self.nv].astype(np.float32), ok

    def cost_fn(self, q0: jax.Array, v0: jax.Array, traj: jax.Array, ok: jax.Array,
                controls: jax.Array, task_params: Any) -> tuple[jax.Array, jax.Array]:
        """Costs from :meth:`states` (pure ``jnp``, jittable; sizes from the shapes).

        ``q0 (S, nq)``, ``v0 (S, nv)``: the initial states; ``controls (S, K, H, nu)``.
        Returns ``running (S, K, R, H)`` and ``terminal (S, K, R)`` float32.
        """
        S, K, H, nu = controls.shape
        R = traj.shape[0] // (S * K)
        nq, nv = self.nq, self.nv
        traj = traj.reshape(S, R, K, H, nq + nv)
        ok = ok.reshape(S, R, K, H)
        x0 = jnp.concatenate([q0, v0], axis=-1).astype(traj.dtype)  # (S, nq + nv)
        x0 = jnp.broadcast_to(x0[:, None, None, None], (S, R, K, 1, nq + nv))
        x = jnp.concatenate([x0, traj], axis=-2).reshape(S * R * K, H + 1, nq + nv)
        u = jnp.broadcast_to(controls[:, None], (S, R, K, H, nu)).astype(jnp.float32)
        running, terminal = costs_from_states(self.task, x[..., :nq], x[..., nq:],
                                              u.reshape(S * R * K, H, nu), task_params)
        running = running.reshape(S, R, K, H)
        terminal = terminal.reshape(S, R, K)
        # a rollout that diverged is NaN from its first bad step on: invalid x_{t+1} makes
        # the running costs of steps > t and the terminal cost NaN
        good = jnp.cumprod(ok.astype(jnp.int32), axis=-1).astype(bool)  # x_{t+1} valid
        good_run = jnp.concatenate([jnp.ones_like(good[..., :1]), good[..., :-1]], axis=-1)
        running = jnp.where(good_run, running, jnp.nan).astype(jnp.float32)
        terminal = jnp.where(good[..., -1], terminal, jnp.nan).astype(jnp.float32)
        return jnp.moveaxis(running, 2, 1), jnp.moveaxis(terminal, 2, 1)

    def run_many(self, groups: Sequence[HostModels], qpos: Any, qvel: Any, controls: Any,
                 task_params: Any) -> tuple[jax.Array, jax.Array]:
        """Several seeds in one call.

        ``qpos (S, nq)``, ``qvel (S, nv)``, ``controls (S, K, H, nu)``; ``groups[s]`` are
        seed ``s``'s domains. Returns ``running (S, K, R, H)`` and ``terminal (S, K, R)``.
        """
        traj, ok = self.states(groups, qpos, qvel, controls)
        S = len(groups)
        return self._costs(jnp.asarray(np.reshape(qpos, (S, self.nq)), jnp.float32),
                           jnp.asarray(np.reshape(qvel, (S, self.nv)), jnp.float32),
                           traj, ok, jnp.asarray(controls, jnp.float32), task_params)

    def __call__(self, models: HostModels, qpos: Any, qvel: Any, controls: Any,
                 task_params: Any) -> tuple[jax.Array, jax.Array]:
        """The protocol's ``run``: ``(running (K, R, H), terminal (K, R))`` as float32."""
        running, terminal = self.run_many([models], np.asarray(qpos)[None],
                                          np.asarray(qvel)[None], np.asarray(controls)[None],
                                          task_params)
        return running[0], terminal[0]

    def close(self) -> None:
        """Shut the thread pool down (also done when this object is collected)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None


def make_mujoco_rollout(task: Any, mj_model: Any, fields: tuple[str, ...], *,
                        nthread: int | None = None, chunk_size: int | None = None) -> Rollout:
    """A host :class:`~riskdr_core.spc.rollout.Rollout` on native MuJoCo for ``mj_model``.

    ``prepare(theta)`` returns :class:`HostModels` (``R`` model copies); ``run`` is a
    :class:`HostRun`. ``fields`` are the randomized model fields (checked to exist).
    """
    for f in fields:
        if not hasattr(mj_model, f):
            raise KeyError(f"model has no field {f!r}")
    run = HostRun(task, mj_model, nthread=nthread, chunk_size=chunk_size)
    return Rollout.host(mj_model, run.prepare, run)


class MujocoConfig(PluginConfig):
    """Options of the native MuJoCo backend."""

    nthread: int | None = Field(None, ge=0, description="rollout threads (default: "
                                "os.cpu_count(); 0 runs on the calling thread; at most "
                                f"{THREADS_PER_CORE} per usable CPU core)")
    chunk_size: int | None = Field(None, ge=1, description="rollouts per thread-pool task "
                                   f"(default {DEFAULT_CHUNK}: balances threads on shared "
                                   "cores)")

    @field_validator("nthread")
    @classmethod
    def _bounded(cls, v: int | None) -> int | None:
        return None if v is None else check_nthread(v, name="")


@plugin(MujocoConfig, summary="native MuJoCo (C) on CPU threads via mujoco.rollout")
def mujoco(config: MujocoConfig) -> Backend:
    """Native MuJoCo rollouts on a thread pool; host-side (not jittable)."""

    def make(task: Any, mj_model: Any, fields: tuple[str, ...]) -> Rollout:
        return make_mujoco_rollout(task, mj_model, fields, nthread=config.nthread,
                                   chunk_size=config.chunk_size)

    return Backend(name="mujoco", make_rollout=make, jittable=False,
                   summary="native MuJoCo via mujoco.rollout (host)")


__all__ = ["THREADS_PER_CORE", "HostModels", "HostRun", "MujocoConfig", "check_nthread",
           "make_mjmodels", "make_mujoco_rollout", "max_nthread", "mujoco", "usable_cores"]
