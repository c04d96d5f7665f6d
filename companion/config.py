"""The drone config: one YAML file per drone, validated completely at load.

``load_drone_config(path)`` returns a frozen :class:`DroneConfig` or raises
:class:`companion.errors.ConfigError` naming the file, the dotted key and the problem. The
agent loads it before it opens any socket or touches the autopilot, so a typo never arms a
vehicle. Unknown keys are errors too (a misspelt failsafe timing must not silently fall back
to a default).

Units: metres, seconds, hertz. Frames: world frame of the thesis (x, y horizontal, z up).
Relative paths (scenario, records directory) are resolved against the config file's folder.

Example (a virtual drone against the SITL stub)::

    agent: {id: 4, name: V4, slot: 2}
    swarm: {name: lab, members: [1, 2, 4, 5]}
    scenario: ../scenarios/lab-0.yaml
    autopilot: {url: "udpin://127.0.0.1:14542", system_id: 3}
    pose: {source: autopilot, origin: {lat_deg: 47.397742, lon_deg: 8.545594}}
    mesh: {listen: ["tcp/127.0.0.1:7451"], connect: ["tcp/127.0.0.1:7448"]}
    flight: {altitude_m: 1.0}

``pose.origin`` is the swarm's world origin as a latitude and longitude, the same for every
member. With ``pose.source: autopilot`` it is required: each vehicle's local NED has its own
origin (where its EKF started), and the agent places it in the world by that origin's offset
from this one (companion.geo); a local NED is never taken to be the world as it
stands. The SITL stub's world origin is its georeference (sitl.telemetry.GeoRef). With
``pose.source: mocap`` the mocap frame is the world, and ``pose.origin`` is checked but unused.

``flight.hold_lead_m`` (0 switches it off): how far the horizontal track that
goes out beside each velocity setpoint may lead the vehicle (companion.flight.setpoint); it is
what holds a PX4 vehicle still on an estimate whose velocity is off.
"""

from __future__ import annotations

import dataclasses

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from companion.errors import ConfigError
from companion.flight.setpoint import HOLD_LEAD_M
from companion.geo import LatLon
from companion.limits import LIMITS, YamlTooBig, load_yaml, read_text, short

# every duration a config gives (failsafe, start, mission) is at most this [s]
_MAX_WAIT_S = LIMITS["timeout_s"].value

PoseSource = Literal["mocap", "autopilot"]
SigtermAction = Literal["land", "hold"]

_AUTOPILOT_URL = re.compile(r"^(serial://[^:]+(:\d+)?|udpin://[0-9.]+:\d+|udpout://[0-9.]+:\d+|tcpout://[0-9.]+:\d+|tcpin://[0-9.]+:\d+)$")
_ZENOH_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/[^\s]+:\d+$")


@dataclass(frozen=True)
class MocapSettings:
    """OptiTrack NatNet settings (pose.mocap).

    ``rigid_body_name`` or ``rigid_body_id`` selects this drone's body (name wins when both).
    ``up_axis``: Motive's up axis ("y" by default in Motive, "z" if the room is set Z-up).
    ``multicast_group`` None means unicast (the client asks the server to send to it).
    """

    server_address: str = "127.0.0.1"
    local_address: str = "127.0.0.1"
    multicast_group: str | None = "239.255.42.99"
    command_port: int = 1510
    data_port: int = 1511
    rigid_body_name: str | None = None
    rigid_body_id: int | None = None
    up_axis: Literal["y", "z"] = "y"
    forward_to_autopilot: bool = True  # send poses as vision estimates (physical drones)


@dataclass(frozen=True)
class MeshSettings:
    """Zenoh peer session (mesh.*): explicit endpoints, scouting off unless asked for."""

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = False
    ttl_s: float = 1.0          # a neighbour's state older than this is dropped
    lease_s: float = 3.0        # Zenoh link lease: how long a dead peer's liveliness lingers
    # A neighbour whose position sample is older than this (on our clock) is left out of the
    # control law and counted: its prediction to now would be a guess. At most ttl_s.
    neighbour_max_age_s: float = 0.5


