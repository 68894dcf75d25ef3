"""Where the ``mjx`` backend's replan time goes, against a minimal reference planner.

Usage::

    python benchmarks/mjx_profile.py [-K 128] [-R 4 -R 16] [--repeats 10] [--horizon 0.5]
                                     [--task pusht] [--variants] [--stages] [--hlo]
                                     [--skip-zero-damping]

On a GPU (the same command; JAX picks the device)::

    python benchmarks/mjx_profile.py -R 16 -R 64 --repeats 20 --variants --stages --hlo

The workload is ``riskdr bench``'s (:func:`riskdr_core.tools.bench.workload`): predictive sampling
(σ = 0.4), ``K`` tapes, 0.5 s horizon (``H = 50`` planner steps), 6 zero-order knots, ``R``
domains of the task's sampler, seed 1's state and domains. Per ``R`` it prints one JSON
object with the median wall times (ms, ``*_ms``) of these jitted calls, timed in turn in
every repeat (so all see the same machine load) with a fresh sampling key per repeat:

* ``replan``: riskdr's planner step (``jax.jit(planner.step)``), as ``riskdr bench`` times it;
* ``reference``: a minimal planner step written from the algorithm, independently of
  riskdr's planner: sample ``K - 1`` Gaussian knot tapes around the nominal (tape 0 is the
  nominal), zero-order hold on the planner grid, ``vmap`` over domains (the randomized model
  fields as ``in_axes``, the rest of the model a constant) × tapes of a ``lax.scan`` of
  ``mjx.step`` with the task's running cost summed along, terminal cost, mean over domains,
  ``argmin``, the best tape becomes the nominal;
* ``floor``: ``riskdr bench``'s physics floor: the same ``K·R`` rollouts, no sampling, no
  costs, on the tapes of that repeat's replan;
* ``rollout``: the backend's ``run`` (the rollouts with costs) on those tapes;
* ``propose`` / ``update``: the planner's sampling and its risk + SPC update;
* ``domains``: drawing ``R`` domains and batching them into the model (once per episode
  seed, not per replan).

``replan_over_reference``, ``replan_over_floor`` and ``reference_over_floor`` are medians of
the per-repeat ratios (adjacent calls, which cancels most of a shared machine's load swings).

``--variants`` adds floors of the same rollouts written other ways (``floor_<name>_ms``, their
ratio to ``floor`` and the largest difference of their final ``qpos``): ``arg`` (the whole
batched model a traced argument of the jitted call instead of constants but the randomized
fields; how the ``mjx`` backend ran when ``jax.jit(planner.step)`` was called with the
batched model), ``flat`` (one ``vmap`` over ``R·K`` states, the domain fields repeated per tape),
``unroll2`` / ``unroll5`` (``lax.scan(unroll=...)``) and ``noeulerdamp`` (the Euler
integrator's implicit-damping refactorization disabled; the same result where no DOF has
damping).

``--stages`` adds ``stages_ms``: one ``mjx.step`` on the ``K·R`` states of the middle of the
first replan's rollouts (contacts active), split into MJX's pipeline stages, each jitted
alone and timed on the previous stage's output (medians), ``dispatch`` (a call that does no
work on the same batch: each stage's share of call overhead), ``excess`` (each stage minus
``dispatch``: its work), ``sum`` and ``step`` (one fused, jitted ``mjx.step``). It uses
MJX's internal modules (``mujoco.mjx._src``); if they move, it is skipped with a note.

``--hlo`` adds ``hlo``: per call, the number of jaxpr equations (sub-jaxprs included) and of
instructions in the optimized HLO that XLA compiled.

``--skip-zero-damping`` runs riskdr's side (``replan``, ``rollout``, ``floor`` and its
variants) with the ``mjx`` backend's ``skip_zero_damping = true``; the reference stays
plain MJX.

Timings on a shared machine are noisy: compare the ratios, not the absolute numbers.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np

from riskdr_core import import_mjx
from riskdr_core.experiment.resolve import resolve
from riskdr_core.tools import bench


def reference_planner(mjx: Any, mj_model: Any, task: Any, K: int, H: int, dt: float,
                      knots: int, sigma: float, low: np.ndarray, high: np.ndarray
                      ) -> Callable[..., tuple[jax.Array, jax.Array]]:
    """A minimal predictive-sampling step: ``(mean (n, nu), theta, qpos, qvel, key, task_params)
    -> (new mean (n, nu), domain-mean costs (K,))``; ``theta`` maps model fields to
    ``(R, *shape)``.

    Written from the algorithm: Gaussian knots, zero-order hold, ``vmap`` domains × tapes of
    ``lax.scan(mjx.step)``, mean over domains, argmin.
    """
    model = mjx.put_model(mj_model, impl="jax")
    data0 = mjx.make_data(model)
    horizon = H * dt
    # zero-order hold: knot i holds on [i T / n, (i + 1) T / n)
    seg = np.minimum((np.arange(H) * dt * knots / horizon + 1e-9).astype(int), knots - 1)
    lo, hi = jnp.asarray(low), jnp.asarray(high)

    def cost_of(m: Any, u: jax.Array, qpos: jax.Array, qvel: jax.Array, tp: Any
                ) -> jax.Array:
        def body(carry: tuple[Any, jax.Array], u_t: jax.Array
                 ) -> tuple[tuple[Any, jax.Array], None]:
            d, total = carry
            total = total + task.running_cost(d.qpos, d.qvel, u_t, tp)
            return (mjx.step(m, d.replace(ctrl=u_t)), total), None

        (d, total), _ = jax.lax.scan(body, (data0.replace(qpos=qpos, qvel=qvel),
                                            jnp.zeros((), jnp.float32)), u)
        return total + task.terminal_cost(d.qpos, d.qvel, tp)

    def step(mean: jax.Array, theta: dict[str, jax.Array], qpos: jax.Array,
             qvel: jax.Array, key: jax.Array, tp: Any) -> tuple[jax.Array, jax.Array]:
        noise = sigma * jax.random.normal(key, (K - 1, *mean.shape), mean.dtype)
        samples = jnp.clip(jnp.concatenate([mean[None], mean + noise]), lo, hi)
        controls = samples[:, seg]  # (K, H, nu)

        def in_domain(theta_r: dict[str, jax.Array]) -> jax.Array:
            m = model.replace(**theta_r)
            return jax.vmap(cost_of, in_axes=(None, 0, None, None, None))(
                m, controls, qpos, qvel, tp)

        costs = jax.vmap(in_domain)(theta).mean(0)  # (R, K) -> (K,)
        costs = jnp.where(jnp.isfinite(costs), costs, jnp.inf)
        return samples[jnp.argmin(costs)], costs

    return step


def _floor_variant(mjx: Any, model: Any, fields: tuple[str, ...], qpos: jax.Array,
                   qvel: jax.Array, K: int, R: int, name: str
                   ) -> Callable[[dict[str, jax.Array], jax.Array], jax.Array]:
    """The bare rollouts ``(theta, tapes (K, H, nu)) -> final qpos``, written as ``name``."""
    unroll = {"unroll2": 2, "unroll5": 5}.get(name, 1)
    if name == "noeulerdamp":
        from mujoco.mjx._src.types import DisableBit

        opt = model.opt.replace(disableflags=model.opt.disableflags | DisableBit.EULERDAMP)
        model = model.replace(opt=opt)
    data0 = mjx.make_data(model)

    def one(m: Any, u: jax.Array) -> jax.Array:
        def body(d: Any, u_t: jax.Array) -> tuple[Any, None]:
            return mjx.step(m, d.replace(ctrl=u_t)), None

        d, _ = jax.lax.scan(body, data0.replace(qpos=qpos, qvel=qvel), u, unroll=unroll)
        return d.qpos

    if name == "flat":
        def flat(theta: dict[str, jax.Array], u: jax.Array) -> jax.Array:
            per = {k: jnp.repeat(v, K, axis=0) for k, v in theta.items()}
            return jax.vmap(lambda t, x: one(model.replace(**t), x))(
                per, jnp.tile(u, (R, 1, 1)))

        return jax.jit(flat)

    if name == "arg":  # the whole model a traced argument, only the fields batched
        axes = jax.tree.map(lambda _: None, model).replace(**{k: 0 for k in fields})

        jitted = jax.jit(lambda m, u: jax.vmap(jax.vmap(one, in_axes=(None, 0)),
                                                  in_axes=(axes, None))(m, u))
        return lambda theta, u: jitted(model.replace(**theta), u)

    def nested(theta: dict[str, jax.Array], u: jax.Array) -> jax.Array:
        return jax.vmap(lambda t: jax.vmap(lambda x: one(model.replace(**t), x))(u))(theta)

    return jax.jit(nested)


VARIANTS = ("arg", "flat", "unroll2", "unroll5", "noeulerdamp")


def _stage_fns(mjx: Any) -> list[tuple[str, Callable[[Any, Any], Any]]]:
    """MJX's ``step`` (JAX implementation, Euler) as a list of named stages."""
    from mujoco.mjx._src import (
        collision_driver,
        constraint,
        forward,
        passive,
        sensor,
        smooth,
        solver,
    )

    def velocity_products(m: Any, d: Any) -> Any:
        return d.tree_replace({
            "_impl.actuator_velocity": d._impl.actuator_moment @ d.qvel,
            "_impl.ten_velocity": d._impl.ten_J @ d.qvel})

    def dispatch(m: Any, d: Any) -> Any:  # no work: the cost of one call on the batch
        return d.replace(time=d.time + 0.0)

    return [
        ("dispatch", dispatch), ("kinematics", smooth.kinematics), ("com_pos", smooth.com_pos),
        ("camlight", smooth.camlight), ("tendon", smooth.tendon), ("crb", smooth.crb),
        ("tendon_armature", smooth.tendon_armature), ("factor_m", smooth.factor_m),
        ("collision", collision_driver.collision),
        ("make_constraint", constraint.make_constraint),
        ("transmission", smooth.transmission), ("sensor_pos", sensor.sensor_pos),
        ("velocity_products", velocity_products), ("com_vel", smooth.com_vel),
        ("passive", passive.passive), ("rne", smooth.rne),
        ("tendon_bias", smooth.tendon_bias), ("sensor_vel", sensor.sensor_vel),
        ("actuation", forward.fwd_actuation), ("acceleration", forward.fwd_acceleration),
        ("solve", solver.solve), ("sensor_acc", sensor.sensor_acc),
        ("euler", forward.euler),
    ]


