"""`hfc play BAG`: replay a bag onto the ROS graph, like `ros2 bag play`, through the bag_player node.

The options become the node's parameters (`-p name:=value`), and the node runs in this process
through its own main(), so its exit status is the command's: 0 at the end of the bag or on
Ctrl-C, 2 for a bag or an option it cannot play (one line on stderr).
"""
from __future__ import annotations

import argparse
import signal
import sys
from typing import Any, Sequence

NODE = "bag_player"


def _quoted(text: str) -> str:
    """A YAML single-quoted scalar, so that rcl reads e.g. a bag named 'off' or '12' as a string."""
    return "'" + text.replace("'", "''") + "'"


def ros_arguments(args: argparse.Namespace) -> list[str]:
    """The bag_player command line (after the program name) for parsed `hfc play` options."""
    params = [f"bag_path:={_quoted(args.bag)}", f"rate:={float(args.rate)!r}", f"start_offset:={float(args.start_offset)!r}"]
    for name in ("loop", "clock", "start_paused"):
        if getattr(args, name):
            params.append(f"{name}:=true")
    if args.topics:
        params.append("topics:=[" + ", ".join(_quoted(t) for t in args.topics) + "]")
    if args.remap:
        params.append("remap:=[" + ", ".join(_quoted(r) for r in args.remap) + "]")
    argv = ["--ros-args"]
    for p in params:
        argv += ["-p", p]
    return argv


def cmd_play(args: argparse.Namespace) -> int:
    """Run the bag_player node in this process until the bag ends or Ctrl-C; its exit status."""
    from hybrid_force_control import bag_player_node

    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return bag_player_node.main([NODE, *ros_arguments(args)])
    finally:
        for sig, handler in saved.items():  # main() installs its own stop handlers
            signal.signal(sig, handler)


def _remap_rule(text: str) -> str:
    old, sep, new = text.partition(":=")
    if not sep or not old or not new:
        raise argparse.ArgumentTypeError(f"{text!r} is not of the form OLD:=NEW")
    return text


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the `play` subcommand to an argparse subparsers object; returns its parser."""
    p = subparsers.add_parser("play", help="replay a bag with its recorded timing (like `ros2 bag play`)", description=__doc__)
    p.add_argument("bag", help="bag directory (with metadata.yaml) or a single .mcap file")
    p.add_argument("--rate", type=float, default=1.0, metavar="R", help="playback speed, a multiple of the recorded timing (default 1)")
    p.add_argument("--loop", action="store_true", help="start over when the bag ends")
    p.add_argument("--clock", action="store_true", help="publish /clock from bag time (a recorded /clock is then not replayed)")
    p.add_argument("--topics", nargs="+", default=[], metavar="T", help="play only these recorded topics")
    p.add_argument("--remap", nargs="+", action="extend", default=[], type=_remap_rule, metavar="OLD:=NEW", help="publish recorded topic OLD as NEW")
    p.add_argument("--start-offset", type=float, default=0.0, metavar="S", help="skip the first S seconds of the bag")
    p.add_argument("--start-paused", action="store_true", help="start paused; resume with `ros2 service call /bag_player/resume std_srvs/srv/Trigger`")
    p.set_defaults(func=cmd_play)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m hybrid_force_control.play BAG ...`: the same as `hfc play BAG ...`."""
    parser = argparse.ArgumentParser(prog="hfc")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["play", *(sys.argv[1:] if argv is None else argv)])
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