@dataclass(frozen=True)
class FailsafeSettings:
    """Failsafe timings [s] (failsafe.*). See companion.app.failsafe for what each does."""

    pose_stale_hold_s: float = 0.5      # no fresh pose this long -> hold (zero velocity)
    pose_stale_land_s: float = 3.0      # ... this long -> land
    link_lost_s: float = 1.5            # autopilot silent this long -> stop commanding
    neighbours_lost_hold_s: float = 3.0  # no neighbour this long (when the swarm has peers) -> hold
    # A swarm of one holds: its gradient would rest on its own samples alone, which an
    # estimator's noise spreads into a "gradient" that is not the signal's. False lets a lone
    # agent fly the rest of the law (formation centre, avoidance), as the failsafe tests do.
    hold_when_alone: bool = True
    watchdog_periods: float = 3.0       # control loop silent this many periods -> zero velocity
    stall_resume_s: float = 1.0         # a stall shorter than this resumes flying; longer -> land
    on_sigterm: SigtermAction = "land"
    land_timeout_s: float = 30.0        # how long to wait for touchdown (PX4: LAND to disarmed 8-14 s)


@dataclass(frozen=True)
class StartSettings:
    """Start barrier (start.*): wait until these members are alive, then for `start`."""

    barrier_timeout_s: float = 60.0
    wait_for_command: bool = True   # False: start as soon as the barrier passes
    takeoff_timeout_s: float = 30.0
    connect_timeout_s: float = 30.0


@dataclass(frozen=True)
class DroneConfig:
    """A validated drone config. ``path`` is the file it came from."""

    path: Path
    agent_id: int
    name: str
    slot: int
    swarm_name: str
    members: tuple[int, ...]          # expected agent ids, self included
    scenario_path: Path
    autopilot_url: str
    system_id: int
    pose_source: PoseSource
    mocap: MocapSettings | None
    obstacles_from_mocap: tuple[str, ...]
    mesh: MeshSettings
    altitude_m: float
    rate_hz: float
    latency_s: float | None           # expected pose-to-actuation latency [s] (checked before flight)
    failsafe: FailsafeSettings
    start: StartSettings
    records_dir: Path | None          # None: no flight record
    mission_timeout_s: float | None = None  # land after this long in offboard (None: never)
    hold_lead_m: float = HOLD_LEAD_M        # the horizontal track's longest lead [m] (0: velocity only)
    world_origin: LatLon | None = None     # pose.origin (required with pose.source autopilot)
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def peers(self) -> tuple[int, ...]:
        return tuple(m for m in self.members if m != self.agent_id)


# ----------------------------------------------------------------------------------------------
# Validation helpers: every reader names the dotted key it checks.


