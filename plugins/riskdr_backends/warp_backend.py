"""The ``warp`` backend: MuJoCo Warp rollouts, jittable, one CUDA graph per rollout.

The physics of all ``K × R`` rollouts of a planner iteration (times every seed and cell that
``vmap`` adds) is one JAX FFI call into MuJoCo Warp (:mod:`riskdr_backends.warp_engine`);
on a GPU the ``H`` steps of that call replay one captured CUDA graph, which removes the
per-step launch latency that bounds MJX-JAX on GPUs. Running and terminal costs are then
computed in JAX from the recorded states, as the MJX backend computes them.

Everything else is the MJX backend's: the episode executes on the true model with MJX, and
samplers read nominal field values from the ``mjx.Model`` this rollout exposes. It runs on
CPU too (Warp's CPU kernels, no graph), which is how CI tests it; it needs ``warp-lang`` and
``mujoco-warp`` (``pip install "riskdr[warp]"``).

World layout of one call: world ``k·R + r`` rolls out tape ``k`` in domain ``r``; each world
carries its own copy of the randomized fields, so batching over seeds is a reshape.
"""

from __future__ import annotations

from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
from pydantic import Field

from riskdr_backends.warp_auto import (
    AUTO_CONTACT_LANES_MAX_WORLDS,
    AUTO_FUSED_MAX_NV,
    AUTO_LANES_MAX_NV,
    AUTO_LANES_MAX_WORLDS,
    CONTACT_LANES,
    SOLVER_LANES,
)
from riskdr_core import Backend, ConfigError, PluginConfig, Rollout, costs_from_states, plugin

INSTALL_HINT = 'pip install "riskdr[warp]"  (warp-lang and mujoco-warp)'


def _engine_module() -> Any:
    try:
        import contextlib
        import io

        with contextlib.redirect_stdout(io.StringIO()):  # warp's start-up banner
            from riskdr_backends import warp_engine
    except ImportError as exc:
        raise ConfigError(f"backend 'warp' needs MuJoCo Warp, which is not installed "
                          f"({exc}); install it with: {INSTALL_HINT}, or plan with "
                          "another backend: --set backend.name=mjx (or mujoco)") from None
    return warp_engine


