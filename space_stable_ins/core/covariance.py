"""Covariance of the linear error model of Eq. (9): the state covariance P(t) of a scenario at rest.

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
value^2; "fixed" ones contribute no covariance.

Discretisation (:func:`discretise`): the process noise of the rotating sources
is a degree-2 trigonometric polynomial in the Earth angle, Q(theta) =
sum_j f_j(theta) Q_j, and a shift of theta is a rotation of the f_j, so the
noise a step of length dt adds is sum_j f_j(theta_start) D_j with D_j fixed.
The D_j come from Van Loan's method on substeps h = dt / 2^m of at most
:data:`SUBSTEP_S` (the noise at the substep's mid angle, error O((omega_ie h)^2)
~ 1e-9), doubled m times exactly.  Van Loan on the whole step is no option for
long steps: its exp(-A dt) block grows as exp(dt / tau) with the vertical loop's
tau = 100 s, e^36 at dt = 1 h, and the noise block loses every digit to
cancellation (the covariance went indefinite: sigma 0, correlations of 1e153).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import TYPE_CHECKING

import numpy as np
from scipy.linalg import expm

from . import earth
from .batch import nominal_C_pi
from .batch_mc import gravity_gradient
from .transform import skew

if TYPE_CHECKING:
    from .scenario import Scenario

N_STATES = 37
R_, V_, B_, PSI = slice(0, 3), slice(3, 6), 6, slice(7, 10)
GD, AB, AK = slice(10, 13), slice(13, 16), slice(16, 25)
GGM, AGM, GRW, ARW_ = slice(25, 28), slice(28, 31), slice(31, 34), slice(34, 37)
SUBSTEP_S = 1.0            # s, longest Van Loan substep (|A| h << 1, omega_ie h = 7e-5)
DRAWS = ("normal", "sign", "fixed")


def _single_tau(tau: np.ndarray, where: str, largest: bool) -> float:
    tau = np.asarray(tau, float)
    if largest:
        return float(np.max(tau))
    if not np.allclose(tau, tau[0]):
        raise ValueError(f"covariance analysis needs one bias-instability time constant per triad ({where}: {tau})")
    return float(tau[0])


def system(scn: Scenario, draw: str = "normal", largest_tau: bool = False) -> tuple:
    """(A, P0, noise groups, C_p^i, up unit vector u) of the linear error model of scenario ``scn`` at rest.

    ``largest_tau``: a triad whose axes have different bias-instability time constants is modelled with the
    largest (the longer correlation gives the larger position error after a few tau); else that is an error.
    """
    traj, err = scn.trajectory, scn.errors
    if not traj.stationary:
        raise ValueError("covariance analysis: only a vehicle at rest (constant f^e) is modelled")
    if draw not in DRAWS:
        raise ValueError(f"covariance analysis: draw {draw!r} is not one of {DRAWS}")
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
    tau_g = _single_tau(err.gyro.markov_tau, "gyro", largest_tau)
    tau_a = _single_tau(err.accel.markov_tau, "accel", largest_tau)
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


def _rot(theta: float) -> np.ndarray:
    """C_i^e at Earth angle theta: rotation by -theta about z."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def trig_weights(theta: float | np.ndarray) -> np.ndarray:
    """The basis f(theta) = (1, cos, sin, cos 2, sin 2) of the process noise's Earth-angle dependence, (..., 5)."""
    th = np.asarray(theta, float)
    return np.stack([np.ones_like(th), np.cos(th), np.sin(th), np.cos(2 * th), np.sin(2 * th)], -1)


def _shift(phi: float) -> np.ndarray:
    """T(phi) with f(theta + phi) = T(phi) f(theta)."""
    T = np.zeros((5, 5))
    T[0, 0] = 1.0
    for n, sl in ((1, slice(1, 3)), (2, slice(3, 5))):
        c, s = np.cos(n * phi), np.sin(n * phi)
        T[sl, sl] = [[c, -s], [s, c]]
    return T


def trig_basis(noises: list, C: np.ndarray) -> np.ndarray:
    """Continuous process noise Q(theta) = sum_k f_k(theta) Q_k (exact: degree-2 trig polynomial in theta)."""
    thetas = np.linspace(0.0, 2 * np.pi, 5, endpoint=False)
    samples = []
    for th in thetas:
        Q = np.zeros((N_STATES, N_STATES))
        R = _rot(th) @ C
        for blk, q in noises:
            Q[blk, blk] += R @ np.diag(q) @ R.T
        samples.append(Q)
    coef = np.linalg.solve(trig_weights(thetas), np.array(samples).reshape(5, -1))
    return coef.reshape(5, N_STATES, N_STATES)


