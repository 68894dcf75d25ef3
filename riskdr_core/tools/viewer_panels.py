"""The 3D viewer's text panels, as markdown and HTML strings (no viser here).

* :func:`status_markdown`: mode, task, sizes, compile count, phase / note, the replan shown
  and the task's errors there;
* :func:`costs_html`: the chosen tape's total cost in each domain as bars, its risk score and
  the replan's wall time (``<div id="riskdr-costs" data-...>``, one ``.riskdr-bar`` per
  domain, for tests to read);
* :func:`tuning_markdown`: the tuning log as "replan i: path old → new" lines.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from typing import Any

from riskdr_core.tools.recording import Frame


def _num(x: Any, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "—"
    if isinstance(x, bool) or not isinstance(x, int | float):
        return str(x)
    return f"{x:.{digits}g}"


def status_markdown(meta: dict[str, Any], status: dict[str, Any], index: int | None,
                    frame: Frame | None, compiles: int, message: str = "",
                    changes: Sequence[str] = ()) -> str:
    """The status panel: what runs, where it is, the errors and tuning ``changes`` at the
    shown replan and the live controls' last ``message``."""
    phase, note = status["phase"], status["note"]
    head = (f"**{meta['task']}** · risk `{meta['risk']}` · `{meta['backend']}` · "
            f"K = {meta['K']}, R = {meta['R']}, H = {meta['H']}")
    run = f"compiles: **{compiles}** · " if meta.get("mode") != "replay" else ""  # live only
    lines = [head, f"{run}phase: **{phase}**"]
    if phase == "compiling":
        lines.append(f"compiling… {note}" if note else "compiling…")
    elif note:
        lines.append(note)
    if frame is not None and index is not None:
        lines.append(f"replan **{index}** of {status['frames']} · t = {frame.t:.3f} s")
        units = {e["name"]: e.get("unit", "") for e in meta.get("errors", [])}
        order = [n for n in units if n in frame.errors] + [
            n for n in frame.errors if n not in units]  # as the task declares them
        errs = [f"{k} {_num(frame.errors[k])} {units.get(k, '')}".rstrip() for k in order]
        if errs:
            lines.append("errors: " + " · ".join(errs))
    if changes:
        lines.append("changed here: " + "; ".join(c.split(": ", 1)[1] for c in changes))
    if message:
        lines.append(f"_{message}_")
    return "\n\n".join(lines)


def costs_html(frame: Frame | None, drawn: int) -> str:
    """Bars of the chosen tape's per-domain total costs ``(R,)``, its risk score and the
    replan time; ``drawn``: the polylines (rollouts) the scene shows."""
    if frame is None or frame.traces is None:
        why = "no replan yet" if frame is None else "no traces in this run directory"
        return (f'<div id="riskdr-costs" data-domains="0" data-polylines="{drawn}">'
                f"<small>{why}</small></div>")
    tr = frame.traces
    costs = [float(c) for c in tr.costs[tr.chosen]]
    finite = [c for c in costs if math.isfinite(c)]
    top = max(finite, default=1.0) or 1.0
    rows = []
    for r, c in enumerate(costs):
        w = 100.0 * c / top if math.isfinite(c) and top > 0 else 0.0
        rows.append(
            f'<div class="riskdr-bar" data-domain="{r}" data-cost="{_num(c, 6)}" '
            'style="display:flex;align-items:center;gap:6px;font-size:12px">'
            f'<span style="width:64px">domain {r}</span>'
            '<span style="flex:1;background:#eee;height:10px">'
            f'<span style="display:block;height:10px;width:{max(min(w, 100), 0):.1f}%;'
            'background:#4a7bd0"></span></span>'
            f'<span style="width:64px;text-align:right">{html.escape(_num(c))}</span></div>')
    score = float(tr.scores[tr.chosen])
    ms = "—" if frame.replan_ms is None else f"{frame.replan_ms:.1f} ms"
    return (f'<div id="riskdr-costs" data-domains="{len(costs)}" data-chosen="{tr.chosen}" '
            f'data-score="{_num(score, 6)}" data-polylines="{drawn}">'
            f"<div style=\"font-size:12px\">chosen tape <b>{tr.chosen}</b> · risk score "
            f"<b>{html.escape(_num(score))}</b> · replan time <b>{ms}</b></div>"
            + "".join(rows) + "</div>")


def change_text(entry: dict[str, Any]) -> str:
    """One tuning-log entry as a line: ``replan i: path previous → value`` (a record of
    ``tuning.jsonl``), or ``replan i: restart (recompiled): planner.samples 4 → 8`` (a
    restart with new sizes)."""
    at = f"replan {entry.get('replan', '?')}"
    if entry.get("kind") == "restart":
        sizes = entry.get("sizes") or {}
        parts = [f"{p} {_num(a)} → {_num(b)}" for p, (a, b) in sizes.items() if a != b]
        return f"{at}: restart from t = 0 (recompiled): {', '.join(parts) or 'same sizes'}"
    return f"{at}: {entry.get('path', '?')} {_num(entry.get('previous'))} → " \
           f"{_num(entry.get('value'))}"


def changes_at(entries: Sequence[dict[str, Any]], replan: int) -> list[str]:
    """The lines of the changes applied before ``replan`` of the episode shown (the one
    after the last restart)."""
    last = max((n for n, e in enumerate(entries) if e.get("kind") == "restart"), default=-1)
    return [change_text(e) for e in entries[last + 1:] if e.get("replan") == replan]


def tuning_markdown(entries: Sequence[dict[str, Any]]) -> str:
    """The tuning log, oldest first (empty: a line saying so)."""
    if not entries:
        return "tuning log: no changes"
    return "tuning log:\n\n" + "\n".join(f"- {change_text(e)}" for e in entries)


__all__ = ["change_text", "changes_at", "costs_html", "status_markdown", "tuning_markdown"]
