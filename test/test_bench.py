"""benchmarks/suite.py's step by segment, on a bag whose publish times are known; benchmarks/latency.py's loop;
benchmarks/instructions.py's count; a failing benchmark in the suite; the real-time rows; publish_waits.py's reading of a trace;
installed.py's check that the installed package is the working tree's."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from hybrid_force_control import messages as m
from hybrid_force_control.bag import BagWriter

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import installed  # noqa: E402
import instructions  # noqa: E402
import latency  # noqa: E402
import suite  # noqa: E402

DT_NS = 1_000_000
NAMES = ("joint1", "joint2")
# µs after the step's /joint_states at which each topic is published; the force branch is the
# later one on even steps, the position branch on odd ones.
EVEN = {m.TOPIC_JOINT_STATES: 0, m.TOPIC_WRENCH: 80, m.TOPIC_TAU_P: 200, m.TOPIC_TAU_F: 300, m.TOPIC_COMMAND: 450}
ODD = {m.TOPIC_JOINT_STATES: 0, m.TOPIC_WRENCH: 80, m.TOPIC_TAU_P: 400, m.TOPIC_TAU_F: 300, m.TOPIC_COMMAND: 550}
STEP_US = {0: 700, 1: 800}  # from a step's /joint_states to the next one's, by parity


def write_bag(path: Path, steps: int) -> None:
    with BagWriter(path) as bag:
        for topic in EVEN:
            bag.add_topic(topic, m.TOPIC_TYPES[topic])
        start_us = 0
        for k in range(steps):
            for topic, after_us in (ODD if k % 2 else EVEN).items():
                data = m.wrench(k * DT_NS, (5.0, 0.0)) if topic == m.TOPIC_WRENCH else m.torque(k * DT_NS, NAMES, (0.0, 0.0))
                bag.write(topic, data, 1000 * (start_us + after_us) + 10, 1000 * (start_us + after_us))
            start_us += STEP_US[k % 2]


def test_segments_follow_the_later_torque_and_add_up_to_the_step(tmp_path):
    write_bag(tmp_path / "bag", 101)
    h = suite.hops(tmp_path / "bag")
    # medians over steps 20..89 (35 even, 35 odd): the mean of the middle two values
    assert h["sim publishes /joint_states, then the wrench"] == pytest.approx(80)
    assert h["the later torque"] == pytest.approx((220 + 320) / 2)
    assert h["torque_mixer answers"] == pytest.approx(150)
    assert h["sim steps and publishes the next state"] == pytest.approx((250 + 250) / 2)
    assert h["force_controller"] == pytest.approx(220)
    assert h["position_controller"] == pytest.approx((200 + 400) / 2)
    assert h["step"] == pytest.approx((700 + 800) / 2)


def test_a_step_the_recorder_missed_is_left_out(tmp_path):
    path = tmp_path / "bag"
    with BagWriter(path) as bag:
        for topic in EVEN:
            bag.add_topic(topic, m.TOPIC_TYPES[topic])
        for k in range(50):
            for topic, after_us in EVEN.items():
                if k == 30 and topic == m.TOPIC_COMMAND:
                    continue  # lost
                data = m.wrench(k * DT_NS, (5.0, 0.0)) if topic == m.TOPIC_WRENCH else m.torque(k * DT_NS, NAMES, (0.0, 0.0))
                bag.write(topic, data, 1000 * (700 * k + after_us), 1000 * (700 * k + after_us))
    h = suite.hops(path)
    assert h["torque_mixer answers"] == pytest.approx(150)
    assert h["step"] == pytest.approx(700)


def test_latency_loop_without_lateness_is_the_offline_engine():
    """latency.py's loop (ClosedLoop.command, then the plant under the torque it chooses) with no
    lateness ends at engine.run's force, and delayed(1) hands the plant each command a step later."""
    from hybrid_force_control.config import load_scenario
    from hybrid_force_control.engine import run

    scenario = load_scenario(Path(__file__).resolve().parents[1] / "config" / "paper_pd.yaml", {"sim_node": {"duration": 1.0}})
    final = run(scenario).f[-1, 0]
    assert latency.outcome(scenario, latency.delayed(0)) == f"settles, f = {final:.3f} N"
    assert latency.outcome(scenario, latency.stalled(0, 0, None)) == f"settles, f = {final:.3f} N"
    late = latency.delayed(1)
    assert [late(k, (float(k), 0.0), None) for k in range(3)] == [(0.0, 0.0), (0.0, 0.0), (1.0, 0.0)]


