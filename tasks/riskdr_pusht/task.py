"""The Push-T task: a spherical pusher drives a T-shaped block to the origin, yaw 0.

Model (``pusht.xml``, see ``docs/pusht.md``)::

    qpos = qvel index   0 block_x  1 block_y  2 block_yaw  3 block_z  4 pusher_x  5 pusher_y
    ctrl                0 pusher vx  1 pusher vy   (velocity servos, |u| <= 1 m/s)

``block_z`` is the block's vertical offset from resting on the floor (0 = touching): it lets
gravity press the block onto the floor so that floor friction acts (with the block held at a
fixed height by its joints the floor contacts carry no normal force and no friction).

Costs (paper Table II), with ``p_b`` the block origin (area centroid of the T), ``phi`` its
yaw, ``p_p`` / ``v_p`` the pusher position / velocity, ``p_des = 0``, ``phi_des = 0`` and
``wrap`` into ``(-pi, pi]``::

    running  = w_p |p_des - p_b|^2 + w_q wrap(phi_des - phi)^2 + w_c |p_p - p_b|^2 + w_v |v_p|^2
    terminal = w_terminal (w_p |p_des - p_b|^2 + w_q wrap(phi_des - phi)^2)

Goal region: ``|p_b| < position_tolerance`` and ``|wrap(phi)| < orientation_tolerance``.
"""

from __future__ import annotations

import math
from importlib import resources

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from pydantic import Field

from riskdr_core.errors import ConfigError
from riskdr_core.plugin import PluginConfig, plugin
from riskdr_core.protocols import Task
from riskdr_pusht.geometry import TGeometry, wrap_angle

Array = jax.Array

XML_FILE = "pusht.xml"

# qpos / qvel layout (checked against the model's joint addresses in the tests)
BLOCK_XY = slice(0, 2)
BLOCK_YAW = 2
BLOCK_Z = 3
PUSHER_XY = slice(4, 6)
NQ = NV = 6
NU = 2
JOINTS = ("block_x", "block_y", "block_yaw", "block_z", "pusher_x", "pusher_y")


def model_xml() -> str:
    """The MJCF text of the Push-T model."""
    return resources.files("riskdr_pusht").joinpath(XML_FILE).read_text()


def make_model(timestep: float = 0.01) -> mujoco.MjModel:
    """A fresh nominal Push-T ``MjModel`` with ``opt.timestep = timestep``.

    Solver settings (from the XML, independent of ``timestep``): implicitfast integrator
    (the servos' damping ``kv`` is integrated implicitly, stable at 10 ms), Newton solver
    with 6 iterations, 8 line-search iterations and tolerance 1e-6, pyramidal cones.
    MuJoCo's ``refsafe`` is on: contact time constants below ``2 * timestep`` act as
    ``2 * timestep`` (at 10 ms, sampled ``tau`` < 0.02 s behave like 0.02 s).
    """
    timestep = float(timestep)
    if not timestep > 0.0:
        raise ValueError(f"timestep must be positive, got {timestep}")
    model = mujoco.MjModel.from_xml_string(model_xml())
    model.opt.timestep = timestep
    return model


class PushTConfig(PluginConfig):
    """Options of the Push-T task (cost weights are traced params, the rest is static)."""

    w_p: float = Field(2.0, ge=0.0, description="block position weight (Table II)")
    w_q: float = Field(1.0, ge=0.0, description="block orientation weight (Table II)")
    w_c: float = Field(0.01, ge=0.0, description="pusher-close-to-block weight (Table II)")
    w_v: float = Field(0.01, ge=0.0, description="pusher velocity weight (Table II)")
    w_terminal: float = Field(
        1.0, ge=0.0,
        description="terminal cost = w_terminal * (position + orientation terms); "
                    "0 gives Table II exactly (no terminal term)")
    position_tolerance: float = Field(0.02, gt=0.0, description="goal: |p_b| below [m]")
    orientation_tolerance: float = Field(0.1, gt=0.0, le=math.pi,
                                         description="goal: |wrapped yaw| below [rad]")
    block_position_range: float = Field(0.1, ge=0.0,
                                        description="initial block x, y ~ U(-r, r) [m]")
    block_yaw_range: float = Field(math.pi, ge=0.0, le=math.pi,
                                   description="initial yaw ~ U(-r, r) [rad]")
    pusher_position_range: float = Field(0.1, ge=0.0,
                                         description="initial pusher x, y ~ U(-r, r) [m]")
    clearance: float = Field(0.005, ge=0.0,
                             description="min initial gap between pusher and T [m]")


def running_cost(qpos: Array, qvel: Array, ctrl: Array, params: dict) -> Array:
    """Table II running cost of one state (pure ``jnp``; ``ctrl`` is unused)."""
    del ctrl
    p_b = qpos[BLOCK_XY]
    p_p = qpos[PUSHER_XY]
    v_p = qvel[PUSHER_XY]
    dphi = wrap_angle(0.0 - qpos[BLOCK_YAW])
    return (params["w_p"] * jnp.sum(jnp.square(0.0 - p_b))
            + params["w_q"] * jnp.square(dphi)
            + params["w_c"] * jnp.sum(jnp.square(p_p - p_b))
            + params["w_v"] * jnp.sum(jnp.square(v_p)))


