"""``riskdr report`` and ``riskdr view``, checked in a real headless Chromium.

One tiny study (2 cells x 2 seeds x 0.2 s, native MuJoCo) and one tiny live episode
(K = 4, R = 2, 0.2 s) are shared by the tests. The browser checks read what the pages write
into ``<body data-*>`` after they have loaded (``--dump-dom``) and look at a screenshot's
pixels; they are skipped, with the reason, where no Chromium is installed.
"""

from __future__ import annotations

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
    from riskdr_core import run_study

    out = tmp_path_factory.mktemp("report") / "res"
    run_study(TINY_STUDY, out, log=lambda m: None)
    return out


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
    (tmp_path / "res").mkdir()
    for p in tiny_results.iterdir():
        if p.is_file() and p.name != "paired.csv":
            shutil.copy(p, tmp_path / "res" / p.name)
    shutil.copytree(tiny_results / "cells", tmp_path / "res" / "cells")
    text = write_report(tmp_path / "res", log=lambda m: None).read_text()
    assert "No paired.csv" in text and "<th>ci_low</th>" not in text
    # paired.csv is shown as it is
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
