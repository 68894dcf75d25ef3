"""Damaged files, paths the OS refuses, full disks and interruptions: one line on stderr
(exit status 2; 130 for a Ctrl-C), no traceback, nothing already computed lost.

No physics: results directories are synthetic (tests/test_study.py's ``synthetic``: cells
written directly), and a study whose cells are all finished runs none.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_bad_input import bad
from test_registry import _fake_dist, fake_plugins  # noqa: F401
from test_study import study_dict, synthetic
from typer.testing import CliRunner

from riskdr_core import study as S  # noqa: N812
from riskdr_core.cli.main import app
from riskdr_core.errors import OutputError, RiskdrError
from riskdr_core.experiment.grid import load_study
from riskdr_core.experiment.results import atomic_write_json, environment
from riskdr_core.study import owner, store

GRID = {"risk.name": ["mean", "max"]}
SEEDS = 3
LONG = "x" * 300  # longer than any filesystem's name limit (255 bytes)


def _quiet(_msg):
    pass


@pytest.fixture
def res(tmp_path):
    """A finished synthetic study with its tables and environment.json: ``(out, cells)``."""
    out, _, cells = synthetic(tmp_path, GRID, seeds=SEEDS)
    S.write_outputs(S.load_results(out), figures=False)
    atomic_write_json(out / "environment.json", environment())
    return out, cells


def _files(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file()}


# ------------------------------------------------------------------- the lock file
def test_lock_on_a_full_disk_is_one_line_and_changes_nothing(res, monkeypatch):
    """ENOSPC writing the PID into the lock file: an OutputError (one line), and the
    results directory is as it was (the lock file it made is gone again)."""
    out, _ = res
    before = _files(out)

    def full(fd, data, offset):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(owner.os, "pwrite", full)
    with pytest.raises(OutputError) as err:
        S.run_study(study_dict(GRID, seeds=SEEDS), out, log=_quiet, figures=False)
    msg = str(err.value)
    assert isinstance(err.value, RiskdrError) and len(msg.splitlines()) == 1
    assert "cannot write the lock file" in msg and "No space left on device" in msg
    monkeypatch.undo()
    assert _files(out) == before


def test_the_lock_file_goes_with_its_owner(tmp_path):
    out = tmp_path / "res"
    out.mkdir()
    lock = out / owner.LOCK_FILE
    with owner.exclusive_lock(out):
        assert lock.read_text().strip() == str(os.getpid())
        with pytest.raises(RiskdrError, match=f"in use by another riskdr study \\(PID "
                                              f"{os.getpid()}\\)"), owner.exclusive_lock(out):
            pass  # a second holder (another open file) is refused, the first one kept
        assert lock.is_file()
    assert not lock.exists()
    with pytest.raises(ZeroDivisionError), owner.exclusive_lock(out):
        1 / 0  # noqa: B018
    assert not lock.exists()
    lock.write_text("4242\n")  # left by a killed holder: no lock on it, taken over
    with owner.exclusive_lock(out):
        assert lock.read_text().strip() == str(os.getpid())
    assert not lock.exists()


def test_a_lock_taken_on_a_file_its_holder_removed_is_taken_again(tmp_path):
    """The race of removing the file: the holder removes it between our open and our
    lock; the lock we then get is on a file nobody else can find, so it is let go and
    taken on the file there now."""
    import fcntl

    path = tmp_path / owner.LOCK_FILE
    opened = []

    class Racy:
        LOCK_EX, LOCK_NB, LOCK_UN = fcntl.LOCK_EX, fcntl.LOCK_NB, fcntl.LOCK_UN

        @staticmethod
        def flock(fd, op):
            opened.append(os.fstat(fd).st_ino)
            if len(opened) == 1:  # the previous holder releases: removes the file
                path.unlink()
            fcntl.flock(fd, op)

    fd = owner._take_lock(path, tmp_path, Racy)
    try:
        assert len(opened) == 2 and os.fstat(fd).st_ino == os.stat(path).st_ino
    finally:
        os.close(fd)


def test_a_study_leaves_no_lock_file(res):
    out, cells = res
    again = S.run_study(study_dict(GRID, seeds=SEEDS), out, log=_quiet, figures=False)
    assert sorted(again.skipped) == sorted(c.id for c in cells) and again.computed == []
    assert not (out / owner.LOCK_FILE).exists()


# ------------------------------------------------------------------- a damaged study.json
DAMAGE = {
    "truncated": lambda b: b[: len(b) // 2],
    "not UTF-8": lambda b: b"\xff\xfe" + b[2:],
    "no config": lambda b: json.dumps({k: v for k, v in json.loads(b).items()
                                       if k != "config"}).encode(),
    "no cells": lambda b: json.dumps({k: v for k, v in json.loads(b).items()
                                      if k != "cells"}).encode(),
    "bad seeds": lambda b: json.dumps(dict(json.loads(b), seeds="1,2,3")).encode(),
    "a list": lambda b: b"[]",
}
WHY = {"truncated": "not valid JSON", "not UTF-8": "not UTF-8", "no config": '"config" is '
       "missing", "no cells": '"cells" is missing', "bad seeds": '"seeds" is missing or not',
       "a list": "not a riskdr study record"}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_a_damaged_study_json_is_rebuilt_and_the_cells_resumed(res, damage):
    from riskdr_core.study.record import read_record

    out, cells = res
    sj = out / "study.json"
    good = json.loads(sj.read_text())
    cell_files = {p.name: p.read_bytes() for p in (out / "cells").iterdir()}
    sj.write_bytes(DAMAGE[damage](sj.read_bytes()))
    assert WHY[damage] in read_record(sj)[1]
    notes = []
    again = S.run_study(study_dict(GRID, seeds=SEEDS), out, log=notes.append, figures=False)
    assert again.computed == [] and sorted(again.skipped) == sorted(c.id for c in cells)
    assert any("study.json" in n and "is damaged" in n and WHY[damage] in n
               and "resuming from the intact cell files" in n for n in notes), notes
    rebuilt, why = read_record(sj)
    assert why is None and rebuilt["config"] == good["config"]
    assert [c["id"] for c in rebuilt["cells"]] == [c["id"] for c in good["cells"]]
    assert {p.name: p.read_bytes() for p in (out / "cells").iterdir()} == cell_files


def test_a_damaged_study_json_beside_another_studys_cells_is_refused(res):
    """Cells of other seeds (or configs) beside a damaged study.json may be another
    study's: refused like another study, naming the damaged file; nothing is touched."""
    out, _ = res
    sj = out / "study.json"
    sj.write_bytes(sj.read_bytes()[:100])
    before = _files(out)
    with pytest.raises(RiskdrError) as err:
        S.run_study(study_dict(GRID, seeds=2), out, log=_quiet, figures=False)
    msg = str(err.value)
    assert len(msg.splitlines()) == 1 and "study.json" in msg and "is damaged" in msg
    assert "2 cell file(s) of another config or seeds" in msg and "--force" in msg
    assert _files(out) == before


