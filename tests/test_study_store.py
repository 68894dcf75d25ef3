"""The study result store's reliability: one owner and one process per results directory,
write-then-rename outputs with one-line OS errors, schema-checked and hashed cell files,
strict JSON, diverged-trial counts and the JIT marker of timings. No physics: cells are
synthetic or come from the fake runner of tests/test_study.py."""

from __future__ import annotations

import json
import math
import os
import resource
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from test_study import fake_physics, study_dict, synthetic  # noqa: F401

from riskdr_core import ConfigError
from riskdr_core import grid as G  # noqa: N812
from riskdr_core import study as S  # noqa: N812
from riskdr_core.errors import OutputError
from riskdr_core.experiment.results import atomic_write_json, atomic_write_text
from riskdr_core.study import owner, store

FAKE = study_dict({"risk.name": ["mean", "max"]}, seeds=2, planner={"samples": 3})


def _quiet(_msg):
    pass


# ------------------------------------------------------------------------------ owner, lock
def test_another_study_is_refused_unless_forced(fake_physics, tmp_path):  # noqa: F811
    out = tmp_path / "res"
    S.run_study(FAKE, out, log=_quiet, figures=False)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    other = study_dict({"risk.name": ["mean", "min"]}, seeds=2, planner={"samples": 3})
    with pytest.raises(ConfigError, match=r"holds another study.*--force.*new --out"):
        S.run_study(other, out, log=_quiet, figures=False)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
    # more seeds is another study too; an output-only change (description) is not
    with pytest.raises(ConfigError, match="another study"):
        S.run_study(dict(FAKE, study=dict(FAKE["study"], seeds=3)), out, log=_quiet)
    same = dict(FAKE, study=dict(FAKE["study"], description="same study, new words"))
    assert S.run_study(same, out, log=_quiet, figures=False).computed == []
    # nor is smaller batching (a study cut short by a time limit or memory resumes so)
    notes = []
    smaller = dict(FAKE, study=dict(FAKE["study"], cells_per_call=2, seed_batch=1))
    assert S.run_study(smaller, out, log=notes.append, figures=False).computed == []
    assert not any("growing" in n for n in notes), notes
    notes = []
    res = S.run_study(other, out, log=notes.append, figures=False, force=True)
    assert len(res.computed) == 2 and any("replacing it" in n for n in notes)
    assert json.loads((out / "study.json").read_text())["config"]["study"]["grid"] == {
        "risk.name": ["mean", "min"]}


def test_a_study_that_grows_the_recorded_one_is_let_in(fake_physics, tmp_path):  # noqa: F811
    out = tmp_path / "res"
    S.run_study(FAKE, out, log=_quiet, figures=False)
    finished = {p.name: p.read_bytes() for p in (out / "cells").iterdir()}
    grown = study_dict({"risk.name": ["mean", "max", "min"]}, seeds=2, planner={"samples": 3})
    notes = []
    res = S.run_study(grown, out, log=notes.append, figures=False)
    ids = [c.id for c in G.expand(G.load_study(grown))]
    assert res.computed == [ids[2]] and sorted(res.skipped) == sorted(ids[:2])
    assert any("growing it (1 new cell)" in n for n in notes), notes
    assert all((out / "cells" / k).read_bytes() == v for k, v in finished.items())
    assert json.loads((out / "study.json").read_text())["config"]["study"]["grid"] == {
        "risk.name": ["mean", "max", "min"]}
    assert len(res.trials) == 3 * 2
    # shrinking it back would drop a cell from the tables: refused; so are other seeds;
    # the refusal says which
    with pytest.raises(ConfigError, match=rf"holds another study \(this study lacks 1 of "
                                          rf"its 3 cells: {ids[2]}; another config or grid\)"):
        S.run_study(FAKE, out, log=_quiet, figures=False)
    with pytest.raises(ConfigError, match=r"holds another study \(its seeds are 2 \(.*\), "
                                          r"this study's 3 \("):
        S.run_study(dict(grown, study=dict(grown["study"], seeds=3)), out, log=_quiet)
    with pytest.raises(ConfigError, match=r"its seeds differ from this study's from position "
                                          r"1 on: 1 against 5\)"):
        S.run_study(dict(grown, study=dict(grown["study"], seeds=[5, 2])), out, log=_quiet)


