"""ROS 2 bags in MCAP, written the way rosbag2 (Jazzy, storage plugin mcap) writes them.

A bag is a directory PATH holding ``PATH.name + "_0.mcap"`` and ``metadata.yaml``
(``rosbag2_bagfile_information`` version 9), so ``ros2 bag info/play``, Foxglove and the
``mcap`` tools read what this module writes. Inside the MCAP file:

- header profile ``ros2``; zstd-compressed chunks with CRCs; a summary with statistics;
- one schema per message type, encoding ``ros2msg``, whose data is the full concatenated
  definition that rosbag2 builds (see :func:`message_definition`);
- one channel per topic, message encoding ``cdr``, metadata ``offered_qos_profiles`` (rosbag2's
  YAML, see :func:`qos_profiles_yaml`) and ``topic_type_hash``;
- messages with log_time (receive time) and publish_time in ns since the Unix epoch, and a
  per-channel sequence number counting from 0;
- a metadata record ``rosbag2`` whose ``serialized_metadata`` repeats metadata.yaml.

Every failure that a user can cause (an existing bag, a missing or truncated file, an unknown
encoding or type, a missing schema) raises a :class:`BagError` that says what is wrong.
"""
from __future__ import annotations

import heapq
import importlib
import io
import json
import os
import re
import shutil
import struct
import sys
import dataclasses
from contextlib import contextmanager
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, BinaryIO, Iterable, Iterator, Sequence

import mcap
import yaml
from mcap.reader import McapReader, make_reader
from mcap.records import Channel, MessageIndex, Schema
from mcap.writer import CompressionType, Writer
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message, serialize_message

METADATA_VERSION = 9  # rosbag2_storage BagMetadata::version in Jazzy
ROS_DISTRO = "jazzy"
LIBRARY = f"hybrid_force_control.bag (mcap-python/{mcap.__version__})"
SERIALIZATION_FORMAT = "cdr"
INFINITE_NS = 2**63 - 1  # rosbag2's starting_time of a bag without messages
SEPARATOR = "=" * 80
_MAGIC = b"\x89MCAP0\r\n"  # the first and the last 8 bytes of every complete MCAP file

# Field types of a .msg line ("pkg/Type[] name"), as rosbag2's LocalMessageDefinitionSource
# matches them; the built-in types are not dependencies.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string".split()
)
_ROS_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_NAME = re.compile(rf"^({_ROS_NAME})/(?:({_ROS_NAME})/)?({_ROS_NAME})$")


class BagError(Exception):
    """A bag that cannot be written or read as asked, with the reason."""


class BagExistsError(BagError):
    """The bag directory exists already; bags are never overwritten."""


class BagFormatError(BagError):
    """A file that is not a readable bag: truncated, corrupt, or not rosbag2's layout."""


class MessageTypeError(BagError):
    """A message type whose definition or Python class is not installed."""


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    name: str
    type_name: str  # e.g. 'sensor_msgs/msg/JointState'
    message_count: int
    serialization_format: str = SERIALIZATION_FORMAT
    offered_qos_profiles: str = ""  # rosbag2 YAML, as stored in the channel metadata
    type_description_hash: str = ""  # RIHS01_..., or '' if unknown


@dataclass(frozen=True)
class BagRecord:
    """One serialized message read from a bag."""

    topic: str
    type_name: str
    log_time_ns: int  # receive time, ns since the Unix epoch
    publish_time_ns: int  # send time, ns since the Unix epoch
    data: bytes  # the message in its message_encoding (CDR for ROS 2)
    sequence: int = 0
    message_encoding: str = SERIALIZATION_FORMAT


# ----------------------------------------------------------------------------- types


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """('pkg', 'msg', 'Name') from 'pkg/msg/Name' or 'pkg/Name'."""
    match = _TYPE_NAME.match(type_name)
    if not match:
        raise MessageTypeError(f"{type_name!r} is not a ROS 2 type name like 'sensor_msgs/msg/JointState'")
    package, namespace, name = match.groups()
    return package, namespace or "msg", name


def type_name_of(msg: Any) -> str:
    """'pkg/msg/Name' of an rclpy message instance or class."""
    cls = msg if isinstance(msg, type) else type(msg)
    parts = cls.__module__.split(".")
    if len(parts) < 2 or not hasattr(cls, "_TYPE_SUPPORT"):
        raise MessageTypeError(f"{cls.__module__}.{cls.__name__} is not a ROS 2 message class")
    return f"{parts[0]}/{parts[1]}/{cls.__name__}"


