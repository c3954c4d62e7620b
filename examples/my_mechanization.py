#!/usr/bin/env python3
"""A user's navigation node, for examples/test_my_mechanization.py.

It is the project's mechanization (space_stable_ins.nodes.mechanization) with one hook a user
would change: the IMU sample before it enters the navigation computer.  ``--flip-x`` is a
deliberate bug (the sign of the x accelerometer flipped) that the example test must catch.
It keeps the node name ``mechanization``, so it acks the simulator's credit window as ours does.
"""

import sys

import numpy as np

from space_stable_ins.nodes.mechanization import PARAMS, MechanizationNode
from space_stable_ins.nodes.process import run_node


class MyMechanization(MechanizationNode):
    def __init__(self, flip_x):
        super().__init__()
        self.sign = np.array([-1.0 if flip_x else 1.0, 1.0, 1.0])

    def process_sample(self, f_p, omega, ns):        # the node's public input hook
        super().process_sample(self.sign * f_p, omega, ns)


def main():
    flip_x = "--flip-x" in sys.argv
    args = [a for a in sys.argv if a != "--flip-x"]
    return run_node(lambda: MyMechanization(flip_x), args=args, name="mechanization", params=PARAMS,
                    doc=__doc__)


if __name__ == "__main__":
    sys.exit(main())