def test_a_second_process_is_refused_naming_the_holder(tmp_path, capsys, cli_main):
    out = tmp_path / "res"
    out.mkdir()
    ready = tmp_path / "ready"
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from pathlib import Path; from riskdr_core.study import owner\n"
        "with owner.exclusive_lock(Path(sys.argv[1])):\n"
        "    Path(sys.argv[2]).write_text('1'); time.sleep(60)\n"), str(out), str(ready)])
    try:
        deadline = time.monotonic() + 60
        while not ready.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert ready.exists()
        spec = tmp_path / "s.toml"
        spec.write_text("[study]\nseeds = 1\n")
        code, _, err = cli_main(["study", str(spec), "--out", str(out)], capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert f"PID {holder.pid}" in err and "in use" in err
        assert not (out / "study.json").exists() and not (out / "cells").exists()
    finally:
        holder.kill()
        holder.wait(30)
    # the OS released the lock with the process: it can be taken again
    with owner.exclusive_lock(out):
        assert (out / owner.LOCK_FILE).read_text().strip() == str(os.getpid())


# ------------------------------------------------------------------------------ outputs
@pytest.mark.parametrize("blocker", ["trials.csv", "paired.csv", "fig2a_cost.png", "cells"])
def test_output_paths_are_checked_before_computing(fake_physics, tmp_path, blocker):  # noqa: F811
    out = tmp_path / "res"
    out.mkdir()
    if blocker == "cells":
        (out / "cells").write_text("not a folder")
    else:
        (out / blocker).mkdir()
    with pytest.raises(OutputError, match=blocker) as err:
        S.run_study(FAKE, out, log=_quiet)
    assert len(str(err.value).splitlines()) == 1
    assert fake_physics == [] and not (out / "study.json").exists()
    if blocker == "fig2a_cost.png":  # not a figure when figures are off
        assert S.run_study(FAKE, out, log=_quiet, figures=False).complete


def test_a_failed_write_keeps_the_previous_file_and_is_one_line(tmp_path):
    out, _, _ = synthetic(tmp_path, {"risk.name": ["mean", "max"]})
    res = S.load_results(out)
    S.write_outputs(res)
    old = {n: (out / n).read_bytes() for n in ("fig2a_cost.png", "trials.csv")}
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    try:  # a full disk, as `ulimit -f 8` gives it: writes over 8 KiB fail with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (8192, hard))
        with pytest.raises(OutputError) as err:
            S.write_outputs(res)
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, handler)
    msg = str(err.value)
    assert len(msg.splitlines()) == 1 and "cannot write" in msg and "too large" in msg
    assert {n: (out / n).read_bytes() for n in old} == old
    assert not list(out.glob(".*.tmp"))
    with pytest.raises(OutputError, match="Is a directory"):
        atomic_write_text(out / "cells", "x")


def test_json_is_strict_and_nan_reads_back(tmp_path):
    p = tmp_path / "x.json"
    atomic_write_json(p, {"a": math.nan, "b": [1.0, math.inf], "c": np.float32(2.5),
                          "d": np.array([np.nan, 1.0])})
    strict = json.loads(p.read_text(), parse_constant=lambda c: pytest.fail(c))
    assert strict == {"a": None, "b": [1.0, None], "c": 2.5, "d": [None, 1.0]}
    out, _, cells = synthetic(tmp_path, {"risk.name": ["mean", "max"]})
    text = (out / "cells" / f"{cells[0].id}.json").read_text()
    assert "NaN" not in text and '"time_to_goal": null' in text
    res = S.load_results(out)
    assert math.isnan(res.cell_trials(cells[0].id)[1]["time_to_goal"])
    assert ",nan," in (S.trials_csv(res))


# ------------------------------------------------------------------------------ cell files
def test_cell_schema_and_record_hash(tmp_path):
    out, st, cells = synthetic(tmp_path, {"risk.name": ["mean", "max"]})
    seeds = st.seed_list()
    js = out / "cells" / f"{cells[0].id}.json"
    good = json.loads(js.read_text())
    assert good["record_sha256"] == store.record_digest(good)
    cases = [
        (dict(good, trials="oops"), "schema (trials"),
        (dict(good, trials=[{"seed": 1}] * 3), "schema (trials.0.time_avg_cost"),
        (dict(good, seeds="123"), "schema (seeds"),
        ({k: v for k, v in good.items() if k != "curves_sha256"}, "schema (curves_sha256"),
        (dict(good, trials=[dict(t, time_avg_cost=99.0) for t in good["trials"]]),
         "does not match its sha256"),
        (dict(good, trials=good["trials"][::-1]), "does not match its sha256"),
    ]
    for rec, needle in cases:
        js.write_text(json.dumps(rec))
        rec2, why = S.read_cell(out, cells[0], seeds)
        assert rec2 is None and needle in why, (needle, why)
    # a record without its hash is not trusted (riskdr 0.2 wrote it on every record)
    js.write_text(json.dumps({k: v for k, v in good.items() if k != "record_sha256"}))
    rec2, why = S.read_cell(out, cells[0], seeds)
    assert rec2 is None and "no record_sha256" in why
    # plot on a directory with a broken cell: the cell is missing, not a traceback
    js.write_text(json.dumps(dict(good, trials="oops")))
    res = S.load_results(out)
    assert res.missing == [cells[0].id]
    S.write_outputs(res, figures=False)


