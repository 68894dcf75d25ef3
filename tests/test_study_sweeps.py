"""Generic study axes beyond plain fields and their figures: true-model mismatch
(``[mismatch]``), compute budgets (``[study.budget]``), the risk spectrum, and the presets
``robustness``, ``budget`` and ``risk-spectrum``.

Grid expansion, errors and figures are checked without physics (synthetic cells); one slow
test runs each preset at a reduced size on the CPU.
"""

from __future__ import annotations

import math
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from riskdr_core import ConfigError
from riskdr_core import study as S  # noqa: N812
from riskdr_core.episode.core import EpisodeSpec, seed_setup
from riskdr_core.experiment import grid as G  # noqa: N812
from riskdr_core.experiment.results import atomic_write_json
from riskdr_core.spc.mismatch import Mismatch, mismatch_sampler
from riskdr_core.study import stats as study_stats
from riskdr_core.study import sweep_figures

CONTACT = ["floor", "stem", "bar", "pusher"]
MISMATCH = {"friction": {"field": "geom_friction", "rows": CONTACT, "cols": [0],
                         "value": 1.0},
            "mass": {"field": "body_mass", "value": 1.0,
                     "also_scale": [{"field": "body_inertia"}]}}


def study_dict(grid=None, seeds=2, **top):
    d = {"planner": {"samples": 4, "horizon": 0.1}, "episode": {"seconds": 0.1}, **top}
    study = top.pop("study", {})
    d["study"] = {"seeds": seeds, "grid": grid if grid is not None else {}, **study}
    return d


# ------------------------------------------------------------------------- the true model
def _fixed_start(task):
    """A stand-in for the planner in :func:`seed_setup`: the task with a fixed initial
    state (drawing Push-T's takes seconds outside ``jit``)."""
    nq = task.make_model(0.01).nq
    fixed = types.SimpleNamespace(initial_state=lambda k: (jnp.zeros(nq), jnp.zeros(nq)))
    return types.SimpleNamespace(task=fixed)


def test_mismatch_changes_only_the_true_model(pusht):
    """The true model of a seed is drawn as without mismatch, then changed: friction scaled
    on the named rows and column, mass scaled with its inertia, damping set; the planner's
    domains are the same draws, and the true model is none of them."""
    task, sampler, model, fields = pusht
    changes = {"friction": Mismatch(field="geom_friction", rows=CONTACT, cols=[0], value=3.0),
               "mass": Mismatch(field="body_mass", value=0.5,
                                also_scale=[{"field": "body_inertia"}]),
               "damping": Mismatch(field="dof_damping", mode="set", value=0.2)}
    planner = _fixed_start(task)
    spec = EpisodeSpec(num_domains=4)
    key = jax.random.PRNGKey(7)
    plain = seed_setup(planner, sampler, spec, model, fields, key)
    moved = seed_setup(planner, mismatch_sampler(sampler, changes), spec, model, fields, key)
    for f in plain.theta_domains:
        np.testing.assert_array_equal(plain.theta_domains[f], moved.theta_domains[f])
    rows = [0, 3, 4, 5]  # floor, stem, bar, pusher (the goal geoms 1, 2 touch nothing)
    mu, mu3 = (np.asarray(s.theta_true["geom_friction"]) for s in (plain, moved))
    np.testing.assert_allclose(mu3[rows, 0], 3 * mu[rows, 0], rtol=1e-6)
    np.testing.assert_array_equal(mu3[[1, 2], 0], mu[[1, 2], 0])  # rows not named
    np.testing.assert_array_equal(mu3[:, 1:], mu[:, 1:])  # cols not named
    np.testing.assert_allclose(moved.theta_true["body_mass"],
                               0.5 * np.asarray(plain.theta_true["body_mass"]), rtol=1e-6)
    np.testing.assert_allclose(moved.theta_true["body_inertia"],
                               0.5 * np.asarray(plain.theta_true["body_inertia"]), rtol=1e-6)
    np.testing.assert_array_equal(moved.theta_true["dof_damping"],
                                  np.full(model.nv, 0.2, np.float32))
    domains = np.asarray(moved.theta_domains["geom_friction"])[:, rows, 0]
    assert not any(np.allclose(d, mu3[rows, 0]) for d in domains)


