"""Whether the installed packages are the working tree's: the benchmarks measure the installed ones.

A benchmark script runs from benchmarks/, so it imports hybrid_force_control and sim_node from
the venv, and the graph's nodes are the venv's executables. After an edit, without a reinstall,
a script would measure the code as it was and print its figures as the new code's; `make bench`
reinstalls first (the Makefile's stamp), a script run by hand does not. So each script's main()
calls check() and stops, naming the files, where the two differ.
"""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("hybrid_force_control", "sim_node")
SHOWN = 5  # files named in the message at most


def differences(root: Path = ROOT) -> list[str]:
    """Source files of the tree at root (root/<package>/**.py) that the installed packages lack
    or hold with other contents, relative to root; [] where they are imported from root itself."""
    out = []
    for name in PACKAGES:
        source = root / name
        installed = Path(importlib.import_module(name).__file__).resolve().parent
        if installed == source.resolve():
            continue
        for path in sorted(source.rglob("*.py")):
            copy = installed / path.relative_to(source)
            if not copy.is_file() or copy.read_bytes() != path.read_bytes():
                out.append(str(path.relative_to(root)))
    return out


def check(root: Path = ROOT) -> None:
    """Exit with status 2 and a message naming the files if the installed packages are not root's."""
    stale = differences(root)
    if stale:
        more = f" and {len(stale) - SHOWN} more" if len(stale) > SHOWN else ""
        print(f"{Path(sys.argv[0]).name}: the installed package differs from the working tree in {', '.join(stale[:SHOWN])}{more}; "
              "the benchmarks run the installed one: install the tree first (make .venv/.installed)", file=sys.stderr)
        sys.exit(2)
