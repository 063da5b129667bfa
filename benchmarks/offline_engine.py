"""Speed of the offline engine (hybrid_force_control.engine.run) on the paper's scenarios.

Prints a Markdown table: simulated seconds, median wall seconds over --repeat runs, simulated /
wall ("x real time"), and the time of one control step as a multiple of one plain numpy 2x2
matrix product measured in the same run, so that numbers from different machines compare.
Not a test: nothing here asserts a time.

    .venv/bin/python benchmarks/offline_engine.py [--repeat N] [--duration S]
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import statistics
import sys
import time
import timeit
from pathlib import Path

import numpy as np

from hybrid_force_control.config import Scenario, load_scenario
from hybrid_force_control.engine import run

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = (ROOT / "config" / "paper_rbfln_hji.yaml", ROOT / "config" / "paper_pd.yaml")
MATMUL_LOOPS = 200_000  # products per timing of the 2x2 reference


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo, or the platform's guess elsewhere."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown cpu"


def machine() -> str:
    """One line naming the CPU, its cores and the Python and numpy versions."""
    return (
        f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}, "
        f"{platform.system()} {platform.release()}"
    )


def matmul_seconds() -> float:
    """Median wall time of one `A @ B` of two 2x2 float arrays, s."""
    rng = np.random.default_rng(0)
    A, B = rng.standard_normal((2, 2)), rng.standard_normal((2, 2))
    times = timeit.repeat("A @ B", globals={"A": A, "B": B}, number=MATMUL_LOOPS, repeat=5)
    return statistics.median(times) / MATMUL_LOOPS


def with_duration(scenario: Scenario, duration: float | None) -> Scenario:
    if duration is None:
        return scenario
    return dataclasses.replace(scenario, sim=dataclasses.replace(scenario.sim, duration=duration))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="runs per scenario; the median is reported (default 3)")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds per run (default: the config's)")
    args = parser.parse_args(argv)
    if args.repeat < 1:
        parser.error("--repeat must be at least 1")
    if args.duration is not None and args.duration <= 0.0:
        parser.error("--duration must be positive")

    print(f"Machine: {machine()}")
    matmul = [matmul_seconds()]
    rows = []
    for path in CONFIGS:
        scenario = with_duration(load_scenario(path), args.duration)
        steps = scenario.sim.steps
        walls = []
        for _ in range(args.repeat):
            started = time.perf_counter()
            result = run(scenario)
            walls.append(time.perf_counter() - started)
            assert len(result.t_ns) == steps
        matmul.append(matmul_seconds())  # interleaved, so a change of CPU clock shows up in both
        rows.append((path, scenario, steps, walls))
    t_matmul = statistics.median(matmul)

    print(f"Reference: one numpy 2x2 matrix product takes {t_matmul * 1e9:.0f} ns (median of {len(matmul)} timings)")
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"Repetitions per scenario: {args.repeat}; load average at the end (1, 5, 15 min): {load}")
    print()
    print("| scenario | controller | steps | simulated s | wall s (median) | wall s (min-max) | x real time | step µs | step / 2x2 matmul |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for path, scenario, steps, walls in rows:
        wall = statistics.median(walls)
        simulated = steps * scenario.sim.dt
        step = wall / steps
        print(
            f"| {path.relative_to(ROOT)} | {scenario.force.controller} | {steps} | {simulated:.3f} | {wall:.3f} "
            f"| {min(walls):.3f}-{max(walls):.3f} "
            f"| {simulated / wall:.2f} | {step * 1e6:.1f} | {step / t_matmul:.0f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
