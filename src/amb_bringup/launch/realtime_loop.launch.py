"""The real-time loop on a real-time I/O target: one process hosting ``amb_loop``,
``amb_stabilizer`` and ``amb_addon`` as nodes of their own, the per-sample work in the loop's own
process, the topics decimated (``amb_bringup.loop_host``; ``amb_bringup.graph.realtime_loop_host``).

    ros2 launch amb_bringup realtime_loop.launch.py controller_file:=/path/to/lqgi.npz \\
        [design_file:=/path/to/addon.npz mode:=repetitive] [target_address:=127.0.0.1] [target_port:=47410] \\
        [local_port:=47411] [spin_hz:=0.0] [publish_every:=10] [rt_priority:=50 cpu_affinity:=1 rt_poll:=true] \\
        [params_file:=...]

A ``params_file`` has a section per node (``amb_addon: ros__parameters: ...``). On this machine the
reference target stands in for a rig (a test fixture and a bench tool):
``ros2 run amb_driver reference_target --start-on-answer`` (the rig's 10 kHz in real time).
"""

from amb_bringup.graph import realtime_loop_launch_description


def generate_launch_description():
    return realtime_loop_launch_description()
