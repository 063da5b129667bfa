"""`hfc sweep`: draws, local process pool, a real Dask scheduler and worker on loopback, outputs."""
import contextlib
import csv
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hybrid_force_control import lanes, sweep
from hybrid_force_control.config import load_scenario
from hybrid_force_control.graph import stop_processes

ROOT = Path(__file__).resolve().parents[1]
HFC = str(Path(sys.executable).parent / "hfc")
SWEEP_ARGS = ["--runs", "6", "--duration", "0.6", "--chunk", "4", "--seed", "7"]


def test_draws_depend_on_seed_and_index_only():
    ranges = sweep.Ranges()
    a = [sweep.draw(ranges, 3, i) for i in range(5)]
    assert a == [sweep.draw(ranges, 3, i) for i in range(5)]
    assert a != [sweep.draw(ranges, 4, i) for i in range(5)]
    for d in a:
        for name in sweep.FACTORS:
            lo, hi = getattr(ranges, name)
            assert lo <= d[name] <= hi


def test_factors_change_the_plant_only():
    base = load_scenario(ROOT / "config" / "paper_rbfln_hji.yaml")
    s = sweep.with_factors(base, {"wall_stiffness": 120.0, "mass_factor": 1.5, "disturbance_amplitude": 1.25, "friction_factor": 2.0})
    assert s.plant.contact.wall_stiffness == 120.0
    assert s.plant.arm.m2 == base.force_arm.m2 * 1.5
    assert s.plant.disturbance.disturbance_amplitude == (1.25, 1.25)
    assert s.plant.disturbance.joint_viscous == tuple(2.0 * v for v in base.plant.disturbance.joint_viscous)
    assert (s.force, s.position, s.sim, s.ran, s.mixer) == (base.force, base.position, base.sim, base.ran, base.mixer)


def test_chunking_does_not_change_results():
    base = load_scenario(ROOT / "config" / "paper_pd.yaml")
    import dataclasses
    base = dataclasses.replace(base, sim=dataclasses.replace(base.sim, duration=0.5))
    whole = sweep.run_chunk(base, sweep.Ranges(), 1, range(4))
    parts = sweep.run_chunk(base, sweep.Ranges(), 1, [0, 1]) + sweep.run_chunk(base, sweep.Ranges(), 1, [2, 3])
    assert [r["iae"] for r in whole] == pytest.approx([r["iae"] for r in parts], rel=1e-12)


def read_rows(out: Path) -> list[dict]:
    with (out / "sweep.csv").open() as fh:
        return list(csv.DictReader(fh))


