"""Studies: grid expansion, grouping, statistics, cell files, resume, kill-resume, figures,
and the ``riskdr study`` / ``riskdr plot`` CLI.

Physics compiles are slow on CPU (~30-90 s each), so the end-to-end tests share one tiny
study (K=4, horizon 0.1 s, R in {0, 2}, mean/max, 2 seeds, 1 s episodes: two compiled
episodes) and the kill-resume test reuses its R=2 compiled episode in-process.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from riskdr_core import ConfigError, ErrorSpec
from riskdr_core import grid as G  # noqa: N812
from riskdr_core import study as S  # noqa: N812
from riskdr_core.cli.main import app
from riskdr_core.study import groups as study_groups
from riskdr_core.study import stats as study_stats
from riskdr_core.study import store


# ------------------------------------------------------------------------------ helpers
def study_dict(grid=None, seeds=2, **base):
    d = {"planner": {"samples": 4, "horizon": 0.1}, "episode": {"seconds": 1.0}}
    for k, v in base.items():
        d[k] = v
    d["study"] = {"seeds": seeds, "grid": grid if grid is not None else {}}
    return d


def cells_of(grid, **kw):
    return G.expand(G.load_study(study_dict(grid, **kw)))


# ------------------------------------------------------------------------------ grid
def test_cartesian_product_in_axis_order():
    cells = cells_of({"episode.domains": [0, 4, 16], "risk.name": ["mean", "max"]})
    assert len(cells) == 6
    got = [(c.config.episode.domains, c.config.risk.name) for c in cells]
    assert got == [(0, "mean"), (0, "max"), (4, "mean"), (4, "max"), (16, "mean"),
                   (16, "max")]
    assert cells[3].values == {"episode.domains": 4, "risk.name": "max"}
    assert cells[3].name == "R4-max"
    assert all(c.config.planner.samples == 4 for c in cells)


def test_ids_unique_and_stable():
    grid = {"episode.domains": [0, 4], "risk.name": ["mean", "max", "min"]}
    a, b = cells_of(grid), cells_of(grid)
    assert [c.id for c in a] == [c.id for c in b]
    assert len({c.id for c in a}) == len(a)
    # adding a value to an axis keeps the other cells' ids (no index in the id)
    more = cells_of({"episode.domains": [0, 4, 16], "risk.name": ["mean", "max", "min"]})
    assert {c.id for c in a} <= {c.id for c in more}
    # the seeds are not part of the id, any other base field is
    assert [c.id for c in cells_of(grid, seeds=5)] == [c.id for c in a]
    changed = cells_of(grid, planner={"samples": 8, "horizon": 0.1})
    assert not {c.id for c in changed} & {c.id for c in a}
    assert G.config_hash(a[0].config) == a[0].hash


def test_no_grid_is_one_cell():
    (cell,) = cells_of({})
    assert cell.name == "base" and cell.values == {}


@pytest.mark.parametrize(("grid", "base", "needles"), [
    ({"planner.samples": [4, 0]}, {}, ["grid cell #2", "planner.samples=0"]),
    ({"risk": ["mean", "cvar:alpha=2.0"]}, {}, ["grid cell #2", "risk=cvar:alpha=2.0",
                                                 "alpha"]),
    ({"risk.name": ["mean", "nosuchrisk"]}, {}, ["grid cell #2", "nosuchrisk"]),
    ({"risk.config.alpha": [0.1]}, {}, ["grid cell #1", "alpha", "unknown key"]),
    ({"episode.domain": [1]}, {}, ["unknown grid field", "episode.domains"]),
    ({"planner.samples.x": [1]}, {}, ["not a table"]),
    ({"seed": [1, 2]}, {}, ["study.seeds"]),
    ({"risk.name": []}, {}, ["empty list"]),
    ({"risk.name": ["max", "max"]}, {}, ["duplicate"]),
    ({"episode.replan_period": [0.02, 0.0125]}, {}, ["grid cell #2", "multiple of exec_dt"]),
])
def test_validation_errors_name_cell_and_field(grid, base, needles):
    with pytest.raises(ConfigError) as err:
        cells_of(grid, **base)
    for n in needles:
        assert n in str(err.value), str(err.value)


@pytest.mark.parametrize(("study", "needle"), [
    ({"seeds": 0}, "study.seeds=0"),
    ({"seeds": -3}, "study.seeds=-3"),
    ({"seeds": []}, "at least one seed"),
    ({"seeds": [1, 0]}, ">= 1"),
    ({"seeds": [2, 2]}, "duplicate"),
    ({"bogus": 1}, "study.bogus: unknown key"),
    ({"grid": {"risk.name": "max"}}, "study.grid.risk.name"),
    ({"seed_batch": 0}, "study.seed_batch"),
])
def test_study_table_errors(study, needle):
    with pytest.raises(ConfigError) as err:
        G.load_study({"study": study})
    assert needle in str(err.value), str(err.value)


def test_unknown_top_level_key_and_figure_domains():
    with pytest.raises(ConfigError, match="planer: unknown key"):
        G.load_study({"planer": {}, "study": {}})
    with pytest.raises(ConfigError, match=r"figure_domains: \[8\] not among the study's R "
                                          r"values \(episode.domains = \[0, 4\]\); pick "
                                          r"among them, e.g. --set 'study.figure_domains="
                                          r"\[0, 4\]'"):
        G.expand(G.load_study({"study": {"grid": {"episode.domains": [0, 4]},
                                         "figure_domains": [8]}}))
    with pytest.raises(ConfigError, match=r"e.g. --set 'study.figure_domains=\[4\]'"):
        G.expand(G.load_study({"study": {"grid": {"episode.domains": [0, 4]},
                                         "figure_domains": [4, 16]}}))


def test_plugin_name_axis_drops_other_plugins_options():
    cells = cells_of({"risk.name": ["cvar", "mean"]},
                     risk={"name": "cvar", "config": {"alpha": 0.2}})
    assert cells[0].config.risk.config == {"alpha": 0.2}
    assert cells[1].config.risk.config == {}
    # plugin specs as whole values: names, shorthand and tables
    cells = cells_of({"risk": ["mean", "cvar:alpha=0.2,tail=lower",
                               {"name": "var", "config": {"alpha": 0.5}}]})
    assert [c.config.risk.model_dump() for c in cells] == [
        {"name": "mean", "config": {}},
        {"name": "cvar", "config": {"alpha": 0.2, "tail": "lower"}},
        {"name": "var", "config": {"alpha": 0.5}}]
    assert cells[1].labels["risk"] == "cvar:alpha=0.2,tail=lower"


def test_ints_become_floats_next_to_floats():
    cells = cells_of({"algorithm.config.sigma": [0.2, 1]})
    assert [c.config.algorithm.config["sigma"] for c in cells] == [0.2, 1.0]
    assert isinstance(cells[1].config.algorithm.config["sigma"], float)
    assert len(S.group_cells(cells)) == 1


def test_overrides(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[planner]\nsamples = 4\n[study]\nseeds = 2\n[study.grid]\n'
                    '"risk.name" = ["mean", "max"]\n')
    st = G.load_study(path, ["study.seeds=3", "planner.horizon=0.2",
                             "study.grid.episode.domains=[0, 2]"])
    assert st.seed_list() == [1, 2, 3]
    assert st.planner.horizon == 0.2
    assert [p for p, _ in st.axes()] == ["risk.name", "episode.domains"]
    assert len(G.expand(st)) == 4
    assert G.load_study(path, ["study.seeds=[5, 9]"]).seed_list() == [5, 9]
    # no seeds given: the base seed
    assert G.load_study({"seed": 7}).seed_list() == [7]


def test_malformed_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[study\nseeds = 2\n")
    with pytest.raises(ConfigError, match="malformed"):
        G.load_study(bad)
    y = tmp_path / "s.yaml"
    y.write_text("study:\n  seeds: 2\n  grid:\n    risk.name: [mean, min]\n")
    assert len(G.expand(G.load_study(y))) == 2


# ------------------------------------------------------------------------------ presets
def test_presets():
    names = dict(G.list_presets())
    assert {"paper", "quick"} <= set(names)
    assert all(names[n] for n in ("paper", "quick"))
    paper = G.load_preset("paper")
    cells = G.expand(paper)
    assert len(cells) == 15 and paper.seed_list() == list(range(1, 21))
    c = cells[0].config
    assert (c.planner.samples, c.planner.horizon, c.planner.knots, c.planner.interpolation,
            c.algorithm.name, c.algorithm.config["sigma"], c.episode.seconds) == (
        128, 0.5, 6, "zero", "predictive_sampling", 0.4, 7.0)
    assert sorted({c.config.episode.domains for c in cells}) == [0, 4, 16, 32, 64]
    assert len(S.group_cells(cells)) == 5
    quick = G.expand(G.load_preset("quick"))
    assert len(S.group_cells(quick)) == 3  # one group per R; the operators share it
    with pytest.raises(ConfigError, match="did you mean 'quick'") as err:
        G.load_preset("quik")
    assert "paper" in str(err.value)


# ------------------------------------------------------------------------------ grouping
def test_static_grouping():
    cells = cells_of({"episode.domains": [0, 4], "risk.name": ["mean", "max", "min"]})
    groups = S.group_cells(cells)
    assert len(groups) == 2
    for g in groups:
        assert len({c.config.episode.domains for c in g.cells}) == 1
        assert [r.name for r in g.bank] == ["mean", "max", "min"]
        assert [g.risk_index[c.id] for c in g.cells] == [0, 1, 2]
    # a sigma sweep and a cvar alpha sweep share one compile and one bank entry
    cells = cells_of({"algorithm.config.sigma": [0.2, 0.4, 0.8],
                      "risk.config.alpha": [0.1, 0.5]}, risk={"name": "cvar"})
    (g,) = S.group_cells(cells)
    assert len(g.bank) == 1 and set(g.risk_index.values()) == {0}
    # the tail is a static option of cvar: two bank entries, still one group
    cells = cells_of({"risk.config.tail": ["upper", "lower"]}, risk={"name": "cvar"})
    (g,) = S.group_cells(cells)
    assert len(g.bank) == 2
    # static sizes split groups
    assert len(S.group_cells(cells_of({"planner.samples": [4, 8]}))) == 2


# ------------------------------------------------------------------------------ synthetic
def synthetic(tmp_path, grid, base=None, seeds=3, n=5, same=False):
    """A results dir with fake cells: cost = cell index + seed / 10 (``same``: seed / 10
    in every cell)."""
    st = G.load_study(study_dict(grid, seeds=seeds, **(base or {})))
    cells = G.expand(st)
    out = tmp_path / "res"
    out.mkdir()
    (out / "cells").mkdir()
    seeds_l = st.seed_list()
    json_path = out / "study.json"
    from riskdr_core.experiment.results import atomic_write_json

    atomic_write_json(json_path, S.study_record(st, cells, S.group_cells(cells)))
    for i, c in enumerate(cells):
        trials = [{"seed": s, "time_avg_cost": (0 if same else i) + s / 10,
                   "final_position_error": 0.01 * s,
                   "final_orientation_error": 0.1, "time_to_goal": 1.0 if s == 1 else math.nan,
                   "success": s == 1, "nonfinite_rollouts": 0, "planning_ms": 5.0,
                   "planning_ms_per_seed": 5.0 / seeds} for s in seeds_l]
        t = np.arange(n) * 0.02
        curves = {"time": t, "cost": np.ones((seeds, n)),
                  "position_error": np.stack([0.1 - t * s for s in seeds_l]),
                  "orientation_error": np.zeros((seeds, n))}
        S.write_cell(out, c, seeds_l, trials, curves, {"wall_s": 1.0, "compile_s": 0.0})
    return out, st, cells


def test_statistics_against_hand_values(tmp_path):
    out, _, cells = synthetic(tmp_path, {"risk.name": ["mean", "max"]}, seeds=3)
    res = S.load_results(out)
    assert res.complete and len(res.trials) == 6
    d = {x["cell"]: x for x in res.summary()}[cells[1].id]
    m, se = d["time_avg_cost"]  # costs 1.1, 1.2, 1.3
    assert m == pytest.approx(1.2) and se == pytest.approx(0.1 / math.sqrt(3))
    assert d["success"] == (pytest.approx(1 / 3), pytest.approx(math.sqrt(1 / 3) / math.sqrt(3)))
    assert d["time_to_goal"] == (1.0, 0.0)  # successful trials only
    assert d["successes"] == 1 and d["n"] == 3
    from riskdr_core.episode.metrics import mean_se

    assert mean_se([1.0, 2.0, 3.0, 4.0]) == (2.5, pytest.approx(math.sqrt(5 / 3) / 2))
    m, se = study_stats.curve_mean_se(np.array([[1.0, 2.0], [3.0, np.nan]]))
    np.testing.assert_allclose(m, [2.0, 2.0])
    np.testing.assert_allclose(se, [math.sqrt(2) / math.sqrt(2), 0.0])


def test_summary_notes_cells_that_all_equal_their_reference(tmp_path):
    """Identical trials in every cell (episodes too short to reach the object): the paired
    section says so, rather than leaving a newcomer to read "+0 [+0, +0]" as a bug."""
    note = "Every cell's trials equal its reference's, seed by seed"
    for sub in "abc":
        (tmp_path / sub).mkdir()
    out, _, _ = synthetic(tmp_path / "a", {"risk.name": ["mean", "max"]}, same=True)
    assert note in S.summary_markdown(S.load_results(out))
    out, _, _ = synthetic(tmp_path / "b", {"risk.name": ["mean", "max"]})
    assert note not in S.summary_markdown(S.load_results(out))
    # nominal-planner twins (R = 0) are equal by design: no note from them alone
    out, _, _ = synthetic(tmp_path / "c", {"risk.name": ["mean", "max"]}, same=True,
                          base={"episode": {"domains": 0}})
    assert note not in S.summary_markdown(S.load_results(out))


def test_outputs_and_figures_from_synthetic_results(tmp_path):
    grid = {"episode.domains": [0, 4], "risk.config.alpha": [0.1, 0.5],
            "risk.config.tail": ["upper", "lower"]}
    out, _, cells = synthetic(tmp_path, grid, base={"risk": {"name": "cvar"}})
    res = S.load_results(out)
    paths = S.write_outputs(res)
    names = {p.name for p in paths}
    for stem in ("fig2a_cost", "fig2b_position_error", "cost_vs_alpha"):
        assert {f"{stem}.png", f"{stem}.pdf"} <= names
        assert (out / f"{stem}.png").stat().st_size > 1000
    lines = (out / "trials.csv").read_text().splitlines()
    assert lines[0].split(",") == ["cell", "episode.domains", "risk.config.alpha",
                                   "risk.config.tail", "seed", *S.metric_columns(
                                       ["position", "orientation"])]
    assert S.metric_columns(["position", "orientation"]) == (  # riskdr 0.2's columns
        "time_avg_cost", "final_position_error", "final_orientation_error", "time_to_goal",
        "success", "planning_ms", "planning_ms_per_seed", "nonfinite", "diverged", "failed")
    assert len(lines) == 1 + 8 * 3
    summary = (out / "summary.md").read_text()
    assert all(f"`{c.id}`" in summary for c in cells) and "±" in summary
    with np.load(out / "curves.npz") as z:
        assert list(z["cell_ids"]) == [c.id for c in cells]
        assert z[f"{cells[0].id}/position_error"].shape == (3, 5)
    # riskdr plot regenerates figures and the summary
    for p in out.glob("fig2*"):
        p.unlink()
    (out / "summary.md").unlink()
    r = CliRunner().invoke(app, ["plot", str(out)])
    assert r.exit_code == 0, r.output
    assert (out / "fig2a_cost.pdf").exists() and (out / "summary.md").exists()


def test_paired_differences_against_the_reference(tmp_path):
    """cost = cell index + seed / 10: every cell is exactly its index ahead of the first."""
    grid = {"episode.domains": [0, 4], "risk.name": ["mean", "max", "min"]}
    out, _, cells = synthetic(tmp_path, grid)
    S.write_outputs(S.load_results(out), figures=False)
    import csv

    rows = list(csv.DictReader((out / "paired.csv").open()))
    # the reference of each operator is `mean` at the same R
    assert [(r["cell"], r["reference"]) for r in rows] == [
        (cells[i].id, cells[j].id) for i, j in ((1, 0), (2, 0), (4, 3), (5, 3))]
    r = rows[0]
    assert (r["episode.domains"], r["risk.name"]) == ("0", "max")
    assert float(r["time_avg_cost_mean_diff"]) == pytest.approx(1.0)
    assert float(r["time_avg_cost_ci_low"]) == pytest.approx(1.0)
    assert float(r["time_avg_cost_ci_high"]) == pytest.approx(1.0)
    assert float(r["time_avg_cost_median_diff"]) == pytest.approx(1.0)
    assert float(r["final_position_error_mean_diff"]) == 0.0
    assert int(r["time_avg_cost_n"]) == 3 == int(r["n_trials"])
    assert float(r["success_rate"]) == pytest.approx(1 / 3) and float(r["success_diff"]) == 0
    assert (r["time_to_goal_reached"], r["time_to_goal_median"], r["time_to_goal_n_both"]) == (
        "1", "1.0", "1")
    assert float(rows[3]["time_avg_cost_mean_diff"]) == pytest.approx(2.0)
    summary = (out / "summary.md").read_text()
    assert "## Paired differences against the reference" in summary
    assert "`risk.name` = mean" in summary and "+1 [+1, +1]" in summary


def test_reference_is_validated_before_running(tmp_path, capsys, cli_main):
    code, _, err = cli_main(["study", "--preset", "quick", "--out", str(tmp_path / "r"),
                             "--set", "study.reference.risk.name=meen"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "study.reference.risk.name='meen'" in err and "'mean', 'max', 'min'" in err
    assert not (tmp_path / "r" / "cells").exists()


def test_figures_without_domain_axis(tmp_path):
    out, _, _ = synthetic(tmp_path, {"algorithm.config.sigma": [0.2, 0.4, 0.8]})
    S.write_outputs(S.load_results(out))
    assert (out / "fig2a_cost.png").exists() and (out / "cost_vs_sigma.png").exists()
    assert (out / "fig2b_position_error.png").exists()


def test_cell_files_are_checked(tmp_path):
    out, st, cells = synthetic(tmp_path, {"risk.name": ["mean", "max"]})
    seeds = st.seed_list()
    rec, why = S.read_cell(out, cells[0], seeds)
    assert rec is not None and why is None
    assert S.read_cell(out, cells[0], [1, 2]) == (None, "it was made with seeds [1, 2, 3] "
                                                   "(now [1, 2])")
    # a tampered .npz, an unparsable .json, a hash mismatch, a missing json (not committed)
    npz = out / "cells" / f"{cells[0].id}.npz"
    npz.write_bytes(npz.read_bytes()[:-10])
    assert "does not match" in S.read_cell(out, cells[0], seeds)[1]
    js = out / "cells" / f"{cells[1].id}.json"
    rec = json.loads(js.read_text())
    js.write_text(json.dumps(dict(rec, config_hash="0" * 10)))
    assert "hash mismatch" in S.read_cell(out, cells[1], seeds)[1]
    js.write_text(js.read_text()[:20])
    assert "unreadable" in S.read_cell(out, cells[1], seeds)[1]
    js.unlink()
    assert S.read_cell(out, cells[1], seeds) == (None, None)
    res = S.load_results(out)
    assert res.missing == [c.id for c in cells] and not res.trials


def _fake_result(seeds, offset):
    """An EpisodeResult whose cost is seed + offset (shapes (..., S, 3))."""
    import jax.numpy as jnp

    from riskdr_core.episode.core import EpisodeResult, StepRecord

    cost = (jnp.asarray(seeds)[None, :] + jnp.asarray(offset).reshape(-1, 1))[..., None]
    cost = cost * jnp.ones(3)
    if jnp.ndim(offset) == 0:
        cost = cost[0]
    z = jnp.zeros_like(cost)
    rec = StepRecord(cost=cost, errors={"position": z + 1.0, "orientation": z}, qpos=z,
                     ctrl=z, best_score=z, nonfinite=z.astype(int), all_nonfinite=z > 0,
                     diverged=z > 0)
    return EpisodeResult(rec, z, {"position": cost[..., 0], "orientation": z[..., 0]})


class _FakeTask:
    error_specs = (ErrorSpec("position", "m", goal=0.5), ErrorSpec("orientation", "rad"))
    error_names = ("position", "orientation")
    goal_reached = staticmethod(lambda e: e["position"] < 0.5)
    failed = None


@pytest.fixture
def fake_physics(monkeypatch):
    """GroupRunner without physics: cost = seed + 10 * risk index; records every call."""
    calls = []

    def fake_build(self, cells):
        self.stacked = self.cpc > 1

        def fn(keys, params):
            seeds = np.asarray(keys)[:, 1].astype(float)
            calls.append((seeds.tolist(), np.asarray(params).tolist()))
            return _fake_result(seeds, 10.0 * np.asarray(params))

        self.fn, self.task = fn, _FakeTask
        rollout = type("R", (), {"mesh": None})  # one device, not sharded
        self.episode = type("E", (), {"planner": type("P", (), {"rollout": rollout})})
        self.compile_s = 0.01

    monkeypatch.setattr(study_groups.GroupRunner, "_build", fake_build)
    monkeypatch.setattr(study_groups, "cell_planner_params",
                        lambda planner, cell, index, *cache: np.float32(index))
    return calls


def test_seed_batches_are_padded_and_reassembled(fake_physics):
    """seed_batch splits a cell's seeds into equal calls (the last one padded)."""
    (cell,) = cells_of({}, seeds=5, planner={"samples": 3})
    (group,) = S.group_cells([cell])
    runner = S.GroupRunner(group, [1, 2, 3, 4, 5], seed_batch=2)
    runner.devices = runner.devices[:1]
    ((trials, curves, timing),) = runner.run_many([cell])
    assert [c[0] for c in fake_physics] == [[1, 2], [3, 4], [5, 5]]
    assert [t["seed"] for t in trials] == [1, 2, 3, 4, 5]
    assert [t["time_avg_cost"] for t in trials] == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert [t["final_position_error"] for t in trials] == [1.0, 2.0, 3.0, 4.0, 5.0]
    assert curves["cost"].shape == (5, 3) and timing["seeds_per_call"] == 2


