"""Covariance analysis: the linear error model of Eq. (9) propagated as a covariance (the fast answer).

States (e-frame): dr, dv, the vertical loop's integrator b, Psi (Eq. 9), and
the error sources rotated into the e-frame so that the model is time
invariant (a constant p-frame vector y^p seen in the e-frame obeys
y_dot = -[omega_ie] y):
    constant gyro drift (Eq. 13), accelerometer bias, accelerometer scale
    factor / misalignment matrix (M_dot = -[w] M - M [w]), Gauss-Markov bias
    instabilities and rate random walks of both triads;
white angle / velocity random walk and the Gauss-Markov / random-walk
drivers are process noise.  Dynamics:
    dr_dot   = dv - k1 (u.dr) u
    dv_dot   = -2 [w] dv + G dr + [f^e] Psi + df^e - (k2 (u.dr) + b) u - c_h (I - u u^T) dv
    b_dot    = k3 (u.dr)
    Psi_dot  = -[w] Psi + gyro drift + noise
G is the full gravity gradient of the WGS-84 field with the centrifugal term
(Eq. 9 prints only -[w][w] dr, the centrifugal part; without the gravitation
gradient there is no Schuler loop, which Eq. 11 has).  The damping terms are
those of ``mechanization`` (depth reference = true depth, velocity reference
= true velocity).  Constant terms drawn "normal" or "sign" have variance =
value^2; "fixed" ones contribute no covariance.  The process noise of the
rotating sources is a trig polynomial in the Earth angle; it is discretised
per output step by Van Loan's method (error O((omega_ie dt)^2)).
"""

import time

import numpy as np
from scipy.linalg import expm

from ..core import earth, units
from ..core.batch import nominal_C_pi
from ..core.batch_mc import gravity_gradient
from ..core.scenario import Scenario
from ..core.transform import skew

N_STATES = 37
R_, V_, B_, PSI = slice(0, 3), slice(3, 6), 6, slice(7, 10)
GD, AB, AK = slice(10, 13), slice(13, 16), slice(16, 25)
GGM, AGM, GRW, ARW_ = slice(25, 28), slice(28, 31), slice(31, 34), slice(34, 37)


def _single_tau(tau, where):
    tau = np.asarray(tau, float)
    if not np.allclose(tau, tau[0]):
        raise ValueError(f"covariance analysis needs one bias-instability time constant per triad ({where}: {tau})")
    return float(tau[0])


def system(scn, draw="normal"):
    """(A, P0, noise groups) of the linear error model of scenario ``scn``."""
    traj, err = scn.trajectory, scn.errors
    if not traj.stationary:
        raise ValueError("covariance analysis: only a vehicle at rest (constant f^e) is modelled")
    W = skew(earth.omega_ie_e)
    r0 = traj.r_e(0.0)
    L, lam = traj.L0, traj.lam0
    u = np.array([np.cos(L) * np.cos(lam), np.cos(L) * np.sin(lam), np.sin(L)])
    f_e = traj.specific_force_e(np.zeros(1))[0]
    G = gravity_gradient(*r0)
    p = scn.damping.params(1.0)
    k1, k2, k3, c_h = p[1], p[2], p[3], p[4]
    A = np.zeros((N_STATES, N_STATES))
    A[R_, V_] = np.eye(3)
    A[V_, V_] = -2.0 * W
    A[V_, R_] = G
    A[V_, PSI] = skew(f_e)
    if scn.damping.vertical:
        A[R_, R_] -= k1 * np.outer(u, u)
        A[V_, R_] -= k2 * np.outer(u, u)
        A[V_, B_] = -u
        A[B_, R_] = k3 * u
    if scn.damping.horizontal:
        A[V_, V_] -= c_h * (np.eye(3) - np.outer(u, u))
    A[PSI, PSI] = -W
    for blk in (GD, AB, GRW, ARW_):
        A[blk, blk] = -W
    tau_g = _single_tau(err.gyro.markov_tau, "gyro")
    tau_a = _single_tau(err.accel.markov_tau, "accel")
    A[GGM, GGM] = -W - np.eye(3) / tau_g
    A[AGM, AGM] = -W - np.eye(3) / tau_a
    # M = C_i^e M0 C_e^i: d/dt M = -W M - M W; row-major vec(A M B) = (A kron B^T) vec(M)
    A[AK, AK] = -np.kron(W, np.eye(3)) + np.kron(np.eye(3), W)
    A[PSI, GD] = A[PSI, GGM] = A[PSI, GRW] = np.eye(3)
    A[V_, AB] = A[V_, AGM] = A[V_, ARW_] = np.eye(3)
    A[V_, AK] = np.kron(np.eye(3), f_e)          # (M f)_i = sum_j M_ij f_j
    C = nominal_C_pi(lam)
    P0 = np.zeros((N_STATES, N_STATES))
    if draw != "fixed":
        w = earth.OMEGA_IE
        g = err.gyro
        if err.input_model == "paper":
            var_D = g.bias ** 2 + (w * np.array([g.misalignment[0, 2], g.misalignment[1, 2], g.scale_factor[2]])) ** 2
        else:
            var_D = g.bias ** 2
        P0[GD, GD] = C @ np.diag(var_D) @ C.T
        P0[AB, AB] = C @ np.diag(err.accel.bias ** 2) @ C.T
        K = err.accel.dS_plus_M
        CC = np.kron(C, C)
        P0[AK, AK] = CC @ np.diag(K.reshape(9) ** 2) @ CC.T
        P0[PSI, PSI] = C @ np.diag(np.asarray(err.psi0) ** 2) @ C.T
    P0[GGM, GGM] = C @ np.diag(err.gyro.markov_sigma ** 2) @ C.T
    P0[AGM, AGM] = C @ np.diag(err.accel.markov_sigma ** 2) @ C.T
    noises = [(PSI, err.gyro.white ** 2), (V_, err.accel.white ** 2),
              (GGM, 2.0 * err.gyro.markov_sigma ** 2 / tau_g), (AGM, 2.0 * err.accel.markov_sigma ** 2 / tau_a),
              (GRW, err.gyro.rrw ** 2), (ARW_, err.accel.rrw ** 2)]
    return A, P0, noises, C, u


