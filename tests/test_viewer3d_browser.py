"""The 3D viewer (viser) in a headless Chromium, driven over the DevTools protocol (cdp.py).

The first test checks the driver against viser alone: when viser's client changes (its DOM,
its WebSocket messages, its rendering), it fails here first, before the viewer's tests.
"""

from __future__ import annotations

import numpy as np
import pytest
from cdp import (
    Browser,
    CDPError,
    gui_click,
    gui_select,
    gui_set,
    gui_value,
    needs_chromium,
    wait_pixels,
)

viser = pytest.importorskip("viser", reason="the 3D viewer needs viser (pip install viser)")

pytestmark = needs_chromium


def reddish(img: np.ndarray) -> float:
    """Fraction of the pixels of ``img`` ``(H, W, 3)`` that are clearly red."""
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return float(((r > 150) & (g < 90) & (b < 90)).mean())


@pytest.fixture(scope="module")
def browser():
    with Browser((1024, 640)) as b:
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
        assert img.shape == (640, 1024, 3) and img.std() > 10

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
