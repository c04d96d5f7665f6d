"""`companion records repair|merge`: flight records as any MCAP reader and Foxglove want them.

``repair PATH...``: a record whose agent was killed has no summary or footer; it is rewritten
with every complete message (companion.app.records.repair_record). One line per file. Exit 0
when every file is complete or repaired, 1 when one is unreadable.

``merge PATH... -o swarm.mcap``: every agent's record in one file on one time axis, the poses
and journals on shared topics and the scenario's obstacles and target as a scene
(companion.app.records.merge_records); the scenario is the one the records name, or
``--scenario``.

PATH: record files, or directories searched for ``*.mcap`` (a swarm's run directory). Exit 2
when a PATH does not exist or the scenario cannot be read.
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
    mer = sub.add_parser("merge", help="one record of the whole swarm, on one time axis (Foxglove's 3D panel)")
    mer.add_argument("paths", nargs="+", type=Path, metavar="PATH",
                     help="flight records (.mcap) or directories of them (a run directory)")
    mer.add_argument("-o", "--output", type=Path, required=True, metavar="OUT.mcap")
    mer.add_argument("--scenario", type=Path, default=None, metavar="FILE.yaml",
                     help="draw this scenario's obstacles and target (default: the one the records name)")


def run(args: argparse.Namespace) -> int:
    from companion.app.records import UNREADABLE, records_in, repair_record

    missing = [p for p in args.paths if not p.exists()]
    if missing:
        for p in missing:
            print(f"{p}: no such file or directory", file=sys.stderr)
        return 2
    if args.action == "merge":
        return _merge(args)
    worst = 0
    for path in records_in(args.paths):
        outcome = repair_record(path)
        print(outcome.describe())
        if outcome.state == UNREADABLE:
            worst = 1
    return worst


def _merge(args: argparse.Namespace) -> int:
    from companion.app.records import merge_records, record_metadata, records_in
    from companion.errors import ConfigError
    from companion.scenario import load_scenario

    out = args.output.resolve()
    paths = [p for p in records_in(args.paths) if p.resolve() != out]
    if not paths:
        print(f"{', '.join(map(str, args.paths))}: no flight records (*.mcap)", file=sys.stderr)
        return 2
    scenario_path = args.scenario
    if scenario_path is None:
        named = record_metadata(paths[0]).get("companion", {}).get("scenario")
        scenario_path = Path(named) if named and Path(named).is_file() else None
    scenario = None
    if scenario_path is not None:
        try:
            scenario = load_scenario(scenario_path)
        except ConfigError as e:
            print(str(e), file=sys.stderr)
            return 2
    n = merge_records(paths, args.output, scenario)
    print(f"{args.output}: {n} messages from {len(paths)} records"
          + (f", scene of {scenario.name}" if scenario is not None else ", no scene (no scenario found)"))
    return 0
