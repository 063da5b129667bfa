"""`hfc`: run scenarios offline or as a ROS 2 graph, and print their metrics."""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from hybrid_force_control.analysis import force_loop_poles, normal_mass
from hybrid_force_control.config import load_scenario, parse_overrides, scenario_parameters, write_parameter_file
from hybrid_force_control.engine import Scenario, run, signals
from hybrid_force_control.metrics import compute
from hybrid_force_control import bagtools, play, replay, report, sweep
from hybrid_force_control.composed import DEFAULT_EXECUTOR, EXECUTORS, run_composed
from hybrid_force_control.graph import check_groups, run_graph
from hybrid_force_control.params import ConfigError, output_dir
from sim_node.simulator import OutOfRange, PlantDiverged
from hybrid_force_control.runbag import SCENARIO_FILE, signals_from_bag, step_topic_counts, write_run_bag


class Progress:
    """A one-line progress bar on stderr, in simulated seconds."""

    def __init__(self, label: str, total_s: float, stream=sys.stderr) -> None:
        self.label, self.total_s, self.stream = label, total_s, stream
        self.last = -1
        self.start = time.monotonic()

    def __call__(self, done: int, total: int) -> None:
        self.at(self.total_s * done / max(total, 1))

    def at(self, sim_s: float) -> None:
        """Show progress at sim_s simulated seconds."""
        pct = min(100, int(100 * sim_s / self.total_s)) if self.total_s > 0 else 100
        if pct == self.last:
            return
        self.last = pct
        bar = "#" * (pct // 4) + "." * (25 - pct // 4)
        end = "\n" if pct >= 100 else ""
        self.stream.write(f"\r{self.label} [{bar}] {sim_s:6.2f}/{self.total_s:.2f} s sim, {time.monotonic() - self.start:5.1f} s wall{end}")
        self.stream.flush()


def identify(scenario: Scenario) -> dict:
    law = scenario.force.learning_law if scenario.force.controller == "rbfln_hji" else None
    return {"controller": scenario.force.controller, "learning_law": law}


def scenario_metrics(scenario: Scenario, label: str = "", progress: bool = False, bag: Path | None = None) -> dict:
    """Run a scenario offline (writing a bag if asked) and return its identification plus metrics."""
    bar = Progress(label, scenario.sim.duration) if progress else None
    result = run(scenario, progress=bar)
    if bag is not None:
        write_run_bag(result, scenario, bag)
    return {**identify(scenario), **compute(signals(result, scenario))}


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


def default_bag(config: str) -> Path:
    return Path("bags") / f"{Path(config).stem}_{time.strftime('%Y%m%d_%H%M%S')}"


def ros_overrides(overrides: dict[str, dict]) -> dict[str, list[str]]:
    """{node: ['key:=value', ...]} for `-p`, from parse_overrides' {node: {key: value}}."""
    return {node: [f"{k}:={v!r}" if isinstance(v, str) else f"{k}:={json.dumps(v)}" for k, v in values.items()] for node, values in overrides.items()}


def cmd_run(args: argparse.Namespace) -> int:
    if args.offline and args.composed:
        raise ConfigError("--offline and --composed exclude each other")
    if args.executor is not None and not args.composed:
        raise ConfigError("--executor applies to --composed runs only")
    if args.group and (args.offline or args.composed):
        raise ConfigError("--group applies to graph runs only (not --offline or --composed)")
    groups = check_groups([g.split(",") for g in args.group])
    overrides = parse_overrides(args.set)
    if args.duration is not None:
        overrides.setdefault("sim_node", {})["duration"] = float(args.duration)
    params = scenario_parameters(args.config, overrides)
    scenario = load_scenario(args.config, overrides)
    label = Path(args.config).stem
    show_progress = not args.json and sys.stderr.isatty()
    bag = Path(args.bag) if args.bag else None
    if bag is None and not (args.offline or args.composed):  # a graph run always records
        bag = default_bag(args.config)
    if bag is not None and bag.exists():
        if not args.overwrite:
            raise ConfigError(f"bag {bag} already exists (pass --overwrite to replace it)")
        shutil.rmtree(bag)
        shutil.rmtree(bag.parent / f"{bag.name}.logs", ignore_errors=True)
    if bag is not None:
        output_dir(bag.parent, f"the bag {bag}")
    if args.offline:
        m = scenario_metrics(scenario, label, progress=show_progress, bag=bag)
        if bag is not None:
            write_parameter_file(params, bag / SCENARIO_FILE)
    elif args.composed and bag is None:
        # No bag, no recorder: the run's speed is all there is to report.
        bar = Progress(label, scenario.sim.duration) if show_progress else None
        executor = args.executor or DEFAULT_EXECUTOR
        result = run_composed(args.config, None, args.mode, progress=(lambda t: bar.at(t)) if bar else None, overrides=ros_overrides(overrides), executor=executor)
        if bar:
            bar.at(scenario.sim.duration)
        m = {"steps": result.steps, "stepping_s": round(result.stepping_s, 3), "steps_per_s": round(result.steps_per_s, 1), "wall_s": round(result.wall_s, 3)}
        print(f"{label}: composed {args.mode} run ({executor} executor), {result.steps} of {scenario.sim.steps} steps in {result.stepping_s:.1f} s "
              f"({result.steps_per_s:.0f} steps/s); no bag", file=sys.stderr)
        if args.mode == "lockstep" and result.steps != scenario.sim.steps:
            print(f"hfc: the sim completed {result.steps} steps, expected {scenario.sim.steps}", file=sys.stderr)
            return 1
    else:
        bar = Progress(label, scenario.sim.duration) if show_progress else None
        show = (lambda t: bar.at(t)) if bar else None
        if args.composed:
            executor = args.executor or DEFAULT_EXECUTOR
            result = run_composed(args.config, bag, args.mode, progress=show, overrides=ros_overrides(overrides), executor=executor)
            how = f"composed {args.mode} run ({executor} executor, {result.steps_per_s:.0f} steps/s)"
        else:
            result = run_graph(args.config, bag, args.mode, progress=show, overrides=ros_overrides(overrides), groups=groups)
            how = f"{args.mode} graph run" + "".join(f", {'+'.join(g)} in one process" for g in groups)
            for warning in result.warnings:
                print(f"hfc: warning: {warning}", file=sys.stderr)
        write_parameter_file(params, bag / SCENARIO_FILE)
        if bar:
            bar.at(scenario.sim.duration)
        sig = signals_from_bag(bag, scenario)
        m = {**identify(scenario), **compute(sig)}
        steps = len(sig.t)
        print(f"{label}: {how}, {steps} of {scenario.sim.steps} steps in {result.wall_s:.1f} s wall; bag {bag}", file=sys.stderr)
        if args.mode == "lockstep" and steps != scenario.sim.steps:
            counts = ", ".join(f"{topic} {n}" for topic, n in step_topic_counts(bag).items())
            print(f"hfc: the bag holds {steps} complete steps, expected {scenario.sim.steps} (messages in it: {counts})", file=sys.stderr)
            return 1
    if args.json:
        print(json.dumps(m))
    else:
        print(format_table([m], [Path(args.config).name]))
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    overrides = parse_overrides(args.set)
    rows = [scenario_metrics(load_scenario(c, overrides), Path(c).stem, progress=sys.stderr.isatty()) for c in args.configs]
    print(format_table(rows, [Path(c).stem for c in args.configs]))
    return 0


def cmd_stiffness(args: argparse.Namespace) -> int:
    """Sweep the wall stiffness (the sim's true value and the controllers' nominal one together)."""
    header = ["k_e N/m", "x_d m", "final ‖r‖ m", "final q2 rad", "m_r kg"]
    per_law = ["zeta (lin.)", "settling s", "overshoot %", "IAE N s", "final error N"]
    labels = [Path(c).stem for c in args.configs]
    header += [f"{h} {label}" for label in labels for h in per_law]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for k_e in args.values:
        cells: list[str] = []
        for i, config in enumerate(args.configs):
            set_k = {node: {"wall_stiffness": k_e} for node in ("sim_node", "position_controller", "force_controller")}
            scenario = load_scenario(config, set_k)
            contact = scenario.plant.contact
            x_d = contact.wall_x + scenario.force.f_d / contact.wall_stiffness
            m_r = normal_mass(scenario.force_arm, np.array([x_d, scenario.position.y_d0 + scenario.position.y_d_rate * scenario.sim.duration]), scenario.sim.elbow)
            _, zeta = force_loop_poles(scenario.force, k_e, m_r)
            try:
                result = run(scenario, progress=Progress(f"{labels[i]} k_e={k_e:g}", scenario.sim.duration) if sys.stderr.isatty() else None)
            except PlantDiverged as exc:
                if i == 0:
                    cells += [f"{k_e:g}", f"{x_d:.3f}", "-", "-", f"{m_r:.2f}"]
                cells += [f"{zeta:.2f}", f"{'left the range' if isinstance(exc, OutOfRange) else 'diverged'} at {exc.t:.2f} s", "-", "-", "-"]
                continue
            m = compute(signals(result, scenario))
            if i == 0:
                cells += [f"{k_e:g}", f"{x_d:.3f}", f"{np.hypot(*result.r[-1]):.3f}", f"{result.q[-1, 1]:.3f}", f"{m_r:.2f}"]
            cells += [f"{zeta:.2f}"] + [_cell(m[k]) for k in ("settling_time_s", "overshoot_pct", "iae", "final_force_error_N")]
        lines.append("| " + " | ".join(cells) + " |")
    print("\n".join(lines))
    return 0


def _cell(v) -> str:
    return "-" if v is None else f"{v:.3g}"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hfc", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="run a scenario parameter file and print its metrics")
    p.add_argument("config", help="scenario file, e.g. config/paper_rbfln_hji.yaml")
    p.add_argument("--offline", action="store_true", help="run the offline engine (no ROS, no DDS)")
    p.add_argument("--bag", help="bag directory to write (graph runs default to bags/<config>_<time>)")
    p.add_argument("--overwrite", action="store_true", help="replace the bag if it exists")
    p.add_argument("--composed", action="store_true", help="run every node in this process on one executor (records only with --bag)")
    p.add_argument("--executor", choices=EXECUTORS, help=f"executor of a --composed run (default {DEFAULT_EXECUTOR}, the faster here)")
    p.add_argument("--group", action="append", default=[], metavar="NODE,NODE", help="run these nodes in one process (repeatable), e.g. sim_node,torque_mixer: one cross-process hop fewer per step")
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep", help="graph run pacing")
    p.add_argument("--duration", type=float, help="simulated seconds, instead of the config's")
    p.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE", help="override one parameter of one node (repeatable), e.g. sim_node.dt=0.005")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("compare", help="run scenarios offline and print their metrics side by side (Markdown)")
    p.add_argument("configs", nargs="+", help="scenario files")
    p.add_argument("--set", action="append", default=[], metavar="NODE.PARAM=VALUE", help="override one parameter in every scenario")
    p.set_defaults(func=cmd_compare)
    p = sub.add_parser("stiffness", help="sweep the wall stiffness k_e offline: linearised damping and simulated metrics")
    p.add_argument("configs", nargs="+", help="scenario files, e.g. the PD and the RBFLN-HJI paper configs")
    p.add_argument("--values", type=lambda v: [float(x) for x in v.split(",")], default=[50.0, 75.0, 100.0, 150.0, 200.0], help="comma-separated k_e values, N/m")
    p.set_defaults(func=cmd_stiffness)
    replay.add_parser(sub)
    report.add_parser(sub)
    play.add_parser(sub)
    bagtools.add_parser(sub)
    sweep.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"hfc: {exc}", file=sys.stderr)
        return 2
    except PlantDiverged as exc:
        print(f"hfc: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("hfc: interrupted", file=sys.stderr)
        return 130
if __name__ == "__main__":
    sys.exit(main())
