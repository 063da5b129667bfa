"""Instructions per offline step, counted by valgrind's callgrind: a figure the host's speed does not move.

    instructions.py [CONFIG ...] [--duration S]   # prints {"float_op": ..., "scenarios": {name: {...}}} as JSON

Wall time on this shared machine moves by a third from one run to the next; the number of
instructions a step executes does not: with the hash seed fixed, callgrind counts the same total
every time from the same environment, whatever else the machine is doing (without the seed, runs
differ by about 0.05 %; other environment variables moved it by 1 %), so a change of the step
functions, counted from one shell, shows in it at once. Each count is a run of
the scenario less a run of one step, each in a process of its own, so start-up and imports
cancel. The reference is one float `a*b+c` in a timeit loop, counted the same way: the step's
instructions over its instructions are the step in units of the interpreter's own cheapest work.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = [ROOT / "config" / "paper_rbfln_hji.yaml", ROOT / "config" / "paper_pd.yaml"]
FLOAT_OPS = 2_000_000  # a*b+c in the reference loop


def child(what: str, size: float) -> None:
    """The measured process: `size` float ops, or the scenario `what` run for `size` seconds."""
    if what == "float":
        timeit.Timer("x = a * b + c", setup="a, b, c = 1.1, 2.2, 3.3").timeit(number=int(size))
        return
    from hybrid_force_control.config import load_scenario
    from hybrid_force_control.engine import run

    scenario = load_scenario(what)
    run(dataclasses.replace(scenario, sim=dataclasses.replace(scenario.sim, duration=size)))


def instructions(what: str, size: float) -> int:
    """Instructions callgrind counts in the process (and the one the ROS wheels' bootstrapper re-executes)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run(["valgrind", "--tool=callgrind", "--trace-children=yes", f"--callgrind-out-file={tmp}/callgrind.%p",
                              sys.executable, __file__, "--child", what, repr(size)], capture_output=True, text=True, check=True,
                             env={**os.environ, "PYTHONHASHSEED": "0"})
    counts = re.findall(r"I\s+refs:\s+([\d,]+)", out.stderr)
    if not counts:
        raise RuntimeError(f"callgrind printed no count: {out.stderr[-500:]}")
    return int(counts[-1].replace(",", ""))


def measure(configs: list[Path], duration: float | None = None) -> dict:
    """Instructions of one float op and of one step of each scenario; {"available": False} without valgrind."""
    if shutil.which("valgrind") is None:
        return {"available": False}
    from hybrid_force_control.config import load_scenario

    float_op = (instructions("float", FLOAT_OPS) - instructions("float", 0)) / FLOAT_OPS
    scenarios = {}
    for path in configs:
        sim = load_scenario(path).sim
        seconds = sim.duration if duration is None else duration
        steps = int(round(seconds / sim.dt))
        per_step = (instructions(str(path), seconds) - instructions(str(path), sim.dt)) / (steps - 1)
        scenarios[path.name] = {"duration_s": seconds, "steps": steps, "instructions_per_step": per_step, "step_in_float_ops": per_step / float_op}
    return {"available": True, "float_op": float_op, "scenarios": scenarios}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("configs", nargs="*", type=Path, default=CONFIGS)
    parser.add_argument("--duration", type=float, help="simulated seconds per run, instead of the config's")
    parser.add_argument("--child", nargs=2, metavar=("WHAT", "SIZE"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(args.child[0], float(args.child[1]))
        return 0
    print(json.dumps(measure(args.configs, args.duration), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