def test_cells_of_another_study_are_reused(fake_physics, tmp_path):  # noqa: F811
    """reuse copies a finished cell of the same resolved config and seeds from another
    results directory, whatever the other grid called it; the rest is computed. The fake
    cost depends on the risk operator's index in its group's bank, so a reused cell keeps
    its source's trials where a computed one would not."""
    src = tmp_path / "src"
    a = S.run_study(FAKE, src, log=_quiet, figures=False)  # risk.name: mean, max
    src_max = a.cell(name="max").id
    other = study_dict({"planner.samples": [3, 5]}, seeds=2, planner={"samples": 3},
                       risk={"name": "max"})
    out = tmp_path / "res"
    notes = []
    res = S.run_study(other, out, log=notes.append, figures=False, reuse=[src])
    (reused,) = res.reused
    assert reused != src_max and reused.endswith(src_max.rsplit("-", 1)[1])
    assert len(res.computed) == 1 and res.skipped == [] and res.complete
    assert any(f"cell {reused}: reused from {src / 'cells' / src_max}.json" in n
               for n in notes), notes
    cost = {t["cell"]: t["time_avg_cost"] for t in res.trials if t["seed"] == 1}
    src_cost = {t["cell"]: t["time_avg_cost"] for t in a.trials if t["seed"] == 1}
    # computed here, max is its bank's operator 0 (cost = seed); in src it was 1 (seed + 10)
    assert cost[reused] == src_cost[src_max] == 11.0 and cost[res.computed[0]] == 1.0
    rec = json.loads((out / "cells" / f"{reused}.json").read_text())
    assert rec["id"] == reused and rec["timing"]["reused_from"].endswith(f"{src_max}.json")
    # a resume finds it finished; other seeds do not match; a damaged source is not reused
    assert S.run_study(other, out, log=_quiet, figures=False).skipped == [c.id for c in
                                                                          res.cells]
    seeds3 = dict(other, study=dict(other["study"], seeds=3))
    assert S.run_study(seeds3, tmp_path / "res4", log=_quiet, figures=False,
                       reuse=[src]).reused == []
    js = src / "cells" / f"{src_max}.json"
    js.write_text(json.dumps(dict(json.loads(js.read_text()), trials=[])))
    fresh = S.run_study(other, tmp_path / "res2", log=_quiet, figures=False, reuse=[src])
    assert fresh.reused == [] and len(fresh.computed) == 2
    with pytest.raises(ConfigError, match=r"reuse: .* is not a study results directory"):
        S.run_study(other, tmp_path / "res3", log=_quiet, reuse=[tmp_path / "nowhere"])
    assert not (tmp_path / "res3").exists()


def test_invalid_cells_are_recomputed_with_a_note(fake_physics, tmp_path):  # noqa: F811
    out = tmp_path / "res"
    res = S.run_study(FAKE, out, log=_quiet, figures=False)
    victim = res.cells[0].id
    js = out / "cells" / f"{victim}.json"
    js.write_text(json.dumps(dict(json.loads(js.read_text()), trials={"a": 1})))
    notes = []
    again = S.run_study(FAKE, out, log=notes.append, figures=False)
    assert again.computed == [victim]
    assert any(victim in n and "schema" in n for n in notes)


