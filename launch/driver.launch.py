"""Launch the mecbot driver with its parameter file; `port:=...` overrides the device."""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    """Driver node, parameters from config/driver.yaml, port and namespace as arguments."""
    params = os.path.join(get_package_share_directory('mecbot'), 'config', 'driver.yaml')
    return LaunchDescription([
        DeclareLaunchArgument('port', default_value='/dev/ttyACM0',
                              description='serial device of the robot'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace for a second robot'),
        Node(
            package='mecbot',
            executable='driver',
            name='mecbot_driver',
            namespace=LaunchConfiguration('namespace'),
            parameters=[params, {'port': LaunchConfiguration('port')}],
            output='screen',
            emulate_tty=True,
        ),
    ])
