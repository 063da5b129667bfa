"""Scenario parameter files (hybrid_force_control.config): validation, '/**' sharing, defaults."""
import re
import textwrap

import pytest

from hybrid_force_control.arm import ArmParams
from hybrid_force_control.config import NODE_PARAMS, load_scenario, read_parameter_file
from hybrid_force_control.force import ForceConfig
from hybrid_force_control.mixer import MixerConfig
from hybrid_force_control.params import ConfigError
from hybrid_force_control.position import PositionConfig
from hybrid_force_control.rbfln import RanParams
from sim_node.plant import ContactParams, DisturbanceParams
from sim_node.simulator import SimParams

NODES = tuple(NODE_PARAMS)  # every node of the package


@pytest.fixture
def write(tmp_path):
    """Write a parameter file from YAML text and return its path."""
    def _write(text: str):
        path = tmp_path / "scenario.yaml"
        path.write_text(textwrap.dedent(text))
        return path
    return _write


def block(node: str, key: str, value: str) -> str:
    return f"{node}:\n  ros__parameters:\n    {key}: {value}\n"


def assert_refused(path, key: str):
    """Both readers refuse the file, and load_scenario's message names the key and the file."""
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert re.search(rf"\b{re.escape(key)}\b", message), message
    assert str(path) in message


def test_valid_file_loads_every_node(write):
    """A file that sets a value in every dataclass's node reaches each one with the right type."""
    path = write("""
        sim_node:
          ros__parameters:
            duration: 2.5
            substeps: 4
            contact_model: unilateral
            joint_viscous: [0.1, 0.2]
            m2: 1.7
        position_controller:
          ros__parameters:
            kp: [1000.0, 900.0]
            selection: false
        force_controller:
          ros__parameters:
            controller: pd
            max_units: 12
            l2: 0.8
        torque_mixer:
          ros__parameters:
            joint_names: [a, b]
        """)
    s = load_scenario(path)
    assert (s.sim.duration, s.sim.substeps) == (2.5, 4)
    assert s.plant.contact.contact_model == "unilateral"
    assert s.plant.disturbance.joint_viscous == (0.1, 0.2)
    assert s.plant.arm.m2 == 1.7 and s.force_arm.m2 == ArmParams().m2  # the controller's model is its own
    assert s.position.kp == (1000.0, 900.0) and s.position.selection is False
    assert s.force.controller == "pd" and s.ran.max_units == 12
    assert s.mixer.joint_names == ("a", "b")


def test_unknown_node_is_refused(write):
    """A block for a node that the stack does not run is an error naming it."""
    path = write(block("force_controler", "f_d", "5.0"))
    with pytest.raises(ConfigError, match="force_controler"):
        read_parameter_file(path)
    assert_refused(path, "force_controler")


@pytest.mark.parametrize("node, key", [("sim_node", "wall_stifness"), ("force_controller", "kp"),
                                       ("position_controller", "alpha"), ("torque_mixer", "f_d"),
                                       ("mcap_recorder", "duration")])
def test_unknown_key_in_node_block_is_refused(write, node, key):
    """A key the node does not declare is an error (not silently ignored), even if another node declares it."""
    path = write(block(node, key, "1.0"))
    with pytest.raises(ConfigError, match=key):
        read_parameter_file(path)
    assert_refused(path, key)


def test_unknown_key_in_wildcard_block_is_refused(write):
    """A '/**' key that no node declares is an error naming it."""
    path = write(block("/**", "desired_force", "5.0"))
    with pytest.raises(ConfigError, match="desired_force"):
        read_parameter_file(path)
    assert_refused(path, "desired_force")


@pytest.mark.parametrize("node", ["force_controller", "position_controller", "/**"])
def test_integer_for_float_is_refused(write, node):
    """'5' is not a float parameter (rclpy would refuse it); '5.0' is."""
    assert_refused(write(block(node, "f_d", "5")), "f_d")
    s = load_scenario(write(block(node, "f_d", "5.0")))
    assert (s.force.f_d if node != "position_controller" else s.position.f_d) == 5.0


def test_integer_inside_float_array_is_refused(write):
    """Every element of a float array must be a float."""
    assert_refused(write(block("position_controller", "kp", "[2500, 2500.0]")), "kp")


@pytest.mark.parametrize("node, key, value", [
    ("sim_node", "wall_friction", "3.0"),  # mu <= 2
    ("sim_node", "substeps", "0"),  # >= 1
    ("sim_node", "wall_stiffness", "0.5"),  # >= 1 N/m
    ("force_controller", "gamma", "0.0"),  # >= 1e-6
    ("force_controller", "max_units", "-1"),
    ("position_controller", "f_d", "-1.0"),
    ("position_controller", "kv", "[150.0, -1.0]"),  # every element is bounded
    ("sim_node", "dt", ".inf"),
])
def test_out_of_range_value_is_refused(write, node, key, value):
    """A value outside its declared bounds is an error naming the key."""
    assert_refused(write(block(node, key, value)), key)


@pytest.mark.parametrize("key", ["on", "y", "1e5"])
def test_a_key_is_a_name_whatever_it_looks_like(write, key):
    """rcl reads every key as a name: `on:` is the unknown parameter 'on', not the bool True."""
    with pytest.raises(ConfigError, match=rf"unknown parameter\(s\) for sim_node: {re.escape(key)}$"):
        load_scenario(write(block("sim_node", key, "1.0")))


@pytest.mark.parametrize("duration", ["0.0", "0.0004"])  # below one step of dt = 1 ms
def test_a_run_shorter_than_one_step_is_refused(write, duration):
    """A duration that holds no step is refused naming it (it ended in an IndexError of the metrics)."""
    assert_refused(write(block("sim_node", "duration", duration)), "duration")
    assert load_scenario(write(block("sim_node", "duration", "0.001"))).sim.steps == 1


