"""Recorder throughput: publish JointState at a fixed rate into the stack's mcap_recorder, count what the bag holds.

    flood.py --rate 20000 --seconds 2 --bag /tmp/flood   # prints {"sent", "recorded", "achieved"} as JSON

The recorder runs as its own process, as in the graph (reliable, its default queue depth);
the publisher waits for the match, sends rate x seconds messages paced in 1 ms batches, then
stops the recorder with SIGINT, as `hfc run` does, and counts the messages in the MCAP file.
"""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

TOPIC = "/flood"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=int, required=True, help="messages per second")
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--bag", required=True)
    args = parser.parse_args(argv)

    import rclpy
    from mcap.reader import make_reader
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from hybrid_force_control.graph import executable, ros_environment

    rec = subprocess.Popen([str(executable("mcap_recorder")), "--ros-args", "-p", f"bag_path:={args.bag}", "-p", f"topics:=[{TOPIC}]"],
                           env=ros_environment(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rclpy.init()
    try:
        node = rclpy.create_node("flood")
        pub = node.create_publisher(JointState, TOPIC, QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE))
        deadline = time.monotonic() + 30.0
        while pub.get_subscription_count() < 1:
            rclpy.spin_once(node, timeout_sec=0.05)
            if time.monotonic() > deadline:
                raise RuntimeError("the recorder did not subscribe within 30 s")
        time.sleep(0.5)
        msg = JointState()
        msg.name = ["joint1", "joint2"]
        msg.position, msg.velocity, msg.effort = [0.1, 0.2], [0.3, 0.4], [0.5, 0.6]
        total = int(args.rate * args.seconds)
        t0 = time.perf_counter()
        for i in range(total):
            target = t0 + i / args.rate
            while time.perf_counter() < target:
                pass
            msg.header.stamp.sec = i
            pub.publish(msg)
        achieved = total / (time.perf_counter() - t0)
        time.sleep(1.0)
    finally:
        rclpy.try_shutdown()
        rec.send_signal(signal.SIGINT)
        try:
            rec.wait(timeout=60)
        except subprocess.TimeoutExpired:
            rec.kill()
    recorded = 0
    for path in Path(args.bag).glob("*.mcap"):
        with path.open("rb") as fh:
            recorded += sum(1 for _ in make_reader(fh).iter_messages(topics=[TOPIC]))
    print(json.dumps({"sent": total, "recorded": recorded, "achieved": achieved}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