def test_mismatch_reaches_the_episodes_true_model(pusht):
    """A run config's [mismatch] reaches the episode: its sampler draws the plain domains and
    the changed true model, and the host episode executes on that model."""
    import riskdr_core as rd

    task, sampler, _, _ = pusht
    cfg = rd.validate_run({"backend": {"name": "mujoco"}, "episode": {"domains": 2},
                           "planner": {"samples": 4, "horizon": 0.1},
                           "mismatch": {"friction": {**MISMATCH["friction"], "value": 2.0}}})
    ep = rd.build_episode(cfg)
    key = rd.seed_keys([3])[0]
    setup = seed_setup(_fixed_start(task), ep.sampler, ep.spec, ep.planner_model, ep.fields,
                       key)
    _, k_true, k_dom, _ = jax.random.split(key, 4)
    drawn = np.asarray(sampler.sample(k_true, ep.planner_model, 1)["geom_friction"])[0]
    rows = [0, 3, 4, 5]
    np.testing.assert_allclose(np.asarray(ep.true_model(setup).geom_friction)[rows, 0],
                               2 * drawn[rows, 0], rtol=1e-6)
    np.testing.assert_array_equal(setup.theta_domains["geom_friction"],
                                  sampler.sample(k_dom, ep.planner_model, 2)["geom_friction"])
    assert "*= 2" in ep.sampler.describe()


def test_mismatch_axis_expands_to_cells():
    st = G.load_study(study_dict({"mismatch.friction.value": [0.5, 1, 2],
                                  "risk.name": ["mean", "max"]}, mismatch=MISMATCH))
    cells = G.expand(st, check_plugins=False)
    assert [c.name for c in cells] == ["friction0.5-mean", "friction0.5-max", "friction1-mean",
                                       "friction1-max", "friction2-mean", "friction2-max"]
    assert [c.config.mismatch["friction"].value for c in cells] == [0.5, 0.5, 1.0, 1.0, 2.0,
                                                                     2.0]
    assert {c.config.mismatch["mass"].value for c in cells} == {1.0}  # the base's
    # every mismatch value is a static option: its own compile group
    assert len(S.group_cells(cells)) == 3
    # a config without [mismatch] hashes as before the table existed
    cfg = G.RunConfig()
    d = cfg.model_dump(mode="json")
    assert "mismatch" in d and G.config_hash(cfg) == G.config_hash(
        G.RunConfig.model_validate({k: v for k, v in d.items() if k != "mismatch"}))
    moved = G.RunConfig.model_validate({"mismatch": MISMATCH})
    assert G.config_hash(moved) != G.config_hash(cfg)


# ------------------------------------------------------------------------------ budgets
def test_budget_pairs_k_and_r_at_fixed_products():
    budget = {"rollouts": [16, 32], "samples": [4, 8, 16]}
    st = G.load_study(study_dict({"risk.name": ["mean", "max"]}, study={"budget": budget}))
    assert st.axes()[:2] == [("planner.samples", [4, 8, 16]),
                             ("episode.domains", [0, 1, 2, 4, 8])]
    cells = G.expand(st, check_plugins=False)
    pairs = list(dict.fromkeys((c.config.planner.samples, c.config.episode.domains)
                               for c in cells))
    assert pairs == [(4, 0), (4, 4), (4, 8), (8, 0), (8, 2), (8, 4), (16, 0), (16, 1), (16, 2)]
    assert all(c.config.planner.samples * c.config.episode.domains in (0, 16, 32)
               for c in cells)
    assert [c.name for c in cells[:3]] == ["K4-R0-mean", "K4-R0-max", "K4-R4-mean"]
    assert len(cells) == 2 * len(pairs) and len(S.group_cells(cells)) == len(pairs)
    # R = 0 and R = 1 cells are computed once for both operators
    from riskdr_core.study.twins import one_domain_twins

    assert len(one_domain_twins(cells)) == 4
    off = G.load_study(study_dict({}, study={"budget": {**budget, "nominal": False}}))
    assert [c.config.episode.domains for c in G.expand(off, check_plugins=False)] == [
        4, 8, 2, 4, 1, 2]


