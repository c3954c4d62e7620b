"""``ssins report``: one self-contained HTML page for a run, a comparison or a study (tables, embedded PNGs).

Inputs:
* a study JSON (any JSON with a "kind" key): budget, physics, montecarlo,
  covariance, attribution, bandwidth and ``ssins compare --json`` (kind
  "compare") each get their page (report/pages.py); any other kind the
  generic page (scalars, flat sub-mappings, the "rows" table, the "tables"
  mapping {name: rows}); "plots" is a list of PNG paths (relative to the
  JSON's directory or the current directory);
* the output directory of ``ssins run`` (its *_errors.csv and PNGs).
Images are embedded as base64 data URIs; the page loads nothing.
"""

import json
from pathlib import Path

import numpy as np

from . import pages
from .page import PNG_SIGNATURE, Page, ReportError, render

__all__ = ["PNG_SIGNATURE", "ReportError", "load", "render", "write_report"]


def _resolve(path, base):
    p = Path(path)
    for cand in ([p] if p.is_absolute() else [base / p, Path.cwd() / p]):
        if cand.exists():
            return cand
    raise ReportError(f"plot {path!r} not found (looked relative to {base} and the current directory)")


def from_json(path: str | Path) -> Page:
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise ReportError(f"cannot read {path}: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ReportError(f"{path} is not valid JSON: {exc}") from None
    if not isinstance(doc, dict) or "kind" not in doc:
        raise ReportError(f"{path}: not a study or comparison (no top-level 'kind' key)")
    plots = doc.get("plots") or []
    if not isinstance(plots, list) or not all(isinstance(p, str) for p in plots):
        raise ReportError(f"{path}: 'plots' must be a list of PNG paths")
    images = [_resolve(p, path.parent) for p in plots]
    kind = str(doc["kind"])
    build = pages.BUILDERS.get(kind, pages.generic)
    try:
        if "rows" in doc:
            pages.check_rows(doc["rows"], "'rows'")
        return build(doc, str(path), images)
    except ReportError as exc:
        raise ReportError(f"{path}: {exc}") from None
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        raise ReportError(f"{path}: not a readable {kind} study ({type(exc).__name__}: {exc})") from None


def from_run_dir(path: str | Path) -> Page:
    """The output directory of ``ssins run``: summary per *_errors.csv, every PNG."""
    from ..core.batch import hours_per_nmile
    path = Path(path)
    csvs = sorted(path.glob("*_errors.csv"))
    if not csvs:
        raise ReportError(f"{path}: no *_errors.csv of `ssins run` in this directory")
    rows = []
    for csv in csvs:
        try:
            data = np.loadtxt(csv, delimiter=",", skiprows=1, ndmin=2)
        except (ValueError, OSError) as exc:
            raise ReportError(f"{csv}: not a `ssins run` error table: {exc}") from None
        if data.shape[1] < 3 or len(data) == 0 or not np.all(np.isfinite(data)):
            raise ReportError(f"{csv}: expected finite columns t_s, lat_err_nmi, east_err_nmi, ...")
        hours = data[:, 0] / 3600.0
        radial = np.hypot(data[:, 1], data[:, 2])
        rows.append({"run": csv.name[:-len("_errors.csv")], "duration_h": float(hours[-1]),
                     "max_lat_nmi": float(np.max(np.abs(data[:, 1]))),
                     "max_east_nmi": float(np.max(np.abs(data[:, 2]))),
                     "max_radial_nmi": float(np.max(radial)), "final_radial_nmi": float(radial[-1]),
                     "hours_per_nmile": float(hours_per_nmile(hours, radial))})
    return pages.run_dir(rows, str(path), sorted(path.glob("*.png")))


def load(path: str | Path) -> Page:
    """The :class:`page.Page` of a study JSON or a run directory."""
    path = Path(path)
    if path.is_dir():
        return from_run_dir(path)
    if not path.exists():
        raise ReportError(f"{path}: no such study JSON or run directory")
    return from_json(path)


def write_report(src: str | Path, out: str | Path | None = None) -> tuple[Path, Page]:
    """Render ``src`` (study JSON or run directory) to ``out`` (default: next to it, .html); returns (path, page)."""
    page = load(src)
    src = Path(src)
    out = Path(out) if out else (src / "report.html" if src.is_dir() else src.with_suffix(".html"))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render(page), encoding="utf-8")
    return out, page
