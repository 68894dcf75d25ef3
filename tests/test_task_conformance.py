"""Every registered task passes riskdr_core.tools.testing's conformance checks.

The same checks are public (``riskdr_core.tools.testing``), so a third-party package runs them on
its own task (docs/tutorials/new-task.md). Here they run on every task the registry finds,
plus MJX-vs-MuJoCo agreement from states in contact for the contact-rich built-ins.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from riskdr_core import names
from riskdr_core.errors import ConfigError
from riskdr_core.tools import testing

TASKS = names("tasks")


def test_the_built_in_tasks_are_registered():
    assert {"pusht", "pivot", "cube_rotate"} <= set(TASKS)


@pytest.mark.parametrize("task", TASKS)
def test_protocol(task):
    out = testing.check_protocol(task)
    assert out["nv"] > 0 and out["fields"]


@pytest.mark.parametrize("task", TASKS)
def test_determinism(task):
    testing.check_determinism(task)


# states at contact for the contact-rich built-ins: the pusher 0.2 mm from the box's upper left;
# the fingertips 0.2 mm from the cube's faces
def _contact_states(task):
    if task == "pivot":
        return [(jnp.array([-0.045, 0.0, 0.0, -0.0948, 0.05]), jnp.zeros(5))]
    if task == "cube_rotate":
        q = np.zeros(17, np.float32)
        q[2], q[3] = 0.025, 1.0
        q[7:13] = [-0.52, 1.04] * 3
        q[13:17] = [np.cos(0.4), 0.0, 0.0, np.sin(0.4)]
        return [(jnp.asarray(q), jnp.zeros(15))]
    return []


# Push-T and the model-file task in the fast tier; the other tasks' agreement in the slow one
FAST_AGREEMENT = ("pusht", "mjcf")


@pytest.mark.parametrize("task", [t if t in FAST_AGREEMENT else pytest.param(
    t, marks=pytest.mark.slow) for t in TASKS])
def test_mjx_and_mujoco_agree(task):
    out = testing.check_backend_agreement(task, states=_contact_states(task))
    assert len(out["totals"][0]) == 1 + len(_contact_states(task))


def test_a_broken_task_fails_with_its_name_and_the_property(monkeypatch):
    from riskdr_core import Task, load

    good = load("tasks", "pivot")
    bad = Task(**{**good.__dict__, "errors": lambda q, v: {"position": jnp.zeros(())}})
    monkeypatch.setattr(testing, "_load", lambda name, config: bad)
    with pytest.raises(AssertionError, match=r"'pivot'.*'orientation'"):
        testing.check_protocol("pivot")


@pytest.mark.parametrize(("task", "option", "value"), [
    ("pivot", "position_tolerance", -0.1),
    ("pivot", "pusher_gap_high", 0.001),
    ("cube_rotate", "orientation_tolerance", 4.0),
    ("cube_rotate", "target_high", 0.1),
])
def test_bad_task_options_name_the_field(task, option, value):
    from riskdr_core import load

    with pytest.raises(ConfigError) as exc:
        load("tasks", task, **{option: value})
    msg = str(exc.value)
    assert option in msg and "\n" not in msg
