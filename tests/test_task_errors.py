"""Task-owned errors: a task declares its errors (``Task.error_specs``) and the core names
none itself.

* No Push-T error name in ``riskdr_core`` (its code, docstrings and templates, the task
  templates for plugin authors included): the core loops over whatever the task declares.
* A declaration is checked where the task is built (one line naming the task), and the
  metrics, curves and the run's files are named after it.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import riskdr_core as rd
from riskdr_core import ErrorSpec, PluginLoadError, Task
from riskdr_core.episode import metrics
from riskdr_core.episode.core import EpisodeResult, StepRecord

CORE = Path(rd.__file__).parent

# What counts as naming one of Push-T's errors (the words alone, e.g. a site's "positions"
# or ``qpos``, do not): the quoted name (a dict key, ``errors["position"]``), an identifier
# or file name built on it (``final_position_error``, ``fig2b_position_error``), a label
# (``position error [m]``, ``pos. err``) and a keyword (``goal_region(position=0.02)``).
PUSHT_ERROR_NAMES = [
    re.compile(r"""(?<![\w.])["'`](position|orientation)["'`]""", re.I),
    re.compile(r"(position|orientation)_err", re.I),
    re.compile(r"\b(position|orientation) err", re.I),
    re.compile(r"\b(pos|ori)\. err", re.I),
    re.compile(r"(?<!\.)\b(position|orientation)\s*=(?!=)", re.I),  # not obj.position = p
]


def pusht_error_names(text: str) -> list[tuple[int, str]]:
    """``(line number, line)`` of each line of ``text`` that names a Push-T error."""
    return [(i, line.strip()) for i, line in enumerate(text.splitlines(), 1)
            if any(rule.search(line) for rule in PUSHT_ERROR_NAMES)]


@pytest.mark.parametrize(("text", "names"), [
    ('errors["position"]', True), ("e['orientation']", True), ("``position``", True),
    ("final_position_error", True), ("fig2b_orientation_error.png", True),
    ("block position error [m]", True), ("final pos. err [m]", True),
    ("rd.goal_region(position=0.02)", True), ("ORIENTATION_ERROR", True),
    ("site positions (K, R, H + 1, nsite, 3)", False), ("qpos[BLOCK_XY]", False),
    ("a bad acceleration, position or velocity", False), ('"w_p": position weight', False),
    ("final_<name>_error", False), ("positional = 1", False),
    ("camera.position = cam.position", False), ("f(orientation = 1)", True),
])
def test_the_rule_tells_error_names_from_other_words(text, names):
    assert bool(pusht_error_names(text)) is names


def test_riskdr_core_names_no_pusht_error():
    found = []
    for path in sorted(CORE.rglob("*")):
        if not path.is_file() or "__pycache__" in path.parts:
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:  # binary package data
            continue
        found += [f"{path.relative_to(CORE.parent)}:{i}: {line}"
                  for i, line in pusht_error_names(text)]
    assert not found, ("riskdr_core names Push-T's errors; loop over the task's "
                       "error_specs instead:\n" + "\n".join(found))


# ------------------------------------------------------------------------- declarations
ANGLE = (ErrorSpec("angle", "rad", goal=0.1),)


def _task(errors=lambda q, v: {"angle": jnp.abs(q[0])}, specs=ANGLE, **kw):
    zero = lambda *a: jnp.zeros(())  # noqa: E731
    return Task(name="toy", make_model=lambda dt: None, running_cost=zero, terminal_cost=zero,
                initial_state=lambda k: (jnp.zeros(1), jnp.zeros(1)), errors=errors,
                goal_reached=lambda e: jnp.zeros((), bool), error_specs=specs, **kw)


def test_a_task_must_declare_its_errors():
    with pytest.raises(PluginLoadError, match=r"task 'toy' declares no errors") as exc:
        _task(specs=(), errors=lambda q, v: {})  # nothing to infer the names from
    assert "\n" not in str(exc.value)
    with pytest.raises(PluginLoadError, match="declares the error 'angle' twice"):
        _task(specs=(ErrorSpec("angle"), ErrorSpec("angle")))
    with pytest.raises(PluginLoadError, match=r"tuple of riskdr_core\.ErrorSpec"):
        _task(specs=("angle",))
    assert _task(specs=[ErrorSpec("angle")]).error_specs == (ErrorSpec("angle"),)
    assert _task(specs=ErrorSpec("angle")).error_names == ("angle",)


@pytest.mark.parametrize(("kw", "match"), [
    ({"name": "final angle"}, "must be a Python identifier"),
    ({"name": "angle", "goal": 0.0}, "positive finite"),
    ({"name": "angle", "goal": float("nan")}, "positive finite"),
    ({"name": "angle", "goal": True}, "positive finite"),
])
def test_error_spec_fields_are_checked(kw, match):
    with pytest.raises(ValueError, match=match):
        ErrorSpec(**kw)


def test_error_spec_names_what_is_derived_from_it():
    e = ErrorSpec("angle", "rad", goal=np.float32(0.1))
    assert (e.label, e.metric, e.curve) == ("angle error [rad]", "final_angle_error",
                                           "angle_error")
    assert isinstance(e.goal, float) and ErrorSpec("tilt").label == "tilt error"
    assert e.as_dict() == {"name": "angle", "unit": "rad", "goal": e.goal, "description": ""}


