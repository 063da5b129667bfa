"""`hfc report`: figures and metrics from bags written by `hfc run --offline --bag`.

The metrics in metrics.json and metrics.md are checked against metrics.compute on
runbag.signals_from_bag, recomputed here from the same bags, and the figures by their PNG
signature. cli.py does not wire `report` in yet, so the subcommand is built with add_parser.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hybrid_force_control.config import load_scenario
from hybrid_force_control.metrics import compute
from hybrid_force_control.report import FIGURES, METRICS_JSON, METRICS_MD, add_parser, write_report
from hybrid_force_control.runbag import SCENARIO_FILE, signals_from_bag

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
DURATION = 1.0  # s of simulated run per bag: the transient, where the two laws differ
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
MIN_WIDTH_PX = 600  # a figure narrower than this would not be readable
pytestmark = pytest.mark.filterwarnings("ignore:module .sre_:DeprecationWarning")  # lark, via rosidl_parser

LABELS = {"paper_pd": "PD (57, 1.3)", "paper_rbfln_hji": "RBFLN-HJI (paper law)"}


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hfc")
    add_parser(p.add_subparsers(dest="command", required=True))
    return p


def run_report(argv: list[str]) -> int:
    args = parser().parse_args(["report", *argv])
    return args.func(args)


def cell(v) -> str:
    """A metric as the Markdown table shows it (4 significant digits, '-' for none)."""
    if v is None:
        return "-"
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def markdown_columns(text: str) -> dict[str, dict[str, str]]:
    """{column label: {row name: cell}} of a Markdown table with the row names in column 0."""
    lines = [line.strip().strip("|").split("|") for line in text.strip().splitlines()]
    header, rows = [c.strip() for c in lines[0]], lines[2:]
    table = {label: {} for label in header[1:]}
    for row in rows:
        cells = [c.strip() for c in row]
        for label, value in zip(header[1:], cells[1:]):
            table[label][cells[0]] = value
    return table


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    out = {}
    for name in LABELS:
        bag = root / name
        subprocess.run(
            [sys.executable, "-m", "hybrid_force_control.cli", "run", str(CONFIG / f"{name}.yaml"), "--offline", "--bag", str(bag), "--duration", str(DURATION)],
            cwd=ROOT, capture_output=True, text=True, timeout=120, check=True,
        )
        out[name] = bag
    return out


@pytest.fixture(scope="module")
def report(bags, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("report")
    return out, write_report(list(bags.values()), out)


@pytest.fixture(scope="module")
def expected(bags) -> dict[str, dict]:
    return {LABELS[name]: compute(signals_from_bag(bag, load_scenario(bag / SCENARIO_FILE))) for name, bag in bags.items()}


@pytest.mark.parametrize("name", FIGURES)
def test_every_figure_is_a_png(report, name):
    """Each figure file exists and is a PNG of readable width (signature and IHDR checked)."""
    data = (report[0] / name).read_bytes()
    assert data[:8] == PNG_SIGNATURE and data[12:16] == b"IHDR"
    assert int.from_bytes(data[16:20], "big") >= MIN_WIDTH_PX


def test_metrics_json_equals_the_core_metrics(report, expected):
    """metrics.json is {label: metrics.compute(signals_from_bag(bag))}, exactly, labelled by force law."""
    written = json.loads((report[0] / METRICS_JSON).read_text())
    assert written == expected
    assert report[1] == expected
    assert list(written) == list(LABELS.values())


def test_metrics_md_holds_the_same_values(report, expected):
    """metrics.md has one column per bag, and every metric in it is the recomputed one as displayed."""
    table = markdown_columns((report[0] / METRICS_MD).read_text())
    assert list(table) == list(expected)
    for label, metrics in expected.items():
        assert {k: table[label][k] for k in metrics} == {k: cell(v) for k, v in metrics.items()}
        assert metrics["units_max"] == 0 if label.startswith("PD") else metrics["units_max"] > 0


def test_command_prints_the_table_and_nothing_else(bags, tmp_path, capsys):
    """`hfc report BAG BAG --out DIR` exits 0 and prints exactly metrics.md on stdout."""
    assert run_report([str(b) for b in bags.values()] + ["--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out == (tmp_path / METRICS_MD).read_text()


@pytest.fixture
def bag_without_scenario(bags, tmp_path) -> Path:
    bag = shutil.copytree(bags["paper_pd"], tmp_path / "no_scenario")
    (bag / SCENARIO_FILE).unlink()
    return bag


@pytest.mark.parametrize("case, words", [
    ("no scenario", [SCENARIO_FILE, "--config"]),
    ("no bag", ["no such bag"]),
    ("wrong force law", ["pd/paper", "rbfln_hji/paper"]),
    ("out not writable", ["cannot write the report in /proc/hfc_report: No such file or directory"]),  # /proc refuses even root
])
def test_a_bag_that_cannot_be_reported_fails_in_one_line(bags, bag_without_scenario, tmp_path, capsys, case, words):
    """Exit status 2, one line on stderr that says why, nothing on stdout and no output directory."""
    out = tmp_path / "out"
    argv = {
        "no scenario": [str(bag_without_scenario)],
        "no bag": [str(tmp_path / "missing")],
        "wrong force law": [str(bag_without_scenario), "--config", str(CONFIG / "paper_rbfln_hji.yaml")],
        "out not writable": [str(bags["paper_pd"]), "--out", "/proc/hfc_report"],
    }[case]
    assert run_report(["--out", str(out)] + argv) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.strip().splitlines()) == 1
    assert all(w in captured.err for w in words) and "Traceback" not in captured.err
    assert not out.exists()


def test_config_supplies_the_scenario_of_a_bag_without_one(bag_without_scenario, expected, tmp_path, capsys):
    """With --config the same bag reports the same metrics as with its own scenario.yaml."""
    out = tmp_path / "out"
    assert run_report([str(bag_without_scenario), "--out", str(out), "--config", str(CONFIG / "paper_pd.yaml")]) == 0
    assert json.loads((out / METRICS_JSON).read_text()) == {LABELS["paper_pd"]: expected[LABELS["paper_pd"]]}
    assert capsys.readouterr().out == (out / METRICS_MD).read_text()
