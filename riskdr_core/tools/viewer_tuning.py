"""The 3D viewer's live controls: the static sizes (restart) and the traced params (tuning).

Folder ``sizes (recompile)``: numbers ``samples K``, ``domains R``, ``horizon [s]`` and the
button ``apply sizes``. New sizes change array shapes, so they need a new compile: the
button asks first in a modal titled ``recompile?`` (buttons ``restart with new sizes`` and
``cancel``); on confirm the live episode restarts from ``t = 0`` with them
(:meth:`~riskdr_core.tools.viewer_episode.LiveEpisode.request_sizes`), logged in the tuning
log as a ``restart``. Sizes the run refuses are named in the status panel and change
nothing.

Folder ``live tuning``: one control per traced parameter of the run (the risk operator's,
the SPC algorithm's, the task cost's), labelled by its path (e.g. ``risk.alpha``), bounded
by its plugin's config schema (:func:`riskdr_core.tools.tuning.tunables`); a change is
applied at the next replan without recompiling (:meth:`riskdr_core.tools.tuning.Tuner.request`)
and logged with its replan.
"""

from __future__ import annotations

import math
from typing import Any

from riskdr_core.errors import ConfigError, RiskdrError

SIZE_LABELS = ("samples K", "domains R", "horizon [s]")


class TuningPanel:
    """The live controls of a :class:`~riskdr_core.tools.viewer3d.Viewer3D` (``gui``: its
    server's ``GuiApi``)."""

    def __init__(self, viewer: Any, gui: Any) -> None:
        self.viewer, self.live, self.gui = viewer, viewer.live, gui
        self.modal: Any = None
        self.message = ""  # the last refusal or confirmation, shown in the status panel
        cfg = self.live.cfg
        g = viewer.gui
        with gui.add_folder("sizes (recompile)"):
            g["samples K"] = gui.add_number("samples K", initial_value=int(cfg.planner.samples),
                                            min=1, step=1)
            g["domains R"] = gui.add_number("domains R", initial_value=int(cfg.episode.domains),
                                            min=0, step=1)
            g["horizon [s]"] = gui.add_number("horizon [s]",
                                              initial_value=float(cfg.planner.horizon),
                                              min=float(cfg.planner.dt),
                                              step=float(cfg.planner.dt))
            g["apply sizes"] = gui.add_button("apply sizes")
        g["apply sizes"].on_click(lambda _: self.ask())
        self._quiet = False  # while the panel itself sets a control
        self.paths: list[str] = []
        with gui.add_folder("live tuning"):
            for t in self.live.tuner.tunables():
                g[t.path] = _control(gui, t)
                g[t.path].on_update(lambda _, path=t.path: self._changed(path))
                self.paths.append(t.path)
            if self.live.tuner.notes:  # plugins left out, named with the reason
                g["tuning notes"] = gui.add_markdown(
                    "\n".join(f"- {n}" for n in self.live.tuner.notes))

    def _changed(self, path: str) -> None:
        if self._quiet:
            return
        value = float(self.viewer.gui[path].value)
        try:
            v = self.live.request(path, value)
        except ConfigError as exc:
            self._say(f"refused: {exc}")
            self._set(path, self._current(path))
            return
        self._say(f"{path} = {v:g} from the next replan (no recompile)")

    def _current(self, path: str) -> float:
        held = {t.path: t.value for t in self.live.tuner.tunables()}
        return float(self.live.wanted.get(path, held[path]))

    def _set(self, path: str, value: float) -> None:
        self._quiet = True
        try:
            self.viewer.gui[path].value = value
        finally:
            self._quiet = False

    def wanted(self) -> tuple[int, int, float]:
        """The sizes the controls hold: ``(K, R, horizon)``."""
        g = self.viewer.gui
        return (int(g["samples K"].value), int(g["domains R"].value),
                float(g["horizon [s]"].value))

    def ask(self) -> None:
        """Open the ``recompile?`` modal for the sizes in the controls (nothing changes
        until it is confirmed)."""
        cfg = self.live.cfg
        K, R, T = self.wanted()
        if (cfg.planner.samples, cfg.episode.domains, cfg.planner.horizon) == (K, R, T):
            self._say("sizes unchanged: nothing to recompile")
            return
        if self.modal is not None and not self.modal.closed:
            self.modal.close()
        self.modal = self.gui.add_modal("recompile?")
        with self.modal:
            self.gui.add_markdown(
                f"K = {cfg.planner.samples} → {K}, R = {cfg.episode.domains} → {R}, "
                f"horizon = {cfg.planner.horizon} → {T} s change array shapes: the episode "
                "**recompiles** and **restarts from t = 0** with them.")
            yes = self.gui.add_button("restart with new sizes")
            no = self.gui.add_button("cancel")
        yes.on_click(lambda _: self.confirm())
        no.on_click(lambda _: self.cancel())

    def confirm(self) -> bool:
        """Restart with the sizes in the controls; False (and the reason in the status
        panel) where the run refuses them."""
        self._close()
        K, R, T = self.wanted()
        try:
            self.live.request_sizes(samples=K, domains=R, horizon=T)
        except RiskdrError as exc:
            self._say(f"new sizes refused: {exc}")
            return False
        self._say(f"restarting with K = {K}, R = {R}, horizon = {T} s at the next replan")
        return True

    def cancel(self) -> None:
        """Close the modal and put the controls back to the running sizes."""
        self._close()
        self.on_meta(self.viewer.recording.meta)

    def _close(self) -> None:
        if self.modal is not None and not self.modal.closed:
            self.modal.close()
        self.modal = None

    def _say(self, text: str) -> None:
        self.message = text
        self.viewer.say(text)

    def on_meta(self, meta: dict[str, Any]) -> None:
        """A new episode (or a cancel): the controls show its sizes."""
        cfg, g = self.live.cfg, self.viewer.gui
        g["samples K"].value = int(cfg.planner.samples)
        g["domains R"].value = int(cfg.episode.domains)
        g["horizon [s]"].value = float(cfg.planner.horizon)
        for path in self.paths:
            self._set(path, self._current(path))


def _step(t: Any) -> float:
    """A step for a control of tunable ``t``: 1/100 of its range, else of its value."""
    if t.low is not None and t.high is not None and t.high > t.low:
        span = t.high - t.low
    else:
        span = abs(t.value) or 1.0
    return float(10.0 ** math.floor(math.log10(span / 100)))


def _control(gui: Any, t: Any) -> Any:
    """A slider for a tunable bounded on both sides, else a number input (label: its
    path; hint: its description and allowed range)."""
    step = _step(t)
    hint = f"{t.description} ({t.plugin}: {t.allowed()}; no recompile)".strip()
    if t.low is not None and t.high is not None:
        lo = t.low + step if t.low_exclusive else t.low
        hi = t.high - step if t.high_exclusive else t.high
        return gui.add_slider(t.path, min=lo, max=hi, step=step,
                              initial_value=min(max(t.value, lo), hi), hint=hint)
    return gui.add_number(t.path, initial_value=t.value, min=t.low, max=t.high, step=step,
                          hint=hint)


__all__ = ["SIZE_LABELS", "TuningPanel"]
