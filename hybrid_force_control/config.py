"""Scenario files: ROS 2 parameter files (one block per node) read into the core's dataclasses.

The file format is rcl's: each top-level key is a node name (or `/**` for every node) holding
`ros__parameters:`; nested maps flatten to dotted names. The nodes load the same file with
`--ros-args --params-file`; this module reads it for the offline engine with the same rules,
and refuses what a node would refuse or silently ignore: unknown nodes, unknown keys, wrong types.
"""
from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from hybrid_force_control.arm import ArmParams
from hybrid_force_control.engine import Scenario
from hybrid_force_control.force import ForceConfig
from hybrid_force_control.guard import GuardParams
from hybrid_force_control.mixer import MixerConfig
from hybrid_force_control.params import ConfigError, build, field_names, param
from hybrid_force_control.position import PositionConfig
from hybrid_force_control.rbfln import RanParams
from hybrid_force_control.timebase import PacingParams
from sim_node.plant import ContactParams, DisturbanceParams, Plant
from sim_node.simulator import SimNodeParams, SimParams, start_joints


# rcl's typing of an unquoted scalar (rcl_yaml_param_parser, parse.c get_value): these words are
# bools; then a whole-string strtol(value, 0) is an int, a whole-string strtod(value) a double
# (.nan and .inf forms too), anything else a string. PyYAML's YAML 1.1 typing differs: 1e-3 and
# nan are strings to it and doubles to a node, 1_000.0 a float to it and a string to a node.
RCL_TRUE = frozenset("Y y yes Yes YES true True TRUE on On ON".split())
RCL_FALSE = frozenset("N n no No NO false False FALSE off Off OFF".split())
_RCL_INT = re.compile(r"([+-]?)(0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)")
_RCL_DECIMAL = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?|[+-]?(inf|infinity|nan)", re.IGNORECASE)
_RCL_HEX_FLOAT = re.compile(r"[+-]?0[xX]([0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)([pP][+-]?\d+)?")
_RCL_SPECIAL = {f"{sign}.{word}": float(f"{sign}{word[:3]}") for sign in ("", "+", "-") for word in ("inf", "Inf", "INF")}
_RCL_SPECIAL.update({".nan": math.nan, ".NaN": math.nan, ".NAN": math.nan})
INT64 = 2**63


def rcl_scalar(text: str) -> Any:
    """The value rcl gives the unquoted YAML scalar `text`: bool, int, float or str."""
    if text in RCL_TRUE or text in RCL_FALSE:
        return text in RCL_TRUE
    m = _RCL_INT.fullmatch(text)
    if m:
        digits = m[2]
        value = int(digits, 16) if digits[:2] in ("0x", "0X") else int(digits, 8) if digits.startswith("0") else int(digits)
        value = -value if m[1] == "-" else value
        if -INT64 <= value < INT64:  # strtol's range; beyond it, strtod reads the digits as a double
            return value
    if text in _RCL_SPECIAL:
        return _RCL_SPECIAL[text]
    if _RCL_DECIMAL.fullmatch(text) or _RCL_HEX_FLOAT.fullmatch(text):
        hexadecimal = "x" in text.lower()
        value = float.fromhex(text) if hexadecimal else float(text)
        mantissa = re.split("[pP]" if hexadecimal else "[eE]", text)[0].lower().split("x")[-1]  # its digits
        overflow = math.isinf(value) and "inf" not in text.lower()
        underflow = 0.0 < abs(value) < sys.float_info.min or (value == 0.0 and re.search("[1-9a-f]" if hexadecimal else "[1-9]", mantissa))
        return text if overflow or underflow else value  # strtod's ERANGE: rcl keeps the text
    return text


class RclLoader(yaml.SafeLoader):
    """PyYAML's safe loader with rcl's typing of unquoted scalars (rcl_scalar): a file or a -p value
    means here what it means to a node. Quoted scalars stay strings, as in rcl, and so does every
    key: a name to rcl, whatever it looks like (`on:` is the key 'on', not True)."""

    def construct_mapping(self, node, deep=False):
        for key, _ in node.value:
            if isinstance(key, yaml.ScalarNode):
                key.tag = "tag:yaml.org,2002:str"
        return super().construct_mapping(node, deep)


RclLoader.yaml_implicit_resolvers = {k: [(tag, rx) for tag, rx in v if tag == "tag:yaml.org,2002:null"]
                                     for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}
RclLoader.add_implicit_resolver("!rcl", re.compile(r".+", re.DOTALL), None)
RclLoader.add_constructor("!rcl", lambda loader, node: rcl_scalar(loader.construct_scalar(node)))


def load_yaml(text: str) -> Any:
    """text parsed as YAML with rcl's scalar typing (RclLoader)."""
    return yaml.load(text, Loader=RclLoader)


class RclDumper(yaml.SafeDumper):
    """PyYAML's safe dumper that quotes every string rcl would read as something else (rcl_scalar):
    'y', '1e5' and 'nan' are plain strings to PyYAML and a bool or doubles to a node."""


