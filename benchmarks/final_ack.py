"""How long a node that ends waits until a reader in another process acknowledges its last message,
with the shipped Fast DDS profile (config/fastdds_graph.xml, a heartbeat every 0.1 s) and with Fast
DDS's defaults (every 3 s), side by side.

Every node's final report waits for this (``NodeDiagnostics.final``, up to ``FINAL_ACK_S``) so that
a recorder or probe that lags does not lose the samples still in flight when the process goes. Per
configuration, a reader process subscribes to a topic with the graph's per-sample QoS; a writer
process publishes ``--messages`` messages and then, ``--rounds`` times, times
``wait_for_all_acked`` and publishes ten more. Medians and their ratio are printed.

Run inside ``source scripts/env.sh``: ``python benchmarks/final_ack.py [--rounds 5]``; the last line
is one JSON object. The two ends use ``ROS_DOMAIN_ID`` from ``--domain`` on localhost.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

READER = """
import sys, time
import rclpy
from std_msgs.msg import Int64
from amb_driver.framework.qos import MONITOR_QOS
rclpy.init()
node = rclpy.create_node("final_ack_reader")
got = []
node.create_subscription(Int64, "/final_ack", lambda m: got.append(m.data), MONITOR_QOS)
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
print(len(got))
"""

WRITER = """
import sys, time
import rclpy
from rclpy.duration import Duration
from std_msgs.msg import Int64
from amb_driver.framework.qos import SAMPLE_QOS
rclpy.init()
node = rclpy.create_node("final_ack_writer")
pub = node.create_publisher(Int64, "/final_ack", SAMPLE_QOS)
messages, rounds = int(sys.argv[1]), int(sys.argv[2])
end = time.monotonic() + 30.0
while pub.get_subscription_count() < 1 and time.monotonic() < end:
    time.sleep(0.01)
if pub.get_subscription_count() < 1:
    sys.exit("no reader matched within 30 s")
time.sleep(0.5)
for i in range(messages):
    pub.publish(Int64(data=i))
for _ in range(rounds):
    t0 = time.monotonic()
    acked = pub.wait_for_all_acked(Duration(seconds=10))
    print(time.monotonic() - t0 if acked else float("nan"))
    for i in range(10):
        pub.publish(Int64(data=i))
"""



def ack_waits(profile: Path | None, domain: int, messages: int, rounds: int) -> list[float]:
    """Seconds from each round's last publish to the reader's acknowledgement."""
    env = {k: v for k, v in os.environ.items() if k != "FASTRTPS_DEFAULT_PROFILES_FILE"}
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    if profile is not None:
        env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(profile)
    reader = subprocess.Popen([sys.executable, "-c", READER, str(15.0 + 11.0 * rounds)], env=env,
                              stdout=subprocess.PIPE, text=True)
    try:
        done = subprocess.run([sys.executable, "-c", WRITER, str(messages), str(rounds)], env=env,
                              capture_output=True, text=True, timeout=60 + 11 * rounds)
    finally:
        reader.kill()
        reader.wait()
    if done.returncode != 0:
        raise RuntimeError(done.stderr[-2000:])
    waits = [float(line) for line in done.stdout.split()]
    if len(waits) != rounds or any(w != w for w in waits):
        raise RuntimeError(f"a round was not acknowledged within 10 s: {waits}")
    return waits


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--messages", type=int, default=2000)
    parser.add_argument("--domain", type=int, default=97)
    args = parser.parse_args(argv)
    if args.rounds < 1:
        parser.error("--rounds: must be at least 1")
    if args.messages < 1:
        parser.error("--messages: must be at least 1")
    if not 0 <= args.domain <= 101:
        parser.error("--domain: must be in [0, 101]")

    from amb_driver.framework.qos import fastdds_profile_path

    runs = {"profile": ack_waits(fastdds_profile_path(), args.domain, args.messages, args.rounds),
            "fastdds_defaults": ack_waits(None, args.domain, args.messages, args.rounds)}
    medians = {k: statistics.median(v) for k, v in runs.items()}
    for k, v in runs.items():
        print(f"last message acknowledged, {k}: median {medians[k]:.3f} s (rounds {', '.join(f'{x:.3f}' for x in v)})")
    print(json.dumps({"ack_wait_s_profile": round(medians["profile"], 4),
                      "ack_wait_s_fastdds_defaults": round(medians["fastdds_defaults"], 4),
                      "ratio": round(medians["profile"] / medians["fastdds_defaults"], 4)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
