"""Frame helpers: skew matrices as the paper defines them, small rotations."""

import math

import numpy as np
from numba import njit


def skew(a: np.ndarray) -> np.ndarray:
    """[a] of Eq. (5): [[0, -a3, a2], [a3, 0, -a1], [-a2, a1, 0]] for a of shape (..., 3)."""
    a = np.asarray(a, float)
    z = np.zeros_like(a[..., 0])
    return np.stack([np.stack([z, -a[..., 2], a[..., 1]], -1),
                     np.stack([a[..., 2], z, -a[..., 0]], -1),
                     np.stack([-a[..., 1], a[..., 0], z], -1)], -2)


@njit(cache=True)
def rotvec_to_matrix(phi: np.ndarray) -> np.ndarray:
    """exp([phi]): rotation matrix of rotation vector ``phi`` (Rodrigues), accurate at tiny angles."""
    R = np.empty((3, 3))
    rotvec_into(phi[0], phi[1], phi[2], R)
    return R


@njit(cache=True)
def matmul3_into(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A @ B for 3x3 matrices without allocating (out must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def rotvec_into(x: float, y: float, z: float, R: np.ndarray) -> None:
    """Write exp([(x, y, z)]) into the 3x3 array R."""
    th2 = x * x + y * y + z * z
    if th2 < 1e-12:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
    R[0, 0] = 1.0 - b * (y * y + z * z)
    R[1, 1] = 1.0 - b * (x * x + z * z)
    R[2, 2] = 1.0 - b * (x * x + y * y)
    R[0, 1] = -a * z + b * x * y
    R[1, 0] = a * z + b * x * y
    R[0, 2] = a * y + b * x * z
    R[2, 0] = -a * y + b * x * z
    R[1, 2] = -a * x + b * y * z
    R[2, 1] = a * x + b * y * z
