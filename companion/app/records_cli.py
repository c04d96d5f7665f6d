"""`companion records repair PATH...`: make flight records readable by the standard MCAP reader.

A record whose agent was killed has no summary or footer; ``repair`` rewrites it with every
complete message (companion.app.records.repair_record). PATH: record files, or directories
searched for ``*.mcap``. One line per file. Exit 0 when every file is complete or repaired,
1 when one is unreadable, 2 when a PATH does not exist.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    rep = sub.add_parser("repair", help="rewrite records their writer never finished (killed agents)")
    rep.add_argument("paths", nargs="+", type=Path, metavar="PATH",
                     help="a flight record (.mcap) or a directory of them (a run directory)")


def run(args: argparse.Namespace) -> int:
    from companion.app.records import UNREADABLE, records_in, repair_record

    missing = [p for p in args.paths if not p.exists()]
    if missing:
        for p in missing:
            print(f"{p}: no such file or directory", file=sys.stderr)
        return 2
    worst = 0
    for path in records_in(args.paths):
        outcome = repair_record(path)
        print(outcome.describe())
        if outcome.state == UNREADABLE:
            worst = 1
    return worst
