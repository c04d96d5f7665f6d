"""`companion swarm [SCENARIO.yaml]`: fly a virtual swarm on this machine and report like `companion sim`.

Starts the SITL world and one `companion run` agent process per drone on loopback (each with
its own MAVSDK connection and Zenoh session), waits until every agent is airborne and alive on
the mesh, sends start, shows a live table, stops when the target is located or at the timeout,
lands everyone, then prints the simulator's summary for the observed trajectories.

Exit codes: 0 located with no collision (with an obstacle, or of two agents); 1 not located, a
collision, or the swarm could not be brought up; 2 a scenario it cannot use (the message names
file, key and problem).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import sys
from pathlib import Path
from typing import Any

from companion.errors import ConfigError
from companion.geo import PX4_DEFAULT_HOME, GeoOrigin
from companion.swarm.launcher import (
    COMPENSATED_RATE_HZ, DEFAULT_SCENARIO, PRINTED_LAW_RATE_HZ, LaunchError, Launcher, SwarmOptions, SwarmResult,
)
from companion.swarm.procs import ProcessSupervisor
from companion.swarm.px4 import DEFAULT_INSTANCES, PX4_DIR_ENV, PX4_INSTANCES_ENV, parse_instance_range
from companion.swarm.summary import summary_dict, write_plots
from companion.swarm.table import LiveDisplay


AGENT_LAND_GRACE_S = 25.0  # SIGTERM -> SIGKILL for an agent that is landing [s]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", nargs="?", type=Path, default=DEFAULT_SCENARIO,
                        help="scenario YAML (default: thesis test 1 as flown, "
                             "configs/scenarios/paper-test1-flight.yaml, six agents)")
    parser.add_argument("--agents", type=int, default=None, metavar="N",
                        help="number of agents (circle formations only; default: the scenario's)")
    parser.add_argument("--mocap-agents", type=int, default=0, metavar="K",
                        help="the first K agents take their pose from SITL's virtual OptiTrack "
                             "(NatNet) and forward it as vision; the rest use autopilot telemetry")
    parser.add_argument("--timeout", type=float, default=120.0, metavar="S",
                        help="mission time limit after start [s] (default 120)")
    parser.add_argument("--json", action="store_true",
                        help="print exactly one JSON object (the `companion sim` summary keys)")
    parser.add_argument("--plot", type=Path, default=None, metavar="FILE.png",
                        help="draw the observed trajectories and centroid (as `companion sim`)")
    parser.add_argument("--run-dir", type=Path, default=None, metavar="DIR",
                        help="where generated configs, logs and flight records go "
                             "(default: a new temporary directory)")
    parser.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help=f"agents' control rate [Hz] (default {COMPENSATED_RATE_HZ:.0f} for "
                             f"the compensated law, {PRINTED_LAW_RATE_HZ:.0f} for the law as "
                             "printed: see companion/swarm/launcher.py)")
    parser.add_argument("--px4", nargs="?", const="", default=None, metavar="DIR",
                        help="fly real PX4 SITL (SIH) instead of the stub: DIR is a PX4 SITL build "
                             f"folder with bin/px4 and etc/ (without DIR: ${PX4_DIR_ENV})")
    parser.add_argument("--px4-agents", type=int, default=None, metavar="K",
                        help="only the last K agents fly PX4, the others the stub, one swarm "
                             f"(implies --px4; default with --px4: every agent)")
    parser.add_argument("--px4-instances", default=None, metavar="LO-HI",
                        help="PX4 instance numbers it may take, the free ones lowest first "
                             f"(default ${PX4_INSTANCES_ENV}, else "
                             f"{DEFAULT_INSTANCES[0]}-{DEFAULT_INSTANCES[1]})")
    parser.add_argument("--origin", default=None, metavar="LAT,LON[,ALT]",
                        help="the swarm origin, world (0, 0), that PX4 homes are placed around "
                             "[deg, deg, m AMSL] (default PX4's home "
                             f"{PX4_DEFAULT_HOME[0]},{PX4_DEFAULT_HOME[1]},{PX4_DEFAULT_HOME[2]}; "
                             "a swarm with stub agents needs that one)")


def print_human(result: SwarmResult, summary: dict[str, Any]) -> None:
    sc = result.scenario
    m = result.metrics
    verdict = "LOCATED" if result.located else "NOT LOCATED"
    if result.located and result.notes.get("located_by") == "centroid settled":
        verdict += " (centroid settled; agents hover about their places)"
    if result.collision:
        verdict += ", COLLISION"
    if result.agent_collision:
        verdict += ", AGENT COLLISION"
    on_px4 = f" ({len(result.px4)} on PX4 SITL)" if result.px4 else ""
    dropped = summary["swarm"].get("dropped_out") or []
    counted = ""
    if dropped:  # the verdict is the others': say who they are and who is not in it
        k = sc.agents.count - len(dropped)
        counted = f", judged on the {k} that flew to the end ({', '.join(map(str, summary['swarm']['counted']))})"
    print(f"{sc.name}: {sc.agents.count} SITL agents{on_px4}, algorithm {sc.algorithm}: {verdict}{counted}")
    for d in dropped:
        print(f"  dropped out: agent {d['agent']}: {d['why']}")
    if result.wall_start_to_located_s is not None:
        print(f"  time to locate: {result.wall_start_to_located_s:.1f} s after start "
              f"({result.wall_launch_to_located_s:.1f} s after launch)")
    print(f"  final centroid error {m.final_centroid_error_m:.3f} m (eps {summary.get('eps_m', float('nan')):.3f} m), "
          f"residual speed {m.residual_speed_mps:.3f} m/s")
    print(f"  min obstacle distance {m.min_obstacle_distance_m:.3f} m, "
          f"min agent separation {m.min_agent_separation_m:.3f} m")
    pair = result.notes.get("closest_pair")
    if pair:
        print(f"  closest pair: agents {pair['agents'][0]} and {pair['agents'][1]}, "
              f"{pair['separation_m']:.3f} m apart at t={pair['t_s']:.1f} s "
              f"({pair['phases'][0] or '-'} / {pair['phases'][1] or '-'})")
    truth = result.notes.get("px4_truth")
    if truth:
        def metres(v):
            return "-" if v is None else f"{v:.3f} m"
        print(f"  PX4 ground truth (agents {', '.join(map(str, truth['agents']))}): min obstacle distance "
              f"{metres(truth['min_obstacle_distance_m'])}, min agent separation "
              f"{metres(truth['min_agent_separation_m'])}"
              f"{', COLLISION' if truth['collision'] or truth['agent_collision'] else ''}")
    for v in result.px4:
        print(f"  agent {v['agent']}: PX4 instance {v['instance']} (pid {v['pid']}, "
              f"exit {v['exit_code']}), log {v['log']}")
    print(f"  run directory (configs, logs, flight records): {result.run_dir}")


def px4_settings(args: argparse.Namespace, env: dict[str, str]) -> tuple[Path | None, tuple[int, int]]:
    """(PX4 build folder or None for the stub, instance range) from the flags and environment.

    `--px4 DIR` names the folder; a bare `--px4` (or `--px4-agents K` alone) takes it from
    COMPANION_PX4_DIR. The variable alone never switches PX4 on: the default stays the stub."""
    wants = args.px4 is not None or args.px4_agents is not None
    folder = args.px4 or (env.get(PX4_DIR_ENV, "") if wants else "")
    if wants and not folder:
        raise ValueError(f"--px4: give a PX4 SITL build folder (--px4 DIR) or set {PX4_DIR_ENV}")
    text = args.px4_instances or env.get(PX4_INSTANCES_ENV)
    instances = parse_instance_range(text) if text else DEFAULT_INSTANCES
    return (Path(folder) if folder else None), instances


def parse_origin(text: str | None) -> GeoOrigin:
    """"LAT,LON[,ALT]" -> GeoOrigin (ValueError naming the flag); None -> PX4's default home."""
    if text is None:
        return GeoOrigin()
    try:
        values = [float(v) for v in text.split(",")]
        if len(values) not in (2, 3):
            raise ValueError("give LAT,LON or LAT,LON,ALT")
        return GeoOrigin(*values)
    except ValueError as exc:
        raise ValueError(f"--origin {text!r}: {exc}") from None


