"""The 3D viewer (viser) in a headless Chromium, driven over the DevTools protocol (cdp.py).

The first test checks the driver against viser alone: when viser's client changes (its DOM,
its WebSocket messages, its rendering), it fails here first, before the viewer's tests.

The others share ONE browser and ONE live episode (``pivot``, native MuJoCo, K = 4, R = 2,
0.2 s = 10 replans, CVaR): the episode runs in a background thread and is held at the entry
of replans 0, 2 and 4 (:class:`GatedEpisode`), so each test sees a known replan. They run in
file order: the compiling note (held at replan 0), the scene and its rollouts by pixels and
the polyline counts per show mode (held at 2), a change of ``risk.alpha`` in the GUI while
held at 2, seen in replan 3 (held at 4), then the finished run replayed (``riskdr run
--tuning`` and ``--replay``). ``pivot`` because its domains differ from the first replan on,
so a new α changes the chosen tape's score.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from cdp import (
    Browser,
    CDPError,
    gui_click,
    gui_labels,
    gui_select,
    gui_set,
    gui_value,
    needs_chromium,
    wait_pixels,
)

viser = pytest.importorskip("viser", reason="the 3D viewer needs viser (pip install viser)")

# the shared episode's tests run in file order in one process: with pytest-xdist, keep them
# on one worker (pytest -n 2 --dist loadgroup)
pytestmark = [needs_chromium, pytest.mark.xdist_group("viewer3d_browser")]


def reddish(img: np.ndarray) -> float:
    """Fraction of the pixels of ``img`` ``(H, W, 3)`` that are clearly red."""
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return float(((r > 150) & (g < 90) & (b < 90)).mean())


@pytest.fixture(scope="module")
def browser():
    with Browser((1280, 800)) as b:
        yield b


def test_cdp_drives_a_viser_gui(browser):
    """A viser scene renders by pixels in headless Chromium, and values typed, picked and
    clicked in its GUI reach the server's callbacks (and server-side values reach the page)."""
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        server.scene.add_box("/box", color=(255, 0, 0), dimensions=(1.0, 1.0, 1.0))
        got: list[tuple] = []
        gain = server.gui.add_number("Gain", initial_value=1.0, step=0.01)
        top = server.gui.add_slider("Top n", min=1, max=16, step=1, initial_value=4)
        domain = server.gui.add_dropdown("Domain", options=("all", "0", "1"))
        show = server.gui.add_checkbox("Show", True)
        with server.gui.add_folder("Risk"):
            alpha = server.gui.add_slider("alpha", min=0.05, max=1.0, step=0.05,
                                          initial_value=0.5)
        for h in (gain, top, domain, show, alpha):
            h.on_update(lambda _, h=h: got.append((h.label, h.value)))
        server.gui.add_button("Replan").on_click(lambda _: got.append(("Replan",)))

        browser.goto(f"http://127.0.0.1:{server.get_port()}/")
        browser.wait_for("document.querySelectorAll('label').length >= 5", 30,
                         what="viser's GUI panel")
        # (a) not blank: the red box covers a good part of the default view
        img = wait_pixels(browser, lambda im: reddish(im) > 0.01, 60, "the red box")
        assert img.shape == (800, 1280, 3) and img.std() > 10

        # (b) every kind of control reaches the server
        for act, want in ((lambda: gui_set(browser, "Gain", 2.5), ("Gain", 2.5)),
                          (lambda: gui_set(browser, "Top n", 9), ("Top n", 9)),
                          (lambda: gui_set(browser, "alpha", 0.25), ("alpha", 0.25)),
                          (lambda: gui_select(browser, "Domain", "1"), ("Domain", "1")),
                          (lambda: gui_click(browser, "Show"), ("Show", False)),
                          (lambda: gui_click(browser, "Replan"), ("Replan",))):
            n = len(got)
            act()
            browser.wait_until(lambda n=n, want=want: want in got[n:], 10, what=str(want))
        assert (gain.value, top.value, alpha.value, domain.value, show.value) == (
            2.5, 9, 0.25, "1", False)

        # server -> page
        gain.value = 7.25
        browser.wait_until(lambda: gui_value(browser, "Gain") == "7.25", 10,
                           what="the server's value in the page")

        # a missing control and a throwing script are named, not hung on
        with pytest.raises(CDPError, match=r"no GUI input labelled 'Nope'.*Gain"):
            gui_set(browser, "Nope", 1)
        with pytest.raises(CDPError, match="boom"):
            browser.eval("(async () => { throw new Error('boom') })()")
    finally:
        server.stop()


