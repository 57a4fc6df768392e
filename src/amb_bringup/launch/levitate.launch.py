"""Levitate the simulated spindle: amb_driver (lockstep, built-in simulator) and amb_stabilizer (LQGi).

    ros2 launch amb_driver levitate.launch.py controller_file:=/path/to/lqgi.npz [params_file:=...]

Make the controller file first: `ros2 run amb_control design reduce-rig --out model.npz` and
`ros2 run amb_control design lqgi --model model.npz --out lqgi.npz`.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    default_params = os.path.join(get_package_share_directory("amb_bringup"), "config", "levitate.yaml")
    params_file = LaunchConfiguration("params_file")
    controller_file = LaunchConfiguration("controller_file")
    return LaunchDescription([
        DeclareLaunchArgument("params_file", default_value=default_params,
                              description="parameters of amb_driver and amb_stabilizer"),
        DeclareLaunchArgument("controller_file", description="LQGi design file written by `design lqgi`"),
        Node(package="amb_driver", executable="amb_driver_node", name="amb_driver",
             parameters=[params_file], output="screen"),
        Node(package="amb_control", executable="amb_stabilizer_node", name="amb_stabilizer",
             parameters=[params_file, {"controller_file": controller_file}], output="screen"),
    ])
