"""`hfc bag-recover BAG [--out DIR]`: a finalized copy of a bag whose recording was cut off.

    python -m hybrid_force_control.bagtools bag-recover bags/run1            # -> bags/run1_recovered
    python -m hybrid_force_control.bagtools bag-recover bags/run1 --out bags/run1_fixed
"""
from __future__ import annotations

import argparse
import sys
from typing import Sequence

from hybrid_force_control.bag import BagError, BagReader, recover


def cmd_bag_recover(args: argparse.Namespace) -> int:
    """Recover args.bag into args.out; print the messages kept per topic.

    0 on success; 2 when the bag cannot be recovered (not a bag, nothing complete in it, or --out
    exists already), the status every hfc subcommand gives input it refuses.
    """
    try:
        out = recover(args.bag, args.out)
        with BagReader(out) as reader:
            topics = reader.topics()
            custom = reader.metadata.get("custom_data") or {}
    except BagError as exc:
        print(f"hfc bag-recover: {exc}", file=sys.stderr)
        return 2
    total = sum(t.message_count for t in topics)
    print(
        f"recovered {total} messages on {len(topics)} topics into {out} "
        f"(read {custom.get('recovered_bytes', '?')} of {custom.get('original_bytes', '?')} bytes of {custom.get('recovered_from', args.bag)})"
    )
    for t in topics:
        print(f"  {t.name}: {t.message_count}")
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add `bag-recover` to an argparse subparsers object (cli.build_parser's)."""
    p = subparsers.add_parser(
        "bag-recover",
        help="rewrite a bag whose recording was cut off (e.g. a killed recorder) into a finalized bag, keeping every complete chunk",
    )
    p.add_argument("bag", metavar="BAG", help="bag directory (or its .mcap file) to recover")
    p.add_argument("--out", metavar="DIR", help="new bag directory (default: BAG_recovered; must not exist)")
    p.set_defaults(func=cmd_bag_recover)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hybrid_force_control.bagtools", description=__doc__.splitlines()[0])
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
