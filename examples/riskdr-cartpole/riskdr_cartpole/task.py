"""The cart-pole task: keep the pole upright with the cart near the origin.

State layout (``cartpole.xml``)::

    qpos = qvel index   0 cart x [m]   1 pole angle θ [rad] (0 = upright)
    ctrl                0 force on the cart, |u| <= 1 (gear 10 N)

Costs, with ``wrap`` into ``(-π, π]``::

    running  = w_x x² + w_theta (1 - cos θ) + w_v (ẋ² + θ̇²) + w_u u²
    terminal = w_terminal (w_x x² + w_theta (1 - cos θ))

Errors, declared by :func:`error_specs` (metrics, tables and plots are named after them):
``cart = |x|`` [m] and ``angle = |wrap(θ)|`` [rad], so a study's ``trials.csv`` has
``final_cart_error`` and ``final_angle_error``. The goal region is "balanced on the middle of
the rail": ``|θ| < 0.05`` rad and ``|x| < 0.5`` m. With the default 0.5 s horizon,
sampling-based planning balances the pole but returns the cart to the origin only slowly
(that needs a move *away* first, which short horizons rarely find), hence the loose cart
tolerance.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import mujoco
from pydantic import Field

import riskdr_core as rd
from riskdr_core import ErrorSpec, PluginConfig, Task, plugin

Array = jax.Array
NQ = NV = 2


def make_model(timestep: float = 0.01) -> mujoco.MjModel:
    """A fresh nominal cart-pole ``MjModel`` with ``opt.timestep = timestep``."""
    return rd.package_model("riskdr_cartpole", "cartpole.xml", timestep)


class CartPoleConfig(PluginConfig):
    """Options of the cart-pole task: float weights are traced params, ranges are static."""

    w_x: float = Field(5.0, ge=0.0, description="cart position weight")
    w_theta: float = Field(5.0, ge=0.0, description="pole angle weight, on 1 - cos θ")
    w_v: float = Field(0.01, ge=0.0, description="velocity weight (cart and pole)")
    w_u: float = Field(0.01, ge=0.0, description="control effort weight")
    w_terminal: float = Field(1.0, ge=0.0, description="terminal cost factor")
    cart_range: float = Field(0.2, ge=0.0, description="initial cart x ~ U(-r, r) [m]")
    angle_range: float = Field(0.3, ge=0.0, le=math.pi,
                               description="initial pole angle ~ U(-r, r) [rad]")
    cart_tolerance: float = Field(0.5, gt=0.0, description="goal: |x| below [m]")
    angle_tolerance: float = Field(0.05, gt=0.0, description="goal: |θ| below [rad]")


def running_cost(qpos: Array, qvel: Array, ctrl: Array, params: dict) -> Array:
    """The running cost of one state and control (pure ``jnp``, a scalar)."""
    return (params["w_x"] * qpos[0] ** 2 + params["w_theta"] * (1.0 - jnp.cos(qpos[1]))
            + params["w_v"] * jnp.sum(qvel ** 2) + params["w_u"] * jnp.sum(ctrl ** 2))


def terminal_cost(qpos: Array, qvel: Array, params: dict) -> Array:
    """``w_terminal`` times the position and angle terms of the running cost."""
    del qvel
    return params["w_terminal"] * (params["w_x"] * qpos[0] ** 2
                                   + params["w_theta"] * (1.0 - jnp.cos(qpos[1])))


def error_specs(config: CartPoleConfig) -> tuple[ErrorSpec, ...]:
    """The errors :func:`errors` returns, with the goal bounds of ``config``."""
    return (ErrorSpec("cart", "m", goal=config.cart_tolerance,
                      description="cart distance to the middle of the rail |x|"),
            ErrorSpec("angle", "rad", goal=config.angle_tolerance,
                      description="pole angle from upright |wrap(θ)|"))


def errors(qpos: Array, qvel: Array) -> dict[str, Array]:
    """``cart = |x|`` [m] and ``angle = |wrap(θ)|`` [rad]."""
    del qvel
    return {"cart": jnp.abs(qpos[0]), "angle": jnp.abs(rd.wrap_angle(qpos[1]))}


@plugin(CartPoleConfig, summary="Cart-pole: balance the pole upright at the origin")
def cartpole(config: CartPoleConfig) -> Task:
    """Cart-pole: balance the pole upright at the origin."""
    cart, angle = config.cart_range, config.angle_range

    def initial_state(key: Array) -> tuple[Array, Array]:
        kx, kt = jax.random.split(key)
        x = jax.random.uniform(kx, (), minval=-cart, maxval=cart)
        theta = jax.random.uniform(kt, (), minval=-angle, maxval=angle)
        return jnp.stack([x, theta]), jnp.zeros((NV,))

    # "balanced on the middle of the rail": |x| and |wrap(θ)| below their goal bounds
    specs = error_specs(config)
    goal_reached = rd.goal_region(*specs)
    # the float weights as traced params: --set task.config.w_theta=10 never recompiles
    params = rd.config_params(config, ("w_x", "w_theta", "w_v", "w_u", "w_terminal"))
    return Task(name="cartpole", make_model=make_model, running_cost=running_cost,
                terminal_cost=terminal_cost, initial_state=initial_state, errors=errors,
                error_specs=specs, goal_reached=goal_reached, params=params,
                default_sampler="cartpole",
                summary="cart-pole balancing (qpos = [cart x, pole angle])",
                render_camera="side")
