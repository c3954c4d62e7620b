#!/usr/bin/env python3
"""A user's navigation node replacing the project's ``mechanization`` (``replace={"mechanization": ...}``).

It is the project's mechanization (space_stable_ins.nodes.mechanization) with the two public hooks a user
changes: :meth:`process_sample` (input: each IMU sample before the navigation computer) and
:meth:`publish_step` (output: each navigation step's fix and velocity).  ``--bias-ug B`` is a deliberate
error: B ug added to the x accelerometer, which the example tests must catch.  It keeps the node name
``mechanization``, so it acks the simulator's credit window as the project's does.
"""

import sys

import numpy as np

from space_stable_ins.nodes.mechanization import PARAMS, MechanizationNode
from space_stable_ins.nodes.process import run_node

G = 9.80665


class MyMechanization(MechanizationNode):
    def __init__(self, bias_ug):
        super().__init__()
        self.bias = np.array([bias_ug * 1e-6 * G, 0.0, 0.0])
        self.steps_out = 0

    def process_sample(self, f_p, omega, ns):        # input hook
        super().process_sample(f_p + self.bias, omega, ns)

    def publish_step(self, stamp, out, sigma_h):     # output hook
        self.steps_out += 1
        super().publish_step(stamp, out, sigma_h)


def main():
    args = list(sys.argv)
    bias = 0.0
    if "--bias-ug" in args:
        i = args.index("--bias-ug")
        bias = float(args[i + 1])
        del args[i:i + 2]
    return run_node(lambda: MyMechanization(bias), args=args, name="mechanization", params=PARAMS, doc=__doc__)


if __name__ == "__main__":
    sys.exit(main())
