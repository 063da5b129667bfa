"""Node parameters over DDS: --params-file loading and refusal, descriptors, live updates that are
validated by the node (rejected with a reason, old value kept) and applied at a step boundary."""
from __future__ import annotations

import dataclasses
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters, SetParametersAtomically
from rclpy.parameter import Parameter, parameter_value_to_python
from sensor_msgs.msg import JointState

from hybrid_force_control import messages as m
from hybrid_force_control.config import load_scenario, node_parameter_names
from hybrid_force_control.force import ForceConfig, ForceController
from hybrid_force_control.timebase import ns_to_s
from rosutil import CONFIG, Probe, probe, processes, start
from sim_node.plant import ContactParams

PD = CONFIG / "paper_pd.yaml"
HJI = CONFIG / "paper_rbfln_hji.yaml"
NAMES = ("joint1", "joint2")
DT_NS = 1_000_000
TIMEOUT = 20.0  # s, for discovery, answers and exits on a loaded machine
Q = (0.45, -1.05)  # rad
DQ = (0.1, -0.2)  # rad/s
F = (4.2, 0.0)  # N, below f_d = 5 N, so e_f != 0 and the gains matter


# --- service helpers ----------------------------------------------------------------------------
def call(p: Probe, srv_type, name: str, request) -> Any:
    """Call service `name` from the probe and return its response."""
    client = p.node.create_client(srv_type, name)
    try:
        return p.call(client, request, TIMEOUT, f"the answer of {name}")
    finally:
        p.node.destroy_client(client)


def get(p: Probe, node: str, *names: str) -> dict[str, Any]:
    """{name: value} of `names` as the node's GetParameters service reports them."""
    response = call(p, GetParameters, f"/{node}/get_parameters", GetParameters.Request(names=list(names)))
    assert len(response.values) == len(names), f"{node} did not report every one of {names}"
    return {n: parameter_value_to_python(v) for n, v in zip(names, response.values)}


def set_one(p: Probe, node: str, name: str, value: Any):
    """The SetParametersResult of setting one parameter through the node's set_parameters service."""
    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    (result,) = call(p, SetParameters, f"/{node}/set_parameters", request).results
    return result


def set_atomically(p: Probe, node: str, values: dict[str, Any]):
    """The SetParametersResult of setting `values` together through set_parameters_atomically."""
    request = SetParametersAtomically.Request(parameters=[Parameter(n, value=v).to_parameter_msg() for n, v in values.items()])
    return call(p, SetParametersAtomically, f"/{node}/set_parameters_atomically", request).result


def file_values(path: Path, node: str) -> dict[str, Any]:
    """The values that parameter file `path` gives `node`: its '/**' block, then its own block, declared names only."""
    tree = yaml.safe_load(path.read_text())
    values = dict(tree.get("/**", {}).get("ros__parameters", {}))
    values.update(tree[node]["ros__parameters"])
    return {k: v for k, v in values.items() if k in node_parameter_names(node)}  # rcl skips '/**' keys a node lacks


# --- --params-file ------------------------------------------------------------------------------
def test_node_reports_the_values_of_its_params_file():
    """force_controller started with paper_pd.yaml reports that file's values (node block and '/**') over GetParameters."""
    expected = file_values(PD, "force_controller")
    assert expected["controller"] == "pd" and expected["pd_p"] == 57.0  # the file this test is about
    with processes(start("force_controller", PD)), probe() as p:
        got = get(p, "force_controller", *expected)
        default = get(p, "force_controller", "gamma")  # not in the file: the dataclass default
    for name, value in expected.items():
        assert got[name] == (list(value) if isinstance(value, list) else value), name
    assert got["controller"] == "pd" and got["pd_p"] == 57.0 and got["pd_d"] == 1.3 and got["m2"] == 1.5
    assert default["gamma"] == ForceConfig.gamma


# Unquoted scalars whose YAML 1.1 type (PyYAML) is not rcl's, and some whose type is the same.
RCL_SCALARS = ["1e-1", "5.7e1", "1E-3", "nan", "NaN", "inf", "-inf", ".nan", ".inf", "-.inf", "1_000.0", "1e400", "1e-400", "1e-310", "0e5", "0x1p3", "08",
               ".5", "5.", "+1.5", "5", "-3", "0x10", "010", "0", "yes", "y", "Off", "n", "abc", "1.0.0"]


