"""Plugin checks at a run's real sizes, before any output is written.

The load-time probe (:mod:`riskdr_core.probe`) calls a plugin once on tiny inputs
(``K = 3``, ``R = 4``). A plugin can pass it and still break at the sizes a run uses: a risk
operator that returns ``(3,)`` whatever ``K`` is, one that cannot be ``vmap``-ed, a sampler
that returns a field of the wrong shape or names a field the task's model lacks, an update
whose weights are not ``(K,)``. Left alone, these fail deep inside a jitted episode, in MJX
or in MuJoCo's C code, with a long traceback.

:func:`resolve <riskdr_core.experiment.resolve.resolve>` runs these checks once per plugin
and size: each traces the plugin with :func:`jax.eval_shape` on the run's shapes (nothing is
computed), for one seed and ``vmap``-ed over seeds as episodes call it, and compares what
comes out with the protocol. A failure, or an exception the plugin raises while traced, is
a :class:`~riskdr_core.errors.PluginLoadError` whose one-line message names the plugin, the
sizes and what is wrong. A plugin's own :class:`~riskdr_core.errors.RiskdrError` (e.g. a
sampler rule naming a field the model lacks) passes through unchanged.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from riskdr_core.episode.metrics import nonfinite_warning
from riskdr_core.errors import PluginLoadError, RiskdrError
from riskdr_core.experiment.config import PLUGIN_GROUPS, PluginRef, RunConfig
from riskdr_core.faults import describe_exception
from riskdr_core.protocols import DomainSampler, RiskOperator, SPCAlgorithm
from riskdr_core.registry import plugin_label
from riskdr_core.spc.planner import PlannerSpec, aggregate

SEEDS = 2
"""The seed axis :func:`_traced` adds: episodes ``vmap`` the plugins over their seeds."""


def _shape(x: Any) -> tuple[int, ...]:
    return tuple(np.shape(x))


def _traced(label: str, sizes: str, fn: Callable[..., Any],
            *args: jax.ShapeDtypeStruct) -> Any:
    """``jax.eval_shape(fn, *args)``, and of ``jax.vmap(fn)`` over a leading seed axis of
    every arg (as an episode calls the plugin for several seeds at once); the exceptions
    of either in one line. Returns the unbatched result's shapes."""
    try:
        out = jax.eval_shape(fn, *args)
        jax.eval_shape(jax.vmap(fn), *(jax.ShapeDtypeStruct((SEEDS, *a.shape), a.dtype)
                                       for a in args))
    except RiskdrError:
        raise
    except Exception as exc:
        raise PluginLoadError(f"{label} fails at this run's sizes ({sizes}): "
                              f"{describe_exception(exc)}") from exc
    return out


def check_risk(op: RiskOperator, name: str, spec: PlannerSpec, domains: int) -> None:
    """Trace risk operator ``op`` (plugin ``name``) as the planner calls it: per-domain costs
    ``(K, R)`` (``R = 1`` for ``domains = 0``, the nominal) of ``H`` running steps and a
    terminal cost, in ``spec.risk_mode``; the scores must be floats of shape ``(K,)``.

    Raises:
      PluginLoadError: it raised while traced, or its scores have another shape or dtype.
    """
    K, R, H = spec.num_samples, max(domains, 1), spec.num_steps
    label = plugin_label("risk", name)
    sizes = f"K = {K}, R = {R}"
    running = jax.ShapeDtypeStruct((K, R, H), jnp.float32)
    terminal = jax.ShapeDtypeStruct((K, R), jnp.float32)
    params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), op.params)
    out = _traced(label, sizes, lambda r, t: aggregate((op,), jnp.int32(0), (params,), r, t,
                                                       spec.risk_mode), running, terminal)
    if _shape(out) != (K,) or not jnp.issubdtype(out.dtype, jnp.floating):
        raise PluginLoadError(f"{label} breaks the riskdr_core.RiskOperator contract at "
                              f"this run's sizes: costs of shape ({K}, {R}) gave scores of "
                              f"shape {_shape(out)} ({out.dtype}), expected ({K},) floats")


