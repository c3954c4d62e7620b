"""Navigation of one run against another's (or a batch result's): :func:`assert_nav_matches`."""

from __future__ import annotations

from typing import Any

import numpy as np

from .arrays import TopicData
from .graphs import GraphRun


def _positions(x: Any) -> tuple:
    """(t s, lat rad, lon rad, h m) from a GraphRun, a TopicData of fixes or a core BatchResult."""
    if isinstance(x, GraphRun):
        x = x.nav
    if isinstance(x, TopicData):
        return x.t, np.radians(x["latitude"]), np.radians(x["longitude"]), x["altitude"]
    if hasattr(x, "nav_llh") and hasattr(x, "t"):           # core.batch.BatchResult
        return x.t, x.nav_llh[:, 0], x.nav_llh[:, 1], x.nav_llh[:, 2]
    raise TypeError(f"cannot compare positions of {type(x).__name__}")


def assert_nav_matches(result: Any, reference: Any, tol_nmi: float) -> float:
    """The navigation fixes of ``result`` equal ``reference``'s (a GraphRun, fixes or a BatchResult)
    within ``tol_nmi`` at every common time; the message names the first time beyond the tolerance and
    the size and time of the largest difference."""
    from ..core import units
    from ..core.batch import position_errors_m
    ta, La, la, ha = _positions(result)
    tb, Lb, lb, hb = _positions(reference)
    common, i, j = np.intersect1d(np.round(ta, 6), np.round(tb, 6), return_indices=True)
    if not len(common):
        raise AssertionError(f"no common time stamps: result {ta[:1]}..{ta[-1:]} s, reference "
                             f"{tb[:1]}..{tb[-1:]} s")
    north, east, _ = position_errors_m((La[i], la[i], ha[i]), (Lb[j], lb[j], hb[j]))
    d = units.to_nmile(np.hypot(north, east))
    worst = int(np.argmax(d))
    if d[worst] > tol_nmi:
        first = int(np.flatnonzero(d > tol_nmi)[0])
        raise AssertionError(
            f"navigation differs from the reference by more than {tol_nmi:g} nmile: first at t = "
            f"{common[first]:.3f} s ({d[first]:.3g} nmile), largest {d[worst]:.3g} nmile at t = "
            f"{common[worst]:.3f} s (north {north[worst]:.4g} m, east {east[worst]:.4g} m) over {len(common)} fixes")
    return float(d[worst])
