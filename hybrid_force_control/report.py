"""`hfc report BAG [BAG ...] --out DIR`: the paper's Figures 2-6 and a metrics table, from bags.

Every bag is read back with the core's own code (runbag.signals_from_bag, metrics.compute),
so the table is the one `hfc run` prints for the same run. Its scenario comes from
BAG/scenario.yaml (written by `hfc run`), or from `--config FILE` for a bag that has none.

DIR receives (PNG, every bag overlaid):
    fig2_x.png        x and x_d, x_d = wall_x + f_d / k_e (where the true wall gives f_d)  paper Fig. 2
    fig3_x_error.png  x - x_d                                                             paper Fig. 3
    fig4_y.png        y and y_d(t)                                                        paper Fig. 4
    fig5_y_error.png  y - y_d                                                             paper Fig. 5
    fig6_force.png    contact force f and f_d, with the 5 % settling band                 paper Fig. 6
    force_state.png   the force loop's e_f, network output and RAN unit count
    torques.png       joint torques: command tau = tau_p + tau_f (solid), tau_p, tau_f
    metrics.md        the metrics as a Markdown table, one column per bag
    metrics.json      {label: metrics}, exactly metrics.compute's dict per bag

Each figure has a transient panel (0 to `transient` s, default the metrics' TRACKING_FROM =
1 s, where y is brought onto its path and the force settles) and a steady-state panel
(the rest of the run, the window of the RMS tracking errors), each scaled to its own data,
since the steady-state errors are orders of magnitude below the transient ones.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from hybrid_force_control import messages as m
from hybrid_force_control.bag import BagError, BagReader
from hybrid_force_control.config import load_scenario
from hybrid_force_control.engine import Scenario
from hybrid_force_control.metrics import SETTLING_BAND, TRACKING_FROM, Signals, compute
from hybrid_force_control.params import ConfigError, output_dir
from hybrid_force_control.runbag import SCENARIO_FILE, read_topics, signals_from_bag

FIGURES = (
    "fig2_x.png",
    "fig3_x_error.png",
    "fig4_y.png",
    "fig5_y_error.png",
    "fig6_force.png",
    "force_state.png",
    "torques.png",
)
METRICS_MD = "metrics.md"
METRICS_JSON = "metrics.json"
TRANSIENT_S = TRACKING_FROM  # s, end of the transient panel: where the RMS tracking windows start
DPI = 110
MM = 1e3  # mm per m, errors are plotted in mm


@dataclass(frozen=True)
class BagRun:
    """One bag read back: its signals for the metrics and the extra ones the figures show."""

    path: Path
    label: str
    scenario: Scenario
    signals: Signals
    state_t: np.ndarray  # (K,) s, stamps of /force_controller/state
    state: dict[str, np.ndarray]  # STATE_NAMES -> (K,)
    tau_p_t: np.ndarray  # (P,) s
    tau_p: np.ndarray  # (P, 2) N m
    tau_f_t: np.ndarray  # (F,) s
    tau_f: np.ndarray  # (F, 2) N m


def law_label(scenario: Scenario) -> str:
    """The force law of a scenario as the paper names it, e.g. 'PD (57, 1.3)', 'RBFLN-HJI (paper law)'."""
    force = scenario.force
    if force.controller == "pd":
        return f"PD ({force.pd_p:g}, {force.pd_d:g})"
    return f"RBFLN-HJI ({force.learning_law} law)"


def _recorded_law(scenario: Scenario) -> str:
    """The frame_id the force controller stamps on its state topic for this scenario."""
    return f"{scenario.force.controller}/{scenario.force.learning_law}"


def unique_labels(bags: Sequence[Path], labels: Sequence[str]) -> list[str]:
    """labels, with the bag name (then the path, then a count) added where two would clash."""
    out = list(labels)
    for suffix in (lambda b: b.name, str):
        clashing = {lab for lab in out if out.count(lab) > 1}
        out = [f"{base} [{suffix(b)}]" if lab in clashing else lab for lab, base, b in zip(out, labels, bags)]
    repeated = {lab for lab in out if out.count(lab) > 1}  # the same bag given twice
    counts: dict[str, int] = {}
    for i, lab in enumerate(out):
        if lab in repeated:
            counts[lab] = counts.get(lab, 0) + 1
            out[i] = f"{lab} #{counts[lab]}"
    return out


def scenario_of(bag: Path, config: Path | None = None) -> Scenario:
    """The scenario a bag was recorded with: BAG/scenario.yaml, else config; ConfigError if neither."""
    BagReader(bag).close()  # a missing or unreadable bag says so before its scenario is looked for
    own = bag / SCENARIO_FILE
    if own.is_file():
        return load_scenario(own)
    if config is None:
        raise ConfigError(f"{bag}: no {SCENARIO_FILE} in the bag; pass --config FILE, the scenario file it was recorded with")
    return load_scenario(config)


def _by_stamp(msgs: list) -> tuple[np.ndarray, list]:
    """(t : (K,) s, messages) in stamp order, one per stamp (a resent answer repeats its stamp)."""
    unique = {m.stamp_ns(msg): msg for msg in msgs}
    stamps = sorted(unique)
    return np.array(stamps, dtype=float) / 1e9, [unique[s] for s in stamps]


def load_run(bag: Path, scenario: Scenario, label: str) -> BagRun:
    """Read one bag: the metrics' signals (signals_from_bag) plus force state and torque parts."""
    signals = signals_from_bag(bag, scenario)
    if signals.t.size == 0:
        raise BagError(f"{bag}: no complete control step (wrench, pose and torque command of one stamp)")
    msgs = read_topics(bag, [m.TOPIC_FORCE_STATE, m.TOPIC_TAU_P, m.TOPIC_TAU_F])
    state_t, states = _by_stamp(msgs[m.TOPIC_FORCE_STATE])
    recorded = {s.header.frame_id for s in states}
    if recorded and recorded != {_recorded_law(scenario)}:
        raise ConfigError(
            f"{bag}: recorded with force law {', '.join(sorted(recorded))}, but its scenario says {_recorded_law(scenario)}"
        )
    named = [dict(zip(s.name, s.position)) for s in states]
    state = {name: np.array([row.get(name, np.nan) for row in named]) for name in m.STATE_NAMES}
    tau_p_t, tau_p = _by_stamp(msgs[m.TOPIC_TAU_P])
    tau_f_t, tau_f = _by_stamp(msgs[m.TOPIC_TAU_F])
    return BagRun(
        path=bag,
        label=label,
        scenario=scenario,
        signals=signals,
        state_t=state_t,
        state=state,
        tau_p_t=tau_p_t,
        tau_p=np.array([m.effort(x) for x in tau_p]).reshape(-1, 2),
        tau_f_t=tau_f_t,
        tau_f=np.array([m.effort(x) for x in tau_f]).reshape(-1, 2),
    )