def run(args: argparse.Namespace) -> int:
    try:
        px4_dir, instances = px4_settings(args, dict(os.environ))
        origin = parse_origin(args.origin)
    except ValueError as exc:
        print(f"companion swarm: {exc}", file=sys.stderr)
        return 2
    opts = SwarmOptions(
        scenario_path=args.scenario, agents=args.agents, mocap_agents=args.mocap_agents,
        timeout_s=args.timeout, run_dir=args.run_dir, rate_hz=args.rate,
        px4_dir=px4_dir, px4_agents=args.px4_agents, px4_instances=instances, origin=origin,
    )
    display = LiveDisplay(sys.stderr)
    # Agents land on SIGTERM before they exit: give them the time a landing takes.
    sup = ProcessSupervisor(grace_s=AGENT_LAND_GRACE_S)
    try:
        result = run_swarm(opts, sup, display)
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except LaunchError as exc:
        print(f"companion swarm: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("companion swarm: interrupted; every process it started has been stopped",
              file=sys.stderr)
        return 130
    finally:
        sup.kill_all_now()  # last resort if the event loop itself was torn down mid-way
    if result.metrics is None:
        print("companion swarm: no trajectory was observed", file=sys.stderr)
        return 1
    summary = summary_dict(result, result.eps_m)
    if args.plot is not None:
        summary["plots"] = write_plots(result, args.plot, result.eps_m)
    if args.json:
        print(json.dumps(summary, default=float))
    else:
        print_human(result, summary)
        for p in summary.get("plots", []):
            print(f"  plot: {p}")
    return result.exit_code


