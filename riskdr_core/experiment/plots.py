"""Figures (PNG and PDF) with matplotlib's headless Agg backend."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from riskdr_core.protocols import ErrorSpec


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save(fig, stem: Path) -> list[Path]:
    """Save ``stem.png`` and ``stem.pdf`` (each rendered in memory, then written with
    write-then-rename: a failed write keeps the previous file); returns both paths.

    Raises:
      OutputError: a file cannot be written (one line).
    """
    import io

    from riskdr_core.experiment.results import atomic_write_bytes

    stem = Path(stem)
    out = []
    try:
        for ext in ("png", "pdf"):
            path = stem.with_suffix(f".{ext}")
            buf = io.BytesIO()
            fig.savefig(buf, format=ext, dpi=150, bbox_inches="tight")
            atomic_write_bytes(path, buf.getvalue())
            out.append(path)
    finally:
        _plt().close(fig)
    return out


def error_plot(time: np.ndarray, errors: Mapping[str, np.ndarray], stem: Path,
               specs: Sequence[ErrorSpec] = ()) -> list[Path]:
    """One episode's errors over time, one panel per error ``name -> (N,)``, in the order of
    ``specs`` (the task's declared errors: their labels with units, and each goal bound as
    a dashed line), else of ``errors``."""
    by_name = {s.name: s for s in specs}
    names = [s.name for s in specs if s.name in errors] or list(errors)
    plt = _plt()
    n = max(len(names), 1)
    fig, axes = plt.subplots(n, 1, figsize=(6, 1.2 + 1.65 * n), sharex=True, squeeze=False)
    for i, (ax, name) in enumerate(zip(axes[:, 0], names, strict=False)):
        spec = by_name.get(name)
        ax.plot(time, errors[name], color=f"C{i % 10}")
        if spec is not None and spec.goal is not None:
            ax.axhline(spec.goal, color="0.4", lw=0.8, ls="--", label="goal")
            ax.legend(fontsize=8, frameon=False)
        ax.set_ylabel(spec.label if spec is not None else f"{name} error")
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    return save(fig, stem)


# ------------------------------------------------------------------- study figures
def clustered_bar_plot(clusters: list[str], series: list[str], mean: np.ndarray,
                       se: np.ndarray, stem: Path, *, xlabel: str = "", ylabel: str = "",
                       title: str | None = None, legend_title: str | None = None
                       ) -> list[Path]:
    """Bars of ``mean[c, s]`` ± ``se[c, s]`` (shapes ``(C, L)``): one cluster of bars per
    entry of ``clusters`` (x tick labels), one bar per series.

    NaN entries (cells not finished) leave a gap.
    """
    plt = _plt()
    mean, se = np.asarray(mean, float), np.asarray(se, float)
    C, L = len(clusters), len(series)
    width = 0.8 / max(L, 1)
    fig, ax = plt.subplots(figsize=(max(4.5, 0.45 * C * max(L, 1) + 2.0), 3.6))
    x = np.arange(C)
    for s in range(L):
        pos = x - 0.4 + width * (s + 0.5)
        ok = np.isfinite(mean[:, s])
        ax.bar(pos[ok], mean[ok, s], width * 0.92, yerr=np.nan_to_num(se[ok, s]), capsize=3,
               label=series[s], color=f"C{s % 10}")
    ax.set_xticks(x, clusters)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    if L > 1 or series[0] != "all":
        # below the axes, so it never hides a bar or an error bar
        ax.legend(fontsize=8, frameon=False, title=legend_title, title_fontsize=8,
                  loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=min(L, 4))
    fig.tight_layout()
    return save(fig, stem)


def band_plot(panels: list[tuple[str, list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]]],
              stem: Path, *, xlabel: str = "", ylabel: str = "", goal: float | None = None
              ) -> list[Path]:
    """One panel per ``(title, lines)``; each line ``(label, x, mean, se)`` with a ± SE band.

    Lines with the same label share a colour across panels; the y axis is shared. ``goal``:
    a dashed line at that value in every panel (an error's goal bound).
    """
    plt = _plt()
    n = max(len(panels), 1)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n + 0.6, 3.4), sharey=True, squeeze=False)
    labels: list[str] = []
    for ax, (title, lines) in zip(axes[0], panels, strict=False):
        for label, x, m, s in lines:
            if label not in labels:
                labels.append(label)
            color = f"C{labels.index(label) % 10}"
            x, m, s = np.asarray(x, float), np.asarray(m, float), np.asarray(s, float)
            ax.plot(x, m, color=color, label=label, lw=1.4)
            ax.fill_between(x, m - s, m + s, color=color, alpha=0.2, lw=0)
        if goal is not None:
            ax.axhline(goal, color="0.4", lw=0.8, ls="--")
        ax.set_title(title)
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(ylabel)
    handles, names = [], []
    for ax in axes[0]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in names:
                handles.append(h)
                names.append(lab)
    if names:
        axes[0][-1].legend(handles, names, fontsize=8, frameon=False)
    fig.tight_layout()
    return save(fig, stem)


def sweep_plot(lines: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]], stem: Path, *,
               xlabel: str = "", ylabel: str = "", title: str | None = None) -> list[Path]:
    """``mean ± se`` against a swept parameter; one line ``(label, x, mean, se)`` each."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5, 3.6))
    for i, (label, x, m, s) in enumerate(lines):
        x, m, s = np.asarray(x, float), np.asarray(m, float), np.asarray(s, float)
        order = np.argsort(x)
        ax.errorbar(x[order], m[order], yerr=np.nan_to_num(s[order]), marker="o", ms=4,
                    capsize=3, color=f"C{i % 10}", label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    if len(lines) > 1 or (lines and lines[0][0] != "all"):
        ax.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    return save(fig, stem)


def panel_plot(panels: Sequence[Sequence[Mapping[str, Any]]], stem: Path, *,
               title: str | None = None) -> list[Path]:
    """A grid of line panels, ``panels[row][col]``, each a mapping with:

    * ``lines``: ``(label, x (n,), y (n,), low (n,), high (n,))``, drawn with error bars
      from ``low`` to ``high`` (a CI; NaN draws none); a label ending in ``(nominal)`` is
      dashed;
    * ``refs``: ``(label, y)``: dashed horizontal reference lines;
    * ``title``, ``xlabel``, ``ylabel``; ``xscale`` (``linear``, ``log`` base 2 or
      ``symlog``); ``xticks``: ``(values, labels)``; ``vline``: x of a dotted line.

    A label keeps its colour in every panel; one legend, right of the panels.
    """
    plt = _plt()
    rows, cols = max(len(panels), 1), max((len(r) for r in panels), default=1)
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols + 0.4, 2.8 * rows + 0.4),
                             squeeze=False)
    labels: list[str] = []

    def color(label: str) -> str:
        if label not in labels:
            labels.append(label)
        return f"C{labels.index(label) % 10}"

    for r, row in enumerate(panels):
        for c in range(cols):
            ax = axes[r][c]
            if c >= len(row):
                ax.set_visible(False)
                continue
            p = row[c]
            for label, x, y, lo, hi in p.get("lines", ()):
                x, y = np.asarray(x, float), np.asarray(y, float)
                err = np.nan_to_num(np.abs(np.stack([y - np.asarray(lo, float),
                                                     np.asarray(hi, float) - y])))
                order = np.argsort(x)
                ax.errorbar(x[order], y[order], yerr=err[:, order], marker="o", ms=3.5,
                            capsize=2.5, lw=1.2, color=color(label), label=label,
                            ls="--" if label.endswith("(nominal)") else "-")
            for label, y in p.get("refs", ()):
                ax.axhline(float(y), color=color(label), lw=1.0, ls="--", label=label)
            scale = p.get("xscale", "linear")
            if scale == "log":
                ax.set_xscale("log", base=2)
            elif scale == "symlog":
                xs = [abs(v) for line in p.get("lines", ()) for v in np.asarray(line[1])
                      if v != 0]
                ax.set_xscale("symlog", linthresh=min(xs) if xs else 1.0)
            if p.get("xticks") is not None:
                ax.set_xticks(*p["xticks"])
                ax.minorticks_off()
            if p.get("vline") is not None:
                ax.axvline(float(p["vline"]), color="0.5", lw=0.8, ls=":")
            ax.set_title(p.get("title", ""), fontsize=9)
            ax.set_xlabel(p.get("xlabel", ""))
            ax.set_ylabel(p.get("ylabel", ""))
            ax.grid(alpha=0.3)
    handles: dict[str, Any] = {}
    for ax in axes.ravel():
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    if handles:
        fig.legend(list(handles.values()), list(handles), fontsize=8, frameon=False,
                   loc="center left", bbox_to_anchor=(1.0, 0.5))
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save(fig, stem)


