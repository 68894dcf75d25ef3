"""Misbehaving plugins: each is named in one line, and never takes down what it is not part of.

Real plugins are installed for the tests as a throwaway distribution on ``sys.path`` (a
``.dist-info`` with ``entry_points.txt``): a risk operator whose import calls ``sys.exit``,
one whose build raises, operators and samplers that pass the load-time probe (``K = 3``) but
break at a run's sizes, an operator that fails only while an episode runs, and one that
returns NaN for every tape. Commands go through ``riskdr_core.cli.main.main`` (the
``cli_main`` fixture), so exit statuses and stderr are the user's.
"""

from __future__ import annotations

import importlib
import json
import math
import sys
import textwrap
from pathlib import Path

import pytest
from test_registry import _fake_dist

import riskdr_core as rd
from riskdr_core.episode.metrics import nonfinite_warning
from riskdr_core.errors import PluginLoadError

ROOT = Path(__file__).resolve().parents[1]

MODULES = {
    "faulty_exit": "import sys\nsys.exit(3)\n",
    "faulty_interrupt": "raise KeyboardInterrupt\n",
    "faulty_import": "raise RuntimeError('boom at import')\n",
    "faulty_plugins": '''
        import sys

        import jax
        import jax.numpy as jnp
        import numpy as np

        import riskdr_core as rd
        from riskdr_core import DomainSampler, RiskOperator, SPCAlgorithm, plugin


        @plugin(summary="its build raises")
        def build_fails(config):
            raise ValueError("cannot build this")


        @plugin(summary="its build exits")
        def build_exits(config):
            sys.exit(4)


        @plugin(summary="scores of shape (3,) whatever K is")
        def k3only(config):
            return RiskOperator("k3only", lambda c, p: c.mean(1)[:3])


        def _host_mean(c):
            return np.asarray(c).mean(1)


        @plugin(summary="a host callback that cannot be vmapped")
        def novmap(config):
            return RiskOperator("novmap", lambda c, p: jax.pure_callback(
                _host_mean, jax.ShapeDtypeStruct(c.shape[:1], c.dtype), c))


        def _fails_for_two_domains(c):
            if c.shape[1] == 2:
                raise RuntimeError("no answer for two domains")
            return np.asarray(c).mean(1)


        @plugin(summary="fails while an episode runs, for R = 2")
        def fails_at_r2(config):
            return RiskOperator("fails_at_r2", lambda c, p: jax.pure_callback(
                _fails_for_two_domains, jax.ShapeDtypeStruct(c.shape[:1], c.dtype), c,
                vmap_method="sequential"))


        @plugin(summary="NaN for every tape once K > 3")
        def allnan(config):
            return RiskOperator("allnan", lambda c, p: c.mean(1) * (
                jnp.nan if c.shape[0] > 3 else 1.0))


        @plugin(summary="body_mass with 2 columns")
        def wrongshape(config):
            return DomainSampler("wrongshape", lambda k, m, n: {"body_mass": jnp.ones((n, 2))})


        @plugin(summary="a field the model lacks")
        def nofield(config):
            return DomainSampler("nofield", lambda k, m, n: {"not_a_field": jnp.ones((n, 3))})


        @plugin(summary="weights of 4 tapes whatever K is")
        def four_weights(config):
            base = rd.load("spc", "predictive_sampling")

            def tell(state, samples, scores, params):
                new, info = base.tell(state, samples, scores, params)
                return new, info._replace(weights=info.weights[:4])

            return SPCAlgorithm("four_weights", base.init, base.ask, tell, base.params)
        ''',
}

ENTRY_POINTS = """
    [riskdr.risk]
    exits = faulty_exit:plugin
    interrupted = faulty_interrupt:plugin
    broken = faulty_import:plugin
    build_fails = faulty_plugins:build_fails
    build_exits = faulty_plugins:build_exits
    k3only = faulty_plugins:k3only
    novmap = faulty_plugins:novmap
    fails_at_r2 = faulty_plugins:fails_at_r2
    allnan = faulty_plugins:allnan
    [riskdr.samplers]
    wrongshape = faulty_plugins:wrongshape
    nofield = faulty_plugins:nofield
    [riskdr.spc]
    four_weights = faulty_plugins:four_weights
    """


@pytest.fixture
def faulty(tmp_path, monkeypatch):
    """The ``faulty-plugins`` distribution, installed on ``sys.path`` for one test."""
    root = tmp_path / "site"
    _fake_dist(root, "faulty-plugins", ENTRY_POINTS, MODULES)
    monkeypatch.syspath_prepend(str(root))
    importlib.invalidate_caches()
    yield
    for name in MODULES:
        sys.modules.pop(name, None)


def one_line(code: int, err: str, status: int = 2) -> str:
    """The one stderr line of a refused command (no traceback)."""
    assert code == status, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


RUN = ["run", "--no-video", "--backend", "mujoco", "--seconds", "0.04", "--samples", "4",
       "--domains", "2", "--set", "planner.horizon=0.1"]