def message_class(type_name: str) -> type:
    """The generated Python class of type_name, e.g. sensor_msgs.msg.JointState."""
    package, namespace, name = split_type_name(type_name)
    try:
        return getattr(importlib.import_module(f"{package}.{namespace}"), name)
    except (ImportError, AttributeError) as exc:
        raise MessageTypeError(f"message type {type_name} is not installed ({exc})") from exc


def _share_dir(package: str) -> Path:
    """<prefix>/share/<package>, from the ament index or, in a bare venv, from sys.prefix."""
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(package))
    except (LookupError, OSError, ValueError):
        # ament_index_python needs AMENT_PREFIX_PATH, which a venv does not set.
        share = Path(sys.prefix) / "share" / package
        if share.is_dir():
            return share
        raise MessageTypeError(f"package {package} is not installed (no {share})") from None


@lru_cache(maxsize=None)
def _msg_text(type_name: str) -> str:
    package, namespace, name = split_type_name(type_name)
    path = _share_dir(package) / namespace / f"{name}.msg"
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise MessageTypeError(f"no message definition for {type_name}: {exc}") from exc


def _msg_dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text, sorted like rosbag2's std::set."""
    deps = set()
    for match in _MSG_FIELD_TYPE.finditer(text):
        field_type = match.group(1)
        if field_type in _PRIMITIVES:
            continue
        deps.add(field_type if "/" in field_type else f"{package}/{field_type}")
    return sorted(deps)


@lru_cache(maxsize=None)
def message_definition(type_name: str) -> str:
    """The full ros2msg definition of type_name, byte for byte as rosbag2 stores it.

    The main .msg text, then, depth first over its dependencies in sorted order and each one
    only once, a newline, a line of 80 '=', a line 'MSG: pkg/Name' and that dependency's text
    (followed by its own dependencies). The .msg files come from <prefix>/share/<pkg>/msg/.
    """
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise MessageTypeError(f"message definition of {type_name} nests too deeply")
        text = _msg_text(name)
        result = text
        for dep in _msg_dependencies(text, split_type_name(name)[0]):
            if dep not in seen:
                seen.add(dep)
                result += f"\n{SEPARATOR}\nMSG: {dep}\n" + append(dep, depth - 1)
        return result

    return append(type_name, 50)


@lru_cache(maxsize=None)
def type_description_hash(type_name: str) -> str:
    """RIHS01 hash of type_name from the installed <Name>.json, or '' if there is none."""
    package, namespace, name = split_type_name(type_name)
    try:
        path = _share_dir(package) / namespace / f"{name}.json"
        hashes = json.loads(path.read_text(encoding="utf-8"))["type_hashes"]
    except (BagError, OSError, ValueError, KeyError):
        return ""
    return next((h["hash_string"] for h in hashes if h.get("type_name") == type_name), "")


# ----------------------------------------------------------------------------- YAML


# Plain words that a YAML 1.1 reader would not read back as strings.
_YAML_WORDS = frozenset("true false null yes no on off y n".split())


def _scalar(value: Any) -> str:
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    text = str(value)
    if re.fullmatch(r"[A-Za-z_/][A-Za-z0-9_/.\-]*", text) and text.lower() not in _YAML_WORDS:
        return text
    return json.dumps(text)  # a double-quoted YAML scalar


def _yaml_lines(node: Any, indent: int) -> list[str]:
    """Block-style YAML laid out as yaml-cpp emits it (sequences indented under their key)."""
    pad = " " * indent
    lines: list[str] = []
    if isinstance(node, dict):
        for key, value in node.items():
            if isinstance(value, (dict, list)) and value:
                lines.append(f"{pad}{key}:")
                lines += _yaml_lines(value, indent + 2)
            elif isinstance(value, list):
                lines += [f"{pad}{key}:", f"{pad}  []"]
            else:
                lines.append(f"{pad}{key}: {_scalar(None if value == {} else value)}")
    else:
        for item in node:
            if isinstance(item, (dict, list)) and item:
                sub = _yaml_lines(item, indent + 2)
                lines.append(f"{pad}- {sub[0].lstrip()}")
                lines += sub[1:]
            else:
                lines.append(f"{pad}- {_scalar(item)}")
    return lines


