"""Track an orbit with a plug-in add-on (sec. 3.4): amb_driver, amb_stabilizer, amb_addon and
amb_reference in lockstep, the graph that ``experiment table3`` runs, with the fault monitor of
sec. 4.4 beside it (``residual_threshold_m``: the threshold ``experiment faults`` calibrates, or
``residual_thresholds_file``: the per-controller table ``experiment swap|faults --record DIR`` write).

    ros2 launch amb_control orbit_tracking.launch.py controller_file:=lqgi.npz addon_file:=addon.npz \\
        mode:=repetitive spin_hz:=200.0 orbit_hz:=200.0

Make the files first: ``design lqgi`` (or ``identify run`` and ``design lqgi`` from its model), then
``design repetitive --model M --controller C --out addon.npz``. Switch while running with
``ros2 param set /amb_addon mode peak`` (if the file holds a peak design) or ``mode off``.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def generate_launch_description() -> LaunchDescription:
    arg = LaunchConfiguration
    args = [
        DeclareLaunchArgument("controller_file", description="LQGi design file written by `design lqgi`"),
        DeclareLaunchArgument("addon_file", description="add-on design file written by `design repetitive|peak|phase_comp`"),
        DeclareLaunchArgument("mode", default_value="repetitive", description="off, repetitive, peak or phase_comp"),
        DeclareLaunchArgument("spin_hz", default_value="200.0", description="spin setpoint, Hz"),
        DeclareLaunchArgument("orbit_hz", default_value="200.0", description="orbit frequency, Hz (a multiple of the spin)"),
        DeclareLaunchArgument("amplitude_m", default_value="7.5e-6", description="orbit amplitude, m"),
        DeclareLaunchArgument("shape", default_value="circle", description="circle or oval"),
        DeclareLaunchArgument("motion", default_value="rotational", description="rotational or translational"),
        DeclareLaunchArgument("sync", default_value="encoder", description="encoder (spinning) or time (standstill)"),
        DeclareLaunchArgument("residual_threshold_m", default_value="3e-6",
                              description="fault monitor threshold, m (from `experiment faults`)"),
        DeclareLaunchArgument("residual_thresholds_file", default_value="",
                              description="fault monitor thresholds per controller file ('' for none)"),
    ]
    sim = {"use_sim_time": True}
    return LaunchDescription(args + [
        Node(package="amb_driver", executable="amb_driver_node", name="amb_driver", output="screen",
             parameters=[{"spin_setpoint_hz": ParameterValue(arg("spin_hz"), value_type=float),
                          "wait_for_subscribers": 4}]),
        Node(package="amb_control", executable="amb_stabilizer_node", name="amb_stabilizer", output="screen",
             parameters=[sim, {"controller_file": arg("controller_file"), "correction_lockstep": True,
                               "reference_lockstep": True}]),
        Node(package="amb_control", executable="amb_addon_node", name="amb_addon", output="screen",
             parameters=[sim, {"design_file": arg("addon_file"), "mode": arg("mode"), "reference_lockstep": True}]),
        Node(package="amb_control", executable="amb_reference_node", name="amb_reference", output="screen",
             parameters=[sim, {"frequency_hz": ParameterValue(arg("orbit_hz"), value_type=float),
                               "amplitude_m": ParameterValue(arg("amplitude_m"), value_type=float),
                               "shape": arg("shape"), "motion": arg("motion"), "sync": arg("sync")}]),
        Node(package="amb_control", executable="fault_monitor_node", name="amb_fault_monitor", output="screen",
             parameters=[sim, {"controller_file": arg("controller_file"),
                               "residual_threshold_m": ParameterValue(arg("residual_threshold_m"), value_type=float),
                               "residual_thresholds_file": ParameterValue(arg("residual_thresholds_file"),
                                                                          value_type=str)}]),
    ])
