"""The cube_rotate task: three planar two-link fingers turn a free cube to a target yaw.

Model (``cube_rotate.xml``, see ``docs/tasks/cube_rotate.md``)::

    qpos  0-2 cube position  3-6 cube quaternion (w, x, y, z)  7-12 finger joints
          13-16 target quaternion (a ball joint of a non-colliding ghost cube)
    qvel  0-2 cube linear  3-5 cube angular  6-11 finger joints  12-14 target (zero)
    ctrl  0-5 position-servo targets of the finger joints [rad]

The target lives in ``qpos`` (the ghost cube's ball joint, on which nothing acts), so costs
stay pure functions of ``(qpos, qvel, ctrl, params)`` and every seed draws its own target in
``initial_state``. Orientation error is the geodesic angle between the cube's and the
target's quaternions, ``angle(q, q*) = 2 acos(|<q, q*>|)`` (in ``[0, pi]``; the marks on the
faces make the cube's 24 symmetric poses distinct). Position drift is the cube centre's
distance from its home ``h = (0, 0, 0.025)`` (resting at the palm centre).

Costs, with ``u`` the servo targets, ``f`` the finger angles and ``t_i`` the fingertips::

    running  = w_q angle(q, q*)^2 + w_p |p - h|^2 + w_e |u - f|^2 + w_c sum_i d_i^2
    terminal = w_terminal (w_q angle(q, q*)^2 + w_p |p - h|^2)

``|u - f|`` is the servo deflection (torque / kp: the effort), ``d_i = max(0, |t_i - p|_xy -
reach)`` how far fingertip ``i`` is from touching distance of the cube (``reach`` = 4.4 cm).

Goal: ``angle < orientation_tolerance`` with ``|p - h| < position_tolerance``. Failure
(:func:`dropped`): the cube's centre more than ``drop_radius`` from home, out of the hand.
"""

from __future__ import annotations

import math
from importlib import resources

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from pydantic import Field, ValidationInfo, field_validator

import riskdr_core as rd
from riskdr_core import ErrorSpec, PluginConfig, Task, plugin

Array = jax.Array

XML_FILE = "cube_rotate.xml"

# qpos / qvel layout (checked against the model when the task is built)
CUBE_POS = slice(0, 3)
CUBE_QUAT = slice(3, 7)
FINGERS = slice(7, 13)
TARGET_QUAT = slice(13, 17)
CUBE_VEL = slice(0, 6)
FINGER_VEL = slice(6, 12)
NQ, NV, NU = 17, 15, 6

# geometry of cube_rotate.xml (checked against the model when the task is built)
HALF = 0.025  # cube half size [m]
HOME = (0.0, 0.0, HALF)  # resting at the palm centre
BASE_RADIUS = 0.12  # finger bases' distance from the palm centre [m]
BASE_ANGLES = (math.pi / 2, 7 * math.pi / 6, 11 * math.pi / 6)  # [rad]
LINKS = (0.05, 0.05)  # proximal, distal link lengths [m]
TIP_RADIUS = 0.008
REACH = HALF * math.sqrt(2.0) + TIP_RADIUS + 0.001  # touching distance from any yaw [m]
OPEN_POSE = (-0.9, 1.8)  # initial (a, b) of each finger: tip 5.5 cm from the centre

# the six rotations that put each face of the cube up (w, x, y, z)
_S = math.sqrt(0.5)
FACE_UP = np.array([[1, 0, 0, 0], [_S, _S, 0, 0], [0, 1, 0, 0], [_S, -_S, 0, 0],
                    [_S, 0, _S, 0], [_S, 0, -_S, 0]], dtype=np.float64)


def model_xml() -> str:
    """The MJCF text of the cube_rotate model."""
    return resources.files("riskdr_cube_rotate").joinpath(XML_FILE).read_text()


def make_model(timestep: float = 0.01) -> mujoco.MjModel:
    """A fresh nominal cube_rotate ``MjModel`` with ``opt.timestep = timestep``.

    Solver settings come from the XML: implicitfast, Newton with 6 iterations, pyramidal cones.
    """
    return rd.package_model("riskdr_cube_rotate", XML_FILE, timestep)