# ------------------------------------------------------------------ the viewer of a live run
LIVE = {"task.name": "pivot", "backend.name": "mujoco", "planner.samples": 4,
        "episode.domains": 2, "episode.seconds": 0.2, "risk.name": "cvar"}
K, R = 4, 2
GATES = (0, 2, 4)  # the replans the episode is held at (at the entry of its on_replan)
TUNED = 3  # a change made while held at replan 2 applies from replan 3 on
NEW_ALPHA = 0.9
WAIT_S = 60.0  # the longest any step waits
SCENE = np.s_[:, 320:940]  # the 3D canvas (1280 × 800) between viser's notifications and
#                            the GUI panel


def rollout_red(img: np.ndarray) -> int:
    """Pixels of the scene in the rank ramp's red end (255, 0, 40): the dearest rollout of
    each domain. Nothing in pivot's scene is that red (its box's front is (152, 48, 32))."""
    r, g, b = (img[SCENE][..., i].astype(int) for i in range(3))
    return int(((r >= 200) & (g <= 60) & (b <= 70)).sum())


def rollout_ramp(img: np.ndarray) -> int:
    """Pixels of the scene in the rank ramp's colours (green (0, 200, 40), yellow, orange,
    red (255, 0, 40)): saturated, bright, low in blue."""
    x = img[SCENE].astype(int)
    hi, lo = np.maximum(x[..., 0], x[..., 1]), x.min(axis=-1)
    return int(((x[..., 2] <= 70) & (hi >= 180) & (hi - lo >= 120)).sum())


def geoms_drawn(img: np.ndarray) -> tuple[float, float]:
    """``(non-white fraction, box fraction)`` of the scene: the floor grid and geoms cover it
    (the page is white where nothing is drawn), pivot's box shows its lit red front."""
    x = img[SCENE].astype(int)
    r, g, b = x[..., 0], x[..., 1], x[..., 2]
    box = (r >= 110) & (r < 200) & (g <= 80) & (b <= 70)
    return float((x.min(axis=-1) < 235).mean()), float(box.mean())


def scene_measures(img: np.ndarray) -> dict[str, float]:
    """What the pixel checks read of a screenshot (:func:`geoms_drawn`,
    :func:`rollout_red`, :func:`rollout_ramp`)."""
    nonwhite, box = geoms_drawn(img)
    return {"nonwhite": round(nonwhite, 4), "box": round(box, 4), "red": rollout_red(img),
            "ramp": rollout_ramp(img)}


def wait_scene(b: Browser, need: Callable[[dict[str, float]], bool], what: str,
               shot: Path) -> np.ndarray:
    """Screenshots until their :func:`scene_measures` satisfy ``need``; the last one is saved
    to ``shot`` and named, with its measures, when they never do."""
    seen: dict[str, float] = {}

    def ok(img: np.ndarray) -> bool:
        seen.clear()
        seen.update(scene_measures(img))
        return need(seen)

    try:
        return wait_pixels(b, ok, WAIT_S, what)
    except TimeoutError as exc:
        b.screenshot(shot)
        raise AssertionError(f"{exc}; the last screenshot ({shot}) measures {seen}") from None


