"""What the sim's long publishes wait for in real time: an ftrace of one run across processes.

    publish_waits.py [--duration 5] [--threshold-ms 0.5] [--set NODE.PARAM=VALUE ...]   # needs root and tracefs

It runs `hfc run config/paper_rbfln_hji.yaml --mode realtime` with the kernel tracing the
scheduler (sched_switch, sched_waking) and, in the sim's process only, a sitecustomize that
writes a line to the trace for every `publish()` that took longer than the threshold. For each
such publish it prints how long the sim's thread was off the CPU within it and which threads
woke it. This is how the README's "Real-time mode" found that the publishes waited on their
process's own shared-memory receive thread (`dds.shm.<port>`), which was removing acknowledged
samples from a 10000-deep writer history.
"""
from __future__ import annotations

import argparse
import bisect
import collections
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import installed  # benchmarks/installed.py: this script's directory is on the path

ROOT = Path(__file__).resolve().parents[1]
TRACING = Path("/sys/kernel/tracing")
EVENTS = ("sched/sched_switch", "sched/sched_waking")
MARK = "LONGPUB"

PROBE = r'''
import os, sys, time
if "sim_node" in os.path.basename(sys.argv[0]):
    import rclpy.publisher as _publisher
    _publish, _clock = _publisher.Publisher.publish, time.monotonic
    _marker = os.open("/sys/kernel/tracing/trace_marker", os.O_WRONLY)
    _threshold = float(os.environ["HFC_PUBLISH_WAITS_S"])

    def publish(self, msg):
        t0 = _clock()
        result = _publish(self, msg)
        took = _clock() - t0
        if took > _threshold:
            os.write(_marker, f"MARK {self.topic_name} start={t0:.6f} took_us={took * 1e6:.0f}\n".encode())
        return result

    _publisher.Publisher.publish = publish
'''.replace("MARK", MARK)

LINE = re.compile(r"^\s*(.+?)-(\d+)\s+\[\d+\]\s+\S+\s+(\d+\.\d+): (\w+): (.*)$")


def tracing(on: bool) -> None:
    """Start (a fresh buffer, monotonic clock, the scheduler's events) or stop the kernel's trace."""
    (TRACING / "tracing_on").write_text("0")
    if on:
        (TRACING / "trace_clock").write_text("mono")  # the clock of time.monotonic(), so the marks' start times compare
        (TRACING / "buffer_size_kb").write_text("65536")
        (TRACING / "trace").write_text("")
        for event in EVENTS:
            (TRACING / "events" / event / "enable").write_text("1")
        (TRACING / "tracing_on").write_text("1")
    else:
        for event in EVENTS:
            (TRACING / "events" / event / "enable").write_text("0")


def analyse(lines) -> list[dict]:
    """One row per marked publish: its topic and duration, the sim thread's time off the CPU within it, and who woke it."""
    events = sorted((float(m[3]), m[1], int(m[2]), m[4], m[5]) for m in map(LINE.match, lines) if m)
    times = [e[0] for e in events]
    rows = []
    for t, _, tid, kind, text in events:
        if kind != "tracing_mark_write" or not text.startswith(MARK):
            continue
        start = float(re.search(r"start=([\d.]+)", text)[1])
        off, left, wakers = 0.0, None, collections.Counter()
        for when, comm, pid, what, detail in events[bisect.bisect_left(times, start):bisect.bisect_right(times, t)]:
            if what == "sched_switch":
                prev, nxt = map(int, re.search(r"prev_pid=(\d+) .*next_pid=(\d+)", detail).groups())
                if prev == tid:
                    left = when
                elif nxt == tid and left is not None:
                    off, left = off + when - left, None
            elif what == "sched_waking" and f" pid={tid} " in detail:
                wakers[f"{comm}-{pid}"] += 1
        rows.append({"topic": text.split()[1], "took_us": int(re.search(r"took_us=(\d+)", text)[1]), "off_cpu_us": round(off * 1e6),
                     "woken_by": dict(wakers)})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=5.0, help="simulated (and wall) seconds")
    parser.add_argument("--threshold-ms", type=float, default=0.5, help="mark publishes longer than this")
    parser.add_argument("--set", action="append", default=["torque_mixer.partner_timeout=0.002"], metavar="NODE.PARAM=VALUE")
    args = parser.parse_args(argv)
    installed.check()
    if not (TRACING / "trace_marker").exists():
        subprocess.run(["mount", "-t", "tracefs", "nodev", str(TRACING)], check=False)
    if not (TRACING / "trace_marker").exists() or not os.access(TRACING / "trace_marker", os.W_OK):
        print(f"publish_waits.py needs root and tracefs at {TRACING}", file=sys.stderr)
        return 2
    hfc = Path(sys.executable).parent / "hfc"
    with tempfile.TemporaryDirectory() as tmp:
        Path(tmp, "sitecustomize.py").write_text(PROBE)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [tmp, os.environ.get("PYTHONPATH")])),
               "HFC_PUBLISH_WAITS_S": str(args.threshold_ms / 1e3)}
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        command = [str(hfc), "run", str(ROOT / "config" / "paper_rbfln_hji.yaml"), "--mode", "realtime", "--duration", str(args.duration),
                   "--bag", str(Path(tmp) / "bag"), *[a for s in args.set for a in ("--set", s)]]
        tracing(True)
        try:
            run = subprocess.run(command, env=env, capture_output=True, text=True)
        finally:
            tracing(False)
        log = Path(tmp) / "bag.logs" / "sim_node.log"
        summary = re.search(r"deadline misses: .*", log.read_text()) if log.exists() else None
        rows = analyse((TRACING / "trace").read_text().splitlines())
    if run.returncode != 0:
        print(run.stderr.strip(), file=sys.stderr)
    print(summary[0] if summary else "the sim logged no summary")
    print(f"{len(rows)} publishes over {args.threshold_ms:g} ms")
    print("| topic | took, µs | sim thread off the CPU, µs | woken by |\n|---|---:|---:|---|")
    for row in rows:
        print(f"| {row['topic']} | {row['took_us']} | {row['off_cpu_us']} | {', '.join(f'{w} ({n})' for w, n in row['woken_by'].items())} |")
    return run.returncode


if __name__ == "__main__":
    sys.exit(main())