class _Reader:
    def __init__(self, file: str, data: dict[str, Any], prefix: str = "") -> None:
        self.file = file
        self.data = data
        self.prefix = prefix
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}{name}"

    def fail(self, name: str, problem: str) -> ConfigError:
        return ConfigError(self.file, self.key(name), problem)

    def has(self, name: str) -> bool:
        return name in self.data and self.data[name] is not None

    def raw(self, name: str, default: Any = None, required: bool = False) -> Any:
        self.used.add(name)
        if name not in self.data or self.data[name] is None:
            if required:
                raise self.fail(name, "missing (required)")
            return default
        return self.data[name]

    def section(self, name: str, required: bool = False) -> "_Reader":
        value = self.raw(name, {}, required)
        if not isinstance(value, dict):
            raise self.fail(name, f"must be a mapping, got {type(value).__name__}")
        for k in value:  # a list or a number as a key is no key of ours (and is never str()-ed)
            if not isinstance(k, str):
                raise self.fail(name, f"keys must be names, got {short(k)}")
        return _Reader(self.file, value, f"{self.key(name)}.")

    def integer(self, name: str, default: int | None = None, *, lo: int | None = None,
                hi: int | None = None, required: bool = False) -> int | None:
        value = self.raw(name, default, required)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(name, f"must be an integer, got {short(value)}")
        if lo is not None and value < lo or hi is not None and value > hi:
            raise self.fail(name, f"must be in [{lo}, {hi}], got {value}")
        return value

    def number(self, name: str, default: float | None = None, *, lo: float | None = None,
               hi: float | None = None, positive: bool = False, required: bool = False) -> float | None:
        value = self.raw(name, default, required)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(name, f"must be a number, got {short(value)}")
        try:
            value = float(value)
        except OverflowError:  # an integer literal of hundreds of digits
            raise self.fail(name, "must be finite, got an integer too large for a number") from None
        if not math.isfinite(value):
            raise self.fail(name, f"must be finite, got {value}")
        if positive and value <= 0:
            raise self.fail(name, f"must be > 0, got {value}")
        if lo is not None and value < lo or hi is not None and value > hi:
            if lo is None:
                raise self.fail(name, f"must be <= {hi:g}, got {value:g}")
            raise self.fail(name, f"must be in [{lo}, {hi}], got {value}")
        return value

    def boolean(self, name: str, default: bool) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise self.fail(name, f"must be true or false, got {short(value)}")
        return value

    def string(self, name: str, default: str | None = None, *, choices: tuple[str, ...] | None = None,
               pattern: re.Pattern[str] | None = None, hint: str = "", required: bool = False) -> str | None:
        value = self.raw(name, default, required)
        if value is None:
            return None
        if not isinstance(value, str) or not value.strip():
            raise self.fail(name, f"must be a non-empty string, got {short(value)}")
        if len(value) > LIMITS["text_chars"].value:
            raise self.fail(name, f"{len(value)} characters, more than {LIMITS['text_chars'].text()}")
        if choices is not None and value not in choices:
            raise self.fail(name, f"must be one of {', '.join(choices)}, got {value!r}")
        if pattern is not None and not pattern.match(value):
            raise self.fail(name, f"{short(value)} is not valid{': ' + hint if hint else ''}")
        return value

    def string_list(self, name: str, *, pattern: re.Pattern[str] | None = None, hint: str = "") -> tuple[str, ...]:
        value = self.raw(name, [])
        if isinstance(value, str):
            value = [value]
        if not isinstance(value, list):
            raise self.fail(name, f"must be a list of strings, got {short(value)}")
        if len(value) > LIMITS["list_items"].value:
            raise self.fail(name, f"{len(value)} entries, more than {LIMITS['list_items'].text()}")
        for i, item in enumerate(value):
            if not isinstance(item, str) or (pattern is not None and not pattern.match(item)):
                raise ConfigError(self.file, f"{self.key(name)}[{i}]",
                                  f"{short(item)} is not valid{': ' + hint if hint else ''}")
        return tuple(value)

    def finish(self) -> None:
        """Reject keys nobody read: a typo must not fall back to a default silently."""
        unknown = sorted(k if isinstance(k, str) else short(k) for k in set(self.data) - self.used)
        if unknown:
            raise self.fail(unknown[0], "unknown key (check its spelling against companion/config.py)")


_IPV4 = re.compile(r"^\d{1,3}(\.\d{1,3}){3}$")


def _multicast_group(m: _Reader) -> str | None:
    """pose.mocap.multicast_group: an IPv4 group, or an explicit null for unicast."""
    if "multicast_group" in m.data and m.data["multicast_group"] is None:
        m.used.add("multicast_group")
        return None
    return m.string("multicast_group", "239.255.42.99", pattern=_IPV4,
                    hint="an IPv4 multicast group like 239.255.42.99, or null for unicast")