class GatedEpisode:
    """The shared live episode and its viewer: ``live.run(out)`` in a thread, held at the
    entry of each replan of :data:`GATES` until a test lets it go on."""

    def __init__(self, out: Path) -> None:
        from riskdr_core.experiment.runner import load_config
        from riskdr_core.tools.viewer3d import Viewer3D
        from riskdr_core.tools.viewer_episode import LiveEpisode

        self.out = out
        self.live = LiveEpisode(load_config(None, [], LIVE))
        self.view = Viewer3D(self.live.recording, port=0, live=self.live).start()
        self.reached = {i: threading.Event() for i in GATES}
        self.opened = {i: threading.Event() for i in GATES}
        self.error: BaseException | None = None
        self.run = None
        hook = self.live.on_replan

        def on_replan(i, *args):
            if i in self.reached:
                self.reached[i].set()
                self.opened[i].wait(2 * WAIT_S)  # never held for ever
            return hook(i, *args)

        self.live.on_replan = on_replan
        self.thread = threading.Thread(target=self._run, name="live-episode", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        try:
            self.run = self.live.run(self.out, log=lambda _: None)
        except BaseException as exc:  # reported by hold() and finish()
            self.error = exc

    def _check_alive(self) -> None:
        if self.error is not None:
            raise AssertionError(f"the live episode failed: {type(self.error).__name__}: "
                                 f"{self.error}")

    def hold(self, i: int) -> None:
        """Let the episode go on to the entry of replan ``i`` and wait there."""
        if self.opened[i].is_set():
            raise AssertionError(f"the episode is already past replan {i} (these tests run "
                                 "in file order)")
        for j in GATES:
            if j < i:
                self.opened[j].set()
        deadline = time.monotonic() + WAIT_S
        while not self.reached[i].wait(0.1):
            self._check_alive()
            if not self.thread.is_alive():
                raise AssertionError(f"the episode ended before replan {i}")
            if time.monotonic() > deadline:
                raise AssertionError(f"the episode did not reach replan {i} in {WAIT_S:g} s "
                                     f"({len(self.live.recording)} replans recorded)")

    def finish(self) -> None:
        """Let the episode run to its end (and its run directory be written)."""
        for e in self.opened.values():
            e.set()
        self.thread.join(WAIT_S)
        assert not self.thread.is_alive(), f"the episode did not finish in {WAIT_S:g} s"
        self._check_alive()

    def close(self) -> None:
        for e in self.opened.values():
            e.set()
        self.thread.join(WAIT_S)
        self.view.stop()


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    ep = GatedEpisode(tmp_path_factory.mktemp("view3d-browser") / "run")
    yield ep
    ep.close()


@pytest.fixture(scope="module")
def page(episode, browser):
    """The browser on the live viewer's page, its GUI up (the live tuning panel too)."""
    browser.goto(episode.view.url)
    browser.wait_for("Array.from(document.querySelectorAll('label')).some("
                     "e => e.textContent.trim() === 'risk.alpha')", WAIT_S,
                     what="the viewer's GUI panel with its live tuning controls")
    return browser


def costs_data(b: Browser, name: str) -> str | None:
    """The attribute ``data-<name>`` of the costs panel ``#riskdr-costs`` (None: absent)."""
    return b.eval("(() => { const e = document.querySelector('#riskdr-costs'); "
                  f"return e ? (e.dataset[{json.dumps(name)}] ?? null) : null; }})()")


def page_text(b: Browser) -> str:
    return b.eval("document.body.innerText")


NOTES_JS = "Array.from(document.querySelectorAll('[role=alert]')).map(e => e.innerText)"
"""The texts of viser's notifications on the page (title, a newline, the body)."""


def test_first_frame_says_compiling_over_the_static_scene(episode, page, tmp_path):
    """Held at the entry of replan 0 (nothing compiled yet): the page says ``compiling…``
    (viser's notification and the status panel) over the task's scene, already drawn,
    without rollouts."""
    episode.hold(0)
    assert episode.live.recording.status()["phase"] == "compiling"
    notes = page.wait_for(f"{NOTES_JS}.filter(t => t.startsWith('compiling…'))", WAIT_S,
                          what="viser's notification 'compiling…'")
    assert "compiling the episode (JAX JIT)" in notes[0]  # the note, under the title
    text = page_text(page)
    assert "compiling… compiling the episode" in text  # the status panel says it too
    status = episode.view.gui["status"].content
    assert "compiling…" in status and "compiles: **0**" in status
    assert "no replan yet" in text and costs_data(page, "polylines") == "0"
    img = wait_scene(page, lambda m: m["nonwhite"] > 0.3 and m["box"] > 0.003,
                     "the static scene (floor grid and pivot's box)", tmp_path / "compiling.png")
    assert rollout_red(img) < 20, f"rollouts before the first replan? {scene_measures(img)}"
    assert episode.view.drawn_polylines() == 0


def test_scene_shows_the_geoms_and_coloured_rollouts(episode, page, tmp_path):
    """Held at replan 2 (the viewer following the live run shows replan 1): the scene shows
    the task's geoms and the rollouts in the cost-rank colours, the compiling note gone."""
    episode.hold(2)
    view = episode.view
    page.wait_until(lambda: view.index == 1, WAIT_S, what="the viewer at replan 1")
    page.wait_for("!document.body.innerText.includes('compiling…')", WAIT_S,
                  what="the compiling notification and status line to go")
    assert costs_data(page, "polylines") == str(K * R)
    img = wait_scene(page, lambda m: m["nonwhite"] > 0.3 and m["box"] > 0.003
                     and m["red"] >= 100 and m["ramp"] >= 200,
                     "the geoms and the coloured rollouts", tmp_path / "replan1.png")
    assert img.std() > 20


def test_drawn_polylines_follow_the_show_mode(episode, page):
    """K·R rollouts for ``all domains``, n·R for ``top-n tapes``, K for ``one domain``: on
    the server and in the page's ``data-polylines``, set through the browser's GUI."""
    episode.hold(2)
    view = episode.view

    def expect(n: int, what: str) -> None:
        page.wait_until(lambda: view.drawn_polylines() == n, 10,
                        what=f"{n} polylines drawn ({what}; drawn: {view.drawn_polylines()})")
        page.wait_for(f"document.querySelector('#riskdr-costs').dataset.polylines === "
                      f"'{n}'", 10, what=f"data-polylines = {n} ({what})")

    expect(K * R, "all domains")
    gui_select(page, "show", "top-n tapes")
    gui_set(page, "top n", 2)
    page.wait_until(lambda: view.gui["top n"].value == 2, 10, what="top n = 2 on the server")
    expect(2 * R, "top-n tapes, n = 2")
    gui_select(page, "show", "all domains")
    expect(K * R, "all domains again")
    gui_select(page, "show", "one domain")
    expect(K, "one domain")
    gui_select(page, "show", "all domains")
    expect(K * R, "back to all domains")


def test_alpha_set_in_the_gui_rescores_the_next_replan_without_compiling(episode, page):
    """``risk.alpha`` typed into the GUI while held at replan 2 applies from replan 3: its
    risk scores are the CVaR of its costs at the new α (the page shows the chosen one), replan
    2's at the old α; one compile in all; the change is in ``tuning.jsonl`` with replan 3."""
    from riskdr_core import registry

    episode.hold(2)
    live, view = episode.live, episode.view
    old = float(view.gui["risk.alpha"].value)  # cvar's declared default
    assert old == pytest.approx(float(registry.load("risk", "cvar").params["alpha"]))
    assert old != NEW_ALPHA
    gui_set(page, "risk.alpha", NEW_ALPHA)
    page.wait_until(lambda: live.wanted.get("risk.alpha") == NEW_ALPHA, 10,
                    what=f"risk.alpha = {NEW_ALPHA} requested from the page")
    episode.hold(4)
    assert live.compiles == 1

    def cvar(alpha: float, costs: np.ndarray) -> np.ndarray:
        return np.asarray(registry.load("risk", "cvar", alpha=alpha)(costs), np.float64)

    for i, alpha in ((2, old), (TUNED, NEW_ALPHA)):
        tr = live.recording.frame(i).traces
        np.testing.assert_allclose(tr.scores, cvar(alpha, tr.costs), rtol=1e-6,
                                   err_msg=f"replan {i}: scores are not CVaR at α = {alpha}")
    tr = live.recording.frame(TUNED).traces
    score = float(tr.scores[tr.chosen])
    at_old = float(cvar(old, tr.costs)[tr.chosen])
    assert abs(score - at_old) > 1e-4 * abs(score), (
        f"the chosen tape's costs {tr.costs[tr.chosen]} score the same at both α")
    # the page, following the live run, shows replan 3 (held at 4)
    page.wait_for(f"document.querySelector('#riskdr-costs').dataset.score === "
                  f"'{score:.6g}'", WAIT_S, what=f"data-score {score:.6g} of replan {TUNED}")
    assert costs_data(page, "chosen") == str(tr.chosen)
    text = page_text(page)
    assert f"replan {TUNED}: risk.alpha {old:.4g} → {NEW_ALPHA:.4g}" in text  # tuning log
    assert "compiles: 1 ·" in text  # the status panel's "compiles: **1** · phase: ..."
    logged = [json.loads(x) for x in (episode.out / "tuning.jsonl").read_text().splitlines()]
    assert [(e["replan"], e["path"], e["value"]) for e in logged] == [
        (TUNED, "risk.alpha", NEW_ALPHA)]
    assert logged[0]["previous"] == pytest.approx(old)
    # to the end: still one compile, on the page too
    episode.finish()
    assert live.compiles == 1
    page.wait_for("document.body.innerText.includes('phase: finished')", WAIT_S,
                  what="the finished phase on the page")
    assert "compiles: 1 ·" in page_text(page)


def test_a_recorded_tuning_run_replays_to_the_same_scores(episode, browser, cli_main,
                                                          tmp_path):
    """The finished run's ``tuning.jsonl`` replayed by ``riskdr run --tuning`` gives the
    same best scores to the bit; ``riskdr view --replay``'s viewer, its ``replan`` slider
    moved in the browser, shows the live run's risk score at the tuned replan."""
    from riskdr_core.tools.viewer3d import Viewer3D
    from riskdr_core.tools.viewer_episode import replay

    episode.finish()
    out, live = episode.out, episode.live
    config = tmp_path / "run.json"
    config.write_text(json.dumps(json.loads((out / "config.json").read_text())["config"]))
    again = tmp_path / "again"
    code, stdout, stderr = cli_main(["run", str(config), "--tuning", str(out / "tuning.jsonl"),
                                     "--out", str(again), "--no-video"])
    assert code == 0, stderr
    assert "tuning: 1 change from" in stdout
    best = np.load(again / "trajectory.npz")["best_score"]
    np.testing.assert_array_equal(best, np.load(out / "trajectory.npz")["best_score"])

    tr = live.recording.frame(TUNED).traces
    score = f"{float(tr.scores[tr.chosen]):.6g}"
    old = float(json.loads((out / "tuning.jsonl").read_text().splitlines()[0])["previous"])
    view = Viewer3D(replay(out), port=0).start()
    try:
        browser.goto(view.url)
        browser.wait_for("document.querySelector('#riskdr-costs') && "
                         "document.querySelector('#riskdr-costs').dataset.score", WAIT_S,
                         what="the replay's costs panel")
        assert "replan" in gui_labels(browser)
        gui_set(browser, "replan", TUNED)
        browser.wait_until(lambda: view.index == TUNED, 10, what=f"the replay at replan {TUNED}")
        browser.wait_for(f"document.querySelector('#riskdr-costs').dataset.score === "
                         f"'{score}'", 10, what=f"the replay's data-score {score}")
        assert f"changed here: risk.alpha {old:.4g} → {NEW_ALPHA:.4g}" in page_text(browser)
    finally:
        view.stop()