def metrics_table(metrics: dict[str, dict[str, Any]], runs: Sequence[BagRun]) -> str:
    """The Markdown table of `hfc compare`, one column per bag, with the bag's name as first row."""
    from hybrid_force_control.cli import format_table  # here, not at the top: cli imports this module

    rows = [{"bag": run.path.name, **metrics[run.label]} for run in runs]
    return format_table(rows, list(metrics))


# ---------------------------------------------------------------------------------- figures


class _Panels:
    """A figure of `rows` quantities, each drawn in a transient and a steady-state panel.

    Data is clipped to each panel's time window before it is drawn, so each panel's y range
    fits its own data (matplotlib autoscales on all data, not on the visible part).
    """

    def __init__(self, title: str, rows: Sequence[str], end: float, transient: float, row_height: float = 3.3) -> None:
        from matplotlib.figure import Figure  # no pyplot: no global state, Agg on savefig

        self.windows = [(0.0, min(transient, end))]
        if end > transient:
            self.windows.append((transient, end))
        ncols = len(self.windows)
        self.fig = Figure(figsize=(6.2 * ncols, 1.3 + row_height * len(rows)), layout="constrained")
        self.axes = self.fig.subplots(len(rows), ncols, squeeze=False, sharex="col")
        self.fig.suptitle(title, fontsize=13)
        first = "transient" if end > transient else "whole run"
        names = [f"{first}, 0–{self.windows[0][1]:g} s", f"steady state, t ≥ {transient:g} s"]
        for col, (lo, hi) in enumerate(self.windows):
            self.axes[0][col].set_title(names[col], fontsize=11)
            self.axes[-1][col].set_xlabel("t (s)")
            for row, ylabel in enumerate(rows):
                ax = self.axes[row][col]
                ax.set_xlim(lo, hi)
                ax.grid(True, alpha=0.3)
                ax.ticklabel_format(axis="y", useOffset=False)
                if col == 0:
                    ax.set_ylabel(ylabel)
        self.handles: dict[str, Any] = {}

    def plot(self, row: int, t: np.ndarray, v: np.ndarray, label: str | None = None, **style: Any) -> None:
        """Draw v(t) in both panels of row, each clipped to its window."""
        for col, (lo, hi) in enumerate(self.windows):
            keep = (t >= lo) & (t <= hi)
            (line,) = self.axes[row][col].plot(t[keep], v[keep], **style)
            if label is not None:
                self.handles.setdefault(label, line)

    def key(self, label: str, **style: Any) -> None:
        """A legend entry that no single line stands for (a colour or a line style)."""
        from matplotlib.lines import Line2D

        self.handles[label] = Line2D([], [], **style)

    def integer(self, row: int) -> None:
        """Integer ticks on row's y axis (counts)."""
        from matplotlib.ticker import MaxNLocator

        for ax in self.axes[row]:
            ax.yaxis.set_major_locator(MaxNLocator(integer=True))

    def band(self, row: int, lo: float, hi: float, label: str, **style: Any) -> None:
        for col in range(len(self.windows)):
            patch = self.axes[row][col].axhspan(lo, hi, **style)
            self.handles.setdefault(label, patch)

    def save(self, path: Path) -> Path:
        self.fig.legend(list(self.handles.values()), list(self.handles), loc="outside lower center", ncol=min(len(self.handles), 4), fontsize=10)
        self.fig.savefig(path, dpi=DPI)
        return path