def _world_origin(pose: _Reader, *, required: bool) -> LatLon | None:
    """pose.origin: {lat_deg, lon_deg}, the swarm's world origin."""
    if not pose.has("origin"):
        if required:
            raise pose.fail("origin", "missing: pose.source autopilot needs the swarm's world origin, "
                                      "{lat_deg: F, lon_deg: F} (the same on every member; the SITL stub's "
                                      "is 47.397742, 8.545594), to place this vehicle's local NED in the world")
        return None
    o = pose.section("origin", required=True)
    lat = o.number("lat_deg", required=True, lo=-90.0, hi=90.0)
    lon = o.number("lon_deg", required=True, lo=-180.0, hi=180.0)
    o.finish()
    return LatLon(lat, lon)


def _resolve(base: Path, value: str) -> Path:
    p = Path(os.path.expanduser(value))
    return p if p.is_absolute() else (base / p)


def load_drone_config(path: str | os.PathLike[str]) -> DroneConfig:
    """Load and validate a drone config. Raises ConfigError(file, key, problem)."""
    file = os.fspath(path)
    try:
        text = read_text(file)
    except OSError as e:
        raise ConfigError(file, "<root>", f"cannot read the file: {e.strerror or e}") from e
    except UnicodeDecodeError:
        raise ConfigError(file, "<root>", "cannot read the file: not UTF-8 text") from None
    except ValueError as e:  # over the size limit
        raise ConfigError(file, "<root>", str(e)) from None
    try:
        data = load_yaml(text)
    except YamlTooBig as e:
        raise ConfigError(file, "<root>", f"not usable YAML: {e}") from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(file, "<root>", f"not valid YAML{where}: {getattr(e, 'problem', e)}") from e
    if not isinstance(data, dict):
        raise ConfigError(file, "<root>", "must be a YAML mapping of sections (agent, swarm, autopilot, ...)")
    return parse_drone_config(data, file)