class WarpConfig(PluginConfig):
    """Options of the MuJoCo Warp backend."""

    nconmax: int | None = Field(None, ge=1, le=4096, description=(
        "contacts allocated per world (naconmax = worlds x nconmax); default: the most the "
        "model can make (see contact_capacity); MuJoCo Warp drops contacts beyond it"))
    njmax: int | None = Field(None, ge=1, le=65536, description=(
        "constraint rows allocated per world; default: the most the model can make"))
    graph: bool = Field(True, description=(
        "capture each rollout's steps in one CUDA graph (CUDA only; ignored on CPU)"))
    warm: bool = Field(True, description=(
        "compile the model's kernels when the rollout is built (one step of one world), so "
        "that the first timed rollout does not include Warp's compilation"))
    max_cached: int = Field(4, ge=1, le=64, description=(
        "rollout sizes (worlds x horizon) whose buffers and graphs are kept"))
    streams: int = Field(1, ge=1, le=32, description=(
        "split each rollout's worlds into this many groups, each with its own CUDA graph, "
        "replayed concurrently on its own CUDA stream; same results for any value. Slower "
        "on Push-T (4 groups: 26.8 vs 18.8 ms per R = 16 replan on an H200): each group "
        "launches the whole kernel chain"))
    prune: bool = Field(True, description=(
        "skip the per-step MuJoCo Warp kernels that do nothing for the model (e.g. gravity "
        "compensation when no body has it) and the memsets of arrays nothing writes any "
        "more; the states are bit-identical"))
    fused_solver: bool = Field(True, description=(
        "solve the constraints with riskdr's fused Newton solver (one kernel launch per "
        "step instead of MuJoCo Warp's ~50; the same method, results equal to the "
        "solver tolerance) where the model allows it: Newton, pyramidal cones, dense "
        "Jacobian, nv <= 24, njmax <= 128; otherwise MuJoCo Warp's own solver (the "
        "reason is printed once)"))
    fused_solver_lanes: Literal["auto", *SOLVER_LANES] = Field("auto", description=(
        "threads per world of the fused solver on CUDA: each thread owns every n-th "
        "constraint row and the sums over rows are block sums, so one world's solve runs "
        "on n threads (the same method, its sums in another order). 'auto': the smallest "
        "power of two at least njmax (at most 32) in rollouts of up to "
        f"{AUTO_LANES_MAX_WORLDS} worlds of models of at most {AUTO_LANES_MAX_NV} dofs, "
        "where the replan is latency-bound, else 1; "
        "always 1 on the CPU"))
    fused_contact: bool | Literal["auto"] = Field("auto", description=(
        "write each step's contact constraint rows (row reservation, dense Jacobian, "
        "J·qvel, regularization and reference acceleration) with one riskdr kernel, one "
        "thread per contact, instead of MuJoCo Warp's three launches (its tiled Jacobian "
        "kernel walks each world's rows in sequence); the same rows to float32 rounding; "
        "where the model allows it: pyramidal cones, dense Jacobian, no flex, adhesion, "
        "surface velocity, discrete integrator, deterministic order or atomics; otherwise "
        "MuJoCo Warp's own (the reason is printed once). 'auto': as fused_tail (measured "
        "faster on pusht, nv = 5)"))
    fused_contact_lanes: Literal["auto", *CONTACT_LANES] = Field("auto", description=(
        "threads per contact of the fused contact rows on CUDA: each writes every n-th of "
        "the contact's rows (a pyramidal condim-3 contact has 4); the same rows. 'auto': "
        "the model's rows per contact (rounded up to a power of two) in rollouts of up to "
        f"{AUTO_CONTACT_LANES_MAX_WORLDS} worlds, where the replan is latency-bound, else "
        "1 (a block per contact slot fills the GPU's block slots at larger sizes). Always "
        "1 on the CPU"))
    fused_tail: bool | Literal["auto"] = Field("auto", description=(
        "integrate with riskdr's fused integration tail (one kernel launch per step "
        "instead of MuJoCo Warp's ~10-14 after the solver: the implicit-velocity "
        "derivative, its factor-solve, the velocity, position and time updates; the same "
        "integrator, states equal to float32 rounding) where the model allows it: Euler "
        "or implicitfast, nv <= 24, no activations, tendons, fluids or flex, joint "
        "actuators with affine gain/bias; otherwise MuJoCo Warp's own (the reason is "
        f"printed once). 'auto': on for models of at most {AUTO_FUSED_MAX_NV} dofs, where it "
        "is faster (one thread per world runs it)"))
    fused_velocity: bool | Literal["auto"] = Field("auto", description=(
        "run each step's velocity, actuation and smooth-acceleration stages (actuator "
        "velocities, body velocities, passive forces, Newton-Euler bias forces, actuator "
        "forces, qfrc_smooth and its solve) as one riskdr kernel instead of MuJoCo Warp's "
        "~15 launches; the same quantities to float32 rounding; where the model allows it "
        "(the fused tail's conditions, no sensors, springs or adhesion) and the fused "
        "solver is on; otherwise MuJoCo Warp's own (the reason is printed once). 'auto': "
        "as fused_tail"))
    fused_position: bool | Literal["auto"] = Field("auto", description=(
        "compute each step's kinematics, centres of mass, com-based and composite "
        "inertias, motion axes and mass matrix as one riskdr kernel instead of MuJoCo "
        "Warp's ~11 launches; the same quantities to float32 rounding; where the model "
        "allows it (the fused velocity stage's conditions, no mocap bodies, sites, "
        "cameras, lights or actuator armature); otherwise MuJoCo Warp's own (the reason "
        "is printed once). 'auto': as fused_tail"))
    opt: dict[str, int | bool] = Field(default_factory=dict, description=(
        "overrides of the planner rollouts' MuJoCo Warp Model.opt integer/flag fields, "
        "e.g. {graph_conditional = false} or {ls_iterations = 4}; solver settings change "
        "the planner's physics (the executed true model is untouched)"))


# Most contacts one collision of two geom types makes (MuJoCo's primitive colliders; convex
# pairs through the general collider use mjMAXCONPAIR-like bounds, capped here at 8).
_SPHERE, _CAPSULE = 2, 3


# enumerate contype/conaffinity candidates one by one up to this many geoms
_MAX_ENUMERATED_GEOMS = 64


def _pair_contacts(type1: int, type2: int) -> int:
    if _SPHERE in (type1, type2):
        return 1
    if _CAPSULE in (type1, type2):
        return 2
    # plane-box: MuJoCo C and MJX keep at most 4 corners, but MuJoCo Warp (4.0) writes every
    # corner within the margin, up to 8 (a box sunk into the plane), so 8 are allocated
    return 8