def _color(i: int) -> str:
    return f"C{i % 10}"


def _reference(panels: _Panels, row: int, runs: Sequence[BagRun], name: str, values: Sequence[tuple[np.ndarray, np.ndarray]]) -> None:
    """Draw a reference signal once if every bag has the same, else per bag in its colour.

    Two references are the same if they agree where both were sampled (a shorter run's
    samples are a prefix of a longer one's); the longest is drawn.
    """
    long_t, long_v = max(values, key=lambda tv: tv[0].size)
    same = all(np.allclose(t, long_t[: t.size]) and np.allclose(v, long_v[: v.size]) for t, v in values)
    if same:
        panels.plot(row, long_t, long_v, label=name, color="k", linestyle="--", linewidth=1.2)
        return
    for i, (run, (t, v)) in enumerate(zip(runs, values)):
        panels.plot(row, t, v, label=f"{name}, {run.label}", color=_color(i), linestyle="--", linewidth=1.0, alpha=0.8)


def write_figures(runs: Sequence[BagRun], out: Path, transient: float = TRANSIENT_S) -> list[Path]:
    """Draw every figure of the module docstring into out; the paths written."""
    end = max(float(r.signals.t[-1]) for r in runs)
    written = []
    solid = dict(linewidth=1.4)

    def x_d(r: BagRun) -> tuple[np.ndarray, np.ndarray]:
        return r.signals.t, np.full_like(r.signals.t, r.signals.x_d)

    # Fig. 2 and 3: x, the normal axis, where the force laws differ.
    p = _Panels("Paper Fig. 2: tracking along x (x_d = wall_x + f_d / k_e, where the wall gives f_d)", ["x (m)"], end, transient, 4.0)
    for i, r in enumerate(runs):
        p.plot(0, r.signals.t, r.signals.r[:, 0], label=f"x, {r.label}", color=_color(i), **solid)
    _reference(p, 0, runs, "x_d", [x_d(r) for r in runs])
    written.append(p.save(out / FIGURES[0]))

    p = _Panels("Paper Fig. 3: tracking error along x", ["x − x_d (mm)"], end, transient, 4.0)
    for i, r in enumerate(runs):
        p.plot(0, r.signals.t, (r.signals.r[:, 0] - r.signals.x_d) * MM, label=r.label, color=_color(i), **solid)
    p.plot(0, np.array([0.0, end]), np.zeros(2), color="k", linewidth=0.8)
    written.append(p.save(out / FIGURES[1]))

    # Fig. 4 and 5: y, the tangential axis, held by the position loop alone.
    p = _Panels("Paper Fig. 4: tracking along y (y_d = 0.007 t + 0.5 in the paper)", ["y (m)"], end, transient, 4.0)
    for i, r in enumerate(runs):
        p.plot(0, r.signals.t, r.signals.r[:, 1], label=f"y, {r.label}", color=_color(i), **solid)
    _reference(p, 0, runs, "y_d", [(r.signals.t, r.signals.y_d) for r in runs])
    written.append(p.save(out / FIGURES[2]))

    p = _Panels("Paper Fig. 5: tracking error along y", ["y − y_d (mm)"], end, transient, 4.0)
    for i, r in enumerate(runs):
        p.plot(0, r.signals.t, (r.signals.r[:, 1] - r.signals.y_d) * MM, label=r.label, color=_color(i), **solid)
    p.plot(0, np.array([0.0, end]), np.zeros(2), color="k", linewidth=0.8)
    written.append(p.save(out / FIGURES[3]))

    # Fig. 6: the contact force.
    p = _Panels("Paper Fig. 6: contact force f on the wall", ["f (N)"], end, transient, 4.0)
    f_ds = sorted({r.signals.f_d for r in runs})
    for f_d in f_ds:
        p.band(0, f_d * (1 - SETTLING_BAND), f_d * (1 + SETTLING_BAND), f"±{SETTLING_BAND * 100:g} % of f_d (settling band)", color="0.85", zorder=0)
    for i, r in enumerate(runs):
        p.plot(0, r.signals.t, r.signals.f, label=f"f, {r.label}", color=_color(i), **solid)
    _reference(p, 0, runs, "f_d", [(r.signals.t, np.full_like(r.signals.t, r.signals.f_d)) for r in runs])
    written.append(p.save(out / FIGURES[4]))

    # The force loop's own signals (not in the paper).
    p = _Panels("Force controller state (not in the paper): /force_controller/state", ["e_f = f − f_d (N)", "network output (N)", "RAN hidden units"], end, transient, 2.6)
    for i, r in enumerate(runs):
        p.plot(0, r.state_t, r.state["e_f"], label=r.label, color=_color(i), **solid)
        p.plot(1, r.state_t, r.state["nn_output"], color=_color(i), **solid)
        p.plot(2, r.state_t, r.state["n_units"], color=_color(i), drawstyle="steps-post", **solid)
    p.integer(2)
    written.append(p.save(out / FIGURES[5]))

    # Joint torques: the command and its two parts.
    names = runs[0].scenario.sim.joint_names
    p = _Panels("Joint torques (not in the paper): command τ = τ_p + τ_f", [f"{n} torque (N·m)" for n in names], end, transient, 3.2)
    parts = {"τ_p, position loop": dict(linestyle="--", linewidth=0.9, alpha=0.7), "τ_f, force loop": dict(linestyle=":", linewidth=1.1, alpha=0.9)}
    for i, r in enumerate(runs):
        p.key(r.label, color=_color(i), **solid)
        for j in range(2):
            p.plot(j, r.signals.t, r.signals.tau[:, j], color=_color(i), **solid)
            p.plot(j, r.tau_p_t, r.tau_p[:, j], color=_color(i), **parts["τ_p, position loop"])
            p.plot(j, r.tau_f_t, r.tau_f[:, j], color=_color(i), **parts["τ_f, force loop"])
    p.key("τ, command (solid)", color="0.3", **solid)
    for name, style in parts.items():
        p.key(name, color="0.3", **style)
    written.append(p.save(out / FIGURES[6]))
    return written