@pytest.mark.parametrize("cells_per_call", [1, 2])
def test_study_loop_commits_every_cell(fake_physics, tmp_path, cells_per_call):
    """The run loop (without physics): every cell committed once with its own results,
    several cells per call when asked (the last call padded)."""
    d = study_dict({"risk.name": ["mean", "max", "min"]}, seeds=3, planner={"samples": 3})
    d["study"]["cells_per_call"] = cells_per_call
    d["study"]["seed_batch"] = 2
    seen = []
    res = S.run_study(d, tmp_path / "res", log=lambda m: None, figures=False,
                      on_cell=lambda c, t: seen.append((c.id, t["cells_per_call"])))
    assert res.complete and len(res.computed) == 3 == len(seen)
    assert {n for _, n in seen} == {cells_per_call}
    for i, c in enumerate(res.cells):  # cost = seed + 10 * risk index
        assert [t["time_avg_cost"] for t in res.cell_trials(c.id)] == [
            pytest.approx(s + 10 * i) for s in (1, 2, 3)]
    seeds_per_call = [c[0] for c in fake_physics]
    assert all(len(x) == 2 for x in seeds_per_call)
    if cells_per_call == 2:
        assert [c[1] for c in fake_physics] == [[0, 1], [0, 1], [2, 2], [2, 2]]
    else:
        assert [c[1] for c in fake_physics] == [0, 0, 1, 1, 2, 2]


