"""The offline engine on the paper's experiment: the paper's claims as measured numbers, and hfc's output."""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hybrid_force_control.config import load_scenario
from hybrid_force_control.arm import trig
from hybrid_force_control.engine import PROGRESS_EVERY, ClosedLoop, Run, run, signals
from hybrid_force_control.metrics import compute

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
FORCE_TOLERANCE = 0.1  # N, mean |e_f| over the last second (issue: both laws reach 5 N)
Y_TRACKING = 0.005  # m, RMS y error for t >= 1 s, the paper's "no obvious difference"
JSON_KEYS = {"controller", "learning_law", "settling_time_s", "overshoot_pct", "iae", "final_force_error_N", "y_rms_error_m", "x_rms_error_m"}


@pytest.fixture(scope="module")
def results() -> dict[str, tuple]:
    out = {}
    for name in ("paper_pd", "paper_rbfln_hji", "paper_rbfln_hji_adaptive", "wall_unilateral_pd", "wall_unilateral_rbfln_hji"):
        sc = load_scenario(CONFIG / f"{name}.yaml")
        r = run(sc)
        out[name] = (sc, r, compute(signals(r, sc)))
    return out


@pytest.mark.parametrize("name", ["paper_pd", "paper_rbfln_hji", "paper_rbfln_hji_adaptive", "wall_unilateral_pd", "wall_unilateral_rbfln_hji"])
def test_force_reaches_5N_and_y_tracks(results, name):
    """Every law brings the contact force to f_d = 5 N and tracks y_d = 0.007 t + 0.5 within 5 mm RMS."""
    m = results[name][2]
    assert m["final_force_error_N"] < FORCE_TOLERANCE
    assert m["y_rms_error_m"] < Y_TRACKING
    assert m["settling_time_s"] is not None


@pytest.mark.parametrize("nn", ["paper_rbfln_hji", "paper_rbfln_hji_adaptive"])
def test_rbfln_hji_beats_the_force_pd_as_the_paper_claims(results, nn):
    """RBFLN-HJI settles faster, overshoots less, has lower IAE and smaller x error than PD(57, 1.3)."""
    pd, m = results["paper_pd"][2], results[nn][2]
    assert m["settling_time_s"] < pd["settling_time_s"]
    assert m["overshoot_pct"] < pd["overshoot_pct"]
    assert m["iae"] < pd["iae"]
    assert m["x_rms_error_m"] < pd["x_rms_error_m"]


def test_network_grows_stays_bounded_and_prunes(results):
    """RAN adds units in the transient, never beyond max_units, and MRAN pruning removes the idle ones."""
    sc, r, m = results["paper_rbfln_hji"]
    assert 0 < m["units_max"] <= sc.ran.max_units
    assert m["units_final"] < m["units_max"]


@pytest.mark.parametrize("name", ["paper_pd", "paper_rbfln_hji"])
def test_pose_stays_clear_of_the_stretched_arm_singularity(results, name):
    """Over the run |q2| stays above 0.3 rad (det J = l1 l2 sin q2 stays above a third of its maximum)."""
    r = results[name][1]
    assert np.min(np.abs(np.sin(r.q[:, 1]))) > np.sin(0.3)
    assert np.max(np.hypot(r.r[:, 0], r.r[:, 1])) < 1.8 - 0.03


def test_unilateral_wall_never_pulls_and_approach_is_bounded(results):
    """On the one-sided wall the force is never negative, the tool meets the wall no faster than the
    approach speed, and the network neither grows nor learns before contact."""
    sc, r, _ = results["wall_unilateral_rbfln_hji"]
    assert np.all(r.f[:, 0] >= 0.0)
    first = int(np.flatnonzero(r.in_contact)[0])
    assert first > 100 and not r.in_contact[:first].any()
    impact_speed = (r.r[first, 0] - r.r[first - 1, 0]) / sc.sim.dt
    assert 0.0 < impact_speed <= sc.force.approach_speed
    assert np.all(r.n_units[:first] == 0) and np.all(r.nn_output[:first] == 0.0)


def test_hfc_run_offline_json(tmp_path):
    """`hfc run CONFIG --offline --json` prints one JSON object with the documented keys, equal to the engine's metrics."""
    out = subprocess.run([sys.executable, "-m", "hybrid_force_control.cli", "run", str(CONFIG / "paper_pd.yaml"), "--offline", "--json", "--duration", "2.0"],
                         capture_output=True, text=True, timeout=300, check=True)
    m = json.loads(out.stdout)
    assert JSON_KEYS <= set(m)
    assert m["controller"] == "pd" and m["learning_law"] is None
    sc = load_scenario(CONFIG / "paper_pd.yaml")
    import dataclasses

    sc = dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, duration=2.0))
    assert m == {"controller": "pd", "learning_law": None, **compute(signals(run(sc), sc))}


