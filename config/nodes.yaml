# ROS 2 parameters of the space_stable_ins node graph, with their defaults.
#
#   ros2 run space_stable_ins mechanization --ros-args --params-file config/nodes.yaml
#   .venv/bin/mechanization --ros-args --params-file config/nodes.yaml -p duration_h:=1.0
#
# Entries apply in file order: the node-specific sections below override "/**".
# Topics are the contract of nodes/contract.py (README "Topics"); remap with -r, e.g.
#   -r /ssins/imu:=/other/imu
# A wrong or unknown parameter makes a node log an error naming it and exit with status 2.

/**:
  ros__parameters:
    # Every node but sensor_simulator runs on the simulator's /clock.
    use_sim_time: true
    # Scenario (nodes/params.py, nodes/consumer.py), the same for every node:
    # scenario_file: a YAML file or a shipped name; default: the installed default scenario for
    #   sensor_simulator and bag_replay, the stream's (the latched /ssins/scenario) for the consumers
    duration_h: 0.0       # > 0 overrides the scenario's duration (h)
    imu_rate_hz: 0.0      # > 0 overrides the IMU sample rate (Hz)
    nav_rate_hz: 0.0      # > 0 overrides the navigation rate (Hz); imu_rate must be a whole multiple
    run_id: ""            # set by `ssins graph`: the run's id; nodes of another run are reported as foreign
    run_members: [""]     # set by `ssins graph`: users' plain nodes of the run (never foreign)
    # header.frame_id of what the nodes publish and expect (REP-105 names, REP-145 sensor frame); set
    # them here for every node at once: a message in another frame is dropped and counted
    sensor_frame_id: stable_element   # IMU, gimbal angles and commands, replay drift, fixes (p-frame)
    ned_frame_id: ned                 # velocities and attitudes (local north-east-down)
    error_frame_id: north_east_up     # position errors: x north, y east, z up (m)

sensor_simulator:
  ros__parameters:
    use_sim_time: false   # it publishes /clock: must run on wall time
    # realtime: sample k at wall time t0 + k dt / real_time_factor, nothing waits for consumers.
    # lockstep (ssins graph, the launch file): the credit window, deterministic: sample k is
    # published when every consumer has acked sample k - window_samples (consumers ack on
    # /ssins/flow/ack, frame_id = node name; they say hello with stamp 0 before the first sample).
    pacing: realtime
    real_time_factor: 1.0
    start_handshake: false       # realtime: wait for the consumers' hello before the first sample (ssins graph)
    realtime_priority: 10        # realtime: SCHED_FIFO priority (else nice -10, if permitted); 0 leaves it alone
    consumers: [gimbal_controller, mechanization, error_monitor, bag_recorder]
    window_samples: 200          # >= IMU samples per navigation step
    # servo: auto = closed loop on the gimbal_controller's commands while one publishes, else an
    # ideal servo (as the batch engine); closed_loop; ideal; open_loop (zero torque)
    servo: auto
    command_delay_samples: 0     # lockstep: the command computed from sample j is applied at j + delay; 0: the
                                 # scenario's platform.servo.command_delay_samples (without platform: 10)
    use_replay: false            # wait for the additive gyro drift of sample k on /ssins/replay/gyro
    start_timeout_s: 30.0        # consumers must say hello within this (else exit status 1)
    start_settle_s: 0.25         # then all ready and matched this long before the first sample (0 in one process)
    finish_timeout_s: 60.0       # ... and ack the last sample within this after it
    clock_rate_hz: 0.0           # /clock per sim second; 0 = the navigation rate
    gimbal_angles_every_samples: 0   # /ssins/gimbal/angles period in samples; 0 = once per navigation step
    diagnostics_period_s: 60.0   # /diagnostics period, sim seconds (and at the end)
    plant_inertia: 0.05          # kg m^2, stable-element inertia per axis (= servo_inertia)
    plant_friction: 0.001        # N m s/rad, bearing friction against the hull

gimbal_controller:
  ros__parameters:
    servo_bandwidth_hz: 1.0      # PID per stable-element axis (core/servo.py ServoGains)
    servo_zeta: 0.7
    servo_integral_ratio: 0.1    # w_i / w_n
    servo_inertia: 0.05          # kg m^2, must match the simulator's plant_inertia
    ack_every: 20                # Header ack every N IMU messages (and 0.1 s after the last)
    gimbal_lock_warn_deg: 80.0   # warn when |middle gimbal angle| (platform: inner) exceeds this
    diagnostics_period_s: 60.0   # sim seconds

mechanization:
  ros__parameters:
    max_gap_samples: 200         # a stamp gap up to this is filled (hold last sample); larger: dropped
    diagnostics_period_s: 60.0   # sim seconds

error_monitor:
  ros__parameters:
    summary_period_s: 60.0       # /diagnostics summary period, sim seconds (and at the end)
    summary_file: ""             # if set: the summary as JSON (atomic write) each time it is published

bag_recorder:
  ros__parameters:
    # output: run.mcap              # required: the bag (a new rosbag2 directory)
    storage: mcap                # mcap | sqlite3
    # topics: [...]                # default: every topic of the graph; /ssins/imu and /ssins/scenario are
    #                              # taken (acks, checks) even when left out, just not recorded
    flush_s: 1.0                 # crash safety: the bag is flushed this often (wall s)
    ack_every: 20                # lockstep: ack every N recorded IMU messages
    final_timeout_s: 10.0        # the last ack waits this long for the stamped outputs of the last sample
    ready_timeout_s: 10.0        # hello after this even if some publisher is not matched
    drain_s: 1.0                 # after a stop signal: keep taking in-flight messages this long
    poll_s: 0.005                # the drain loop's poll period

bag_play:
  ros__parameters:
    # bag: run.mcap                 # required: a recorded run (graph or batch bag); docs/bag_play.md
    topics: [/ssins/scenario, /ssins/imu, /ssins/gimbal/angles, /ssins/truth/fix, /ssins/truth/velocity, /ssins/truth/attitude]
    exclude_topics: [""]         # [""]: none
    regex: ""                    # also play the topics whose whole name matches (topics: [""] -> only these)
    exclude_regex: ""
    pacing: rate                 # rate: bag time x rate against wall time; lockstep: credit window
    rate: 1.0                    # 0: as fast as possible (no flow control)
    loop: false
    start_offset_s: 0.0          # after the bag's first message
    playback_duration_s: -1.0    # < 0: no limit
    playback_until_s: -1.0       # bag time; < 0: no limit
    playback_until_ns: -1
    delay_s: 0.0                 # before each pass (wall s)
    clock_hz: 100.0              # /clock per wall second (rate pacing) or per bag second; 0: none
    start_paused: false          # ~/resume, ~/toggle_paused, ~/play_next (std_srvs/Trigger) or the space key
    keyboard_controls: true
    qos_profile_overrides_path: ""
    read_ahead_queue_size: 1000
    restamp: false               # true: header stamps = the play clock (bag time)
    wait_for_subscribers: [""]   # rate pacing: these nodes subscribed before the first message
    min_subscribers: 1           # rate pacing: matched subscribers per played data topic before it (0: no wait)
    consumers: [mechanization, error_monitor, bag_recorder]
    window_samples: 200
    start_timeout_s: 30.0
    finish_timeout_s: 60.0

bag_replay:
  ros__parameters:
    # Raw-data replay (Sect. 5.2): the scenario's `replay:` mapping, with overrides.
    # Start it together with sensor_simulator -p use_replay:=true.
    bag: ""                      # overrides replay.file
    topic: ""                    # overrides replay.topic
    level_deg_h: 0.0             # > 0 overrides replay.level_deg_h
    window_samples: 400          # never more than this ahead of the simulator's /ssins/imu
    simulator_node: sensor_simulator
    wait_for_subscribers: [""]   # more nodes that must subscribe before the first sample (ssins graph: the recorder)
    start_timeout_s: 60.0
    finish_timeout_s: 60.0
    diagnostics_period_s: 60.0
