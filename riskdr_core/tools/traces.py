"""Where the planner's candidate tapes go: the trace sites of K tapes in R domains.

The planner scores each replan's ``K`` tapes by their total costs in ``R`` domains and keeps
only the costs. :class:`Tracer` re-evaluates one replan outside the hot path (the study and
``riskdr run`` never call it): from an episode's carry it repeats the planner's iterations
with the same keys (so the same tapes, costs and chosen index as the episode), and rolls the
last iteration's tapes out in native MuJoCo copies of the planner's ``R`` domain models to
record the task's trace sites (:attr:`riskdr_core.Task.trace_sites`) at every planner step.
It runs the one replan loop, :meth:`~riskdr_core.spc.planner.Planner.step`, with a
:class:`Recorder` as its rollout stage.

The costs, scores and chosen index are the backend's own (what the planner saw); the
positions come from MuJoCo C physics of the same tapes in the same domains: identical to the
``mujoco`` backend, close to (float32) MJX and MuJoCo Warp.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import numpy as np

from riskdr_core.episode.host import host_stages
from riskdr_core.errors import ConfigError
from riskdr_core.spc.domains import apply_theta
from riskdr_core.spc.planner import Evaluate


@dataclass
class ReplanTraces:
    """One replan's candidate tapes.

    Attributes:
      positions: trace-site positions ``(K, R, H + 1, nsite, 3)``: ``x_0 .. x_H`` of each tape
        ``k`` in each domain ``r`` (``R = 1`` for a nominal planner).
      costs: per-domain total costs ``(K, R)`` (non-finite where a rollout diverged).
      scores: risk-aggregated costs ``(K,)`` (``inf`` where non-finite).
      chosen: index of the tape the risk operator ranks best (lowest score).
      sites: the trace sites' names ``(nsite,)``.
    """

    positions: np.ndarray
    costs: np.ndarray
    scores: np.ndarray
    chosen: int
    sites: tuple[str, ...]


def resolve_sites(mj_model: Any, names: Sequence[str]) -> list[tuple[str, int]]:
    """``(kind, id)`` per trace site, ``kind`` ``"site"`` or ``"body"``; no names: every body
    but the world. Raises :class:`ConfigError` for a name that is neither."""
    import mujoco

    if not names:
        return [("body", b) for b in range(1, mj_model.nbody)]
    out = []
    for n in names:
        sid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, n)
        if sid >= 0:
            out.append(("site", sid))
            continue
        bid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, n)
        if bid < 0:
            raise ConfigError(f"trace site {n!r}: the task's model has no site or body of "
                              "that name (Task.trace_sites)")
        out.append(("body", bid))
    return out


def site_names(mj_model: Any, sites: Sequence[tuple[str, int]]) -> tuple[str, ...]:
    import mujoco

    obj = {"site": mujoco.mjtObj.mjOBJ_SITE, "body": mujoco.mjtObj.mjOBJ_BODY}
    return tuple(mujoco.mj_id2name(mj_model, obj[k], i) or f"{k}{i}" for k, i in sites)


def site_positions(mj_model: Any, data: Any, qpos: np.ndarray,
                   sites: Sequence[tuple[str, int]]) -> np.ndarray:
    """Positions ``(B, nsite, 3)`` of ``sites`` for each row of ``qpos (B, nq)``."""
    import mujoco

    qpos = np.asarray(qpos, np.float64)
    out = np.empty((qpos.shape[0], len(sites), 3))
    for b, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(mj_model, data)
        for j, (kind, i) in enumerate(sites):
            out[b, j] = data.site_xpos[i] if kind == "site" else data.xpos[i]
    return out


def domain_mjmodels(mj_model: Any, theta: dict[str, Any]) -> list[Any]:
    """Native copies of ``mj_model`` with each domain of ``theta (R, ...)`` applied as MJX
    sees it (:func:`riskdr_core.apply_theta`)."""
    arrays = {k: np.asarray(v, np.float64) for k, v in theta.items()}
    R = next(iter(arrays.values())).shape[0] if arrays else 1
    return [apply_theta(copy.copy(mj_model), {k: a[r] for k, a in arrays.items()})
            for r in range(R)]


class Recorder:
    """A recording :class:`~riskdr_core.spc.planner.Evaluate`: the wrapped rollout stage,
    keeping the controls ``(K, H, nu)`` of its last call."""

    def __init__(self, evaluate: Evaluate) -> None:
        self.evaluate = evaluate
        self.controls: Any = None

    def __call__(self, controls: jax.Array) -> tuple[jax.Array, jax.Array]:
        self.controls = controls
        return self.evaluate(controls)


class Tracer:
    """Re-evaluates replans of one episode (any :class:`~riskdr_core.episode.core.Episode`).

    ``tracer(carry, params, setup)`` returns the :class:`ReplanTraces` of the replan that
    ``episode.chunk(carry, params, setup)`` performs next: :meth:`Planner.step` with the
    episode's key schedule, jitted stages and the backend's rollout behind a
    :class:`Recorder`.
    """

    def __init__(self, episode: Any, sites: Sequence[str] | None = None) -> None:
        import mujoco

        self.episode = episode
        planner = episode.planner
        self.planner = planner
        self.mj_model = planner.task.make_model(planner.spec.dt)
        self.sites = resolve_sites(self.mj_model, planner.task.trace_sites
                                   if sites is None else sites)
        self.site_names = site_names(self.mj_model, self.sites)
        self._data = mujoco.MjData(self.mj_model)
        self._jitted = host_stages(planner)  # the host loop's jitted stages and keys
        run = planner.rollout.run
        self._run = jax.jit(run) if planner.rollout.jittable else run
        self._cache: dict[int, tuple[Any, Any, list[Any]]] = {}

    def _models(self, setup: Any) -> tuple[Any, list[Any]]:
        hit = self._cache.get(id(setup.theta_domains))
        if hit is None or hit[0] is not setup.theta_domains:
            hit = (setup.theta_domains, self.episode.domain_models(setup),
                   domain_mjmodels(self.mj_model, setup.theta_domains))
            self._cache = {id(setup.theta_domains): hit}
        return hit[1], hit[2]

    def __call__(self, carry: Any, params: Any, setup: Any) -> ReplanTraces:
        import mujoco
        import mujoco.rollout

        planner = self.planner
        backend_models, mjmodels = self._models(setup)
        qpos, qvel = (np.asarray(x, np.float64) for x in self.episode.executed_state(carry))
        if planner.rollout.jittable:
            q, v = np.asarray(qpos, np.float32), np.asarray(qvel, np.float32)
        else:
            q, v = qpos, qvel
        record = Recorder(lambda c: self._run(backend_models, q, v, c, params.task))
        _, keys = self._jitted["keys"](carry.key)
        _, info = planner.step(carry.state, params, record, keys, stages=self._jitted["one"])
        u = np.asarray(record.controls, np.float64)  # (K, H, nu), the last iteration's
        K, H, _ = u.shape
        R = len(mjmodels)
        m, d = self.mj_model, self._data
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:] = qpos, qvel
        x0 = np.empty(mujoco.mj_stateSize(m, spec))
        mujoco.mj_getState(m, d, x0, spec)
        models = [mjmodels[r] for _ in range(K) for r in range(R)]
        datas = [mujoco.MjData(m) for _ in range(2)]
        states, _ = mujoco.rollout.rollout(models, datas, x0[None], np.repeat(u, R, axis=0))
        nq = m.nq
        traj = np.concatenate([np.broadcast_to(qpos, (K * R, 1, nq)),
                               states[:, :, 1:1 + nq]], axis=1)  # (K R, H + 1, nq)
        pos = site_positions(m, d, traj.reshape(-1, nq), self.sites)
        pos = pos.reshape(K, R, H + 1, len(self.sites), 3)
        return ReplanTraces(positions=pos, costs=np.asarray(info.costs, np.float64),
                            scores=np.asarray(info.scores, np.float64),
                            chosen=int(info.best_index), sites=self.site_names)


__all__ = ["Recorder", "ReplanTraces", "Tracer", "domain_mjmodels", "resolve_sites",
           "site_positions"]
