"""The ``companion`` command: one entry point, one module per sub-command.

Each sub-command lives in its own module, which exposes
``add_arguments(parser: argparse.ArgumentParser) -> None`` and
``run(args: argparse.Namespace) -> int`` (the process exit code).
Modules are imported only when their sub-command is chosen, so that
``companion sim`` does not pay for MAVSDK and Zenoh start-up.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("companion.sim.cli", "simulate a scenario offline (Monte Carlo, metrics, plots)"),
    "sweep": ("companion.sim.sweep", "run a scenario over a grid of parameter values (one Monte "
                                     "Carlo run per point)"),
    "run": ("companion.app.cli", "run the flight agent of one drone"),
    "swarm": ("companion.swarm.cli", "fly a virtual swarm: SITL world + one agent process per drone"),
    "mission": ("companion.mesh.mission_cli", "send start / stop / land to a running swarm"),
    "records": ("companion.app.records_cli", "repair flight records a killed agent left unfinished"),
    "bench": ("companion.bench.cli", "run the benchmark suite"),
}


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="companion",
        description="Flight stack for drone swarms that locate a signal source.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        if name == chosen:
            module = importlib.import_module(module_name)
            module.add_arguments(sp)
            sp.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    return int(args._module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