def test_hfc_run_offline_stops_where_the_state_leaves_the_guards_range():
    """Past the sim's max_joint_velocity the offline run stops with one line naming the step and the
    limit, exit status 1, as a diverged plant does (the paper runs peak at 10 rad/s in the start transient)."""
    out = subprocess.run([sys.executable, "-m", "hybrid_force_control.cli", "run", str(CONFIG / "paper_rbfln_hji.yaml"), "--offline",
                          "--set", "sim_node.max_joint_velocity=5.0"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "Traceback" not in out.stderr and out.stdout == ""
    line = out.stderr.strip()
    assert line.startswith("hfc: the arm left the controllers' input range in the step from t = 0.00") and line.endswith("rad/s > max_joint_velocity = 5"), line


def test_hfc_rejects_a_bad_config_in_one_line(tmp_path):
    """An unknown key gives exit status 2 and one line naming it, not a traceback."""
    bad = tmp_path / "bad.yaml"
    bad.write_text((CONFIG / "paper_pd.yaml").read_text().replace("pd_p: 57.0", "pd_gain: 57.0"))
    out = subprocess.run([sys.executable, "-m", "hybrid_force_control.cli", "run", str(bad), "--offline"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "pd_gain" in out.stderr and "Traceback" not in out.stderr and len(out.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("mode", [["--offline"], []])  # the offline engine, and a graph run before it starts a process
def test_hfc_refuses_a_bag_it_cannot_write_in_one_line(mode):
    """A bag where no directory can be made (/proc refuses even root): exit status 2, one line, no traceback, nothing run."""
    out = subprocess.run([sys.executable, "-m", "hybrid_force_control.cli", "run", str(CONFIG / "paper_pd.yaml"), *mode, "--bag", "/proc/hfc_bag",
                          "--duration", "0.1"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip() == "hfc: cannot write the bag /proc/hfc_bag in /proc: No such file or directory", out.stderr


CORE = ["arm", "params", "position", "force", "rbfln", "engine", "metrics", "mixer", "timebase", "pairing", "analysis", "lanes", "batch", "guard"]


@pytest.mark.parametrize("module", [f"hybrid_force_control/{m}.py" for m in CORE] + ["sim_node/plant.py", "sim_node/simulator.py"])
def test_core_imports_only_numpy_and_the_standard_library(module):
    """The control core stays free of ROS and message packages; nodes wrap it."""
    tree = ast.parse((ROOT / module).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module.split(".")[0])
    allowed = {"numpy", "hybrid_force_control", "sim_node", "__future__"} | set(sys.stdlib_module_names)
    assert imported <= allowed, imported - allowed
    core_modules = {f"hybrid_force_control.{m}" for m in CORE} | {"sim_node.plant", "sim_node.simulator"}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module.split(".")[0] in ("hybrid_force_control", "sim_node"):
            assert node.module in core_modules, node.module


def short(name: str, duration: float):
    import dataclasses

    sc = load_scenario(CONFIG / f"{name}.yaml")
    return dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, duration=duration))


def test_run_has_one_row_per_period_with_documented_shapes():
    """run() returns numpy arrays, one row per control period: pairs as (N, 2) floats, time as int64 ns."""
    sc = short("paper_rbfln_hji", 0.3)
    r = run(sc)
    n = sc.sim.steps
    assert r.t_ns.dtype == np.int64
    np.testing.assert_array_equal(r.t_ns, np.arange(n) * sc.sim.dt_ns)
    for name in ("q", "dq", "r", "f", "r_d", "tau_p", "tau_f", "tau"):
        value = getattr(r, name)
        assert value.shape == (n, 2) and value.dtype == np.float64, name
    for name in ("e_f", "de_f", "x2", "nn_output", "U"):
        assert getattr(r, name).shape == (n,) and getattr(r, name).dtype == np.float64, name
    assert r.in_contact.dtype == np.bool_ and np.issubdtype(r.n_units.dtype, np.integer)
    np.testing.assert_allclose(r.tau, r.tau_p + r.tau_f, rtol=1e-12, atol=1e-9)  # no limit is hit in 0.3 s
    np.testing.assert_allclose(r.r_d[:, 1], sc.position.y_d0 + sc.position.y_d_rate * r.t, rtol=1e-15)
    np.testing.assert_allclose(r.e_f, r.f[:, 0] - sc.force.f_d, rtol=1e-15, atol=1e-15)
    assert r.n_units.max() > 0


@pytest.mark.parametrize("name", ["paper_pd", "paper_rbfln_hji", "wall_unilateral_rbfln_hji"])
def test_the_loops_given_the_sensors_sines_compute_what_they_compute_from_q(name):
    """ClosedLoop hands both loops the sines and cosines of q from the sensors; a second pair of controllers
    that gets q alone, as a node does, answers every step with the same torques and signals, bit for bit."""
    sc = short(name, 0.3)
    loop = ClosedLoop.of(sc)
    twin = ClosedLoop.of(sc)
    for _ in range(sc.sim.steps):
        m, t, tau_p, tau_f, tau, state = loop.step()
        assert m.sines == trig(*m.q)[:4]
        assert twin.position.step(t, m.q, m.dq) == tau_p
        assert twin.force.torque(t, m.q, m.dq, m.f, m.tau) == tau_f
        assert twin.force.adapt() == state


def test_a_run_of_no_steps_is_empty():
    """A run of zero steps has arrays of zero rows with the same trailing shapes."""
    r = run(short("paper_pd", 0.0))
    assert isinstance(r, Run)
    assert r.t_ns.shape == (0,) and r.q.shape == (0, 2) and r.tau.shape == (0, 2) and r.U.shape == (0,)
    assert r.n_units.dtype == np.int64 and r.in_contact.dtype == np.bool_


def test_progress_is_reported_every_few_steps_and_at_the_end():
    """progress(k, n) comes every PROGRESS_EVERY steps and once for the last step."""
    sc = short("paper_pd", 0.25)
    calls = []
    run(sc, progress=lambda k, n: calls.append((k, n)))
    n = sc.sim.steps
    assert n % PROGRESS_EVERY != 0
    assert calls == [(k, n) for k in range(PROGRESS_EVERY, n, PROGRESS_EVERY)] + [(n, n)]


def test_offline_bag_carries_clock_every_clock_period(tmp_path):
    """/clock comes with every clock_period of sim time (default 10 ms), or every step at dt."""
    from hybrid_force_control import messages as m
    from hybrid_force_control.runbag import read_topics, write_run_bag

    for period, every in ((0.01, 10), (0.001, 1)):
        sc = load_scenario(CONFIG / "paper_pd.yaml", {"sim_node": {"duration": 0.05, "clock_period": period}})
        msgs = read_topics(write_run_bag(run(sc), sc, tmp_path / str(every)), [m.TOPIC_CLOCK, m.TOPIC_JOINT_STATES])
        clock = [c.clock.sec * 10**9 + c.clock.nanosec for c in msgs[m.TOPIC_CLOCK]]
        states = [m.stamp_ns(s) for s in msgs[m.TOPIC_JOINT_STATES]]
        assert len(states) == 50 and clock == states[::every]


@pytest.mark.parametrize("period", [0.0015, 0.0005])
def test_clock_period_must_be_a_whole_multiple_of_dt(period):
    from hybrid_force_control.params import ConfigError

    with pytest.raises(ConfigError, match="whole multiple of dt"):
        load_scenario(CONFIG / "paper_pd.yaml", {"sim_node": {"clock_period": period}})


@pytest.mark.parametrize("kill_at", [1500, 2300, 3000])
def test_a_restarted_force_controller_whose_first_torques_went_unheard_takes_the_force_back(kill_at):
    """The graph's kill test offline: the force part is zero for 700 steps, then a fresh controller computes 5
    steps whose torques the plant never gets (the mixer had declared it silent), then its torques are applied.
    Its network takes the normal force of the torque the plant applied (the joint state's effort), not its own
    U, so it does not learn the unheard U as disturbance: the force is back at f_d 2 s later."""
    from hybrid_force_control.engine import ClosedLoop
    from hybrid_force_control.force import ForceController

    sc = load_scenario(CONFIG / "paper_rbfln_hji.yaml")
    loop = ClosedLoop.of(sc)
    for _ in range(kill_at):
        loop.step()
    loop.force = ForceController(sc.force, sc.force_arm, sc.ran)
    errors, reach = [], []
    for k in range(-700, 2200):
        m = loop.sim.measure()
        t = m.t_ns / 1e9
        tau_p = loop.position.step(t, m.q, m.dq)
        tau_f = loop.force.step(t, m.q, m.dq, m.f, m.tau)[0] if k >= 0 else (0.0, 0.0)
        loop.sim.advance(loop.mixer.step(t, tau_p, tau_f if k >= 5 else (0.0, 0.0)))
        errors.append(abs(m.f[0] - sc.force.f_d))
        reach.append(np.hypot(*m.r))
    assert max(errors[:700]) > 1.0  # the fault moved the force: the test shows something
    assert max(errors[-200:]) < FORCE_TOLERANCE and loop.force.net.n_units < sc.ran.max_units
    assert max(reach) < 1.77  # README: clear of the stretched arm