RclDumper.add_representer(str, lambda dumper, text: dumper.represent_scalar(
    "tag:yaml.org,2002:str", text, style=None if isinstance(rcl_scalar(text), str) else "'"))


@dataclass(frozen=True)
class RecorderConfig:
    """The MCAP recorder's parameters."""

    bag_path: str = param("", "bag directory to create (required)", read_only=True)
    topics: tuple = param((), "topics to record; empty records every topic, like `ros2 bag record -a`", read_only=True)
    discovery_period: float = param(0.1, "how often to look for new topics, s", 0.001, 60.0, read_only=True)
    queue_depth: int = param(10000, "subscription queue depth (reliable, keep-last)", 1, 10**7, read_only=True)
    storage_preset_profile: str = param("default", "MCAP writer: default, zstd-compressed chunks of 1 MiB; fastwrite, rosbag2's preset of that name: "
                                        "messages straight into the file, no chunk to compress mid-run (`hfc run --composed`'s choice in real time)",
                                        choices=("default", "fastwrite"), read_only=True)
    thread_priority: int = param(PacingParams.thread_priority, "SCHED_FIFO priority (1-99) of every thread of the recorder's process: the loop nodes' in lockstep, so "
                                 "that neither the loop under FIFO nor the host's other work starves it; in real time `hfc run` gives it 40 "
                                 "(graph.RECORDER_REALTIME_PRIORITY), below the loop, so that it never holds a core the sim's timer waits for; "
                                 "0 keeps the default scheduler. Needs CAP_SYS_NICE or an rtprio limit (README '`ros2 run` and the nodes')", 0, 99, read_only=True)


@dataclass(frozen=True)
class PlayerConfig:
    """The bag player's parameters (`ros2 bag play` built on rclpy)."""

    bag_path: str = param("", "bag directory or .mcap file to play (required)", read_only=True)
    rate: float = param(1.0, "playback speed, a multiple of the recorded timing (> 0)", 1e-3, 1e3)
    loop: bool = param(False, "start over at start_offset when the bag ends", read_only=True)
    clock: bool = param(False, "publish /clock from bag time (a recorded /clock is then not replayed)", read_only=True)
    clock_period: float = param(0.01, "wall time between /clock messages, s", 1e-4, 10.0, read_only=True)
    topics: tuple = param((), "recorded topics to play; empty plays every topic", read_only=True)
    remap: tuple = param((), "'old:=new' pairs renaming recorded topics on playback", read_only=True)
    start_offset: float = param(0.0, "bag time to skip from the start of the bag, s", 0.0, 1e9, read_only=True)
    start_paused: bool = param(False, "start paused; resume through ~/resume, ~/toggle_paused or ~/set_paused", read_only=True)
    queue_depth: int = param(1000, "publisher queue depth (keep-last)", 1, 10**7, read_only=True)

    def __post_init__(self) -> None:
        for rule in self.remap:
            old, sep, new = rule.partition(":=")
            if not sep or not old or not new:
                raise ConfigError(f"remap: {rule!r} is not of the form 'old:=new'")

    def remappings(self) -> dict[str, str]:
        """{recorded topic: published topic} from remap."""
        return dict(rule.split(":=", 1) for rule in self.remap)


# The dataclasses whose fields each node declares as parameters.
NODE_PARAMS: dict[str, tuple[type, ...]] = {
    "sim_node": (ArmParams, ContactParams, DisturbanceParams, SimParams, SimNodeParams, GuardParams, PacingParams),
    "position_controller": (PositionConfig, GuardParams, PacingParams),
    "force_controller": (ForceConfig, ArmParams, RanParams, GuardParams, PacingParams),
    "torque_mixer": (MixerConfig, GuardParams, PacingParams),
    "mcap_recorder": (RecorderConfig,),
    "bag_player": (PlayerConfig,),
}

# Parameters every rclpy node declares itself.
ROS_BUILTIN = frozenset({"use_sim_time"})


def node_parameter_names(node: str) -> frozenset[str]:
    """Every parameter name that `node` declares."""
    names = set(ROS_BUILTIN)
    for cls in NODE_PARAMS[node]:
        names |= field_names(cls)
    return frozenset(names)


def build_node_config(node: str, cls: type, values: Mapping[str, Any]) -> Any:
    """Build one of node's dataclasses from that node's parameter values."""
    return build(cls, values, allowed_extra=node_parameter_names(node) - field_names(cls))


def _flatten(prefix: str, tree: Mapping[str, Any], out: dict[str, Any]) -> None:
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            _flatten(name + ".", value, out)
        else:
            out[name] = value


