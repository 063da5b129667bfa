"""The stack's speed against its own floors, every figure measured in this one run (`make bench`).

Prints a Markdown table (and writes benchmarks/results.json); with --update-readme it also
replaces the README's benchmark block. Nothing here asserts a time: the machines are shared,
so each figure comes with the floor or reference measured beside it.

1. offline engine: the paper scenarios (10 s) as a multiple of real time; one step against one
   Python float multiply-add (the interpreter's own unit of cost), in time and in instructions
   counted by callgrind (benchmarks/instructions.py), which the host's speed does not move. A
   JointState built and published, and taken, as CDR bytes (messages.py) against as an rclpy
   message object.
2. batched engine: N runs of the paper RBFLN-HJI scenario with varied plants, over every core; a
   step of the batches against one numpy call at the batch's width, in time and in instructions
   (callgrind, one process's batch).
3. lockstep over DDS, one process per node, with the recorder: steps/s, and the zero-compute
   floor (benchmarks/floor.py, same topology and message types) measured beside it, in
   LOCKSTEP_PAIRS alternating pairs of which the table shows the median; then
   the same with sim_node and torque_mixer in one process (`--group`), and with the position
   controller in that process too, each against the floor with the same roles grouped.
   The CPU time each process takes per step at the steady state (/proc), the stack's and the
   floor's, and the cores they keep busy; the step by segment, from the publish times in the
   bag; the Python and publish CPU in each node's callbacks (benchmarks/callbacks.py).
4. composed (`hfc run --composed`): the same in one process, and the floor in one process;
   without a bag, /clock every clock_period against /clock every step.
5. real time at 1 kHz: cycle jitter, command age and deadline misses, as the sim reports them;
   and the same of a plain loop that sleeps to each 1 ms deadline, without ROS: the machine's floor.
   Each is run RT_RUNS times; the table shows the run of the median miss rate and every run's rate.
6. recorder: the highest lossless rate into MCAP of the rates tried, against the graph's need
   (the faster lockstep graph's messages per second); and the recorder's CPU time per message
   at that rate, i.e. the rate one core of its own would sustain.
7. memory: peak RSS of every node process of the lockstep run.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path
from typing import Callable

import numpy as np

from hybrid_force_control import messages as m
from hybrid_force_control.config import load_scenario
from hybrid_force_control.graph import NODES, check_groups, last_error
from hybrid_force_control.lanes import dispatch
from hybrid_force_control.timebase import NO_SHARED_MEMORY, PacingParams, deadline_misses

import callbacks  # benchmarks/callbacks.py, flood.py, installed.py and instructions.py: this script's directory is on the path
import installed
import instructions
from flood import cpu_s

ROOT = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent
HFC = str(VENV_BIN / "hfc")
README = ROOT / "README.md"
BLOCK = re.compile(r"(<!-- benchmark: make bench -->\n)(.*?)(<!-- end benchmark -->)", re.S)
PAPER = ROOT / "config" / "paper_rbfln_hji.yaml"
PD = ROOT / "config" / "paper_pd.yaml"
# --group layouts measured beside the one of a process per node, each against the floor with the
# same roles in the sim's process (floor.py --with-sim).
GROUPS = {"sim_node,torque_mixer": ("mixer",), "sim_node,torque_mixer,position_controller": ("mixer", "position")}


def topics_per_step() -> float:
    """Messages the graph publishes per step: one on every topic but /clock, which comes every clock_period."""
    sim = load_scenario(PAPER).sim
    return len(m.TOPIC_TYPES) - 1 + 1 / sim.clock_every


def machine() -> str:
    cpu = "unknown cpu"
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {dispatch()}, {platform.system()} {platform.release()}"


def float_op_s() -> float:
    """Median time of one `a * b + c` on Python floats in a loop, s."""
    t = timeit.repeat("x = a * b + c", setup="a, b, c = 1.1, 2.2, 3.3", number=1_000_000, repeat=5)
    return statistics.median(t) / 1_000_000


# Each part of the offline step by its label in the table, and the methods of engine.ClosedLoop's parts that make it.
PARTS = {"force": ("force.torque", "force.adapt"), "plant RK4": ("sim.advance",), "position": ("position.step",), "sensors": ("sim.measure",),
         "mixer": ("mixer.step",)}


def step_parts(scenario) -> dict[str, float]:
    """µs per step of each part of engine.ClosedLoop.step over one run, each call timed in place
    with perf_counter: what the offline step is made of. The table sets their sum against the
    untimed step of offline()."""
    from hybrid_force_control.engine import ClosedLoop

    loop = ClosedLoop.of(scenario)
    spent = dict.fromkeys(PARTS, 0.0)
    clock = time.perf_counter

    def timed(name: str, call):
        def wrapper(*args):
            t0 = clock()
            out = call(*args)
            spent[name] += clock() - t0
            return out
        return wrapper

    for name, methods in PARTS.items():
        for owner, method in (path.split(".") for path in methods):
            obj = getattr(loop, owner)
            setattr(obj, method, timed(name, getattr(obj, method)))
    for _ in range(scenario.sim.steps):
        loop.step()
    return {name: 1e6 * v / scenario.sim.steps for name, v in spent.items()}


def offline(repeat: int) -> list[dict]:
    from hybrid_force_control.engine import run

    rows = []
    op = float_op_s()
    for path in (PAPER, PD):
        scenario = load_scenario(path)
        walls = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            run(scenario)
            walls.append(time.perf_counter() - t0)
        wall = statistics.median(walls)
        step = wall / scenario.sim.steps
        rows.append({"scenario": path.name, "duration_s": scenario.sim.duration, "wall_s": wall, "x_real_time": scenario.sim.duration / wall,
                     "step_us": step * 1e6, "step_in_float_ops": step / op, "parts_us": step_parts(scenario)})
    return rows


def numpy_op_s(n: int) -> float:
    """Median time of one np.multiply(a, b, out=c) on n floats, s: numpy's cost per call at a batch's width."""
    t = timeit.repeat("multiply(a, b, out=c)", globals={"multiply": np.multiply, "a": np.ones(n), "b": np.ones(n), "c": np.empty(n)},
                      number=100_000, repeat=5)
    return statistics.median(t) / 100_000


def batch_lanes(n: int) -> tuple[int, int]:
    """(workers, lanes per worker) of a sweep of n runs over every core."""
    workers = os.cpu_count() or 1
    return workers, -(-n // workers)


def batched(n: int) -> dict:
    from hybrid_force_control import sweep

    base = load_scenario(PAPER)
    workers, lanes = batch_lanes(n)
    op = numpy_op_s(lanes)
    t0 = time.perf_counter()
    results, _ = sweep.run_sweep({"paper_rbfln_hji": base}, sweep.Ranges(), n, 0, lanes, workers=workers)
    wall = time.perf_counter() - t0
    rows = results["paper_rbfln_hji"]
    step = wall / base.sim.steps  # the processes step their batches side by side
    return {"runs": n, "duration_s": base.sim.duration, "workers": workers, "lanes": lanes, "wall_s": wall, "runs_per_s": n / wall,
            "x_real_time_total": n * base.sim.duration / wall, "converged": sum(r["converged"] for r in rows),
            "step_us": step * 1e6, "step_in_numpy_ops": step / op}


def steps_per_s(log: Path) -> float:
    m = re.search(r"run complete: (\d+) steps, t = [\d.]+ s, in ([\d.]+) s wall", log.read_text())
    if not m:
        raise RuntimeError(f"no 'run complete' line in {log}")
    return int(m[1]) / float(m[2])


def stack_node(cmd: list[bytes]) -> str | None:
    """The node a process of the graph runs (its executable is lib/hybrid_force_control/<node>), or None."""
    return next((n for n in NODES if any(arg.endswith(f"lib/hybrid_force_control/{n}".encode()) for arg in cmd[:2])), None)


def floor_role(cmd: list[bytes]) -> str | None:
    """The role a process of benchmarks/floor.py plays (`floor.py role NAME`), or None."""
    return cmd[3].decode() if len(cmd) > 3 and cmd[1].endswith(b"floor.py") and cmd[2] == b"role" else None


def watch(argv: list[str], name_of, pacer: str) -> tuple[str, dict[str, int], dict[str, float]]:
    """Run argv to its end, sampling every process that name_of names every 0.2 s.

    Returns (stdout, peak RSS in kB, CPU seconds per wall second at the steady state) per name;
    the steady state is from 50 % to 85 % of the samples taken while the process `pacer` (the
    sim, which steps the run) was alive, so that start-up (imports, discovery) and what comes
    after the run do not count. A run that fails raises RuntimeError with the end of its stderr
    (kept in a file while it runs: a pipe that nobody reads until the end could fill and stall it).
    """
    peak: dict[str, int] = {}
    samples: list[tuple[float, dict[str, float]]] = []
    with tempfile.TemporaryFile(mode="w+") as err:
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=err, text=True)
        while proc.poll() is None:
            cpu: dict[str, float] = {}
            for pid in os.listdir("/proc"):
                if not pid.isdigit():
                    continue
                try:
                    name = name_of(Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0"))
                    if name is None:
                        continue
                    status = Path(f"/proc/{pid}/status").read_text()
                    cpu[name] = cpu_s(int(pid))
                except OSError:
                    continue
                peak[name] = max(peak.get(name, 0), int(re.search(r"VmRSS:\s+(\d+)", status)[1]) if "VmRSS" in status else 0)
            samples.append((time.monotonic(), cpu))
            time.sleep(0.2)
        stdout = proc.stdout.read()
        if proc.returncode != 0:
            err.seek(0)
            tail = " | ".join(err.read().strip().splitlines()[-5:])
            raise RuntimeError(f"{' '.join(argv)} exited with {proc.returncode}: {tail}")
    live = [sample for sample in samples if pacer in sample[1]]
    if len(live) < 2:
        return stdout, peak, {}
    (t0, c0), (t1, c1) = live[int(0.5 * len(live))], live[int(0.85 * len(live))]
    rate = {n: (c1[n] - c0[n]) / (t1 - t0) for n in c1 if n in c0 and t1 > t0}
    return stdout, peak, rate


# A lockstep step as the publications that make it, in the order they happen: (label, the topic
# whose publication starts the segment, the one that ends it). "torque" is the later of the two
# torques, the one the mixer waits for; "next" is the next step's /joint_states. The segments add
# up to the step.
HOPS = (
    ("sim publishes /joint_states, then the wrench", m.TOPIC_JOINT_STATES, m.TOPIC_WRENCH),
    ("the later torque", m.TOPIC_WRENCH, "torque"),
    ("torque_mixer answers", "torque", m.TOPIC_COMMAND),
    ("sim steps and publishes the next state", m.TOPIC_COMMAND, "next"),
)
BRANCHES = (("force_controller", m.TOPIC_WRENCH, m.TOPIC_TAU_F), ("position_controller", m.TOPIC_JOINT_STATES, m.TOPIC_TAU_P))
SPANS = HOPS + BRANCHES + (("step", m.TOPIC_JOINT_STATES, "next"),)


def hops(bag: Path) -> dict:
    """Median µs of each segment of HOPS, of each controller's answer (BRANCHES) and of the whole
    step, from the publish times in the bag (each publisher's source timestamp: one clock on one
    machine); the steps from 20 % to 90 % of the run."""
    from hybrid_force_control.bag import BagReader

    sent: dict[str, dict[int, int]] = {}
    with BagReader(bag) as reader:
        for rec in reader.messages([m.TOPIC_JOINT_STATES, m.TOPIC_WRENCH, m.TOPIC_TAU_P, m.TOPIC_TAU_F, m.TOPIC_COMMAND]):
            sent.setdefault(rec.topic, {})[m.cdr_stamp_ns(rec.data)] = rec.publish_time_ns
    stamps = sorted(sent[m.TOPIC_JOINT_STATES])
    dt_ns = stamps[1] - stamps[0]
    spans: dict[str, list[int]] = {label: [] for label, _, _ in SPANS}
    for k in stamps[int(0.2 * len(stamps)):int(0.9 * len(stamps))]:
        try:
            at = {topic: sent[topic][k] for topic in sent}
            at["next"] = sent[m.TOPIC_JOINT_STATES][k + dt_ns]
        except KeyError:  # a message the recorder did not get
            continue
        at["torque"] = max(at[m.TOPIC_TAU_P], at[m.TOPIC_TAU_F])
        for label, start, end in SPANS:
            spans[label].append(at[end] - at[start])
    return {label: statistics.median(v) / 1e3 for label, v in spans.items()}


LOCKSTEP_PAIRS = 3  # stack/floor pairs per lockstep layout: with one pair, `--group sim_node,torque_mixer` read 0.73 in one bench run and 0.57 in another


def alternating(stack: Callable[[int], dict], floor: Callable[[], dict], pairs: int) -> list[dict]:
    """`pairs` pairs of a stack run, stack(k), and a floor run, each {steps_per_s, ...}: the floor
    runs second in even pairs and first in odd ones, so that the machine's speed drifting over
    the stage favours neither. Each pair is {stack, floor, ratio}."""
    out = []
    for k in range(pairs):
        if k % 2:
            f = floor()
            s = stack(k)
        else:
            s = stack(k)
            f = floor()
        out.append({"stack": s, "floor": f, "ratio": s["steps_per_s"] / f["steps_per_s"]})
    return out


def median_pair(pairs: list[dict]) -> dict:
    """The pair of the median ratio (of two, the higher)."""
    return sorted(pairs, key=lambda pair: pair["ratio"])[len(pairs) // 2]


def graph(tmp: Path, duration: float, group: str | None = None, pairs: int = LOCKSTEP_PAIRS) -> dict:
    """The lockstep graph with a process per node, or with the nodes of `group` (a GROUPS key) in
    one, against its floor in alternating pairs; the figures are those of the median pair."""
    name = group.replace(",", "+") if group else "graph"
    grouping = ["--group", group] if group else []
    log = "+".join(check_groups([group.split(",")])[0]) if group else "sim_node"

    def stack(k: int) -> dict:
        bag = tmp / f"{name}_{k}"  # a bag of its own: hfc run refuses an existing one
        _, peak, cpu = watch([HFC, "run", str(PAPER), "--bag", str(bag), "--duration", str(duration), "--json", *grouping], stack_node, "sim_node")
        return {"steps_per_s": steps_per_s(bag.with_name(bag.name + ".logs") / f"{log}.log"), "rss_kB": peak, "cpu": cpu, "bag": bag}

    runs = alternating(stack, lambda: floor_rate(executor="events", with_sim=list(GROUPS[group]) if group else [], steps=run_steps(duration)), pairs)
    mid = median_pair(runs)
    rate, floor = mid["stack"]["steps_per_s"], mid["floor"]
    out = {"steps_per_s": rate, "floor_steps_per_s": floor["steps_per_s"], "ratio": mid["ratio"], "rss_kB": mid["stack"]["rss_kB"],
           "pairs": [{"steps_per_s": p["stack"]["steps_per_s"], "floor_steps_per_s": p["floor"]["steps_per_s"], "ratio": p["ratio"]} for p in runs]}
    if not group:  # CPU per step of each process, the stack's against the floor's
        cpu = mid["stack"]["cpu"]
        out["cpu_us_per_step"] = {n: 1e6 * v / rate for n, v in cpu.items()}
        out["floor_cpu_us_per_step"] = {n: 1e6 * v / floor["steps_per_s"] for n, v in floor["cpu"].items()}
        out["cores_busy"], out["floor_cores_busy"] = sum(cpu.values()), sum(floor["cpu"].values())
        out["hops"] = hops(mid["stack"]["bag"])
        # The floor's step by the same measure: recorded by the stack's recorder, which the floor's rate above does without.
        floor_bag = tmp / "floor"
        floor_rate(executor="events", steps=5000, bag=floor_bag)
        out["floor_hops"] = hops(floor_bag)
    return out


def composed(tmp: Path, duration: float) -> dict:
    bag = tmp / "composed"
    subprocess.run([HFC, "run", str(PAPER), "--composed", "--bag", str(bag), "--duration", str(duration), "--json"], check=True, stdout=subprocess.DEVNULL)
    rate = steps_per_s(bag.with_name("composed.logs") / "composed.log")
    floor = floor_rate(executor="events", composed=True, steps=run_steps(duration))["steps_per_s"]
    # The same without a bag, with /clock at every step against every clock_period (README "Sim time").
    no_bag = {}
    for label, extra in (("clock_every_step", ["--set", f"sim_node.clock_period={load_scenario(PAPER).sim.dt}"]), ("clock_period", [])):
        out = subprocess.run([HFC, "run", str(PAPER), "--composed", "--duration", str(duration), "--json", *extra], check=True, capture_output=True, text=True)
        no_bag[label] = json.loads(out.stdout)["steps_per_s"]
    return {"steps_per_s": rate, "floor_steps_per_s": floor, "ratio": rate / floor, "no_bag_steps_per_s": no_bag}


def run_steps(duration: float) -> int:
    """The steps of a stack run of `duration` sim seconds. A floor runs as many: a floor of 3000
    composed steps (half a second) read 3138 steps/s in one bench run and 5578-6719 in four
    runs by hand just after, so a short floor takes a passing stall of the machine for its rate."""
    return load_scenario(PAPER, {"sim_node": {"duration": duration}}).sim.steps


def floor_rate(executor: str, steps: int, composed: bool = False, with_sim: list[str] = (), bag: Path | None = None) -> dict:
    """{steps_per_s, cpu}: the floor graph's rate, and (across processes) each role's CPU s per wall s;
    with bag, recorded there by the stack's recorder (floor.py --bag)."""
    args = [sys.executable, str(ROOT / "benchmarks" / "floor.py"), "run", "--steps", str(steps), "--recorder", "--executor", executor]
    args += [a for role in with_sim for a in ("--with-sim", role)] + (["--composed"] if composed else []) + (["--bag", str(bag)] if bag else [])
    stdout, _, cpu = watch(args, floor_role, "sim")
    return {"steps_per_s": json.loads(stdout.strip().splitlines()[-1])["steps_per_s"], "cpu": cpu}