def test_local_sweep_writes_table_csv_and_plots(tmp_path):
    out = tmp_path / "local"
    proc = subprocess.run([HFC, "sweep", *SWEEP_ARGS, "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    rows = read_rows(out)
    assert len(rows) == 3 * 6 and {r["controller"] for r in rows} == {"paper_pd", "paper_rbfln_hji", "paper_rbfln_hji_adaptive"}
    assert "| controller | runs | converged |" in proc.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["meta"]["runs"] == 6 and summary["meta"]["scheduler"].startswith("local, ")
    assert summary["meta"]["numpy"] == [lanes.dispatch()]  # the workers' numpy, which rounds the batch's elementary functions
    assert "hfc: note" not in proc.stderr
    for png in ("boxplots.png", "final_error_vs_factors.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Converged share by wall stiffness" in (out / "summary.md").read_text()


@pytest.mark.parametrize("args, message", [
    (["--runs", "0"], "must be at least 1"),
    (["--wall-stiffness", "200:50"], "LOW <= HIGH"),
    (["--wall-stiffness", "abc"], "LOW:HIGH"),
    # draws beyond the plant parameters' bounds, which a scenario file could not hold
    (["--wall-stiffness", "0:100"], "wall_stiffness: 0.0 is below the minimum 1.0"),
    (["--mass-factor=0:1"], "m2: 0.0 is below the minimum"),
    (["--friction-factor=-1:1"], "joint_viscous: -0.5 is below the minimum 0.0"),
    (["--disturbance-amplitude=-1:1"], "disturbance_amplitude: -1.0 is below the minimum 0.0"),
    (["--duration", "0.0001"], "holds no step"),
    (["config/paper_pd.yaml", "config/paper_pd.yaml"], "two configs named paper_pd"),  # one controller's results would replace the other's
])
def test_bad_arguments_are_refused_with_a_reason(tmp_path, args, message):
    proc = subprocess.run([HFC, "sweep", *args, "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and message in proc.stderr
    assert not (tmp_path / "x").exists()


def test_an_output_directory_it_cannot_write_is_refused_before_any_run():
    """--out where no directory can be made (/proc refuses even root): one line at once, not a traceback after the runs."""
    proc = subprocess.run([HFC, "sweep", "--runs", "2", "--out", "/proc/hfc_sweep"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.strip() == "hfc: cannot write the sweep's results in /proc/hfc_sweep: No such file or directory", proc.stderr


@contextlib.contextmanager
def dask_cluster_of(tmp_path, worker_env=None):
    """A real Dask scheduler and one worker (its environment extended by worker_env), separate
    processes on loopback; yields the scheduler's address, and stops both afterwards."""
    bin_dir = Path(sys.executable).parent
    scheduler_file = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    procs = [subprocess.Popen([str(bin_dir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                               "--scheduler-file", str(scheduler_file)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.exists() or not scheduler_file.read_text().strip():
            assert time.monotonic() < deadline, "dask scheduler did not start"
            time.sleep(0.2)
        address = json.loads(scheduler_file.read_text())["address"]
        assert re.match(r"tcp://127\.0\.0\.1:\d+", address)
        procs.append(subprocess.Popen([str(bin_dir / "dask"), "worker", address, "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                                       "--host", "127.0.0.1"], env={**env, **(worker_env or {})}, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        yield address
    finally:
        stop_processes(procs[::-1], signal.SIGTERM, timeout=20)  # the worker before the scheduler


@pytest.fixture
def dask_cluster(tmp_path):
    with dask_cluster_of(tmp_path) as address:
        yield address


def test_dask_scheduler_gives_the_local_results(tmp_path, dask_cluster):
    local, remote = tmp_path / "local", tmp_path / "dask"
    for out, extra in ((local, []), (remote, ["--scheduler", dask_cluster])):
        proc = subprocess.run([HFC, "sweep", *SWEEP_ARGS, "--out", str(out), *extra], capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr
    assert read_rows(remote) == read_rows(local)
    meta = json.loads((remote / "summary.json").read_text())["meta"]
    assert meta["scheduler"] == dask_cluster and meta["numpy"] == [lanes.dispatch()]


def test_a_worker_whose_numpy_rounds_otherwise_is_named(tmp_path):
    """A worker whose numpy dispatches its elementary functions to other SIMD targets than this
    machine's (here: with every optional target turned off, as on an older CPU) is recorded in
    summary.json, and the sweep says that its runs may differ from a local sweep's."""
    loops = [loop for types in lanes.inexact_loops().values() for loop in types.values()]
    targets = sorted({t for loop in loops for t in loop["available"].split() if not t.startswith("baseline")})  # numpy's own names
    off = {"NPY_DISABLE_CPU_FEATURES": " ".join(targets)}
    worker = subprocess.run([sys.executable, "-c", "from hybrid_force_control.lanes import dispatch; print(dispatch())"],
                            env={**os.environ, **off}, capture_output=True, text=True, check=True).stdout.strip()
    assert worker != lanes.dispatch(), f"this CPU has no optional SIMD target to turn off (numpy's: {targets})"
    with dask_cluster_of(tmp_path, off) as address:
        proc = subprocess.run([HFC, "sweep", *SWEEP_ARGS, "--out", str(tmp_path / "dask"), "--scheduler", address],
                              capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "dask" / "summary.json").read_text())["meta"]["numpy"] == [worker]
    assert f"hfc: note: the workers' numpy ({worker}) is not this machine's ({lanes.dispatch()})" in proc.stderr
