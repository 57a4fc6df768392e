"""Levitate a spindle on a real-time I/O target: amb_driver (``backend target``, ``mode realtime``)
and amb_stabilizer (LQGi), the graph of ``amb_bringup.graph.target_graph``.

    ros2 launch amb_bringup target.launch.py controller_file:=/path/to/lqgi.npz \\
        [target_address:=127.0.0.1] [target_port:=47410] [local_port:=47411] [spin_hz:=0.0] [params_file:=...]

The target speaks docs/target_protocol.md; on this machine the reference target stands in for one
(a test fixture and a bench tool): ``ros2 run amb_driver reference_target --rate-factor 0.01``
(100 samples per wall second: this graph's processes exchange one message per sample).
"""

from amb_bringup.graph import target_launch_description


def generate_launch_description():
    return target_launch_description()