def message_costs() -> dict:
    """µs per JointState: built as an rclpy object and published against built as CDR bytes and
    published; deserialized by rclpy against read from the bytes (messages.py)."""
    import rclpy
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    def rclpy_message() -> JointState:
        msg = JointState()
        msg.header.stamp.sec, msg.header.stamp.nanosec = 1, 2
        msg.name = list(names)
        msg.position, msg.velocity, msg.effort = list(v), list(v), list(v)
        return msg

    def us(f) -> float:
        return 1e6 * min(timeit.repeat(f, number=20000, repeat=5)) / 20000

    names, v = ("joint1", "joint2"), (0.1, 0.2)
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("message_costs", context=context)
        pub = node.create_publisher(JointState, "/message_costs", 10)
        data = m.joint_state(1_000_000_002, names, v, v, v)
        obj = serialize_message(rclpy_message())
        return {
            "publish_object_us": us(lambda: pub.publish(rclpy_message())), "publish_bytes_us": us(lambda: pub.publish(m.joint_state(1_000_000_002, names, v, v, v))),
            "take_object_us": us(lambda: deserialize_message(obj, JointState)), "take_bytes_us": us(lambda: m.read_joint_state(data)),
        }
    finally:
        rclpy.try_shutdown(context=context)


def realtime(tmp: Path, duration: float, composed_mode: bool, run: int = 0) -> dict:
    bag = tmp / f"rt_{'composed' if composed_mode else 'graph'}_{run}"  # a bag of its own: hfc run refuses an existing one
    args = [HFC, "run", str(PAPER), "--mode", "realtime", "--bag", str(bag), "--duration", str(duration), "--json",
            "--set", "torque_mixer.partner_timeout=0.002"]
    proc = subprocess.run(args + (["--composed"] if composed_mode else []), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    log = bag.with_name(bag.name + ".logs") / ("composed.log" if composed_mode else "sim_node.log")
    text = log.read_text() if log.exists() else proc.stderr
    m = re.search(r"deadline misses: (\d+) of (\d+) periods; command age p50 ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms; "
                  r"cycle jitter p50 ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms", text)
    diverged = "diverged" in text
    fifo = re.search(r"real time: SCHED_FIFO priority (\d+)", text)  # timebase.take_priority's line (composed: one per node of the process)
    scheduler = f"SCHED_FIFO {fifo[1]}" if fifo else "default scheduler"
    scheduler += ", Fast DDS without shared memory" if NO_SHARED_MEMORY in text else ", Fast DDS with shared memory"  # timebase.check_transports's line
    if not m:
        why = last_error(log).removeprefix(": ")  # the sim's reason, as hfc run gives it
        return {"completed": False, "diverged": diverged, "scheduler": scheduler, "note": (why or (text.strip().splitlines() or ["no output"])[-1])[:300]}
    misses, periods = int(m[1]), int(m[2])
    return {"completed": True, "diverged": diverged, "scheduler": scheduler, "periods": periods, "miss_pct": 100.0 * misses / max(periods, 1),
            "age_ms": [float(m[3]), float(m[4]), float(m[5])], "jitter_ms": [float(m[6]), float(m[7]), float(m[8])]}


RT_RUNS = 3  # runs of each real-time measurement: one 5 s run's missed periods moved tenfold from run to run here


def repeated(measure: Callable[[int], dict], runs: int = RT_RUNS) -> dict:
    """`runs` results of one real-time measurement, measure(0) to measure(runs - 1); the table shows the run of the median miss rate."""
    return {"runs": [measure(k) for k in range(runs)]}


def _completed(result: dict) -> list[dict]:
    """The runs that completed (the sleep loop's always do), lowest miss rate first."""
    return sorted((run for run in result["runs"] if run.get("completed", True)), key=lambda run: run["miss_pct"])


def median_run(result: dict) -> tuple[dict | None, list[dict]]:
    """(the completed run of the median miss rate, or None if none completed; the runs that did not complete)."""
    done = _completed(result)
    return (done[len(done) // 2] if done else None), [run for run in result["runs"] if not run.get("completed", True)]


def miss_rates(result: dict) -> str:
    """Every completed run's miss rate, lowest first."""
    return ", ".join(f"{run['miss_pct']:.2f}" for run in _completed(result))


def sleep_floor(seconds: float, dt: float = 1e-3) -> dict:
    """A loop without ROS that sleeps to each deadline of a dt period, counted as the sim counts
    its real-time periods (timebase.deadline_misses), jitter |interval - dt|. It runs
    under SCHED_FIFO at the loop nodes' default thread_priority, as the stack's real-time runs do,
    where the machine allows it (the result says which)."""
    priority = PacingParams().thread_priority
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        scheduler = f"SCHED_FIFO {priority}"
    except OSError:
        scheduler = "default scheduler"
    try:
        return {**_sleep_loop(seconds, dt), "scheduler": scheduler}
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _sleep_loop(seconds: float, dt: float) -> dict:
    dt_ns = round(dt * 1e9)
    intervals, last = [], None  # ns between each two wake-ups, as the sim times its ticks
    start = time.monotonic_ns()
    for k in range(1, int(round(seconds / dt)) + 1):
        time.sleep(max(start + k * dt_ns - time.monotonic_ns(), 0) / 1e9)
        now = time.monotonic_ns()
        if last is not None:
            intervals.append(now - last)
        last = now
    misses, periods = deadline_misses(intervals, dt_ns)
    jitter = np.abs(np.array(intervals) - dt_ns) / 1e6
    return {"periods": periods, "miss_pct": 100.0 * misses / periods,
            "jitter_ms": [float(np.percentile(jitter, 50)), float(np.percentile(jitter, 99)), float(jitter.max())]}


def recorder(tmp: Path, rates: list[int], seconds: float) -> dict:
    """The highest of `rates` (messages/s of JointState) that the recorder takes without a loss."""
    script = ROOT / "benchmarks" / "flood.py"
    best, cpu_us, tried = 0, None, []
    for rate in rates:
        for attempt in range(2):  # a run that fails (rather than loses messages) is tried once more, and both are kept
            out = subprocess.run([sys.executable, str(script), "--rate", str(rate), "--seconds", str(seconds), "--bag", str(tmp / f"flood_{rate}_{attempt}")],
                                 capture_output=True, text=True, timeout=300)
            if out.returncode == 0:
                result = json.loads(out.stdout.strip().splitlines()[-1])
                break
            result = {"sent": 0, "recorded": 0, "achieved": 0, "error": (out.stderr.strip().splitlines() or ["no output"])[-1][:300]}
            if attempt == 0:
                tried.append({"rate": rate, **result})
        tried.append({"rate": rate, **result})
        if result["sent"] and result["recorded"] == result["sent"]:
            if result["achieved"] > best:
                best, cpu_us = int(result["achieved"]), result["recorder_cpu_us_per_msg"]
        else:
            break
    return {"lossless_msgs_per_s": best, "cpu_us_per_msg": cpu_us if best else None, "tried": tried}


def largest_first(values: dict[str, float], fmt: str) -> str:
    """'name value, ...' with the largest value first."""
    return ", ".join(f"{n} {v:{fmt}}" for n, v in sorted(values.items(), key=lambda kv: -kv[1]))


def pairs_label(row: dict) -> str:
    """', the median of N pairs with its floor (ratios ...)' for a lockstep row of more than one pair."""
    pairs = row.get("pairs", [])
    if len(pairs) < 2:
        return ""
    return f", the median of {len(pairs)} pairs with its floor (ratios " + ", ".join(f"{p['ratio']:.2f}" for p in sorted(pairs, key=lambda p: p["ratio"])) + ")"


def table(r: dict) -> str:
    off = r["offline"]
    lines = [
        f"Machine: {r['machine']}; load average at the start {r['load_start']}, at the end {r['load_end']}.",
        "",
        "| benchmark | figure | against | ratio | goal |",
        "|---|---|---|---:|---|",
    ]
    if r.get("float_op_ns"):
        lines.append(steadiness(r["float_op_ns"]))
    for row in off:
        lines.append(f"| offline engine, {row['scenario']} ({row['duration_s']:g} s) | {row['wall_s']:.3f} s, {row['step_us']:.1f} µs/step | real time | "
                     f"{row['x_real_time']:.1f}× | ≥ 50× |")
        lines.append(f"| offline step, {row['scenario']} | {row['step_us']:.1f} µs | one float `a*b+c` | {row['step_in_float_ops']:.0f} | |")
        ic = r["instructions"]
        if ic["available"]:
            n = ic["scenarios"][row["scenario"]]
            lines.append(f"| offline step, {row['scenario']}, instructions (callgrind, {n['duration_s']:g} s run) | {n['instructions_per_step'] / 1e3:.1f}k | "
                         f"one float `a*b+c`: {ic['float_op']:.0f} | {n['step_in_float_ops']:.0f} | |")
        else:
            lines.append(f"| offline step, {row['scenario']}, instructions | valgrind not found | | | |")
        parts = row["parts_us"]
        lines.append(f"| offline step by part, {row['scenario']} | " + largest_first(parts, ".1f")
                     + f" µs | the step, {row['step_us']:.1f} µs | {sum(parts.values()) / row['step_us']:.2f} | |")
    b = r["batched"]
    lines.append(f"| batched engine, {b['runs']} runs × {b['duration_s']:g} s, {b['workers']} processes | {b['wall_s']:.1f} s | 10 s | "
                 f"{b['wall_s'] / 10.0:.2f} of the goal | ≤ 10 s |")
    lines.append(f"| batched step, {b['lanes']} lanes per process (wall ÷ steps) | {b['step_us']:.0f} µs | one numpy multiply on {b['lanes']} floats | "
                 f"{b['step_in_numpy_ops']:.0f} | |")
    bi = r["batched_instructions"]
    if bi["available"]:
        first, last = bi["steps"]
        lines.append(f"| batched step, {bi['lanes']} lanes, instructions (callgrind, steps {first}-{last}) | {bi['instructions_per_step'] / 1e6:.2f}M | "
                     f"one numpy multiply on {bi['lanes']} floats: {bi['numpy_op']:.0f} | {bi['step_in_numpy_ops']:.0f} | |")
    else:
        lines.append("| batched step, instructions | valgrind not found | | | |")
    g = r["graph"]
    layouts = [(g, f"{len(NODES)} processes")] + [(r["graph_grouped"][group], f"{len(NODES) - len(roles)} processes (`--group {group}`)")
                                                  for group, roles in GROUPS.items()]
    for row, label in layouts:
        lines.append(f"| lockstep, {label} + recorder{pairs_label(row)} | {row['steps_per_s']:.0f} steps/s | floor {row['floor_steps_per_s']:.0f} steps/s | "
                     f"{row['ratio']:.2f} | ≥ 0.8; ≥ 1000 steps/s |")
    cpu, floor_cpu = g["cpu_us_per_step"], g["floor_cpu_us_per_step"]
    lines.append(f"| CPU per lockstep step, 5 processes + recorder, steady state | {sum(cpu.values()):.0f} µs: "
                 + largest_first(cpu, ".0f") + f" | floor {sum(floor_cpu.values()):.0f} µs: " + largest_first(floor_cpu, ".0f")
                 + f" | {sum(cpu.values()) / sum(floor_cpu.values()):.2f} | |")
    lines.append(f"| cores busy in that lockstep run (CPU s per wall s, all processes) | {g['cores_busy']:.2f}; floor {g['floor_cores_busy']:.2f} | "
                 f"{os.cpu_count()} cores | {g['cores_busy'] / os.cpu_count():.2f} | |")
    h = g["hops"]
    lines.append("| lockstep step, 5 processes, by segment (median, publish to publish) | "
                 + ", ".join(f"{label} {h[label]:.0f}" for label, _, _ in HOPS) + " µs; "
                 + ", ".join(f"{label} answers in {h[label]:.0f}" for label, _, _ in BRANCHES)
                 + f" µs | the step, {h['step']:.0f} µs | {sum(h[label] for label, _, _ in HOPS) / h['step']:.2f} | |")
    fh = g["floor_hops"]
    lines.append("| the floor's step by the same segments, recorded by the stack's recorder | " + ", ".join(f"{fh[label]:.0f}" for label, _, _ in HOPS)
                 + f" µs; the step {fh['step']:.0f} µs | the stack's step, {h['step']:.0f} µs | {fh['step'] / h['step']:.2f} | |")
    cb = r["callbacks"]
    live = cb["nodes"]["position_controller"]["python_us"]
    lines.append("| a lockstep step's Python / publish CPU in each node's callbacks (thread time, live graph) | "
                 + ", ".join(f"{n} {v['python_us']:.0f} / {v['publish_us']:.0f}" for n, v in sorted(cb["nodes"].items(), key=lambda kv: -kv[1]["python_us"]))
                 + f" µs | position_controller's callback in a warm loop, without DDS: {cb['warm_position_callback_us']:.1f} µs | "
                 f"{live / cb['warm_position_callback_us']:.1f} | |")
    c = r["composed"]
    lines.append(f"| composed, one process + recorder | {c['steps_per_s']:.0f} steps/s | floor {c['floor_steps_per_s']:.0f} steps/s | "
                 f"{c['ratio']:.2f} | ≥ 3000 steps/s |")
    nb = c["no_bag_steps_per_s"]
    lines.append(f"| composed, no bag, /clock every {1e3 * load_scenario(PAPER).sim.clock_period:g} ms | {nb['clock_period']:.0f} steps/s | /clock every step {nb['clock_every_step']:.0f} steps/s | "
                 f"{nb['clock_period'] / nb['clock_every_step']:.2f} | |")
    mc = r["messages"]
    lines.append(f"| JointState as CDR bytes: build + publish / read | {mc['publish_bytes_us']:.1f} / {mc['take_bytes_us']:.1f} µs | "
                 f"rclpy object: {mc['publish_object_us']:.1f} / deserialize {mc['take_object_us']:.1f} µs | "
                 f"{mc['publish_object_us'] / mc['publish_bytes_us']:.1f} / {mc['take_object_us'] / mc['take_bytes_us']:.1f} | |")
    for key, label in (("realtime_composed", "real time 1 kHz, composed"), ("realtime_graph", "real time 1 kHz, processes")):
        rt, failed = median_run(r[key])
        runs = len(r[key]["runs"])
        stopped = "; ".join(f"did not complete: {run['note']}" for run in failed).replace("|", "\\|")
        if rt is None:
            lines.append(f"| {label}, {failed[0]['scheduler']} | none of {runs} runs completed; {stopped} | | | p99 jitter < 0.5 ms |")
            continue
        of = f"the median of {runs} runs" if not failed else f"the median of the {runs - len(failed)} of {runs} runs that completed"
        lines.append(f"| {label}, {rt['scheduler']}, {of} | jitter p50/p99/max {'/'.join(f'{v:.2f}' for v in rt['jitter_ms'])} ms; "
                     f"command age p50/p99 {rt['age_ms'][0]:.0f}/{rt['age_ms'][1]:.0f} ms{'; diverged' if rt['diverged'] else ''}; "
                     f"misses of the runs {miss_rates(r[key])} %{'; ' + stopped if stopped else ''} | misses | "
                     f"{rt['miss_pct']:.2f} % | p99 jitter < 0.5 ms, misses < 0.1 % |")
    sf, _ = median_run(r["sleep_floor"])
    lines.append(f"| 1 kHz sleep loop without ROS, {sf['scheduler']} (the machine's real-time floor), the median of {len(r['sleep_floor']['runs'])} runs "
                 f"| jitter p50/p99/max {'/'.join(f'{v:.2f}' for v in sf['jitter_ms'])} ms; misses of the runs {miss_rates(r['sleep_floor'])} % "
                 f"| misses | {sf['miss_pct']:.2f} % | |")
    rec = r["recorder"]
    need = max(row["steps_per_s"] for row, _ in layouts) * topics_per_step()
    lines.append(f"| recorder, lossless into MCAP | {rec['lossless_msgs_per_s']:.0f} msg/s | graph's need {need:.0f} msg/s | "
                 f"{rec['lossless_msgs_per_s'] / need:.1f} | ≥ 10 |")
    if rec.get("cpu_us_per_msg"):
        per_core = 1e6 / rec["cpu_us_per_msg"]
        lines.append(f"| recorder, CPU per message at that rate | {rec['cpu_us_per_msg']:.1f} µs: {per_core:.0f} msg/s on a core of its own | "
                     f"graph's need {need:.0f} msg/s | {per_core / need:.1f} | ≥ 10 |")
    rss = g["rss_kB"]
    lines.append("| memory, peak RSS per node | " + ", ".join(f"{n} {rss.get(n, 0) / 1024:.0f} MB" for n in NODES) + " | | | |")
    return "\n".join(lines) + "\n"


def with_reference(fn: Callable[[], dict], times: list[float]) -> Callable[[], dict]:
    """fn, with one float `a*b+c` timed (ns) into `times` before and after it: how fast the
    machine itself was around each stage, since a shared machine slows down for minutes at a time."""
    def run() -> dict:
        times.append(1e9 * float_op_s())
        try:
            return fn()
        finally:
            times.append(1e9 * float_op_s())
    return run


def steadiness(reference: dict[str, list[float]]) -> str:
    """The table row of the machine's own speed over the run (with_reference's times per stage)."""
    slowest = max(reference, key=lambda name: max(reference[name]))
    times = [t for ts in reference.values() for t in ts]
    return (f"| the machine over the run: one float `a*b+c`, timed before and after each stage | {min(times):.1f}-{max(times):.1f} ns, "
            f"the slowest around {slowest} | the fastest | {max(times) / min(times):.2f} | |")


def run_stages(steps: list[tuple[str, Callable[[], dict]]], r: dict) -> list[str]:
    """Run each (name, benchmark) into r[name], with progress on stderr; the names that failed.

    A benchmark that raises gets r[name] = {"error": ...}, and the others still run: what they
    measured is kept.
    """
    failed = []
    for i, (name, fn) in enumerate(steps, 1):
        print(f"[{i}/{len(steps)}] {name} ...", file=sys.stderr, flush=True)
        t0 = time.perf_counter()
        try:
            r[name] = fn()
        except Exception as exc:
            r[name] = {"error": f"{type(exc).__name__}: {exc}"}
            failed.append(name)
            print(f"[{i}/{len(steps)}] {name} failed: {r[name]['error']}", file=sys.stderr, flush=True)
            continue
        print(f"[{i}/{len(steps)}] {name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return failed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs (2 s graph runs, one stack/floor pair per layout, 200 batched runs)")
    parser.add_argument("--update-readme", action="store_true", help="replace the README's benchmark block with this run's table")
    args = parser.parse_args(argv)
    installed.check()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    duration = 2.0 if args.quick else 10.0
    pairs = 1 if args.quick else LOCKSTEP_PAIRS
    r: dict = {"machine": machine(), "load_start": ", ".join(f"{v:.2f}" for v in os.getloadavg())}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        steps = [
            ("offline", lambda: offline(1 if args.quick else 3)),
            ("instructions", lambda: instructions.measure([PAPER, PD], 2.0 if args.quick else None)),
            ("messages", message_costs),
            ("batched", lambda: batched(200 if args.quick else 1000)),
            ("batched_instructions", lambda: instructions.measure_batch(PAPER, batch_lanes(200 if args.quick else 1000)[1])),
            ("graph", lambda: graph(tmp, duration, pairs=pairs)),
            ("graph_grouped", lambda: {group: graph(tmp, duration, group, pairs) for group in GROUPS}),
            ("callbacks", lambda: callbacks.measure(PAPER, min(duration, 8.0))),
            ("composed", lambda: composed(tmp, duration)),
            ("realtime_composed", lambda: repeated(lambda k: realtime(tmp, min(duration, 5.0), True, k))),
            ("realtime_graph", lambda: repeated(lambda k: realtime(tmp, min(duration, 5.0), False, k))),
            ("sleep_floor", lambda: repeated(lambda k: sleep_floor(min(duration, 5.0)))),
            ("recorder", lambda: recorder(tmp, [10000, 20000, 30000, 40000, 50000, 60000], 2.0)),
        ]
        reference: dict[str, list[float]] = {}
        failed = run_stages([(name, with_reference(fn, reference.setdefault(name, []))) for name, fn in steps], r)
        r["float_op_ns"] = reference
    r["load_end"] = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    (ROOT / "benchmarks" / "results.json").write_text(json.dumps(r, indent=2) + "\n")
    if failed:
        print(f"failed: {', '.join(failed)}; the README's table is left as it was, this run's figures are in benchmarks/results.json",
              file=sys.stderr)
        return 1
    text = table(r)
    print(text)
    if args.update_readme:
        readme = README.read_text()
        if not BLOCK.search(readme):
            print("README.md has no <!-- benchmark: make bench --> block", file=sys.stderr)
            return 1
        README.write_text(BLOCK.sub(lambda m: m.group(1) + text + m.group(3), readme))
    return 0


if __name__ == "__main__":
    sys.exit(main())
