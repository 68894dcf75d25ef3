"""The pivot task: a spherical pusher tips a box over the edge of a step by +90 degrees.

Model (``pivot.xml``, see ``docs/tasks/pivot.md``), a vertical x-z plane::

    qpos = qvel index   0 box_x  1 box_z  2 box_pitch  3 pusher_x  4 pusher_z
    ctrl                0 pusher vx  1 pusher vz   (velocity servos, |u| <= 0.5 m/s)

``box_z`` is the box centre's height above resting on the floor, ``box_pitch`` its rotation
about +y (positive tips its top towards the step at +x). The box (half sizes ``a = 0.04`` in
x, ``b = 0.03`` in z) starts on the floor left of a step of height ``h = 0.015`` whose
top-left edge is ``e = (0, h)``. Rotated by ``+pi/2`` about that edge it stands on the step:
the goal pose is ``theta* = pi/2`` and centre ``c* = e + R(theta*) (-a, b - h) = (b - h, h + a)``.

Costs, with ``c`` the box centre (x, height), ``theta`` its pitch, ``p`` / ``v`` the pusher
position / velocity and ``wrap`` into ``(-pi, pi]``::

    running  = w_q wrap(theta* - theta)^2 + w_p |c* - c|^2 + w_c |p - c|^2 + w_v |v|^2
    terminal = w_terminal (w_q wrap(theta* - theta)^2 + w_p |c* - c|^2)

Goal region: ``|c - c*| < position_tolerance`` and ``|wrap(theta - theta*)| <
orientation_tolerance``.
"""

from __future__ import annotations

import math
from importlib import resources

import jax
import jax.numpy as jnp
import mujoco
from pydantic import Field, ValidationInfo, field_validator

import riskdr_core as rd
from riskdr_core import ErrorSpec, PluginConfig, Task, plugin

Array = jax.Array

XML_FILE = "pivot.xml"

# qpos / qvel layout (checked against the model's joint addresses when the task is built)
BOX_X, BOX_Z, BOX_PITCH, PUSHER = 0, 1, 2, slice(3, 5)
NQ = NV = 5
NU = 2
JOINTS = ("box_x", "box_z", "box_pitch", "pusher_x", "pusher_z")

# geometry of pivot.xml (checked against the model when the task is built)
HALF_X = 0.04  # a: box half size along x [m]
HALF_Z = 0.03  # b: box half size along z [m]
STEP_HEIGHT = 0.015  # h [m]
PUSHER_RADIUS = 0.01  # [m]
TARGET_ANGLE = math.pi / 2
GOAL_CENTER = (HALF_Z - STEP_HEIGHT, STEP_HEIGHT + HALF_X)  # c* (x, height) [m]


def model_xml() -> str:
    """The MJCF text of the pivot model."""
    return resources.files("riskdr_pivot").joinpath(XML_FILE).read_text()


def make_model(timestep: float = 0.01) -> mujoco.MjModel:
    """A fresh nominal pivot ``MjModel`` with ``opt.timestep = timestep``.

    Solver settings come from the XML: implicitfast integrator, Newton with 6 iterations,
    pyramidal cones (the settings the warp backend's fused solver supports).
    """
    return rd.package_model("riskdr_pivot", XML_FILE, timestep)


class PivotConfig(PluginConfig):
    """Options of the pivot task (cost weights are traced params, the rest is static)."""

    w_q: float = Field(1.0, ge=0.0, description="box orientation weight")
    w_p: float = Field(20.0, ge=0.0, description="box position weight")
    w_c: float = Field(2.0, ge=0.0, description="pusher-close-to-box weight")
    w_v: float = Field(0.01, ge=0.0, description="pusher velocity weight")
    w_terminal: float = Field(1.0, ge=0.0,
                              description="terminal cost = w_terminal * (orientation + "
                                          "position terms)")
    position_tolerance: float = Field(0.02, gt=0.0, le=0.1,
                                      description="goal: |c - c*| below [m]")
    orientation_tolerance: float = Field(0.15, gt=0.0, le=math.pi / 2,
                                         description="goal: |wrapped pitch error| below [rad]")
    box_gap_range: float = Field(0.02, ge=0.0, le=0.1,
                                 description="initial gap between box and step ~ U(0, r) [m]")
    pusher_gap_low: float = Field(0.01, ge=0.0, le=0.2,
                                  description="initial pusher gap left of the box: lower "
                                              "bound [m]")
    pusher_gap_high: float = Field(0.08, ge=0.0, le=0.2,
                                   description="initial pusher gap left of the box: upper "
                                               "bound [m]")
    pusher_height_low: float = Field(0.015, ge=PUSHER_RADIUS, le=0.2,
                                     description="initial pusher height: lower bound [m]")
    pusher_height_high: float = Field(0.09, ge=PUSHER_RADIUS, le=0.2,
                                      description="initial pusher height: upper bound [m]")

    @field_validator("pusher_gap_high", "pusher_height_high")
    @classmethod
    def _not_below_low(cls, v: float, info: ValidationInfo) -> float:
        low_name = info.field_name.replace("_high", "_low")
        low = info.data.get(low_name)
        if low is not None and v < low:
            raise ValueError(f"must be >= {low_name} ({low})")
        return v