def parse_drone_config(data: dict[str, Any], file: str = "<string>") -> DroneConfig:
    """Validate an already parsed mapping (same rules as load_drone_config)."""
    base = Path(file).resolve().parent if file != "<string>" else Path.cwd()
    root = _Reader(file, data)

    agent = root.section("agent", required=True)
    agent_id = agent.integer("id", lo=1, hi=65535, required=True)
    name = agent.string("name", f"agent{agent_id}")
    slot = agent.integer("slot", lo=0, hi=1023, required=True)
    agent.finish()

    swarm = root.section("swarm", required=True)
    swarm_name = swarm.string("name", required=True, pattern=re.compile(r"^[A-Za-z0-9_-]+$"),
                              hint="letters, digits, _ and - only (it is a Zenoh key segment)")
    members_raw = swarm.raw("members", [agent_id])
    if isinstance(members_raw, list) and len(members_raw) > LIMITS["members"].value:
        raise swarm.fail("members", f"{len(members_raw)} entries, more than {LIMITS['members'].text()}")
    if not isinstance(members_raw, list) or not all(isinstance(m, int) and not isinstance(m, bool)
                                                    and 1 <= m <= 65535 for m in members_raw):
        raise swarm.fail("members", "must be a list of agent ids (integers 1..65535), "
                                    f"got {short(members_raw)}")
    if len(set(members_raw)) != len(members_raw):
        raise swarm.fail("members", f"lists an agent id twice: {short(members_raw)}")
    if agent_id not in members_raw:
        raise swarm.fail("members", f"must include this drone's own agent.id {agent_id}")
    swarm.finish()

    scenario_value = root.string("scenario", required=True)
    scenario_path = _resolve(base, scenario_value)
    if not scenario_path.is_file():
        raise root.fail("scenario", f"no such file: {scenario_path}")

    ap = root.section("autopilot", required=True)
    url = ap.string("url", required=True, pattern=_AUTOPILOT_URL,
                    hint="use serial:///dev/ttyAMA0:921600 or udpin://127.0.0.1:14540 (loopback/LAN IP, port)")
    system_id = ap.integer("system_id", 1, lo=1, hi=255)
    ap.finish()

    pose = root.section("pose", required=True)
    source = pose.string("source", required=True, choices=("mocap", "autopilot"))
    mocap: MocapSettings | None = None
    if source == "mocap":
        m = pose.section("mocap", required=True)
        mc = MocapSettings(
            server_address=m.string("server_address", "127.0.0.1", pattern=_IPV4, hint="an IPv4 address"),
            local_address=m.string("local_address", "127.0.0.1", pattern=_IPV4, hint="an IPv4 address of this computer"),
            multicast_group=_multicast_group(m),
            command_port=m.integer("command_port", 1510, lo=1, hi=65535),
            data_port=m.integer("data_port", 1511, lo=1, hi=65535),
            rigid_body_name=m.string("rigid_body_name"),
            rigid_body_id=m.integer("rigid_body_id", lo=0, hi=2**31 - 1),
            up_axis=m.string("up_axis", "y", choices=("y", "z")),
            forward_to_autopilot=m.boolean("forward_to_autopilot", True),
        )
        if mc.rigid_body_name is None and mc.rigid_body_id is None:
            raise m.fail("rigid_body_name", "give rigid_body_name or rigid_body_id (which Motive body is this drone)")
        m.finish()
        mocap = mc
    elif pose.has("mocap"):
        pose.used.add("mocap")  # allowed beside source: autopilot (switch back by one word)
    world_origin = _world_origin(pose, required=source == "autopilot")
    pose.finish()

    sensing = root.section("sensing")
    obstacles_from_mocap = sensing.string_list("obstacles_from_mocap")
    if obstacles_from_mocap and mocap is None:
        raise sensing.fail("obstacles_from_mocap", "needs pose.source: mocap (the NatNet stream carries those bodies)")
    sensing.finish()

    mesh_r = root.section("mesh", required=True)
    hint = "a Zenoh endpoint like tcp/127.0.0.1:7447"
    mesh = MeshSettings(
        listen=mesh_r.string_list("listen", pattern=_ZENOH_ENDPOINT, hint=hint),
        connect=mesh_r.string_list("connect", pattern=_ZENOH_ENDPOINT, hint=hint),
        multicast_scouting=mesh_r.boolean("multicast_scouting", False),
        gossip_scouting=mesh_r.boolean("gossip_scouting", False),
        ttl_s=mesh_r.number("ttl_s", 1.0, positive=True, hi=60.0),
        lease_s=mesh_r.number("lease_s", 3.0, positive=True, hi=60.0),
    )
    ttl = mesh.ttl_s
    max_age = mesh_r.number("neighbour_max_age_s", min(MeshSettings.neighbour_max_age_s, ttl),
                            positive=True, hi=60.0)
    if max_age > ttl:
        raise mesh_r.fail("neighbour_max_age_s", f"must not exceed mesh.ttl_s ({ttl:g} s): states older than "
                                                 "the TTL are gone before this age is reached")
    mesh = dataclasses.replace(mesh, neighbour_max_age_s=max_age)
    if not (mesh.listen or mesh.connect or mesh.multicast_scouting):
        raise mesh_r.fail("listen", "give listen and/or connect endpoints (or multicast_scouting: true), "
                                    "else this drone cannot meet its peers")
    mesh_r.finish()

    flight = root.section("flight", required=True)
    altitude = flight.number("altitude_m", required=True, lo=0.2, hi=100.0)
    latency = flight.raw("latency_s", None)
    if latency is not None:
        latency = flight.number("latency_s", None, lo=0.0, hi=10.0)
    mission_timeout = flight.number("mission_timeout_s", None, positive=True, hi=_MAX_WAIT_S)
    hold_lead_m = flight.number("hold_lead_m", HOLD_LEAD_M, lo=0.0, hi=2.0)
    flight.finish()

    control = root.section("control")
    rate_hz = control.number("rate_hz", 20.0, lo=1.0, hi=200.0)
    control.finish()

    fs_r = root.section("failsafe")
    d = FailsafeSettings()
    fs = FailsafeSettings(
        pose_stale_hold_s=fs_r.number("pose_stale_hold_s", d.pose_stale_hold_s, positive=True,
                                      hi=_MAX_WAIT_S),
        pose_stale_land_s=fs_r.number("pose_stale_land_s", d.pose_stale_land_s, positive=True,
                                      hi=_MAX_WAIT_S),
        link_lost_s=fs_r.number("link_lost_s", d.link_lost_s, positive=True, hi=_MAX_WAIT_S),
        neighbours_lost_hold_s=fs_r.number("neighbours_lost_hold_s", d.neighbours_lost_hold_s,
                                           positive=True, hi=_MAX_WAIT_S),
        watchdog_periods=fs_r.number("watchdog_periods", d.watchdog_periods, lo=1.5, hi=50.0),
        stall_resume_s=fs_r.number("stall_resume_s", d.stall_resume_s, positive=True, hi=_MAX_WAIT_S),
        on_sigterm=fs_r.string("on_sigterm", d.on_sigterm, choices=("land", "hold")),
        land_timeout_s=fs_r.number("land_timeout_s", d.land_timeout_s, positive=True, hi=_MAX_WAIT_S),
        hold_when_alone=fs_r.boolean("hold_when_alone", d.hold_when_alone),
    )
    if fs.pose_stale_land_s <= fs.pose_stale_hold_s:
        raise fs_r.fail("pose_stale_land_s", f"must be longer than pose_stale_hold_s ({fs.pose_stale_hold_s} s): "
                                             "hold comes first, then land")
    fs_r.finish()

    st_r = root.section("start")
    ds = StartSettings()
    start = StartSettings(
        barrier_timeout_s=st_r.number("barrier_timeout_s", ds.barrier_timeout_s, positive=True,
                                      hi=_MAX_WAIT_S),
        wait_for_command=st_r.boolean("wait_for_command", ds.wait_for_command),
        takeoff_timeout_s=st_r.number("takeoff_timeout_s", ds.takeoff_timeout_s, positive=True,
                                      hi=_MAX_WAIT_S),
        connect_timeout_s=st_r.number("connect_timeout_s", ds.connect_timeout_s, positive=True,
                                      hi=_MAX_WAIT_S),
    )
    st_r.finish()

    rec = root.section("records")
    records_dir_value = rec.string("directory", None)
    rec.finish()
    records_dir = _resolve(base, records_dir_value) if records_dir_value else None

    root.finish()

    cfg = DroneConfig(
        path=Path(file), agent_id=agent_id, name=name, slot=slot, swarm_name=swarm_name,
        members=tuple(members_raw), scenario_path=scenario_path, autopilot_url=url,
        system_id=system_id, pose_source=source, mocap=mocap,
        obstacles_from_mocap=obstacles_from_mocap, mesh=mesh, altitude_m=altitude,
        rate_hz=rate_hz, latency_s=latency, failsafe=fs, start=start, records_dir=records_dir,
        mission_timeout_s=mission_timeout, world_origin=world_origin, hold_lead_m=hold_lead_m,
    )
    return cfg


def check_against_scenario(cfg: DroneConfig, scenario: Any) -> None:
    """Cross-checks between a drone config and the scenario it flies (raise ConfigError)."""
    count = int(scenario.agents.count)
    if cfg.latency_s is not None:
        problem = scenario.delay_margins(period_s=cfg.period_s).problem(cfg.latency_s)
        if problem is not None:
            raise ConfigError(cfg.path, "flight.latency_s", f"{problem} (scenario {scenario.path})")
    if cfg.slot >= count:
        raise ConfigError(cfg.path, "agent.slot",
                          f"slot {cfg.slot} does not exist: scenario {scenario.path} has {count} agents (slots 0..{count - 1})")
    if len(cfg.members) > count:
        raise ConfigError(cfg.path, "swarm.members",
                          f"{len(cfg.members)} members but scenario {scenario.path} has only {count} agents")
