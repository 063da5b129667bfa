"""Monte Carlo robustness sweep: `hfc sweep`, the batched engine over distributions of the plant.

Each run i of a sweep draws its true plant from np.random.default_rng([seed, i]), so a run's
parameters depend on the seed and its index only, never on how the runs are split into chunks
or on which worker runs them:

- wall stiffness k_e ~ U(stiffness)            (the controllers keep their nominal k_e)
- payload: plant m2 = nominal m2 x U(mass)      (the controllers keep their nominal m2)
- disturbance amplitude a ~ U(disturbance) on both joints
- joint friction: viscous and Coulomb = the config's x U(friction)

Every controller config sees the same draws. The runs go in chunks, each chunk one batch of the
batched engine (hybrid_force_control.batch); the chunks run on a local process pool with one
worker per core, or with --scheduler on an existing Dask distributed cluster. Both paths call
run_chunk, so they give the same numbers on workers whose numpy runs its elementary functions
on the same SIMD targets (lanes.dispatch, which summary.json records for the workers); the
sweep notes workers that do not, whose last bits, and with them a borderline run, may differ.

A run converges when its force settles: |f - f_d| stays within 5 % of f_d up to the end
(metrics.settling_time_s is not None) and nothing diverged.
"""
from __future__ import annotations

import argparse
import concurrent.futures
import csv
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from hybrid_force_control.batch import run_batch
from hybrid_force_control.config import load_scenario
from hybrid_force_control.engine import Scenario
from hybrid_force_control.lanes import dispatch
from hybrid_force_control.params import ConfigError, check_value, output_dir

DEFAULT_CONFIGS = ("config/paper_pd.yaml", "config/paper_rbfln_hji.yaml", "config/paper_rbfln_hji_adaptive.yaml")
FACTORS = ("wall_stiffness", "mass_factor", "disturbance_amplitude", "friction_factor")
METRICS = ("settling_time_s", "overshoot_pct", "iae", "final_force_error_N")
METRIC_LABELS = {"settling_time_s": "settling time, s", "overshoot_pct": "overshoot, %", "iae": "IAE, N s", "final_force_error_N": "final |e_f|, N"}


@dataclasses.dataclass(frozen=True)
class Ranges:
    """Uniform ranges (low, high) of the sweep's factors."""

    wall_stiffness: tuple = (50.0, 1000.0)  # N/m; the configs' nominal 75, the README's stiffness table 50-200
    mass_factor: tuple = (0.8, 2.0)  # plant m2 / nominal m2; the paper configs use 1.2
    disturbance_amplitude: tuple = (0.0, 5.0)  # N m; the paper configs use 0.5
    friction_factor: tuple = (0.0, 3.0)  # x the config's joint friction


# The default batch width's limit. A batch's step costs about 0.5 ms whatever its width, plus
# 1.4 µs a lane (README "What limits each figure"), so wider batches cost less per run: `hfc sweep
# --runs 1000` (three controllers, 2 workers) took 47.3 s in batches of 250 and 31.8 s in batches
# of 500, with the same sweep.csv byte for byte. A batch keeps four signals of every lane at every
# step, 26 bytes: 130 MB per worker for 500 lanes of a 10 s run.
MAX_CHUNK = 500


def draw(ranges: Ranges, seed: int, i: int) -> dict[str, float]:
    """The factors of run i."""
    rng = np.random.default_rng([seed, i])
    return {name: float(rng.uniform(*getattr(ranges, name))) for name in FACTORS}


def with_factors(base: Scenario, factors: dict[str, float]) -> Scenario:
    """base with its true plant changed by one draw."""
    p = base.plant
    d = p.disturbance
    a = factors["disturbance_amplitude"]
    k = factors["friction_factor"]
    return dataclasses.replace(base, plant=dataclasses.replace(
        p,
        arm=dataclasses.replace(p.arm, m2=base.force_arm.m2 * factors["mass_factor"]),
        contact=dataclasses.replace(p.contact, wall_stiffness=factors["wall_stiffness"]),
        disturbance=dataclasses.replace(
            d, disturbance_amplitude=(a, a),
            joint_viscous=tuple(k * v for v in d.joint_viscous), joint_coulomb=tuple(k * v for v in d.joint_coulomb),
        ),
    ))


