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

import numpy as np
from scipy.signal import lfilter

CHUNK_S = 600.0
SLOW_DT = 1.0
N_CH = 6


class NoiseStream:
    """Sequential generator of per-sample random errors, shape (n, 6) per chunk."""

    def __init__(self, errors, imu_rate, seed):
        self.dt = 1.0 / imu_rate
        self.n_chunk = int(round(CHUNK_S * imu_rate))
        if abs(self.n_chunk * self.dt - CHUNK_S) > 1e-9:
            raise ValueError(f"imu_rate {imu_rate} Hz must give a whole number of samples in {CHUNK_S} s")
        self.seed = int(seed)
        g, a = errors.gyro, errors.accel
        self.white = np.concatenate([g.white, a.white]) / np.sqrt(self.dt)
        self.gm_sigma = np.concatenate([g.markov_sigma, a.markov_sigma])
        self.gm_phi = np.exp(-SLOW_DT / np.concatenate([g.markov_tau, a.markov_tau]))
        self.rrw_step = np.concatenate([g.rrw, a.rrw]) * np.sqrt(SLOW_DT)
        self.enabled = bool(np.any(self.white) or np.any(self.gm_sigma) or np.any(self.rrw_step))
        self._chunk = 0
        self._gm = None          # Gauss-Markov state at the last knot
        self._rw = np.zeros(N_CH)
        n_knots = int(round(CHUNK_S / SLOW_DT))
        t_mid = (np.arange(self.n_chunk) + 0.5) * self.dt
        self._knot_idx = np.minimum((t_mid / SLOW_DT).astype(np.int64), n_knots - 1)
        self._knot_w = (t_mid / SLOW_DT - self._knot_idx)[:, None]
        self._n_knots = n_knots

    def next_chunk(self):
        """Random errors of the next ``CHUNK_S`` seconds of samples, float64 (n_chunk, 6)."""
        n = self.n_chunk
        rng = np.random.Generator(np.random.SFC64(np.random.SeedSequence([self.seed, self._chunk])))
        self._chunk += 1
        out = np.zeros((n, N_CH))
        if not self.enabled:
            return out
        if np.any(self.white):
            out += rng.standard_normal((n, N_CH), dtype=np.float32) * self.white
        if np.any(self.gm_sigma) or np.any(self.rrw_step):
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
            knots = gm + rw
            i = self._knot_idx
            out += knots[i] * (1.0 - self._knot_w) + knots[i + 1] * self._knot_w
        return out