def dump_yaml(node: dict | list) -> str:
    """node as YAML text in yaml-cpp's layout, without a final newline (like YAML::Dump)."""
    return "\n".join(_yaml_lines(node, 0))


def _duration(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_profiles_yaml(profiles: Sequence[QoSProfile]) -> str:
    """rosbag2's YAML of a list of QoS profiles (Jazzy: policy names as strings).

    Durations are {sec, nsec}; rclpy's infinite duration gives rmw's {9223372036, 854775807}.
    A policy that the middleware does not report (e.g. history of a remote publisher) is
    written 'unknown', as rosbag2 does.
    """
    return dump_yaml(
        [
            {
                "history": p.history.name.lower(),
                "depth": p.depth,
                "reliability": p.reliability.name.lower(),
                "durability": p.durability.name.lower(),
                "deadline": _duration(p.deadline.nanoseconds),
                "lifespan": _duration(p.lifespan.nanoseconds),
                "liveliness": p.liveliness.name.lower(),
                "liveliness_lease_duration": _duration(p.liveliness_lease_duration.nanoseconds),
                "avoid_ros_namespace_conventions": p.avoid_ros_namespace_conventions,
            }
            for p in profiles
        ]
    )


# rosbag2's default offer (rclcpp::QoS(10)): keep_last 10, reliable, volatile.
DEFAULT_QOS = qos_profiles_yaml([QoSProfile(depth=10)])


# ----------------------------------------------------------------------------- writing


@dataclass
class _Topic:
    info: TopicInfo
    channel_id: int
    qos_profiles: list  # info.offered_qos_profiles, parsed for metadata.yaml
    count: int = 0


class _McapWriter(Writer):
    """mcap's Writer, whose add_message packs a Message record in one struct call.

    Writer.add_message builds a Message object and writes its five fields and its data one call
    each: 5.8 µs a message on this project's machine, against 0.7 µs for one pack and one
    write. The recorder writes every message of the graph this way. The record, the chunk's
    message index and the statistics are those that Writer.add_message makes, in Writer's own
    state (its name-mangled attributes, so setup.py pins mcap's version): test_bag writes the
    same messages both ways and compares the files byte for byte. Writer's data-section CRC is
    off (its default), so the unchunked path appends to the stream without updating it, once
    Writer's pending records (a schema or channel registered since) are written.
    """

    _RECORD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        stats = self._Writer__statistics
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        header = self._RECORD.pack(0x05, 22 + len(data), channel_id, sequence, log_time, publish_time)
        chunk = self._Writer__chunk_builder
        if chunk is None:
            if self._Writer__record_builder.count:  # a schema or channel registered since the last message
                self._Writer__flush()
            stream = self._Writer__stream
            stream.write(header)
            stream.write(data)
            return
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        buffer = chunk.record_writer._buffer
        index = chunk.message_indices.get(channel_id)
        if index is None:
            index = chunk.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        index.records.append((log_time, buffer.tell()))
        buffer.write(header)
        buffer.write(data)
        chunk.num_messages += 1
        if buffer.tell() > self._Writer__chunk_size:
            self._Writer__finalize_chunk()


class BagWriter:
    """Writes one rosbag2 bag directory (one MCAP file, no splitting).

    Use as a context manager, or call close(): until then the MCAP file has no summary and
    metadata.yaml does not exist. close() runs on exceptions too, so a crash still leaves a
    readable bag of what was written.
    """

    def __init__(self, path: str | os.PathLike[str], chunk_size: int = 1024 * 1024, chunked: bool = True) -> None:
        """Create directory path (its parents too); BagExistsError if it exists.

        chunk_size : bytes of messages per zstd-compressed chunk.
        chunked    : False writes every message straight into the data section, uncompressed
                     (rosbag2's `fastwrite` preset): no chunk is compressed and written in one go
                     mid-recording, at the cost of a file about 2.6 times larger whose readers
                     read it whole (mcap's reader sorts an unchunked file's messages in memory).
        """
        self.path = Path(path)
        try:
            self.path.mkdir(parents=True, exist_ok=False)
        except FileExistsError:
            raise BagExistsError(f"{self.path} exists already; refusing to overwrite it (choose a new bag path)") from None
        except OSError as exc:
            raise BagError(f"cannot create the bag {self.path}: {exc.strerror}") from None
        self.file_path = self.path / f"{self.path.name}_0.mcap"
        self.custom_data: dict[str, str] = {}
        self._topics: dict[str, _Topic] = {}
        self._schema_ids: dict[str, int] = {}
        self._start_ns = INFINITE_NS
        self._end_ns = 0
        self._closed = False
        self._file: BinaryIO = open(self.file_path, "wb")
        self._mcap = _McapWriter(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD, use_chunking=chunked)
        self._mcap.start(profile="ros2", library=LIBRARY)

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic."""
        return {name: t.count for name, t in self._topics.items()}

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self._topics.values())

    def add_topic(
        self, name: str, type_name: str, qos: str | None = None, type_hash: str | None = None
    ) -> None:
        """Register topic name of type_name (e.g. 'sensor_msgs/msg/JointState').

        qos : offered_qos_profiles in rosbag2's YAML (see qos_profiles_yaml); None gives
              rosbag2's default offer. type_hash : RIHS01 hash; None looks it up.
        Adding a topic again with the same type does nothing; with another type is an error.
        """
        self._check_open()
        if name in self._topics:
            if self._topics[name].info.type_name != type_name:
                raise BagError(f"topic {name} is already in the bag as {self._topics[name].info.type_name}, not {type_name}")
            return
        qos = DEFAULT_QOS if qos is None else qos
        try:
            profiles = yaml.safe_load(qos) if qos else []
        except yaml.YAMLError as exc:
            raise BagError(f"topic {name}: qos is not YAML: {exc}") from exc
        if not isinstance(profiles, list):
            raise BagError(f"topic {name}: qos must be a YAML list of QoS profiles, got {qos!r}")
        if type_name not in self._schema_ids:
            definition = message_definition(type_name)
            self._schema_ids[type_name] = self._mcap.register_schema(
                name=type_name, encoding="ros2msg", data=definition.encode("utf-8")
            )
        info = TopicInfo(
            name=name,
            type_name=type_name,
            message_count=0,
            offered_qos_profiles=qos,
            type_description_hash=type_description_hash(type_name) if type_hash is None else type_hash,
        )
        channel_id = self._mcap.register_channel(
            topic=name,
            message_encoding=SERIALIZATION_FORMAT,
            schema_id=self._schema_ids[type_name],
            metadata={"offered_qos_profiles": info.offered_qos_profiles, "topic_type_hash": info.type_description_hash},
        )
        self._topics[name] = _Topic(info, channel_id, profiles)

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one CDR-serialized message; times in ns since the epoch (publish defaults to log)."""
        self._check_open()
        try:
            entry = self._topics[topic]
        except KeyError:
            raise BagError(f"topic {topic} is not in the bag; call add_topic first") from None
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        self._mcap.add_message(entry.channel_id, log_time_ns, bytes(data), publish, entry.count)
        entry.count += 1
        if log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if log_time_ns > self._end_ns:
            self._end_ns = log_time_ns

    def write_message(self, topic: str, msg: Any, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Serialize an rclpy message and write it; the topic is added on first use."""
        if topic not in self._topics:
            self.add_topic(topic, type_name_of(msg))
        self.write(topic, serialize_message(msg), log_time_ns, publish_time_ns)

    def metadata(self) -> dict[str, Any]:
        """The rosbag2_bagfile_information mapping, in rosbag2's key order."""
        count = self.message_count
        duration = self._end_ns - self._start_ns if count else 0
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": self._start_ns},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.info.name,
                        "type": t.info.type_name,
                        "serialization_format": t.info.serialization_format,
                        "offered_qos_profiles": t.qos_profiles,
                        "type_description_hash": t.info.type_description_hash,
                    },
                    "message_count": t.count,
                }
                for t in self._topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_path.name],
            "files": [
                {
                    "path": self.file_path.name,
                    "starting_time": {"nanoseconds_since_epoch": self._start_ns},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": dict(self.custom_data),
            "ros_distro": ROS_DISTRO,
        }

    def close(self) -> None:
        """Write the MCAP summary and metadata.yaml; calling it again does nothing."""
        if self._closed:
            return
        self._closed = True
        metadata = self.metadata()
        try:
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(metadata)})
            self._mcap.finish()
        finally:
            self._file.close()
        text = dump_yaml({"rosbag2_bagfile_information": metadata}) + "\n"
        (self.path / "metadata.yaml").write_text(text, encoding="utf-8")

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"bag {self.path} is closed")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ----------------------------------------------------------------------------- reading