# ------------------------------------------------------------------------- bad values
@pytest.mark.parametrize(("grid", "top", "needle"), [
    ({"mismatch.frction.value": [1.0]}, {"mismatch": MISMATCH},
     "the base config has no [mismatch.frction] table (its mismatch entries: friction, mass)"),
    ({"mismatch.friction.value": [1.0]}, {},
     "the base config has no [mismatch.friction] table (its mismatch entries: none)"),
    ({"mismatch.friction.value": [-1.0, 1.0]}, {"mismatch": MISMATCH},
     "mismatch.friction: value=-1.0 is a scale of 'geom_friction' (mode 'scale') and must "
     "be > 0"),
    ({"mismatch.friction.value": [0.0]}, {"mismatch": MISMATCH}, "must be > 0"),
    ({"mismatch.friction.value": ["x"]}, {"mismatch": MISMATCH},
     "mismatch.friction.value='x': Input should be a valid number"),
    ({"mismatch.friction.valu": [1.0]}, {"mismatch": MISMATCH},
     "unknown grid field 'mismatch.friction.valu' (did you mean 'mismatch.friction.value'?)"),
    ({}, {"mismatch": {"friction": {"field": "geom_frction"}}},
     "mismatch.friction.field 'geom_frction': no such float field; did you mean "
     "'geom_friction'?"),
    ({}, {"mismatch": {"friction": {"field": "geom_friction", "rows": ["flor"]}}},
     "mismatch.friction.rows: no geom named 'flor'; known: bar, floor"),
    ({}, {"mismatch": {"a.b": {"field": "geom_friction"}}}, "mismatch.a.b"),
    ({}, {"mismatch": {"m": {"field": "body_mass", "mode": "add"}}}, "mismatch.m.mode"),
])
def test_bad_mismatch_is_one_line(grid, top, needle):
    with pytest.raises(ConfigError) as err:
        G.plan_study(G.load_study(study_dict(grid, **top)))
    assert needle in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(("budget", "grid", "needle"), [
    ({"rollouts": [16], "samples": [3, 4]}, {},
     "K = 3 (study.budget.samples) does not divide the K·R product 16 "
     "(study.budget.rollouts)"),
    ({"rollouts": [16], "samples": [32]}, {}, "R = 16/32 is not a whole number >= 1"),
    ({"rollouts": [16], "samples": [4, 4]}, {}, "study.budget.samples: repeated values [4]"),
    ({"rollouts": [0], "samples": [4]}, {}, "study.budget.rollouts: values must be >= 1"),
    ({"rollouts": [], "samples": [4]}, {}, "study.budget.rollouts"),
    ({"rollouts": [16], "samples": [4], "extra": 1}, {}, "study.budget"),
    ({"rollouts": [16], "samples": [4]}, {"planner.samples": [4]},
     "study.grid.'planner.samples': study.budget sets planner.samples (K) and "
     "episode.domains (R) of every cell"),
    ({"rollouts": [16], "samples": [4]}, {"episode": [{"domains": 2}]},
     "study.grid.'episode': study.budget sets"),
])
def test_bad_budget_is_one_line(budget, grid, needle):
    with pytest.raises(ConfigError) as err:
        G.load_study(study_dict(grid, study={"budget": budget}))
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_set_of_a_budget_field_is_refused():
    d = study_dict({}, study={"budget": {"rollouts": [16], "samples": [4]}})
    with pytest.raises(ConfigError, match=r"study\.budget sets 'planner\.samples' in every"):
        G.load_study(d, ["planner.samples=8"])
    st = G.load_study(d, ["study.budget.samples=[2,8]"])  # the budget itself can change
    assert st.axes()[0] == ("planner.samples", [2, 8])


@pytest.mark.parametrize(("argv", "needle"), [
    (["--preset", "robustness", "--set", "study.grid.mismatch.frction.value=[1.0]"],
     "no [mismatch.frction] table"),
    (["--preset", "robustness", "--set", "study.grid.mismatch.friction.value=[-0.5,1.0]"],
     "must be > 0"),
    (["--preset", "budget", "--set", "study.budget.samples=[3,32]"],
     "K = 3 (study.budget.samples) does not divide"),
    (["--preset", "budget", "--set", "study.grid.episode.domains=[0,4]"],
     "study.budget sets planner.samples (K) and episode.domains (R)"),
])
def test_cli_axis_errors_exit_2(argv, needle, tmp_path, capsys, cli_main):
    out = tmp_path / "r"
    code, _, err = cli_main(["study", *argv, "--out", str(out)], capsys)
    assert code == 2, err
    assert err.startswith("error: ") and needle in err and len(err.strip().splitlines()) == 1
    assert not out.exists()  # nothing written


