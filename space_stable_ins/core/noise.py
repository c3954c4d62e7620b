"""Random instrument errors, generated chunk by chunk and reproducibly.

Six channels: gyro x, y, z (rad/s, as drift delta_omega_d^p) and accelerometer
x, y, z (m/s^2).  Each chunk of ``CHUNK_S`` seconds draws from its own
``SeedSequence([seed, chunk])`` stream, so the batch engine (which sums
samples per navigation step) and the sensor-simulator node (which publishes
them one by one) see bit-identical samples.

* white noise (ARW / VRW) is drawn per IMU sample: std = N / sqrt(dt), the
  average of white noise of density N over the sample interval dt;
* bias instability (first-order Gauss-Markov, exact discretisation) and rate
  random walk are band-limited far below 1 Hz; they are drawn on a 1 s grid
  (``SLOW_DT``) and linearly interpolated to the sample mid-times.  This keeps
  one normal draw per channel and sample, which is what bounds the speed of
  long 200 Hz runs.
"""

from typing import Any

import numpy as np

from .errors import ErrorModel

CHUNK_S = 600.0
SLOW_DT = 1.0
N_CH = 6


class NoiseStream:
    """Sequential generator of per-sample random errors, shape (n, 6) per chunk."""

    def __init__(self, errors: ErrorModel, imu_rate: float, seed: int) -> None:
        self.dt = 1.0 / imu_rate
        self.n_chunk = round(CHUNK_S * imu_rate)
        if abs(self.n_chunk * self.dt - CHUNK_S) > 1e-9:
            raise ValueError(f"imu_rate {imu_rate} Hz must give a whole number of samples in {CHUNK_S} s")
        self.seed = int(seed)
        g, a = errors.gyro, errors.accel
        self.white = np.concatenate([g.white, a.white]) / np.sqrt(self.dt)
        self.gm_sigma = np.concatenate([g.markov_sigma, a.markov_sigma])
        self.gm_phi = np.exp(-SLOW_DT / np.concatenate([g.markov_tau, a.markov_tau]))
        self.rrw_step = np.concatenate([g.rrw, a.rrw]) * np.sqrt(SLOW_DT)
        self.enabled = bool(np.any(self.white) or np.any(self.gm_sigma) or np.any(self.rrw_step))
        self._chunk = 0          # next slow chunk
        self._served = 0         # next chunk of next_chunk()
        self._gm: np.ndarray | None = None          # Gauss-Markov state at the last knot
        self._rw = np.zeros(N_CH)
        self._n_knots = round(CHUNK_S / SLOW_DT)
        self._interp: dict[int, Any] = {}

    def _interp_matrix(self, group):
        from scipy.sparse import coo_matrix  # here, not at import: a node's start-up does not need it
        """Sparse (n_chunk / group, n_knots + 1) matrix: linear interpolation of the knots to the
        sample mid-times, summed over groups of ``group`` consecutive samples."""
        if group not in self._interp:
            t_mid = (np.arange(self.n_chunk) + 0.5) * self.dt
            idx = np.minimum((t_mid / SLOW_DT).astype(np.int64), self._n_knots - 1)
            w = t_mid / SLOW_DT - idx
            rows = np.repeat(np.arange(self.n_chunk) // group, 2)
            cols = np.column_stack([idx, idx + 1]).ravel()
            vals = np.column_stack([1.0 - w, w]).ravel()
            self._interp[group] = coo_matrix((vals, (rows, cols)),
                                             shape=(-(-self.n_chunk // group), self._n_knots + 1)).tocsr()
        return self._interp[group]

    def _rng(self, chunk, part):
        return np.random.Generator(np.random.SFC64(np.random.SeedSequence([self.seed, chunk, part])))

    @property
    def has_white(self) -> bool:
        return bool(np.any(self.white))

    @property
    def has_slow(self) -> bool:
        return bool(np.any(self.gm_sigma) or np.any(self.rrw_step))

    def white_normals(self, chunk: int) -> np.ndarray:
        """Unit normals (n_chunk, 6) float32 of chunk ``chunk``: a pure function of (seed, chunk).

        Thread-safe: the batch engine draws chunks ahead in worker threads
        (numpy releases the GIL while filling).
        """
        return self._rng(chunk, 0).standard_normal((self.n_chunk, N_CH), dtype=np.float32)

    def white_sums(self, chunk: int, group: int) -> np.ndarray:
        """Sums of :meth:`white_normals` over groups of ``group`` samples, float64 (worker threads)."""
        normals = self.white_normals(chunk)
        return normals.reshape(-1, group, N_CH).sum(axis=1, dtype=np.float64)

    def next_slow(self, group: int = 1) -> np.ndarray | None:
        """Bias instability + rate random walk of the next chunk, (n_chunk / group, 6); sequential.

        With ``group`` > 1 the values are summed over groups of samples (batch engine)."""
        if not self.has_slow:
            return None
        # here, and only with slow noise: importing scipy.signal takes 2.2 s (a node's start-up without it)
        from scipy.signal import lfilter
        rng = self._rng(self._chunk, 1)
        self._chunk += 1
        w = rng.standard_normal((2, self._n_knots, N_CH))
        if self._gm is None:
            self._gm = self.gm_sigma * rng.standard_normal(N_CH)
        q = self.gm_sigma * np.sqrt(1.0 - self.gm_phi ** 2)
        gm = np.empty((self._n_knots + 1, N_CH))
        gm[0] = self._gm
        for ch in range(N_CH):      # exact AR(1): x_k+1 = phi x_k + q w_k
            gm[1:, ch], _ = lfilter([1.0], [1.0, -self.gm_phi[ch]], q[ch] * w[0, :, ch],
                                    zi=[self.gm_phi[ch] * self._gm[ch]])
        rw = self._rw + np.concatenate([np.zeros((1, N_CH)), np.cumsum(self.rrw_step * w[1], axis=0)])
        self._gm, self._rw = gm[-1].copy(), rw[-1].copy()
        return self._interp_matrix(group) @ (gm + rw)

    def next_chunk(self, white_normals: np.ndarray | None = None) -> np.ndarray:
        """Random errors of the next ``CHUNK_S`` seconds of samples, float64 (n_chunk, 6).

        ``white_normals``: that chunk's :meth:`white_normals`, if drawn ahead (in a thread)."""
        chunk = self._served
        self._served += 1
        out = np.zeros((self.n_chunk, N_CH))
        if self.has_white:
            out += (self.white_normals(chunk) if white_normals is None else white_normals) * self.white
        slow = self.next_slow()
        if slow is not None:
            out += slow
        return out