@pytest.mark.parametrize("config", ["paper_rbfln_hji.yaml", "paper_pd.yaml"])
def test_step_by_part_times_every_part(config):
    """Every part of the offline step takes time: a part whose methods the engine no longer calls
    reads 0 (the force loop did, once its step became torque() and adapt())."""
    from hybrid_force_control.config import load_scenario

    scenario = load_scenario(suite.ROOT / "config" / config, {"sim_node": {"duration": 0.05}})
    parts = suite.step_parts(scenario)
    assert set(parts) == set(suite.PARTS) and all(v > 0.0 for v in parts.values()), parts


def test_instruction_count_is_the_same_every_time_and_grows_with_the_work():
    """callgrind's count of a loop of float ops: equal in two runs, more for more ops, a few hundred an op."""
    none, first, second = (instructions.instructions("float", n) for n in (0, 50_000, 50_000))
    assert first == second
    assert 50 < (first - none) / 50_000 < 5000


def test_batched_engine_count_is_the_same_every_time_and_grows_with_the_steps():
    """callgrind's count of the batched engine, which imports numpy (OpenBLAS's spinning worker
    threads are held to one): within 0.01 % in two runs (they spread over 0.4-2.2 % with the
    threads, a few thousand of 750M instructions without), and more by far for more steps."""
    what = f"batch:2:{instructions.CONFIGS[0]}"
    first, second, longer = (instructions.instructions(what, steps) for steps in (2, 2, 4))
    assert abs(first - second) < 1e-4 * first
    assert longer - first > 100 * max(abs(first - second), 1)


def test_a_failing_benchmark_is_recorded_and_the_others_still_run(capsys):
    """make bench: a benchmark that raises leaves its error in the results, and the next one runs."""
    def broken() -> dict:
        raise RuntimeError("torque_mixer wrote no timings")

    r: dict = {}
    failed = suite.run_stages([("first", lambda: {"x": 1}), ("callbacks", broken), ("last", lambda: {"y": 2})], r)
    assert failed == ["callbacks"]
    assert r == {"first": {"x": 1}, "callbacks": {"error": "RuntimeError: torque_mixer wrote no timings"}, "last": {"y": 2}}
    assert "[2/3] callbacks failed: RuntimeError: torque_mixer wrote no timings" in capsys.readouterr().err


def test_real_time_rows_show_the_median_run_and_every_rate():
    """make bench runs each real-time measurement suite.RT_RUNS times; the row is the run of the median miss rate."""
    def run(pct: float) -> dict:
        return {"completed": True, "miss_pct": pct, "jitter_ms": [0.0, pct, 1.0]}

    stopped = {"completed": False, "note": "the arm left the controllers' input range"}
    r = {"runs": [run(0.4), run(0.02), run(0.1)]}
    assert suite.median_run(r) == (run(0.1), [])
    assert suite.miss_rates(r) == "0.02, 0.10, 0.40"
    r = {"runs": [run(0.4), stopped, run(0.02)]}
    assert suite.median_run(r) == (run(0.4), [stopped])  # of two, the higher
    assert suite.miss_rates(r) == "0.02, 0.40"
    assert suite.median_run({"runs": [stopped]}) == (None, [stopped])
    assert suite.repeated(lambda k: run(k)) == {"runs": [run(k) for k in range(suite.RT_RUNS)]}


