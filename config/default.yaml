# Default scenario: the paper's error budget (Sect. 5.1 / Conclusions) at the
# paper's latitude (40 deg N, found from Table 2: see README), a submarine at
# 100 m depth lying still.  Users' units; SI inside.
name: default
start: {latitude_deg: 40.0, longitude_deg: 116.3, altitude_m: -100.0}
motion: {speed_mps: 0.0, course_deg: 0.0}
duration_h: 0.1
imu_rate_hz: 200.0
nav_rate_hz: 10.0
output_interval_s: 10.0
seed: 1
damping: {vertical: true, vertical_tau_s: 100.0, horizontal: false}
errors:
  input_model: paper
  gyro:
    bias_deg_h: [0.0001, 0.0001, 0.0001]
    scale_factor_ppm: [1.0, 1.0, 1.0]
    misalignment_arcsec: {xz: 2.0, yz: 2.0}
    arw_deg_sqrt_h: 0.00001
  accel:
    bias_ug: [1.0, 1.0, 1.0]
    vrw_ug_sqrt_hz: 1.0