@contextmanager
def _mcap_errors(path: Path) -> Iterator[None]:
    """Turn whatever the mcap library raises on a damaged file into a BagFormatError."""
    try:
        yield
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - mcap, struct and zstd all raise their own types
        raise BagFormatError(
            f"{path}: truncated or corrupt MCAP file ({type(exc).__name__}: {exc}); "
            "was the recording stopped before the bag was closed?"
        ) from exc


class _McapFile:
    """One MCAP file of a bag: its channels, schemas and counts, from the summary."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self._stream: BinaryIO = open(path, "rb")
        except OSError as exc:
            raise BagError(f"cannot open {path}: {exc.strerror}") from exc
        try:
            self._open()
        except BagError:
            self._stream.close()
            raise

    def _open(self) -> None:
        path = self.path
        self._stream.seek(max(path.stat().st_size - len(_MAGIC), 0))
        if self._stream.read() != _MAGIC:
            raise BagFormatError(
                f"{path}: truncated or corrupt MCAP file: it does not end with the MCAP magic; "
                "was the recording stopped before the bag was closed?"
            )
        self._stream.seek(0)
        with _mcap_errors(path):
            self._reader: McapReader = make_reader(self._stream, validate_crcs=True)
            header = self._reader.get_header()
            summary = self._reader.get_summary()
        if header.profile != "ros2":
            raise BagFormatError(f"{path}: MCAP profile is {header.profile!r}, not 'ros2'")
        if summary is None:
            raise BagFormatError(f"{path}: MCAP file has no summary section (not closed by its writer?)")
        self.channels: dict[int, Channel] = dict(summary.channels)
        self.schemas: dict[int, Schema] = dict(summary.schemas)
        self.counts: dict[int, int] = dict(summary.statistics.channel_message_counts) if summary.statistics else {}
        for channel in self.channels.values():
            if channel.schema_id not in self.schemas:
                raise BagFormatError(
                    f"{path}: topic {channel.topic} refers to schema {channel.schema_id}, "
                    "which the file does not contain, so its message type is unknown"
                )

    def type_name(self, channel: Channel) -> str:
        return self.schemas[channel.schema_id].name

    def records(self, topics: Iterable[str] | None) -> Iterator[BagRecord]:
        with _mcap_errors(self.path):
            for _schema, channel, message in self._reader.iter_messages(topics=topics, log_time_order=True):
                yield BagRecord(
                    topic=channel.topic,
                    type_name=self.type_name(channel),
                    log_time_ns=message.log_time,
                    publish_time_ns=message.publish_time,
                    data=bytes(message.data),
                    sequence=message.sequence,
                    message_encoding=channel.message_encoding,
                )

    def close(self) -> None:
        self._stream.close()


class BagReader:
    """Reads a rosbag2 MCAP bag: a bag directory (metadata.yaml) or a single .mcap file."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag (neither a bag directory nor an .mcap file)")
        self.metadata: dict[str, Any] = {}
        files = [self.path] if self.path.is_file() else self._bag_files()
        self._files: list[_McapFile] = []
        try:
            for file in files:
                self._files.append(_McapFile(file))
        except BagError:
            self.close()
            raise

    def _bag_files(self) -> list[Path]:
        meta_path = self.path / "metadata.yaml"
        if not meta_path.exists():
            files = sorted(self.path.glob("*.mcap"))
            if not files:
                raise BagError(f"{self.path}: not a bag (no metadata.yaml and no .mcap file)")
            return files
        try:
            self.metadata = yaml.safe_load(meta_path.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            storage, relative = self.metadata["storage_identifier"], self.metadata["relative_file_paths"]
        except (OSError, yaml.YAMLError, TypeError, KeyError) as exc:
            raise BagFormatError(f"{meta_path}: not a rosbag2 metadata file ({exc})") from exc
        if storage != "mcap":
            raise BagFormatError(f"{self.path}: storage is {storage!r}; this reader reads only 'mcap' bags")
        files = []
        for name in relative:
            file = self.path / name
            if not file.exists():  # bags before version 5 list 'bagname/bagname_0.db3'
                file = self.path / Path(name).name
            if not file.exists():
                raise BagError(f"{self.path}: metadata.yaml lists {name}, which does not exist")
            files.append(file)
        return files

    def topics(self) -> list[TopicInfo]:
        """Every topic with its type and message count, in order of first appearance."""
        merged: dict[str, TopicInfo] = {}
        for file in self._files:
            for channel_id, channel in file.channels.items():
                count = file.counts.get(channel_id, 0)
                if channel.topic in merged:
                    old = merged[channel.topic]
                    merged[channel.topic] = dataclasses.replace(old, message_count=old.message_count + count)
                    continue
                merged[channel.topic] = TopicInfo(
                    name=channel.topic,
                    type_name=file.type_name(channel),
                    message_count=count,
                    serialization_format=channel.message_encoding,
                    offered_qos_profiles=channel.metadata.get("offered_qos_profiles", ""),
                    type_description_hash=channel.metadata.get("topic_type_hash", ""),
                )
        return list(merged.values())

    def messages(self, topics: Iterable[str] | str | None = None) -> Iterator[BagRecord]:
        """Records in log-time order, optionally only those of the given topics."""
        selected = [topics] if isinstance(topics, str) else (None if topics is None else list(topics))
        streams = [file.records(selected) for file in self._files]
        yield from heapq.merge(*streams, key=lambda r: r.log_time_ns)

    def __iter__(self) -> Iterator[BagRecord]:
        return self.messages()

    def close(self) -> None:
        for file in self._files:
            file.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def decode(record: BagRecord) -> Any:
    """The rclpy message of a record (a CDR record of an installed type)."""
    if record.message_encoding != SERIALIZATION_FORMAT:
        raise BagError(
            f"topic {record.topic}: message encoding {record.message_encoding!r} is not supported "
            f"(only {SERIALIZATION_FORMAT!r})"
        )
    cls = message_class(record.type_name)
    try:
        return deserialize_message(record.data, cls)
    except Exception as exc:  # noqa: BLE001 - rclpy raises plain RuntimeErrors
        raise BagFormatError(f"topic {record.topic}: cannot deserialize a {record.type_name}: {exc}") from exc


# ----------------------------------------------------------------------------- recovery


def _read_record(opcode: int, body: bytes) -> list[Any]:
    """The records of one complete top-level record body; a chunk yields its contents.

    Raises whatever the mcap library raises on a damaged body (a chunk's CRC included).
    """
    from mcap.data_stream import ReadDataStream
    from mcap.opcode import Opcode
    from mcap.records import Chunk, Header, Message
    from mcap.stream_reader import breakup_chunk

    stream = ReadDataStream(io.BytesIO(body))
    if opcode == Opcode.CHUNK:
        return breakup_chunk(Chunk.read(stream), validate_crc=True)
    readers = {Opcode.HEADER: Header.read, Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read}
    if opcode == Opcode.MESSAGE:
        return [Message.read(stream, len(body))]
    if opcode in readers:
        return [readers[opcode](stream)]
    return []  # indexes, metadata, attachments: rebuilt or not needed


def _recover_source(path: Path) -> Path:
    """The .mcap file to recover from a bag directory or an .mcap path."""
    if path.is_file():
        return path
    if not path.is_dir():
        raise BagError(f"{path}: no such bag (neither a bag directory nor an .mcap file)")
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"{path}: nothing to recover: the directory holds no .mcap file")
    if len(files) > 1:
        names = ", ".join(f.name for f in files)
        raise BagError(f"{path}: holds {len(files)} .mcap files ({names}); recover them one at a time by passing the file")
    return files[0]