def check_ranges(base: Scenario, ranges: Ranges) -> None:
    """Raise ConfigError if a draw of ranges gives base a plant that a scenario file could not
    hold (a parameter beyond its declared bounds, e.g. wall_stiffness below 1 N/m): with_factors
    is linear in each factor, so the ranges' two corners bound every draw."""
    for end in (0, 1):
        plant = with_factors(base, {name: getattr(ranges, name)[end] for name in FACTORS}).plant
        for part in (plant.arm, plant.contact, plant.disturbance):
            for field in dataclasses.fields(part):
                check_value(field, getattr(part, field.name))


def run_chunk(base: Scenario, ranges: Ranges, seed: int, indices: Sequence[int]) -> list[dict]:
    """Rows (index, factors, metrics, converged) of runs `indices`, as one batch."""
    draws = [draw(ranges, seed, i) for i in indices]
    result = run_batch([with_factors(base, f) for f in draws])
    rows = []
    for lane, (i, factors) in enumerate(zip(indices, draws)):
        m = result.metrics(lane)
        finite = all(v is None or math.isfinite(v) for v in m.values())
        m = {k: (v if v is None or math.isfinite(v) else None) for k, v in m.items()}
        rows.append({"run": i, **factors, **m, "converged": finite and m["settling_time_s"] is not None})
    return rows


def chunks(n: int, size: int) -> list[range]:
    return [range(a, min(a + size, n)) for a in range(0, n, size)]


class Bar:
    """A one-line progress bar on stderr: runs done of all, and the time left."""

    def __init__(self, total: int, stream=sys.stderr, enabled: bool = True) -> None:
        self.total, self.stream, self.enabled = total, stream, enabled
        self.done, self.start = 0, time.monotonic()

    def add(self, n: int) -> None:
        self.done += n
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.start
        left = elapsed / self.done * (self.total - self.done) if self.done else 0.0
        width = 30
        fill = int(width * self.done / self.total) if self.total else width
        self.stream.write(f"\rsweep [{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} runs, {elapsed:.0f} s, ~{left:.0f} s left")
        if self.done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def chunk_task(base: Scenario, ranges: Ranges, seed: int, indices: Sequence[int]) -> tuple[list[dict], str]:
    """run_chunk's rows, and the numpy dispatch of the worker that ran them (lanes.dispatch)."""
    return run_chunk(base, ranges, seed, indices), dispatch()


def run_sweep(
    bases: dict[str, Scenario], ranges: Ranges, runs: int, seed: int, chunk: int,
    workers: int | None = None, scheduler: str | None = None, bar: Bar | None = None,
) -> tuple[dict[str, list[dict]], list[str]]:
    """(rows per controller label, sorted by run index; the distinct numpy dispatches of the
    workers that ran them), on local processes or on a Dask cluster."""
    tasks = [(label, idx) for label in bases for idx in chunks(runs, chunk)]
    out: dict[str, list[dict]] = {label: [] for label in bases}
    seen: set[str] = set()

    def collect(label: str, result: tuple[list[dict], str]) -> None:
        rows, numpy_dispatch = result
        out[label].extend(rows)
        seen.add(numpy_dispatch)
        if bar is not None:
            bar.add(len(rows))

    if scheduler:
        try:
            from distributed import Client, as_completed
        except ImportError as exc:
            raise ConfigError("--scheduler needs Dask distributed: pip install 'dask[distributed]'") from exc
        with Client(scheduler, timeout="30s") as client:
            futures = {client.submit(chunk_task, bases[label], ranges, seed, list(idx), pure=False): label for label, idx in tasks}
            for future in as_completed(futures):
                collect(futures[future], future.result())
    else:
        with concurrent.futures.ProcessPoolExecutor(max_workers=workers or os.cpu_count()) as pool:
            futures = {pool.submit(chunk_task, bases[label], ranges, seed, list(idx)): label for label, idx in tasks}
            for future in concurrent.futures.as_completed(futures):
                collect(futures[future], future.result())
    return {label: sorted(rows, key=lambda r: r["run"]) for label, rows in out.items()}, sorted(seen)


def summary(results: dict[str, list[dict]]) -> list[dict]:
    """Per controller: share converged and median [p10, p90] of each metric over the runs that have it."""
    table = []
    for label, rows in results.items():
        entry = {"controller": label, "runs": len(rows), "converged_pct": 100.0 * sum(r["converged"] for r in rows) / max(len(rows), 1)}
        for name in METRICS:
            values = np.array([r[name] for r in rows if r[name] is not None], dtype=float)
            entry[name] = tuple(np.percentile(values, (50, 10, 90))) if values.size else None
        table.append(entry)
    return table


