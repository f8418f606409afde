"""Plots of SPI runs and shadow-skill predictions (matplotlib, written to PNG files).

::

    from nrp.shadow.plots import plot_optimization, plot_trajectories
    plot_optimization(result, "out/spi.png")            # objective per iteration; prior / predicted x-y paths
    plot_trajectories("out/eval.png", executed=[...], predicted=[...], prior=[...], titles=[...])
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

__all__ = ["plot_optimization", "plot_trajectories"]


def _save(plt, fig, path: str | Path) -> Path:
    """Lay out ``fig``, write it to ``path`` (PNG; folders made as needed), close it."""
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _xy(trajectory: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TCP x, y (mm) of a (L, 22) trajectory (padding repeats the last state: it adds no line)."""
    t = np.asarray(trajectory)
    return t[:, 2] * 1000, t[:, 3] * 1000


def plot_optimization(result, path: str | Path) -> Path:
    """Objective over the iterations of an :class:`nrp.shadow.spi.SPIResult`, and the x-y TCP paths of
    the optimised program's prior and of the predicted trajectories before and after."""
    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2))
    a.plot(result.history, color="tab:blue")
    a.set_xlabel("iteration")
    a.set_ylabel(f"objective ({result.objective})")
    a.set_title(f"SPI: {result.initial:.4g} -> {result.final:.4g}")
    a.grid(alpha=0.3)
    for key, style, label in (("prior", "--", "prior (optimised)"), ("initial", ":", "predicted (initial)"),
                              ("optimised", "-", "predicted (optimised)")):
        if key in result.trajectories:
            b.plot(*_xy(result.trajectories[key]), style, label=label)
    b.set_xlabel("x (mm)")
    b.set_ylabel("y (mm)")
    b.set_aspect("equal", adjustable="datalim")
    b.legend(fontsize=8)
    b.set_title("TCP path")
    return _save(plt, fig, path)


def plot_trajectories(path: str | Path, executed: Sequence[np.ndarray], predicted: Sequence[np.ndarray],
                      prior: Sequence[np.ndarray], titles: Sequence[str] = (), dt: float | None = None) -> Path:
    """One panel per execution: executed (solid), predicted (dotted) and planned (dashed). The x-y
    TCP path (mm), or the TCP height z (mm) over time (``dt`` s per step; else over the steps)
    for a skill that moves (almost) only vertically (a contact move: its x-y paths would be
    dots); plain tick labels (no offset)."""
    plt = _pyplot()
    n = len(executed)
    cols = min(n, 4)
    rows = int(np.ceil(n / cols)) if n else 1
    fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, 3.3 * rows), squeeze=False)
    vertical = n > 0 and all(_vertical(t) for t in executed)
    for i, ax in enumerate(axes.flat):
        if i >= n:
            ax.axis("off")
            continue
        for curves, style, colour, width, label in ((prior, "--", "tab:red", 1, "prior"),
                                                    (predicted, ":", "tab:blue", 2, "predicted"),
                                                    (executed, "-", "k", 1, "executed")):
            t = np.asarray(curves[i])
            if vertical:
                ax.plot(np.arange(len(t)) * (dt or 1.0), t[:, 4] * 1000, style, color=colour, lw=width, label=label)
            else:
                ax.plot(*_xy(t), style, color=colour, lw=width, label=label)
        if vertical:
            ax.set_xlabel("time (s)" if dt else "step", fontsize=7)
            ax.set_ylabel("TCP z (mm)", fontsize=7)
        else:
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel("TCP x (mm)", fontsize=7)
            ax.set_ylabel("TCP y (mm)", fontsize=7)
        ax.ticklabel_format(useOffset=False, style="plain")
        ax.set_title(titles[i] if i < len(titles) else f"execution {i}", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if i == 0:
            ax.legend(fontsize=7)
    fig.tight_layout()
    return _save(plt, fig, path)


def _vertical(trajectory: np.ndarray) -> bool:
    """Whether the TCP moves (almost) only along z: x-y extent under a quarter of the z extent."""
    t = np.asarray(trajectory)
    xy = float(np.ptp(t[:, 2:4], axis=0).max()) if len(t) else 0.0
    return float(np.ptp(t[:, 4])) > 4 * xy if len(t) else False
