"""A small Chrome DevTools Protocol driver for the browser tests (headless Chromium).

It launches the system's Chromium headless (``--remote-debugging-port=0``, a temporary
profile), reads the port it chose from ``DevToolsActivePort``, and talks to one page over
one WebSocket (``websockets.sync.client``; the protocol's "flat" sessions). Enough for tests
of a live page: navigate, evaluate JavaScript (awaiting promises), wait for a condition,
type into React-controlled inputs, take a screenshot as an ``(H, W, 3)`` ``uint8`` array.

Flags: ``--headless=new --no-sandbox`` is all WebGL 2 needs on these machines (software
rendering through SwiftShader, which headless Chromium picks by itself when there is no
GPU). :data:`WEBGL_FLAGS` adds ``--use-angle=swiftshader --enable-unsafe-swiftshader``,
which newer Chromium builds want before they fall back to software WebGL; they are on by
default and harmless where not needed.

The browser runs in its own process group, killed by a finalizer (also at interpreter exit)
if :meth:`Browser.close` is not reached. Use :func:`needs_chromium` to skip a test where no
Chromium is installed.
"""

from __future__ import annotations

import base64
import contextlib
import io
import itertools
import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
import weakref
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")
                 if shutil.which(n)), None)
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="no Chromium installed (apt-get install chromium); .ci/run "
                             "installs it")

BASE_FLAGS = ("--headless=new", "--no-sandbox", "--no-first-run", "--no-default-browser-check",
              "--disable-extensions", "--disable-background-networking", "--disable-sync",
              "--mute-audio", "--hide-scrollbars",
              # a hidden tab must keep rendering and running its timers
              "--disable-background-timer-throttling", "--disable-renderer-backgrounding",
              "--disable-backgrounding-occluded-windows")
WEBGL_FLAGS = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader")


class CDPError(RuntimeError):
    """A protocol command failed, a script threw, or the browser went away."""


