"""Regenerate the README's generated blocks, or check that they are up to date (--check).

A block is
    <!-- generated: hfc ARGS -->
    ...output of `hfc ARGS`...
    <!-- end generated -->
and is replaced by what `hfc ARGS` prints now, so every table in the README comes from the code.
"""
from __future__ import annotations

import argparse
import re
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"
BLOCK = re.compile(r"(<!-- generated: hfc (?P<args>[^\n]*?) -->\n)(?P<body>.*?)(<!-- end generated -->)", re.S)


def render(text: str, out_dir: Path | None = None) -> str:
    """text with every generated block's body replaced by its command's current output.

    out_dir, if given, replaces the value of every `--out` so that a check writes no files
    into the repository.
    """
    def run(match: re.Match) -> str:
        args = shlex.split(match["args"])
        if out_dir is not None and "--out" in args:
            args[args.index("--out") + 1] = str(out_dir)
        out = subprocess.run([sys.executable, "-W", "ignore", "-m", "hybrid_force_control.cli", *args],
                             cwd=README.parent, capture_output=True, text=True, check=True)
        return match.group(1) + out.stdout + match.group(4)

    return BLOCK.sub(run, text)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if README.md differs from what the code prints")
    args = parser.parse_args()
    text = README.read_text()
    if args.check:
        with tempfile.TemporaryDirectory() as tmp:
            new = render(text, Path(tmp))
        if new != text:
            print("README.md is out of date: run `python tools/update_readme.py`", file=sys.stderr)
            return 1
        return 0
    README.write_text(render(text))
    return 0


if __name__ == "__main__":
    sys.exit(main())