def format_summary(table: list[dict]) -> str:
    head = "| controller | runs | converged | " + " | ".join(f"{METRIC_LABELS[m]} median [p10, p90]" for m in METRICS) + " |"
    lines = [head, "|" + "---|" * (3 + len(METRICS))]
    for e in table:
        cells = [f"{v[0]:.3g} [{v[1]:.3g}, {v[2]:.3g}]" if v else "-" for v in (e[m] for m in METRICS)]
        lines.append(f"| {e['controller']} | {e['runs']} | {e['converged_pct']:.1f} % | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def where_it_fails(results: dict[str, list[dict]], factor: str = "wall_stiffness", bins: int = 6) -> str:
    """Share converged per bin of one factor, per controller, as a Markdown table."""
    all_rows = [r for rows in results.values() for r in rows]
    lo, hi = min(r[factor] for r in all_rows), max(r[factor] for r in all_rows)
    edges = np.linspace(lo, hi, bins + 1)
    head = "| controller | " + " | ".join(f"{factor} {a:.3g}-{b:.3g}" for a, b in zip(edges[:-1], edges[1:])) + " |"
    lines = [head, "|" + "---|" * (bins + 1)]
    for label, rows in results.items():
        cells = []
        for a, b in zip(edges[:-1], edges[1:]):
            inside = [r for r in rows if a <= r[factor] <= b]
            cells.append(f"{100.0 * sum(r['converged'] for r in inside) / len(inside):.0f} % ({len(inside)})" if inside else "-")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write_outputs(results: dict[str, list[dict]], out: Path, meta: dict) -> list[Path]:
    """sweep.csv, summary.md, summary.json and boxplots.png / convergence.png in out."""
    out.mkdir(parents=True, exist_ok=True)
    columns = ["controller", "run", *FACTORS, "converged", *METRICS, "rms_force_error_N", "x_rms_error_m", "y_rms_error_m", "peak_torque_Nm", "units_max"]
    with (out / "sweep.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, columns, extrasaction="ignore")
        w.writeheader()
        for label, rows in results.items():
            for r in rows:
                w.writerow({"controller": label, **r})
    table = summary(results)
    text = format_summary(table)
    (out / "summary.md").write_text(f"{text}\n\nConverged share by wall stiffness (runs per bin in brackets):\n\n{where_it_fails(results)}\n\n"
                                    f"Converged share by payload (plant m2 / nominal m2):\n\n{where_it_fails(results, 'mass_factor')}\n")
    (out / "summary.json").write_text(json.dumps({"meta": meta, "summary": table}, indent=2))
    return [out / "sweep.csv", out / "summary.md", *plot(results, out)]


def plot(results: dict[str, list[dict]], out: Path) -> list[Path]:
    from matplotlib.figure import Figure  # no pyplot: no global state, Agg on savefig

    labels = list(results)
    fig = Figure(figsize=(12, 3.6), layout="constrained")
    for ax, name in zip(fig.subplots(1, len(METRICS)), METRICS):
        data = [[r[name] for r in results[label] if r[name] is not None] for label in labels]
        ax.boxplot([d if d else [np.nan] for d in data], tick_labels=[f"{label.replace('_', chr(10))}\n({len(d)})" for label, d in zip(labels, data)], showfliers=True)
        ax.set_title(METRIC_LABELS[name], fontsize=10)
        ax.tick_params(axis="x", labelsize=7)
        if name in ("iae", "final_force_error_N"):
            ax.set_yscale("log")
    fig.suptitle(f"{len(next(iter(results.values())))} runs per controller; boxes over the runs that reached f_d (count below)", fontsize=10)
    box = out / "boxplots.png"
    fig.savefig(box, dpi=110)

    fig = Figure(figsize=(12, 3.6), layout="constrained")
    for ax, factor in zip(fig.subplots(1, len(FACTORS)), FACTORS):
        for label in labels:
            rows = results[label]
            x = np.array([r[factor] for r in rows])
            y = np.array([r["final_force_error_N"] if r["final_force_error_N"] is not None else np.nan for r in rows])
            ax.scatter(x, y, s=6, label=label, alpha=0.6)
        ax.set_xlabel(factor, fontsize=9)
        ax.set_yscale("log")
        ax.set_ylabel("final |e_f|, N", fontsize=9)
    fig.axes[0].legend(fontsize=7)
    scatter = out / "final_error_vs_factors.png"
    fig.savefig(scatter, dpi=110)
    return [box, scatter]


def _range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LOW:HIGH, got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise argparse.ArgumentTypeError(f"expected finite LOW <= HIGH, got {text!r}")
    return lo, hi


def _count(text: str) -> int:
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError("must be at least 1")
    return n


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("sweep", help="Monte Carlo robustness sweep of several controllers (batched offline engine)")
    p.add_argument("configs", nargs="*", default=list(DEFAULT_CONFIGS), help=f"scenario files (default: {' '.join(DEFAULT_CONFIGS)})")
    p.add_argument("--runs", type=_count, default=200, help="runs per controller (default 200)")
    p.add_argument("--seed", type=int, default=0, help="seed of the draws (default 0)")
    p.add_argument("--duration", type=float, help="simulated seconds per run, instead of the config's")
    p.add_argument("--chunk", type=_count, help=f"runs per batch (default: runs split evenly over the workers, at most {MAX_CHUNK})")
    p.add_argument("--workers", type=_count, help=f"local worker processes (default: every core, {os.cpu_count()})")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask distributed scheduler, e.g. tcp://10.0.0.5:8786, instead of local processes")
    p.add_argument("--out", default="bags/sweep", help="output directory (default bags/sweep)")
    for name, default in dataclasses.asdict(Ranges()).items():
        p.add_argument(f"--{name.replace('_', '-')}", type=_range, default=default, metavar="LOW:HIGH", help=f"uniform range (default {default[0]:g}:{default[1]:g})")
    p.set_defaults(func=cmd_sweep)
    return p


def cmd_sweep(args: argparse.Namespace) -> int:
    ranges = Ranges(**{name: getattr(args, name) for name in FACTORS})
    if args.duration is not None and not args.duration > 0.0:
        raise ConfigError("--duration must be positive")
    bases = {}
    for config in args.configs:
        if Path(config).stem in bases:  # the results are keyed by it: the second would replace the first
            raise ConfigError(f"two configs named {Path(config).stem}: the sweep names each controller by its file's name")
        s = load_scenario(config)
        if args.duration is not None:
            s = dataclasses.replace(s, sim=dataclasses.replace(s.sim, duration=args.duration))
            if s.sim.steps < 1:
                raise ConfigError(f"--duration {args.duration} s holds no step of dt = {s.sim.dt} s")
        try:
            check_ranges(s, ranges)
        except ConfigError as exc:
            raise ConfigError(f"the ranges give {config} a plant beyond its parameters' bounds: {exc}") from None
        bases[Path(config).stem] = s
    out = output_dir(args.out, "the sweep's results")  # before the runs, not after them
    workers = args.workers or os.cpu_count() or 1
    chunk = args.chunk or min(MAX_CHUNK, math.ceil(args.runs / workers))  # one batch per worker and controller
    bar = Bar(args.runs * len(bases), enabled=sys.stderr.isatty())
    t0 = time.monotonic()
    results, numpy_dispatch = run_sweep(bases, ranges, args.runs, args.seed, chunk, workers=workers, scheduler=args.scheduler, bar=bar)
    wall = time.monotonic() - t0
    meta = {"configs": list(args.configs), "runs": args.runs, "seed": args.seed, "ranges": dataclasses.asdict(ranges),
            "scheduler": args.scheduler or f"local, {workers} processes", "chunk": chunk, "wall_s": wall, "numpy": numpy_dispatch}
    local = dispatch()
    if numpy_dispatch != [local]:
        print(f"hfc: note: the workers' numpy ({' | '.join(numpy_dispatch)}) is not this machine's ({local}): "
              "its elementary functions round differently, so these runs may differ from a local sweep's in the last bits, "
              "and a borderline run's convergence with them", file=sys.stderr)
    files = write_outputs(results, out, meta)
    print(format_summary(summary(results)))
    print(f"\n{sum(len(r) for r in results.values())} runs in {wall:.1f} s ({meta['scheduler']}); wrote {', '.join(str(f) for f in files)}")
    return 0
