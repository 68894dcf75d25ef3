"""The ``mjcf`` task plugin: a task from a MuJoCo model file and a declarative cost.

Build order (every problem a one-line :class:`~riskdr_core.ConfigError`, before anything
runs): the config's shape (:mod:`riskdr_mjcf.config`), the file (:func:`load_model`: no
such file, MuJoCo's parse error with its line, a changed pinned hash), the model's controls,
then each term's names (:func:`riskdr_mjcf.cost.compile_term`), the initial ranges and a
check that contact-free starts exist, the camera and the traced sites.

Costs, with ``w_i`` / ``r_i`` the terms' weights and residuals and ``T`` the terms counted
in the terminal cost::

    running(x, u) = Σ_i w_i norm_i(r_i(x, u))
    terminal(x)   = terminal_weight · Σ_{i ∈ T} w_i norm_i(r_i(x))
"""

from __future__ import annotations

import jax
import mujoco

import riskdr_core as rd
from riskdr_core import Task, plugin
from riskdr_mjcf.config import MjcfConfig, model_path
from riskdr_mjcf.cost import Term, compile_term
from riskdr_mjcf.errors import error_specs, make_errors, make_failed
from riskdr_mjcf.initial import InitialStates
from riskdr_mjcf.kinematics import Kinematics
from riskdr_mjcf.model import Names, fail, load_model

Array = jax.Array


def _check_controls(model: mujoco.MjModel, names: Names) -> None:
    if model.nu == 0:
        raise fail(f"model {names.label} has no actuators: the planner needs controls")
    for i in range(int(model.nu)):
        lo, hi = (float(x) for x in model.actuator_ctrlrange[i])
        if not model.actuator_ctrllimited[i] or not hi > lo:
            label = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_ACTUATOR, i) or f"#{i}"
            raise fail(f"model {names.label}: actuator {label!r} has no control range; give it "
                       "ctrlrange=\"low high\" (sampling needs bounded controls)")


def _camera(config: MjcfConfig, names: Names) -> str | None:
    if config.camera is not None:
        names.id("camera", config.camera, "camera")
        return config.camera
    cams = names.names("camera")
    return cams[0] if cams else None


def _trace(config: MjcfConfig, names: Names) -> tuple[str, ...]:
    sites, bodies = set(names.names("site")), set(names.names("body"))
    for n in config.trace:
        if n not in sites and n not in bodies:
            raise fail(f"trace {n!r}: no site or body of that name in {names.label}; "
                       f"{names.listing('site')}; {names.listing('body')}")
    return tuple(config.trace)


def make_costs(kin: Kinematics, terms: tuple[Term, ...]):
    """``(running_cost, terminal_cost)`` of the compiled terms (pure ``jnp``)."""
    frames = tuple(dict.fromkeys(f for t in terms for f in t.frames))
    moving = tuple(dict.fromkeys(f for t in terms for f in t.moving))
    last = tuple(t for t in terms if t.spec.in_terminal)
    last_frames = tuple(dict.fromkeys(f for t in last for f in t.frames))
    last_moving = tuple(dict.fromkeys(f for t in last for f in t.moving))

    def total(selected, fr, mv, qpos, qvel, ctrl, params):
        poses = kin.poses(qpos, fr)
        vels = kin.velocities(qpos, qvel, mv) if mv else {}
        out = 0.0
        for t in selected:
            out = out + t.cost(poses, vels, qpos, qvel, ctrl, params["terms"][t.name])
        return out

    def running_cost(qpos: Array, qvel: Array, ctrl: Array, params: dict) -> Array:
        return total(terms, frames, moving, qpos, qvel, ctrl, params)

    def terminal_cost(qpos: Array, qvel: Array, params: dict) -> Array:
        if not last:
            return 0.0 * qpos[0]
        ctrl = qpos[:0]
        return params["terminal_weight"] * total(last, last_frames, last_moving, qpos, qvel,
                                                 ctrl, params)

    return running_cost, terminal_cost


def build(config: MjcfConfig) -> Task:
    """The task of a validated config."""
    mf = load_model(model_path(config), pin=config.model_sha256)
    model = mf.model
    names = Names(model, str(mf.path))
    _check_controls(model, names)
    terms = tuple(compile_term(t, i, names) for i, t in enumerate(config.terms))
    labels = [t.name for t in terms]
    twice = sorted({n for n in labels if labels.count(n) > 1})
    if twice:
        raise fail(f"cost: two terms are named {twice[0]!r} (an unnamed term is named "
                   "<kind><index>): rename one")
    kin = Kinematics(model)
    running_cost, terminal_cost = make_costs(kin, terms)
    specs = error_specs(terms)
    starts = InitialStates(model, names, config.initial)
    starts.check()
    params = {"terminal_weight": config.terminal_weight,
              "terms": {t.name: t.params() for t in terms}}
    goals = ", ".join(f"{s.name} < {s.goal:g}" + (f" {s.unit}" if s.unit else "")
                      for s in specs if s.goal is not None)
    return Task(
        name="mjcf",
        make_model=mf.make_model,
        running_cost=running_cost,
        terminal_cost=terminal_cost,
        initial_state=starts.initial_state_fn(),
        errors=make_errors(kin, terms),
        error_specs=specs,
        goal_reached=rd.goal_region(*specs),
        failed=make_failed(config.failure),
        params=rd.as_params(params),
        default_sampler="mjcf",
        summary=(f"MJCF task {mf.path.name} (sha256 {mf.sha256[:12]}): {len(terms)} cost "
                 f"terms; goal {goals}"),
        render_camera=_camera(config, names),
        trace_sites=_trace(config, names),
        provenance={"model": str(mf.path), "model_sha256": mf.sha256},
    )


@plugin(MjcfConfig, summary="A task from a MuJoCo model file (MJCF) and a declarative cost")
def mjcf(config: MjcfConfig) -> Task:
    """A task from a MuJoCo model file (MJCF) and a declarative cost."""
    return build(config)


__all__ = ["build", "make_costs", "mjcf"]