def terminal_cost(qpos: Array, qvel: Array, params: dict) -> Array:
    """``w_terminal`` times the block position and orientation terms."""
    del qvel
    p_b = qpos[BLOCK_XY]
    dphi = wrap_angle(0.0 - qpos[BLOCK_YAW])
    return params["w_terminal"] * (params["w_p"] * jnp.sum(jnp.square(p_b))
                                   + params["w_q"] * jnp.square(dphi))


def errors(qpos: Array, qvel: Array) -> dict[str, Array]:
    """Block position error ``|p_b|`` [m] and orientation error ``|wrap(phi)|`` [rad]."""
    del qvel
    return {"position": jnp.linalg.norm(qpos[BLOCK_XY]),
            "orientation": jnp.abs(wrap_angle(qpos[BLOCK_YAW]))}


def make_initial_state(config: PushTConfig, geometry: TGeometry):
    """``initial_state(key) -> (qpos, qvel)``: Table IV sampling, rejected until clear."""
    rb, ryaw, rp = (config.block_position_range, config.block_yaw_range,
                    config.pusher_position_range)
    margin = config.clearance

    def draw(key: Array) -> Array:
        kb, ky, kp = jax.random.split(key, 3)
        block = jax.random.uniform(kb, (2,), minval=-rb, maxval=rb)
        yaw = jax.random.uniform(ky, (), minval=-ryaw, maxval=ryaw)
        pusher = jax.random.uniform(kp, (2,), minval=-rp, maxval=rp)
        return jnp.concatenate([block, yaw[None], jnp.zeros((1,)), pusher])

    def clear(qpos: Array) -> Array:
        gap = geometry.pusher_distance(qpos[BLOCK_XY], qpos[BLOCK_YAW], qpos[PUSHER_XY])
        return gap > margin

    def initial_state(key: Array) -> tuple[Array, Array]:
        key, sub = jax.random.split(key)
        qpos = draw(sub)

        def cond(carry):
            return ~clear(carry[1])

        def body(carry):
            k, _ = carry
            k, s = jax.random.split(k)
            return k, draw(s)

        _, qpos = jax.lax.while_loop(cond, body, (key, qpos))
        return qpos, jnp.zeros((NV,), dtype=qpos.dtype)

    return initial_state


@plugin(PushTConfig, summary="Push-T: push a T-shaped block to the origin (MJX-ready)")
def pusht(config: PushTConfig) -> Task:
    """Push-T: push a T-shaped block to the origin (MJX-ready)."""
    model = make_model()
    _check_layout(model)
    geometry = TGeometry.from_model(model)
    _check_feasible(config, geometry)
    pos_tol, ori_tol = config.position_tolerance, config.orientation_tolerance

    def goal_reached(errs: dict[str, Array]) -> Array:
        return (jnp.asarray(errs["position"]) < pos_tol) & (
            jnp.asarray(errs["orientation"]) < ori_tol)

    dtype = jnp.result_type(float)
    params = {k: jnp.asarray(getattr(config, k), dtype=dtype)
              for k in ("w_p", "w_q", "w_c", "w_v", "w_terminal")}
    return Task(
        name="pusht",
        make_model=make_model,
        running_cost=running_cost,
        terminal_cost=terminal_cost,
        initial_state=make_initial_state(config, geometry),
        errors=errors,
        goal_reached=goal_reached,
        params=params,
        default_sampler="pusht",
        summary=("Push-T (qpos = [block x, y, yaw, z, pusher x, y]); goal |p_b| < "
                 f"{pos_tol} m, |yaw| < {ori_tol} rad"),
        render_camera="top",
        trace_sites=("pusher", "block"),
    )


__all__ = ["BLOCK_XY", "BLOCK_YAW", "BLOCK_Z", "JOINTS", "NQ", "NU", "NV", "PUSHER_XY",
           "PushTConfig", "errors", "make_initial_state", "make_model", "model_xml", "pusht",
           "running_cost", "terminal_cost"]


def _check_feasible(config: PushTConfig, geometry: TGeometry, draws: int = 4096) -> None:
    """Refuse initial-state ranges where a clear start is (almost) never drawn."""
    rng = np.random.default_rng(0)
    rb, ryaw, rp = (config.block_position_range, config.block_yaw_range,
                    config.pusher_position_range)
    block = rng.uniform(-rb, rb, (draws, 2)) if rb > 0 else np.zeros((draws, 2))
    yaw = rng.uniform(-ryaw, ryaw, draws) if ryaw > 0 else np.zeros(draws)
    pusher = rng.uniform(-rp, rp, (draws, 2)) if rp > 0 else np.zeros((draws, 2))
    gap = np.asarray(geometry.pusher_distance(jnp.asarray(block), jnp.asarray(yaw),
                                              jnp.asarray(pusher)))
    if not np.any(gap > config.clearance):
        raise ConfigError(
            "Push-T initial-state ranges leave no collision-free start (pusher always "
            f"within {config.clearance} m of the T): widen pusher_position_range or "
            "block_position_range, or lower clearance")


def _check_layout(model: mujoco.MjModel) -> None:
    """Raise if the model's joint layout differs from the documented one."""
    adr = [int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)])
           for j in JOINTS]
    if adr != list(range(NQ)) or model.nq != NQ or model.nv != NV or model.nu != NU:
        raise AssertionError(f"unexpected Push-T layout: qposadr {adr}, nq {model.nq}")