def test_load_results_errors(tmp_path):
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(ConfigError, match="is a file"):
        S.load_results(f)
    with pytest.raises(ConfigError, match="does not exist"):
        S.load_results(tmp_path / "nope")
    with pytest.raises(ConfigError, match=r"no study\.json"):
        S.load_results(tmp_path)


# ------------------------------------------------------------------------------ CLI
def test_cli_list_presets():
    r = CliRunner().invoke(app, ["study", "--list-presets"])
    assert r.exit_code == 0
    assert "paper" in r.output and "quick" in r.output and "Fig. 2" in r.output


@pytest.mark.parametrize(("argv", "needle"), [
    (["study", "--preset", "quik"], "did you mean 'quick'"),
    (["study"], "--preset"),
    (["study", "--preset", "quick", "--set", "study.seeds=0"], "study.seeds=0"),
    (["study", "--preset", "quick", "--set", "study.grid.episode.domain=[1]"],
     "unknown grid field"),
])
def test_cli_errors_exit_2(argv, needle, capsys, cli_main):
    code, _, err = cli_main(argv, capsys)
    assert code == 2
    assert err.startswith("error: ") and needle in err and len(err.strip().splitlines()) == 1


def test_cli_errors_files(tmp_path, capsys, cli_main):
    bad = tmp_path / "bad.toml"
    bad.write_text("seeds = [")
    code, _, err = cli_main(["study", str(bad)], capsys)
    assert code == 2 and "malformed" in err
    f = tmp_path / "f.txt"
    f.write_text("x")
    code, _, err = cli_main(["plot", str(f)], capsys)
    assert code == 2 and "is a file" in err
    good = tmp_path / "s.toml"
    good.write_text("[study]\nseeds = 1\n")
    code, _, err = cli_main(["study", str(good), "--out", str(f)], capsys)
    assert code == 2 and "is a file" in err


