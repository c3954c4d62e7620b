"""The graph's topic contract without ROS: names, message types, frames, who publishes what.

Shared by the nodes (``nodes/contract.py`` adds the QoS) and the bag layer, which must not import
rclpy; the README tabulates it.  Remapping with ``-r`` changes a name at run time, not here.
"""

TOPIC_IMU = "/ssins/imu"
TOPIC_GIMBAL_ANGLES = "/ssins/gimbal/angles"
TOPIC_GIMBAL_COMMAND = "/ssins/gimbal/command"
#: four-gimbal platform scenarios (``platform:``) only
TOPIC_COMAG_SIGNAL = "/ssins/comag/signal"
TOPIC_GIMBAL_PICKOFFS = "/ssins/gimbal/pickoffs"
TOPIC_GIMBAL_RATES = "/ssins/gimbal/rates"
PLATFORM_TOPICS = (TOPIC_COMAG_SIGNAL, TOPIC_GIMBAL_PICKOFFS, TOPIC_GIMBAL_RATES)
TOPIC_NAV_FIX = "/ssins/nav/fix"
TOPIC_NAV_VELOCITY = "/ssins/nav/velocity"
TOPIC_NAV_ATTITUDE = "/ssins/nav/attitude"
TOPIC_TRUTH_FIX = "/ssins/truth/fix"
TOPIC_TRUTH_VELOCITY = "/ssins/truth/velocity"
TOPIC_TRUTH_ATTITUDE = "/ssins/truth/attitude"
TOPIC_ERROR_POSITION = "/ssins/error/position"
TOPIC_ERROR_ANALYTIC = "/ssins/error/analytic"
TOPIC_REPLAY_GYRO = "/ssins/replay/gyro"
TOPIC_ACK = "/ssins/flow/ack"
#: end of stream: the producer (sensor_simulator, bag play) says its last sample is out (std_msgs/Header:
#: stamp = that sample's stamp, frame_id = the producer's node name; latched); consumers finish and exit
TOPIC_END = "/ssins/flow/end"
TOPIC_SCENARIO = "/ssins/scenario"
TOPIC_RUN = "/ssins/run"
TOPIC_DIAGNOSTICS = "/diagnostics"
TOPIC_CLOCK = "/clock"

FRAME_STABLE_ELEMENT = "stable_element"
FRAME_NED = "ned"
FRAME_ERROR = "north_east_up"

#: how a node that stops for a foreign data source begins its error (the launcher lists the source)
FOREIGN_FAILURE = "foreign data source in this run: "

IMU = "sensor_msgs/msg/Imu"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"

#: topic -> ROS 2 message type
TOPIC_TYPES = {
    TOPIC_IMU: IMU,
    TOPIC_GIMBAL_ANGLES: VECTOR3_STAMPED,
    TOPIC_GIMBAL_COMMAND: VECTOR3_STAMPED,
    TOPIC_COMAG_SIGNAL: VECTOR3_STAMPED,
    TOPIC_GIMBAL_PICKOFFS: VECTOR3_STAMPED,
    TOPIC_GIMBAL_RATES: VECTOR3_STAMPED,
    TOPIC_NAV_FIX: NAVSATFIX,
    TOPIC_NAV_VELOCITY: VECTOR3_STAMPED,
    TOPIC_NAV_ATTITUDE: VECTOR3_STAMPED,
    TOPIC_TRUTH_FIX: NAVSATFIX,
    TOPIC_TRUTH_VELOCITY: VECTOR3_STAMPED,
    TOPIC_TRUTH_ATTITUDE: VECTOR3_STAMPED,
    TOPIC_ERROR_POSITION: VECTOR3_STAMPED,
    TOPIC_ERROR_ANALYTIC: VECTOR3_STAMPED,
    TOPIC_REPLAY_GYRO: IMU,
    TOPIC_ACK: "std_msgs/msg/Header",
    TOPIC_END: "std_msgs/msg/Header",
    TOPIC_SCENARIO: "std_msgs/msg/String",
    TOPIC_RUN: "std_msgs/msg/String",
    TOPIC_DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    TOPIC_CLOCK: "rosgraph_msgs/msg/Clock",
}