# ------------------------------------------------------------------------------ presets
def test_presets_expand_to_their_cells():
    names = dict(G.list_presets())
    assert {"robustness", "budget", "risk-spectrum"} <= set(names)
    rob = G.expand(G.load_preset("robustness"), check_plugins=False)
    assert len(rob) == 5 * 2 * 3 and len(S.group_cells(rob)) == 10
    assert sorted({c.config.mismatch["friction"].value for c in rob}) == [0.25, 0.5, 1.0, 2.0,
                                                                          3.0]
    bud = G.expand(G.load_preset("budget"), check_plugins=False)
    pairs = {(c.config.planner.samples, c.config.episode.domains) for c in bud}
    ks = [32, 64, 128, 256, 512, 1024, 2048]
    assert pairs == ({(k, 2048 // k) for k in ks} | {(k, 8192 // k) for k in ks}
                     | {(k, 0) for k in ks})
    assert (2048, 1) in pairs and len(bud) == 3 * len(pairs)
    spec = G.expand(G.load_preset("risk-spectrum"), check_plugins=False)
    assert {c.config.episode.domains for c in spec} == {0, 16, 64}
    cvar = {(c.config.risk.config["alpha"], c.config.risk.config["tail"]) for c in spec
            if c.config.risk.name == "cvar"}
    assert {t for _, t in cvar} == {"upper", "lower"} and min(cvar)[0] == 0.05
    assert max(a for a, _ in cvar) == 1.0
    gammas = sorted({c.config.risk.config["gamma"] for c in spec
                     if c.config.risk.name == "entropic"})
    assert gammas[0] < 0 < gammas[-1]
    assert len(S.group_cells(spec)) == 3  # one compiled episode per R: the risk bank
    for preset in ("robustness", "budget", "risk-spectrum"):
        st = G.load_preset(preset)
        stem = {"robustness": "robustness_friction", "budget": "budget_frontier",
                "risk-spectrum": "risk_spectrum"}[preset]
        assert f"{stem}.png" in S.figures.figure_files(st.axes(), ["position"])


# ------------------------------------------------------------------------------ figures
def synthetic(tmp_path, d, cost, success=lambda c, s: s % 2 == 0):
    """A results dir of fake cells: ``cost(cell, seed)``, ``success(cell, seed)``."""
    st = G.load_study(d)
    cells = G.expand(st, check_plugins=False)
    out = tmp_path / "res"
    (out / "cells").mkdir(parents=True)
    seeds = st.seed_list()
    atomic_write_json(out / "study.json", S.study_record(st, cells, S.group_cells(cells)))
    for c in cells:
        ms = c.config.planner.samples * max(1, c.config.episode.domains) / 10
        trials = [{"seed": s, "time_avg_cost": cost(c, s), "final_position_error": 0.01,
                   "final_orientation_error": 0.1, "time_to_goal": math.nan,
                   "success": success(c, s), "planning_ms": ms, "planning_ms_per_seed": ms}
                  for s in seeds]
        t = np.arange(3) * 0.02
        curves = {"time": t, "cost": np.ones((len(seeds), 3)),
                  "position_error": np.ones((len(seeds), 3)),
                  "orientation_error": np.zeros((len(seeds), 3))}
        S.write_cell(out, c, seeds, trials, curves, {"wall_s": 1.0, "compile_s": 0.0})
    return S.load_results(out), cells


@pytest.fixture
def captured(monkeypatch):
    """The panels every ``plots.panel_plot`` call gets (stem -> panels); nothing drawn."""
    from riskdr_core.experiment import plots

    got = {}

    def capture(panels, stem, **kw):
        got[stem.name] = panels
        return []

    monkeypatch.setattr(plots, "panel_plot", capture)
    return got


def _lines(panel):
    return {lab: (list(x), list(y), list(lo), list(hi)) for lab, x, y, lo, hi in panel["lines"]}


def test_robustness_figure_data(tmp_path, captured):
    """Cost and success against the mismatch value, one line per R and operator, R = 0 once."""
    d = study_dict({"mismatch.friction.value": [0.5, 1.0, 2.0], "episode.domains": [0, 2],
                    "risk.name": ["mean", "max"]}, seeds=4, mismatch=MISMATCH)
    bump = {"mean": 0.0, "max": 10.0}
    res, _ = synthetic(tmp_path, d, lambda c, s: c.values["mismatch.friction.value"]
                       + bump[c.values["risk.name"]] * (c.config.episode.domains > 0) + s)
    sweep_figures.make_sweep_figures(res, S.figures._series_label)
    cost, success = captured["robustness_friction"]
    lines = _lines(cost[0])
    assert set(lines) == {"R0 (nominal)", "R2, mean (average)", "R2, max (pessimistic)"}
    x, y, lo, hi = lines["R2, max (pessimistic)"]
    assert x == [0.5, 1.0, 2.0] and y == pytest.approx([13.0, 13.5, 14.5])  # + mean seed 2.5
    assert all(a <= m <= b for a, m, b in zip(lo, y, hi, strict=True))
    assert lines["R0 (nominal)"][1] == pytest.approx([3.0, 3.5, 4.5])
    assert cost[0]["xscale"] == "log" and cost[0]["vline"] == 1.0
    x, y, lo, hi = _lines(success[0])["R2, mean (average)"]
    assert y == [0.5] * 3 and lo == pytest.approx([study_stats.proportion_ci(2, 4)[0]] * 3)


def test_budget_figure_data(tmp_path, captured):
    d = study_dict({"risk.name": ["mean", "max"]}, seeds=3,
                   study={"budget": {"rollouts": [16, 32], "samples": [4, 8, 16]}})
    res, _ = synthetic(tmp_path, d, lambda c, s: c.config.planner.samples / 100 + s)
    sweep_figures.make_sweep_figures(res, S.figures._series_label)
    rows = captured["budget_frontier"]
    assert [r[0]["title"] for r in rows] == ["K·R = 16", "K·R = 32"]
    cost = _lines(rows[0][0])
    assert set(cost) == {"mean (average)", "max (pessimistic)", "R = 0 (nominal)"}
    assert cost["mean (average)"][0] == [4.0, 8.0, 16.0]
    assert cost["mean (average)"][1] == pytest.approx([2.04, 2.08, 2.16])
    assert cost["R = 0 (nominal)"][0] == [4.0, 8.0, 16.0]
    assert rows[1][0]["xticks"] == ([4, 8, 16], ["4\nR 8", "8\nR 4", "16\nR 2"])
    ms = _lines(rows[0][2])
    assert ms["K·R = 16"][1] == pytest.approx([1.6, 1.6, 1.6])  # K·R / 10, the fake timing
    assert ms["R = 0 (nominal)"][1] == pytest.approx([0.4, 0.8, 1.6])


def test_risk_spectrum_figure_data(tmp_path, captured):
    risks = ["mean", "max", "min", "cvar:alpha=0.25,tail=upper", "cvar:alpha=0.5,tail=upper",
             "cvar:alpha=0.25,tail=lower", "cvar:alpha=0.5,tail=lower",
             "entropic:gamma=-10.0", "entropic:gamma=10.0"]
    d = study_dict({"episode.domains": [0, 4], "risk": risks}, seeds=3)

    def cost(c, s):
        cfg = c.config.risk.config
        return (s + c.config.episode.domains + cfg.get("alpha", 0) + cfg.get("gamma", 0) / 100
                + {"max": 5, "min": -5}.get(c.config.risk.name, 0))

    res, _ = synthetic(tmp_path, d, cost)
    sweep_figures.make_sweep_figures(res, S.figures._series_label)
    (row,) = captured["risk_spectrum"]  # one row: R = 4 (R = 0 is a reference)
    assert [p["xlabel"] for p in row] == ["alpha", "alpha", "gamma", "gamma"]
    alpha = _lines(row[0])
    assert set(alpha) == {"cvar (tail=upper)", "cvar (tail=lower)"}
    assert alpha["cvar (tail=upper)"][:2] == ([0.25, 0.5], pytest.approx([6.25, 6.5]))
    refs = dict(row[0]["refs"])
    assert refs == pytest.approx({"mean (average)": 6.0, "max (pessimistic)": 11.0,
                                  "min (optimistic)": 1.0, "R = 0 (nominal)": 2.0})
    assert row[2]["xscale"] == "symlog"
    assert _lines(row[2])["entropic"][:2] == ([-10.0, 10.0], pytest.approx([5.9, 6.1]))


def test_sweep_figures_are_written(tmp_path):
    """The real figures (PNG and PDF), listed by figure_files and captioned."""
    d = study_dict({"mismatch.mass.value": [0.5, 2.0], "risk": ["mean", "cvar:alpha=0.5",
                                                                 "cvar:alpha=1.0"]},
                   mismatch=MISMATCH, study={"budget": {"rollouts": [8], "samples": [4, 8]}})
    res, _ = synthetic(tmp_path, d, lambda c, s: s + c.config.planner.samples)
    names = {p.name for p in sweep_figures.make_sweep_figures(res, S.figures._series_label)}
    expected = {f"{s}.{e}" for s in ("robustness_mass", "budget_frontier", "risk_spectrum")
                for e in ("png", "pdf")}
    assert expected <= names
    assert expected <= set(S.figures.figure_files(res.axes, ["position"]))
    assert all((res.out_dir / n).stat().st_size > 1000 for n in expected)
    assert not any("cost_vs_value" in n for n in S.figures.figure_files(res.axes))
    assert "mismatch" in S.figures.figure_caption("robustness_mass")
    assert S.figures.figure_caption("budget_frontier").startswith("Compute-budget frontier")


def test_sweep_stems_follow_the_axes():
    stems = sweep_figures.sweep_stems
    assert stems([("episode.domains", [0, 4]), ("risk.name", ["mean", "max"])]) == []
    assert stems([("mismatch.friction.value", [0.5, 1.0])]) == ["robustness_friction"]
    assert stems([("mismatch.friction.value", [0.5])]) == []
    assert stems([("planner.samples", [4, 8]), ("episode.domains", [2, 4])]) == [
        "budget_frontier"]  # 4 x 4 = 8 x 2
    assert stems([("planner.samples", [4, 8]), ("episode.domains", [3])]) == []
    risk = [{"name": "cvar", "config": {"alpha": a}} for a in (0.1, 0.5)]
    assert stems([("risk", risk)]) == ["risk_spectrum"]
    assert stems([("risk", [{"name": "mean", "config": {}}, risk[0]])]) == []
    assert stems([("risk.config.alpha", [0.1, 0.5])]) == ["risk_spectrum"]


def test_wilson_interval():
    lo, hi = study_stats.proportion_ci(10, 20)
    assert (lo, hi) == (pytest.approx(0.2993, abs=1e-4), pytest.approx(0.7007, abs=1e-4))
    assert study_stats.proportion_ci(20, 20) == (pytest.approx(0.8389, abs=1e-4), 1.0)
    assert study_stats.proportion_ci(0, 20)[0] == 0.0
    assert all(math.isnan(v) for v in study_stats.proportion_ci(0, 0))


# ------------------------------------------------------------------------- end to end
SMALL = ["backend.name=mujoco", "planner.samples=4", "planner.horizon=0.1",
         "episode.seconds=0.1", "study.seeds=2", "study.cells_per_call=1"]
REDUCED = {
    "robustness": ([*SMALL, "study.grid.mismatch.friction.value=[0.5,2.0]",
                    "study.grid.episode.domains=[2]", "study.grid.risk.name=[mean,max]",
                    "study.figure_domains=[2]"], "robustness_friction"),
    "budget": ([o for o in SMALL if not o.startswith("planner.samples")]
               + ["study.budget.rollouts=[8]", "study.budget.samples=[4,8]",
                  "study.budget.nominal=false", "study.grid.risk.name=[mean]"],
               "budget_frontier"),
    "risk-spectrum": ([*SMALL, "study.grid.episode.domains=[2]", "study.figure_domains=[2]",
                       "study.grid.risk=[mean,'cvar:alpha=0.5','cvar:alpha=1.0']"],
                      "risk_spectrum"),
}


@pytest.mark.slow
@pytest.mark.parametrize("preset", list(REDUCED))
def test_preset_runs_reduced_on_cpu(preset, tmp_path):
    """Each preset, reduced (K = 4, 0.1 s, 2 seeds, two compile groups at most), runs on the
    native MuJoCo backend and writes its figure."""
    overrides, stem = REDUCED[preset]
    res = S.run_study(G.load_preset(preset, overrides), tmp_path / "r", log=lambda m: None)
    assert res.complete and all(math.isfinite(t["time_avg_cost"]) for t in res.trials)
    assert (tmp_path / "r" / f"{stem}.png").stat().st_size > 1000
    if preset == "robustness":
        assert {c.config.mismatch["friction"].value for c in res.cells} == {0.5, 2.0}
