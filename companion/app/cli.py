"""``companion run --config DRONE.yaml``: the flight agent of one drone.

Loads and validates the drone config and the scenario it names before anything else: a bad
file prints one line ``FILE: KEY: PROBLEM`` on stderr and exits 2 without touching the
autopilot. Journal lines go to stdout (systemd's journal when run as companion@.service).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", "-c", required=True, metavar="DRONE.yaml",
                        help="this drone's config (see configs/drones/ and companion/config.py)")
    parser.add_argument("--check", action="store_true",
                        help="validate the config and its scenario, print a summary, exit (0 ok, 2 bad)")
    parser.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"))


def _setup_logging(level: str) -> None:
    handler = logging.StreamHandler(sys.stdout)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level)


def run(args: argparse.Namespace) -> int:
    from companion.config import check_against_scenario, load_drone_config
    from companion.errors import ConfigError

    try:
        cfg = load_drone_config(args.config)
        from companion.scenario import load_scenario

        scenario = load_scenario(cfg.scenario_path)
        check_against_scenario(cfg, scenario)
        scenario.control_params(agent=cfg.slot)  # the control core accepts these parameters
    except ConfigError as e:
        print(f"companion run: {e}", file=sys.stderr)
        return 2
    if args.check:
        print(f"{cfg.path}: ok: agent {cfg.agent_id} ({cfg.name}) slot {cfg.slot} of {scenario.name}, "
              f"autopilot {cfg.autopilot_url}, pose {cfg.pose_source}")
        margins = scenario.delay_margins(period_s=cfg.period_s)
        for line in margins.lines():
            print(f"  {line}")
        if cfg.latency_s is not None:
            print(f"  configured latency flight.latency_s {cfg.latency_s:g} s: within the margin")
        return 0
    _setup_logging(args.log_level)
    from companion.app.main import run_agent
    from companion.priority import AGENT_NICE, take_priority

    # Before MAVSDK, Zenoh or the watchdog start their threads: they inherit it.
    take_priority(AGENT_NICE, "agent", logging.getLogger("companion.app").info)

    return asyncio.run(run_agent(cfg, scenario))