def _van_loan(A: np.ndarray, Q: np.ndarray, h: float) -> tuple:
    """(Phi, Qd) of constant white noise Q over a step h (Van Loan 1978); only for |A| h small."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Q
    M[n:, n:] = A.T
    E = expm(M * h)
    Phi = E[n:, n:].T
    return Phi, Phi @ E[:n, n:]


def _reaches(A: np.ndarray) -> np.ndarray:
    """Boolean (n, n): state i can depend on state j (A_ij != 0 along some path, or i = j)."""
    R = (A != 0) | np.eye(A.shape[0], dtype=bool)
    for _ in range(int(np.ceil(np.log2(A.shape[0]))) + 1):
        R = (R.astype(np.int64) @ R.astype(np.int64)) > 0
    return R


def discretise(A: np.ndarray, basis: np.ndarray, dt: float) -> tuple:
    """(Phi, D) of a step dt: P(t + dt) = Phi P(t) Phi^T + sum_j f_j(omega_ie t) D_j (see the module docstring).

    Entries the model's structure makes zero are set to exactly zero: expm leaves round-off of the metre-sized
    states (~1e-17) in states no noise reaches, which would be read as variances of their own."""
    reach = _reaches(A)
    driven = reach[:, np.any(np.abs(basis).sum(0) > 0, axis=1)].any(1)       # states some noise reaches
    m = max(0, int(np.ceil(np.log2(dt / SUBSTEP_S))))
    h = dt / 2 ** m
    w = earth.OMEGA_IE
    Phi = expm(A * h)
    # noise at the substep's mid angle: Q(theta + w h / 2) = sum_j f_j(theta) sum_i T_ij Q_i
    vl = np.array([_van_loan(A, Qi, h)[1] for Qi in basis])
    D = np.tensordot(_shift(0.5 * w * h).T, vl, axes=1)
    for _ in range(m):
        # two steps from theta: Phi Qd(theta) Phi^T + Qd(theta + w h)
        D = Phi @ D @ Phi.T + np.tensordot(_shift(w * h).T, D, axes=1)
        Phi = Phi @ Phi
        h *= 2.0
    D[:, ~driven, :] = 0.0
    D[:, :, ~driven] = 0.0
    return np.where(reach, Phi, 0.0), 0.5 * (D + D.transpose(0, 2, 1))


class Propagator:
    """The state covariance P of a scenario's error model, stepped in time from P(0) (Eq. 9 at rest)."""

    def __init__(self, scn: Scenario, draw: str = "normal", largest_tau: bool = False) -> None:
        self.A, self.P, noises, _C, self.u = system(scn, draw, largest_tau)
        self.basis = trig_basis(noises, _C)
        self.t = 0.0
        self._steps: dict[float, tuple] = {}

    def transition(self, dt: float) -> tuple:
        """(Phi, D) of a step dt (cached)."""
        if dt not in self._steps:
            self._steps[dt] = discretise(self.A, self.basis, dt)
        return self._steps[dt]

    def steps(self, dt: float, n: int) -> Iterator[np.ndarray]:
        """Yield P after each of ``n`` steps of ``dt`` from the current time (symmetric by construction)."""
        Phi, D = self.transition(dt)
        t0 = self.t
        weights = trig_weights(earth.OMEGA_IE * (t0 + dt * np.arange(n)))
        D = D.reshape(5, -1)
        P = self.P
        for k in range(n):
            P = Phi @ P @ Phi.T + (weights[k] @ D).reshape(N_STATES, N_STATES)
            P = 0.5 * (P + P.T)
            self.P, self.t = P, t0 + (k + 1) * dt
            yield P


def lat_east_matrix(scn: Scenario) -> np.ndarray:
    """H (2, 3): e-frame position error (m) -> (latitude, east) error (m) at the start point."""
    traj = scn.trajectory
    return earth.C_en(traj.L0, traj.lam0)[:2]


def horizontal_covariances(scn: Scenario, dt: float, n: int, draw: str = "normal") -> np.ndarray:
    """(n, 2, 2) covariance (m^2) of the (latitude, east) position error at t = dt, 2 dt, ... n dt."""
    H = lat_east_matrix(scn)
    return np.array([H @ P[R_, R_] @ H.T for P in Propagator(scn, draw).steps(dt, n)]).reshape(n, 2, 2)