def recover(path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None) -> Path:
    """Rewrite a bag whose MCAP file was cut off (no summary, no footer, maybe a partial last
    chunk) into a new, finalized bag directory; return that directory.

    path : a bag directory holding one .mcap file, or the .mcap file itself.
    out  : the new bag directory; default ``<path>_recovered`` (for a file, next to it, named
           after its stem). It must not exist (BagExistsError).

    The file is read record by record from its start and reading stops at the first record
    that is incomplete or damaged (a short read, a chunk that does not decompress or whose CRC
    fails, a message on an unknown channel), or at the end of the data section. Every message of
    every complete chunk before that point is kept, in file order, with its log and publish
    times and its channel's topic, schema (the stored definition, byte for byte), QoS offers and
    type hash; a chunk is kept whole or not at all. The new bag gets a fresh summary and
    metadata.yaml, whose custom_data records ``recovered_from``, ``recovered_bytes`` and
    ``original_bytes``. Other files of a bag directory (e.g. scenario.yaml) are copied along.
    Raises BagError if the file is not MCAP, not profile ros2, or holds no complete message.
    """
    from mcap.opcode import Opcode
    from mcap.records import Header, Message

    path = Path(path)
    source = _recover_source(path)
    if out is None:
        out = path.with_name(f"{path.name}_recovered") if path.is_dir() else path.with_name(f"{path.stem}_recovered")
    out = Path(out)
    if out.exists():
        raise BagExistsError(f"{out} exists already; refusing to overwrite it (choose another --out)")
    size = source.stat().st_size
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    topics: dict[int, str] = {}  # channel id -> topic registered in writer
    writer: BagWriter | None = None
    kept = 0  # bytes of the source up to the end of the last complete record

    def register(w: BagWriter, channel: Channel) -> None:
        schema = schemas[channel.schema_id]
        if schema.name not in w._schema_ids:  # keep the stored definition, not the installed one
            w._schema_ids[schema.name] = w._mcap.register_schema(name=schema.name, encoding=schema.encoding, data=schema.data)
        w.add_topic(
            channel.topic,
            schema.name,
            qos=channel.metadata.get("offered_qos_profiles"),
            type_hash=channel.metadata.get("topic_type_hash", ""),
        )
        topics[channel.id] = channel.topic

    try:
        with open(source, "rb") as stream:
            if stream.read(len(_MAGIC)) != _MAGIC:
                raise BagFormatError(f"{source}: not an MCAP file (it does not start with the MCAP magic)")
            kept = len(_MAGIC)
            header_seen = False
            while True:
                start = stream.tell()
                head = stream.read(9)
                if len(head) < 9:
                    break  # cut off inside a record's opcode and length
                opcode, length = struct.unpack("<BQ", head)
                if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                    break  # the data section is complete
                if length > size - start - 9:
                    break  # cut off inside the record
                try:
                    records = _read_record(opcode, stream.read(length))
                except Exception:  # noqa: BLE001 - a damaged record: what follows cannot be trusted
                    break
                if not header_seen:
                    if not (len(records) == 1 and isinstance(records[0], Header)):
                        raise BagFormatError(f"{source}: not an MCAP file (its first record is not a header)")
                    if records[0].profile != "ros2":
                        raise BagFormatError(f"{source}: MCAP profile is {records[0].profile!r}, not 'ros2'")
                    header_seen = True
                # Check the whole record (a chunk) before writing any of it.
                new_schemas = {r.id: r for r in records if isinstance(r, Schema)}
                new_channels = {r.id: r for r in records if isinstance(r, Channel)}
                known_schemas, known_channels = {**schemas, **new_schemas}, {**channels, **new_channels}
                if any(c.schema_id not in known_schemas for c in new_channels.values()):
                    break
                if any(c.message_encoding != SERIALIZATION_FORMAT for c in new_channels.values()):
                    bad = next(c for c in new_channels.values() if c.message_encoding != SERIALIZATION_FORMAT)
                    raise BagFormatError(f"{source}: topic {bad.topic} has message encoding {bad.message_encoding!r}, not {SERIALIZATION_FORMAT!r}")
                messages = [r for r in records if isinstance(r, Message)]
                if any(msg.channel_id not in known_channels for msg in messages):
                    break
                schemas, channels = known_schemas, known_channels
                if messages and writer is None:
                    writer = BagWriter(out)
                    writer.custom_data.update(recovered_from=str(source), original_bytes=str(size))
                if writer is not None:
                    for channel in channels.values():
                        if channel.id not in topics:
                            register(writer, channel)
                    for msg in messages:
                        writer.write(topics[msg.channel_id], msg.data, msg.log_time, msg.publish_time)
                kept = start + 9 + length
    finally:
        if writer is not None:
            writer.custom_data["recovered_bytes"] = str(kept)
            writer.close()
    if writer is None:
        raise BagError(
            f"{source}: nothing to recover: no complete chunk with messages in its {size} bytes "
            "(a recording cut off before its first chunk was written keeps nothing)"
        )
    if path.is_dir():
        for extra in sorted(path.iterdir()):
            if extra.is_file() and extra.suffix != ".mcap" and extra.name != "metadata.yaml":
                shutil.copy2(extra, out / extra.name)
    return out