def box_center(qpos: Array) -> Array:
    """Box centre ``(x, height)`` [m] from ``qpos (..., 5)``."""
    return jnp.stack([qpos[..., BOX_X], qpos[..., BOX_Z] + HALF_Z], axis=-1)


def _goal_terms(qpos: Array, params: dict) -> Array:
    dq = rd.wrap_angle(TARGET_ANGLE - qpos[BOX_PITCH])
    dc = jnp.asarray(GOAL_CENTER, qpos.dtype) - box_center(qpos)
    return params["w_q"] * jnp.square(dq) + params["w_p"] * jnp.sum(jnp.square(dc))


def running_cost(qpos: Array, qvel: Array, ctrl: Array, params: dict) -> Array:
    """Running cost of one state (pure ``jnp``; ``ctrl`` is unused)."""
    del ctrl
    reach = jnp.sum(jnp.square(qpos[PUSHER] - box_center(qpos)))
    return (_goal_terms(qpos, params) + params["w_c"] * reach
            + params["w_v"] * jnp.sum(jnp.square(qvel[PUSHER])))


def terminal_cost(qpos: Array, qvel: Array, params: dict) -> Array:
    """``w_terminal`` times the orientation and position terms."""
    del qvel
    return params["w_terminal"] * _goal_terms(qpos, params)


def errors(qpos: Array, qvel: Array) -> dict[str, Array]:
    """Box centre error ``|c - c*|`` [m] and pitch error ``|wrap(theta - theta*)|`` [rad]."""
    del qvel
    dc = box_center(qpos) - jnp.asarray(GOAL_CENTER, qpos.dtype)
    return {"position": jnp.linalg.norm(dc),
            "orientation": jnp.abs(rd.wrap_angle(qpos[BOX_PITCH] - TARGET_ANGLE))}


def make_initial_state(config: PivotConfig):
    """``initial_state(key) -> (qpos, qvel)``: box flat on the floor left of the step, at a
    random gap; pusher at a random gap left of the box and a random height (never touching)."""
    gap = config.box_gap_range
    pg = (config.pusher_gap_low, config.pusher_gap_high)
    ph = (config.pusher_height_low, config.pusher_height_high)

    def initial_state(key: Array) -> tuple[Array, Array]:
        kb, kg, kh = jax.random.split(key, 3)
        box_x = -HALF_X - jax.random.uniform(kb, (), minval=0.0, maxval=gap)
        pusher_x = (box_x - HALF_X - PUSHER_RADIUS
                    - jax.random.uniform(kg, (), minval=pg[0], maxval=pg[1]))
        pusher_z = jax.random.uniform(kh, (), minval=ph[0], maxval=ph[1])
        zero = jnp.zeros((), box_x.dtype)
        qpos = jnp.stack([box_x, zero, zero, pusher_x, pusher_z])
        return qpos, jnp.zeros((NV,), dtype=qpos.dtype)

    return initial_state


@plugin(PivotConfig, summary="Pivot: tip a box by 90 degrees over the edge of a step")
def pivot(config: PivotConfig) -> Task:
    """Pivot: tip a box by 90 degrees over the edge of a step (contact-rich, planar)."""
    _check_model(make_model())
    pos_tol, ori_tol = config.position_tolerance, config.orientation_tolerance
    specs = (ErrorSpec("position", "m", goal=pos_tol,
                       description="box centre distance to its goal |c - c*|"),
             ErrorSpec("orientation", "rad", goal=ori_tol,
                       description="box pitch to its goal |wrap(theta - pi/2)|"))
    return Task(
        name="pivot",
        make_model=make_model,
        running_cost=running_cost,
        terminal_cost=terminal_cost,
        initial_state=make_initial_state(config),
        errors=errors,
        error_specs=specs,
        goal_reached=rd.goal_region(*specs),
        params=rd.config_params(config, ("w_q", "w_p", "w_c", "w_v", "w_terminal")),
        default_sampler="pivot",
        summary=("Pivot (qpos = [box x, z, pitch, pusher x, z]); goal |c - c*| < "
                 f"{pos_tol} m, |pitch - pi/2| < {ori_tol} rad"),
        render_camera="side",
        camera=rd.CameraPreset((0.04, -0.38, 0.14), look_at=(0.04, 0.0, 0.04)),
    )


def _check_model(model: mujoco.MjModel) -> None:
    """Raise if the model's layout or geometry differs from the constants above."""
    rd.check_joints(model, JOINTS, nu=NU, what="pivot")
    box = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "box")
    step = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "step")
    size, step_size = model.geom_size[box], model.geom_size[step]
    if (abs(size[0] - HALF_X) > 1e-9 or abs(size[2] - HALF_Z) > 1e-9
            or abs(2 * step_size[2] - STEP_HEIGHT) > 1e-9):
        raise AssertionError("pivot.xml geometry differs from riskdr_pivot.task's constants")


__all__ = ["BOX_PITCH", "BOX_X", "BOX_Z", "GOAL_CENTER", "JOINTS", "NQ", "NU", "NV", "PUSHER",
           "PivotConfig", "box_center", "errors", "make_initial_state", "make_model",
           "model_xml", "pivot", "running_cost", "terminal_cost"]