@pytest.mark.parametrize("command", ["plot", "report"])
@pytest.mark.parametrize("damage", ["truncated", "no config", "not UTF-8"])
def test_plot_and_report_name_a_damaged_study_json(res, command, damage):
    out, _ = res
    sj = out / "study.json"
    sj.write_bytes(DAMAGE[damage](sj.read_bytes()))
    line = bad([command, str(out)])
    assert "study.json' is damaged" in line and WHY[damage] in line
    assert "run the study again" in line


# ------------------------------------------------------------------- cell files
def test_a_cell_without_its_digest_is_not_finished(res):
    """A cell whose trial value was edited and whose record_sha256 was deleted: not
    trusted (recomputed by a study; missing in plot and report)."""
    out, cells = res
    js = store.cell_json(out, cells[0].id)
    rec = json.loads(js.read_text())
    rec["trials"][0]["time_avg_cost"] = -123.0
    del rec["record_sha256"]
    js.write_text(json.dumps(rec))
    got, why = store.read_cell(out, cells[0], list(range(1, SEEDS + 1)))
    assert got is None and "no record_sha256" in why
    loaded = S.load_results(out)
    assert loaded.missing == [cells[0].id]
    assert -123.0 not in [t["time_avg_cost"] for t in loaded.trials]


# ------------------------------------------------------------------- report and plot
OPTIONAL = {"environment.json": "the study's next run rewrites it",
            "paired.csv": "riskdr plot rewrites it"}


