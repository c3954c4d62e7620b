# The paper's error budget for a 7-day (168 h) batch study: ssins run config/paper_168h.yaml
name: paper_168h
start: {latitude_deg: 40.0, longitude_deg: 116.3, altitude_m: -100.0}
duration_h: 168.0
imu_rate_hz: 200.0
nav_rate_hz: 10.0
output_interval_s: 60.0
seed: 1
damping: {vertical: true, vertical_tau_s: 100.0, horizontal: false}
errors:
  input_model: paper
  gyro:
    bias_deg_h: [0.0001, 0.0001, 0.0001]
    scale_factor_ppm: [1.0, 1.0, 1.0]
    misalignment_arcsec: {xz: 2.0, yz: 2.0}
  accel:
    bias_ug: [1.0, 1.0, 1.0]