# ------------------------------------------------------------------------------ summary
def test_diverged_trials_are_counted_and_jit_is_marked(tmp_path):
    out, _, cells = synthetic(tmp_path, {"risk.name": ["mean", "max"]})
    js = out / "cells" / f"{cells[1].id}.json"
    rec = json.loads(js.read_text())
    rec["trials"][2].update(diverged=True, success=False, time_avg_cost=None)
    rec["timing"]["includes_jit"] = True
    rec["record_sha256"] = store.record_digest(rec)
    js.write_text(json.dumps(rec))
    res = S.load_results(out)
    assert res.complete
    assert [t["diverged"] for t in res.trials] == [False] * 5 + [True]  # missing -> False
    rows = S.trials_csv(res).splitlines()
    assert rows[0].endswith(",nonfinite,diverged,failed") and rows[-1].endswith(",True,False")
    d = {x["cell"]: x for x in S.summarize(res)}
    assert (d[cells[0].id]["diverged"], d[cells[1].id]["diverged"]) == (0, 1)
    assert not d[cells[0].id]["includes_jit"] and d[cells[1].id]["includes_jit"]
    md = S.summary_markdown(res)
    assert "| 1/3 |" in md and "5.0 †" in md and "excluding compilation" in md
    assert "| failed |" not in md  # no trial failed: no column
    # a trial that met the task's failure test: counted in a column of its own
    js0 = out / "cells" / f"{cells[0].id}.json"
    rec0 = json.loads(js0.read_text())
    rec0["trials"][0].update(failed=True, success=False)
    rec0["record_sha256"] = store.record_digest(rec0)
    js0.write_text(json.dumps(rec0))
    res = S.load_results(out)
    assert [t["failed"] for t in res.trials] == [True] + [False] * 5
    d = {x["cell"]: x for x in S.summarize(res)}
    rest = sum(bool(t["success"]) for t in rec0["trials"][1:])
    assert (d[cells[0].id]["failed"], d[cells[0].id]["successes"]) == (1, rest)
    md = S.summary_markdown(res)
    assert "| diverged | failed | non-finite |" in md and "| 0/3 | 1/3 |" in md
    # the diverged trial's NaN cost is left out of the paired difference
    S.write_outputs(res, figures=False)
    (row,) = (out / "paired.csv").read_text().splitlines()[1:]
    assert row.split(",")[5] == "2"  # time_avg_cost_n: 2 of 3 pairs


def test_cli_no_figures_says_no_figures(fake_physics, tmp_path, capsys, cli_main):  # noqa: F811
    spec = tmp_path / "s.toml"
    spec.write_text('[planner]\nsamples = 3\nhorizon = 0.1\n[episode]\nseconds = 1.0\n'
                    '[study]\nseeds = 2\n[study.grid]\n"risk.name" = ["mean", "max"]\n')
    code, out, err = cli_main(["study", str(spec), "--out", str(tmp_path / "r"),
                               "--no-figures", "--no-progress"], capsys)
    assert code == 0, err
    lines = [x.replace(str(tmp_path), "TMP") for x in out.strip().splitlines()]
    assert "wrote TMP/r (summary.md, trials.csv, paired.csv)" in lines
    assert lines[-1] == "wrote TMP/r/report.html"  # the report (--no-report skips it)
    assert not list((tmp_path / "r").glob("fig*"))
    assert G.load_study(spec).seed_list() == [1, 2]


def test_cells_from_before_failure_tests_get_them_from_their_curves():
    """A cell record whose trials have no ``failed`` (computed before riskdr had failure
    tests) is read with the task's failure test applied to its stored per-replan errors,
    as the metrics compute it now; a record that has the field is read as stored."""
    from riskdr_core.experiment.config import RunConfig

    cfg = RunConfig.model_validate({"task": {"name": "cube_rotate"}})
    cell = G.Cell(id="c", name="c", hash="h", values={}, labels={}, config=cfg)
    pos = np.array([[0.01, 0.08, 0.01],     # dropped (beyond 5 cm) mid-episode, came back
                    [0.01, 0.01, 0.01],     # never dropped
                    [0.01, 0.01, 0.01]])    # dropped at the end only
    ori = np.full((3, 3), 0.05)
    old = [{"seed": s, "time_avg_cost": 0.1, "final_position_error": fp,
            "final_orientation_error": 0.05, "time_to_goal": 0.1, "success": True}
           for s, fp in ((1, 0.01), (2, 0.01), (3, 0.2))]
    rec = {"trials": old, "curves": {"position_error": pos, "orientation_error": ori}}
    tasks: dict = {}
    got = store._with_failure_test(cell, rec, tasks)
    assert [t["failed"] for t in got] == [True, False, True]
    assert [t["success"] for t in got] == [False, True, False]
    assert math.isnan(got[0]["time_to_goal"]) and got[1]["time_to_goal"] == 0.1
    assert "failed" not in old[0]  # the record itself is not changed
    new = [{**t, "failed": False} for t in old]
    assert store._with_failure_test(cell, {**rec, "trials": new}, tasks) is new
    push = G.Cell(id="p", name="p", hash="h", values={}, labels={}, config=RunConfig())
    assert store._with_failure_test(push, rec, {}) is old  # pusht has no failure test
