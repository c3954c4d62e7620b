"""PNG plots of the studies (matplotlib, Agg backend)."""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import ArrayLike

from ..core import units


def _save(fig, path):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return str(path)


def _symbol(name):
    """The paper's symbol of an error term (eps_x -> ε_x), else the name."""
    from ..studies.terms import TERMS
    return TERMS[name].symbol if name in TERMS else name


def budget_vs_latitude(path: os.PathLike[str] | str, sweep: Mapping[str, Any], target_nmi: float, days: float,
                       units_by_term: Mapping[str, str], paper: Mapping[str, float | None] | None = None) -> str:
    """Single-term limits against latitude, one panel per unit (deg/h, arcsec, ppm, ug)."""
    lats = np.asarray(sweep["latitudes"])
    groups: dict[str, list[str]] = {}
    for name, unit in units_by_term.items():
        groups.setdefault(unit, []).append(name)
    fig, axes = plt.subplots(1, len(groups), figsize=(3.3 * len(groups), 3.6))
    axes = np.atleast_1d(axes)
    shown = {"deg/h": "°/h", "arcsec": "″", "ug": "µg"}
    for ax, (unit, names) in zip(axes, groups.items(), strict=True):
        for n in names:
            y = np.asarray(sweep[n], float)
            y[~np.isfinite(y)] = np.nan
            line, = ax.semilogy(lats, y, marker=".", label=_symbol(n))
            if paper and paper.get(n) is not None:
                ax.axhline(paper[n], color=line.get_color(), ls=":", lw=0.8)
        ax.set_xlabel("latitude [°]")
        ax.set_ylabel(f"largest value alone [{shown.get(unit, unit)}]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"Single-term limits for {target_nmi:g} nmile in {days:g} days (Eq. 12/14; dotted: paper)",
                 fontsize=10)
    return _save(fig, path)


def percentile_bands(path: os.PathLike[str] | str, t: ArrayLike, stats: Mapping[str, Any], title: str,
                     covariance: Mapping[str, Any] | None = None) -> str:
    """Monte Carlo radial error: median, 95 % band, RMS, mean; optional covariance 1-sigma envelope."""
    h = np.asarray(t) / units.HOUR
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    a1.fill_between(h, stats["radial_p05"], stats["radial_p95"], alpha=0.25, label="radial 5-95 %")
    a1.fill_between(h, stats["radial_p25"], stats["radial_p75"], alpha=0.35, label="radial 25-75 %")
    a1.plot(h, stats["radial_p50"], lw=1.2, label="radial 50 % (median)")
    a1.plot(h, stats["radial_rms"], "--", lw=1, label="radial RMS")
    if covariance is not None:
        a1.plot(h, covariance["radial_rms"], "k:", lw=1.2, label="covariance radial RMS")
    a1.set_ylabel("radial error [nmile]")
    a1.legend(fontsize=7, loc="upper left")
    a1.set_title(title)
    for key, lab in (("lat", "latitude"), ("lon", "east")):
        a2.plot(h, stats[f"{key}_std"], lw=1, label=f"MC 1-sigma {lab}")
        a2.plot(h, stats[f"{key}_mean"], lw=0.8, alpha=0.6, label=f"MC mean {lab}")
        if covariance is not None:
            a2.plot(h, covariance[f"{key}_sigma"], ":", lw=1.3, label=f"covariance 1-sigma {lab}")
    a2.set_ylabel("latitude / east error [nmile]")
    a2.set_xlabel("time [h]")
    a2.legend(fontsize=7, loc="upper left", ncol=2)
    for ax in (a1, a2):
        ax.grid(True, alpha=0.3)
    return _save(fig, path)


def covariance_envelope(path: os.PathLike[str] | str, t: ArrayLike, cov: Mapping[str, Any], title: str) -> str:
    h = np.asarray(t) / units.HOUR
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(h, cov["lat_sigma"], label="1-sigma latitude")
    ax.plot(h, cov["lon_sigma"], label="1-sigma east")
    ax.plot(h, cov["radial_rms"], "--", label="radial RMS")
    ax.set_xlabel("time [h]")
    ax.set_ylabel("1σ error [nmile]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def attribution_stack(path: os.PathLike[str] | str, t: ArrayLike, parts: Mapping[str, Any], full: Any,
                      residual: Any, title: str) -> str:
    """Signed contributions stacked (positive up, negative down) for latitude and east, full run on top."""
    h = np.asarray(t) / units.HOUR
    names = list(parts)
    colors = plt.cm.tab20(np.linspace(0, 1, max(len(names), 2)))
    fig, axes = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for ax, k, lab in ((axes[0], 0, "latitude"), (axes[1], 1, "east")):
        pos_base = np.zeros_like(h)
        neg_base = np.zeros_like(h)
        for c, n in zip(colors, names, strict=False):
            y = np.asarray(parts[n][k])
            pos = np.clip(y, 0, None)
            neg = np.clip(y, None, 0)
            ax.fill_between(h, pos_base, pos_base + pos, color=c, lw=0, label=_symbol(n))
            ax.fill_between(h, neg_base, neg_base + neg, color=c, lw=0)
            pos_base += pos
            neg_base += neg
        ax.plot(h, full[k], "k", lw=1, label="full run")
        ax.plot(h, residual[k], "r:", lw=1, label="residual")
        ax.set_ylabel(f"{lab} error [nmile]")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7, ncol=3, loc="upper left")
    axes[0].set_title(title)
    axes[1].set_xlabel("time [h]")
    return _save(fig, path)


def attribution_shares(path: os.PathLike[str] | str, rows: Sequence[Mapping[str, Any]], title: str) -> str:
    names = [_symbol(r["source"]) for r in rows]
    share = [100 * r["share_of_ms_radial"] for r in rows]
    fig, ax = plt.subplots(figsize=(8, 0.35 * len(rows) + 1.5))
    ax.barh(names[::-1], share[::-1])
    ax.set_xlabel("share of the mean-square radial error [%]")
    ax.set_title(title)
    ax.grid(True, axis="x", alpha=0.3)
    return _save(fig, path)


def physics_requirements(path: os.PathLike[str] | str, rows: Sequence[Mapping[str, Any]], title: str) -> str:
    """Bar chart (log) of the physics-level requirements: each parameter's allowed change."""
    fig, ax = plt.subplots(figsize=(8, 0.45 * len(rows) + 1.5))
    labels = [f"{r['parameter']} <- {r['limited_by']}" for r in rows]
    vals = [r["requirement_alone"] for r in rows]
    alloc = [r["requirement_allocated"] for r in rows]
    y = np.arange(len(rows))
    ax.barh(y + 0.2, vals, 0.4, label="alone")
    ax.barh(y - 0.2, alloc, 0.4, label="allocated (RSS share)")
    ax.set_yticks(y, [f"{lab} [{r['unit']}]" for lab, r in zip(labels, rows, strict=True)], fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("allowed change (stability)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, axis="x", which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)
