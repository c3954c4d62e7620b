# The four-gimbal platform (Sect. 3.1) on a submarine holding station near the surface in a moderate sea:
# the base scenario of `ssins study bandwidth` (which sweeps platform.comagnetometer.mode and
# bandwidth_hz and designs the servo for each).  No instrument errors: what the study reports is the
# platform's own contribution.  Users' units; SI inside.
name: platform_sea_state
start: {latitude_deg: 40.0, longitude_deg: 116.3, altitude_m: -20.0}
motion:
  speed_mps: 0.0           # holding station: the gimbal geometry stays fixed to the Earth
  course_deg: 0.0
  roll_amp_deg: 10.0        # peak roll rate 6.3 deg/s: beyond the comagnetometer's +-5 deg/s
  roll_period_s: 10.0
  pitch_amp_deg: 3.0
  pitch_period_s: 7.0
  yaw_amp_deg: 2.0
  yaw_period_s: 12.0
duration_h: 1.0
imu_rate_hz: 1000.0         # servo rate = IMU rate (the 1 kHz of the angle mode, Sect. 3.2)
nav_rate_hz: 10.0
output_interval_s: 60.0
seed: 3
errors: {}
platform:
  gimbals: 4
  inertia_kg_m2: [0.1, 0.1, 0.1]
  viscous_friction_nms: 0.005
  coulomb_friction_nm: 0.02
  torquer_limit_nm: 2.0
  unbalance_kg_m: [0.0, 0.0, 0.0001]      # 1e-3 N m at 1 g
  comagnetometer:
    mode: rate
    bandwidth_hz: 10.0                    # the prototype
    damping: 0.7
    range_deg_s: 5.0                      # the prototype
    range_deg: 1.0                        # angle mode (assumption)
    rate_noise_deg_sqrt_h: 0.000035       # Sect. 5.2: 0.01 deg/h RMS band-limited to 10 Hz
    angle_noise_arcsec_sqrt_hz: 0.0021    # angle mode: the rate-mode density times 1 s (assumption)
  servo:
    loop_hz: auto                         # highest loop frequency with 45 deg / 10 dB margins
    command_delay_samples: 1
