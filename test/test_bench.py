"""benchmarks/suite.py's step by segment, on a bag whose publish times are known."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from hybrid_force_control import messages as m
from hybrid_force_control.bag import BagWriter

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import suite  # noqa: E402

DT_NS = 1_000_000
NAMES = ("joint1", "joint2")
# µs after the step's /joint_states at which each topic is published; the force branch is the
# later one on even steps, the position branch on odd ones.
EVEN = {m.TOPIC_JOINT_STATES: 0, m.TOPIC_WRENCH: 80, m.TOPIC_TAU_P: 200, m.TOPIC_TAU_F: 300, m.TOPIC_COMMAND: 450}
ODD = {m.TOPIC_JOINT_STATES: 0, m.TOPIC_WRENCH: 80, m.TOPIC_TAU_P: 400, m.TOPIC_TAU_F: 300, m.TOPIC_COMMAND: 550}
STEP_US = {0: 700, 1: 800}  # from a step's /joint_states to the next one's, by parity


def write_bag(path: Path, steps: int) -> None:
    with BagWriter(path) as bag:
        for topic in EVEN:
            bag.add_topic(topic, m.TOPIC_TYPES[topic])
        start_us = 0
        for k in range(steps):
            for topic, after_us in (ODD if k % 2 else EVEN).items():
                data = m.wrench(k * DT_NS, (5.0, 0.0)) if topic == m.TOPIC_WRENCH else m.torque(k * DT_NS, NAMES, (0.0, 0.0))
                bag.write(topic, data, 1000 * (start_us + after_us) + 10, 1000 * (start_us + after_us))
            start_us += STEP_US[k % 2]


def test_segments_follow_the_later_torque_and_add_up_to_the_step(tmp_path):
    write_bag(tmp_path / "bag", 101)
    h = suite.hops(tmp_path / "bag")
    # medians over steps 20..89 (35 even, 35 odd): the mean of the middle two values
    assert h["sim publishes /joint_states, then the wrench"] == pytest.approx(80)
    assert h["the later torque"] == pytest.approx((220 + 320) / 2)
    assert h["torque_mixer answers"] == pytest.approx(150)
    assert h["sim steps and publishes the next state"] == pytest.approx((250 + 250) / 2)
    assert h["force_controller"] == pytest.approx(220)
    assert h["position_controller"] == pytest.approx((200 + 400) / 2)
    assert h["step"] == pytest.approx((700 + 800) / 2)


def test_a_step_the_recorder_missed_is_left_out(tmp_path):
    path = tmp_path / "bag"
    with BagWriter(path) as bag:
        for topic in EVEN:
            bag.add_topic(topic, m.TOPIC_TYPES[topic])
        for k in range(50):
            for topic, after_us in EVEN.items():
                if k == 30 and topic == m.TOPIC_COMMAND:
                    continue  # lost
                data = m.wrench(k * DT_NS, (5.0, 0.0)) if topic == m.TOPIC_WRENCH else m.torque(k * DT_NS, NAMES, (0.0, 0.0))
                bag.write(topic, data, 1000 * (700 * k + after_us), 1000 * (700 * k + after_us))
    h = suite.hops(path)
    assert h["torque_mixer answers"] == pytest.approx(150)
    assert h["step"] == pytest.approx(700)