def test_lockstep_pairs_alternate_which_runs_first_and_the_row_is_the_median_pair():
    """make bench measures each lockstep layout in suite.LOCKSTEP_PAIRS pairs with its floor, the
    floor second in even pairs and first in odd ones; the table's figures are the median pair's."""
    order = []
    stack_rates, floor_rates = iter([800.0, 1000.0, 900.0]), iter([1000.0, 1000.0, 1000.0])

    def stack(k):
        order.append(f"stack {k}")
        return {"steps_per_s": next(stack_rates)}

    def floor():
        order.append("floor")
        return {"steps_per_s": next(floor_rates)}

    pairs = suite.alternating(stack, floor, 3)
    assert order == ["stack 0", "floor", "floor", "stack 1", "stack 2", "floor"]
    assert [p["ratio"] for p in pairs] == [0.8, 1.0, 0.9]
    assert suite.median_pair(pairs) is pairs[2]
    assert suite.median_pair(pairs[:2]) is pairs[1]  # of two, the higher
    row = {"pairs": [{"ratio": p["ratio"]} for p in pairs]}
    assert suite.pairs_label(row) == ", the median of 3 pairs with its floor (ratios 0.80, 0.90, 1.00)"
    assert suite.pairs_label({"pairs": row["pairs"][:1]}) == ""


def test_each_real_time_run_records_a_bag_of_its_own(tmp_path):
    """hfc run refuses an existing bag, so a second run into the first one's would report the first one's log again."""
    suite.repeated(lambda k: suite.realtime(tmp_path, 0.2, False, k), runs=2)
    logs = sorted(p.parent.name for p in tmp_path.glob("*.logs/sim_node.log"))
    assert logs == ["rt_graph_0.logs", "rt_graph_1.logs"]


def test_publish_waits_finds_the_wait_and_the_waker():
    """benchmarks/publish_waits.py on a trace in ftrace's text format: the sim thread (pid 10) leaves the CPU inside a
    marked publish for 1.2 ms and is woken by its receive thread (pid 11)."""
    import publish_waits

    trace = """\
# tracer: nop
        sim_node-10      [001] d..2.   100.000100: sched_switch: prev_comm=sim_node prev_pid=10 prev_prio=49 prev_state=S ==> next_comm=swapper/1 next_pid=0 next_prio=120
   dds.shm.7003-11       [000] d..2.   100.001250: sched_waking: comm=sim_node pid=10 prio=49 target_cpu=001
          <idle>-0       [001] d..2.   100.001300: sched_switch: prev_comm=swapper/1 prev_pid=0 prev_prio=120 prev_state=R ==> next_comm=sim_node next_pid=10 next_prio=49
        sim_node-10      [001] ...1.   100.001400: tracing_mark_write: LONGPUB /joint_states start=100.000050 took_us=1350
        sim_node-10      [001] d..2.   100.002000: sched_switch: prev_comm=sim_node prev_pid=10 prev_prio=49 prev_state=S ==> next_comm=swapper/1 next_pid=0 next_prio=120
""".splitlines()
    assert publish_waits.analyse(trace) == [{"topic": "/joint_states", "took_us": 1350, "off_cpu_us": 1200, "woken_by": {"dds.shm.7003-11": 1}}]


def test_the_machine_s_own_speed_is_timed_around_each_stage():
    """make bench times one float op before and after every stage; the table row names the slowest stage."""
    times: list[float] = []
    assert suite.with_reference(lambda: {"x": 1}, times)() == {"x": 1}
    assert len(times) == 2 and all(t > 0.0 for t in times)
    row = suite.steadiness({"offline": [20.0, 21.0], "graph": [22.0, 50.0], "recorder": [25.0, 24.0]})
    assert "20.0-50.0 ns, the slowest around graph | the fastest | 2.50 |" in row


def test_a_benchmark_stops_where_the_installed_package_is_not_the_working_tree(tmp_path, capsys):
    """A tree equal to the installed packages passes; a file edited or added in the tree is named,
    and check() exits with status 2: a script run by hand would otherwise measure the old code."""
    import importlib
    import shutil

    for name in installed.PACKAGES:
        shutil.copytree(Path(importlib.import_module(name).__file__).parent, tmp_path / name, ignore=shutil.ignore_patterns("__pycache__"))
    assert installed.differences(tmp_path) == []
    installed.check(tmp_path)
    with open(tmp_path / "hybrid_force_control" / "force.py", "a") as f:
        f.write("# an edit\n")
    (tmp_path / "sim_node" / "new_part.py").write_text("")
    assert installed.differences(tmp_path) == ["hybrid_force_control/force.py", "sim_node/new_part.py"]
    with pytest.raises(SystemExit) as stop:
        installed.check(tmp_path)
    assert stop.value.code == 2
    assert "hybrid_force_control/force.py, sim_node/new_part.py" in capsys.readouterr().err
