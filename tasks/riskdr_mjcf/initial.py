"""Initial states: the model's ``qpos0`` (or a keyframe), joints drawn from uniform ranges,
and, where asked, starts in contact drawn again.

``initial_state(key) -> (qpos, qvel)`` is jittable and vmappable. With
``reject_contact``, it draws ``tries`` candidate starts at once and keeps the first whose
deepest contact (native MuJoCo's collision detection on the nominal model, called from JAX
through :func:`jax.pure_callback`) is at most ``max_depth`` deep; if none is, the least
deep one. Resting contacts (distance 0) are not rejected: a box on the floor is a valid
start, a pusher inside the box is not.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from riskdr_mjcf.config import InitialConfig
from riskdr_mjcf.kinematics import HINGE, SLIDE
from riskdr_mjcf.model import Names, fail

Array = jax.Array


def contact_depths(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """The deepest contact of each state ``qpos (..., nq)``: ``(...)`` float32, 0 without
    penetration (MuJoCo's ``mj_fwdPosition`` on a scratch ``MjData``)."""
    qpos = np.asarray(qpos, np.float64)
    flat = qpos.reshape(-1, qpos.shape[-1])
    data = mujoco.MjData(model)
    out = np.zeros(len(flat), np.float32)
    for i, q in enumerate(flat):
        data.qpos[:] = q
        mujoco.mj_fwdPosition(model, data)
        if data.ncon:
            out[i] = max(0.0, float(-np.min(data.contact.dist[:data.ncon])))
    return out.reshape(qpos.shape[:-1])


def deepest_pair(model: mujoco.MjModel, qpos: np.ndarray) -> str:
    """``"geom a / geom b, d mm"`` of the deepest contact at ``qpos`` (for messages)."""
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_fwdPosition(model, data)
    if not data.ncon:
        return "no contact"
    i = int(np.argmin(data.contact.dist[:data.ncon]))
    c = data.contact[i]
    def label(g: int) -> str:
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g]))
        return name or f"geom {g} of body {body or int(model.geom_bodyid[g])}"

    names = [label(int(g)) for g in c.geom]
    return f"{names[0]} / {names[1]}, {-1e3 * float(c.dist):.2f} mm deep"


class InitialStates:
    """The initial-state sampler of one model and :class:`InitialConfig`.

    Raises (when built):
      ConfigError: an unknown keyframe or joint (listing the model's), a ball or free joint
        in ``ranges``, a range outside the joint's limits.
    """

    def __init__(self, model: mujoco.MjModel, names: Names, config: InitialConfig) -> None:
        self.model = model
        self.config = config
        if config.keyframe is not None:
            k = names.id("key", config.keyframe, "initial.keyframe")
            qpos0 = np.array(model.key_qpos[k], np.float64)
            qvel0 = np.array(model.key_qvel[k], np.float64)
        else:
            qpos0 = np.array(model.qpos0, np.float64)
            qvel0 = np.zeros(int(model.nv))
        adr, low, high = [], [], []
        for joint, (lo, hi) in config.ranges.items():
            j = names.joint(joint, "initial.ranges joint", (HINGE, SLIDE))
            if model.jnt_limited[j]:
                jlo, jhi = (float(x) for x in model.jnt_range[j])
                if lo < jlo or hi > jhi:
                    raise fail(f"initial.ranges.{joint} = [{lo:g}, {hi:g}] leaves the joint's "
                               f"range [{jlo:g}, {jhi:g}]")
            adr.append(int(model.jnt_qposadr[j]))
            low.append(lo)
            high.append(hi)
        self.qpos0, self.qvel0 = qpos0, qvel0
        self.adr = np.asarray(adr, int)
        self.low, self.high = np.asarray(low), np.asarray(high)

    # ------------------------------------------------------------------ candidates
    def candidates(self, key: Array, num: int) -> Array:
        """``num`` candidate ``qpos`` ``(num, nq)`` for ``key``."""
        dtype = jnp.result_type(float)
        base = jnp.broadcast_to(jnp.asarray(self.qpos0, dtype), (num, self.qpos0.size))
        if not self.adr.size:
            return base
        u = jax.random.uniform(key, (num, self.adr.size), dtype,
                               jnp.asarray(self.low, dtype), jnp.asarray(self.high, dtype))
        return base.at[:, self.adr].set(u)

    def _depths(self, qpos: Array) -> Array:
        """Deepest contact of each candidate (host call; batched under vmap)."""
        shape = jax.ShapeDtypeStruct(qpos.shape[:-1], jnp.float32)
        return jax.pure_callback(lambda q: contact_depths(self.model, q), shape, qpos,
                                 vmap_method="expand_dims")

    def initial_state_fn(self) -> Callable[[Array], tuple[Array, Array]]:
        """``initial_state(key) -> (qpos (nq,), qvel (nv,))``."""
        cfg = self.config
        qvel0 = self.qvel0

        def initial_state(key: Array) -> tuple[Array, Array]:
            dtype = jnp.result_type(float)
            qvel = jnp.asarray(qvel0, dtype)
            if not cfg.reject_contact:
                return self.candidates(key, 1)[0], qvel
            cands = self.candidates(key, cfg.tries)
            depth = self._depths(cands)
            ok = depth <= cfg.max_depth
            pick = jnp.where(jnp.any(ok), jnp.argmax(ok), jnp.argmin(depth))
            return cands[pick], qvel

        return initial_state

    # ------------------------------------------------------------------ build-time check
    def check(self, seeds: int = 8) -> None:
        """Every one of ``seeds`` keys finds a start without contact (with
        ``reject_contact``); else a one-line ConfigError naming the deepest contact."""
        if not self.config.reject_contact:
            return
        cfg = self.config
        for s in range(seeds):
            cands = np.asarray(self.candidates(jax.random.PRNGKey(s), cfg.tries))
            depth = contact_depths(self.model, cands)
            if np.all(depth > cfg.max_depth):
                worst = deepest_pair(self.model, cands[int(np.argmin(depth))])
                raise fail(f"initial: none of {cfg.tries} starts drawn for key {s} is free of "
                           f"contact deeper than max_depth = {cfg.max_depth} m (the least "
                           f"deep: {worst}); move initial.ranges apart or raise "
                           "initial.tries")


__all__ = ["InitialStates", "contact_depths", "deepest_pair"]
