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


def test_nv_family_members_load_and_every_fused_kernel_covers_them(tmp_path, cli_main):
    """``benchmarks/nv_family.py``: each member has the nv it is named for, every fused
    kernel of the warp backend applies to it (so forcing them on measures them), and its
    run file benches as an ``mjcf`` task from another directory."""
    import pytest

    fam = _module("nv_family")
    runs = fam.write(tmp_path / "fam", (5, 9, 15))
    for nv, run in zip((5, 9, 15), runs, strict=True):
        model = mujoco.MjModel.from_xml_path(str(run.parent / "model.xml"))
        assert model.nv == nv and model.nu == nv - 3 and model.npair == nv - 3
    with pytest.raises(ValueError, match="nv must be >= 5"):
        fam.model_xml(4)
    code, _, err = cli_main(["bench", "--json", "--config", str(runs[-1]), "--backend",
                             "mujoco", "-K", "4", "-R", "1", "--repeats", "1",
                             "--horizon", "0.03", "--in-process"])
    assert code == 0, err
    try:
        from riskdr_backends.warp_backend import contact_capacity
        from riskdr_backends.warp_engine import WarpEngine
    except ImportError:
        return
    stages = {k: True for k in fam.FUSED_STAGES}
    for run in runs:
        model = mujoco.MjModel.from_xml_path(str(run.parent / "model.xml"))
        engine = WarpEngine(model, (), *contact_capacity(model), graph=False, **stages)
        engine.buffers(2, 1, "cpu")
        assert engine.fused_solver_reason is None
        assert all(getattr(engine, k + "_reason") is None for k in stages), run


def test_nv_family_summary_names_the_crossover():
    fam = _module("nv_family")

    def row(nv, fused, ms, r=16):
        return {"task": "mjcf", "task_config": {"model": f"/x/nv{nv}/model.xml"},
                "domains": r, "replan_ms_median": ms,
                "backend_config": {k: fused for k in fam.FUSED_STAGES}}

    rows = [row(5, True, 10.0), row(5, False, 12.0), row(9, True, 14.0), row(9, False, 15.0),
            row(11, True, 20.0), row(11, False, 19.0), row(15, True, 40.0),
            row(15, False, 30.0), row(13, True, 5.0),  # no pair: left out
            {"replan_ms_median": 1.0, "backend_config": {}}]  # another run's row
    s = fam.summarize(rows)
    assert [c["nv"] for c in s["rows"]] == [5, 9, 11, 15]
    assert s["crossover"] == 9 and s["first_slower"] == 11
    assert s["rows"][0]["ratio"] == 10.0 / 12.0
    assert fam.summarize([row(5, True, 2.0), row(5, False, 1.0)])["crossover"] is None