# ------------------------------------------------------------------ import and build
def test_import_that_exits_or_is_interrupted_is_listed_broken(faulty, cli_main, tmp_path):
    code, out, err = cli_main(["list-plugins", "--group", "risk", "--json", "--check"])
    assert code == 0, err
    infos = {i["name"]: i for i in json.loads(out)}
    assert infos["exits"]["status"] == "broken"
    assert "failed to import (faulty_exit:plugin): SystemExit: exit status 3 " \
           "(at faulty_exit.py:2)" in infos["exits"]["error"]
    assert infos["interrupted"]["status"] == "broken"
    assert "KeyboardInterrupt" in infos["interrupted"]["error"]
    assert infos["build_exits"]["status"] == "broken"
    assert "failed to build: SystemExit: exit status 4" in infos["build_exits"]["error"]
    assert infos["mean"]["status"] == "ok"  # the others are listed as before
    line = one_line(*cli_main([*RUN, "--risk", "exits", "--out", str(tmp_path / "o")])[::2])
    assert "riskdr.risk plugin 'exits' from faulty-plugins failed to import" in line


def test_flag_check_loads_only_the_named_plugin(faulty, cli_main, tmp_path):
    """``--risk mean --alpha 0.2`` answers for ``mean`` alone: no other plugin is imported,
    so broken ones (one exits at import) change nothing."""
    code, _, err = cli_main([*RUN, "--risk", "mean", "--alpha", "0.2",
                             "--out", str(tmp_path / "o")])
    assert "risk operator 'mean' has no alpha option" in one_line(code, err)
    assert not {"faulty_exit", "faulty_import", "faulty_plugins"} & set(sys.modules)
    assert not (tmp_path / "o").exists()


def test_build_that_raises_is_one_line(faulty, cli_main, tmp_path):
    code, _, err = cli_main([*RUN, "--risk", "build_fails", "--out", str(tmp_path / "o")])
    line = one_line(code, err)
    assert line.startswith("error: riskdr.risk plugin 'build_fails' failed to build: "
                           "ValueError: cannot build this (at faulty_plugins.py:"), line
    with pytest.raises(PluginLoadError, match="failed to build"):
        rd.load("risk", "build_fails")


# ------------------------------------------------------------- checked at real sizes
REAL_SIZES = [
    (["--risk", "k3only", "--samples", "8"],
     "riskdr.risk plugin 'k3only' breaks the riskdr_core.RiskOperator contract at this run's "
     "sizes: costs of shape (8, 2) gave scores of shape (3,)"),
    (["--risk", "novmap"], "riskdr.risk plugin 'novmap' fails at this run's sizes "
                           "(K = 4, R = 2): NotImplementedError: vmap is only supported"),
    (["--sampler", "wrongshape"], "riskdr.samplers plugin 'wrongshape': theta['body_mass'] "
                                  "for 2 domain(s) has shape (2, 2), expected (2, "),
    (["--sampler", "nofield"], "riskdr.samplers plugin 'nofield' randomizes 'not_a_field', "
                               "which is not an array field"),
    (["--algorithm", "four_weights", "--samples", "8"],
     "riskdr.spc plugin 'four_weights' breaks the riskdr_core.SPCAlgorithm contract at this "
     "run's sizes: tell's weights have shape (4,), expected (8,)"),
]


@pytest.mark.parametrize(("args", "expected"), REAL_SIZES, ids=[a[1] for a, _ in REAL_SIZES])
def test_plugins_are_checked_at_the_runs_sizes(faulty, cli_main, tmp_path, args, expected):
    """They pass the load-time probe but not the run's sizes: refused before any output."""
    group = {"--risk": "risk", "--sampler": "samplers", "--algorithm": "spc"}[args[0]]
    rd.load(group, args[1])  # passes the load-time probe
    code, _, err = cli_main([*RUN, *args, "--out", str(tmp_path / "o")])
    assert expected in one_line(code, err)
    assert not (tmp_path / "o").exists()


def _study(tmp_path: Path, grid: str, risk: str = "mean") -> Path:
    spec = tmp_path / "study.toml"
    spec.write_text(textwrap.dedent(f"""
        [risk]
        name = "{risk}"
        [backend]
        name = "mujoco"
        [planner]
        samples = 4
        horizon = 0.1
        [episode]
        seconds = 0.04
        domains = 2
        [study]
        seeds = 1
        [study.grid]
        {grid}
        """))
    return spec


def test_study_refuses_an_operator_broken_at_its_sizes(faulty, cli_main, tmp_path):
    spec = _study(tmp_path, '"risk.name" = ["mean", "k3only"]')
    code, _, err = cli_main(["study", str(spec), "--out", str(tmp_path / "res")])
    line = one_line(code, err)
    assert "grid cell #2 (risk.name=k3only): riskdr.risk plugin 'k3only' breaks" in line
    assert not (tmp_path / "res").exists()  # refused before anything ran


