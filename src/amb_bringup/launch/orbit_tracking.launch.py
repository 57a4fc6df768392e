"""Track an orbit with a plug-in add-on (sec. 3.4): amb_driver, amb_stabilizer, amb_addon and
amb_reference in lockstep with the fault monitor of sec. 4.4 beside them, the graph of
``amb_bringup.graph.orbit_tracking_graph`` (what ``experiment table3`` runs, with a monitor).

    ros2 launch amb_bringup orbit_tracking.launch.py controller_file:=lqgi.npz design_file:=addon.npz \\
        mode:=repetitive spin_hz:=200.0 orbit_hz:=200.0

``ros2 launch amb_bringup orbit_tracking.launch.py -s`` lists every argument (the orbit, the
monitor's ``residual_threshold_m`` or ``residual_thresholds_file``, ``seed``, ``params_file``).
Make the files first: ``design lqgi`` (or ``identify run`` and ``design lqgi`` from its model), then
``design repetitive --model M --controller C --out addon.npz``. Switch while running with
``ros2 param set /amb_addon mode peak`` (if the file holds a peak design) or ``mode off``.
"""

from amb_bringup.graph import orbit_tracking_launch_description


def generate_launch_description():
    return orbit_tracking_launch_description()
