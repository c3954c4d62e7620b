# Full random error model (used by bench/bench_batch.py): 168 h, IMU at 200 Hz.
name: full_random
start: {latitude_deg: 40.0, longitude_deg: 116.3, altitude_m: -100.0}
duration_h: 168.0
imu_rate_hz: 200.0
nav_rate_hz: 10.0
output_interval_s: 60.0
seed: 7
errors:
  input_model: paper
  gyro:
    bias_deg_h: [0.0001, 0.0001, 0.0001]
    scale_factor_ppm: [1.0, 1.0, 1.0]
    misalignment_arcsec: {xy: 1.0, xz: 2.0, yx: 1.0, yz: 2.0, zx: 1.0, zy: 1.0}
    arw_deg_sqrt_h: 0.00001
    bias_instability_deg_h: 0.00005
    bias_instability_tau_s: 3600.0
    rrw_deg_h_sqrt_h: 0.000001
  accel:
    bias_ug: [1.0, 1.0, 1.0]
    scale_factor_ppm: [10.0, 10.0, 10.0]
    misalignment_arcsec: {xy: 5.0, xz: 5.0, yx: 5.0, yz: 5.0, zx: 5.0, zy: 5.0}
    vrw_ug_sqrt_hz: 1.0
    bias_instability_ug: 0.5
    bias_instability_tau_s: 3600.0
    rrw_ug_sqrt_s: 0.001