@pytest.mark.slow
def test_a_failing_group_keeps_the_other_groups(faulty, cli_main, tmp_path):
    """An operator that fails only while the R = 2 group runs: that group's cell is lost
    (one line naming the operator), the R = 1 group still runs and is tabulated."""
    spec = _study(tmp_path, '"episode.domains" = [2, 1]', risk="fails_at_r2")
    res = tmp_path / "res"
    code, out, err = cli_main(["study", str(spec), "--out", str(res), "--no-progress",
                               "--no-figures", "--no-report"])
    line = one_line(code, err)
    assert line.startswith("error: riskdr.risk plugin 'fails_at_r2' failed during group 1"), line
    assert "RuntimeError: no answer for two domains (in a callback) (at faulty_plugins.py:" \
        in line
    assert "the other groups go on" in out
    cells = sorted(p.name for p in (res / "cells").glob("*.json"))
    assert len(cells) == 1 and cells[0].startswith("R1-")
    trials = (res / "trials.csv").read_text().splitlines()
    assert len(trials) == 2 and trials[1].startswith("R1-")
    assert "Not finished: 1 cell(s)" in (res / "summary.md").read_text()


# ------------------------------------------------------------------ non-finite scores
@pytest.mark.slow
def test_an_operator_that_returns_nan_warns_and_is_counted(faulty, cli_main, tmp_path):
    code, out, err = cli_main([*RUN, "--risk", "allnan", "--out", str(tmp_path / "o")])
    assert code == 0, err
    assert ("warning: 8 of 8 planner scores (100%) were non-finite: the risk operator "
            "'allnan' returned non-finite scores for tapes whose rollout costs were all "
            "finite") in out
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    assert m["nonfinite_scores"] == 8 and m["nonfinite_rollouts"] == 0  # 2 replans x K = 4


def test_nonfinite_warning_names_the_cause():
    def trials(scores, rollouts):
        return [{"nonfinite_scores": scores, "nonfinite_rollouts": rollouts}]

    sizes = dict(samples=4, iterations=1, replans=10, domains=2, risk="myop")
    assert nonfinite_warning(trials(20, 100), **sizes) is None  # half: not above the bar
    rollouts = nonfinite_warning(trials(21, 60), **sizes)
    assert rollouts.startswith("warning: 21 of 40 planner scores (52%) were non-finite: 60 "
                               "of 80 planner rollouts had a non-finite cost")
    operator = nonfinite_warning(trials(40, 3), **sizes)
    assert "the risk operator 'myop' returned non-finite scores" in operator
    assert nonfinite_warning([], **sizes) is None


def test_study_tables_count_nonfinite_scores(tmp_path):
    """``trials.csv`` has a ``nonfinite_scores`` column where every trial reports it (so a
    riskdr 0.2 directory keeps its columns); the summary counts them per cell."""
    from riskdr_core.experiment.grid import expand, load_study
    from riskdr_core.study import store, summary

    st = load_study({"study": {"seeds": 2, "grid": {"risk.name": ["mean", "max"]}}})
    cells = expand(st, check_plugins=False)
    out = tmp_path / "res"
    (out / "cells").mkdir(parents=True)
    errors = (rd.ErrorSpec("position"), rd.ErrorSpec("orientation"))

    def write(cell, scores):
        trials = [{"seed": s, "time_avg_cost": 1.0, "final_position_error": 0.1,
                   "final_orientation_error": 0.1, "time_to_goal": math.nan, "success": False,
                   "nonfinite_rollouts": 1, "planning_ms": 5.0, "planning_ms_per_seed": 2.5,
                   **({"nonfinite_scores": scores} if scores is not None else {})}
                  for s in st.seed_list()]
        curves = {"time": [0.0], "cost": [[1.0], [1.0]], "position_error": [[0.1], [0.1]],
                  "orientation_error": [[0.1], [0.1]]}
        store.write_cell(out, cell, st.seed_list(), trials, curves, {"wall_s": 1.0}, None,
                         errors)

    write(cells[0], 3)
    write(cells[1], None)  # a cell of riskdr 0.2 has no such count
    res = store.collect(out, st, cells, st.seed_list())
    assert "nonfinite_scores" not in res.metrics
    rows = {d["cell"]: d for d in res.summary()}
    assert rows[cells[0].id]["nonfinite_scores_total"] == 6
    assert rows[cells[1].id]["nonfinite_scores_total"] is None
    md = summary.summary_markdown(res)
    assert "| non-finite | non-finite scores |" in md and "| 2 | 6 |" in md and "| 2 | — |" in md
    write(cells[1], 0)
    res = store.collect(out, st, cells, st.seed_list())
    header = summary.trials_csv(res).splitlines()[0].split(",")
    assert header[header.index("nonfinite") + 1] == "nonfinite_scores"


def test_tutorial_shows_the_example_packages_code():
    """The risk-plugin tutorial's code is the example package's (its module docstring
    aside), so what it says about NaN costs is what the code does."""
    doc = (ROOT / "docs" / "tutorials" / "risk-plugin.md").read_text()
    src = (ROOT / "examples" / "riskdr-mean-cvar" / "riskdr_mean_cvar"
           / "__init__.py").read_text()
    shown = doc.split("```python\n", 1)[1].split("```", 1)[0]
    assert shown == src[src.index('"""', 3) + 3:].lstrip("\n")
    assert "jnp.inf" in shown
