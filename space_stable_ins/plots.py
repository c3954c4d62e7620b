"""PNG plots of position-error time histories (matplotlib, Agg backend)."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from .core import units  # noqa: E402


def error_axes(ax_lat, ax_lon, t, lat, lon, label, style="-", **kw):
    h = t / units.HOUR
    ax_lat.plot(h, lat, style, label=label, **kw)
    ax_lon.plot(h, lon, style, label=label, **kw)


def finish_error_axes(ax_lat, ax_lon, title=None):
    ax_lat.set_ylabel("latitude error [nmile]")
    ax_lon.set_ylabel("longitude (east) error [nmile]")
    ax_lon.set_xlabel("time [h]")
    for ax in (ax_lat, ax_lon):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    if title:
        ax_lat.set_title(title)


def plot_errors(path, t, lat, lon, analytic=None, title=None, label="simulation"):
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