def sigmas_and_correlation(cov: np.ndarray) -> tuple:
    """(sigma_lat, sigma_east, correlation) of (..., 2, 2) covariances; the correlation of a zero sigma is 0.

    A covariance indefinite by more than round-off means a broken propagation: it raises, never clips."""
    cov = np.asarray(cov, float)
    scale = float(np.max(np.abs(cov))) if cov.size else 0.0
    if cov.size and np.min(np.linalg.eigvalsh(cov)) < -1e-12 * scale:
        raise ArithmeticError("covariance propagation: the position covariance is not positive semi-definite")
    a, b, c = np.maximum(cov[..., 0, 0], 0.0), np.maximum(cov[..., 1, 1], 0.0), cov[..., 0, 1]
    ab = a * b
    rho = np.divide(c, np.sqrt(ab), out=np.zeros_like(c), where=ab > 0)
    return np.sqrt(a), np.sqrt(b), np.clip(rho, -1.0, 1.0)      # clip: round-off only (checked above)


SIGMA_UP_M = 1.0           # m, 1-sigma of the depth-aided vertical channel (the model takes the depth gauge as exact)
# The fix table's grid: (step s, until s) segments, then FIX_STEP_S.  sigma grows as t^2 at first, so the steps
# grow with t (linear interpolation of t^4 errs by 0.75 (step / t)^2 in sigma); the first step is at most the
# navigation step, so every fix of the first minute is a table point.
FIX_SEGMENTS = ((1.0, 60.0), (1.0, 300.0), (10.0, 1800.0))
FIX_STEP_S = 60.0          # s (Schuler period 84 min)
FIX_EXTEND_S = 3600.0      # s, sim time the table grows by past the segments when asked beyond its end


class FixCovariance:
    """The navigation fix's 1-sigma of the scenario's error model: diagonal ENU variances (m^2) at any time.

    North = sigma_lat^2, east = sigma_east^2 of the covariance analysis (draw "normal": a constant term is
    an unknown constant of 1-sigma its value, as the Monte Carlo draws it); up = :data:`SIGMA_UP_M`^2.  A
    table on :data:`FIX_SEGMENTS` then every :data:`FIX_STEP_S`, linear in the variances between its
    points (error < 0.4 % of sigma, measured).  The table grows as it is asked (a segment at a time, then
    :data:`FIX_EXTEND_S` at a time): a node pays for the sim time it reaches, not for the scenario's duration,
    and the values are those of a table computed ahead.
    What the linear model cannot represent is approximated and named in :attr:`approximations`: a moving
    vehicle (the model at rest at the start point), per-axis bias-instability time constants (the largest).
    """

    def __init__(self, scn: Scenario) -> None:
        self.approximations = []
        traj = scn.trajectory
        if not traj.stationary:
            scn = dataclasses.replace(scn, trajectory=dataclasses.replace(traj, speed=0.0, manoeuvres=()))
            self.approximations.append("the vehicle's motion is left out (the error model at rest at the start)")
        for name, model in (("gyro", scn.errors.gyro), ("accel", scn.errors.accel)):
            if not np.allclose(model.markov_tau, model.markov_tau[0]):
                self.approximations.append(f"{name} bias instability: the largest of the per-axis time constants")
        self._prop = Propagator(scn, "normal", largest_tau=True)
        self._H = lat_east_matrix(scn)
        (step, until), *rest = FIX_SEGMENTS
        self._segments = [(min(step, 1.0 / scn.nav_rate), until), *rest]     # not yet computed
        self.t = np.zeros(1)
        self.var_north, self.var_east = self._variances([self._prop.P])

    def _variances(self, states) -> tuple:
        north, east, _ = sigmas_and_correlation(np.array([self._H @ P[R_, R_] @ self._H.T for P in states]))
        return north ** 2, east ** 2

    def _append(self, step: float, n: int) -> None:
        t_last = self._prop.t
        north, east = self._variances(list(self._prop.steps(step, n)))
        self.t = np.concatenate([self.t, t_last + step * np.arange(1, n + 1)])
        self.var_north = np.concatenate([self.var_north, north])
        self.var_east = np.concatenate([self.var_east, east])

    def extend(self, until_s: float, ahead_s: float = 0.0) -> None:
        """Propagate the table to cover ``until_s`` (s): whole segments, then steps of :data:`FIX_STEP_S` to
        ``until_s + ahead_s``."""
        while self._segments and self.t[-1] < until_s:
            step, end = self._segments.pop(0)
            self._append(step, round((end - self._prop.t) / step))
        if self.t[-1] < until_s:
            n = int(np.ceil((until_s + ahead_s - self.t[-1]) / FIX_STEP_S - 1e-9))
            self._append(FIX_STEP_S, n)

    def variances(self, t: float | np.ndarray) -> tuple:
        """(east, north, up) variances (m^2) at the times ``t`` (s, scalar or array): a NavSatFix's diagonal."""
        t_max = float(np.max(t))
        if t_max > self.t[-1]:
            self.extend(t_max, FIX_EXTEND_S)
        east = np.interp(t, self.t, self.var_east)
        north = np.interp(t, self.t, self.var_north)
        return east, north, SIGMA_UP_M ** 2 + 0.0 * east
