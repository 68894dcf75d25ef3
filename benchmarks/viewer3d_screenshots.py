"""Screenshots of ``riskdr view``'s 3D viewer for the docs: ``docs/img/viewer3d_<task>.png``.

Usage: ``python benchmarks/viewer3d_screenshots.py [OUT_DIR] [TASK ...]`` (default
``docs/img`` and the tasks ``pusht pivot cube_rotate``). Needs the ``[view]`` extra (viser),
pytest and a system Chromium (``apt-get install chromium``); about a minute on a 2-core CPU.

Per task: a short live episode (:data:`EPISODE`: the native ``mujoco`` backend, small K and
R, under a second) runs as ``riskdr view`` runs it
(:class:`~riskdr_core.tools.viewer_episode.LiveEpisode`) into a temporary run directory
with its ``traces.npz``; that directory is then replayed
(:func:`~riskdr_core.tools.viewer_episode.replay`) in
:class:`~riskdr_core.tools.viewer3d.Viewer3D` and opened in headless Chromium, the
``replan`` slider is moved to the middle replan as a person would, viser's notifications are
hidden (the "software WebGL" one is always there without a GPU) and the 1280 × 800 page is
saved.

The browser is driven by the tests' own DevTools-protocol driver, ``tests/cdp.py`` (not
part of the package): this script puts ``tests/`` on ``sys.path`` to import it.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))  # tests/cdp.py, the browser driver

from cdp import Browser, gui_set, wait_still  # noqa: E402

TASKS = ("pusht", "pivot", "cube_rotate")
SIZE = (1280, 800)
EPISODE = {"backend.name": "mujoco", "planner.samples": 16, "episode.domains": 4,
           "risk.name": "cvar", "episode.seconds": 0.6}
PER_TASK = {"pusht": {"planner.samples": 32, "episode.seconds": 1.0}}  # K = 16 leaves the
#           pusher still for the first half second (no sampled tape beats standing still)
HIDE_NOTES = ("(() => { const s = document.createElement('style'); s.textContent = "
              "'[role=alert] { display: none !important; }'; "
              "document.head.appendChild(s); return true; })()")


def record(task: str, out: Path) -> int:
    """Run the task's live episode into ``out``; returns its number of replans."""
    from riskdr_core.experiment.runner import load_config
    from riskdr_core.tools.viewer_episode import LiveEpisode

    flags = {**EPISODE, **PER_TASK.get(task, {}), "task.name": task}
    live = LiveEpisode(load_config(None, [], flags))
    live.run(out, log=lambda _: None)
    return len(live.recording)


def shoot(run_dir: Path, browser: Browser, png: Path) -> None:
    """Replay ``run_dir`` in the 3D viewer, show its middle replan, save the page."""
    from riskdr_core.tools.viewer3d import Viewer3D
    from riskdr_core.tools.viewer_episode import replay

    rec = replay(run_dir)
    view = Viewer3D(rec, port=0).start()
    try:
        browser.goto(view.url)
        browser.wait_for("document.querySelector('#riskdr-costs') && "
                         "document.querySelector('#riskdr-costs').dataset.score", 60,
                         what="the viewer's costs panel")
        browser.eval(HIDE_NOTES)
        mid = len(rec) // 2
        gui_set(browser, "replan", mid)
        browser.wait_until(lambda: view.index == mid, 10, what=f"replan {mid} shown")
        browser.eval("document.activeElement && document.activeElement.blur()")
        time.sleep(0.5)
        wait_still(browser)
        browser.screenshot(png)
    finally:
        view.stop()


def main(out_dir: Path, tasks: list[str]) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="riskdr-shots-") as tmp, Browser(SIZE) as browser:
        for task in tasks:
            t = time.perf_counter()
            run_dir = Path(tmp) / task
            n = record(task, run_dir)
            png = out_dir / f"viewer3d_{task}.png"
            shoot(run_dir, browser, png)
            print(f"{png}: replan {n // 2} of {n} ({time.perf_counter() - t:.0f} s)",
                  flush=True)


if __name__ == "__main__":
    args = sys.argv[1:]
    out = Path(args.pop(0)) if args and args[0] not in TASKS else ROOT / "docs" / "img"
    main(out, args or list(TASKS))