def test_scalars_are_typed_as_rcl_types_them(tmp_path):
    """config.rcl_scalar gives each unquoted scalar the type and value that rcl's parameter file
    parser gives it, checked against rcl itself (a node's parameters from --params-file); the same
    texts as strings, written by write_parameter_file, stay strings to rcl."""
    from rclpy.context import Context
    from rclpy.node import Node
    import rclpy

    from hybrid_force_control.config import rcl_scalar, write_parameter_file

    path = tmp_path / "scalars.yaml"
    path.write_text("probe:\n  ros__parameters:\n" + "".join(f"    p{i}: {text}\n" for i, text in enumerate(RCL_SCALARS)))
    # The same texts as string values, written by write_parameter_file (a run's scenario.yaml): quoted where rcl would retype them.
    written = write_parameter_file({"probe": {f"s{i}": text for i, text in enumerate(RCL_SCALARS)}}, tmp_path / "strings.yaml")
    context = Context()
    rclpy.init(context=context, args=["--ros-args", "--params-file", str(path), "--params-file", str(written)])
    try:
        node = Node("probe", context=context, automatically_declare_parameters_from_overrides=True)
        for i, text in enumerate(RCL_SCALARS):
            rcl, ours = node.get_parameter(f"p{i}").value, rcl_scalar(text)
            assert type(ours) is type(rcl) and (ours == rcl or (ours != ours and rcl != rcl)), (text, rcl, ours)
            assert node.get_parameter(f"s{i}").value == text
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


def test_exponent_floats_load_in_a_node_and_offline_alike(tmp_path):
    """`gamma: 1e-1` is a double to rcl (PyYAML alone reads a string): force_controller starts with
    it and reports 0.1, and load_scenario reads the same value from the same file."""
    tree = yaml.safe_load(PD.read_text())
    tree["force_controller"]["ros__parameters"]["gamma"] = 0.1
    text = yaml.safe_dump(tree, sort_keys=False).replace("gamma: 0.1", "gamma: 1e-1")
    assert "gamma: 1e-1" in text
    path = tmp_path / "exponent.yaml"
    path.write_text(text)
    assert load_scenario(path).force.gamma == 0.1
    with processes(start("force_controller", path)), probe() as p:
        assert get(p, "force_controller", "gamma")["gamma"] == 0.1


def _unknown_key(tree: dict) -> str:
    tree["force_controller"]["ros__parameters"]["pd_gain"] = 57.0
    return "pd_gain"


def _int_for_float(tree: dict) -> str:
    tree["/**"]["ros__parameters"]["f_d"] = 5  # rcl reads `5` as an integer; f_d is a float
    return "f_d"


def _out_of_range(tree: dict) -> str:
    tree["force_controller"]["ros__parameters"]["pd_p"] = -57.0  # below the minimum 0
    return "pd_p"


@pytest.mark.parametrize("corrupt", [_unknown_key, _int_for_float, _out_of_range], ids=["unknown_key", "int_for_float", "out_of_range"])
def test_bad_params_file_exits_2_with_one_line_naming_the_key(tmp_path, corrupt):
    """A params file with an unknown key, an int for a float or an out-of-range value: exit status 2, one line naming the key, no traceback."""
    tree = yaml.safe_load(PD.read_text())
    key = corrupt(tree)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(tree, sort_keys=False))
    assert_refused_in_one_line(tmp_path, "force_controller", bad, (), key)


def test_sim_node_refuses_a_start_out_of_its_arms_reach_in_one_line(tmp_path):
    """A start the arm cannot reach (-p start_x:=5.0, beyond l1 + l2): exit status 2, one line naming it, no traceback."""
    assert_refused_in_one_line(tmp_path, "sim_node", PD, ("start_x:=5.0",), "start_x, start_y = (5.0, 0.0) m is out of the arm's reach")