#: topics stamped with IMU sample end times (k+1) dt: one message per sample or per navigation step
SAMPLE_STAMPED_TOPICS = (TOPIC_IMU, TOPIC_GIMBAL_ANGLES, TOPIC_GIMBAL_COMMAND, *PLATFORM_TOPICS, TOPIC_NAV_FIX,
                         TOPIC_NAV_VELOCITY, TOPIC_NAV_ATTITUDE, TOPIC_TRUTH_FIX, TOPIC_TRUTH_VELOCITY,
                         TOPIC_TRUTH_ATTITUDE, TOPIC_ERROR_POSITION, TOPIC_ERROR_ANALYTIC,
                         TOPIC_REPLAY_GYRO, TOPIC_CLOCK)

def topic_frames(sensor: str = FRAME_STABLE_ELEMENT, ned: str = FRAME_NED, error: str = FRAME_ERROR) -> dict:
    """frame_id of the messages on each sample-stamped topic (nodes and the recorder drop other frames):
    ``sensor`` the stable element (p-frame), ``ned`` local north-east-down, ``error`` north-east-up."""
    frames = {topic: sensor for topic in (TOPIC_IMU, TOPIC_GIMBAL_ANGLES, TOPIC_GIMBAL_COMMAND, TOPIC_NAV_FIX,
                                          TOPIC_TRUTH_FIX, TOPIC_REPLAY_GYRO, *PLATFORM_TOPICS)}
    frames.update({TOPIC_NAV_VELOCITY: ned, TOPIC_NAV_ATTITUDE: ned, TOPIC_TRUTH_VELOCITY: ned,
                   TOPIC_TRUTH_ATTITUDE: ned, TOPIC_ERROR_POSITION: error, TOPIC_ERROR_ANALYTIC: error})
    return frames


#: the default frames (the node parameters sensor_frame_id, ned_frame_id, error_frame_id change them)
TOPIC_FRAMES = topic_frames()

#: the node names of the graph and who may publish each data topic (a run's own publishers)
SIMULATOR, CONTROLLER, MECHANIZATION, MONITOR = "sensor_simulator", "gimbal_controller", "mechanization", \
    "error_monitor"
RECORDER, REPLAY, PLAY = "bag_recorder", "bag_replay", "bag_play"
PUBLISHERS = {
    TOPIC_IMU: {SIMULATOR, PLAY},
    TOPIC_GIMBAL_ANGLES: {SIMULATOR, PLAY},
    TOPIC_COMAG_SIGNAL: {SIMULATOR, PLAY},
    TOPIC_GIMBAL_PICKOFFS: {SIMULATOR, PLAY},
    TOPIC_GIMBAL_RATES: {SIMULATOR, PLAY},
    TOPIC_TRUTH_FIX: {SIMULATOR, PLAY},
    TOPIC_TRUTH_VELOCITY: {SIMULATOR, PLAY},
    TOPIC_TRUTH_ATTITUDE: {SIMULATOR, PLAY},
    TOPIC_CLOCK: {SIMULATOR, PLAY},
    TOPIC_GIMBAL_COMMAND: {CONTROLLER, PLAY},
    TOPIC_NAV_FIX: {MECHANIZATION, PLAY},
    TOPIC_NAV_VELOCITY: {MECHANIZATION, PLAY},
    TOPIC_NAV_ATTITUDE: {MECHANIZATION, PLAY},
    TOPIC_ERROR_POSITION: {MONITOR, PLAY},
    TOPIC_ERROR_ANALYTIC: {MONITOR, PLAY},
    TOPIC_REPLAY_GYRO: {REPLAY, PLAY},
    TOPIC_END: {SIMULATOR, PLAY},
}
#: the graph's internal flow control: not recorded unless asked for, never played
FLOW_TOPICS = (TOPIC_ACK, TOPIC_END)
