"""``riskdr report`` and ``riskdr view``, checked in a real headless Chromium.

One tiny study (2 cells x 2 seeds x 0.2 s, native MuJoCo) and one tiny live episode
(K = 4, R = 2, 0.2 s) are shared by the tests. The browser checks read what the pages write
into ``<body data-*>`` after they have loaded (``--dump-dom``) and look at a screenshot's
pixels; they are skipped, with the reason, where no Chromium is installed.
"""

from __future__ import annotations

import itertools
import json
import re
import shutil
import subprocess
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from riskdr_core.tools.viewer import convex_hull

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")
                 if shutil.which(n)), None)
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="no Chromium installed (apt-get install chromium); .ci/run "
                             "installs it")

TINY_STUDY = {"backend": {"name": "mujoco"}, "planner": {"samples": 8, "horizon": 0.1},
              "episode": {"seconds": 0.2, "domains": 2},
              "study": {"seeds": 2, "grid": {"risk.name": ["mean", "max"]}}}


def chromium(url: str, tmp: Path, *, screenshot: Path | None = None,
             size: str = "1280,1600") -> str:
    """Load ``url`` headless; returns the DOM after load (and writes ``screenshot``)."""
    args = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
            f"--user-data-dir={tmp / 'chromium-profile'}", f"--window-size={size}",
            "--virtual-time-budget=4000"]
    if screenshot is not None:
        subprocess.run([*args, f"--screenshot={screenshot}", url], check=True,
                       capture_output=True, timeout=90)
    out = subprocess.run([*args, "--dump-dom", url], check=True, capture_output=True,
                         text=True, timeout=90)
    return out.stdout


def body_attrs(dom: str) -> dict[str, str]:
    body = re.search(r"<body([^>]*)>", dom)
    assert body, dom[:500]
    return dict(re.findall(r'data-([\w-]+)="([^"]*)"', body.group(1)))


def pixel_std(png: Path, box: tuple[int, int, int, int] | None = None) -> float:
    from PIL import Image

    img = Image.open(png).convert("RGB")
    if box:
        img = img.crop(box)
    return float(np.asarray(img, float).std())


@pytest.fixture(scope="session")
def tiny_results(tmp_path_factory):
    """The tiny study's results directory; its log lines are in ``../study.log``."""
    from riskdr_core import run_study
    from riskdr_core.study.groups import clear_compiled

    # a group compiled by an earlier test in this process would be reused, and its first
    # cell would then include no compilation: these tests read the first-cell marks
    clear_compiled()
    out = tmp_path_factory.mktemp("report") / "res"
    log: list[str] = []
    run_study(TINY_STUDY, out, log=log.append)
    (out.parent / "study.log").write_text("\n".join(log) + "\n")
    return out


def copy_results(src: Path, dst: Path, *, leave_out: tuple[str, ...] = ()) -> Path:
    """A copy of a results directory (its files but ``leave_out``, and its cells)."""
    dst.mkdir()
    for p in src.iterdir():
        if p.is_file() and p.name not in leave_out:
            shutil.copy(p, dst / p.name)
    shutil.copytree(src / "cells", dst / "cells")
    return dst


def table_text(page: str, table_id: str) -> tuple[list[str], list[list[str]]]:
    """A table of a page as text: (header, rows), tags and ``<wbr>`` removed."""
    import html

    m = re.search(rf'<table[^>]*id="{table_id}"[^>]*>(.*?)</table>', page, re.S)
    assert m, table_id

    def cells(row: str, tag: str) -> list[str]:
        return [html.unescape(re.sub(r"<[^>]+>", "", c)).replace("\u00a0", " ").strip()
                for c in re.findall(rf"<{tag}[^>]*>(.*?)</{tag}>", row, re.S)]

    rows = re.findall(r"<tr>(.*?)</tr>", m.group(1), re.S)
    return cells(rows[0], "th"), [cells(r, "td") for r in rows[1:]]