def assert_refused_in_one_line(tmp_path: Path, node: str, config: Path, params: tuple, words: str) -> None:
    """Node `node` started with config and -p params exits with status 2 and one line holding words, no traceback."""
    log = tmp_path / f"{node}.log"
    with processes(start(node, config, *params, log=log)) as (proc,):
        try:
            proc.wait(timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            raise AssertionError(f"{node} still runs {TIMEOUT} s after start with bad parameters ({words})")
    output = log.read_text()
    lines = [line for line in output.splitlines() if line.strip()]
    assert proc.returncode == 2, f"exit status {proc.returncode}, output:\n{output}"
    assert "Traceback" not in output
    assert len(lines) == 1 and words in lines[0], output


# --- descriptors --------------------------------------------------------------------------------
def test_descriptors_carry_description_read_only_and_range():
    """DescribeParameters gives every parameter its description, controller read_only, and gamma/pd_p their float ranges."""
    fields = {f.name: f for f in dataclasses.fields(ForceConfig)}
    names = ["controller", "gamma", "pd_p", "f_d"]
    with processes(start("force_controller", PD)), probe() as p:
        response = call(p, DescribeParameters, "/force_controller/describe_parameters", DescribeParameters.Request(names=names))
    d = {x.name: x for x in response.descriptors}
    assert sorted(d) == sorted(names)
    for name in names:
        assert d[name].description == fields[name].metadata["description"], name
    assert d["controller"].read_only and d["controller"].type == ParameterType.PARAMETER_STRING
    assert "pd" in d["controller"].additional_constraints and "rbfln_hji" in d["controller"].additional_constraints
    assert not d["gamma"].read_only and not d["pd_p"].read_only
    for name in ("gamma", "pd_p"):
        assert d[name].type == ParameterType.PARAMETER_DOUBLE
        (r,) = d[name].floating_point_range
        assert (r.from_value, r.to_value) == (fields[name].metadata["low"], fields[name].metadata["high"]), name
    assert d["gamma"].floating_point_range[0].from_value > 0.0  # the HJI bound needs gamma > 0


# --- live updates -------------------------------------------------------------------------------
HJI_VALUES = file_values(HJI, "force_controller")


@pytest.fixture(scope="class")
def hji_node():
    """One force_controller running paper_rbfln_hji.yaml, shared by TestRejectedUpdates only.

    It stops when that class is done, so that no other test ever sees two nodes named
    force_controller (their answers would mix).
    """
    with processes(start("force_controller", HJI)) as procs, probe() as p:
        yield p, procs[0]


class TestRejectedUpdates:
    """Bad live updates to one node; none of them changes it."""

    @pytest.mark.parametrize(
        "name, value, words",
        [
            ("gamma", 0.0, ("gamma",)),
            ("gamma", -0.05, ("gamma",)),
            ("pd_p", -1.0, ("pd_p",)),
            ("pd_d", -0.5, ("pd_d",)),
            ("alpha", 20.0, ("(3.8)", "alpha")),  # 20 - 2 * 3^2 = 2 != beta = 0.1
            ("beta", 0.2, ("(3.8)", "beta")),
            ("controller", "pd", ("read-only", "controller")),
            ("pd_p", 60, ("type",)),  # an integer for a float
        ],
        ids=["gamma_zero", "gamma_negative", "pd_p_negative", "pd_d_negative", "alpha_breaks_3.8", "beta_breaks_3.8", "read_only", "int_for_float"],
    )
    def test_bad_live_update_is_rejected_with_a_reason_and_the_old_value_kept(self, hji_node, name, value, words):
        """set_parameters with a bad value: successful == False, a reason naming the problem, GetParameters still gives the old value."""
        p, proc = hji_node
        old = get(p, "force_controller", name)[name]
        assert old == HJI_VALUES.get(name, old)
        result = set_one(p, "force_controller", name, value)
        assert not result.successful
        for word in words:
            assert word in result.reason, f"reason {result.reason!r} does not mention {word!r}"
        assert get(p, "force_controller", name)[name] == old
        assert proc.poll() is None, "the node exited after a rejected update"

    def test_bad_atomic_update_changes_none_of_its_parameters(self, hji_node):
        """set_parameters_atomically with one bad value among good ones is refused as a whole: every value stays."""
        p, _ = hji_node
        old = get(p, "force_controller", "theta", "gamma")
        result = set_atomically(p, "force_controller", {"theta": 0.3, "gamma": -1.0})
        assert not result.successful and "gamma" in result.reason
        assert get(p, "force_controller", "theta", "gamma") == old


def test_valid_live_updates_are_accepted_and_reported():
    """theta alone, and alpha with c so that alpha - 2 c^2 = beta (3.8) still holds, are accepted and reported by GetParameters."""
    beta = HJI_VALUES["beta"]
    c = 2.0
    alpha = beta + 2.0 * c**2  # (3.8)
    assert (alpha, c) != (HJI_VALUES["alpha"], HJI_VALUES["c"])
    with processes(start("force_controller", HJI)) as (proc,), probe() as p:
        result = set_one(p, "force_controller", "theta", 0.2)
        assert result.successful, result.reason
        assert get(p, "force_controller", "theta") == {"theta": 0.2}
        # One at a time, either change alone breaks (3.8); together they keep it.
        assert not set_one(p, "force_controller", "c", c).successful
        result = set_atomically(p, "force_controller", {"alpha": alpha, "c": c})
        assert result.successful, result.reason
        assert get(p, "force_controller", "alpha", "c", "beta") == {"alpha": alpha, "c": c, "beta": beta}
        assert proc.poll() is None


def test_accepted_gain_takes_effect_at_the_next_step():
    """pd_p set between stamps 0 and 1: torque 0 uses the file's gain, a repeat of step 0 too, torque 1 equals the core's with the new gain."""
    sc = load_scenario(PD)
    new_p = 80.0  # the file has 57.0
    assert sc.force.controller == "pd" and sc.force.pd_p != new_p
    q, dq, f = tuple(Q), tuple(DQ), tuple(F)
    ref = ForceController(sc.force, sc.force_arm, sc.ran)
    expected0, _ = ref.step(0.0, q, dq, f)
    ref.reconfigure(dataclasses.replace(sc.force, pd_p=new_p), sc.force_arm, sc.ran)
    expected1, _ = ref.step(ns_to_s(DT_NS), q, dq, f)
    old1, _ = ForceController(sc.force, sc.force_arm, sc.ran).step(ns_to_s(DT_NS), q, dq, f)
    assert not np.allclose(expected1, old1), "the test inputs must make pd_p matter"
    with processes(start("force_controller", PD)), probe() as p:
        js = p.node.create_publisher(JointState, m.TOPIC_JOINT_STATES, m.QOS)
        wr = p.node.create_publisher(WrenchStamped, m.TOPIC_WRENCH, m.QOS)
        torques: list[JointState] = []
        sub = p.node.create_subscription(JointState, m.TOPIC_TAU_F, torques.append, m.QOS)
        p.node.create_publisher(JointState, m.TOPIC_COMMAND, m.QOS)  # as the mixer, whom the controller waits for
        p.spin_until(lambda: js.get_subscription_count() > 0 and wr.get_subscription_count() > 0 and sub.get_publisher_count() > 0, TIMEOUT, "the node to connect")
        js.publish(m.joint_state(0, NAMES, q, dq, np.zeros(2)))
        wr.publish(m.wrench(0, f))
        p.spin_until(lambda: len(torques) == 1, TIMEOUT, "the torque for stamp 0")
        assert list(m.effort(torques[0])) == list(expected0)
        result = set_one(p, "force_controller", "pd_p", new_p)
        assert result.successful, result.reason
        assert get(p, "force_controller", "pd_p") == {"pd_p": new_p}
        # A repeated request for step 0 gets step 0's answer: the change waits for the next step.
        js.publish(m.joint_state(0, NAMES, q, dq, np.zeros(2)))
        p.spin_until(lambda: len(torques) == 2, TIMEOUT, "the repeated torque for stamp 0")
        assert list(m.effort(torques[1])) == list(expected0)
        js.publish(m.joint_state(DT_NS, NAMES, q, dq, np.zeros(2)))
        wr.publish(m.wrench(DT_NS, f))
        p.spin_until(lambda: len(torques) == 3, TIMEOUT, "the torque for stamp 1")
    assert m.stamp_ns(torques[2]) == DT_NS
    assert list(m.effort(torques[2])) == list(expected1)


@pytest.mark.parametrize(
    "name, value",
    [("wall_stiffness", -1.0), ("wall_friction", 5.0)],
)
def test_sim_node_rejects_a_bad_live_update_and_keeps_running(name, value):
    """sim_node refuses wall_stiffness < 1 N/m or wall_friction above 2 with a reason naming it, keeps the old value and runs on."""
    field = {f.name: f for f in dataclasses.fields(ContactParams)}[name]
    assert not field.metadata["low"] <= value <= field.metadata["high"]
    old = file_values(PD, "sim_node")[name]
    # The sim waits for a graph that never comes here; give it longer than the test takes.
    with processes(start("sim_node", PD, "start_timeout:=120.0")) as (proc,), probe() as p:
        result = set_one(p, "sim_node", name, value)
        assert not result.successful and name in result.reason, result.reason
        assert get(p, "sim_node", name) == {name: old}
        ok = set_one(p, "sim_node", "wall_friction", 0.5)  # and a valid one still goes through
        assert ok.successful, ok.reason
        assert get(p, "sim_node", "wall_friction") == {"wall_friction": 0.5}
        assert proc.poll() is None, "sim_node exited after a rejected update"