def read_parameter_file(path: str | Path) -> dict[str, dict[str, Any]]:
    """{node: {parameter: value}} as the nodes of this package would receive them from `path`."""
    path = Path(path)
    try:
        tree = load_yaml(path.read_text())
    except OSError as exc:
        raise ConfigError(f"cannot read {path}: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path} is not valid YAML: {exc}") from exc
    if not isinstance(tree, Mapping):
        raise ConfigError(f"{path}: expected a map of node names to 'ros__parameters'")
    shared: dict[str, Any] = {}
    blocks: dict[str, dict[str, Any]] = {}
    for key, block in tree.items():
        node = str(key).lstrip("/")
        if not isinstance(block, Mapping) or set(block) != {"ros__parameters"} or not isinstance(block["ros__parameters"], Mapping):
            raise ConfigError(f"{path}: '{key}' must hold exactly one map, 'ros__parameters'")
        flat: dict[str, Any] = {}
        _flatten("", block["ros__parameters"], flat)
        if key == "/**":
            known = set().union(*(node_parameter_names(n) for n in NODE_PARAMS))
            unknown = sorted(set(flat) - known)
            if unknown:
                raise ConfigError(f"{path}: '/**' sets parameter(s) that no node declares: {', '.join(unknown)}")
            shared.update(flat)
            continue
        if node not in NODE_PARAMS:
            raise ConfigError(f"{path}: unknown node '{key}' (known: {', '.join(NODE_PARAMS)})")
        unknown = sorted(set(flat) - node_parameter_names(node))
        if unknown:
            raise ConfigError(f"{path}: unknown parameter(s) for {node}: {', '.join(unknown)}")
        blocks[node] = flat
    params = {}
    for node in NODE_PARAMS:
        names = node_parameter_names(node)
        params[node] = {k: v for k, v in shared.items() if k in names}
        params[node].update(blocks.get(node, {}))
    return params


def scenario_from_parameters(params: Mapping[str, Mapping[str, Any]]) -> Scenario:
    """A Scenario from {node: {parameter: value}}; missing nodes and keys take their defaults."""
    for node, values in params.items():
        if "use_sim_time" in values and not isinstance(values["use_sim_time"], bool):
            raise ConfigError(f"{node}: use_sim_time: expected true or false, got {values['use_sim_time']!r}")

    def cfg(node: str, cls: type) -> Any:
        values = {k: v for k, v in params.get(node, {}).items() if k not in ROS_BUILTIN}
        return build_node_config(node, cls, values)

    plant, sim = Plant(cfg("sim_node", ArmParams), cfg("sim_node", ContactParams), cfg("sim_node", DisturbanceParams)), cfg("sim_node", SimParams)
    start_joints(plant.arm, sim)  # a start the arm cannot reach is refused here, before any run
    if sim.steps < 1:  # the engine runs zero steps (engine.run), but a scenario has metrics to show
        raise ConfigError(f"duration = {sim.duration} s holds no step of dt = {sim.dt} s: a run takes at least one")
    return Scenario(
        plant=plant,
        sim=sim,
        position=cfg("position_controller", PositionConfig),
        force=cfg("force_controller", ForceConfig),
        force_arm=cfg("force_controller", ArmParams),
        ran=cfg("force_controller", RanParams),
        mixer=cfg("torque_mixer", MixerConfig),
        sim_guard=cfg("sim_node", GuardParams),
    )


def parse_overrides(items: Sequence[str]) -> dict[str, dict[str, Any]]:
    """{node: {parameter: value}} from 'node.parameter=value' strings; values are YAML, as for -p."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, text = item.partition("=")
        node, dot, name = key.partition(".")
        if not sep or not dot or not name:
            raise ConfigError(f"--set {item!r}: expected node.parameter=value, e.g. sim_node.dt=0.005")
        if node not in NODE_PARAMS:
            raise ConfigError(f"--set {item!r}: unknown node '{node}' (known: {', '.join(NODE_PARAMS)})")
        if name not in node_parameter_names(node):
            raise ConfigError(f"--set {item!r}: {node} has no parameter '{name}'")
        out.setdefault(node, {})[name] = load_yaml(text)
    return out


def write_parameter_file(params: Mapping[str, Mapping[str, Any]], path: str | Path) -> Path:
    """Write {node: {parameter: value}} as a ROS 2 parameter file that nodes and load_scenario read."""
    def plain(v: Any) -> Any:
        return list(v) if isinstance(v, (list, tuple)) else v  # a fresh list: no YAML anchors

    tree = {node: {"ros__parameters": {k: plain(v) for k, v in sorted(values.items())}} for node, values in params.items() if values}
    path = Path(path)
    path.write_text(yaml.dump(tree, Dumper=RclDumper, sort_keys=False, default_flow_style=None))
    return path


def scenario_parameters(path: str | Path, overrides: Mapping[str, Mapping[str, Any]] | None = None) -> dict[str, dict[str, Any]]:
    """{node: {parameter: value}} of a parameter file with per-node overrides on top."""
    params = read_parameter_file(path)
    for node, values in (overrides or {}).items():
        params[node].update(values)
    return params


def load_scenario(path: str | Path, overrides: Mapping[str, Mapping[str, Any]] | None = None) -> Scenario:
    """Read and validate a scenario parameter file, with per-node overrides on top."""
    try:
        return scenario_from_parameters(scenario_parameters(path, overrides))
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(str(path)) else f"{path}: {msg}") from exc