@pytest.mark.parametrize("x, y", [(1.9, 0.0), (0.0, -1.85), (0.1, 0.05)])  # beyond l1 + l2 = 1.8 m, or within |l1 - l2| = 0.2 m
def test_a_start_out_of_the_arms_reach_is_refused(write, x, y):
    """A start the arm cannot reach is refused at load, before any run, naming the start and the reach."""
    path = write(f"sim_node:\n  ros__parameters:\n    start_x: {x}\n    start_y: {y}\n")
    with pytest.raises(ConfigError, match=re.escape(f"start_x, start_y = ({x}, {y}) m is out of the arm's reach: its tool reaches 0.2 to 1.8 m")):
        load_scenario(path)
    load_scenario(write("sim_node:\n  ros__parameters:\n    start_x: 1.79\n    start_y: 0.0\n"))  # just inside


@pytest.mark.parametrize("node, key, value", [
    ("sim_node", "contact_model", "sticky"),
    ("sim_node", "elbow", "sideways"),
    ("force_controller", "controller", "lqr"),
    ("force_controller", "learning_law", "hebbian"),
    ("force_controller", "contact_transition", "soft"),
    ("position_controller", "elbow", "left"),
])
def test_bad_choice_is_refused(write, node, key, value):
    """A string outside the declared choices is an error naming the key."""
    assert_refused(write(block(node, key, value)), key)


@pytest.mark.parametrize("node, key, value", [
    ("position_controller", "kp", "[1.0, 2.0, 3.0]"),
    ("sim_node", "joint_viscous", "[0.5]"),
    ("force_controller", "input_scale", "[1.0, 1.0]"),
    ("torque_mixer", "joint_names", "[joint1]"),
])
def test_wrong_array_length_is_refused(write, node, key, value):
    """An array of the wrong length is an error naming the key."""
    assert_refused(write(block(node, key, value)), key)


@pytest.mark.parametrize("node, key, value", [("position_controller", "selection", "1"), ("sim_node", "substeps", "2.0"),
                                              ("sim_node", "contact_model", "3")])
def test_wrong_type_is_refused(write, node, key, value):
    """A bool, int or string parameter given another type is an error naming the key."""
    assert_refused(write(block(node, key, value)), key)


@pytest.mark.parametrize("value", ["5"])
def test_use_sim_time_must_be_a_bool(write, value):
    """use_sim_time, which every rclpy node declares as a bool, is type-checked like the package's own parameters."""
    assert_refused(write(block("sim_node", "use_sim_time", value)), "use_sim_time")


def test_block_without_ros_parameters_is_refused(write):
    """Each node's block must hold exactly 'ros__parameters'."""
    path = write("sim_node:\n  duration: 1.0\n")
    with pytest.raises(ConfigError, match="ros__parameters"):
        read_parameter_file(path)


WILDCARD = """
    /**:
      ros__parameters:
        f_d: 7.0
        wall_stiffness: 200.0
        use_sim_time: true
    """


def test_wildcard_reaches_every_node_that_declares_the_key(write):
    """'/**' values go to each node that declares them and to no other."""
    params = read_parameter_file(write(WILDCARD))
    assert set(params) == set(NODES)
    for node in ("position_controller", "force_controller"):
        assert params[node]["f_d"] == 7.0
    for node in ("sim_node", "position_controller", "force_controller"):
        assert params[node]["wall_stiffness"] == 200.0
    for node in NODES:
        assert params[node]["use_sim_time"] is True
    assert "f_d" not in params["sim_node"]
    assert params["torque_mixer"] == {"use_sim_time": True} == params["mcap_recorder"]
    s = load_scenario(write(WILDCARD))
    assert s.force.f_d == s.position.f_d == 7.0
    assert s.force.wall_stiffness == s.position.wall_stiffness == s.plant.contact.wall_stiffness == 200.0


@pytest.mark.parametrize("wildcard_first", [True, False])
def test_node_block_overrides_wildcard(write, wildcard_first):
    """A node's own block wins over '/**' wherever either appears in the file (rclpy applies '/**' first)."""
    own = block("force_controller", "f_d", "3.0")
    shared = textwrap.dedent(WILDCARD).strip() + "\n"
    text = shared + own if wildcard_first else own + shared
    params = read_parameter_file(write(text))
    assert params["force_controller"]["f_d"] == 3.0
    assert params["position_controller"]["f_d"] == 7.0
    assert params["force_controller"]["wall_stiffness"] == 200.0
    s = load_scenario(write(text))
    assert (s.force.f_d, s.position.f_d) == (3.0, 7.0)


def test_missing_node_blocks_take_defaults(write):
    """Nodes without a block, and keys not set, take the dataclass defaults."""
    s = load_scenario(write(block("sim_node", "duration", "2.0")))
    assert s.sim == SimParams(duration=2.0)
    assert s.plant.arm == ArmParams() and s.plant.contact == ContactParams() and s.plant.disturbance == DisturbanceParams()
    assert s.position == PositionConfig()
    assert s.force == ForceConfig() and s.force_arm == ArmParams() and s.ran == RanParams()
    assert s.mixer == MixerConfig()


def test_empty_mapping_gives_all_defaults(write):
    """A file with only an empty '/**' block configures every node with its defaults."""
    s = load_scenario(write("/**:\n  ros__parameters: {}\n"))
    assert s.sim == SimParams() and s.position == PositionConfig() and s.force == ForceConfig()
