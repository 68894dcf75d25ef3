"""Cheap contract checks that :func:`riskdr_core.load` runs on every plugin it builds.

A plugin that builds the right record but computes the wrong thing (a risk operator that
returns ``(K, R)``, weights with NaN) would otherwise pass loading and fail deep inside a
jitted planner step with a long JAX traceback. Each probe calls the plugin's functions once,
eagerly, on a tiny input and returns a one-line description of the first broken rule, or
``""``. Results are cached per function and params, so loading a plugin twice probes once.

* ``risk``: costs ``(3, 4)`` and ``(3, 1)`` must give finite ``(3,)`` scores.
* ``weights``: scores ``(4,)`` with one ``+inf`` must give finite, non-negative weights
  ``(4,)``, not all zero.
* ``spc``: ``init`` on a ``(3, 2)`` mean, ``ask`` for 4 samples ``(4, 3, 2)``, and ``tell``
  with finite scores must keep the mean's shape and report weights ``(4,)``.

Samplers, tasks and backends need a MuJoCo model to run and are checked when a run builds
them.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

_CACHE: dict[tuple[Any, ...], str] = {}


def _shape(x: Any) -> tuple[int, ...] | str:
    return tuple(np.shape(x)) if hasattr(x, "shape") else type(x).__name__


def _finite(x: Any) -> bool:
    return bool(np.all(np.isfinite(np.asarray(x, dtype=np.float64))))


def _risk(op: Any) -> str:
    for costs in (np.array([[1.0, 2.0, 3.0, 4.0], [0.5, -1.0, 2.0, 8.0], [3.0, 3.0, 3.0, 3.0]],
                           np.float32), np.array([[1.0], [2.0], [-3.0]], np.float32)):
        out = op.aggregate(jnp.asarray(costs), op.params)
        if _shape(out) != (3,):
            return f"costs of shape {costs.shape} gave shape {_shape(out)}, expected (3,)"
        if not _finite(out):
            return f"finite costs of shape {costs.shape} gave non-finite scores {out}"
    return ""


def _weights(w: Any) -> str:
    scores = jnp.asarray([0.5, 1.0, 2.0, jnp.inf], jnp.float32)
    out = w.weights(scores, w.params)
    if _shape(out) != (4,):
        return f"scores of shape (4,) gave weights of shape {_shape(out)}, expected (4,)"
    arr = np.asarray(out, np.float64)
    if not _finite(arr) or np.any(arr < 0) or not np.any(arr > 0):
        return f"scores [0.5, 1, 2, inf] gave weights {arr}; they must be finite, >= 0 " \
               "and not all zero"
    return ""


def _spc(alg: Any) -> str:
    mean = jnp.zeros((3, 2), jnp.float32)
    state = alg.init(mean, alg.params)
    samples = alg.ask(jax.random.PRNGKey(0), state, alg.params, 4)
    if _shape(samples) != (4, 3, 2):
        return f"ask(..., num_samples=4) on a (3, 2) mean gave shape {_shape(samples)}, " \
               "expected (4, 3, 2)"
    new, info = alg.tell(state, samples, jnp.asarray([3.0, 1.0, 2.0, 4.0]), alg.params)
    if _shape(new.mean) != (3, 2):
        return f"tell changed the mean's shape (3, 2) to {_shape(new.mean)}"
    if _shape(info.weights) != (4,):
        return f"tell reported weights of shape {_shape(info.weights)}, expected (4,)"
    if not _finite(new.mean):
        return "tell with finite scores gave a non-finite mean"
    return ""


_PROBES = {"risk": (_risk, lambda o: (o.aggregate,)),
           "weights": (_weights, lambda o: (o.weights,)),
           "spc": (_spc, lambda o: (o.init, o.ask, o.tell))}


def probe(group: str, obj: Any) -> str:
    """The first contract violation of a built plugin object of ``group``, or ``""``."""
    if group not in _PROBES:
        return ""
    check, funcs = _PROBES[group]
    if any(isinstance(x, jax.core.Tracer) for x in jax.tree.leaves(obj.params)):
        return ""  # built from traced values inside a transformation: nothing concrete to probe
    with jax.ensure_compile_time_eval():  # load() may run while a jit is tracing
        return _probe(group, obj, check, funcs)


def _probe(group: str, obj: Any, check: Any, funcs: Any) -> str:
    leaves = [np.asarray(x).tolist() for x in jax.tree.leaves(obj.params)]
    try:
        key = (group, *funcs(obj), repr(jax.tree.structure(obj.params)), repr(leaves))
        hash(key)
    except TypeError:  # unhashable functions: probe every time
        key = None
    if key is not None and key in _CACHE:
        return _CACHE[key]
    try:
        problem = check(obj)
    except (Exception, SystemExit) as exc:  # the plugin's own code failed on the probe input
        problem = f"probe raised {type(exc).__name__}: {' '.join(str(exc).split())[:300]}"
    if key is not None:
        _CACHE[key] = problem
    return problem