def _dynamic_pairs(m: Any) -> list[tuple[int, int]] | None:
    """Geom pairs that may collide through contype/conaffinity (MuJoCo's broad-phase
    filters: same body, both static, parent-child unless one is the world, <exclude>), or
    None for a model with too many geoms to enumerate."""
    if m.ngeom > _MAX_ENUMERATED_GEOMS:
        return None
    body, parent = np.asarray(m.geom_bodyid), np.asarray(m.body_parentid)
    weld = np.asarray(m.body_weldid)
    filterparent = not (int(m.opt.disableflags) & 512)  # mjDSBL_FILTERPARENT
    sig = np.asarray(m.exclude_signature, dtype=np.int64)
    excluded = {frozenset((int(s >> 16), int(s & 0xFFFF))) for s in sig}
    ct, ca = np.asarray(m.geom_contype), np.asarray(m.geom_conaffinity)
    out = []
    for i in range(m.ngeom):
        for j in range(i + 1, m.ngeom):
            if not ((ct[i] & ca[j]) or (ct[j] & ca[i])):
                continue
            bi, bj = int(weld[body[i]]), int(weld[body[j]])
            if bi == bj:
                continue  # same (welded) body, static-static included
            if filterparent and bi != 0 and bj != 0 and (
                    int(weld[parent[bi]]) == bj or int(weld[parent[bj]]) == bi):
                continue
            if frozenset((int(body[i]), int(body[j]))) in excluded:
                continue
            out.append((i, j))
    return out


def _rows(condim: int, elliptic: bool) -> int:
    """Constraint rows of one contact: pyramidal ``2 (condim - 1)``, elliptic ``condim``."""
    if condim == 1:
        return 1
    return condim if elliptic else 2 * (condim - 1)


def contact_capacity(mj_model: Any) -> tuple[int, int]:
    """``(nconmax, njmax)`` per world that always suffice for ``mj_model``.

    Explicit ``<pair>``s are counted exactly by geom type as MuJoCo Warp writes contacts (a
    sphere touches anything once, a capsule at most twice, anything else at most 8 times: a
    box on a plane gets up to 8 corners there where MuJoCo C keeps 4); geoms that
    collide through ``contype``/``conaffinity`` are counted the same way pair by pair (up
    to 64 geoms; in bigger models MuJoCo Warp's own default for that part is added). Rows add
    joint limits, equality constraints (6 rows each at most) and friction loss.
    """
    import mujoco

    m = mj_model
    elliptic = m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    ncon = njmax = 0
    for i in range(m.npair):
        n = _pair_contacts(int(m.geom_type[m.pair_geom1[i]]), int(m.geom_type[m.pair_geom2[i]]))
        ncon += n
        njmax += n * _rows(int(m.pair_dim[i]), elliptic)
    ct, ca = np.asarray(m.geom_contype), np.asarray(m.geom_conaffinity)
    pairs = _dynamic_pairs(m)
    if pairs is not None:
        for i, j in pairs:  # a contact's condim is the larger of its geoms'
            n = _pair_contacts(int(m.geom_type[i]), int(m.geom_type[j]))
            ncon += n
            njmax += n * _rows(int(max(m.geom_condim[i], m.geom_condim[j])), elliptic)
    elif np.any((ct[:, None] & ca[None, :]) | (ca[:, None] & ct[None, :])):
        from mujoco_warp._src import io as mjw_io  # its heuristic for general scenes

        dyn = int(getattr(mjw_io, "_default_nconmax", lambda _: 64)(m))
        ncon += dyn
        njmax += dyn * _rows(int(np.max(m.geom_condim)), elliptic)
    njmax += int(np.sum(m.jnt_limited)) + int(np.sum(m.tendon_limited)) + 6 * m.neq
    njmax += int(np.sum(np.asarray(m.dof_frictionloss) > 0))
    return max(ncon, 1), max(njmax, 1)