# ---------------------------------------------------------------------------------- entry points


def write_report(bags: list[Path], out: Path, config: Path | None = None, transient: float = TRANSIENT_S) -> dict:
    """Write the figures, metrics.md and metrics.json of the module docstring for bags into out.

    config is the scenario file for bags without their own scenario.yaml. Returns
    {label: metrics}, as in metrics.json. Raises ConfigError (no or a bad scenario, or one
    that contradicts the recorded force law), BagError (a missing or unreadable bag) or, for an
    out where nothing can be written, ConfigError before anything is written.
    """
    if not bags:
        raise ConfigError("no bag given")
    bags = [Path(b) for b in bags]
    scenarios = [scenario_of(b, Path(config) if config else None) for b in bags]
    labels = unique_labels(bags, [law_label(s) for s in scenarios])
    runs = [load_run(b, s, lab) for b, s, lab in zip(bags, scenarios, labels)]
    metrics = {r.label: compute(r.signals) for r in runs}
    out = output_dir(out, "the report")
    write_figures(runs, out, transient)
    (out / METRICS_MD).write_text(metrics_table(metrics, runs) + "\n")
    (out / METRICS_JSON).write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics


def cmd_report(args: argparse.Namespace) -> int:
    out = Path(args.out)
    try:
        write_report([Path(b) for b in args.bags], out, Path(args.config) if args.config else None, args.transient)
    except (ConfigError, BagError) as exc:
        print(f"hfc: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write((out / METRICS_MD).read_text())
    print(f"hfc: wrote {', '.join(FIGURES)}, {METRICS_MD} and {METRICS_JSON} to {out}", file=sys.stderr)
    return 0


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0.0:
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text}")
    return value


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add `report` to an argparse subparsers object (cli.build_parser's)."""
    p = subparsers.add_parser("report", help="draw the paper's Figures 2-6 and a metrics table from bags")
    p.add_argument("bags", nargs="+", metavar="BAG", help="bag directories written by hfc run (overlaid in every figure)")
    p.add_argument("--out", required=True, metavar="DIR", help="directory for the PNGs, metrics.md and metrics.json (created if missing)")
    p.add_argument("--config", metavar="FILE", help=f"scenario file for bags without their own {SCENARIO_FILE}")
    p.add_argument("--transient", type=_positive, default=TRANSIENT_S, metavar="S", help=f"end of the transient panel, s (default {TRANSIENT_S:g}, where the RMS tracking windows start)")
    p.set_defaults(func=cmd_report)
    return p