DAMAGED_OPTIONAL = [
    ("environment.json", b"\x80\x81\xfe\xff" * 50, "it is not UTF-8 text"),
    ("environment.json", b'{"python": "3.11', "it is not valid JSON"),
    ("environment.json", b"[1, 2]", "it holds no JSON table"),
    ("paired.csv", b"\x80\x81\xfe\xff" * 50, "it is not UTF-8 text"),
    ("paired.csv", "cell,reference\nR0,caf\u00e9\n".encode("latin-1"), "it is not UTF-8"),
]


@pytest.mark.parametrize(("name", "data", "why"), DAMAGED_OPTIONAL,
                         ids=["env binary", "env cut", "env list", "paired binary",
                              "paired latin-1"])
def test_report_skips_a_damaged_optional_file_with_a_note(res, name, data, why):
    out, _ = res
    (out / name).write_bytes(data)
    r = CliRunner().invoke(app, ["report", str(out)])
    assert r.exit_code == 0, r.output
    assert "Traceback" not in r.output
    note = f"note: skipping {str(out / name)!r}: {why}"
    assert note in r.output and OPTIONAL[name] in r.output, r.output
    assert (out / "report.html").stat().st_size > 1000


@pytest.mark.parametrize("name", list(OPTIONAL))
def test_plot_rewrites_a_damaged_optional_file(res, name):
    out, _ = res
    (out / name).write_bytes(b"\x80\x81\xfe\xff" * 50)
    r = CliRunner().invoke(app, ["plot", str(out)])
    assert r.exit_code == 0, r.output
    if name == "paired.csv":
        assert (out / name).read_text().startswith("cell,reference")


def test_plot_removes_the_figures_of_cells_that_are_gone(res):
    """Figures are drawn from finished cells only: with the cells' files gone, `riskdr
    plot` removes the old figures instead of leaving them for the report to show."""
    import shutil

    out, _ = res
    S.write_outputs(S.load_results(out))
    figs = sorted(p.name for p in out.glob("fig2*.png"))
    assert "fig2a_cost.png" in figs
    (out / "keep.png").write_bytes(b"a user's own file")
    shutil.rmtree(out / "cells")
    r = CliRunner().invoke(app, ["plot", str(out)])
    assert r.exit_code == 0 and "not finished" in r.output, r.output
    assert not list(out.glob("fig2*")) and (out / "keep.png").exists()


# ------------------------------------------------------------------- paths
PATHS = [
    (["run", "--seconds", "0.1", "--no-video", "--out", LONG], "File name too long"),
    (["run", f"{LONG}.toml"], "config file"),
    (["study", f"{LONG}.toml"], "config file"),
    (["study", "--preset", "quick", "--no-progress", "--out", LONG], "File name too long"),
    (["plot", LONG], "results directory"),
    (["report", LONG], "results directory"),
]


@pytest.mark.parametrize(("args", "expected"), PATHS,
                         ids=["run --out", "run FILE", "study FILE", "study --out", "plot",
                              "report"])
def test_paths_too_long_for_the_filesystem_are_one_line(args, expected, tmp_path,
                                                        monkeypatch):
    monkeypatch.chdir(tmp_path)
    line = bad(args)
    assert expected in line and "File name too long" in line and " characters)" in line
    assert len(line) < 300  # the name is shortened


@pytest.mark.parametrize(("out", "expected"), [
    (f"{LONG}.html", "File name too long"),
    ("/dev/null/x.html", "--out '/dev/null/x.html': '/dev/null' is not a directory"),
    ("/dev/null/a/x.html", "Not a directory"),
    ("DIR", "is a directory; give a file name"),
], ids=["too long", "in a device", "under a device", "a directory"])
def test_report_out_is_checked_in_one_line(res, out, expected, monkeypatch):
    results, _ = res
    monkeypatch.chdir(results.parent)
    line = bad(["report", str(results), "--out", str(results) if out == "DIR" else out])
    assert expected in line


