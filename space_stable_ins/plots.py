"""PNG plots of position-error time histories (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from .core import units

if TYPE_CHECKING:
    from collections.abc import Mapping, Sequence

    import numpy as np
    from matplotlib.axes import Axes
    from numpy.typing import ArrayLike

    from .compare import Run


def error_axes(ax_lat: Axes, ax_lon: Axes, t: np.ndarray, lat: ArrayLike, lon: ArrayLike, label: str, style: str = "-",
               **kw: Any) -> None:
    h = t / units.HOUR
    ax_lat.plot(h, lat, style, label=label, **kw)
    ax_lon.plot(h, lon, style, label=label, **kw)


def finish_error_axes(ax_lat: Axes, ax_lon: Axes, title: str | None = None) -> None:
    ax_lat.set_ylabel("latitude error [nmile]")
    ax_lon.set_ylabel("longitude (east) error [nmile]")
    ax_lon.set_xlabel("time [h]")
    for ax in (ax_lat, ax_lon):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    if title:
        ax_lat.set_title(title)


def plot_errors(path: str | Path, t: np.ndarray, lat: ArrayLike, lon: ArrayLike,
                analytic: tuple[ArrayLike, ArrayLike] | None = None, title: str | None = None,
                label: str = "simulation") -> str | Path:
    """Latitude and east error vs time, optionally with the analytic (Eq. 12/14) curves overlaid."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    error_axes(a1, a2, t, lat, lon, label)
    if analytic is not None:
        error_axes(a1, a2, t, analytic[0], analytic[1], "analytic Eq. (12)/(14)", "--", lw=1)
    finish_error_axes(a1, a2, title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


SCHULER_PERIOD_S = 5064.0


def plot_error_series(path: str | Path, series: Mapping[str, np.ndarray], title: str | None = None,
                      label: str = "node graph (bag /ssins/error/position)") -> str | Path:
    """PNG of an :func:`bags.runbag.error_series`: latitude / east error and the Eq. (12) prediction."""
    from pathlib import Path
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    error_axes(a1, a2, series["t"], series["lat"], series["lon"], label)
    if len(series["t_analytic"]):
        error_axes(a1, a2, series["t_analytic"], series["analytic_lat"], series["analytic_lon"],
                   "analytic Eq. (12) (bag /ssins/error/analytic)", "--", lw=1)
    finish_error_axes(a1, a2, title)
    if len(series["t"]) and series["t"][-1] < 3 * SCHULER_PERIOD_S:
        a2.text(0.01, 0.5, "Eq. (12) omits the Schuler transient (84 min): over a run this short it is the\n"
                "steady state the error settles around, not the error itself.",
                transform=a2.transAxes, fontsize=7, va="center", color="0.35")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _run_style(i):
    return {"lw": 2.2 if i == 0 else 1.2, "ls": "-" if i == 0 else ("--", ":", "-.")[(i - 1) % 3], "alpha": 0.9}


def plot_compare_errors(path: str | Path, runs: Sequence[Run], diffs: Sequence[Mapping[str, Any]]) -> str | Path:
    """Latitude / east / radial error of every run (``compare.Run``) overlaid; with a zoom on the common
    span when it is much shorter than the longest run."""
    import numpy as np
    spans = [r.series["t"][-1] for r in runs]
    common = [d for d in diffs if d["n"]]
    zoom = bool(common) and min(d["common_span_h"] for d in common) * units.HOUR < 0.25 * max(spans)
    fig, axes = plt.subplots(3, 2 if zoom else 1, figsize=(13 if zoom else 8, 8), sharex="col", squeeze=False)
    for col in range(axes.shape[1]):
        hi = min(d["common_end_h"] for d in common) if col == 1 else None
        for i, r in enumerate(runs):
            s = r.series
            h = s["t"] / units.HOUR
            keep = h <= hi * 1.02 if hi is not None else slice(None)
            label = f"{r.label} ({r.engine})"
            for ax, y in zip(axes[:, col], (s["lat"], s["lon"], np.hypot(s["lat"], s["lon"])), strict=True):
                ax.plot(h[keep], y[keep], label=label, **_run_style(i))
        for ax, name in zip(axes[:, col], ("latitude error", "east error", "radial error"), strict=True):
            ax.set_ylabel(f"{name} [nmile]")
            ax.grid(True, alpha=0.3)
        axes[-1, col].set_xlabel("time [h]")
        axes[0, col].set_title("whole runs" if col == 0 else f"common span (0 - {hi:.3g} h)")
    axes[0, 0].legend(loc="best", fontsize=8)
    if not zoom:
        axes[0, 0].set_title("position error of each run")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_compare_differences(path: str | Path, diffs: Sequence[Mapping[str, Any]]) -> str | Path:
    """Each run minus the reference on the common span (at the coarser interval)."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for i, d in enumerate(diffs):
        if not d["n"]:
            continue
        h = d["t"] / units.HOUR
        label = f"{d['run']} - {d['reference']}"
        a1.plot(h, d["d_lat"], label=label, **_run_style(i + 1))
        a2.plot(h, d["d_lon"], label=label, **_run_style(i + 1))
    a1.set_ylabel("latitude difference [nmile]")
    a2.set_ylabel("east difference [nmile]")
    a2.set_xlabel("time [h]")
    for ax in (a1, a2):
        ax.grid(True, alpha=0.3)
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 3))
    a1.legend(loc="best", fontsize=8)
    a1.set_title("difference between the runs over their common span")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
