"""The task conformance suite (``riskdr_core.tools.testing``) over the ``mjcf`` task with
both example models: pivot re-expressed (examples/mjcf_pivot) and the ledge
(examples/mjcf_ledge). The bundled default is covered by tests/test_task_conformance.py,
which runs every registered task."""

from __future__ import annotations

import jax.numpy as jnp
import pytest
from mjcf_examples import task_config

from riskdr_core.tools import testing

EXAMPLES = ("mjcf_pivot", "mjcf_ledge")

# states at contact: the pusher 0.2 mm from the box's upper left (pivot); the pusher 0.2 mm
# from the book's near face, moving towards it at 0.2 m/s (ledge)
CONTACT = {"mjcf_pivot": [(jnp.array([-0.045, 0.0, 0.0, -0.0948, 0.05]), jnp.zeros(5))],
           "mjcf_ledge": [(jnp.array([-0.15, 0.0, 0.0, -0.2202, 0.01]),
                           jnp.array([0.0, 0.0, 0.0, 0.2, 0.0]))]}


@pytest.mark.parametrize("example", EXAMPLES)
def test_protocol(example):
    out = testing.check_protocol("mjcf", task_config(example))
    assert out["nv"] == 5 and out["fields"] and out["initial_depth"] <= 1e-4


@pytest.mark.parametrize("example", EXAMPLES)
def test_determinism(example):
    testing.check_determinism("mjcf", task_config(example))


@pytest.mark.slow
@pytest.mark.parametrize("example", EXAMPLES)
def test_mjx_and_mujoco_agree(example):
    out = testing.check_backend_agreement("mjcf", task_config(example), states=CONTACT[example])
    assert len(out["totals"][0]) == 2


@pytest.mark.slow
@pytest.mark.parametrize("example", EXAMPLES)
def test_warp_and_mujoco_agree(example):
    """MuJoCo Warp (its CPU kernels here) rolls the examples out like native MuJoCo."""
    pytest.importorskip("mujoco_warp")
    out = testing.check_backend_agreement("mjcf", task_config(example), ("warp", "mujoco"),
                                          states=CONTACT[example])
    assert out["max_rel_error"] < 0.01
