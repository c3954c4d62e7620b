"""Platform servo controller: nulls the comagnetometer-indicated residual rotation.

Per stable-element axis, a PID on the residual angle theta_res = int omega_ind dt:
    tau = -J (w_n^2 theta + 2 zeta w_n omega + w_i w_n^2 int theta)
w_n = 2 pi bandwidth.  The integral term takes out the steady bearing
friction torque of the hull's rotation (Earth rate).  The command computed
from sample k is applied at sample k + delay (transport delay of the graph,
see the README's flow-control section); with bandwidth 1 Hz and a 50 ms delay
the phase margin loss is 18 deg.
"""

from dataclasses import dataclass

import numpy as np


@dataclass
class ServoGains:
    inertia: float = 0.05         # kg m^2, must match the plant
    bandwidth_hz: float = 1.0
    zeta: float = 0.7
    integral_ratio: float = 0.1   # w_i / w_n

    def check(self):
        for name in ("inertia", "bandwidth_hz", "zeta"):
            if not getattr(self, name) > 0:
                raise ValueError(f"servo gain {name} must be > 0, got {getattr(self, name)!r}")
        if self.integral_ratio < 0:
            raise ValueError("servo gain integral_ratio must be >= 0")
        return self


class ServoController:
    """Discrete PID on the indicated residual rotation of the stable element."""

    def __init__(self, gains=None):
        self.g = (gains or ServoGains()).check()
        self.theta = np.zeros(3)
        self.integral = np.zeros(3)

    def update(self, omega_ind, dt):
        """One indicated-rate sample (rad/s) -> torque command (N m, p-frame axes)."""
        g = self.g
        w_n = 2.0 * np.pi * g.bandwidth_hz
        self.theta += np.asarray(omega_ind, float) * dt
        self.integral += self.theta * dt
        return -g.inertia * (w_n ** 2 * self.theta + 2.0 * g.zeta * w_n * np.asarray(omega_ind, float)
                             + g.integral_ratio * w_n ** 3 * self.integral)