def make_warp_rollout(task: Any, mj_model: Any, fields: tuple[str, ...],
                      config: WarpConfig | None = None) -> Rollout:
    """A :class:`~riskdr_core.spc.rollout.Rollout` on MuJoCo Warp for ``mj_model``.

    ``prepare(theta)`` packs the ``R`` domains into ``(R, P)`` float32; ``run(models, qpos,
    qvel, controls (K, H, nu), task_params)`` returns running costs ``(K, R, H)`` and
    terminal costs ``(K, R)``. ``physics(models, qpos, qvel, controls)`` is the bare
    physics of the same call (states ``(K, R, H + 1, nq)``, ``(K, R, H + 1, nv)``), the
    benchmark's floor; ``handle`` is the :class:`~riskdr_backends.warp_engine.WarpEngine`.
    """
    from mujoco import mjx

    config = config or WarpConfig()
    module = _engine_module()
    nconmax, njmax = contact_capacity(mj_model)
    engine = module.WarpEngine(mj_model, fields, nconmax=config.nconmax or nconmax,
                               njmax=config.njmax or njmax, graph=config.graph,
                               max_cached=config.max_cached, opt=config.opt,
                               streams=config.streams,
                               prune=config.prune,
                               fused_solver=config.fused_solver,
                               fused_solver_lanes=config.fused_solver_lanes,
                               fused_contact=config.fused_contact,
                               fused_contact_lanes=config.fused_contact_lanes,
                               fused_tail=config.fused_tail,
                               fused_velocity=config.fused_velocity,
                               fused_position=config.fused_position)  # the engine checks opt
    if config.warm:
        engine.warm()  # Warp compiles here, in the build, not in the first timed rollout
    model = mjx.put_model(mj_model, impl="jax")  # nominal fields for samplers, like MJX
    nq, nv = mj_model.nq, mj_model.nv

    def prepare(theta: dict[str, jax.Array]) -> jax.Array:
        return engine.pack(theta)

    def flat(models: jax.Array, qpos: jax.Array, qvel: jax.Array, controls: jax.Array
             ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """One FFI call over ``W = K·R`` worlds: states ``(W, H + 1, ·)``, controls."""
        K, H, nu = controls.shape
        R, P = models.shape
        W = K * R
        theta = jnp.broadcast_to(models[None], (K, R, P)).reshape(W, P)
        q0 = jnp.broadcast_to(jnp.asarray(qpos, jnp.float32), (W, nq))
        v0 = jnp.broadcast_to(jnp.asarray(qvel, jnp.float32), (W, nv))
        u = jnp.broadcast_to(controls[:, None], (K, R, H, nu)).reshape(W, H, nu)
        qs, vs = engine(theta, q0, v0, u)
        return qs, vs, u

    def physics(models: jax.Array, qpos: jax.Array, qvel: jax.Array, controls: jax.Array
                ) -> tuple[jax.Array, jax.Array]:
        qs, vs, _ = flat(models, qpos, qvel, controls)
        K, H, _ = controls.shape
        R = models.shape[0]
        return qs.reshape(K, R, H + 1, nq), vs.reshape(K, R, H + 1, nv)

    def run(models: jax.Array, qpos: jax.Array, qvel: jax.Array, controls: jax.Array,
            task_params: Any) -> tuple[jax.Array, jax.Array]:
        qs, vs, u = flat(models, qpos, qvel, controls)
        running, terminal = costs_from_states(task, qs, vs, u, task_params)
        K, H, _ = controls.shape
        R = models.shape[0]
        return running.reshape(K, R, H), terminal.reshape(K, R)

    def describe() -> dict[str, Any]:
        """Each fused part: True where it runs, else why not (set once a rollout ran or
        was warmed); with the fused solver, its threads per world by the number of worlds
        of the rollouts built so far (``fused_solver_lanes``, e.g. ``{"1": 32, "2048":
        32}``), and with the fused contact rows their threads per contact
        (``fused_contact_lanes``)."""
        out: dict[str, Any] = {part: getattr(engine, part + "_reason") or True
                               for part in ("fused_solver", "fused_contact",
                                            "fused_position", "fused_velocity",
                                            "fused_tail")}
        for part, used in (("fused_solver", engine.solver_lanes_used),
                           ("fused_contact", engine.contact_lanes_used)):
            if out[part] is True and used:
                out[part + "_lanes"] = {str(w): n for w, n in sorted(used.items())}
        return out

    return Rollout(model=model, prepare=prepare, run=run, jittable=True, physics=physics,
                   describe=describe, handle=engine)


@plugin(WarpConfig, summary="MuJoCo Warp: jittable rollouts, one CUDA graph per rollout "
        "(GPU; CPU works, slowly)")
def warp(config: WarpConfig) -> Backend:
    """MuJoCo Warp rollouts: one FFI call per planner iteration, a CUDA graph of H steps."""
    _engine_module()  # a clear error now if MuJoCo Warp is missing

    def make_rollout(task: Any, mj_model: Any, fields: tuple[str, ...]) -> Rollout:
        return make_warp_rollout(task, mj_model, fields, config)

    return Backend(name="warp", make_rollout=make_rollout, jittable=True,
                   summary="MuJoCo Warp, jittable, CUDA graphs")


__all__ = ["INSTALL_HINT", "WarpConfig", "contact_capacity", "make_warp_rollout", "warp"]