@pytest.fixture(scope="session")
def live_run(tmp_path_factory):
    """A live viewer session: the episode runs while the server serves it."""
    from riskdr_core.experiment.runner import load_config
    from riskdr_core.tools.viewer import LiveEpisode, ViewerServer

    cfg = load_config(None, [], {"backend.name": "mujoco", "planner.samples": 4,
                                 "episode.domains": 2, "episode.seconds": 0.2,
                                 "risk.name": "min"})
    out = tmp_path_factory.mktemp("view") / "run"
    live = LiveEpisode(cfg)
    server = ViewerServer(live.recording, port=0).start()
    run = live.run(out, log=lambda m: None)
    yield live, server, out, run
    server.stop()


def test_convex_hull_of_a_square_with_inner_points():
    pts = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5], [0.2, 0.7], [1, 0.5]])
    hull = convex_hull(pts)
    assert sorted(map(tuple, hull.tolist())) == [(0, 0), (0, 1), (1, 0), (1, 1)]


def test_report_is_self_contained(tiny_results, tmp_path):
    from riskdr_core import load_results
    from riskdr_core.tools.report import write_report

    path = write_report(tiny_results, tmp_path / "r.html", log=lambda m: None)
    text = path.read_text()
    # nothing is fetched: every src / href is a data: URI or an in-page anchor
    refs = re.findall(r'(?:src|href)\s*=\s*"([^"]*)"', text)
    assert refs and all(r.startswith(("data:", "#")) for r in refs), refs
    assert not re.search(r'(?:src|href)\s*=\s*["\']?(?:https?:)?//', text)
    assert text.count('src="data:image/png;base64,') >= 2  # Fig. 2a and 2b
    res = load_results(tiny_results)
    for c in res.cells:
        assert c.id in text
    assert (tiny_results / "paired.csv").is_file()  # every study writes its paired table
    assert 'id="paired"' in text and "No paired.csv" not in text
    # without paired.csv the report says so and computes nothing in its place
    copy_results(tiny_results, tmp_path / "res", leave_out=("paired.csv",))
    text = write_report(tmp_path / "res", log=lambda m: None).read_text()
    assert "No paired.csv" in text and '<table class="sortable wrap" id="paired"' not in text
    # a paired.csv of columns this version does not know is shown as written
    (tmp_path / "res" / "paired.csv").write_text(
        "cell,reference,metric,diff,ci_low,ci_high\n"
        f"{res.cells[1].id},{res.cells[0].id},time_avg_cost,0.5,0.25,0.75\n")
    text = write_report(tmp_path / "res", log=lambda m: None).read_text()
    assert 'id="paired"' in text and "0.25" in text and "No paired.csv" not in text


def test_report_cli_and_bad_input(tiny_results, tmp_path, cli_main):
    code, _out, _ = cli_main(["report", str(tiny_results), "--out", str(tmp_path / "x.html")])
    assert code == 0 and (tmp_path / "x.html").is_file()
    code, _, err = cli_main(["report", str(tmp_path)])
    assert code == 2 and "study.json" in err and "Traceback" not in err


@needs_chromium
def test_report_in_chromium(tiny_results, tmp_path):
    from riskdr_core import load_results
    from riskdr_core.tools.report import write_report

    path = write_report(tiny_results, log=lambda m: None)
    shot = tmp_path / "report.png"
    dom = chromium(path.resolve().as_uri(), tmp_path, screenshot=shot)
    attrs = body_attrs(dom)
    assert int(attrs["images"]) >= 2
    assert attrs["images-loaded"] == attrs["images"]  # every image decoded
    res = load_results(tiny_results)
    for table, n in (("summary", len(res.cells)), ("outcomes", len(res.cells)),
                     ("trials", len(res.trials))):
        body = re.search(rf'<table class="sortable" id="{table}">.*?<tbody>(.*?)</tbody>',
                         dom, re.S)
        assert body and body.group(1).count("<tr") == n, table
    assert pixel_std(shot) > 20


def _summary_md_table(md: str, after: str) -> tuple[list[str], list[list[str]]]:
    """The first markdown table after the line ``after``, cells without backticks."""
    lines = md[md.index(after):].splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.startswith("|"))
    rows = list(itertools.takewhile(lambda ln: ln.startswith("|"), lines[first:]))
    cells = [[c.strip().strip("`") for c in ln.strip("|").split("|")] for ln in rows
             if not ln.startswith("|---")]
    return cells[0], cells[1:]


