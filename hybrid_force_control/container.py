"""`container`: several nodes of the graph in one process, on one executor (`hfc run --group`).

    ros2 run hybrid_force_control container --nodes sim_node,torque_mixer --ros-args --params-file CONFIG [-p NODE:KEY:=VALUE ...]

What a component container is to rclcpp nodes: the nodes are the same classes that their own
executables run, each still a node of its own with its own name, parameters and topics, but
one process spins them all on one EventsExecutor. Messages between them still go through the
middleware (not through composed mode's intraprocess hub: the recorder in its own process
subscribes to every topic, so each message goes to the middleware anyway, and rclpy gives the
group's readers no way to skip their own process's copy), but without a process boundary, so
that hop costs far less (README "Performance"
gives the lockstep rate with and without sim_node and torque_mixer together). Every ROS argument applies
to every node in the process, so overrides are node-qualified (`-p sim_node:dt:=0.002`), as
`hfc run` writes them. The recorder is not one of them: it keeps a process of its own.

The process exits with the sim's status when it holds the sim, on SIGINT otherwise, and with 2
and one line when a node refuses its parameters.
"""
from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

EXECUTABLE = "container"


def node_classes() -> dict[str, Callable]:
    """The nodes a container can hold, by node name."""
    from hybrid_force_control.force_controller_node import ForceControllerNode
    from hybrid_force_control.position_controller_node import PositionControllerNode
    from hybrid_force_control.torque_mixer_node import TorqueMixerNode
    from sim_node.node import SimNode

    return {
        "position_controller": PositionControllerNode,
        "force_controller": ForceControllerNode,
        "torque_mixer": TorqueMixerNode,
        "sim_node": SimNode,
    }


def parse_nodes(text: str) -> list[str]:
    """The node names of `--nodes a,b`, checked: known, each once. Raises ValueError with the reason."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    known = node_classes()
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown node {', '.join(unknown)} (a container holds {', '.join(known)})")
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"each node at most once, and at least one: {text!r}")
    return names


def main(args: Sequence[str] | None = None) -> int:
    from hybrid_force_control.ros_params import run_nodes

    argv = list(sys.argv[1:] if args is None else args)
    cut = argv.index("--ros-args") if "--ros-args" in argv else len(argv)
    parser = argparse.ArgumentParser(prog=EXECUTABLE, description=__doc__.splitlines()[0])
    parser.add_argument("--nodes", required=True, help="comma-separated node names, e.g. sim_node,torque_mixer")
    options = parser.parse_args(argv[:cut])
    try:
        names = parse_nodes(options.nodes)
    except ValueError as exc:
        parser.error(str(exc))
    classes = node_classes()
    return run_nodes([classes[n] for n in names], [EXECUTABLE, *argv[cut:]])


if __name__ == "__main__":
    sys.exit(main())
