"""Bag round trips: written by hybrid_force_control.bag, read back by it and by mcap_ros2.

mcap_ros2 (mcap-ros2-support) decodes CDR with the schema text stored in the file and no
rclpy, so agreeing with it checks the schemas and the serialization independently.
"""
from __future__ import annotations

import array
import warnings
from pathlib import Path

import pytest
import yaml
from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped
from mcap.reader import make_reader
from mcap.writer import Writer
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from hybrid_force_control.bag import (
    INFINITE_NS,
    BagError,
    BagExistsError,
    BagReader,
    BagWriter,
    decode,
    message_definition,
)

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)  # the module warns on import
    from mcap_ros2.reader import read_ros2_messages

pytestmark = pytest.mark.filterwarnings("ignore:module .sre_:DeprecationWarning")  # lark, in mcap_ros2

N = 5  # messages per topic
T0 = 1_700_000_000_000_000_000  # ns, log time of the first message
DT = 1_000_000  # ns between messages of one topic
SHARE = Path(__import__("sys").prefix) / "share"

TOPICS = {
    "/joint_states": "sensor_msgs/msg/JointState",
    "/wrench": "geometry_msgs/msg/WrenchStamped",
    "/clock": "rosgraph_msgs/msg/Clock",
}


def joint_state(k: int) -> JointState:
    msg = JointState(name=["joint1", "joint2"], position=[0.1 * k, -0.2 * k])
    msg.velocity = [1.5 + k, -2.5]
    msg.effort = [3.25, 1e-9 * k]
    msg.header.stamp = Time(sec=100 + k, nanosec=999_999_999 - k)
    msg.header.frame_id = f"base_{k}"
    return msg


def wrench(k: int) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp = Time(sec=-k, nanosec=k)
    msg.header.frame_id = "tool"
    msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = 10.0 + k, -1.0, 0.5
    msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = 0.0, 2.0**-20, -3.0 * k
    return msg


def clock(k: int) -> Clock:
    return Clock(clock=Time(sec=k, nanosec=1000 * k))


MAKERS = {"/joint_states": joint_state, "/wrench": wrench, "/clock": clock}


def expected_records() -> list[tuple[int, int, str, object]]:
    """(log_time, publish_time, topic, message), interleaved across topics."""
    out = []
    for k in range(N):
        for i, topic in enumerate(MAKERS):
            log = T0 + k * DT + i * 1000
            out.append((log, log - 500 * (i + 1), topic, MAKERS[topic](k)))
    return out


@pytest.fixture
def bag(tmp_path: Path) -> Path:
    """A closed bag with N messages on each topic, written out of log-time order."""
    path = tmp_path / "run1"
    records = expected_records()
    with BagWriter(path) as writer:
        for log, pub, topic, msg in reversed(records):
            writer.write_message(topic, msg, log, pub)
        assert writer.counts == {t: N for t in reversed(MAKERS)}
    return path


def assert_same_fields(expected, actual, where: str = "msg") -> None:
    """Every field of rclpy message expected equals the same field of actual, recursively."""
    for name in expected.get_fields_and_field_types():
        a, b = getattr(expected, name), getattr(actual, name)
        if hasattr(a, "get_fields_and_field_types"):
            assert_same_fields(a, b, f"{where}.{name}")
        elif isinstance(a, (list, tuple, array.array)):
            assert list(a) == list(b), f"{where}.{name}"
        else:
            assert a == b, f"{where}.{name}: {a!r} != {b!r}"


def test_round_trip_every_field(bag: Path) -> None:
    with BagReader(bag) as reader:
        topics = {t.name: t for t in reader.topics()}
        records = list(reader.messages())
    assert {n: (t.type_name, t.message_count) for n, t in topics.items()} == {n: (TOPICS[n], N) for n in MAKERS}
    assert all(t.serialization_format == "cdr" for t in topics.values())
    expected = expected_records()
    assert len(records) == len(expected) == 3 * N
    for record, (log, pub, topic, msg) in zip(records, expected):
        assert (record.topic, record.type_name) == (topic, TOPICS[topic])
        assert (record.log_time_ns, record.publish_time_ns) == (log, pub)
        decoded = decode(record)
        assert type(decoded) is type(msg)
        assert_same_fields(msg, decoded, topic)
        assert decoded == msg


def test_topic_filter_and_single_file(bag: Path) -> None:
    with BagReader(bag / "run1_0.mcap") as reader:
        records = list(reader.messages("/wrench"))
    assert [r.topic for r in records] == ["/wrench"] * N
    # written in reverse, so the per-channel sequence runs backwards in log time
    assert [r.sequence for r in records] == list(range(N - 1, -1, -1))
    assert [decode(r) for r in records] == [wrench(k) for k in range(N)]