def test_report_paired_table_is_the_one_of_summary_md(tiny_results, tmp_path):
    """The report shows paired.csv as summary.md's compact table (one formatter), with a
    verdict where a CI excludes 0, and links the CSV itself."""
    import base64
    import csv

    from riskdr_core.tools.report import write_report

    page = write_report(tiny_results, tmp_path / "r.html", log=lambda m: None).read_text()
    head, rows = table_text(page, "paired")
    md_head, md_rows = _summary_md_table((tiny_results / "summary.md").read_text(),
                                         "## Paired differences")
    assert head == md_head and rows == md_rows
    assert "Δ time-avg cost" in head and len(head) < 15
    assert not any("_" in h for h in head)  # no snake_case csv columns
    flat = " ".join(c for r in rows for c in r)
    assert "nan" not in flat and not re.search(r"\d{6,}", flat)  # no 17-digit floats
    # the CSV itself, every column, as a download in the page
    link = re.search(r'<a href="data:text/csv;base64,([^"]+)" download="paired.csv">', page)
    assert link and base64.b64decode(link.group(1)) == (tiny_results / "paired.csv").read_bytes()
    # a CI that excludes 0 gets its verdict (a lower cost is better)
    res = copy_results(tiny_results, tmp_path / "res")
    with (res / "paired.csv").open(newline="") as f:
        recs = list(csv.DictReader(f))
    recs[0].update(time_avg_cost_mean_diff="-0.5", time_avg_cost_ci_low="-0.75",
                   time_avg_cost_ci_high="-0.25", success_diff="0.5", success_ci_low="0.5",
                   success_ci_high="0.5")
    with (res / "paired.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(recs[0]))
        w.writeheader()
        w.writerows(recs)
    head, rows = table_text(write_report(res, log=lambda m: None).read_text(), "paired")
    assert rows[0][head.index("Δ time-avg cost")] == "-0.50 [-0.75, -0.25] better"
    assert rows[0][head.index("Δ success")] == "+50% [+50%, +50%] better"


def test_ci_text_and_verdicts():
    from riskdr_core.study.paired import _ci_text, verdict
    from riskdr_core.study.summary import mean_se_text

    assert _ci_text(0.0402, 5.6e-6, 0.0805) == "+0.0402 [+0.0000, +0.0805]"  # one scale
    assert _ci_text(1.0, 1.0, 1.0) == "+1 [+1, +1]"
    assert verdict(-0.2, -0.1) == "better" and verdict(0.1, 0.2) == "worse"
    assert verdict(-0.1, 0.1) == "" and verdict(0.0, 0.0) == ""
    assert verdict(0.1, 0.2, lower_is_better=False) == "better"
    # ± only where there is a spread (two finite values or more)
    assert mean_se_text((1.5, 0.0), 1) == "1.5" and mean_se_text((1.5, 0.0), 2) == "1.5 ± 0"
    assert mean_se_text((float("nan"), float("nan")), 0) == "—"


def test_report_keeps_the_compile_marks(tiny_results, tmp_path):
    """On a host backend the first cell of a group includes JIT compilation: the report
    marks it † as summary.md does, and shows no spread for one measurement per cell."""
    from riskdr_core import load_results
    from riskdr_core.tools.report import write_report

    res = load_results(tiny_results)
    jit = [c.id for c in res.cells if res.timing[c.id]["includes_jit"]]
    assert jit == [res.cells[0].id]  # the mujoco backend: the group's first cell
    page = write_report(tiny_results, tmp_path / "r.html", log=lambda m: None).read_text()
    head, rows = table_text(page, "summary")
    ms = {r[0]: r[head.index("ms/replan")] for r in rows}
    assert ms[jit[0]].endswith(" †") and all("†" not in v for c, v in ms.items()
                                              if c not in jit)
    assert all("±" not in v for v in ms.values())
    md_head, md_rows = _summary_md_table((tiny_results / "summary.md").read_text(), "| cell")
    assert {r[0]: r[md_head.index("ms/replan")] for r in md_rows} == ms
    assert "excl. compile" not in page and "&dagger;" in page


def test_study_log_says_where_compilation_is_counted(tiny_results):
    log = (tiny_results.parent / "study.log").read_text()
    group = next(ln for ln in log.splitlines() if ln.startswith("group 1/1"))
    assert "compiled in" not in group and "counted in that cell's time" in group
    first = next(ln for ln in log.splitlines() if ln.startswith("cell "))
    assert "including JIT compilation" in first


# measures the layout after load (the page's own script does not): tables wider than the
# content column (folded ones unfolded), each figure's shown / natural width, the lightbox
MEASURE = """<script>window.addEventListener("load", function () {
  var folded = Array.prototype.filter.call(document.querySelectorAll("details"),
    function (d) { return !d.open; });
  folded.forEach(function (d) { d.open = true; });
  var st = getComputedStyle(document.body);
  var content = document.body.clientWidth - parseFloat(st.paddingLeft) -
    parseFloat(st.paddingRight), wide = [];
  document.querySelectorAll("table").forEach(function (t) {
    var w = t.getBoundingClientRect().width;
    if (w > content + 0.5) wide.push(t.id + ":" + Math.round(w));
    if (t.id === "paired") document.body.setAttribute("data-paired-width", String(w));
  });
  var figs = [];
  document.querySelectorAll("figure img").forEach(function (im) {
    var link = im.closest("a"), cap = im.closest("figure").querySelector("figcaption");
    figs.push([Math.round(im.getBoundingClientRect().width), im.naturalWidth,
               link ? link.getAttribute("href") : "", cap.textContent.slice(0, 8)].join("|"));
  });
  var box = document.getElementById("lightbox"), big = box && box.querySelector("img");
  document.body.setAttribute("data-content-width", String(content));
  document.body.setAttribute("data-wide-tables", wide.join(","));
  document.body.setAttribute("data-figs", figs.join(";"));
  document.body.setAttribute("data-lightbox-img", box && !box.hidden ?
    Math.round(big.getBoundingClientRect().width) + "|" + big.naturalWidth : "");
});</script>"""


@needs_chromium
def test_report_layout_in_chromium(tiny_results, tmp_path):
    """At 1400 px no table is wider than the content column (the paired table fits),
    figures show at their own size up to the column's width with a caption that says what
    they show, and each links to itself at full size."""
    from riskdr_core.tools.report import write_report

    page = write_report(tiny_results, tmp_path / "r.html", log=lambda m: None).read_text()
    probe = tmp_path / "probe.html"
    probe.write_text(page.replace("</body>", MEASURE + "</body>"))
    dom = chromium(probe.resolve().as_uri() + "#full-fig2b_position_error", tmp_path,
                   size="1400,1600")
    attrs = body_attrs(dom)
    content = float(attrs["content-width"])
    assert content > 1000
    assert attrs["wide-tables"] == "" and float(attrs["paired-width"]) <= content + 0.5
    figs = [f.split("|") for f in attrs["figs"].split(";")]
    assert len(figs) == 3  # fig2a, fig2b per declared error
    for shown, natural, href, caption in figs:
        assert abs(int(shown) - min(int(natural), content)) <= 1, figs  # not shrunk
        assert href.startswith("#full-fig") and caption.startswith("Fig. 2"), figs
    assert attrs["lightbox"] == "fig2b_position_error"  # the link opens it at full size
    shown, natural = attrs["lightbox-img"].split("|")
    assert shown == natural and int(natural) > 0


def test_tracer_agrees_with_the_episode(live_run):
    live, _, out, _run = live_run
    traj = np.load(out / "trajectory.npz")
    assert len(live.saved) == len(traj["time"])
    for tr, best in zip(live.saved, traj["best_score"], strict=True):
        assert tr.positions.shape == (4, 2, 51, 2, 3)  # K, R, H + 1, sites, xyz
        assert tr.scores[tr.chosen] == pytest.approx(float(best), rel=1e-5)
        assert np.all(tr.scores[np.isfinite(tr.scores)] >= tr.scores[tr.chosen])
    assert live.saved[0].sites == ("pusher", "block")
    # the first step of every rollout starts at the executed state
    q0 = traj["qpos"][0]
    assert np.allclose(live.saved[0].positions[:, :, 0, 0, :2], q0[3:5], atol=1e-5)  # pusher x, y


def test_viewer_api_and_replay(live_run):
    from riskdr_core.tools.viewer import replay

    _live, server, out, _ = live_run
    with urllib.request.urlopen(server.url + "api/status", timeout=10) as r:
        status = json.load(r)
    assert status["done"] and status["frames"] == 10
    with urllib.request.urlopen(server.url + "api/frame/3", timeout=10) as r:
        frame = json.load(r)
    assert len(frame["traces"]) == 4 and len(frame["costs"][0]) == 2 and frame["geoms"]
    with urllib.request.urlopen(server.url + "api/meta", timeout=10) as r:
        meta = json.load(r)
    assert [e["name"] for e in meta["errors"]] == ["position", "orientation"]  # declared
    assert set(frame["errors"]) == {"position", "orientation"}
    rec = replay(out)
    assert rec.status()["frames"] == 10
    again = json.loads(rec.frame_json(3))
    assert again["chosen"] == frame["chosen"]
    assert again["errors"] == pytest.approx(frame["errors"], rel=1e-5)  # trajectory.npz's


@needs_chromium
def test_viewer_in_chromium(live_run, tmp_path):
    _, server, _, _ = live_run
    shot = tmp_path / "viewer.png"
    dom = chromium(server.url, tmp_path, screenshot=shot, size="1150,760")
    attrs = body_attrs(dom)
    assert attrs["frames"] == "10" and attrs["frame"] == "9"
    assert attrs["traces"] == str(4 * 2)  # K x R rollouts drawn
    assert int(attrs["painted"]) > 100
    assert pixel_std(shot, (0, 0, 740, 740)) > 10  # the scene canvas is not blank
    # the episode has ended: the page says so, not "(live)"
    assert attrs["phase"] == "finished"
    mode = re.search(r'<span id="mode">([^<]*)</span>', dom).group(1)
    assert mode == "(episode finished)", mode
    # one zoom for every replan: the view is fitted to replan 0, whichever is shown first
    first = body_attrs(chromium(f"{server.url}?frame=0", tmp_path, size="1150,760"))
    assert first["frame"] == "0" and first["view"] == attrs["view"]


@needs_chromium
def test_viewer_says_it_is_compiling(tmp_path):
    """Before a live episode's first replan the page says it is compiling, on the canvas
    and in its note, instead of a blank canvas and "episode running…"."""
    from riskdr_core.experiment.runner import load_config
    from riskdr_core.tools.viewer import LiveEpisode, ViewerServer

    cfg = load_config(None, [], {"backend.name": "mujoco", "planner.samples": 4,
                                 "episode.domains": 2, "episode.seconds": 0.2})
    live = LiveEpisode(cfg)  # not run: the state while the episode compiles
    assert live.recording.status() == {"frames": 0, "done": False, "phase": "compiling",
                                       "note": live.recording.note}
    assert "compiling" in live.recording.note
    server = ViewerServer(live.recording, port=0).start()
    try:
        dom = chromium(server.url, tmp_path, size="1150,760")
    finally:
        server.stop()
    attrs = body_attrs(dom)
    assert attrs["phase"] == "compiling" and attrs["frames"] == "0"
    note = re.search(r'<div id="note" class="row">([^<]*)</div>', dom).group(1)
    assert "compiling" in note and "running" not in note
    assert "compiling" in re.search(r'<span id="mode">([^<]*)</span>', dom).group(1)
    assert int(attrs["painted"]) > 0  # the canvas says it, too


@pytest.mark.slow
def test_report_videos(tiny_results, tmp_path):
    """--videos: each cell's best and worst seed, re-simulated and rendered headless (or one
    line saying why not)."""
    from riskdr_core.tools.report import write_report

    notes = []
    text = write_report(tiny_results, tmp_path / "v.html", videos=True,
                        log=notes.append).read_text()
    if "no headless OpenGL" in " ".join(notes):
        assert 'id="videos"' in text and "no headless OpenGL" in text
    else:
        assert text.count('src="data:image/gif;base64,') == 4  # 2 cells x (best, worst)
