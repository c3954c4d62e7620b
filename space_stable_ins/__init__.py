"""space_stable_ins: a K-Rb-21Ne comagnetometer space-stable INS simulator.

After Cai et al., "Error Analysis of the K-Rb-21Ne Comagnetometer Space-Stable
Inertial Navigation System", Sensors 2018, 18, 670.  The physics lives in
:mod:`space_stable_ins.core` (numpy/scipy only); :mod:`space_stable_ins.nodes`
holds thin rclpy adapters.
"""

__version__ = "0.1.0"
