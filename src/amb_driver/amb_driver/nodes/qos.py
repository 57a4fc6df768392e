"""The QoS profiles of the graph's topics, in one place so publishers and subscribers agree."""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

# Per-sample topics (/amb/sensors, /amb/currents, references, corrections, excitation): reliable,
# and transient-local with a deep history, so that a controller or recorder that joins after the
# driver started still receives every sample the driver waits on, and a slow subscriber is never
# overrun while the lockstep loop waits for it.
SAMPLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)

# Events (/amb/fault, switch events): reliable and latched for late joiners.
EVENT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