def test_unchunked_bag_reads_as_the_chunked_one(bag: Path, tmp_path: Path) -> None:
    """BagWriter(chunked=False), rosbag2's fastwrite layout: no chunk in the file, and the same
    messages for BagReader and for mcap_ros2 as the chunked bag of the same writes."""
    path = tmp_path / "fast"
    with BagWriter(path, chunked=False) as writer:
        for log, pub, topic, msg in reversed(expected_records()):
            writer.write_message(topic, msg, log, pub)
    with open(path / "fast_0.mcap", "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    assert not summary.chunk_indexes and summary.statistics.message_count == 3 * N

    def read(reader: BagReader, topics=None) -> list:  # decoded: CDR's padding bytes are not the message's
        return [(r.topic, r.log_time_ns, r.publish_time_ns, r.sequence, decode(r)) for r in reader.messages(topics)]

    with BagReader(bag) as chunked, BagReader(path) as unchunked:
        assert read(unchunked) == read(chunked)
        assert read(unchunked, "/wrench") == read(chunked, "/wrench")
    messages = list(read_ros2_messages(str(path / "fast_0.mcap")))
    assert [(m.channel.topic, m.log_time_ns) for m in messages] == [(topic, log) for log, _, topic, _ in expected_records()]
    for m, (_, _, topic, msg) in zip(messages, expected_records()):
        assert_same_fields(msg, m.ros_msg, topic)


@pytest.mark.parametrize("chunked", [True, False], ids=["chunked", "unchunked"])
def test_fast_add_message_writes_mcaps_own_bytes(chunked: bool) -> None:
    """BagWriter's Writer packs each Message record itself: the file is byte for byte the one that
    mcap's own Writer.add_message writes, over several chunks, two channels and log times out of
    order (the statistics' and chunks' start and end times, the message indexes)."""
    import io

    from hybrid_force_control.bag import _McapWriter

    def write(cls: type) -> bytes:
        out = io.BytesIO()
        w = cls(out, chunk_size=300, use_chunking=chunked)
        w.start(profile="ros2", library="test")
        schema = w.register_schema(name="s", encoding="ros2msg", data=b"float64 x")
        channels = [w.register_channel(topic=f"/t{i}", message_encoding="cdr", schema_id=schema) for i in range(2)]
        for i, log in enumerate([50, 20, 90, 10, 70, 70, 30, 200, 5, 60]):
            w.add_message(channel_id=channels[i % 3 % 2], log_time=T0 + log, data=bytes(range(i * 7)), publish_time=T0 - i, sequence=i)
        w.finish()
        return out.getvalue()

    ours, theirs = write(_McapWriter), write(Writer)
    assert ours == theirs
    assert make_reader(io.BytesIO(ours), validate_crcs=True).get_summary().statistics.chunk_count == (3 if chunked else 0)


def test_independent_reader_mcap_ros2(bag: Path) -> None:
    """mcap_ros2 decodes every message from the schema text alone, with the same values."""
    messages = list(read_ros2_messages(str(bag / "run1_0.mcap")))
    expected = expected_records()
    assert len(messages) == len(expected)
    for m, (log, pub, topic, msg) in zip(messages, expected):
        assert (m.channel.topic, m.schema.name, m.schema.encoding) == (topic, TOPICS[topic], "ros2msg")
        assert (m.log_time_ns, m.publish_time_ns) == (log, pub)
        assert m.channel.message_encoding == "cdr"
        assert_same_fields(msg, m.ros_msg, topic)


def test_mcap_layout_matches_rosbag2(bag: Path) -> None:
    with open(bag / "run1_0.mcap", "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        header, summary = reader.get_header(), reader.get_summary()
        embedded = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == "ros2"
    assert "hybrid_force_control" in header.library
    assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {"zstd"}
    assert summary.statistics.message_count == 3 * N
    for channel in summary.channels.values():
        assert channel.message_encoding == "cdr"
        qos = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert qos[0]["reliability"] == "reliable" and qos[0]["history"] == "keep_last"
        assert channel.metadata["topic_type_hash"].startswith("RIHS01_")
    metadata = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert yaml.safe_load(embedded["rosbag2"]["serialized_metadata"]) == metadata


def test_metadata_yaml(bag: Path) -> None:
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    first, last = expected_records()[0][0], expected_records()[-1][0]
    assert meta["version"] == 9
    assert meta["storage_identifier"] == "mcap"
    assert meta["starting_time"] == {"nanoseconds_since_epoch": first}
    assert meta["duration"] == {"nanoseconds": last - first}
    assert meta["message_count"] == 3 * N
    assert meta["relative_file_paths"] == ["run1_0.mcap"]
    assert meta["files"] == [
        {
            "path": "run1_0.mcap",
            "starting_time": {"nanoseconds_since_epoch": first},
            "duration": {"nanoseconds": last - first},
            "message_count": 3 * N,
        }
    ]
    assert (meta["compression_format"], meta["compression_mode"]) == ("", "")
    assert meta["custom_data"] is None
    assert meta["ros_distro"] == "jazzy"
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert set(topics) == set(TOPICS)
    for name, entry in topics.items():
        tm = entry["topic_metadata"]
        assert entry["message_count"] == N
        assert (tm["type"], tm["serialization_format"]) == (TOPICS[name], "cdr")
        assert tm["type_description_hash"].startswith("RIHS01_")
        (qos,) = tm["offered_qos_profiles"]
        assert qos["reliability"] == "reliable" and qos["durability"] == "volatile"
        assert qos["deadline"] == {"sec": 0, "nsec": 0}


def test_empty_bag_metadata_like_rosbag2(tmp_path: Path) -> None:
    writer = BagWriter(tmp_path / "empty")
    writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
    writer.close()
    writer.close()  # idempotent
    with pytest.raises(BagError, match="closed"):
        writer.write("/clock", b"", 0)
    meta = yaml.safe_load((tmp_path / "empty" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["message_count"] == 0
    assert meta["starting_time"]["nanoseconds_since_epoch"] == INFINITE_NS
    with BagReader(tmp_path / "empty") as reader:
        assert [(t.name, t.message_count) for t in reader.topics()] == [("/clock", 0)]
        assert list(reader.messages()) == []


def msg_file(type_name: str) -> str:
    package, namespace, name = type_name.split("/")
    return (SHARE / package / namespace / f"{name}.msg").read_text()


def test_schema_is_rosbag2_concatenated_definition(bag: Path) -> None:
    with open(bag / "run1_0.mcap", "rb") as f:
        schemas = {s.name: s for s in make_reader(f).get_summary().schemas.values()}
    text = schemas["sensor_msgs/msg/JointState"].data.decode()
    assert "\nMSG: std_msgs/Header\n" in text and "\nMSG: builtin_interfaces/Time\n" in text
    bar = "=" * 80
    assert text == (
        msg_file("sensor_msgs/msg/JointState")
        + f"\n{bar}\nMSG: std_msgs/Header\n" + msg_file("std_msgs/msg/Header")
        + f"\n{bar}\nMSG: builtin_interfaces/Time\n" + msg_file("builtin_interfaces/msg/Time")
    )
    wrench_text = schemas["geometry_msgs/msg/WrenchStamped"].data.decode()
    # each dependency once, depth first in sorted order: Wrench pulls in Vector3 before Header
    assert [line for line in wrench_text.splitlines() if line.startswith("MSG: ")] == [
        "MSG: geometry_msgs/Wrench",
        "MSG: geometry_msgs/Vector3",
        "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time",
    ]
    assert wrench_text == message_definition("geometry_msgs/msg/WrenchStamped")
    assert schemas["rosgraph_msgs/msg/Clock"].data.decode().count(bar) == 1


@pytest.mark.parametrize("damage", ["cut_in_half", "zeroed_chunk"])
def test_damaged_file_gives_bag_error(bag: Path, damage: str) -> None:
    """A clear BagError naming the file, never a traceback from inside mcap or zstd."""
    path = bag / "run1_0.mcap"
    data = path.read_bytes()
    if damage == "cut_in_half":  # a recording killed before close() has no summary either
        path.write_bytes(data[: len(data) // 2])
    else:  # the footer and summary are intact, but the compressed messages are not
        with open(path, "rb") as f:
            (chunk,) = make_reader(f).get_summary().chunk_indexes
        mid = chunk.chunk_start_offset + chunk.chunk_length // 2
        path.write_bytes(data[: mid - 16] + bytes(32) + data[mid + 16 :])
    with pytest.raises(BagError, match="truncated or corrupt") as info:
        with BagReader(bag) as reader:
            list(reader.messages())
    assert str(path) in str(info.value)


def test_missing_path(tmp_path: Path) -> None:
    with pytest.raises(BagError, match="no such bag"):
        BagReader(tmp_path / "nothing")
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(BagError, match="not a bag"):
        BagReader(tmp_path / "empty_dir")


def test_refuses_to_overwrite(bag: Path) -> None:
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    with pytest.raises(BagExistsError, match="refusing to overwrite"):
        BagWriter(bag)
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before


def write_raw_mcap(path: Path, encoding: str, with_schema: bool) -> None:
    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start(profile="ros2", library="test")
        schema_id = 0
        if with_schema:
            schema_id = writer.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        channel_id = writer.register_channel("/chatter", encoding, schema_id)
        writer.add_message(channel_id, log_time=1, data=b'{"data": "hi"}', publish_time=1)
        writer.finish()


def test_unknown_message_encoding(tmp_path: Path) -> None:
    path = tmp_path / "json.mcap"
    write_raw_mcap(path, "json", with_schema=True)
    with BagReader(path) as reader:
        (record,) = reader.messages()
    with pytest.raises(BagError, match="message encoding 'json' is not supported"):
        decode(record)


def test_missing_schema(tmp_path: Path) -> None:
    path = tmp_path / "no_schema.mcap"
    write_raw_mcap(path, "cdr", with_schema=False)
    with pytest.raises(BagError, match="schema"):
        BagReader(path)


def test_write_errors(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "b") as writer:
        with pytest.raises(BagError, match="add_topic first"):
            writer.write("/nope", b"", 0)
        writer.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        with pytest.raises(BagError, match="already in the bag"):
            writer.add_topic("/clock", "std_msgs/msg/String")
        with pytest.raises(BagError, match="not installed"):
            writer.add_topic("/x", "no_such_msgs/msg/Thing")
        with pytest.raises(BagError, match="list of QoS profiles"):
            writer.add_topic("/y", "std_msgs/msg/String", qos="reliability: reliable")