def check_draws(sampler: DomainSampler, name: str, model: Any, domains: int) -> None:
    """Trace sampler ``sampler`` (plugin ``name``) as an episode draws from it: ``R`` domains
    (``domains``; none for 0) and one true model, on the task's native ``MjModel``. Every
    field it returns must be an array field of ``model``, of shape ``(num, *field.shape)``.

    Raises:
      PluginLoadError: it raised while traced, named a field the model lacks, or returned
        a field of the wrong shape.
    """
    label = plugin_label("samplers", name)
    draws = [(sampler.sample, n) for n in dict.fromkeys((domains, 1)) if n > 0]
    if sampler.sample_true is not None:
        draws.append((sampler.sample_true, 1))
    for draw, num in draws:
        theta = _traced(label, f"{num} domain(s)", lambda k, d=draw, n=num: d(k, model, n),
                        jax.ShapeDtypeStruct((2,), jnp.uint32))
        if not isinstance(theta, Mapping):
            raise PluginLoadError(f"{label}: sample() returned a {type(theta).__name__}, "
                                  "expected a mapping of model field name -> array")
        for field, value in theta.items():
            base = getattr(model, str(field), None)
            if not isinstance(base, np.ndarray):
                raise PluginLoadError(f"{label} randomizes {field!r}, which is not an array "
                                      "field of the task's MuJoCo model (e.g. geom_friction, "
                                      "body_mass)")
            want = (num, *base.shape)
            if _shape(value) != want:
                raise PluginLoadError(f"{label}: theta[{field!r}] for {num} domain(s) has "
                                      f"shape {_shape(value)}, expected {want} (num, "
                                      f"*model.{field}.shape)")


def check_update(spc: SPCAlgorithm, name: str, spec: PlannerSpec, nu: int) -> None:
    """Trace SPC algorithm ``spc`` (plugin ``name``) through one replan at the run's sizes:
    ``init`` on a ``(n, nu)`` tape, ``ask`` for ``K`` tapes ``(K, n, nu)`` and ``tell`` with
    ``K`` scores; the new mean must keep its shape and the weights be ``(K,)``.

    Raises:
      PluginLoadError: it raised while traced (not its own size checks, a
        :class:`~riskdr_core.errors.RiskdrError`), or its shapes are wrong.
    """
    K, n = spec.num_samples, spec.num_knots
    label = plugin_label("spc", name)

    def one_replan(mean: Any, scores: Any) -> Any:
        state = spc.init(mean, spc.params)
        samples = spc.ask(jax.random.PRNGKey(0), state, spc.params, K)
        new, info = spc.tell(state, samples, scores, spc.params)
        return samples, new.mean, info.weights

    samples, mean, weights = _traced(label, f"K = {K}, {n} knots x {nu} controls",
                                     one_replan, jax.ShapeDtypeStruct((n, nu), jnp.float32),
                                     jax.ShapeDtypeStruct((K,), jnp.float32))
    for what, got, want in (("ask's samples", samples, (K, n, nu)),
                            ("tell's mean", mean, (n, nu)), ("tell's weights", weights, (K,))):
        if _shape(got) != want:
            raise PluginLoadError(f"{label} breaks the riskdr_core.SPCAlgorithm contract at "
                                  f"this run's sizes: {what} have shape {_shape(got)}, "
                                  f"expected {want}")


def plugin_names(cfg: RunConfig, risks: Sequence[PluginRef] = ()) -> list[tuple[str, str]]:
    """``(group, name)`` of every plugin ``cfg`` names, and of the risk bank ``risks``: what
    :func:`riskdr_core.registry.as_plugin_error` may blame for a failed run."""
    out = [(PLUGIN_GROUPS["risk"], r.name) for r in risks]
    refs = cfg.model_dump()
    for field, group in PLUGIN_GROUPS.items():
        ref = refs.get(field)
        if isinstance(ref, dict) and ref.get("name"):
            out.append((group, str(ref["name"])))
    return out


def nonfinite_note(cfg: RunConfig, trials: Sequence[Mapping[str, Any]], replans: int
                   ) -> str | None:
    """The warning of :func:`riskdr_core.episode.metrics.nonfinite_warning` for ``trials``
    (their metrics) of ``replans`` replans run with ``cfg``, or None."""
    return nonfinite_warning(trials, cfg.planner.samples, cfg.planner.iterations, replans,
                             cfg.episode.domains, cfg.risk.name)


__all__ = ["check_draws", "check_risk", "check_update", "nonfinite_note", "plugin_names"]
