"""Levitate the simulated spindle: amb_driver (lockstep, built-in simulator) and amb_stabilizer (LQGi),
the graph of ``amb_bringup.graph.levitate_graph``.

    ros2 launch amb_bringup levitate.launch.py controller_file:=/path/to/lqgi.npz [spin_hz:=100.0] \\
        [seed:=0] [params_file:=...]

``params_file`` (default: the shipped config/levitate.yaml) is applied after the graph's parameters.
Make the controller file first: ``ros2 run amb_control design reduce-rig --out model.npz`` and
``ros2 run amb_control design lqgi --model model.npz --out lqgi.npz``.
"""

from amb_bringup.graph import levitate_launch_description


def generate_launch_description():
    return levitate_launch_description()
