"""A results directory written by riskdr 0.2 still loads, plots, reports, resumes and grows.

``tests/data/study_v0_2/`` was made by riskdr 0.2.0 (git 3b6733a) from
``tests/data/study_v0_2.toml``: Push-T on the native MuJoCo backend, R in {0, 2} x {mean,
max}, 2 seeds, 1 s episodes, K = 16 (its cells, ``study.json``, ``environment.json`` and the
tables 0.2 wrote; the figures and the report are left out, the tests draw them).
``tests/data/study_v0_2_grown_trials.csv`` is the ``trials.csv`` riskdr 0.2 wrote after
growing that study by ``risk.name = min``. The commands::

    git archive 3b6733a | tar -x -C /tmp/riskdr-0.2
    PYTHONPATH=/tmp/riskdr-0.2:/tmp/riskdr-0.2/plugins:/tmp/riskdr-0.2/tasks \\
        python -m riskdr_core.cli.main study tests/data/study_v0_2.toml --out OUT --no-report
    ... the same with --set 'study.grid.risk.name=[mean,max,min]' --no-figures

Riskdr 0.2 named Push-T's errors ``position`` and ``orientation``; Push-T declares those
names (``Task.error_specs``), so its columns (``final_position_error``, ...) stay the same.
"""

from __future__ import annotations

import csv
import io
import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

import riskdr_core as rd
from riskdr_core.cli.main import app
from riskdr_core.experiment.grid import load_study
from riskdr_core.study import store, summary

DATA = Path(__file__).parent / "data"
STUDY = DATA / "study_v0_2"
CONFIG = DATA / "study_v0_2.toml"
CELLS = ["R0-mean-e4876357b9", "R0-max-f41c9f4f2c", "R2-mean-204db87df6",
         "R2-max-6c53b736f9"]
COLUMNS_0_2 = ["cell", "episode.domains", "risk.name", "seed", "time_avg_cost",
               "final_position_error", "final_orientation_error", "time_to_goal", "success",
               "planning_ms", "planning_ms_per_seed", "nonfinite", "diverged", "failed"]
TIMING = ("planning_ms", "planning_ms_per_seed")  # wall times: differ run to run


@pytest.fixture
def v02(tmp_path):
    """A copy of the 0.2 results directory (the stored one stays as it is)."""
    out = tmp_path / "study"
    shutil.copytree(STUDY, out)
    return out


def _rows(text: str) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def _cells(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / "cells").iterdir())}


def test_it_loads_with_pushts_error_columns():
    res = rd.load_results(STUDY)
    assert res.complete and [c.id for c in res.cells] == CELLS and len(res.trials) == 8
    assert res.error_names == ("position", "orientation")  # its curves, described by pusht
    assert [(e.unit, e.goal) for e in res.errors] == [("m", 0.02), ("rad", 0.1)]
    assert list(res.trials[0]) == COLUMNS_0_2
    assert set(res.curves[CELLS[0]]) == {"time", "cost", "position_error", "orientation_error"}
    # trials.csv comes back byte for byte as riskdr 0.2 wrote it
    text = summary.trials_csv(res)
    assert text == (STUDY / "trials.csv").read_text()
    assert text.splitlines()[0].split(",") == COLUMNS_0_2


def test_plot_and_report_redraw_it(v02):
    for name in ("summary.md", "trials.csv", "paired.csv", "curves.npz"):
        (v02 / name).unlink()
    r = CliRunner().invoke(app, ["plot", str(v02)])
    assert r.exit_code == 0, r.output
    for stem in ("fig2a_cost", "fig2b_position_error", "fig2b_orientation_error"):
        assert (v02 / f"{stem}.png").stat().st_size > 1000, stem
    assert (v02 / "trials.csv").read_text() == (STUDY / "trials.csv").read_text()
    md = (v02 / "summary.md").read_text()
    assert "final position error [m]" in md and "final orientation error [rad]" in md
    assert all(f"`{c}`" in md for c in CELLS)
    # paired.csv keeps 0.2's columns (and adds the orientation error's)
    old = _rows((STUDY / "paired.csv").read_text())
    new = _rows((v02 / "paired.csv").read_text())
    assert [r["cell"] for r in new] == [r["cell"] for r in old]
    assert all(new_r[k] == v for old_r, new_r in zip(old, new, strict=True)
               for k, v in old_r.items())
    assert "final_orientation_error_mean_diff" in new[0]
    r = CliRunner().invoke(app, ["report", str(v02)])
    assert r.exit_code == 0, r.output
    page = (v02 / "report.html").read_text()
    assert "final position error [m]" in page and "fig2b_orientation_error" in page


def test_the_same_study_resumes_it(v02):
    before = _cells(v02)
    res = rd.run_study(CONFIG, v02, figures=False, log=lambda m: None)
    assert res.computed == [] and res.skipped == CELLS
    assert _cells(v02) == before  # no cell file rewritten
    assert (v02 / "trials.csv").read_text() == (STUDY / "trials.csv").read_text()


def test_one_more_grid_value_computes_only_the_new_cells(v02):
    """Growing the 0.2 study by ``risk.name = min`` computes the two ``min`` cells only,
    and they agree with the ones riskdr 0.2 computed (every number but wall times)."""
    before = _cells(v02)
    study = load_study(CONFIG, ["study.grid.risk.name=[mean,max,min]"])
    res = rd.run_study(study, v02, figures=False, log=lambda m: None)
    assert sorted(res.computed) == ["R0-min-8f60d4d025", "R2-min-53e06385fd"]
    assert sorted(res.skipped) == sorted(CELLS)
    assert all(_cells(v02)[name] == data for name, data in before.items())
    got = _rows((v02 / "trials.csv").read_text())
    want = _rows((DATA / "study_v0_2_grown_trials.csv").read_text())
    assert list(got[0]) == COLUMNS_0_2
    strip = [{k: v for k, v in r.items() if k not in TIMING} for r in (*got, *want)]
    assert strip[:len(got)] == strip[len(got):]
    # the new cells list their errors; the 0.2 ones still have none (and still read)
    rec = json.loads((v02 / "cells" / "R2-min-53e06385fd.json").read_text())
    assert [e["name"] for e in rec["errors"]] == ["position", "orientation"]
    assert "errors" not in json.loads((v02 / "cells" / f"{CELLS[0]}.json").read_text())


def test_a_cell_whose_task_declares_other_errors_now(v02):
    """The rule for a 0.2 cell of a task that has renamed its errors since: it loads with
    the errors it stored (its ``<name>_error`` curves), and a study does not resume it."""
    res = rd.load_results(v02)
    cell = res.cells[0]
    seeds = res.config.seed_list()
    rec, why = store.read_cell(v02, cell, seeds, errors=("angle",))
    assert rec is None
    assert why == ("its errors (position, orientation) are not the ones its task declares "
                   "now (angle)")
    rec, why = store.read_cell(v02, cell, seeds, errors=("orientation", "position"))
    assert why is None and [e.name for e in store.cell_errors(rec)] == [
        "position", "orientation"]