def test_an_os_error_on_a_path_is_one_line_through_main(cli_main, monkeypatch):
    """A path the OS refuses somewhere the checks do not see still gives one line."""
    import riskdr_core.study

    def refuse(path):
        raise OSError(errno.ENAMETOOLONG, os.strerror(errno.ENAMETOOLONG), "y" * 5000)

    monkeypatch.setattr(riskdr_core.study, "load_results", refuse)
    code, _, err = cli_main(["plot", "anything"])
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "File name too long" in err and "(5000 characters)" in err


# ------------------------------------------------------------------- nesting, duplicates
DEEP = "[" * 3000 + "]" * 3000
DEEP_SET = [
    (["--set", f"planner.samples={DEEP}"], "--set planner.samples: the value nests"),
    (["--set", "planner.samples=" + "{a: " * 3000 + "1" + "}" * 3000], "more than 64 levels"),
    (["--set", f"planner.samples={'[' * 65}{']' * 65}"], "more than 64 levels deep"),
    (["--set", ".".join(["a"] * 3000) + "=1"], "a key path of more than 64 parts"),
    (["--risk", f"cvar:alpha={DEEP}"], "option 'alpha': the value nests"),
]


@pytest.mark.parametrize(("args", "expected"), DEEP_SET,
                         ids=["list 3000", "table 3000", "list 65", "key path", "plugin option"])
def test_deeply_nested_set_values_are_one_line(args, expected, tmp_path):
    out = tmp_path / "out"
    line = bad(["run", "--no-video", "--seconds", "0.1", *args, "--out", str(out)])
    assert expected in line and len(line) < 300
    assert not out.exists()


@pytest.mark.parametrize("suffix", [".json", ".yaml", ".toml"])
@pytest.mark.parametrize("levels", [65, 3000])
def test_deeply_nested_files_are_one_line(suffix, levels, tmp_path):
    nested = "[" * levels + "]" * levels
    text = {".json": f'{{"seed": {nested}}}', ".yaml": f"seed: {nested}\n",
            ".toml": f"seed = {nested}\n"}[suffix]
    path = tmp_path / f"deep{suffix}"
    path.write_text(text)
    line = bad(["run", str(path), "--out", str(tmp_path / "out")])
    assert f"config file {str(path)!r} is malformed: it nests its values more than 64 " \
           "levels deep" in line


def test_a_yaml_merge_key_still_overrides(tmp_path):
    """``<<: *base`` then a key of the base is an override, not a duplicate."""
    from riskdr_core.validation import read_file

    p = tmp_path / "merge.yaml"
    p.write_text("base: &b {seed: 1, samples: 3}\nrun:\n  <<: *b\n  seed: 2\n")
    assert read_file(p)["run"] == {"seed": 2, "samples": 3}


# ------------------------------------------------------------------- Ctrl-C
def test_ctrl_c_says_what_is_saved_on_stderr(res, cli_main, monkeypatch):
    """typer turns a KeyboardInterrupt into exit status 130 and prints nothing: the study
    says how many cells are saved, on stderr (stdout may be a log file or a pipe)."""
    from riskdr_core.study import executor

    out, cells = res
    store.cell_json(out, cells[1].id).unlink()  # one cell left to compute
    spec = out.parent / "study.json"
    spec.write_text(json.dumps(study_dict(GRID, seeds=SEEDS)))

    def interrupted(units, commit, log):
        raise KeyboardInterrupt

    monkeypatch.setattr(executor, "_run_local", interrupted)
    code, stdout, stderr = cli_main(["study", str(spec), "--out", str(out), "--no-progress",
                                     "--no-report"])
    assert code == 130, stderr
    want = f"interrupted: 1 of 2 cells are saved in {out}; run the same command again"
    assert want in stderr and "interrupted" not in stdout and "Traceback" not in stderr
    assert store.read_cell(out, cells[0], load_study(spec).seed_list())[0] is not None


