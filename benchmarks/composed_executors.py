"""Lockstep speed of `hfc run --composed` with each executor, with and without the recorder.

Runs the paper scenario (config/paper_rbfln_hji.yaml, 10 s, 10 000 steps) through composed mode,
the executors and the bag/no-bag cases interleaved so that a change in the machine's load hits
them alike, and prints a Markdown table of steps/s (median and range over --repeat runs) with
the load average before and after. Not a test: nothing here asserts a time. Every run must
complete all its steps; one that does not is reported, not averaged.

    .venv/bin/python benchmarks/composed_executors.py [--repeat N] [--duration S]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import installed  # benchmarks/installed.py: this script's directory is on the path
from hybrid_force_control.composed import EXECUTORS

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper_rbfln_hji.yaml"
RATE = re.compile(r"composed lockstep run \((\w+) executor, (\d+) steps/s\), (\d+) of (\d+) steps")


def one_run(executor: str, bag: Path | None, duration: float | None) -> float | None:
    """steps/s of one composed lockstep run, None if it did not complete every step."""
    args = [sys.executable, "-m", "hybrid_force_control.cli", "run", str(PAPER), "--composed", "--executor", executor, "--json"]
    if duration is not None:
        args += ["--duration", str(duration)]
    if bag is not None:
        args += ["--bag", str(bag)]
    r = subprocess.run(args, capture_output=True, text=True, env={**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"})
    if r.returncode != 0:
        print(f"{executor} {'bag' if bag else 'no bag'}: exit {r.returncode}: {r.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
        return None
    if bag is None:
        return float(json.loads(r.stdout)["steps_per_s"])
    m = RATE.search(r.stderr)
    return float(m[2]) if m and m[3] == m[4] else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per case (default 3)")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds per run (default: the config's 10 s)")
    args = parser.parse_args(argv)
    installed.check()
    load_start = os.getloadavg()
    rates: dict[tuple[str, bool], list[float | None]] = {(e, b): [] for e in EXECUTORS for b in (False, True)}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeat):
            for (executor, with_bag), got in rates.items():
                bag = Path(tmp) / f"{executor}_{i}" if with_bag else None
                got.append(one_run(executor, bag, args.duration))
                print(f"run {i + 1}: {executor}, {'bag' if with_bag else 'no bag'}: {got[-1]} steps/s", file=sys.stderr)
    load_end = os.getloadavg()
    print(f"{os.cpu_count()} cores; load average {load_start[0]:.2f} before, {load_end[0]:.2f} after")
    print()
    print("| executor | recorder | steps/s median | range | runs complete |")
    print("|---|---|---:|---|---|")
    for (executor, with_bag), got in rates.items():
        ok = [r for r in got if r is not None]
        median = f"{statistics.median(ok):.0f}" if ok else "-"
        span = f"{min(ok):.0f}–{max(ok):.0f}" if ok else "-"
        print(f"| {executor} | {'--bag' if with_bag else 'none'} | {median} | {span} | {len(ok)} of {len(got)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
