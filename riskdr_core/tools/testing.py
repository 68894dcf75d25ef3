"""Conformance checks for task plugins: run them on your own task.

Each check loads a registered task by name (through the registry, as riskdr does), raises
``AssertionError`` with a message naming the task and the broken property, and returns what
it measured. riskdr's own suite (``tests/test_task_conformance.py``) runs them on every
registered task; a third-party package runs them on its task in its own tests::

    # tests/test_conformance.py of the package that registers task "cartpole"
    import pytest
    from riskdr_core.tools import testing
    @pytest.mark.parametrize("check", testing.CHECKS)
    def test_conformance(check):
        check("cartpole")

or all at once: ``testing.check_task("cartpole")``.

The checks:

* :func:`check_protocol`: the model builds at two timesteps; ``initial_state`` is jittable,
  vmappable and gives finite ``(nq,)`` / ``(nv,)`` arrays, collision-free (no contact
  deeper than 1 mm in MuJoCo); costs are finite scalars; ``errors`` returns exactly the
  declared errors (``error_specs``), non-negative scalars; ``goal_reached`` is a boolean
  scalar that holds at zero errors and not beyond any declared ``goal`` bound; ``params``
  are float arrays; the default sampler randomizes existing model fields with their shapes.
* :func:`check_determinism`: the same key gives the same initial state and domains, other
  keys give others, and a host rollout repeated gives identical costs.
* :func:`check_backend_agreement`: two backends (default MJX and native MuJoCo) roll out the
  same random tapes in the same randomized domains from the task's initial state; their
  total costs must agree within ``rtol`` (also from extra ``states``, e.g. in contact).

Sizes are tiny (K = 4 tapes, R = 2 domains, H = 15 steps) so each check takes seconds (plus
one MJX compile for the agreement check).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from riskdr_core.episode.core import theta_fields
from riskdr_core.protocols import Task
from riskdr_core.registry import load
from riskdr_core.spc.planner import control_limits

__all__ = ["CHECKS", "check_backend_agreement", "check_determinism", "check_protocol",
           "check_task", "random_controls"]

DT = 0.01
KEYS = (0, 1, 2, 3)


def _load(name: str, config: Mapping[str, Any] | None) -> Task:
    return load("tasks", name, **dict(config or {}))


def _require(ok: Any, name: str, what: str) -> None:
    if not bool(ok):
        raise AssertionError(f"task {name!r}: {what}")


def _finite_scalar(x: Any, name: str, what: str) -> float:
    a = np.asarray(x)
    _require(a.shape == (), name, f"{what} must be a scalar, got shape {a.shape}")
    _require(np.isfinite(a), name, f"{what} is not finite ({a})")
    return float(a)


def random_controls(model: Any, key: jax.Array, num: int, steps: int) -> jax.Array:
    """``(num, steps, nu)`` tapes: each tape holds one uniform draw in the control range for
    a third of the horizon at a time (piecewise constant, like the planner's knots)."""
    low, high = (np.asarray(x, np.float32) for x in control_limits(model))
    pieces = 3
    u = jax.random.uniform(key, (num, pieces, model.nu), minval=low, maxval=high)
    idx = np.minimum(np.arange(steps) * pieces // max(steps, 1), pieces - 1)
    return u[:, idx]


def check_protocol(name: str, config: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Protocol conformance of task ``name`` (see the module docstring)."""
    import mujoco

    task = _load(name, config)
    _require(isinstance(task, Task), name, "the plugin must build a riskdr_core.Task")
    model = task.make_model(DT)
    other = task.make_model(DT / 5)
    _require(abs(float(model.opt.timestep) - DT) < 1e-12, name,
             "make_model(timestep) must set opt.timestep")
    _require(abs(float(other.opt.timestep) - DT / 5) < 1e-12, name,
             "make_model(timestep) must set opt.timestep")
    nq, nv, nu = model.nq, model.nv, model.nu
    _require(nu > 0, name, "the model has no actuators")
    control_limits(model)  # raises ValueError on unlimited controls

    keys = jnp.stack([jax.random.PRNGKey(k) for k in KEYS])
    qpos, qvel = jax.jit(jax.vmap(task.initial_state))(keys)
    _require(qpos.shape == (len(KEYS), nq) and qvel.shape == (len(KEYS), nv), name,
             f"initial_state must return (nq,) = ({nq},) and (nv,) = ({nv},) arrays, got "
             f"{qpos.shape[1:]} and {qvel.shape[1:]}")
    _require(np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel)), name,
             "initial_state gave non-finite values")
    q1, _ = jax.jit(task.initial_state)(keys[0])
    np.testing.assert_allclose(np.asarray(q1), np.asarray(qpos[0]), rtol=1e-6, atol=1e-7,
                               err_msg=f"task {name!r}: jit and vmap initial states differ")

    data = mujoco.MjData(model)
    depth = 0.0
    for q, v in zip(np.asarray(qpos), np.asarray(qvel), strict=True):
        data.qpos[:], data.qvel[:] = q, v
        mujoco.mj_forward(model, data)
        if data.ncon:
            depth = max(depth, float(-np.min(data.contact.dist[:data.ncon])))
    _require(depth <= 1e-3, name, f"initial_state is not collision-free: a contact "
                                  f"{depth * 1e3:.2f} mm deep")

    leaves = jax.tree.leaves(task.params)
    _require(all(jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) for x in leaves), name,
             "params must be float arrays (traced, so that changing them never recompiles)")
    ctrl = jnp.zeros((nu,), qpos.dtype)
    run_c = jax.jit(task.running_cost)(qpos[0], qvel[0], ctrl, task.params)
    term_c = jax.jit(task.terminal_cost)(qpos[0], qvel[0], task.params)
    running = _finite_scalar(run_c, name, "running_cost")
    terminal = _finite_scalar(term_c, name, "terminal_cost")
    errs = jax.jit(task.errors)(qpos[0], qvel[0])
    _require(isinstance(errs, dict), name, "errors must return a dict")
    declared = task.error_names
    _require(sorted(errs) == sorted(declared), name,
             f"errors returns {sorted(errs)} but the task declares {list(declared)} "
             "(error_specs; the metrics read exactly those)")
    for key in declared:
        _require(_finite_scalar(errs[key], name, f"errors[{key!r}]") >= 0.0, name,
                 f"errors[{key!r}] must be non-negative")
    reached = jax.jit(task.goal_reached)(errs)
    _require(np.asarray(reached).shape == () and np.asarray(reached).dtype == np.bool_, name,
             f"goal_reached must return a boolean scalar, got {np.asarray(reached).dtype} "
             f"{np.asarray(reached).shape}")
    zero = {k: jnp.zeros(()) for k in declared}
    _require(bool(task.goal_reached(zero)), name, "goal_reached must hold at zero errors")
    for spec in task.error_specs:  # a declared goal bound is one the goal region keeps
        if spec.goal is not None:
            out = {**zero, spec.name: jnp.asarray(1.01 * spec.goal)}
            _require(not bool(task.goal_reached(out)), name,
                     f"goal_reached holds with {spec.name} = 1.01 x its declared goal "
                     f"{spec.goal} (ErrorSpec.goal must bound the goal region)")
    if task.failed is not None:
        failed = np.asarray(jax.jit(task.failed)(zero))
        _require(failed.shape == () and failed.dtype == np.bool_, name,
                 f"failed must return a boolean scalar, got {failed.dtype} {failed.shape}")
        _require(not bool(failed), name, "failed must not hold at zero errors (the goal)")

    sampler = load("samplers", task.default_sampler)
    fields = theta_fields(sampler, model)
    theta = jax.jit(lambda k: sampler.sample(k, model, 3))(jax.random.PRNGKey(0))
    for f in fields:
        _require(hasattr(model, f), name, f"default sampler randomizes unknown field {f!r}")
        want = (3, *np.shape(getattr(model, f)))
        _require(tuple(np.shape(theta[f])) == want, name,
                 f"sampler field {f!r} has shape {np.shape(theta[f])}, expected {want}")
        _require(np.all(np.isfinite(np.asarray(theta[f]))), name,
                 f"sampler field {f!r} is not finite")
    return {"nq": nq, "nv": nv, "nu": nu, "running": running, "terminal": terminal,
            "fields": fields, "initial_depth": depth}


def _rollout(task: Task, backend: str, model: Any, fields: tuple[str, ...]) -> Any:
    return load("backends", backend).make_rollout(task, model, fields)


def _inputs(task: Task, model: Any, num: int, steps: int, domains: int, seed: int
            ) -> tuple[Any, Any, Any, Any, tuple[str, ...]]:
    """The task's initial state for ``seed``, random tapes and ``domains`` sampled domains."""
    sampler = load("samplers", task.default_sampler)
    fields = theta_fields(sampler, model)
    k_init, k_u, k_dom = jax.random.split(jax.random.PRNGKey(seed), 3)
    qpos, qvel = jax.jit(task.initial_state)(k_init)
    u = random_controls(model, k_u, num, steps)
    theta = jax.jit(lambda k: sampler.sample(k, model, domains))(k_dom)
    return qpos, qvel, u, theta, fields


def _run(ro: Any, theta: Any, qpos: Any, qvel: Any, u: Any, params: Any) -> np.ndarray:
    run = jax.jit(ro.run) if ro.jittable else ro.run
    running, terminal = run(ro.prepare(theta), qpos, qvel, u, params)
    return np.asarray(running, np.float64).sum(-1) + np.asarray(terminal, np.float64)


def check_determinism(name: str, config: Mapping[str, Any] | None = None,
                      backend: str = "mujoco") -> dict[str, Any]:
    """Same key, same initial state, domains and rollout costs; other keys, other states."""
    task = _load(name, config)
    model = task.make_model(DT)
    init = jax.jit(task.initial_state)
    a, b = init(jax.random.PRNGKey(7)), init(jax.random.PRNGKey(7))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y),
                                      err_msg=f"task {name!r}: initial_state(key) differs "
                                              "between calls with the same key")
    states = [np.asarray(init(jax.random.PRNGKey(k))[0]) for k in (11, 12, 13)]
    _require(any(not np.array_equal(states[0], s) for s in states[1:]), name,
             "initial_state gives the same state for every key")
    sampler = load("samplers", task.default_sampler)
    sample = jax.jit(lambda k: sampler.sample(k, model, 2))
    t1, t2 = sample(jax.random.PRNGKey(5)), sample(jax.random.PRNGKey(5))
    for f in t1:
        np.testing.assert_array_equal(np.asarray(t1[f]), np.asarray(t2[f]),
                                      err_msg=f"task {name!r}: sampler field {f!r} differs "
                                              "for the same key")
    qpos, qvel, u, theta, fields = _inputs(task, model, 4, 15, 2, 0)
    ro = _rollout(task, backend, model, fields)
    j1 = _run(ro, theta, qpos, qvel, u, task.params)
    j2 = _run(ro, theta, qpos, qvel, u, task.params)
    np.testing.assert_array_equal(j1, j2, err_msg=f"task {name!r}: repeated {backend} "
                                                  "rollouts differ")
    return {"totals": j1}


def check_backend_agreement(name: str, config: Mapping[str, Any] | None = None,
                            backends: tuple[str, str] = ("mjx", "mujoco"), *,
                            num: int = 4, steps: int = 15, domains: int = 2, seed: int = 0,
                            states: Sequence[tuple[Any, Any]] = (),
                            rtol: float = 0.1) -> dict[str, Any]:
    """Total costs ``(num, domains)`` of two backends on the same tapes and domains agree.

    The rollouts start from the task's initial state for ``seed`` and from each of
    ``states`` (``(qpos, qvel)`` pairs, e.g. states in contact), all on one rollout per
    backend (one compile). The relative error is ``|Ja - Jb| / max(|Ja|, 1e-3)``; its
    maximum over tapes, domains and states must stay below ``rtol`` (float32 MJX against
    float64 MuJoCo through contacts drifts by a few percent over tens of steps). Returns the
    totals per state and the maximum relative error.
    """
    task = _load(name, config)
    model = task.make_model(DT)
    qpos, qvel, u, theta, fields = _inputs(task, model, num, steps, domains, seed)
    starts = [(qpos, qvel), *states]
    totals: list[list[np.ndarray]] = [[], []]
    for i, b in enumerate(backends):
        ro = _rollout(task, b, model, fields)
        run = jax.jit(ro.run) if ro.jittable else ro.run
        models = ro.prepare(theta)
        for q, v in starts:
            running, terminal = run(models, jnp.asarray(q, jnp.float32),
                                    jnp.asarray(v, jnp.float32), u, task.params)
            totals[i].append(np.asarray(running, np.float64).sum(-1)
                             + np.asarray(terminal, np.float64))
        ro.release()
    rel = 0.0
    for ja, jb in zip(*totals, strict=True):
        _require(ja.shape == jb.shape == (num, domains), name,
                 f"rollout totals have shapes {ja.shape}, {jb.shape}, expected "
                 f"{(num, domains)}")
        _require(np.all(np.isfinite(ja)) and np.all(np.isfinite(jb)), name,
                 f"non-finite rollout costs on {backends}")
        rel = max(rel, float(np.max(np.abs(ja - jb) / np.maximum(np.abs(ja), 1e-3))))
    _require(rel < rtol, name, f"{backends[0]} and {backends[1]} total costs differ by "
                               f"{rel:.3g} (relative), more than {rtol}")
    return {"totals": totals, "max_rel_error": rel}


CHECKS: tuple[Callable[..., dict[str, Any]], ...] = (
    check_protocol, check_determinism, check_backend_agreement)
"""Every check, each callable as ``check(task_name)``."""


def check_task(name: str, config: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Run every check of :data:`CHECKS` on task ``name``; returns their results by name."""
    return {c.__name__: c(name, config) for c in CHECKS}
