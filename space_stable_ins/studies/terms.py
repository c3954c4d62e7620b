"""The error terms of the budget: names (as in ``reproduce table2``), users' units, scenario mapping.

One place that knows how a term value in users' units becomes a scenario
``errors:`` mapping and an Eq. (12)/(14) response.  Gyro terms drift without
bound (Eq. 14); accelerometer biases and the initial attitude give bounded
errors (Eq. 12).
"""

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..core import analytic, errors, units


@dataclass(frozen=True)
class Term:
    name: str
    symbol: str
    unit: str            # users' unit
    si: float            # SI value of one users' unit
    section: str         # errors mapping section: gyro | accel | (top level)
    key: str
    index: object        # axis index 0..2, or misalignment key
    paper: float | None = None  # the paper's stated requirement / Sect. 5.1 magnitude, users' units


TERMS = {t.name: t for t in (
    Term("eps_x", "ε_x", "deg/h", units.DEG_PER_HOUR, "gyro", "bias_deg_h", 0, 1e-4),
    Term("eps_y", "ε_y", "deg/h", units.DEG_PER_HOUR, "gyro", "bias_deg_h", 1, 1e-4),
    Term("eps_z", "ε_z", "deg/h", units.DEG_PER_HOUR, "gyro", "bias_deg_h", 2, 1e-4),
    Term("alpha_xz", "α_xz", "arcsec", units.ARCSEC, "gyro", "misalignment_arcsec", "xz", 2.0),
    Term("alpha_yz", "α_yz", "arcsec", units.ARCSEC, "gyro", "misalignment_arcsec", "yz", 2.0),
    Term("dS_z", "δS_z", "ppm", units.PPM, "gyro", "scale_factor_ppm", 2, 1.0),
    Term("acc_x", "∇_x", "ug", units.MICRO_G, "accel", "bias_ug", 0, 1.0),
    Term("acc_y", "∇_y", "ug", units.MICRO_G, "accel", "bias_ug", 1, 1.0),
    Term("acc_z", "∇_z", "ug", units.MICRO_G, "accel", "bias_ug", 2, 1.0),
    Term("psi_x", "φ_x0", "arcsec", units.ARCSEC, "", "initial_attitude_arcsec", 0, None),
    Term("psi_y", "φ_y0", "arcsec", units.ARCSEC, "", "initial_attitude_arcsec", 1, None),
    Term("psi_z", "φ_z0", "arcsec", units.ARCSEC, "", "initial_attitude_arcsec", 2, None),
)}
GYRO_TERMS = ("eps_x", "eps_y", "eps_z", "alpha_xz", "alpha_yz", "dS_z")
ACCEL_TERMS = ("acc_x", "acc_y", "acc_z")
ATTITUDE_TERMS = ("psi_x", "psi_y", "psi_z")
# The paper's combined requirement set (Sect. 5.1 / 6): its per-term magnitudes together.
PAPER_SET = GYRO_TERMS + ACCEL_TERMS


def errors_mapping(values: dict[str, float], input_model: str = "paper") -> dict:
    """Scenario ``errors:`` mapping (users' units) with the given {term: value}; other terms zero."""
    out: dict[str, Any] = {"input_model": input_model, "gyro": {}, "accel": {}}
    for name, value in values.items():
        term = TERMS[name]
        target = out if term.section == "" else out[term.section]
        if isinstance(term.index, str):
            target.setdefault(term.key, {})[term.index] = float(value)
        else:
            vec = target.setdefault(term.key, [0.0, 0.0, 0.0])
            vec[term.index] = float(value)
    return out


def scenario_values(raw_errors: dict | None) -> dict[str, float]:
    """{term: value in users' units} of the terms present in a scenario ``errors:`` mapping."""
    model = errors.from_config(raw_errors)
    si = {"eps_x": model.gyro.bias[0], "eps_y": model.gyro.bias[1], "eps_z": model.gyro.bias[2],
          "alpha_xz": model.gyro.misalignment[0, 2], "alpha_yz": model.gyro.misalignment[1, 2],
          "dS_z": model.gyro.scale_factor[2], "acc_x": model.accel.bias[0], "acc_y": model.accel.bias[1],
          "acc_z": model.accel.bias[2], "psi_x": model.psi0[0], "psi_y": model.psi0[1], "psi_z": model.psi0[2]}
    return {k: float(v) / TERMS[k].si for k, v in si.items()}


def unit_response(name: str, t: np.ndarray, L: float, h: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (12)/(14) latitude and east error (nmile) of one users' unit of term ``name`` at times t (s)."""
    model = errors.from_config(errors_mapping({name: 1.0}))
    dL, dE = analytic.position_error(t, L, psi0=model.psi0, d_omega=model.paper_drift(), d_f=model.accel.bias)
    return analytic.to_nmile(dL, dE, L, h)


def response_matrix(names: Iterable[str], t: np.ndarray, L: float, h: float = 0.0) -> np.ndarray:
    """(n_terms, 2, n_t) stack of :func:`unit_response` (lat, east)."""
    return np.array([np.stack(unit_response(n, t, L, h)) for n in names])
