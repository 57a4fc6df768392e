"""The QoS profiles of the graph's topics, in one place so publishers and subscribers agree.

Per-sample topics (/amb/sensors, /amb/currents, references, corrections, excitation) are reliable
and transient-local. Transient-local matters because DDS matches the two ends of a topic
separately: a writer can see a reader (and start publishing) before that reader has matched the
writer, and a reader drops data from writers it has not matched yet. A transient-local reader asks
for the writer's history when it matches, so nothing published in between is lost, provided the
writer's history is deep enough to cover the gap on a loaded machine.
"""

from pathlib import Path

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

_DEEP = 10_000  # samples: 1 s at 10 kHz, several seconds of a lockstep graph in Python


def _per_sample(depth: int) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


# Publishers of per-sample topics: a deep history, for readers that match late.
SAMPLE_QOS = _per_sample(_DEEP)

# The loop partners' readers (the stabilizer's /amb/sensors, the rectifier controller's): in
# lockstep one message is outstanding at a time, and a partner that joins a running graph must act
# on the latest sample, not replay the history.
LOCKSTEP_QOS = _per_sample(10)

# A driver's command reader: deep like the writers' histories, so that no writer's burst (a
# stranger's history delivered when it matches, a backlog after a stall) can push the controller's
# answer out of the queue before the driver has taken it; commands for other samples are refused.
COMMAND_QOS = _per_sample(_DEEP)
# Readers that must see every sample without pacing the loop (experiment runners, recorders,
# monitors, and the stabilizer's reference, correction and excitation inputs). Fast DDS fills the
# queue from its own threads, so a Python callback that falls behind catches up later.
MONITOR_QOS = _per_sample(_DEEP)

# Events (/amb/fault, switch events): reliable and latched for late joiners.
EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)

# /clock from a lockstep driver: reliable with the deep history, so a recorder that matches late
# still gets every tick. Nodes on simulated time read it best-effort and volatile (rclpy's time
# source), which this profile serves too, without replaying its history to them.
CLOCK_QOS = SAMPLE_QOS


def fastdds_profile_path() -> Path:
    """The installed Fast DDS profile of the graph (``config/fastdds_graph.xml``: discovery and
    heartbeat timings), which ``scripts/env.sh`` exports as ``FASTRTPS_DEFAULT_PROFILES_FILE``."""
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("amb_driver")) / "config" / "fastdds_graph.xml"