# ------------------------------------------------------------------------------ end to end
TINY_GRID = {"episode.domains": [0, 2], "risk.name": ["mean", "max"]}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny study, run once (two compiles)."""
    out = tmp_path_factory.mktemp("tiny") / "res"
    seen = []
    res = S.run_study(study_dict(TINY_GRID), out, log=lambda m: None,
                      on_cell=lambda c, t: seen.append(c.id))
    return out, res, seen


def test_tiny_study_outputs(tiny):
    out, res, seen = tiny
    assert res.complete and len(res.computed) == 4 and seen == res.computed
    assert len(res.trials) == 8
    for name in ("study.json", "environment.json", "trials.csv", "curves.npz", "summary.md",
                 "fig2a_cost.png", "fig2a_cost.pdf", "fig2b_position_error.png",
                 "fig2b_position_error.pdf"):
        assert (out / name).is_file(), name
    assert len(list((out / "cells").glob("*.json"))) == 4
    assert not list((out / "cells").glob(".*"))  # no temp files left
    t = res.trials[0]
    assert math.isfinite(t["time_avg_cost"]) and t["planning_ms"] > 0
    assert t["planning_ms_per_seed"] == pytest.approx(t["planning_ms"] / 2)
    assert res.curves[res.cells[0].id]["position_error"].shape == (2, 50)
    # R = 0 plans on the nominal model: max is written from mean's trials
    r0 = [c.id for c in res.cells if c.config.episode.domains == 0]
    np.testing.assert_array_equal(res.curves[r0[0]]["cost"], res.curves[r0[1]]["cost"])
    rec = json.loads((out / "cells" / f"{r0[1]}.json").read_text())
    assert rec["timing"]["same_as"] == r0[0] and rec["timing"]["wall_s"] == 0.0
    loaded = S.load_results(out)
    assert loaded.trials == res.trials
    from riskdr_core.cli.study import counts_line

    assert counts_line(res) == ("3 cell(s) computed, 1 written from a twin's trials, "
                                "0 already finished, 4 in all")


def _timeless(trials):
    return [{k: v for k, v in t.items() if not k.startswith("planning_ms") and k != "cell"}
            for t in trials]


def test_r0_twin_equals_its_own_computation(tiny, tmp_path):
    """The R = 0 max cell that the tiny study wrote from the mean cell's trials is what
    computing it on its own gives, bit for bit."""
    _, res, _ = tiny
    alone = S.run_study(study_dict({"episode.domains": [0], "risk.name": ["max"]}),
                        tmp_path / "max", log=lambda m: None, figures=False)
    (cell,) = alone.cells
    assert alone.computed == [cell.id] and cell.id in {c.id for c in res.cells}
    twin = [t for t in res.trials if t["cell"] == cell.id]
    assert _timeless(alone.trials) == _timeless(twin)
    np.testing.assert_array_equal(alone.curves[cell.id]["cost"], res.curves[cell.id]["cost"])


def test_r1_twin_equals_its_own_computation(tmp_path):
    """At R = 1 (one randomized domain) max is written from mean's trials, and that is what
    computing max on its own gives, bit for bit."""
    quiet = lambda m: None  # noqa: E731
    both = S.run_study(study_dict({"episode.domains": [1], "risk.name": ["mean", "max"]}),
                       tmp_path / "both", log=quiet, figures=False)
    mean, mx = both.cells
    assert both.computed == [mean.id, mx.id]
    rec = json.loads((tmp_path / "both" / "cells" / f"{mx.id}.json").read_text())
    assert rec["timing"]["same_as"] == mean.id
    alone = S.run_study(study_dict({"episode.domains": [1], "risk.name": ["max"]}),
                        tmp_path / "max", log=quiet, figures=False)
    assert alone.computed == [mx.id]
    assert _timeless(alone.trials) == _timeless(both.cell_trials(mx.id))
    np.testing.assert_array_equal(alone.curves[mx.id]["cost"], both.curves[mx.id]["cost"])


def test_one_domain_twins_pair_only_single_domain_identities(monkeypatch):
    from riskdr_core.experiment import build
    from riskdr_core.protocols import RiskOperator
    from riskdr_core.study import twins

    grid = {"episode.domains": [0, 1, 4],
            "risk.name": ["mean", "max", "min", "cvar", "var", "entropic"]}
    cells = cells_of(grid)
    got = twins.one_domain_twins(cells)
    r0 = [c.id for c in cells if c.config.episode.domains == 0]
    r1 = [c.id for c in cells if c.config.episode.domains == 1]
    # one domain at R = 0 and at R = 1 (never across them); R = 4 cells are never twins
    assert got == {**{i: r0[0] for i in r0[1:]}, **{i: r1[0] for i in r1[1:]}}
    # an operator that does not return one domain's cost exactly keeps its own cell
    load = build.load_risk

    def rounding(ref):
        if ref.name != "entropic":
            return load(ref)
        return RiskOperator("entropic", lambda c, p: c.mean(axis=1) * (1 + 2 ** -20))

    monkeypatch.setattr(build, "load_risk", rounding)
    twins._passes_one_domain_through.cache_clear()
    try:
        got = twins.one_domain_twins(cells)
    finally:
        twins._passes_one_domain_through.cache_clear()
    assert got == {**{i: r0[0] for i in r0[1:-1]}, **{i: r1[0] for i in r1[1:-1]}}
    # cells that differ in anything but the risk operator are not twins
    algos = cells_of({"episode.domains": [0], "risk.name": ["mean", "min"],
                      "algorithm.name": ["predictive_sampling", "cem"]})
    got = twins.one_domain_twins(algos)
    assert len(got) == 2 and all(
        {c.id: c for c in algos}[a].config.algorithm.name
        == {c.id: c for c in algos}[b].config.algorithm.name for a, b in got.items())


def test_resume_skips_finished_cells(tiny, tmp_path):
    src, res0, _ = tiny
    out = tmp_path / "res"
    shutil.copytree(src, out)
    mtimes = {p.name: p.stat().st_mtime_ns for p in (out / "cells").iterdir()}
    seen = []
    res = S.run_study(study_dict(TINY_GRID), out, log=lambda m: None,
                      on_cell=lambda c, t: seen.append(c.id))
    assert res.computed == [] and seen == [] and len(res.skipped) == 4
    assert {p.name: p.stat().st_mtime_ns for p in (out / "cells").iterdir()} == mtimes
    assert res.trials == res0.trials

    # cells made by other code are kept, with a note
    js = out / "cells" / f"{res0.cells[0].id}.json"
    rec = dict(json.loads(js.read_text()), code={"git_revision": "x"})
    js.write_text(json.dumps(dict(rec, record_sha256=store.record_digest(rec))))
    notes = []
    res = S.run_study(study_dict(TINY_GRID), out, log=notes.append)
    assert res.computed == [] and any("computed by other code" in n for n in notes)

    # a cell file whose hash does not match is recomputed, with a note
    victim = res0.cells[1].id
    js = out / "cells" / f"{victim}.json"
    js.write_text(json.dumps(dict(json.loads(js.read_text()), config_hash="bad")))
    notes = []
    res = S.run_study(study_dict(TINY_GRID), out, log=notes.append)
    assert res.computed == [victim]
    assert any(victim in n and "hash mismatch" in n for n in notes)

    # a changed config is another study: refused, or with --force it gets new cells (the
    # old files are ignored, never mixed in)
    changed = study_dict(TINY_GRID, algorithm={"name": "predictive_sampling",
                                               "config": {"sigma": 0.3}})
    with pytest.raises(ConfigError, match="--force"):
        S.run_study(changed, out, log=lambda m: None)
    notes = []
    res = S.run_study(changed, out, log=notes.append, force=True)
    assert len(res.computed) == 4 and not set(res.computed) & {c.id for c in res0.cells}
    assert any("ignoring 4 cell file(s)" in n for n in notes)
    assert {t["cell"] for t in res.trials} == set(res.computed)

    # --force recomputes everything
    res = S.run_study(changed, out, log=lambda m: None, force=True)
    assert len(res.computed) == 4 and res.skipped == []


def test_plot_cli_regenerates(tiny, tmp_path):
    out = tmp_path / "res"
    shutil.copytree(tiny[0], out)
    for p in [*out.glob("fig*"), out / "summary.md", out / "trials.csv"]:
        p.unlink()
    r = CliRunner().invoke(app, ["plot", str(out)])
    assert r.exit_code == 0, r.output
    for name in ("fig2a_cost.png", "fig2b_position_error.pdf", "summary.md", "trials.csv"):
        assert (out / name).is_file()
    assert (out / "trials.csv").read_text() == (tiny[0] / "trials.csv").read_text()


def test_ctrl_c_inside_a_callback_from_c_stops_later(monkeypatch, capsys):
    """Inside a callback from C (Warp's FFI callback, JAX's GC callback), a Ctrl-C raises
    nothing there: it sets the stop flag and says so; elsewhere it raises."""
    import threading

    from riskdr_core.study.run import _sigint_flag

    monkeypatch.setattr(signal, "getsignal", lambda s: signal.default_int_handler)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    flag = threading.Event()

    def platform_callback():  # the name of Warp's XLA FFI callback
        signal.raise_signal(signal.SIGINT)
        return "returned"

    try:
        with _sigint_flag(flag):
            assert platform_callback() == "returned" and flag.is_set()
            assert "stopping once the running cells are saved" in capsys.readouterr().err
            with pytest.raises(KeyboardInterrupt):
                signal.raise_signal(signal.SIGINT)
    finally:
        signal.signal(signal.SIGINT, previous)


def test_second_ctrl_c_inside_a_callback_from_c_quits():
    child = ("import signal, threading; from riskdr_core.study.run import _sigint_flag\n"
             "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
             "def _xla_gc_callback(): signal.raise_signal(signal.SIGINT)\n"
             "with _sigint_flag(threading.Event()):\n"
             "    _xla_gc_callback(); print('first one passed', flush=True)\n"
             "    _xla_gc_callback(); print('not reached')\n")
    r = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 130, r.stderr
    assert "first one passed" in r.stdout and "not reached" not in r.stdout
    assert "finished cells are saved" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT], ids=["SIGKILL", "SIGINT"])
def test_kill_resume_subprocess(tiny, tmp_path, sig, wait_for_first_cell):
    """Kill a real `riskdr study` after its first cell, then resume and finish."""
    # same static config as the tiny study's R = 2 group, so the in-process resume below
    # reuses its compiled episode; four cells of about a second each
    spec = tmp_path / "kill.toml"
    spec.write_text(
        "[planner]\nsamples = 4\nhorizon = 0.1\n[episode]\nseconds = 1.0\ndomains = 2\n"
        "[study]\nseeds = 2\n[study.grid]\n\"algorithm.config.sigma\" = [0.2, 0.3, 0.5, 0.6]\n"
        "\"risk.name\" = [\"mean\", \"max\"]\n")
    out = tmp_path / "res"
    cells_dir = out / "cells"
    # a runner started in the background (`cmd &` in a script) passes SIGINT on ignored, and
    # Python then keeps ignoring it: give the child Python's own Ctrl-C handler, as a
    # terminal would, before running the real CLI
    child = ("import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
             "sys.argv = ['riskdr'] + sys.argv[1:]; "
             "runpy.run_module('riskdr_core.cli.main', run_name='__main__')")
    proc = subprocess.Popen([sys.executable, "-c", child, "study", str(spec),
                             "--out", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        wait_for_first_cell(proc, cells_dir, poll=0.02)
        proc.send_signal(sig)
        code = proc.wait(60)
        if sig == signal.SIGINT:  # Ctrl-C: a clean exit, no traceback
            text = proc.stdout.read().decode()
            assert code == 130 and "Traceback" not in text, text
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
    kept = {p.name: p.stat().st_mtime_ns for p in cells_dir.glob("*.json")}
    assert 1 <= len(kept) < 8
    res = S.run_study(G.load_study(spec), out, log=lambda m: None)
    assert res.complete and len(res.cells) == 8 and len(res.trials) == 16
    assert len(res.skipped) == len(kept) and len(res.computed) == 8 - len(kept)
    assert all(p.stat().st_mtime_ns == kept[p.name] for p in cells_dir.glob("*.json")
               if p.name in kept)
    assert not list(cells_dir.glob(".*"))  # temp files of the killed run were cleaned
    assert (out / "fig2a_cost.png").is_file() and (out / "cost_vs_sigma.png").is_file()
