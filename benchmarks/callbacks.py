"""CPU per step of each node's subscription callbacks in a live lockstep graph: Python against publish.

    callbacks.py --config config/paper_rbfln_hji.yaml --duration 8   # prints JSON

`hfc run` starts each node from <prefix>/lib/hybrid_force_control/<node>, found through
AMENT_PREFIX_PATH (hybrid_force_control.graph.executable). This script builds a prefix of its own in
a temporary directory whose executables run the real nodes with every callback that
messages.subscribe hands to rclpy, and every Publisher.publish, timed by the thread's CPU clock,
and puts it in front of the real prefix; the recorder is the real one. Each node writes its sums
when it exits. Python is a callback's CPU time less the publishes inside it; publish counts
every publish, in a callback or not (the sim's first state, a state sent again).

For comparison, the position controller's callback is also timed on its own in a loop, without
DDS (a node whose publisher is replaced): the same Python, on warm caches.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

import installed  # benchmarks/installed.py: this script's directory is on the path
from hybrid_force_control.config import load_scenario
from hybrid_force_control.graph import NODES as GRAPH_NODES
from hybrid_force_control.graph import PACKAGE, executable, ros_environment

NODES = tuple(n for n in GRAPH_NODES if n != "mcap_recorder")  # timed; the recorder is the real one

WRAPPER = '''#!{python}
import atexit, json, sys, time
import rclpy.publisher
from hybrid_force_control import messages as m

clock, sums = time.thread_time, {{"callbacks": 0, "python_s": 0.0, "publishes": 0, "publish_s": 0.0}}
publish = rclpy.publisher.Publisher.publish


def timed_publish(self, msg):
    t0 = clock()
    publish(self, msg)
    sums["publish_s"] += clock() - t0
    sums["publishes"] += 1


subscribe = m.subscribe


def timed_subscribe(node, kind, topic, callback, *qos):
    def timed(msg):
        t0, published = clock(), sums["publish_s"]
        callback(msg)
        sums["python_s"] += clock() - t0 - (sums["publish_s"] - published)  # less the publishes inside
        sums["callbacks"] += 1
    return subscribe(node, kind, topic, timed, *qos)


rclpy.publisher.Publisher.publish, m.subscribe = timed_publish, timed_subscribe
atexit.register(lambda: open({out!r}, "w").write(json.dumps(sums)))
from {module} import main
sys.exit(main())
'''


def wrapped_prefix(root: Path, env: dict[str, str]) -> Path:
    """A prefix whose node executables are the timed wrappers, the recorder the real one."""
    (root / "share" / "ament_index" / "resource_index" / "packages").mkdir(parents=True)
    (root / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).touch()
    lib = root / "lib" / PACKAGE
    lib.mkdir(parents=True)
    for name in NODES:
        real = executable(name, env).read_text()
        module = next(line.split()[1] for line in real.splitlines() if line.startswith("from "))
        path = lib / name
        path.write_text(WRAPPER.format(python=sys.executable, out=str(root / f"{name}.json"), module=module))
        path.chmod(0o755)
    (lib / "mcap_recorder").symlink_to(executable("mcap_recorder", env))
    return root


def warm_position_callback_us() -> float:
    """µs of the position controller's callback (read, checks, PD, message) in a loop, without DDS."""
    import rclpy

    from hybrid_force_control import messages as m
    from hybrid_force_control.position_controller_node import PositionControllerNode

    rclpy.init()
    try:
        node = PositionControllerNode()
        node.pub = type("Discard", (), {"publish": lambda self, data: None})()
        names, stamp = ("joint1", "joint2"), [0]

        def callback() -> None:
            stamp[0] += 1_000_000
            node.on_state(m.read_joint_state(m.joint_state(stamp[0], names, (0.5, -0.4), (0.01, 0.02), (1.0, 2.0))))

        n = 20000
        build = min(timeit.repeat(lambda: m.joint_state(stamp[0], names, (0.5, -0.4), (0.01, 0.02), (1.0, 2.0)), number=n, repeat=5))
        total = min(timeit.repeat(callback, number=n, repeat=5))
        node.destroy_node()
        return 1e6 * (total - build) / n  # the test message's construction is not the callback's
    finally:
        rclpy.try_shutdown()


def measure(config: Path, duration: float) -> dict:
    """{node: {callbacks, python_us, publish_us} per step}, steps, and the warm loop's figure."""
    env = ros_environment()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        prefix = wrapped_prefix(tmp / "prefix", env)
        env["AMENT_PREFIX_PATH"] = os.pathsep.join((str(prefix), env["AMENT_PREFIX_PATH"]))
        hfc = Path(sys.executable).parent / "hfc"
        run = subprocess.run([str(hfc), "run", str(config), "--duration", str(duration), "--bag", str(tmp / "bag"), "--json"],
                             env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        warnings = [line for line in run.stderr.splitlines() if line.startswith("hfc: warning:")]
        steps = round(duration / load_scenario(config).sim.dt)
        nodes = {}
        for name in NODES:
            timing = prefix / f"{name}.json"
            if not timing.exists():  # written at the node's exit: it did not exit normally
                log = tmp / "bag.logs" / f"{name}.log"
                tail = log.read_text(errors="replace").strip().splitlines()[-3:] if log.exists() else ["no log"]
                raise RuntimeError(f"{name} wrote no timings (it did not exit normally); its log ends: " + " / ".join(tail)
                                   + "".join(f"; {w}" for w in warnings))
            s = json.loads(timing.read_text())
            nodes[name] = {"callbacks_per_step": s["callbacks"] / steps, "python_us": 1e6 * s["python_s"] / steps,
                           "publish_us": 1e6 * s["publish_s"] / steps, "publishes_per_step": s["publishes"] / steps}
    return {"steps": steps, "nodes": nodes, "warm_position_callback_us": warm_position_callback_us()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=Path(__file__).resolve().parents[1] / "config" / "paper_rbfln_hji.yaml")
    parser.add_argument("--duration", type=float, default=8.0)
    args = parser.parse_args(argv)
    installed.check()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    print(json.dumps(measure(args.config, args.duration), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
