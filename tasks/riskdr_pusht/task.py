"""The Push-T tasks: a spherical pusher drives a T-shaped block to the origin, yaw 0.

Two models (see ``docs/pusht.md``):

* ``pusht`` (``pusht.xml``): the system of the paper's experiments. An 8 cm T (stem
  0.02 x 0.08 m, bar 0.06 x 0.02 m) on planar joints, block origin at the stem centre,
  velocity actuators kv = 0.1, Newton with 1 iteration (``solver_iterations``)::

      qpos = qvel index   0 block_x  1 block_y  2 block_yaw  3 pusher_x  4 pusher_y

* ``pusht_floor`` (``pusht_floor.xml``): a variant with a 20 cm T whose vertical slide lets
  floor friction act, frictionless pusher-block contact, kv = 10, implicitfast and 6 Newton
  iterations::

      qpos = qvel index   0 block_x  1 block_y  2 block_yaw  3 block_z  4 pusher_x  5 pusher_y

``ctrl`` = commanded pusher velocity (vx, vy), ``|u| <= 1`` m/s, in both.

Costs (paper Table II), with ``p_b`` the block origin, ``phi`` its yaw, ``p_p`` / ``v_p``
the pusher position / velocity, ``p_des = 0``, ``phi_des = 0`` and ``wrap`` into
``(-pi, pi]``::

    running  = w_p |p_des - p_b|^2 + w_q wrap(phi_des - phi)^2 + w_c |p_p - p_b|^2 + w_v |v_p|^2
    terminal = w_terminal (w_p |p_des - p_b|^2 + w_q wrap(phi_des - phi)^2)

Goal region: ``|p_b| < position_tolerance`` and ``|wrap(phi)| < orientation_tolerance``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from pydantic import Field

import riskdr_core as rd
from riskdr_core import ConfigError, ErrorSpec, PluginConfig, Task, plugin
from riskdr_pusht.geometry import TGeometry

Array = jax.Array

# Terminal weight of ``pusht``. Table II lists running terms only; the paper's implementation
# scores a tape as dt * sum_t l(x_t) + l(x_H) (running costs weighted by the planner step dt,
# the terminal state by one), which ranks tapes like sum_t l(x_t) + l(x_H) / dt. With
# dt = 0.01 s that is a terminal weight of 100 (docs/pusht.md: with 1 the controller stalls
# 2-18 cm from the goal).
W_TERMINAL_PUSHT = 100.0


@dataclass(frozen=True)
class Layout:
    """Where a Push-T model keeps its state: qpos = qvel index of each joint.

    Attributes:
      xml: MJCF file name in the package.
      joints: joint names in qpos order (one DOF each).
      block_xy, pusher_xy: qpos slices of the block origin / pusher (x, y).
      block_yaw: qpos index of the block yaw.
      nu: number of actuators.
      camera: the viewpoint ``riskdr view`` opens with (world coordinates, metres).
    """

    xml: str
    joints: tuple[str, ...]
    block_xy: slice
    block_yaw: int
    pusher_xy: slice
    nu: int = 2
    camera: rd.CameraPreset | None = None

    @property
    def nq(self) -> int:
        return len(self.joints)


PUSHT = Layout(xml="pusht.xml",
               joints=("block_x", "block_y", "block_yaw", "pusher_x", "pusher_y"),
               block_xy=slice(0, 2), block_yaw=2, pusher_xy=slice(3, 5),
               camera=rd.CameraPreset((0.0, -0.22, 0.3)))
PUSHT_FLOOR = Layout(xml="pusht_floor.xml",
                     joints=("block_x", "block_y", "block_yaw", "block_z", "pusher_x",
                             "pusher_y"),
                     block_xy=slice(0, 2), block_yaw=2, pusher_xy=slice(4, 6),
                     camera=rd.CameraPreset((0.0, -0.45, 0.6)))

# the paper's model (task ``pusht``); ``pusht_floor`` has block_z at index 3 (PUSHT_FLOOR)
XML_FILE = PUSHT.xml
BLOCK_XY = PUSHT.block_xy
BLOCK_YAW = PUSHT.block_yaw
PUSHER_XY = PUSHT.pusher_xy
NQ = NV = PUSHT.nq
NU = PUSHT.nu
JOINTS = PUSHT.joints


def model_xml(layout: Layout = PUSHT) -> str:
    """The MJCF text of a Push-T model (default: the paper's, ``pusht.xml``)."""
    return resources.files("riskdr_pusht").joinpath(layout.xml).read_text()


def make_model(timestep: float = 0.01, solver_iterations: int | None = None,
               layout: Layout = PUSHT) -> mujoco.MjModel:
    """A fresh nominal Push-T ``MjModel`` with ``opt.timestep = timestep``.

    ``solver_iterations`` sets ``opt.iterations`` (``None``: the XML's, 1 for ``pusht``,
    6 for ``pusht_floor``). The other solver settings come from the XML: ``pusht`` uses
    MuJoCo's default (Euler) integrator and pyramidal cones, Newton with 4 line-search
    iterations; ``pusht_floor`` implicitfast, Newton, 8 line-search iterations, tolerance
    1e-6. MuJoCo's ``refsafe`` is on: contact time constants below ``2 * timestep`` act as
    ``2 * timestep`` (at 10 ms, sampled ``tau`` < 0.02 s behave like 0.02 s).
    """
    model = rd.package_model("riskdr_pusht", layout.xml, timestep)
    if solver_iterations is not None:
        if int(solver_iterations) < 1:
            raise ValueError(f"solver_iterations must be >= 1, got {solver_iterations}")
        model.opt.iterations = int(solver_iterations)
    return model


class PushTConfig(PluginConfig):
    """Options of the ``pusht`` task (cost weights are traced params, the rest is static)."""

    w_p: float = Field(2.0, ge=0.0, description="block position weight (Table II)")
    w_q: float = Field(1.0, ge=0.0, description="block orientation weight (Table II)")
    w_c: float = Field(0.01, ge=0.0, description="pusher-close-to-block weight (Table II)")
    w_v: float = Field(0.01, ge=0.0, description="pusher velocity weight (Table II)")
    w_terminal: float = Field(
        W_TERMINAL_PUSHT, ge=0.0,
        description="terminal cost = w_terminal * (position + orientation terms); the "
                    "default 100 = 1/dt weighs the final state as the paper's implementation "
                    "does; 0 gives the running terms of Table II alone")
    solver_iterations: int = Field(
        1, ge=1, le=1000,
        description="Newton solver iterations of the model (opt.iterations), planner and "
                    "executed model alike; 1 is the paper's setting")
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


class PushTFloorConfig(PushTConfig):
    """Options of the ``pusht_floor`` task: as ``pusht``, with its own solver default."""

    w_terminal: float = Field(
        1.0, ge=0.0,
        description="terminal cost = w_terminal * (position + orientation terms); "
                    "0 gives Table II exactly (no terminal term)")
    solver_iterations: int = Field(
        6, ge=1, le=1000,
        description="Newton solver iterations of the model (opt.iterations), planner and "
                    "executed model alike")


@dataclass(frozen=True)
class Costs:
    """Table II costs and errors of one layout (pure ``jnp`` functions)."""

    running_cost: Callable[[Array, Array, Array, dict], Array]
    terminal_cost: Callable[[Array, Array, dict], Array]
    errors: Callable[[Array, Array], dict[str, Array]]


def make_costs(layout: Layout) -> Costs:
    """The running / terminal costs and errors reading ``layout``'s qpos / qvel slots."""
    bxy, yaw_i, pxy = layout.block_xy, layout.block_yaw, layout.pusher_xy

    def running_cost(qpos: Array, qvel: Array, ctrl: Array, params: dict) -> Array:
        """Table II running cost of one state (``ctrl`` is unused)."""
        del ctrl
        p_b = qpos[bxy]
        p_p = qpos[pxy]
        v_p = qvel[pxy]
        dphi = rd.wrap_angle(0.0 - qpos[yaw_i])
        return (params["w_p"] * jnp.sum(jnp.square(0.0 - p_b))
                + params["w_q"] * jnp.square(dphi)
                + params["w_c"] * jnp.sum(jnp.square(p_p - p_b))
                + params["w_v"] * jnp.sum(jnp.square(v_p)))

    def terminal_cost(qpos: Array, qvel: Array, params: dict) -> Array:
        """``w_terminal`` times the block position and orientation terms."""
        del qvel
        p_b = qpos[bxy]
        dphi = rd.wrap_angle(0.0 - qpos[yaw_i])
        return params["w_terminal"] * (params["w_p"] * jnp.sum(jnp.square(p_b))
                                       + params["w_q"] * jnp.square(dphi))

    def errors(qpos: Array, qvel: Array) -> dict[str, Array]:
        """Block position error ``|p_b|`` [m] and orientation error ``|wrap(phi)|`` [rad]."""
        del qvel
        return {"position": jnp.linalg.norm(qpos[bxy]),
                "orientation": jnp.abs(rd.wrap_angle(qpos[yaw_i]))}

    return Costs(running_cost, terminal_cost, errors)


_PUSHT_COSTS = make_costs(PUSHT)
running_cost = _PUSHT_COSTS.running_cost
terminal_cost = _PUSHT_COSTS.terminal_cost
errors = _PUSHT_COSTS.errors


def make_initial_state(config: PushTConfig, geometry: TGeometry, layout: Layout = PUSHT):
    """``initial_state(key) -> (qpos, qvel)``: Table IV sampling, redrawn until clear.

    Block x, y ~ U(-r_b, r_b), yaw ~ U(-r_yaw, r_yaw), pusher x, y ~ U(-r_p, r_p); a draw
    whose pusher is within ``clearance`` of the T is redrawn. Other DOFs (``block_z``) are 0.
    """
    rb, ryaw, rp = (config.block_position_range, config.block_yaw_range,
                    config.pusher_position_range)
    margin = config.clearance
    bxy, yaw_i, pxy, nq = layout.block_xy, layout.block_yaw, layout.pusher_xy, layout.nq

    def draw(key: Array) -> Array:
        kb, ky, kp = jax.random.split(key, 3)
        block = jax.random.uniform(kb, (2,), minval=-rb, maxval=rb)
        yaw = jax.random.uniform(ky, (), minval=-ryaw, maxval=ryaw)
        pusher = jax.random.uniform(kp, (2,), minval=-rp, maxval=rp)
        qpos = jnp.zeros((nq,), dtype=block.dtype)
        return qpos.at[bxy].set(block).at[yaw_i].set(yaw).at[pxy].set(pusher)

    def clear(qpos: Array) -> Array:
        gap = geometry.pusher_distance(qpos[bxy], qpos[yaw_i], qpos[pxy])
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
        return qpos, jnp.zeros((nq,), dtype=qpos.dtype)

    return initial_state


def error_specs(position_tolerance: float, orientation_tolerance: float
                ) -> tuple[ErrorSpec, ErrorSpec]:
    """Push-T's errors, ``position`` [m] and ``orientation`` [rad], with their goal bounds
    (their names give riskdr 0.2's ``final_position_error`` ... columns)."""
    return (ErrorSpec("position", "m", goal=position_tolerance,
                      description="block distance to the goal |p_b|"),
            ErrorSpec("orientation", "rad", goal=orientation_tolerance,
                      description="block yaw to the goal |wrap(phi)|"))


def _make_task(name: str, config: PushTConfig, layout: Layout, summary: str) -> Task:
    iterations = int(config.solver_iterations)

    def make(timestep: float = 0.01) -> mujoco.MjModel:
        return make_model(timestep, iterations, layout)

    model = make()
    rd.check_joints(model, layout.joints, nu=layout.nu, what="Push-T")
    geometry = TGeometry.from_model(model)
    _check_feasible(config, geometry)
    pos_tol, ori_tol = config.position_tolerance, config.orientation_tolerance
    costs = make_costs(layout)
    specs = error_specs(pos_tol, ori_tol)
    return Task(
        name=name,
        make_model=make,
        running_cost=costs.running_cost,
        terminal_cost=costs.terminal_cost,
        initial_state=make_initial_state(config, geometry, layout),
        errors=costs.errors,
        error_specs=specs,
        goal_reached=rd.goal_region(*specs),
        params=rd.config_params(config, ("w_p", "w_q", "w_c", "w_v", "w_terminal")),
        default_sampler=name,
        summary=(f"{summary} (qpos = [{', '.join(layout.joints)}]); goal |p_b| < "
                 f"{pos_tol} m, |yaw| < {ori_tol} rad; {iterations} solver iteration(s)"),
        render_camera="top",
        trace_sites=("pusher", "block"),
        camera=layout.camera,
    )


@plugin(PushTConfig, summary="Push-T as in the paper: an 8 cm T on planar joints (MJX-ready)")
def pusht(config: PushTConfig) -> Task:
    """Push-T as in the paper's experiments: push an 8 cm T-shaped block to the origin."""
    return _make_task("pusht", config, PUSHT, "Push-T, the paper's model")


@plugin(PushTFloorConfig,
        summary="Push-T variant: a 20 cm T with floor friction, frictionless pusher")
def pusht_floor(config: PushTFloorConfig) -> Task:
    """Push-T variant: a 20 cm T on a floor with friction (vertical slide), kv = 10."""
    return _make_task("pusht_floor", config, PUSHT_FLOOR, "Push-T with floor friction")


__all__ = ["BLOCK_XY", "BLOCK_YAW", "JOINTS", "NQ", "NU", "NV", "PUSHER_XY", "PUSHT", "PUSHT_FLOOR",
           "Costs", "Layout", "PushTConfig", "PushTFloorConfig", "error_specs", "errors",
           "make_costs", "make_initial_state", "make_model", "model_xml", "pusht", "pusht_floor",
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