def _kill_group(proc: subprocess.Popen, profile: tempfile.TemporaryDirectory) -> None:
    """Kill the browser's process group (the browser and every child left) and wait."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=10)
    profile.cleanup()


class Browser:
    """One headless Chromium with one page.

    ``size`` is the window and viewport in CSS pixels (``(width, height)``); screenshots have
    that size. ``flags`` are added to :data:`BASE_FLAGS` (default :data:`WEBGL_FLAGS`).
    Console messages and uncaught exceptions of the page are kept in :attr:`console` (one
    string each), for error messages.
    """

    def __init__(self, size: tuple[int, int] = (1280, 800), *,
                 flags: tuple[str, ...] = WEBGL_FLAGS, start_timeout: float = 30.0) -> None:
        from websockets.sync.client import connect

        if CHROMIUM is None:
            raise CDPError("no Chromium installed")
        self.size = size
        self.console: list[str] = []
        self._dead: str | None = None  # why the page is gone, once it is
        self._events: list[dict] = []
        self._ids = itertools.count(1)
        self._profile = tempfile.TemporaryDirectory(prefix="riskdr-cdp-")
        prof = Path(self._profile.name)
        self._log = open(prof / "chromium.log", "wb")  # noqa: SIM115 (closed in close())
        self._proc = subprocess.Popen(
            [CHROMIUM, *BASE_FLAGS, *flags, "--remote-debugging-port=0",
             f"--user-data-dir={prof / 'profile'}", f"--window-size={size[0]},{size[1]}",
             "about:blank"],
            stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            start_new_session=True)
        self._finalizer = weakref.finalize(self, _kill_group, self._proc, self._profile)
        try:
            port_file = prof / "profile" / "DevToolsActivePort"
            deadline = time.monotonic() + start_timeout
            while not (port_file.exists() and len(port_file.read_text().split()) >= 2):
                if self._proc.poll() is not None or time.monotonic() > deadline:
                    raise CDPError(f"Chromium did not start (exit {self._proc.poll()}); "
                                   f"its log: {self._tail_log()}")
                time.sleep(0.05)
            port, path = port_file.read_text().split()[:2]
            self._ws = connect(f"ws://127.0.0.1:{port}{path}", max_size=None,
                               open_timeout=start_timeout)
            target = self._send("Target.createTarget", {"url": "about:blank"}, session=False)
            self._session = self._send("Target.attachToTarget",
                                       {"targetId": target["targetId"], "flatten": True},
                                       session=False)["sessionId"]
            for domain in ("Page", "Runtime", "Inspector"):
                self.send(f"{domain}.enable")
            self.send("Emulation.setDeviceMetricsOverride",
                      {"width": size[0], "height": size[1], "deviceScaleFactor": 1,
                       "mobile": False})
        except BaseException:
            self.close()
            raise

    # ---------------------------------------------------------------------- protocol
    def _tail_log(self, n: int = 1500) -> str:
        self._log.flush()
        text = (Path(self._profile.name) / "chromium.log").read_text(errors="replace")
        noise = ("dbus/", "crashpad", "Fontconfig")  # always there, never the cause
        lines = [ln for ln in text.splitlines() if not any(w in ln for w in noise)]
        return "\n".join(lines)[-n:].strip()

    def _recv(self, timeout: float) -> dict:
        try:
            msg = json.loads(self._ws.recv(timeout=timeout))
        except TimeoutError:
            raise
        except Exception as e:  # the connection closed: the browser died
            raise CDPError(f"lost the browser ({e}); its log: {self._tail_log()}") from e
        if msg.get("method") == "Runtime.consoleAPICalled":
            p = msg["params"]
            self.console.append(p["type"] + ": " + " ".join(
                str(a.get("value", a.get("description", ""))) for a in p["args"]))
        elif msg.get("method") in ("Inspector.targetCrashed", "Target.detachedFromTarget"):
            self._dead = (f"the page crashed or closed ({msg['method']}); console: "
                          f"{self.console[-5:]}; the browser's log: {self._tail_log(600)}")
            raise CDPError(self._dead)
        elif msg.get("method") == "Runtime.exceptionThrown":
            d = msg["params"]["exceptionDetails"]
            self.console.append("exception: " + d.get("exception", {}).get(
                "description", d.get("text", "")))
        return msg

    def _send(self, method: str, params: dict | None = None, *, session: bool = True,
              timeout: float = 60.0) -> dict:
        if self._dead and session:
            raise CDPError(self._dead)
        msg_id = next(self._ids)
        msg: dict[str, Any] = {"id": msg_id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = self._session
        self._ws.send(json.dumps(msg))
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise CDPError(f"{method}: no answer in {timeout:g} s")
            try:
                reply = self._recv(left)
            except TimeoutError:
                continue
            if reply.get("id") == msg_id:
                if "error" in reply:
                    raise CDPError(f"{method}: {reply['error'].get('message')}")
                return reply.get("result", {})
            self._keep(reply)

    def _keep(self, msg: dict) -> None:
        """Keep an event for :meth:`wait_event` (the last 500; answers to nothing are dropped)."""
        if "method" in msg:
            self._events.append(msg)
            del self._events[:-500]

    def send(self, method: str, params: dict | None = None, timeout: float = 60.0) -> dict:
        """One protocol command on the page's session; returns its ``result``."""
        return self._send(method, params, timeout=timeout)

    def wait_event(self, method: str, timeout: float = 30.0) -> dict:
        """The next event ``method`` of the page (already received ones first)."""
        deadline = time.monotonic() + timeout
        while True:
            for i, ev in enumerate(self._events):
                if ev["method"] == method:
                    return self._events.pop(i)["params"]
            left = deadline - time.monotonic()
            if left <= 0:
                raise CDPError(f"no {method} in {timeout:g} s")
            with contextlib.suppress(TimeoutError):
                self._keep(self._recv(left))

    # ---------------------------------------------------------------------- the page
    def goto(self, url: str, timeout: float = 30.0) -> None:
        """Navigate and wait for the page's load event."""
        self._events.clear()
        res = self.send("Page.navigate", {"url": url})
        if res.get("errorText"):
            raise CDPError(f"navigating to {url}: {res['errorText']}")
        self.wait_event("Page.loadEventFired", timeout)

    def eval(self, expression: str, timeout: float = 30.0) -> Any:
        """Evaluate ``expression`` in the page (awaiting a promise); returns its JSON value.

        A thrown exception raises :class:`CDPError` with its message.
        """
        res = self.send("Runtime.evaluate",
                        {"expression": expression, "awaitPromise": True,
                         "returnByValue": True, "userGesture": True,
                         "timeout": int(timeout * 1000)}, timeout=timeout + 5)
        if "exceptionDetails" in res:
            d = res["exceptionDetails"]
            raise CDPError("script threw: " + d.get("exception", {}).get(
                "description", d.get("text", "")).splitlines()[0])
        return res["result"].get("value")

    def wait_for(self, expression: str, timeout: float = 30.0, interval: float = 0.1,
                 what: str | None = None) -> Any:
        """Poll ``expression`` until it is truthy; returns that value.

        Raises ``TimeoutError`` naming ``what`` (default: the expression), the last value and
        the page's last console lines.
        """
        deadline = time.monotonic() + timeout
        value: Any = None
        while True:
            try:
                value = self.eval(expression)
            except CDPError as e:  # e.g. an element not there yet
                if self._dead:
                    raise
                value = f"<{e}>"
            else:
                if value:
                    return value
            if time.monotonic() > deadline:
                raise TimeoutError(f"waited {timeout:g} s for {what or expression!r}; last "
                                   f"value {value!r}; console: {self.console[-5:]}")
            time.sleep(interval)

    def wait_until(self, condition: Callable[[], Any], timeout: float = 30.0,
                   interval: float = 0.1, what: str = "a condition") -> Any:
        """Poll a Python ``condition`` (e.g. a server-side count) until it is truthy."""
        deadline = time.monotonic() + timeout
        while not (value := condition()):
            if time.monotonic() > deadline:
                raise TimeoutError(f"waited {timeout:g} s for {what}; console: "
                                   f"{self.console[-5:]}")
            time.sleep(interval)
        return value

    def set_input(self, selector: str, value: str | float, *, commit: str = "enter") -> None:
        """Type ``value`` into the ``<input>`` matching the CSS ``selector`` as a user would.

        React-controlled inputs (viser's Mantine ones) ignore a plain ``el.value = x``: this
        uses the native value setter, then fires ``input`` and ``change``, then commits with
        ``commit``: ``"enter"`` (a key press), ``"blur"`` or ``"none"``.
        """
        ok = self.eval(f"""(() => {{
            const el = document.querySelector({json.dumps(selector)});
            if (!el) return false;
            el.focus();
            const set = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype,
                                                        'value').set;
            set.call(el, {json.dumps(str(value))});
            el.dispatchEvent(new Event('input', {{bubbles: true}}));
            el.dispatchEvent(new Event('change', {{bubbles: true}}));
            return true; }})()""")
        if not ok:
            raise CDPError(f"no element matches {selector!r}")
        if commit == "enter":
            self.press("Enter")
        elif commit == "blur":
            self.eval(f"document.querySelector({json.dumps(selector)}).blur()")

    def press(self, key: str = "Enter") -> None:
        """A real key press (down and up) on the focused element."""
        codes = {"Enter": 13, "Tab": 9, "Escape": 27, "ArrowUp": 38, "ArrowDown": 40}
        base = {"key": key, "code": key, "windowsVirtualKeyCode": codes.get(key, 0)}
        if key == "Enter":
            base["text"] = "\r"
        self.send("Input.dispatchKeyEvent", {"type": "keyDown", **base})
        self.send("Input.dispatchKeyEvent", {"type": "keyUp", **base})

    def click(self, x: float, y: float) -> None:
        """A left mouse click at viewport pixel ``(x, y)``."""
        for kind in ("mousePressed", "mouseReleased"):
            self.send("Input.dispatchMouseEvent", {"type": kind, "x": x, "y": y,
                                                   "button": "left", "clickCount": 1})

    def screenshot(self, path: Path | None = None) -> np.ndarray:
        """The viewport as an ``(H, W, 3)`` ``uint8`` RGB array (also saved to ``path``)."""
        from PIL import Image

        data = base64.b64decode(self.send("Page.captureScreenshot", {"format": "png"})["data"])
        if path is not None:
            Path(path).write_bytes(data)
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"))

    # ---------------------------------------------------------------------- life cycle
    def close(self) -> None:
        """Close the browser (politely, then by killing its process group)."""
        ws = self.__dict__.get("_ws")
        if ws is not None:
            with contextlib.suppress(Exception):
                self._send("Browser.close", session=False, timeout=5)
            ws.close()
            with contextlib.suppress(subprocess.TimeoutExpired):
                self._proc.wait(timeout=5)
        self._finalizer()
        self._log.close()

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def colour_fraction(img: np.ndarray, rgb: tuple[int, int, int], tol: int = 40) -> float:
    """Fraction of the pixels of ``img`` ``(H, W, 3)`` within ``tol`` (per channel) of ``rgb``."""
    d = np.abs(img.astype(int) - np.asarray(rgb, int)).max(axis=-1)
    return float((d <= tol).mean())


