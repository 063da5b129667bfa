"""The committed reference bags are golden data: the current code and configs must reproduce them."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from hybrid_force_control.bag import BagReader, decode
from hybrid_force_control.graph import ros_environment

ROOT = Path(__file__).resolve().parents[1]
REFERENCE = ROOT / "bags" / "reference"
CONFIGS = ["paper_pd", "paper_rbfln_hji"]
GRAPH_TOPICS = ["/clock", "/joint_states", "/ft_sensor/wrench", "/ee_pose", "/position_controller/torque",
                "/force_controller/torque", "/force_controller/state", "/joint_torque_command"]


def hfc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hybrid_force_control.cli", *args], capture_output=True, text=True,
                          timeout=900, env=ros_environment())


@pytest.mark.parametrize("name", CONFIGS)
def test_replay_check_is_exact_with_the_committed_config(name):
    """Both controllers, fed the recorded inputs, publish exactly the recorded torques."""
    r = hfc("replay-check", str(REFERENCE / name), "--params-file", str(ROOT / "config" / f"{name}.yaml"))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "| 10000 | 0 | 0 |" in r.stdout


def test_replay_check_fails_when_a_gain_changes(tmp_path):
    """A changed force gain makes replay-check report the difference and exit non-zero."""
    changed = tmp_path / "changed.yaml"
    changed.write_text((ROOT / "config" / "paper_pd.yaml").read_text().replace("pd_p: 57.0", "pd_p: 60.0"))
    r = hfc("replay-check", str(REFERENCE / "paper_pd"), "--params-file", str(changed))
    assert r.returncode == 1
    force_row = next(line for line in r.stdout.splitlines() if line.startswith("| /force_controller/torque"))
    assert float(force_row.split("|")[3]) > 0.0
    position_row = next(line for line in r.stdout.splitlines() if line.startswith("| /position_controller/torque"))
    assert float(position_row.split("|")[3]) == 0.0  # the position loop does not depend on pd_p


@pytest.mark.parametrize("name", CONFIGS)
def test_offline_engine_reproduces_the_reference_bag(tmp_path, name):
    """The closed loop of today's code on the committed config equals the recorded run, message for message."""
    offline = tmp_path / name
    r = hfc("run", str(ROOT / "config" / f"{name}.yaml"), "--offline", "--bag", str(offline))
    assert r.returncode == 0, r.stderr
    for topic in GRAPH_TOPICS:
        ref = [decode(x) for x in BagReader(REFERENCE / name).messages(topics=[topic])]
        now = [decode(x) for x in BagReader(offline).messages(topics=[topic])]
        assert len(ref) == len(now) == (1000 if topic == "/clock" else 10_000), topic  # /clock every 10 steps
        first = next((i for i, (a, b) in enumerate(zip(ref, now)) if a != b), None)
        assert first is None, f"{topic} differs from sample {first} on: re-record with `make reference-bags` if that is intended"
