"""``sitl``: run virtual PX4-like vehicles, or inject a fault into a running ``sitl``.

    sitl --vehicles 4                       # 4 vehicles, MAVLink to 127.0.0.1:14540..14543
    sitl --scenario configs/scenarios/paper-test1.yaml --natnet
    sitl --vehicles-file my-swarm.yaml --base-port 24540 --control-port 0
    sitl --vehicles 1 --px4-like            # PX4's pace, heartbeats, ACK routing, EKF-like noise
    sitl fault --control-port P --vehicle 1 drop_link --duration-s 3
    sitl fault --control-port P status

The first line on stdout is one JSON object ``{"event": "ready", ...}`` (see
``World.ready_event``); a table for humans follows. Runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import signal
import sys
from dataclasses import replace

from companion.errors import ConfigError
from companion.priority import STUB_NICE, take_priority

from .dynamics import MODELS, DynamicsSpec
from .faults import KINDS, FaultError, send_fault
from .layout import file_layout, row_layout, scenario_layout
from .params import ParamTable
from .profile import PX4_LIKE, PX4_SPOOL_UP_S, AutopilotProfile
from .world import NatNetOptions, World, WorldOptions

__all__ = ["main", "build_parser"]

GCS_PORT = 14550   # PX4 SITL's GCS link sends every vehicle here (etc/init.d-posix/px4-rc.mavlink)


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"--param wants NAME=VALUE, got {text!r}")
    try:
        ParamTable().definition(name)
        return name, float(value)
    except KeyError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    except ValueError:
        raise argparse.ArgumentTypeError(f"--param {name}: {value!r} is not a number") from None


def _vehicle(text: str) -> int | str:
    if text == "all":
        return text
    try:
        i = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--vehicle wants a 0-based index or 'all', got {text!r}") from None
    if i < 0:
        raise argparse.ArgumentTypeError(f"--vehicle index must be >= 0, got {i}")
    return i


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sitl", description="Virtual PX4-like vehicles over MAVLink 2 "
                                "(and a virtual OptiTrack) for MAVSDK, QGroundControl and MAVProxy.")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--vehicles", type=int, metavar="N", help="N vehicles in a row along world y (default 1)")
    src.add_argument("--scenario", metavar="FILE", help="start positions, dynamics, obstacles, target of a scenario")
    src.add_argument("--vehicles-file", metavar="FILE", help="YAML with per-vehicle start, dynamics, params")
    p.add_argument("--spacing", type=float, default=1.0, help="row spacing for --vehicles [m] (default 1.0)")
    p.add_argument("--base-port", type=int, default=14540,
                   help="vehicle i sends MAVLink to 127.0.0.1:BASE+i (default 14540, as PX4 SITL)")
    p.add_argument("--bind-port-base", type=int, default=0,
                   help="vehicle i's own socket binds BASE+i (default: any free port; PX4 uses 14580+i)")
    p.add_argument("--gcs-port", type=int, default=GCS_PORT,
                   help=f"also send every vehicle's MAVLink to 127.0.0.1:PORT, PX4 SITL's GCS link (default "
                        f"{GCS_PORT}, as PX4: QGroundControl and MAVProxy listen there and tell vehicles "
                        "apart by system id; 0: no GCS link)")
    p.add_argument("--control-port", type=int, default=0, help="fault-injection UDP port (default: any free)")
    p.add_argument("--physics-hz", type=float, default=100.0, help="fixed physics rate [Hz] (default 100)")
    g = p.add_argument_group("dynamics (for every vehicle; given here they override a scenario's dynamics; "
                             "a vehicles file overrides them per vehicle)")
    g.add_argument("--dynamics", choices=sorted(MODELS), default=None, help="model (default first_order)")
    g.add_argument("--lag-s", type=float, default=None, help="first_order time constant [s] (default 0.15)")
    g.add_argument("--delay-s", type=float, default=None,
                   help="command delay [s]: a velocity command takes effect this late (default 0)")
    g.add_argument("--sense-delay-s", type=float, default=None,
                   help="sensing delay [s]: reported position and velocity (telemetry, mocap) are this old "
                        "(default 0)")
    g.add_argument("--accel-limit", type=float, default=None, help="|acceleration| limit [m/s^2]")
    g.add_argument("--noise-std", type=float, default=0.0, help="reported position noise [m]")
    g.add_argument("--seed", type=int, default=None, help="noise seed")
    a = p.add_argument_group("autopilot")
    a.add_argument("--param", type=_param, action="append", default=[], metavar="NAME=VALUE",
                   help="set a PX4 parameter on every vehicle (repeatable), e.g. COM_OF_LOSS_T=0.5")
    a.add_argument("--position-source", choices=("gps", "vision", "both"), default="gps",
                   help="gps: position always valid; vision: only from VISION_POSITION_ESTIMATE/ODOMETRY "
                        "(EKF2_EV_CTRL=1, EKF2_GPS_CTRL=0); both: vision when fresh, else GPS")
    a.add_argument("--vision-vehicles", type=_index_list, default=(), metavar="I,J,...",
                   help="these vehicles (0-based) use vision only, whatever --position-source says "
                        "(the virtual drones of a mixed swarm that fly on the virtual OptiTrack)")
    x = p.add_argument_group("closer to a real PX4 SIH (sitl/profile.py; the defaults are fast and exact; "
                             "a vehicles file's 'autopilot:' keys override these per vehicle)")
    x.add_argument("--px4-like", action="store_true",
                   help="all of the below at once, with the noise measured on PX4 v1.16 SIH "
                        f"(height {PX4_LIKE.gps_height_noise_m:g} m, horizontal {PX4_LIKE.ekf_position_noise_m:g} m, "
                        f"velocity {PX4_LIKE.ekf_velocity_noise_mps:g} m/s)")
    x.add_argument("--px4-timings", action="store_true",
                   help=f"PX4's pace: {PX4_SPOOL_UP_S:g} s spool-up (after arming and the takeoff command), takeoff speed ramp (MPC_TKO_RAMP_T) and "
                        "done within NAV_MC_ALT_RAD, SIH's slow answer to offboard velocity setpoints, "
                        "landing crawl (MPC_LAND_ALT3, MPC_LAND_CRWL), land detector delay, "
                        "the mode from before the landing after an auto-disarm")
    x.add_argument("--no-heartbeat-on-change", action="store_true",
                   help="no extra heartbeat on a mode or arming change (PX4: the next 1 Hz one shows it)")
    x.add_argument("--acks-to-sender", action="store_true",
                   help="COMMAND_ACK only to the address the command came from, not the GCS link too")
    x.add_argument("--gps-height-noise", type=_metres, default=None, metavar="M",
                   help="EKF-like height error (std [m], wanders over seconds): the ground and home are not at z = 0")
    x.add_argument("--ekf-position-noise", type=_metres, default=None, metavar="M",
                   help="EKF-like horizontal position error (std [m], wanders over seconds)")
    x.add_argument("--ekf-velocity-noise", type=float, default=None, metavar="M/S",
                   help="EKF-like horizontal velocity error (std [m/s], wanders over seconds); PX4 flies "
                        "its velocity estimate, so a velocity setpoint drifts the vehicle by it")
    x.add_argument("--px4-streams", action="store_true",
                   help="PX4's extra API-link streams (HIGHRES_IMU, ODOMETRY, ATTITUDE_QUATERNION, ...)")
    n = p.add_argument_group("virtual OptiTrack (NatNet 4.1)")
    n.add_argument("--natnet", action="store_true", help="stream vehicles, obstacles and target as rigid bodies")
    n.add_argument("--natnet-command-port", type=int, default=1510)
    n.add_argument("--natnet-data-port", type=int, default=1511)
    n.add_argument("--natnet-unicast", action="store_true",
                   help="send frames to clients of the command port instead of multicast 239.255.42.99")
    n.add_argument("--natnet-rate-hz", type=float, default=120.0)
    return p


def build_fault_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sitl fault", description="Inject a fault into a running sitl.")
    p.add_argument("--control-port", type=int, required=True, help="control_port from sitl's ready line")
    p.add_argument("--vehicle", type=_vehicle, default="all", help="0-based vehicle index, or 'all' (default)")
    p.add_argument("kind", choices=KINDS)
    p.add_argument("--duration-s", type=float, default=None, help="clear the fault after this long [s]")
    p.add_argument("--delay-s", type=float, default=None, help="delay_link: one-way delay [s]")
    p.add_argument("--mode", choices=("untracked", "absent"), default=None, help="stop_mocap: how the body stops")
    return p


def _fault_main(argv: list[str]) -> int:
    args = build_fault_parser().parse_args(argv)
    vehicle = args.vehicle
    kw = {k: v for k, v in (("duration_s", args.duration_s), ("delay_s", args.delay_s), ("mode", args.mode))
          if v is not None}
    try:
        reply = send_fault(args.control_port, vehicle, args.kind, **kw)
    except FaultError as e:
        print(f"sitl fault: {e}", file=sys.stderr)
        return 1
    print(json.dumps(reply))
    return 0


VISION_ONLY = {"EKF2_EV_CTRL": 1, "EKF2_GPS_CTRL": 0, "EKF2_HGT_REF": 3}


def _metres(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"wants a length in metres, got {text!r}") from None
    if not (v >= 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"wants a finite length >= 0 [m], got {text!r}")
    return v


def _autopilot(args) -> AutopilotProfile:
    """The profile of every vehicle from the command line (see sitl.profile)."""
    ap = PX4_LIKE if args.px4_like else AutopilotProfile()
    changes = {}
    if args.px4_timings:
        changes["timings"] = "px4"
    if args.no_heartbeat_on_change:
        changes["heartbeat_on_change"] = False
    if args.acks_to_sender:
        changes["acks_to_sender"] = True
    if args.gps_height_noise is not None:
        changes["gps_height_noise_m"] = args.gps_height_noise
    if args.ekf_position_noise is not None:
        changes["ekf_position_noise_m"] = args.ekf_position_noise
    if args.ekf_velocity_noise is not None:
        changes["ekf_velocity_noise_mps"] = args.ekf_velocity_noise
    if args.px4_streams:
        changes["streams"] = "px4"
    return replace(ap, **changes)


def _index_list(text: str) -> tuple[int, ...]:
    try:
        out = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"--vision-vehicles wants 0-based indices like 0,2; got {text!r}") from None
    if any(i < 0 for i in out):
        raise argparse.ArgumentTypeError(f"--vision-vehicles indices must be >= 0, got {text!r}")
    return out


def _layout(args):
    params = dict(args.param)
    if args.position_source == "vision":
        params.update(VISION_ONLY)
    elif args.position_source == "both":
        params.update(EKF2_EV_CTRL=1)
    given = {k: v for k, v in (("model", args.dynamics), ("lag_s", args.lag_s), ("delay_s", args.delay_s),
                                ("sense_delay_s", args.sense_delay_s)) if v is not None}
    if "lag_s" in given and "model" not in given:
        given["model"] = "first_order"   # a lag means the first-order model
    dyn = DynamicsSpec(**{**given, "accel_limit": args.accel_limit, "noise_std": args.noise_std, "seed": args.seed})
    ap = _autopilot(args)
    if args.scenario:
        layout = scenario_layout(args.scenario, dyn, params, override=frozenset(given), autopilot=ap)
    elif args.vehicles_file:
        layout = file_layout(args.vehicles_file, dyn, params, autopilot=ap)
    else:
        layout = row_layout(args.vehicles or 1, args.spacing, dyn, params, autopilot=ap)
    for i in args.vision_vehicles:
        if i >= len(layout.vehicles):
            raise ValueError(f"--vision-vehicles: vehicle {i} does not exist ({len(layout.vehicles)} vehicles, 0-based)")
    vehicles = tuple(replace(v, params={**v.params, **VISION_ONLY}) if v.index in args.vision_vehicles else v
                     for v in layout.vehicles)
    return replace(layout, vehicles=vehicles)


async def _serve(world: World) -> None:
    await world.start()
    print(json.dumps(world.ready_event()), flush=True)
    print(world.endpoint_table(), flush=True)
    loop = asyncio.get_running_loop()
    runner = asyncio.create_task(world.run(), name="physics")
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, runner.cancel)
    try:
        await runner
    except asyncio.CancelledError:
        pass
    finally:
        await world.stop()


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "fault":
        return _fault_main(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        layout = _layout(args)
    except ConfigError as e:
        print(f"sitl: {e}", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"sitl: {e}", file=sys.stderr)
        return 2
    natnet = NatNetOptions(args.natnet_command_port, args.natnet_data_port, not args.natnet_unicast,
                           args.natnet_rate_hz) if args.natnet else None
    world = World(layout, WorldOptions(base_port=args.base_port, physics_hz=args.physics_hz,
                                       control_port=args.control_port, natnet=natnet,
                                       bind_port_base=args.bind_port_base, gcs_port=args.gcs_port))
    # The world's clock drives every vehicle's telemetry, heartbeats and acknowledgements:
    # it takes priority over ordinary work before any thread exists (stderr: stdout's first
    # line is the ready line).
    take_priority(STUB_NICE, "sitl", lambda text: print(text, file=sys.stderr, flush=True))
    try:
        asyncio.run(_serve(world))
    except OSError as e:
        print(f"sitl: cannot open a socket: {e} (is another sitl using these ports?)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
