"""Figures (PNG and PDF) with matplotlib's headless Agg backend."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save(fig, stem: Path) -> list[Path]:
    """Save ``stem.png`` and ``stem.pdf``; returns both paths."""
    stem = Path(stem)
    out = []
    for ext in ("png", "pdf"):
        path = stem.with_suffix(f".{ext}")
        fig.savefig(path, dpi=150, bbox_inches="tight")
        out.append(path)
    _plt().close(fig)
    return out


def error_plot(time: np.ndarray, position: np.ndarray, orientation: np.ndarray,
               stem: Path) -> list[Path]:
    """One episode's block position [m] and orientation [rad] error over time."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(6, 4.5), sharex=True)
    axes[0].plot(time, position)
    axes[0].set_ylabel("position error [m]")
    axes[1].plot(time, orientation, color="C1")
    axes[1].set_ylabel("orientation error [rad]")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return save(fig, stem)
