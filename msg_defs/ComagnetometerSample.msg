# One raw-data sample of a dual-axis K-Rb-21Ne comagnetometer
# (Cai et al., Sensors 2018, 18, 670, Sect. 2 and Sect. 5.2 / Figure 5).
#
# The pump beam is along z, the probe beams along x and y.  After Eq. (1)
# and the error model Eq. (4), the x probe beam detects P_x^e, which senses
# the rotation about y, and the y probe beam detects P_y^e, which senses the
# rotation about x:
#
#   P_x^e = S_y * Omega_y + alpha_yx * Omega_x + eps_y
#   P_y^e = S_x * Omega_x + alpha_xy * Omega_y + eps_x
#
# rate_x / rate_y are the rates derived from the two probe signals with the
# calibrated scale factors, misalignments and biases of Eq. (4), i.e. the
# solution of the two equations above for (Omega_x, Omega_y).  The calibration
# used by a writer is stored with the bag (rosbag2 custom_data key
# "space_stable_ins.calibration", YAML: S_x, S_y in 1/(rad/s), alpha_xy,
# alpha_yx in 1/(rad/s), eps_x, eps_y dimensionless).
#
# All quantities are SI.

# stamp = time of the sample (end of the sampling interval); frame_id names the
# sensing frame of the instrument, e.g. "comag_polar".
std_msgs/Header header

# Transverse electron-spin polarisation P_x^e measured by the x probe beam
# (dimensionless, -1..1).  Senses Omega_y (Eq. 1 / Eq. 4).
float64 probe_px

# Transverse electron-spin polarisation P_y^e measured by the y probe beam
# (dimensionless, -1..1).  Senses Omega_x (Eq. 1 / Eq. 4).
float64 probe_py

# Rotation rate about the sensing x axis derived from the probe signals with
# the calibrated Eq. (4) (rad/s).
float64 rate_x

# Rotation rate about the sensing y axis derived from the probe signals with
# the calibrated Eq. (4) (rad/s).
float64 rate_y

# Temperature of the vapour cell (K); housekeeping, used by the optional
# thermal regression when the random error is extracted.
float64 cell_temperature

# Compensation magnetic field B_z applied along the pump axis (T), held at the
# compensation point (delta_B_z of Eq. (3) is its deviation).
float64 compensation_field_z

# Optical power of the pump beam at the cell (W); housekeeping.
float64 pump_power
