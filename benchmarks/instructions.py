"""Instructions per offline step, counted by valgrind's callgrind: a figure the host's speed does not move.

    instructions.py [CONFIG ...] [--duration S]   # prints {"float_op": ..., "scenarios": {name: {...}}} as JSON
    instructions.py --batch 500 [CONFIG]          # prints the batched engine's count per step at 500 lanes as JSON

Wall time on this shared machine moves by a third from one run to the next; the number of
instructions a step executes does not: with the hash seed fixed and OpenBLAS held to one thread
(FIXED_ENV), callgrind counts the same total every time from the same environment, whatever else
the machine is doing (without the seed, runs differ by about 0.05 %; other environment variables
moved it by 1 %), so a change of the step functions, counted from one shell, shows in it at once.
Each count is a run of the scenario less a run of one step, each in a process of its own, so
start-up and imports cancel. The reference is one float `a*b+c` in a timeit loop, counted the
same way: the step's instructions over its instructions are the step in units of the
interpreter's own cheapest work. The batched engine's step (--batch) is counted the same way,
against one numpy multiply at the batch's width.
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

import installed  # benchmarks/installed.py: this script's directory is on the path

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = [ROOT / "config" / "paper_rbfln_hji.yaml", ROOT / "config" / "paper_pd.yaml"]
# The hash seed fixes the order of sets and dicts of strings; OpenBLAS's worker threads, which numpy
# starts at import and which spin while they wait, would add their spinning: with them, three counts
# of `import numpy` alone spread over 7M instructions, without them over 335.
FIXED_ENV = {"PYTHONHASHSEED": "0", "OPENBLAS_NUM_THREADS": "1"}
FLOAT_OPS = 2_000_000  # a*b+c in the reference loop
NUMPY_OPS = 200_000  # np.multiply(a, b, out=c) in the batched engine's reference loop
# Steps of the batched engine counted: the difference of a run of the last and a run of the
# first, so that start-up cancels. A step costs millions of instructions at the bench's 500
# lanes, so callgrind counts a few hundred in about a minute; these are early in the paper
# scenario, where every lane of the sweep's draws holds all 40 units (later most hold far fewer,
# the arrays stay 40 units long, and fewer exponents pass the cut: such a step costs less).
BATCH_STEPS = (100, 300)


def child(what: str, size: float) -> None:
    """The measured process: `size` float ops; `size` numpy multiplies on LANES floats
    ("numpy:LANES"); the batched engine on LANES of the sweep's draws for `size` steps
    ("batch:LANES:CONFIG"); or the scenario `what` run for `size` seconds."""
    if what == "float":
        timeit.Timer("x = a * b + c", setup="a, b, c = 1.1, 2.2, 3.3").timeit(number=int(size))
        return
    kind, _, rest = what.partition(":")
    if kind == "numpy":
        import numpy as np

        n = int(rest)
        timeit.Timer("multiply(a, b, out=c)", globals={"multiply": np.multiply, "a": np.ones(n), "b": np.ones(n), "c": np.empty(n)}).timeit(number=int(size))
        return
    from hybrid_force_control.config import load_scenario

    if kind == "batch":
        from hybrid_force_control import sweep
        from hybrid_force_control.batch import run_batch

        lanes, config = rest.split(":", 1)
        base = load_scenario(config)
        base = dataclasses.replace(base, sim=dataclasses.replace(base.sim, duration=int(size) * base.sim.dt))
        run_batch([sweep.with_factors(base, sweep.draw(sweep.Ranges(), 0, i)) for i in range(int(lanes))])
        return
    from hybrid_force_control.engine import run

    scenario = load_scenario(what)
    run(dataclasses.replace(scenario, sim=dataclasses.replace(scenario.sim, duration=size)))


def instructions(what: str, size: float) -> int:
    """Instructions callgrind counts in the process (and the one the ROS wheels' bootstrapper re-executes)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run(["valgrind", "--tool=callgrind", "--trace-children=yes", f"--callgrind-out-file={tmp}/callgrind.%p",
                              sys.executable, __file__, "--child", what, repr(size)], capture_output=True, text=True, check=True,
                             env={**os.environ, **FIXED_ENV})
    counts = re.findall(r"I\s+refs:\s+([\d,]+)", out.stderr)
    if not counts:
        raise RuntimeError(f"callgrind printed no count: {out.stderr[-500:]}")
    return int(counts[-1].replace(",", ""))


def between(what: str, small: float, large: float) -> int:
    """Instructions of `what` at size large less at size small: start-up and imports cancel."""
    return instructions(what, large) - instructions(what, small)


def measure(configs: list[Path], duration: float | None = None) -> dict:
    """Instructions of one float op and of one step of each scenario; {"available": False} without valgrind."""
    if shutil.which("valgrind") is None:
        return {"available": False}
    from hybrid_force_control.config import load_scenario

    float_op = between("float", 0, FLOAT_OPS) / FLOAT_OPS
    scenarios = {}
    for path in configs:
        sim = load_scenario(path).sim
        seconds = sim.duration if duration is None else duration
        steps = int(round(seconds / sim.dt))
        per_step = between(str(path), sim.dt, seconds) / (steps - 1)
        scenarios[path.name] = {"duration_s": seconds, "steps": steps, "instructions_per_step": per_step, "step_in_float_ops": per_step / float_op}
    return {"available": True, "float_op": float_op, "scenarios": scenarios}


def measure_batch(config: Path, lanes: int, steps: tuple[int, int] = BATCH_STEPS) -> dict:
    """Instructions of one step of the batched engine at `lanes` (steps[0] to steps[1] of the
    config over the sweep's draws), and of one numpy multiply at that width; {"available": False}
    without valgrind."""
    if shutil.which("valgrind") is None:
        return {"available": False}
    numpy_op = between(f"numpy:{lanes}", 0, NUMPY_OPS) / NUMPY_OPS
    first, last = steps
    per_step = between(f"batch:{lanes}:{config}", first, last) / (last - first)
    return {"available": True, "scenario": Path(config).name, "lanes": lanes, "steps": [first, last], "instructions_per_step": per_step,
            "numpy_op": numpy_op, "step_in_numpy_ops": per_step / numpy_op}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("configs", nargs="*", type=Path, default=CONFIGS)
    parser.add_argument("--duration", type=float, help="simulated seconds per run, instead of the config's")
    parser.add_argument("--batch", type=int, metavar="LANES", help="count the batched engine's step at LANES lanes instead (first CONFIG)")
    parser.add_argument("--child", nargs=2, metavar=("WHAT", "SIZE"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(args.child[0], float(args.child[1]))
        return 0
    installed.check()
    if args.batch is not None:
        if args.batch < 1:
            parser.error("--batch needs at least 1 lane")
        print(json.dumps(measure_batch(args.configs[0], args.batch), indent=2))
        return 0
    print(json.dumps(measure(args.configs, args.duration), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