def _timed(fn: Callable[..., Any], *args: Any) -> float:
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    return time.perf_counter() - t0


def _count_eqns(jaxpr: Any) -> int:
    n = 0
    for eqn in jaxpr.eqns:
        n += 1
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            n += _count_eqns(sub)
    return n


def _hlo_size(fn: Callable[..., Any], *args: Any) -> dict[str, int]:
    jitted = fn if hasattr(fn, "lower") else jax.jit(fn)
    text = jitted.lower(*args).compile().as_text() or ""
    instructions = sum(1 for line in text.splitlines() if " = " in line)
    return {"jaxpr_eqns": _count_eqns(jax.make_jaxpr(fn)(*args).jaxpr),
            "hlo_instructions": instructions}


def profile(samples: int, domains: int, repeats: int, horizon: float, knots: int,
            task: str, variants: bool, stages: bool, hlo: bool,
            skip_zero_damping: bool = False) -> dict[str, Any]:
    """One profile (see the module docstring); returns a JSON-ready dict."""
    mjx = import_mjx()
    w = bench.workload("mjx", samples, domains, horizon, knots,
                       {"skip_zero_damping": skip_zero_damping}, 1, task)
    planner, mj_model, params = w["planner"], w["mj_model"], w["params"]
    rollout = planner.rollout
    K, R, H = samples, max(domains, 1), planner.spec.num_steps
    theta = w["theta"]
    models = rollout.prepare(theta)
    state = planner.init(params)
    qpos, qvel = jnp.asarray(w["qpos"]), jnp.asarray(w["qvel"])
    keys = bench.call_keys(w["key"], repeats + 2)
    tapes = bench.replan_tapes(planner, state, params, keys)
    fields = tuple(theta)

    step = bench.jitted_replan(planner)
    run = jax.jit(rollout.run)
    propose = jax.jit(planner.propose)
    update = jax.jit(planner.update)
    sigma = float(params.spc["sigma"])
    ref = jax.jit(reference_planner(mjx, mj_model, planner.task, K, H, planner.spec.dt,
                                    knots, sigma, planner.ctrl_low, planner.ctrl_high))

    floor = _floor_variant(mjx, rollout.model, fields, qpos, qvel, K, R, "const")
    sampler = resolve(w["cfg"]).sampler
    k_dom = jax.random.PRNGKey(7)
    draw = jax.jit(lambda k: {f: getattr(rollout.prepare(sampler.sample(k, mj_model, R)), f)
                              for f in fields})

    mean0 = state.mean
    tp = params.task
    running0, terminal0 = run(models, qpos, qvel, tapes[0], tp)
    samples0 = propose(state, params, keys[0])[0]
    calls: dict[str, Callable[[int], Any]] = {
        "replan": lambda i: step(state, params, models, qpos, qvel, keys[i]),
        "reference": lambda i: ref(mean0, theta, qpos, qvel, keys[i], tp),
        "floor": lambda i: floor(theta, tapes[i]),
        "rollout": lambda i: run(models, qpos, qvel, tapes[i], tp),
        "propose": lambda i: propose(state, params, keys[i]),
        "update": lambda i: update(state, params, samples0, running0, terminal0),
        "domains": lambda i: draw(jax.random.fold_in(k_dom, i)),
    }
    if variants:
        for name in VARIANTS:
            f = _floor_variant(mjx, rollout.model, fields, qpos, qvel, K, R, name)
            calls[f"floor_{name}"] = lambda i, f=f: f(theta, tapes[i])
    compile_s = {}
    for name, call in calls.items():
        compile_s[name] = round(_timed(call, 0), 2)
        call(1)
    # the same tapes give the same final states whichever way the floor is written
    base = np.asarray(floor(theta, tapes[1]))
    agree = {name: float(np.max(np.abs(np.asarray(calls[name](1)).reshape(base.shape)
                                       - base)))
             for name in calls if name.startswith("floor_")}
    times: dict[str, list[float]] = {name: [] for name in calls}
    for i in range(2, repeats + 2):
        for name, call in calls.items():
            times[name].append(_timed(call, i))
    t = {k: np.asarray(v) for k, v in times.items()}
    out: dict[str, Any] = {
        "task": task, "samples": K, "domains": domains, "horizon_steps": H,
        "repeats": repeats, "device": _device(), "skip_zero_damping": skip_zero_damping,
        **{f"{k}_ms": round(float(np.median(v)) * 1e3, 3) for k, v in t.items()},
        "replan_over_reference": float(np.median(t["replan"] / t["reference"])),
        "replan_over_floor": float(np.median(t["replan"] / t["floor"])),
        "reference_over_floor": float(np.median(t["reference"] / t["floor"])),
        "compile_s": compile_s, "jax": jax.__version__,
    }
    for name in calls:
        if name.startswith("floor_"):
            out[f"{name}_over_floor"] = float(np.median(t[name] / t["floor"]))
            out[f"{name}_max_abs_dqpos"] = agree[name]
    if stages:
        out["stages_ms"] = _stages(mjx, rollout, models, qpos, qvel, tapes[0], repeats)
    if hlo:
        out["hlo"] = {
            "replan": _hlo_size(step, state, params, models, qpos, qvel, keys[0]),
            "reference": _hlo_size(ref, mean0, theta, qpos, qvel, keys[0], tp),
            "floor": _hlo_size(floor, theta, tapes[0]),
            "rollout": _hlo_size(rollout.run, models, qpos, qvel, tapes[0], tp),
        }
    return out


