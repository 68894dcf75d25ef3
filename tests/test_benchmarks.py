"""Benchmark scripts that compute figures on the CPU (not timings)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import mujoco

ROOT = Path(__file__).resolve().parents[1]


def _module(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_contact_sizes_counts_what_mujoco_reports():
    import riskdr_core as rd

    sizes = _module("contact_sizes").contact_sizes("pusht", episodes=1, steps=30, hold=5,
                                                   dt=0.01)
    # the paper's T rests on the floor: two boxes on a plane, pyramidal cones of condim 3
    # (4 rows per contact)
    assert 1 <= sizes["ncon_mean"] <= sizes["ncon_max"]
    assert sizes["nefc_mean"] == 4 * sizes["ncon_mean"]
    model = rd.load("tasks", "pusht").make_model(0.01)
    assert sizes["nv"] == model.nv and sizes["iterations"] == model.opt.iterations
    assert model.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
