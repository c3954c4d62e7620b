"""Comagnetometer physics -> error terms: Eq. (3) -> Eq. (4), and the stability the navigation target demands.

Steady state of the electron Bloch equation of a K-Rb-21Ne comagnetometer with
the pump along z and probes along x, y (Sect. 2.2).  The rotation enters as
the effective field -Omega/gamma, gamma = gamma_e gamma_n / (gamma_e - Q gamma_n);
the light shifts L act on the electrons only; b_z = dB_z + L_z is the residual
longitudinal field off the compensation point.  With D = R^2 + (gamma_e b_z)^2:

    P_x = (gamma_e P_z R / D) [-Omega_y/gamma - (gamma_e b_z / (gamma R)) Omega_x + (gamma_e b_z / R) L_x + L_y]
    P_y = (gamma_e P_z R / D) [ Omega_x/gamma - (gamma_e b_z / (gamma R)) Omega_y - L_x + (gamma_e b_z / R) L_y]

(our derivation: dP/dt = gamma_e b x P + R (P0 - P) in steady state; it
reproduces every term of the printed Eq. 3 up to the corrections below).

Corrections to the printed Eq. (3)/(4) (units, limits, consistency):
1. D_s = R^2 + gamma_e^2 (dB_z + L_z)^2: printed with gamma_e, not squared
   (R^2 is s^-2, gamma_e b^2 is T/s).
2. Eq. 3, light-shift terms: (dB_z + L_z) gamma_e L_x / R and L_y; printed
   without the 1/R, i.e. in T/s while the rotation terms are in T.
3. alpha_yx = -gamma_e^2 P_z (dB_z + L_z) / (gamma D), equal to alpha_xy;
   printed with an extra factor R (then dimensionless while S is in s).
4. eps_x = (gamma_e P_z / D)(-R L_x + gamma_e b_z L_y): printed with a
   denominator "2" instead of D_s and the second term without L_y.
5. eps_y = (gamma_e P_z / D)(gamma_e b_z L_x + R L_y): printed with an extra R
   in the first term and b_z in place of R in the second.
6. Eq. (1) (the b_z = L = 0 limit) has P_x^e where P_z^e belongs and the
   opposite sign of the Omega_y term; with gamma -> gamma_n (Q gamma_n << gamma_e,
   0.1 %) Eq. 3 reduces to it otherwise.

Rate-equivalent terms (what the navigation sees): bias eps/S = gamma (-L_x +
gamma_e b_z L_y / R) and -gamma (L_y + gamma_e b_z L_x / R); cross-coupling
alpha/S = -/+ gamma_e b_z / R; scale factor S = gamma_e P_z R / (gamma D).
Only eps_x, eps_y (polar-axis gyro) and eps_z, dS_z (equator gyro, the same
formulas about its own pump axis x_p) enter Eq. (14); alpha_xy, alpha_yx act
on Omega_x, Omega_y of the Earth rate, which is zero in the p-frame (Eq. 13),
and alpha_xz, alpha_yz are beam geometry, not Eq. (4).
"""

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq

from ..core import units

HBAR = 1.054571817e-34          # J s (CODATA 2018)
MU_N = 5.0507837461e-27         # J/T, nuclear magneton (CODATA 2018)
GAMMA_E = 1.76085963023e11      # rad/(s T), electron gyromagnetic ratio magnitude (CODATA 2018)
MU_NE21 = 0.661797              # |mu| of 21Ne in nuclear magnetons (Stone 2005), I = 3/2
GAMMA_NE21 = MU_NE21 * MU_N / (1.5 * HBAR)   # rad/(s T) = 2.113e7 (|gamma|/2pi = 3.363 MHz/T)
FEMTOTESLA = 1e-15
PICOTESLA = 1e-12


def slowing_down_rb85(P: float) -> float:
    """Electron slowing-down factor Q of 85Rb (I = 5/2) at electron polarization P (Savukov & Romalis 2005)."""
    P2 = P * P
    return (38.0 + 52.0 * P2 + 6.0 * P2 * P2) / (3.0 + 10.0 * P2 + 3.0 * P2 * P2)


@dataclass(frozen=True)
class CellParams:
    """Operating point of one dual-axis comagnetometer, SI units (T, s^-1).

    Constants: gamma_e, gamma_n (21Ne) from CODATA 2018 / Stone 2005.  Operating
    point (assumed, representative; override with --param): P_z = 1/2 (maximum
    signal, R_p = R_rel), R_tot, pump light shift L_pump compensated by dB_z
    (b_z = 0), static transverse light shift from a pump misalignment
    theta_pump.  Q follows from P_z (85Rb, the probed species).
    """

    gamma_e: float = GAMMA_E
    gamma_n: float = GAMMA_NE21
    P_z: float = 0.5
    R_tot: float = 1000.0            # s^-1, total electron relaxation rate at the operating point
    L_pump: float = 1e-9             # T, pump light shift along z (compensated: dB_z = -L_pump)
    theta_pump: float = 1e-4         # rad, pump-beam misalignment -> transverse light shift L_pump * theta
    Q: float | None = None           # slowing-down factor; None: of P_z (slowing_down_rb85)

    def __post_init__(self) -> None:
        if self.Q is None:
            object.__setattr__(self, "Q", slowing_down_rb85(self.P_z))

    @property
    def gamma(self) -> float:
        assert self.Q is not None                           # set by __post_init__
        return self.gamma_e * self.gamma_n / (self.gamma_e - self.Q * self.gamma_n)

    @property
    def R_p(self) -> float:
        return self.P_z * self.R_tot

    @property
    def R_rel(self) -> float:
        return (1.0 - self.P_z) * self.R_tot


