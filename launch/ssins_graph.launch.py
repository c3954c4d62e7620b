"""Launch the space_stable_ins node graph (ROS 2 Jazzy)."""
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

PACKAGE = 'space_stable_ins'


def generate_launch_description():
    default_params = PathJoinSubstitution(
        [FindPackageShare(PACKAGE), 'config', 'default.yaml'])
    params_file = LaunchConfiguration('params_file')

    def node(executable, use_sim_time=True):
        return Node(
            package=PACKAGE,
            executable=executable,
            name=executable,
            output='screen',
            parameters=[params_file, {'use_sim_time': use_sim_time}],
        )

    return LaunchDescription([
        DeclareLaunchArgument(
            'params_file', default_value=default_params,
            description='YAML parameter file for all space_stable_ins nodes'),
        # sensor_simulator publishes /clock, so it runs on wall time.
        node('sensor_simulator', use_sim_time=False),
        node('gimbal_controller'),
        node('mechanization'),
        node('error_monitor'),
        node('bag_recorder'),
    ])