def _stages(mjx: Any, rollout: Any, models: Any, qpos: jax.Array, qvel: jax.Array,
            tapes: jax.Array, repeats: int) -> dict[str, float] | str:
    """Per-stage medians (ms) of one ``mjx.step`` on the ``K·R`` mid-horizon states."""
    try:
        stage_list = _stage_fns(mjx)
    except (ImportError, AttributeError) as exc:
        return f"skipped: MJX internals not found ({exc})"
    model, axes = rollout.model, rollout.in_axes
    data0 = mjx.make_data(model)
    half = tapes.shape[1] // 2

    def mid(m: Any, u: jax.Array) -> Any:
        def body(d: Any, u_t: jax.Array) -> tuple[Any, None]:
            return mjx.step(m, d.replace(ctrl=u_t)), None

        d, _ = jax.lax.scan(body, data0.replace(qpos=qpos, qvel=qvel), u[:half])
        return d.replace(ctrl=u[half])

    batch = lambda f: jax.jit(jax.vmap(jax.vmap(f, in_axes=(None, 0)),  # noqa: E731
                                       in_axes=(axes, 0)))
    d = batch(mid)(models, jnp.broadcast_to(tapes, (_num_domains(models, axes),
                                                    *tapes.shape)))
    fns = [(name, batch(f)) for name, f in stage_list]
    inputs = []
    for _, f in fns:  # compile and record each stage's input
        inputs.append(d)
        d = jax.block_until_ready(f(models, d))
    times = {name: [] for name, _ in fns}
    for _ in range(max(3, repeats)):
        for (name, f), x in zip(fns, inputs, strict=True):
            times[name].append(_timed(f, models, x))
    whole = batch(mjx.step)
    jax.block_until_ready(whole(models, inputs[0]))
    step_t = [_timed(whole, models, inputs[0]) for _ in range(max(3, repeats))]
    med = {name: float(np.median(v)) * 1e3 for name, v in times.items()}
    base = med.pop("dispatch")
    out: dict[str, Any] = {"dispatch": round(base, 3)}
    out.update({name: round(v, 3) for name, v in med.items()})
    out["excess"] = {name: round(v - base, 3) for name, v in med.items()}
    out["sum"] = round(sum(med.values()), 3)
    out["step"] = round(float(np.median(step_t)) * 1e3, 3)
    return out