def test_ctrl_c_in_a_run_says_how_far_it_got(cli_main, monkeypatch, tmp_path):
    """``riskdr run`` interrupted: how many replans were done and that the run directory
    was not written (it is written when the episode ends), on stderr; exit status 130."""
    from riskdr_core.experiment import runner

    def interrupted(cfg, out, *, progress, **kw):
        progress(3, 10)
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "run_episode", interrupted)
    out = tmp_path / "run"
    code, stdout, stderr = cli_main(["run", "--seconds", "0.5", "--out", str(out),
                                     "--no-video"])
    assert code == 130, stderr
    want = f"interrupted: 3 of 25 replans done; nothing is written to {out}"
    assert want in stderr and "interrupted" not in stdout and "Traceback" not in stderr
    assert not any(out.iterdir())


# ------------------------------------------------------------------- list-plugins
def test_list_plugins_imports_no_plugin(tmp_path):
    """The listing reads entry points and each plugin's source: no plugin module, and none
    of MuJoCo, evosax, Ray or Warp, is imported; the summaries are the plugins' own."""
    import riskdr_core
    from riskdr_core import registry

    child = ("import json, sys; from riskdr_core.cli.main import main\n"
             "sys.argv = ['riskdr', 'list-plugins', '--json']\n"
             "try:\n    main()\nexcept SystemExit:\n    pass\n"
             "print('MODULES' + json.dumps(sorted(sys.modules)))\n")
    r = subprocess.run([sys.executable, "-c", child], capture_output=True, text=True,
                       timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    listing, modules = r.stdout.split("MODULES")
    rows = {(x["group"], x["name"]): x for x in json.loads(listing)}
    heavy = ("mujoco", "evosax", "ray", "warp", "mujoco_warp")
    plugin_packages = {i.value.split(".")[0].split(":")[0] for i in riskdr_core.available()}
    plugin_packages.discard("riskdr_core")
    imported = {m.split(".")[0] for m in json.loads(modules)}
    assert not imported & (set(heavy) | plugin_packages), imported & (set(heavy)
                                                                      | plugin_packages)
    for (group, name), row in rows.items():
        if row["distribution"] == registry.BUILTIN_DIST and row["status"] == "unchecked":
            assert row["summary"] == registry.load_plugin(group, name,
                                                          check_extras=False).summary, name


def test_list_plugins_tells_from_metadata_and_source(fake_plugins, tmp_path):  # noqa: F811
    """Without importing anything: summaries through a re-export, a module that does not
    parse is broken, a missing extra is not installed, two distributions of one name are
    broken, a third-party name of a built-in is shadowed; the rest is unchecked."""
    import importlib

    from riskdr_core.plugin_listing import list_plugins

    _fake_dist(tmp_path, "syntax-plugins", """
        [riskdr.risk]
        typo = bad_syntax:typo
        """, {"bad_syntax": "from riskdr_core import plugin\n@plugin()\ndef typo(:\n"})
    importlib.invalidate_caches()
    infos = {(i.name, i.distribution): i for i in list_plugins("risk")}
    typo = infos[("typo", "syntax-plugins")]
    assert typo.status == "broken" and "bad_syntax.py line 3: SyntaxError" in typo.error
    assert infos[("badshape", "bad-plugins")].summary == "returns (K, R)"
    assert infos[("badshape", "bad-plugins")].status == "unchecked"
    assert infos[("twice", "bad-plugins")].summary == "Mean over domains (risk-neutral)"
    assert infos[("twice", "other-plugins")].status == "broken"
    assert "more than one distribution" in infos[("twice", "other-plugins")].error
    assert infos[("needsextra", "bad-plugins")].status == "not installed"
    assert infos[("mean", "bad-plugins")].status == "shadowed"
    assert infos[("mean", "riskdr")].status == "unchecked"
    assert "bad_syntax" not in sys.modules and "bad_object" not in sys.modules