# ------------------------------------------------------------------ quaternions (w, x, y, z)
def quat_mul(a: Array, b: Array) -> Array:
    """Hamilton product ``a ⊗ b`` of quaternions ``(..., 4)``."""
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    return jnp.stack([aw * bw - ax * bx - ay * by - az * bz,
                      aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def yaw_quat(angle: Array) -> Array:
    """Rotation by ``angle`` about the world z axis: ``(..., 4)``."""
    half = 0.5 * jnp.asarray(angle)
    zero = jnp.zeros_like(half)
    return jnp.stack([jnp.cos(half), zero, zero, jnp.sin(half)], axis=-1)


def quat_angle(a: Array, b: Array) -> Array:
    """Geodesic angle between the rotations of quaternions ``a``, ``b`` ``(..., 4)``, in
    ``[0, pi]`` (inputs need not be normalized)."""
    dot = jnp.sum(a * b, axis=-1) / (jnp.linalg.norm(a, axis=-1) * jnp.linalg.norm(b, axis=-1))
    return 2.0 * jnp.arccos(jnp.clip(jnp.abs(dot), 0.0, 1.0))


# ------------------------------------------------------------------------ finger kinematics
def fingertips(qpos: Array) -> Array:
    """Fingertip centres in the horizontal plane ``(3, 2)`` [m] from ``qpos (17,)``."""
    f = qpos[FINGERS].reshape(3, 2)
    phi = jnp.asarray(BASE_ANGLES, qpos.dtype)
    base = BASE_RADIUS * jnp.stack([jnp.cos(phi), jnp.sin(phi)], axis=-1)
    a1 = phi + jnp.pi + f[:, 0]
    a2 = a1 + f[:, 1]
    return (base + LINKS[0] * jnp.stack([jnp.cos(a1), jnp.sin(a1)], axis=-1)
            + LINKS[1] * jnp.stack([jnp.cos(a2), jnp.sin(a2)], axis=-1))


class CubeRotateConfig(PluginConfig):
    """Options of the cube_rotate task (cost weights are traced params, the rest static)."""

    w_q: float = Field(1.0, ge=0.0, description="orientation weight (geodesic angle squared)")
    w_p: float = Field(50.0, ge=0.0, description="cube position drift weight")
    w_e: float = Field(0.01, ge=0.0, description="effort weight (servo deflection squared)")
    w_c: float = Field(10.0, ge=0.0, description="fingertips-near-the-cube weight")
    w_terminal: float = Field(1.0, ge=0.0, description="terminal cost = w_terminal * "
                                                       "(orientation + position terms)")
    orientation_tolerance: float = Field(0.2, gt=0.0, le=math.pi,
                                         description="goal: geodesic angle below [rad]")
    position_tolerance: float = Field(0.02, gt=0.0, le=0.05,
                                      description="goal: |p - home| below [m]")
    drop_radius: float = Field(0.05, gt=0.0, le=0.1,
                               description="failure: |p - home| above [m] (out of the hand)")
    target_low: float = Field(math.pi / 4, ge=0.0, le=math.pi,
                              description="target yaw offset |delta| ~ U(low, high) [rad]")
    target_high: float = Field(math.pi / 2, ge=0.0, le=math.pi,
                               description="upper bound of |delta| [rad]")
    random_face: bool = Field(True, description="initial cube: a random face up (else +z up)")
    cube_position_range: float = Field(0.005, ge=0.0, le=0.01,
                                       description="initial cube x, y ~ U(-r, r) [m]")
    finger_noise: float = Field(0.1, ge=0.0, le=0.2,
                                description="initial finger angles: open pose + U(-r, r) "
                                            "[rad] (never touching the cube)")

    @field_validator("target_high")
    @classmethod
    def _not_below_low(cls, v: float, info: ValidationInfo) -> float:
        low = info.data.get("target_low")
        if low is not None and v < low:
            raise ValueError(f"must be >= target_low ({low})")
        return v

    @field_validator("drop_radius")
    @classmethod
    def _beyond_goal(cls, v: float, info: ValidationInfo) -> float:
        tol = info.data.get("position_tolerance")
        if tol is not None and v <= tol:
            raise ValueError(f"must exceed position_tolerance ({tol})")
        return v


def _goal_terms(qpos: Array, params: dict) -> Array:
    ang = quat_angle(qpos[CUBE_QUAT], qpos[TARGET_QUAT])
    drift = qpos[CUBE_POS] - jnp.asarray(HOME, qpos.dtype)
    return params["w_q"] * jnp.square(ang) + params["w_p"] * jnp.sum(jnp.square(drift))


def running_cost(qpos: Array, qvel: Array, ctrl: Array, params: dict) -> Array:
    """Running cost of one state and control (pure ``jnp``)."""
    del qvel
    tips = fingertips(qpos)
    gap = jnp.maximum(jnp.linalg.norm(tips - qpos[CUBE_POS][:2], axis=-1) - REACH, 0.0)
    effort = jnp.sum(jnp.square(ctrl - qpos[FINGERS]))
    return (_goal_terms(qpos, params) + params["w_e"] * effort
            + params["w_c"] * jnp.sum(jnp.square(gap)))


def terminal_cost(qpos: Array, qvel: Array, params: dict) -> Array:
    """``w_terminal`` times the orientation and position terms."""
    del qvel
    return params["w_terminal"] * _goal_terms(qpos, params)


def errors(qpos: Array, qvel: Array) -> dict[str, Array]:
    """Cube drift ``|p - home|`` [m] and orientation error (geodesic angle) [rad]."""
    del qvel
    drift = qpos[CUBE_POS] - jnp.asarray(HOME, qpos.dtype)
    return {"position": jnp.linalg.norm(drift),
            "orientation": quat_angle(qpos[CUBE_QUAT], qpos[TARGET_QUAT])}


def make_dropped(drop_radius: float):
    """``dropped(errors) -> bool ()``: the failure test (cube out of the hand region)."""

    def dropped(errs: dict[str, Array]) -> Array:
        return jnp.asarray(errs["position"]) > drop_radius

    return dropped


def make_initial_state(config: CubeRotateConfig):
    """``initial_state(key) -> (qpos, qvel)``: a random cube orientation (a random face up,
    uniform yaw), a target ``yaw(±delta) ⊗ q0`` with ``|delta| ~ U(target_low,
    target_high)``, the fingers open (clear of the cube in any pose)."""
    faces = FACE_UP if config.random_face else FACE_UP[:1]
    lo, hi, r, noise = (config.target_low, config.target_high, config.cube_position_range,
                        config.finger_noise)
    open_pose = np.tile(np.asarray(OPEN_POSE), 3)

    def initial_state(key: Array) -> tuple[Array, Array]:
        kf, ky, kd, ks, kp, kn = jax.random.split(key, 6)
        dtype = jnp.result_type(float)
        face = jnp.asarray(faces, dtype)[jax.random.randint(kf, (), 0, len(faces))]
        q0 = quat_mul(yaw_quat(jax.random.uniform(ky, (), dtype, -jnp.pi, jnp.pi)), face)
        sign = jnp.where(jax.random.bernoulli(ks), 1.0, -1.0).astype(dtype)
        delta = sign * jax.random.uniform(kd, (), dtype, lo, hi)
        target = quat_mul(yaw_quat(delta), q0)
        xy = jax.random.uniform(kp, (2,), dtype, -r, r)
        fingers = jnp.asarray(open_pose, dtype) + jax.random.uniform(kn, (6,), dtype,
                                                                     -noise, noise)
        qpos = jnp.concatenate([xy, jnp.full((1,), HALF, dtype), q0, fingers, target])
        return qpos, jnp.zeros((NV,), dtype)

    return initial_state


@plugin(CubeRotateConfig, summary="Cube rotation: three two-link fingers turn a cube to a "
                                  "target yaw on a palm")
def cube_rotate(config: CubeRotateConfig) -> Task:
    """Cube rotation: three two-link fingers turn a cube to a target yaw on a palm."""
    _check_model(make_model())
    ori_tol, pos_tol = config.orientation_tolerance, config.position_tolerance
    specs = (ErrorSpec("position", "m", goal=pos_tol,
                       description="cube drift from its home position |p - home|"),
             ErrorSpec("orientation", "rad", goal=ori_tol,
                       description="geodesic angle between the cube and the target"))
    return Task(
        name="cube_rotate",
        make_model=make_model,
        running_cost=running_cost,
        terminal_cost=terminal_cost,
        initial_state=make_initial_state(config),
        errors=errors,
        error_specs=specs,
        goal_reached=rd.goal_region(*specs),
        failed=make_dropped(config.drop_radius),
        params=rd.config_params(config, ("w_q", "w_p", "w_e", "w_c", "w_terminal")),
        default_sampler="cube_rotate",
        summary=("Cube rotation (qpos = [cube pos, quat, 6 finger joints, target quat]); goal "
                 f"angle < {ori_tol} rad with drift < {pos_tol} m; dropped beyond "
                 f"{config.drop_radius} m"),
        render_camera="view",
        camera=rd.CameraPreset((0.0, -0.3, 0.32), look_at=(0.0, 0.0, 0.03)),
    )


def _check_model(model: mujoco.MjModel) -> None:
    """Raise if the model's layout or geometry differs from the constants above."""
    if (model.nq, model.nv, model.nu) != (NQ, NV, NU):
        raise AssertionError(f"unexpected cube_rotate sizes nq {model.nq} nv {model.nv}")
    jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "target")
    if int(model.jnt_qposadr[jid]) != TARGET_QUAT.start:
        raise AssertionError("the target joint is not at qpos 13")
    data = mujoco.MjData(model)
    data.qpos[FINGERS] = np.tile(np.asarray(OPEN_POSE), 3) + np.linspace(-0.3, 0.3, 6)
    mujoco.mj_kinematics(model, data)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"f{i}_tip") for i in range(3)]
    want = np.asarray(fingertips(jnp.asarray(data.qpos)))
    if not np.allclose(data.geom_xpos[ids, :2], want, atol=1e-5):
        raise AssertionError("cube_rotate.xml finger geometry differs from the task's "
                             "constants")


__all__ = ["CUBE_POS", "CUBE_QUAT", "FINGERS", "NQ", "NU", "NV", "TARGET_QUAT",
           "CubeRotateConfig", "cube_rotate", "errors", "fingertips", "make_dropped",
           "make_initial_state", "make_model", "model_xml", "quat_angle", "quat_mul",
           "running_cost", "terminal_cost", "yaw_quat"]
