"""The README's tables are what the code prints now, and its quickstart is the two make targets."""
import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_tables_are_generated_by_the_current_code(tmp_path):
    """Every `<!-- generated: hfc ... -->` block equals that command's output today (figures go to tmp_path)."""
    spec = importlib.util.spec_from_file_location("update_readme", ROOT / "tools" / "update_readme.py")
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    text = (ROOT / "README.md").read_text()
    assert tool.BLOCK.search(text), "no generated block found"
    assert tool.render(text, tmp_path) == text, "README.md is out of date: run .venv/bin/python tools/update_readme.py"


def test_quickstart_is_make_run_and_make_test():
    """The README's quickstart names exactly the two commands, and CI calls the test one."""
    text = (ROOT / "README.md").read_text()
    assert "make run" in text and "make test" in text
    assert "make test" in (ROOT / ".ci" / "run").read_text()
