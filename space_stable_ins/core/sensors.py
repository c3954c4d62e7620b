"""Instruments on the stable element: true platform attitude and sensor increments.

The stable element is held by the servo on the gyro reference, so it turns
with respect to inertial space at the drift rate delta_omega_d^p (Eq. 13)
plus the servo's residual rotation omega_res (zero for an ideal servo).  The
comagnetometers indicate omega_ip^p - delta_omega_d^p = omega_res: only the
residual, never their own drift (see errors.py for the sign convention).

Samples are interval averages, as a real IMU delivers them (increment / dt):
f_k = (1/dt) int f^p dt over the sample interval.  Sums of samples over a
navigation step are then exact integrals, whatever the step.
"""

import numpy as np
from numba import njit

from .errors import ErrorModel
from .transform import matmul3_into, rotvec_into


@njit(cache=True, nogil=True)
def platform_increments(C_pi: np.ndarray, dtheta: np.ndarray, F_i: np.ndarray, dv_out: np.ndarray) -> None:
    """Propagate the true C_p^i (in place) and give true dv^p for each step.

    dtheta: (n, 3) true rotation of the stable element per step (p-frame);
    F_i: (n, 3) integral of the true specific force in the i-frame per step;
    dv_out: (n, 3) receives dv^p = C_i^p(mid-step) F_i.
    """
    platform_increments_sampled(C_pi, dtheta, F_i, dv_out, 0, 0, np.empty((0, 3, 3)))


@njit(cache=True, nogil=True)
def platform_increments_sampled(C_pi: np.ndarray, dtheta: np.ndarray, F_i: np.ndarray, dv_out: np.ndarray,
                                k_first: int, every: int, C_out: np.ndarray) -> int:
    """:func:`platform_increments`, also saving the true C_p^i after every ``every``-th step.

    Step k of this call is step ``k_first + k`` of the run; after each step with
    (k_first + k + 1) % every == 0 the attitude goes into the next row of C_out
    (n_out, 3, 3) (the stable element's attitude at the output times, for Eq. 8).
    ``every`` = 0: none saved.  Returns the number of rows written.
    """
    R = np.empty((3, 3))
    C_mid = np.empty((3, 3))
    tmp = np.empty((3, 3))
    n_out = 0
    for k in range(dtheta.shape[0]):
        rotvec_into(0.5 * dtheta[k, 0], 0.5 * dtheta[k, 1], 0.5 * dtheta[k, 2], R)
        matmul3_into(C_pi, R, C_mid)
        for j in range(3):
            dv_out[k, j] = C_mid[0, j] * F_i[k, 0] + C_mid[1, j] * F_i[k, 1] + C_mid[2, j] * F_i[k, 2]
        rotvec_into(dtheta[k, 0], dtheta[k, 1], dtheta[k, 2], R)
        matmul3_into(C_pi, R, tmp)
        C_pi[:, :] = tmp
        if every > 0 and (k_first + k + 1) % every == 0:
            C_out[n_out, :, :] = C_pi
            n_out += 1
    return n_out


def drift_rate(errors: ErrorModel, omega_res: np.ndarray | None = None) -> np.ndarray:
    """Deterministic drift delta_omega_d^p (rad/s) of Eq. (13) for the configured input model."""
    if errors.input_model == "paper":
        return errors.paper_drift()
    omega = np.zeros(3) if omega_res is None else np.asarray(omega_res, float)
    return errors.drift_constant(omega)


def measured_dv(errors: ErrorModel, dv_true: np.ndarray, T: float, noise_sum: np.ndarray) -> np.ndarray:
    """Accelerometer increments: (I + dS_a + M_a) dv_true + bias T + int noise."""
    K = errors.accel.dS_plus_M
    return dv_true + dv_true @ K.T + errors.accel.bias * T + noise_sum
