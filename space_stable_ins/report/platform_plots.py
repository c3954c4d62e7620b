"""PNG plots of the bandwidth study (studies/bandwidth.py): Bode plots, isolation vs bandwidth, error growth."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from ..core import servo, units

if TYPE_CHECKING:
    from ..studies.bandwidth import Row, StudyResult


def plot_bode(path: str | Path, loops: list[tuple[str, servo.SampledLoop]],
              reference: tuple[str, servo.SampledLoop] | None = None,
              computation_delay_samples: int = 1) -> str:
    """|L| and phase of each designed loop, rate mode left, angle mode right, coloured by the sensor's
    bandwidth; a dot at each gain crossover; ``reference``: (label, SampledLoop) drawn dashed (rate mode)."""
    fig, axes = plt.subplots(2, 2, figsize=(13, 7.5), sharex=True, sharey="row")
    groups: dict[str, list[tuple[str, Any]]] = {"rate": [], "angle": []}
    for label, loop in loops:
        groups["angle" if loop.angle else "rate"].append((label, loop))
    for col, (mode, items) in enumerate(groups.items()):
        am, ap = axes[0, col], axes[1, col]
        colors = plt.cm.viridis(np.linspace(0.0, 0.9, max(len(items), 1)))
        extra = [(reference, "k")] if reference is not None and mode == "rate" else []
        for (label, loop), color in list(zip(items, colors, strict=False)) + extra:
            f = servo.frequency_grid(loop.design, loop.dt, 3000)
            f = f[f >= 1e-2]
            h = loop.response(f)
            style = "--" if (label, loop) == reference else "-"
            am.loglog(f, np.abs(h), style, lw=1.1, color=color, label=label.replace(f"{mode} ", ""))
            ph = _phase(loop, f)
            ap.semilogx(f, ph, style, lw=1.1, color=color)
            i = np.nonzero(np.diff(np.sign(np.log(np.abs(h)))) != 0)[0]
            if len(i) and style == "-":
                am.plot(f[i[0]], 1.0, "o", color=color, ms=4)
                ap.plot(f[i[0]], ph[i[0]], "o", color=color, ms=4)
        am.axhline(1.0, color="k", lw=0.6)
        ap.axhline(-180.0, color="k", lw=0.6)
        am.set_ylim(1e-3, 1e4)
        ap.set_ylim(-540, 0)
        am.set_title(f"{mode} mode")
        ap.set_xlabel("frequency [Hz]")
        if items:
            am.legend(fontsize=7, loc="lower left", title="sensor bandwidth (loop)", title_fontsize=7)
        else:
            am.text(0.5, 0.5, f"no {mode}-mode rows", transform=am.transAxes, ha="center")
        for ax in (am, ap):
            ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].set_ylabel("|L| (open-loop gain)")
    axes[1, 0].set_ylabel("phase of L [deg]")
    fig.suptitle("open loop L of one stable-element axis: zero-order hold + "
                 f"{computation_delay_samples} sample(s) of computation delay (dots: gain crossover)", fontsize=11)
    return _save(fig, path)


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def _phase(loop, f):
    """Phase unwrapped from 1e-4 Hz (where the integrators fix its branch), on the grid f."""
    lo = np.geomspace(1e-4, f[0], 200)
    ph = servo.unwrapped_phase(loop.response(np.concatenate([lo, f[1:]])))
    return ph[len(lo) - 1:]


def plot_isolation(path: str | Path, rows: list[Row]) -> str:
    """Isolation error (rms, max) against the comagnetometer bandwidth, per mode."""
    fig, ax = plt.subplots(figsize=(8, 5))
    for mode, marker in (("rate", "o"), ("angle", "s")):
        rs = [r for r in rows if r.mode == mode and math.isfinite(r.isolation_rms_arcsec)]
        if not rs:
            continue
        bw = [r.bandwidth_hz for r in rs]
        line, = ax.loglog(bw, [r.isolation_rms_arcsec for r in rs], marker + "-", label=f"{mode} mode, rms")
        ax.loglog(bw, [r.isolation_max_arcsec for r in rs], marker + "--", color=line.get_color(),
                  label=f"{mode} mode, max")
        for r in rows:
            if r.mode == mode and not math.isfinite(r.isolation_rms_arcsec):
                ax.axvline(r.bandwidth_hz, color=line.get_color(), ls=":", lw=1)
    ax.axvline(10.0, color="gray", lw=0.8)
    ax.text(10.0, ax.get_ylim()[0], " prototype 10 Hz", fontsize=7, va="bottom")
    ax.axvline(100.0, color="gray", lw=0.8)
    ax.text(100.0, ax.get_ylim()[0], " >100 Hz", fontsize=7, va="bottom")
    ax.set_xlabel("comagnetometer bandwidth [Hz]")
    ax.set_ylabel("stable-element residual [arcsec]")
    ax.set_title("platform isolation error under the sea state (dotted: diverged / no design)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_error_growth(path: str | Path, rows: list[Row], hours: float) -> str:
    """Attitude knowledge error from the read-out noise vs time (window), extended as D sqrt(t); navigation."""
    fig, (ak, an) = plt.subplots(2, 1, figsize=(10, 8))
    bws = sorted({r.bandwidth_hz for r in rows})
    colors = dict(zip(bws, plt.cm.viridis(np.linspace(0.0, 0.9, max(len(bws), 1))), strict=False))
    for r in rows:
        k = r.series.get("knowledge")
        if not k:
            continue
        t, x, D = k
        keep = t > 0
        color, style = colors[r.bandwidth_hz], "-" if r.mode == "rate" else "--"
        label = f"{r.mode} {r.bandwidth_hz:g} Hz"
        ak.loglog(t[keep] / units.HOUR, x[keep] / units.ARCSEC, style, lw=1, color=color, label=label)
        if math.isfinite(D) and D > 0:
            tt = np.geomspace(t[keep][0], hours * units.HOUR, 50)
            ak.loglog(tt / units.HOUR, D * np.sqrt(tt) / units.ARCSEC, ":", color=color, lw=1)
        nav = r.series.get("nav")
        if nav:
            an.plot(nav[0] / units.HOUR, nav[1], style, lw=1, color=color, label=label)
    ak.set_xlabel("time [h]")
    ak.set_ylabel("|knowledge error| from read-out noise [arcsec]")
    ak.set_title("platform attitude error accumulation (solid: rate mode, dashed: angle mode, dotted: D sqrt(t))")
    an.set_xlabel("time [h]")
    an.set_ylabel("radial position error [nmile]")
    an.set_title("navigation error from the platform's effective drift and random walk")
    for ax in (ak, an):
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6, ncol=2)
    return _save(fig, path)


def write_study_plots(result: StudyResult, out_dir: str | Path) -> list[str]:
    """bode.png, isolation.png, error_growth.png of a bandwidth-study result into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ref = None
    if any(bw == 10.0 for bw, _ in result.reference_rows) and result.loops:
        from ..core import platform
        # reference_rows is empty when reference_config is None (studies.bandwidth.reference_loop)
        cfg = platform.replace_sensor(result.reference_config, bandwidth_hz=10.0)  # type: ignore[arg-type]
        ref = (f"10 Hz sensor with the {result.options.reference_hz:g}-Hz loop ({result.reference_loop_hz:.3g} Hz)",
               servo.SampledLoop(cfg.plant.inertia[0], cfg.plant.viscous_friction, cfg.sensor, cfg.servo, cfg.dt,
                                 result.options.computation_delay_samples))
    d = result.options.computation_delay_samples
    return [plot_bode(out / "bode.png", result.loops, ref, d), plot_isolation(out / "isolation.png", result.rows),
            plot_error_growth(out / "error_growth.png", result.rows, result.options.hours)]