def run_swarm(opts: SwarmOptions, sup: ProcessSupervisor | None = None,
              display: LiveDisplay | None = None) -> SwarmResult:
    """Fly one virtual swarm to the end (also the tests' entry point).

    Raises ConfigError (bad scenario or drone config), LaunchError (could not bring the
    swarm up) or KeyboardInterrupt; every process it started is ended either way."""
    def observer_factory(**kw):
        from companion.swarm.mesh_observer import MeshObserver  # Zenoh only when flying

        return MeshObserver(**kw)

    sup = sup or ProcessSupervisor(grace_s=AGENT_LAND_GRACE_S)
    launcher = Launcher(opts, sup, display, observer_factory)

    async def main() -> SwarmResult:
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None
        interrupts = 0

        def on_interrupt() -> None:
            # The first Ctrl-C ends the flight: every agent lands, then everything stops. The
            # second ends every process at once. Installed here, not left to the disposition
            # this process inherited: a parent that ignores SIGINT (a shell's background job)
            # must not make Ctrl-C, or `kill -INT`, do nothing.
            nonlocal interrupts
            interrupts += 1
            if interrupts == 1:
                task.cancel()
            else:
                sup.kill_all_now()

        # SIGTERM to the launcher: land and clean up like Ctrl-C does.
        handled = []
        for sig, handler in ((signal.SIGTERM, task.cancel), (signal.SIGINT, on_interrupt)):
            try:
                loop.add_signal_handler(sig, handler)
                handled.append(sig)
            except (NotImplementedError, RuntimeError):  # not the main thread
                pass
        try:
            return await launcher.run()
        finally:
            for sig in handled:
                try:
                    loop.remove_signal_handler(sig)
                except (NotImplementedError, RuntimeError):
                    pass

    try:
        return asyncio.run(main())
    except asyncio.CancelledError:
        raise KeyboardInterrupt from None
    finally:
        sup.kill_all_now()