PARAM_NAMES = ("gamma_e", "gamma_n", "P_z", "R_tot", "L_pump", "theta_pump", "Q")


def parse_overrides(items: Iterable[str]) -> CellParams:
    """['R_tot=2000', ...] -> CellParams; ValueError naming a bad item."""
    kw = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or name not in PARAM_NAMES:
            raise ValueError(f"--param {item!r}: expected NAME=VALUE with NAME one of {', '.join(PARAM_NAMES)}")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"--param {item!r}: {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"--param {item!r}: must be finite")
        kw[name] = v
    p = CellParams(**kw)
    if not 0.0 < p.P_z < 1.0 or p.R_tot <= 0 or p.gamma_e <= 0 or p.gamma_n <= 0:
        raise ValueError("--param: need 0 < P_z < 1 and R_tot, gamma_e, gamma_n > 0")
    return p


def eq3(p: CellParams, Omega_x: float, Omega_y: float, dB_z: float, L_x: float, L_y: float, L_z: float,
        P_z: float | None = None, R: float | None = None) -> tuple[float, float]:
    """Corrected Eq. (3): transverse electron polarization (P_x, P_y)."""
    P_z = p.P_z if P_z is None else P_z
    R = p.R_tot if R is None else R
    ge, g = p.gamma_e, p.gamma
    b = dB_z + L_z
    D = R * R + (ge * b) ** 2
    k = ge * P_z * R / D
    Px = k * (-Omega_y / g - ge * b / (g * R) * Omega_x + ge * b / R * L_x + L_y)
    Py = k * (Omega_x / g - ge * b / (g * R) * Omega_y - L_x + ge * b / R * L_y)
    return Px, Py


def eq4(p: CellParams, dB_z: float, L_x: float, L_y: float, L_z: float, P_z: float | None = None,
        R: float | None = None) -> dict[str, float]:
    """Eq. (4): P_x = S_y Omega_y + alpha_yx Omega_x + eps_y, P_y = S_x Omega_x + alpha_xy Omega_y + eps_x."""
    P_z = p.P_z if P_z is None else P_z
    R = p.R_tot if R is None else R
    ge, g = p.gamma_e, p.gamma
    b = dB_z + L_z
    D = R * R + (ge * b) ** 2
    S_x = ge * P_z * R / (g * D)
    alpha = -ge ** 2 * P_z * b / (g * D)
    return {"S_x": S_x, "S_y": -S_x, "alpha_xy": alpha, "alpha_yx": alpha,
            "eps_x": ge * P_z / D * (-R * L_x + ge * b * L_y),
            "eps_y": ge * P_z / D * (ge * b * L_x + R * L_y)}


def nav_terms(p: CellParams, d_dB: float = 0.0, d_Lx: float = 0.0, d_Ly: float = 0.0,
              pump: float = 0.0) -> dict[str, float]:
    """Rate-equivalent terms at the operating point perturbed by dB_z, light shifts and a relative pump change.

    Pump power (1 + pump) scales R_p, the pump light shift L_pump and its
    transverse part L_pump theta_pump (on x and y).  Returns bias_x, bias_y
    (rad/s), relative scale factor S/S0 - 1, cross-coupling angle (rad).
    """
    scale = 1.0 + pump
    R_p = p.R_p * scale
    R = R_p + p.R_rel
    P_z = R_p / R
    L_z = p.L_pump * scale
    L_t = p.L_pump * p.theta_pump * scale
    dB_z = -p.L_pump + d_dB                  # compensated at the operating point
    c = eq4(p, dB_z, L_t + d_Lx, L_t + d_Ly, L_z, P_z=P_z, R=R)
    c0 = eq4(p, -p.L_pump, p.L_pump * p.theta_pump, p.L_pump * p.theta_pump, p.L_pump)
    return {"bias_x": c["eps_x"] / c["S_x"], "bias_y": c["eps_y"] / c["S_y"],
            "scale_factor": c["S_x"] / c0["S_x"] - 1.0, "cross_coupling": c["alpha_xy"] / c["S_x"]}


# Drivers: (name, unit, SI per unit, nav_terms keyword)
DRIVERS = (("dB_z", "pT", PICOTESLA, "d_dB"), ("L_x", "fT", FEMTOTESLA, "d_Lx"),
           ("L_y", "fT", FEMTOTESLA, "d_Ly"), ("pump_power", "%", 0.01, "pump"))
