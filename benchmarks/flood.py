"""Recorder throughput: publish JointState at a fixed rate into the stack's mcap_recorder, count what the bag holds.

    flood.py --rate 20000 --seconds 2 --bag /tmp/flood [--publishers 2]   # prints {"sent", "recorded", "achieved", "recorder_cpu_us_per_msg"} as JSON
    flood.py --rate 2400 --seconds 3 --bag /tmp/flood --freeze 0.6        # the recorder stopped (SIGSTOP) for 0.6 s, 1 s in

The recorder runs as its own process, as in the graph (reliable, its default queue depth). Each
publisher is a process of its own that sends CDR bytes built as the nodes build them, with their
history (messages.OUTPUT_QOS); all wait for the match, start at one agreed time and send rate / publishers
messages per second, paced by sleeping whenever a millisecond ahead. Then the recorder is stopped with SIGINT, as `hfc
run` does, and the messages in the MCAP file are counted. The recorder's CPU time over the
flood (user + system, from /proc), per message recorded, says what one core of its own would
sustain, whatever the publishers, which share the two cores with it, can offer.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import installed  # benchmarks/installed.py: this script's directory is on the path

TOPIC = "/flood"
START_DELAY_S = 3.0  # s from the parent's start to the agreed first message: time to start and match


def publish(rate: float, count: int, start: float, first_stamp: int) -> dict:
    """Send count messages at rate from time.time() = start; this process's {sent, seconds}."""
    import rclpy
    from sensor_msgs.msg import JointState

    from hybrid_force_control.messages import OUTPUT_QOS, joint_state

    rclpy.init()
    try:
        node = rclpy.create_node(f"flood_{first_stamp}")
        pub = node.create_publisher(JointState, TOPIC, OUTPUT_QOS)  # the history the graph's nodes publish with
        while pub.get_subscription_count() < 1:
            rclpy.spin_once(node, timeout_sec=0.05)
            if time.time() > start + 30.0:
                raise RuntimeError("the recorder did not subscribe")
        names, values = ("joint1", "joint2"), (0.1, 0.2)
        while time.time() < start:
            time.sleep(0.001)
        t0 = time.perf_counter()
        for i in range(count):
            ahead = t0 + i / rate - time.perf_counter()
            if ahead > 0.001:  # paced by sleeping, in bursts of a millisecond: no busy loop that takes the recorder's CPU
                time.sleep(ahead)
            pub.publish(joint_state((first_stamp + i) * 1_000_000_000, names, values, values, values))  # CDR bytes, as the nodes send
        seconds = time.perf_counter() - t0
        time.sleep(1.0)  # for the last messages to be taken before this writer goes
        return {"sent": count, "seconds": seconds}
    finally:
        rclpy.try_shutdown()


def cpu_s(pid: int) -> float:
    """User + system CPU time of process pid so far, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=int, help="messages per second, over all publishers (required)")
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--bag", help="bag directory the recorder writes")
    parser.add_argument("--publishers", type=int, default=2, help="publisher processes (default 2)")
    parser.add_argument("--freeze", type=float, default=0.0, help="s the recorder's process is stopped (SIGSTOP), from 1 s into the flood (default 0)")
    parser.add_argument("--child", nargs=3, type=float, metavar=("RATE", "COUNT", "START"), help=argparse.SUPPRESS)
    parser.add_argument("--first-stamp", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        rate, count, start = args.child
        print(json.dumps(publish(rate, int(count), start, args.first_stamp)))
        return 0
    if not args.rate or not args.bag or args.publishers < 1:
        parser.error("--rate, --bag and --publishers >= 1 are needed")
    installed.check()

    from mcap.reader import make_reader

    from hybrid_force_control.graph import executable, ros_environment, stop_processes

    per = int(args.rate * args.seconds) // args.publishers
    start = time.time() + START_DELAY_S
    rec = subprocess.Popen([str(executable("mcap_recorder")), "--ros-args", "-p", f"bag_path:={args.bag}", "-p", f"topics:=[{TOPIC}]"],
                           env=ros_environment(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    pubs = [subprocess.Popen([sys.executable, __file__, "--child", str(args.rate / args.publishers), str(per), repr(start), "--first-stamp", str(i * per)],
                             stdout=subprocess.PIPE, text=True) for i in range(args.publishers)]
    try:
        time.sleep(max(start - time.time(), 0.0))
        cpu_start = cpu_s(rec.pid)
        if args.freeze > 0:  # what a reader that falls behind gets resent: what is still in the writers' histories
            time.sleep(1.0)
            rec.send_signal(signal.SIGSTOP)
            time.sleep(args.freeze)
            rec.send_signal(signal.SIGCONT)
        results = [json.loads(p.communicate(timeout=120)[0].strip().splitlines()[-1]) for p in pubs]
        cpu = cpu_s(rec.pid) - cpu_start  # the publishers waited 1 s for the recorder to take the last messages
    finally:
        stop_processes(pubs, signal.SIGKILL, timeout=5)
        stop_processes([rec], timeout=60)  # SIGINT, as hfc run stops it: the bag is finalized
    recorded = 0
    for path in Path(args.bag).glob("*.mcap"):
        with path.open("rb") as fh:
            recorded += sum(1 for _ in make_reader(fh).iter_messages(topics=[TOPIC]))
    sent = sum(r["sent"] for r in results)
    print(json.dumps({"sent": sent, "recorded": recorded, "achieved": sent / max(r["seconds"] for r in results),
                      "recorder_cpu_us_per_msg": 1e6 * cpu / max(recorded, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