def wait_pixels(b: Browser, condition: Callable[[np.ndarray], Any], timeout: float = 60.0,
                what: str = "the screenshot to change") -> np.ndarray:
    """Take screenshots until ``condition(img (H, W, 3))`` is truthy; returns that image."""
    deadline = time.monotonic() + timeout
    while True:
        img = b.screenshot()
        if condition(img):
            return img
        if time.monotonic() > deadline:
            raise TimeoutError(f"waited {timeout:g} s for {what}; pixel std {img.std():.1f}; "
                               f"console: {b.console[-5:]}")
        time.sleep(0.2)


def wait_still(b: Browser, timeout: float = 30.0, tol: float = 0.5) -> np.ndarray:
    """Take screenshots until two in a row differ by at most ``tol`` (mean absolute
    difference per channel, 0-255): a camera move or a fade has ended. Returns the last."""
    deadline = time.monotonic() + timeout
    last = b.screenshot()
    while True:
        time.sleep(0.3)
        img = b.screenshot()
        if np.abs(img.astype(np.int16) - last).mean() <= tol:
            return img
        if time.monotonic() > deadline:
            raise TimeoutError(f"the page kept changing for {timeout:g} s")
        last = img


# ------------------------------------------------------------------ viser's GUI panel
# viser (1.1) draws each GUI element as a row: a <label> with the element's name, then its
# Mantine control. These find a control by its label, as a user would.
#
# viser's client sends every GUI element's updates through ONE sender throttled to 50 ms
# that keeps only the latest message: a second control changed within 50 ms of the first
# replaces the first's update, which the server then never sees. Each helper below therefore
# waits GUI_SETTLE seconds after acting.
GUI_SETTLE = 0.12
_ROW_JS = """(label) => {
  const l = Array.from(document.querySelectorAll('label')).find(
      e => e.textContent.trim() === label);
  return l ? l.closest('.mantine-Flex-root') : null; }"""