# navigation term -> (which gyro, which rate-equivalent quantity, SI per users' unit)
NAV_MAP = {"eps_x": ("polar", "bias_x", units.DEG_PER_HOUR), "eps_y": ("polar", "bias_y", units.DEG_PER_HOUR),
           "eps_z": ("equator", "bias_x", units.DEG_PER_HOUR), "dS_z": ("equator", "scale_factor", units.PPM)}


def allowed_change(p: CellParams, driver_kw: str, quantity: str, limit_si: float, max_si: float = 1.0) -> float:
    """Smallest |change| of a driver (SI / relative) that moves ``quantity`` by ``limit_si``; inf if none."""
    base = nav_terms(p)[quantity]

    def excess(x):
        return max(abs(nav_terms(p, **{driver_kw: s * x})[quantity] - base) for s in (1.0, -1.0)) - limit_si

    x = 1e-30
    while excess(x) < 0:
        x *= 4.0
        if x > max_si:
            return math.inf
    return brentq(excess, x / 4.0, x, rtol=1e-10, xtol=1e-40)


def run_physics(budget_result: dict, params: CellParams | None = None) -> dict:
    """Physics-level requirements for the navigation limits of a budget result (kind "physics")."""
    p = params or CellParams()
    alone = budget_result["single_term_limits"]
    allocated = budget_result["allocation"]["rss"]["values"]
    pairs = []
    for dname, dunit, dsi, dkw in DRIVERS:
        for term, (gyro, quantity, tsi) in NAV_MAP.items():
            max_si = 0.5 if dkw == "pump" else 1e-3
            req_alone = allowed_change(p, dkw, quantity, alone[term] * tsi, max_si)
            req_alloc = allowed_change(p, dkw, quantity, allocated[term] * tsi, max_si)
            pairs.append({"parameter": dname, "unit": dunit, "gyro": gyro, "nav_term": term,
                          "nav_limit_alone": alone[term], "nav_limit_allocated": allocated[term],
                          "requirement_alone": req_alone / dsi, "requirement_allocated": req_alloc / dsi})
    rows = []
    for dname, dunit, _, _ in DRIVERS:
        cand = [r for r in pairs if r["parameter"] == dname]
        best = min(cand, key=lambda r: r["requirement_allocated"])
        rows.append({"parameter": dname, "unit": dunit, "limited_by": best["nav_term"],
                     "requirement_alone": min(r["requirement_alone"] for r in cand),
                     "requirement_allocated": best["requirement_allocated"]})
    c0 = eq4(p, -p.L_pump, p.L_pump * p.theta_pump, p.L_pump * p.theta_pump, p.L_pump)
    return {"kind": "physics", "target_nmi": budget_result["target_nmi"], "days": budget_result["days"],
            "latitude_deg": budget_result["latitude_deg"],
            "params": {k: getattr(p, k) for k in PARAM_NAMES} | {"gamma": p.gamma},
            "operating_point": {"S_x_s": c0["S_x"], "bias_light_shift_equivalent_deg_h_per_fT":
                                units.to_deg_per_hour(p.gamma * FEMTOTESLA)},
            "rows": rows, "tables": {"all_pairs": pairs}, "plots": []}


def format_table(res: dict) -> str:
    lines = [f"Physics-level requirements for {res['target_nmi']:g} nmile in {res['days']:g} days "
             f"(corrected Eq. 3/4; gamma = {res['params']['gamma']:.4e} rad/s/T, R_tot = "
             f"{res['params']['R_tot']:g} 1/s, P_z = {res['params']['P_z']:g}):",
             f"{'parameter':11s} {'unit':4s} {'limited by':10s} {'alone':>11s} {'allocated':>11s}"]
    for r in res["rows"]:
        lines.append(f"{r['parameter']:11s} {r['unit']:4s} {r['limited_by']:10s} "
                     f"{r['requirement_alone']:11.4g} {r['requirement_allocated']:11.4g}")
    per_fT = res["operating_point"]["bias_light_shift_equivalent_deg_h_per_fT"]
    lines.append(f"(1 fT of uncompensated light shift = {per_fT:.3g} deg/h of bias; 'allocated' uses the RSS "
                 f"allocation of the budget)")
    return "\n".join(lines)


def eq3_matches_eq4(p: CellParams, rng: np.random.Generator | None = None, n: int = 20) -> float:
    """Max relative mismatch between Eq. 3 and its Eq. 4 linear form over random inputs (consistency check)."""
    rng = rng or np.random.default_rng(0)
    worst = 0.0
    for _ in range(n):
        Ox, Oy = rng.normal(0, 1e-5, 2)
        dB, Lx, Ly, Lz = rng.normal(0, 1e-12, 4)
        Px, Py = eq3(p, Ox, Oy, dB, Lx, Ly, Lz)
        c = eq4(p, dB, Lx, Ly, Lz)
        worst = max(worst, abs(Px - (c["S_y"] * Oy + c["alpha_yx"] * Ox + c["eps_y"])) / abs(Px),
                    abs(Py - (c["S_x"] * Ox + c["alpha_xy"] * Oy + c["eps_x"])) / abs(Py))
    return worst