def _num_domains(models: Any, axes: Any) -> int:
    batched = [leaf for leaf, ax in zip(jax.tree.leaves(models), jax.tree.leaves(
        axes, is_leaf=lambda x: x is None), strict=True) if ax == 0]
    return int(batched[0].shape[0])


def _device() -> str:
    dev = jax.devices()[0]
    return f"{dev.platform}: {bench.cpu_name()}" if dev.platform == "cpu" else \
        f"{dev.platform}: {dev.device_kind}"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("-K", "--samples", type=int, default=128)
    p.add_argument("-R", "--domains", type=int, action="append")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--horizon", type=float, default=0.5)
    p.add_argument("--knots", type=int, default=6)
    p.add_argument("--task", default="pusht")
    p.add_argument("--variants", action="store_true")
    p.add_argument("--stages", action="store_true")
    p.add_argument("--hlo", action="store_true")
    p.add_argument("--skip-zero-damping", action="store_true")
    a = p.parse_args(argv)
    if a.samples < 2 or a.repeats < 1:
        print("mjx_profile: -K must be >= 2 and --repeats >= 1", file=sys.stderr)
        return 2
    for r in a.domains or [4, 16]:
        if r < 1:
            print("mjx_profile: -R must be >= 1 (the reference has no nominal-only mode)",
                  file=sys.stderr)
            return 2
        print(json.dumps(profile(a.samples, r, a.repeats, a.horizon, a.knots, a.task,
                                 a.variants, a.stages, a.hlo, a.skip_zero_damping)),
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