def gui_labels(b: Browser) -> list[str]:
    """The labels of every GUI row the page shows."""
    return b.eval("Array.from(document.querySelectorAll('label')).map(e => "
                  "e.textContent.trim())")


def gui_input_selector(b: Browser, label: str) -> str:
    """A CSS selector of the text/number ``<input>`` of the GUI row ``label`` (a number, a
    slider's number box, a text field, a dropdown's box)."""
    sel = b.eval(f"""(() => {{ const row = ({_ROW_JS})({json.dumps(label)});
        if (!row) return null;
        const el = row.querySelector('input:not([type=hidden]):not([type=checkbox])');
        if (!el) return null;
        if (!el.id) el.id = 'cdp-' + Math.random().toString(36).slice(2);
        return '#' + CSS.escape(el.id); }})()""")
    if not sel:
        raise CDPError(f"no GUI input labelled {label!r}; the page has {gui_labels(b)}")
    return sel


def gui_set(b: Browser, label: str, value: str | float, commit: str = "enter") -> None:
    """Type ``value`` into the GUI number, slider or text ``label`` (see :meth:`set_input`)."""
    b.set_input(gui_input_selector(b, label), value, commit=commit)
    time.sleep(GUI_SETTLE)


def gui_value(b: Browser, label: str) -> str:
    """What the GUI row ``label`` shows in its input."""
    return b.eval(f"document.querySelector({json.dumps(gui_input_selector(b, label))}).value")


def gui_select(b: Browser, label: str, option: str, timeout: float = 10.0) -> None:
    """Pick ``option`` in the GUI dropdown ``label`` (open it, click the option)."""
    b.eval(f"document.querySelector({json.dumps(gui_input_selector(b, label))}).click()")
    found = b.wait_for(f"""(() => {{ const o = Array.from(document.querySelectorAll(
            '[role=option]')).find(e => e.textContent.trim() === {json.dumps(option)});
        if (!o) return false; o.click(); return true; }})()""", timeout,
                       what=f"option {option!r} of dropdown {label!r}")
    assert found
    time.sleep(GUI_SETTLE)


def gui_click(b: Browser, text: str) -> None:
    """Click the GUI button whose text is ``text`` (or toggle the checkbox labelled so)."""
    ok = b.eval(f"""(() => {{
        const t = {json.dumps(text)};
        const btn = Array.from(document.querySelectorAll('button')).find(
            e => e.textContent.trim() === t);
        if (btn) {{ btn.click(); return true; }}
        const row = ({_ROW_JS})(t);
        const cb = row && row.querySelector('input[type=checkbox]');
        if (cb) {{ cb.click(); return true; }}
        return false; }})()""")
    if not ok:
        raise CDPError(f"no GUI button or checkbox {text!r}; the page has {gui_labels(b)}")
    time.sleep(GUI_SETTLE)
