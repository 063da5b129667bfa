"""`hfc`: run scenarios offline or as a ROS 2 graph, and print their metrics."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Sequence

from hybrid_force_control.config import Scenario, load_scenario
from hybrid_force_control.engine import run, signals
from hybrid_force_control.metrics import compute
from hybrid_force_control.params import ConfigError


class Progress:
    """A one-line progress bar on stderr, in simulated seconds."""

    def __init__(self, label: str, total_s: float, stream=sys.stderr) -> None:
        self.label, self.total_s, self.stream = label, total_s, stream
        self.last = -1
        self.start = time.monotonic()

    def __call__(self, done: int, total: int) -> None:
        pct = 100 * done // max(total, 1)
        if pct == self.last:
            return
        self.last = pct
        bar = "#" * (pct // 4) + "." * (25 - pct // 4)
        sim_s = self.total_s * done / max(total, 1)
        end = "\n" if done >= total else ""
        self.stream.write(f"\r{self.label} [{bar}] {sim_s:6.2f}/{self.total_s:.2f} s sim, {time.monotonic() - self.start:5.1f} s wall{end}")
        self.stream.flush()


def scenario_metrics(scenario: Scenario, label: str = "", progress: bool = False) -> dict:
    """Run a scenario offline and return its identification plus metrics."""
    bar = Progress(label, scenario.sim.duration) if progress else None
    result = run(scenario, progress=bar)
    law = scenario.force.learning_law if scenario.force.controller == "rbfln_hji" else None
    return {"controller": scenario.force.controller, "learning_law": law, **compute(signals(result, scenario))}


def format_table(rows: Sequence[dict], labels: Sequence[str]) -> str:
    """A Markdown table, one column per run."""
    def cell(v) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    keys = list(rows[0])
    lines = ["| metric | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    lines += ["| " + k + " | " + " | ".join(cell(r[k]) for r in rows) + " |" for k in keys]
    return "\n".join(lines)


def cmd_run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.config)
    if not args.offline:
        raise ConfigError("the ROS graph run is not available yet; use --offline")
    m = scenario_metrics(scenario, Path(args.config).stem, progress=not args.json and sys.stderr.isatty())
    if args.json:
        print(json.dumps(m))
    else:
        print(format_table([m], [Path(args.config).name]))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hfc", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="run a scenario parameter file and print its metrics")
    p.add_argument("config", help="scenario file, e.g. config/paper_rbfln_hji.yaml")
    p.add_argument("--offline", action="store_true", help="run the offline engine (no ROS)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=cmd_run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"hfc: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hfc: interrupted", file=sys.stderr)
        return 130
if __name__ == "__main__":
    sys.exit(main())