def _rot(theta):
    """C_i^e at Earth angle theta: rotation by -theta about z."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


_TRIG = (lambda th: 1.0, lambda th: np.cos(th), lambda th: np.sin(th),
         lambda th: np.cos(2 * th), lambda th: np.sin(2 * th))


def _trig_basis(noises, C):
    """Continuous process noise Q(theta) = sum_k f_k(theta) Q_k (exact: degree-2 trig polynomial in theta)."""
    thetas = np.linspace(0.0, 2 * np.pi, 5, endpoint=False)
    F = np.array([[f(th) for f in _TRIG] for th in thetas])
    samples = []
    for th in thetas:
        Q = np.zeros((N_STATES, N_STATES))
        R = _rot(th) @ C
        for blk, q in noises:
            Q[blk, blk] += R @ np.diag(q) @ R.T
        samples.append(Q)
    coef = np.linalg.solve(F, np.array(samples).reshape(5, -1))
    return coef.reshape(5, N_STATES, N_STATES)


def _van_loan(A, Q, dt):
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Q
    M[n:, n:] = A.T
    E = expm(M * dt)
    Phi = E[n:, n:].T
    return Phi, Phi @ E[:n, n:]


def _state_covariances(scn, t, draw):
    """(Phi, generator of the state covariance P after each step) at the uniform times ``t`` (s)."""
    dt = float(t[0])
    if not np.allclose(np.diff(t), dt, rtol=1e-9, atol=1e-6):
        raise ValueError("covariance.propagate needs uniform times dt, 2 dt, ...")
    A, P, noises, C, _ = system(scn, draw)
    basis = _trig_basis(noises, C)
    Qd = []
    Phi = None
    for Qk in basis:
        Phi, q = _van_loan(A, Qk, dt)
        Qd.append(q)
    Qd = np.array(Qd)

    def steps(P=P):
        w = earth.OMEGA_IE
        for k in range(len(t)):
            th = w * (k + 0.5) * dt
            Q = np.tensordot([f(th) for f in _TRIG], Qd, axes=1)
            P = Phi @ P @ Phi.T + Q
            yield P

    return Phi, steps()


def _lat_east(scn):
    """H: e-frame position error (m) -> (latitude, east) error (m) at the start point."""
    traj = scn.trajectory
    return earth.C_en(traj.L0, traj.lam0)[:2]


def propagate(scn: Scenario, t: np.ndarray, draw: str = "normal") -> dict:
    """1-sigma latitude / east envelopes (nmile) of the linear model at the uniform times ``t`` (s)."""
    t = np.asarray(t, float)
    t0 = time.perf_counter()
    _, steps = _state_covariances(scn, t, draw)
    H = _lat_east(scn)
    out = np.array([H @ P[R_, R_] @ H.T for P in steps])
    lat_var = np.maximum(out[:, 0, 0], 0.0)
    lon_var = np.maximum(out[:, 1, 1], 0.0)
    return {"t_s": t, "lat_sigma": units.to_nmile(np.sqrt(lat_var)), "lon_sigma": units.to_nmile(np.sqrt(lon_var)),
            "radial_rms": units.to_nmile(np.sqrt(lat_var + lon_var)),
            "lat_lon_corr": out[:, 0, 1] / np.sqrt(np.maximum(lat_var * lon_var, 1e-300)),
            "seconds": time.perf_counter() - t0}


def joint_epoch_covariance(scn: Scenario, t: np.ndarray, epochs: list, draw: str = "normal") -> np.ndarray:
    """Joint covariance (nmile^2, 2K x 2K; order latitude, east per epoch) of the errors at ``t[epochs]``
    (K ascending indices into the uniform times ``t``): Cov(x_j, x_i) = Phi^(j - i) P_i for i <= j, since
    the process noise after t_i is independent of x(t_i)."""
    epochs = list(epochs)
    Phi, steps = _state_covariances(scn, np.asarray(t, float), draw)
    kept = [P for k, P in zip(range(epochs[-1] + 1), steps) if k in epochs]
    H = np.zeros((2, N_STATES))
    H[:, R_] = units.to_nmile(_lat_east(scn))
    out = np.zeros((2 * len(epochs), 2 * len(epochs)))
    for i, (ki, Pi) in enumerate(zip(epochs, kept)):
        for j in range(i, len(epochs)):
            block = H @ np.linalg.matrix_power(Phi, epochs[j] - ki) @ Pi @ H.T
            out[2 * j:2 * j + 2, 2 * i:2 * i + 2] = block
            out[2 * i:2 * i + 2, 2 * j:2 * j + 2] = block.T
    return out


def compare(mc_result: dict, cov: dict, lat: np.ndarray | None = None, lon: np.ndarray | None = None,
            skip_h: float = 1.0) -> dict:
    """Monte Carlo 1-sigma vs covariance 1-sigma over time, in units of the sampling error of a sigma
    (diagnostics: their maximum over ~1,000 correlated times is no test), and, given the runs' errors
    ``lat``, ``lon`` (N, n) nmile, the verdict of studies.agreement (known false-alarm rate)."""
    n = mc_result["runs"]
    se = 1.0 / np.sqrt(2.0 * max(n - 1, 1))          # relative standard error of a sample std (normal)
    t = np.asarray(mc_result["t_s"])
    keep = t >= min(skip_h * units.HOUR, 0.5 * t[-1])     # sigmas start at zero: skip the first hour
    out = {"runs": n, "relative_sampling_error_of_sigma": se, "covariance_seconds": cov["seconds"]}
    for key in ("lat", "lon"):
        mc = np.asarray(mc_result["stats"][f"{key}_std"])[keep]
        cv = np.asarray(cov[f"{key}_sigma"])[keep]
        ratio = mc / cv
        out[f"{key}_ratio_mean"] = float(np.mean(ratio))
        out[f"{key}_ratio_min"] = float(np.min(ratio))
        out[f"{key}_ratio_max"] = float(np.max(ratio))
        out[f"{key}_max_abs_dev_in_se"] = float(np.max(np.abs(ratio - 1.0)) / se)
        out[f"{key}_final_ratio"] = float(ratio[-1])
        mean = np.asarray(mc_result["stats"][f"{key}_mean"])[keep]
        out[f"{key}_max_abs_mean_in_se"] = float(np.max(np.abs(mean) / (cv / np.sqrt(n))))
    if lat is not None:
        from . import agreement
        out["agreement"] = agreement.check(t, lat, lon, cov)
    return out


def format_comparison(c: dict) -> str:
    text = (f"covariance ({c['covariance_seconds']:.2f} s) vs Monte Carlo ({c['runs']} runs, sampling error of a "
            f"sigma {100 * c['relative_sampling_error_of_sigma']:.1f} %): sigma ratio MC/cov latitude "
            f"{c['lat_ratio_min']:.3f}..{c['lat_ratio_max']:.3f}, east "
            f"{c['lon_ratio_min']:.3f}..{c['lon_ratio_max']:.3f} over time")
    if "agreement" in c:
        from . import agreement
        text += "\n" + agreement.format_verdict(c["agreement"])
    return text


def run_covariance(scn: Scenario, hours: float | None = None, step_s: float | None = None,
                   draw: str = "normal") -> tuple:
    """Covariance study of a scenario (kind "covariance")."""
    if hours is not None:
        scn = scn.with_changes(duration_h=float(hours))
    step = float(step_s or scn.output_interval)
    t = np.arange(1, int(round(scn.duration / step)) + 1) * step
    cov = propagate(scn, t, draw)
    hours_ = t / units.HOUR
    marks = sorted(set(np.searchsorted(hours_, np.arange(24.0, hours_[-1] + 1e-9, 24.0)).tolist()) | {len(t) - 1})
    rows = [{"time_h": round(float(hours_[min(i, len(t) - 1)]), 3),
             "lat_sigma_nmi": float(cov["lat_sigma"][min(i, len(t) - 1)]),
             "lon_sigma_nmi": float(cov["lon_sigma"][min(i, len(t) - 1)]),
             "radial_rms_nmi": float(cov["radial_rms"][min(i, len(t) - 1)])} for i in marks]
    return {"kind": "covariance", "scenario": scn.name, "hours": scn.duration / units.HOUR, "draw": draw,
            "errors": scn.raw.get("errors") or {},
            "seconds": cov["seconds"], "t_s": t.tolist(),
            "lat_sigma": cov["lat_sigma"].tolist(), "lon_sigma": cov["lon_sigma"].tolist(),
            "radial_rms": cov["radial_rms"].tolist(), "rows": rows, "plots": []}, cov