def landscape_plot(u: np.ndarray, base: np.ndarray, deltas: list[float],
                   shifted: np.ndarray, aggregates: dict[str, np.ndarray], stem: Path, *,
                   minima: dict[str, np.ndarray] | None = None) -> list[Path]:
    """Fig. 3: one row per δ; the nominal J(u) (dashed), the R shifted domain costs (thin
    grey) and each risk aggregate (coloured), with each aggregate's minimizer marked.

    Shapes: ``u, base (num_u,)``, ``shifted (D, num_u, R)``, ``aggregates[name] (D, num_u)``,
    ``minima[name] (D,)`` minimizers.
    """
    plt = _plt()
    D = len(deltas)
    fig, axes = plt.subplots(D, 1, figsize=(6.2, 2.1 * D + 0.5), sharex=True, squeeze=False)
    for d, ax in enumerate(axes[:, 0]):
        ax.plot(u, shifted[d], color="0.6", lw=0.5, alpha=0.5)
        ax.plot(u, base, "k--", lw=1.2, label="J(u)")
        for i, (name, agg) in enumerate(aggregates.items()):
            ax.plot(u, agg[d], color=f"C{i % 10}", lw=1.6, label=name)
            if minima is not None:
                k = int(np.argmin(np.abs(u - minima[name][d])))
                ax.plot(u[k], agg[d][k], "o", color=f"C{i % 10}", ms=4)
        ax.set_ylabel("cost")
        ax.set_title(f"δ = {deltas[d]:g}", fontsize=9, loc="left")
        top = float(np.nanmax(base)) if np.isfinite(base).any() else 1.0
        low = min(float(np.nanmin(base)), *(float(np.nanmin(a[d])) for a in aggregates.values()))
        ax.set_ylim(low - 0.1 * abs(top - low), top + 0.35 * abs(top - low))
        ax.grid(alpha=0.3)
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, fontsize=8, frameon=False, ncol=len(names),
               loc="upper center", bbox_to_anchor=(0.5, 1.0))
    axes[-1, 0].set_xlabel("u")
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / (2.1 * D + 0.5)))
    return save(fig, stem)
