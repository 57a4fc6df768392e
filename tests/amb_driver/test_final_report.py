"""A node's final report (``NodeDiagnostics.final``): sent last, with the node's publication counts,
and the node waits until a reader in another process has acknowledged everything it published."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest
import rclpy
from std_msgs.msg import Int64

from amb_driver.framework.diagnostics import OK, Health, NodeDiagnostics, create_counted_publisher
from amb_driver.framework.qos import SAMPLE_QOS

pytestmark = pytest.mark.ros

READER = """
import sys, time
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import Int64
from amb_driver.framework.diagnostics import DIAGNOSTICS_QOS, FINAL_KEY, PUBLISHED_PREFIX
from amb_driver.framework.qos import MONITOR_QOS
rclpy.init()
node = rclpy.create_node("final_report_reader")
got, final = [], []
node.create_subscription(Int64, "/final_report_probe", lambda m: got.append(m.data), MONITOR_QOS)
def report(msg):
    values = {kv.key: kv.value for s in msg.status for kv in s.values}
    if values.get(FINAL_KEY) == "true":
        final.append(values)
node.create_subscription(DiagnosticArray, "/diagnostics", report, DIAGNOSTICS_QOS)
end = time.monotonic() + 60.0
while not final and time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
linger = time.monotonic() + 3.0  # stay matched while the writer waits for the acknowledgement
while time.monotonic() < linger:
    rclpy.spin_once(node, timeout_sec=0.05)
print(len(got), sorted(set(got)) == list(range(len(got))), final[0][PUBLISHED_PREFIX + "/final_report_probe"] if final else -1)
"""


def test_final_report_waits_until_a_reader_in_another_process_has_every_sample():
    """With the shipped Fast DDS profile (a heartbeat every 0.1 s) the reader acknowledges within
    ``FINAL_ACK_S`` (1 s, ten heartbeats: load delays the answer, it does not skip heartbeats); with
    Fast DDS's default 3 s heartbeat ``final`` would return False. 5000 samples in one burst: the
    reader still has every one, in order, and the final report counts them."""
    reader = subprocess.Popen([sys.executable, "-c", READER], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("final_report_writer", context=context)
        diagnostics = NodeDiagnostics(node, "final report probe", lambda: Health(OK, "probing"), period_s=60.0)
        pub = create_counted_publisher(node, Int64, "/final_report_probe", SAMPLE_QOS)
        end = time.monotonic() + 60.0
        while (pub.get_subscription_count() < 1 or node.count_subscribers("/diagnostics") < 1) \
                and time.monotonic() < end:
            time.sleep(0.02)
        assert pub.get_subscription_count() == 1, "the reader process did not match within 60 s"
        for i in range(5000):
            pub.publish(Int64(data=i))
        assert diagnostics.final() is True
        node.destroy_node()
    except BaseException:
        reader.kill()  # a failed writer leaves no reader process behind
        raise
    finally:
        rclpy.shutdown(context=context)
    out, err = reader.communicate(timeout=90)
    assert reader.returncode == 0, err
    received, in_order, counted = out.split()
    assert (int(received), in_order, int(counted)) == (5000, "True", 5000)