def test_errors_must_return_exactly_the_declared_names():
    import mujoco

    from riskdr_core.experiment.resolve import check_task_model

    xml = ("<mujoco><worldbody><body><joint name='j' type='slide'/><geom size='0.1' "
           "mass='1'/></body></worldbody><actuator><motor joint='j' ctrlrange='-1 1'/>"
           "</actuator></mujoco>")
    make = lambda dt: mujoco.MjModel.from_xml_string(xml)  # noqa: E731
    good = Task(**{**_task().__dict__, "make_model": make})
    check_task_model(good, 0.01)
    bad = Task(**{**good.__dict__, "errors": lambda q, v: {"tilt": q[0]}})
    with pytest.raises(PluginLoadError) as exc:
        check_task_model(bad, 0.01)
    assert str(exc.value) == ("task 'toy': errors() returns 'tilt' but the task declares "
                              "'angle' (error_specs)")
    vector = Task(**{**good.__dict__, "errors": lambda q, v: {"angle": q}})
    with pytest.raises(PluginLoadError, match=r"errors\(\)\['angle'\] must be a scalar"):
        check_task_model(vector, 0.01)


def test_goal_region_from_declared_bounds():
    specs = (ErrorSpec("cart", "m", goal=0.5), ErrorSpec("angle", "rad", goal=0.05),
             ErrorSpec("speed"))
    goal = rd.goal_region(*specs)
    assert bool(goal({"cart": jnp.asarray(0.4), "angle": jnp.asarray(0.01),
                      "speed": jnp.asarray(9.0)}))  # speed has no bound: not tested
    assert not bool(goal({"cart": jnp.asarray(0.6), "angle": jnp.asarray(0.01)}))
    assert bool(rd.goal_region(*specs, cart=1.0)({"cart": jnp.asarray(0.6),
                                                  "angle": jnp.asarray(0.01)}))
    with pytest.raises(rd.ConfigError, match="at least one bound"):
        rd.goal_region(ErrorSpec("speed"))


# ----------------------------------------------------------------- metrics and records
def _result(cart, angle):
    """An EpisodeResult of 2 seeds x 3 replans with the errors ``cart`` and ``angle``."""
    cart, angle = np.asarray(cart, float), np.asarray(angle, float)
    z = np.zeros_like(cart)
    rec = StepRecord(cost=z + 1.0, errors={"angle": angle, "cart": cart}, qpos=z, ctrl=z,
                     best_score=z, nonfinite=z.astype(int), all_nonfinite=z > 0, diverged=z > 0)
    return EpisodeResult(rec, z, {"angle": angle[:, -1], "cart": cart[:, -1]})


def test_metrics_and_curves_follow_the_declared_errors():
    specs = (ErrorSpec("cart", "m", goal=0.5), ErrorSpec("angle", "rad", goal=0.1))
    seen = []

    def failed(e):
        seen.append(sorted(e))
        return e["cart"] > 2.0

    task = _task(errors=lambda q, v: {"cart": q[0], "angle": q[0]}, specs=specs,
                 failed=failed)
    task = Task(**{**task.__dict__, "goal_reached": rd.goal_region(*specs)})
    res = _result(cart=[[1.0, 0.4, 0.3], [3.0, 0.1, 0.1]],
                  angle=[[0.5, 0.05, 0.01], [0.0, 0.0, 0.0]])
    trials = metrics.trial_metrics(res, task, replan_period=0.1)
    assert list(trials[0])[:3] == ["time_avg_cost", "final_cart_error", "final_angle_error"]
    assert trials[0]["final_cart_error"] == 0.3 and trials[0]["final_angle_error"] == 0.01
    assert trials[0]["success"] and trials[0]["time_to_goal"] == pytest.approx(0.1)
    assert trials[1]["failed"] and not trials[1]["success"]  # cart 3 m > 2 m at replan 0
    assert seen and all(k == ["angle", "cart"] for k in seen)  # the full dict, every time
    assert list(metrics.curves(res, task)) == ["cost", "cart_error", "angle_error"]


def test_the_records_of_0_2_still_read_with_a_warning():
    res = _result(cart=[[1.0, 0.4, 0.3]], angle=[[0.5, 0.05, 0.01]])
    with pytest.warns(DeprecationWarning, match=r"StepRecord.errors\['cart'\]"):
        np.testing.assert_array_equal(res.records.cart_error, res.records.errors["cart"])
    with pytest.warns(DeprecationWarning, match=r"EpisodeResult.final_errors\['angle'\]"):
        assert res.final_angle_error[0] == 0.01
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert not hasattr(res.records, "tilt_error") and not hasattr(res, "final_tilt_error")


def test_builtin_tasks_declare_what_their_errors_return():
    for name in ("pusht", "pusht_floor", "pivot", "cube_rotate"):
        task = rd.load("tasks", name)
        q = jnp.zeros(task.make_model(0.01).nq)
        assert sorted(task.errors(q, q)) == sorted(task.error_names), name
        assert all(s.unit and s.goal and s.description for s in task.error_specs), name


def test_a_0_2_task_without_error_specs_gets_its_errors_names_with_a_warning():
    two = lambda q, v: {"position": jnp.abs(q[0]), "orientation": jnp.abs(v[0])}  # noqa: E731
    with pytest.warns(DeprecationWarning, match="declares no error_specs"):
        task = _task(specs=(), errors=two)
    assert task.error_names == ("position", "orientation")  # errors()' own order
    assert all(s.goal is None and s.unit == "" for s in task.error_specs)
