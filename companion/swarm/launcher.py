"""The virtual-swarm supervisor: one SITL world and/or PX4 SITL instances, N agent processes,
one observer; always cleaned up.

Sequence (each step bounded by a timeout, each failure a clear message):
1. load the scenario (ConfigError -> exit 2), check the PX4 build folder if one is given
   (before anything starts), make the run directory, allocate every port;
2. start the SITL world (`sitl --scenario ... --base-port ... --control-port ...`) unless
   every agent flies PX4, and one PX4 SIH process per PX4 agent (companion/swarm/px4.py:
   a free instance number, an empty working directory, its home at the agent's start around
   the swarm origin); wait for the stub's JSON ready line and each PX4's "Ready for takeoff!";
3. write one drone config per agent (H5's format), validate each with H5's loader;
4. open the observer session on the mesh, start the agents (`companion run --config ...`),
   each in its own process group;
5. wait until every agent is alive on the mesh and ready (airborne, waiting for start),
   then send `start` (re-sent until every agent has left the waiting phase);
6. watch: sample the trajectories, redraw the live table, stop when the target is located
   (the simulator's own metrics on the observed track; with PX4 members, also a centroid
   settled at the target) or at the timeout;
7. send `land` (re-sent), wait for every agent to land and exit, SIGTERM (an agent lands on
   SIGTERM) then SIGKILL what is left, agents first, the autopilots (stub, PX4) last;
8. evaluate the observed trajectories with the simulator's metrics and summary, and the PX4
   vehicles' collisions again on SIH's ground truth.

Steps 2-7 run inside try/finally around the ProcessSupervisor, so an exception, Ctrl-C or
SIGTERM anywhere still ends every process this launcher started, each by its process group.

The stub's vehicles fly in its local frame, which is the world; the stub's global origin is
PX4's default home, and the PX4 homes are placed around that same origin, so a mixed swarm
shares one world. Whether agents located or collided is judged, for every vehicle alike, from
the positions the agents publish on the mesh; the stub's own truth covers its vehicles, SIH's
ground truth (read on each PX4's GCS link) the PX4 vehicles among themselves.
"""

from __future__ import annotations

import asyncio
import inspect
import math
import os
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.errors import ConfigError
from companion.geo import GeoOrigin
from companion.scenario import Scenario, load_scenario
from companion.swarm.configs import (
    AgentPlan, AutopilotLink, resize_scenario, validate_drone_config, write_drone_configs,
)
from companion.swarm.observer import ObservedState, SwarmObserver
from companion.swarm.orphan import LandingOutcome, land_vehicle
from companion.swarm.ports import SwarmPorts, allocate_swarm_ports
from companion.swarm.procs import Child, ChildExited, ProcessSupervisor, describe_exit, parse_ready_line
from companion.swarm.px4 import (
    DEFAULT_INSTANCES, Px4Build, Px4StartError, Px4Vehicle, allocate_instances, find_px4_build,
    bound_udp_ports, fresh_dir, link_px4_commands, plan_vehicles, px4_argv, px4_env, ready_line,
)
from companion.swarm.px4_truth import Px4Truth, truth_judgement
from companion.swarm.summary import any_collision, eps_for_scenario, evaluate_members, fill_unheard
from companion.swarm.table import AgentView, LiveDisplay, SwarmView
from companion.swarm.trajectory import (
    TrackRecorder, centroid_path, centroid_settled, centroid_speed, closest_pair,
)

# Thesis test 1 as it is flown: paper-test1 plus the chapter-3 non-collision (DESIGN section 2:
# anything that flies runs the safety suite; without it agents merge along the barrier).
_SCENARIOS = Path(__file__).resolve().parents[2] / "configs" / "scenarios"
DEFAULT_SCENARIO = (_SCENARIOS / "paper-test1-flight.yaml"
                    if (_SCENARIOS / "paper-test1-flight.yaml").is_file()
                    else _SCENARIOS / "paper-test1.yaml")

# Agent phases as the agents publish them (H5's flight status); the launcher only needs to
# know which mean "waiting for start", "in the mission" and "down".
# H5's agent: connecting -> barrier -> ready (on the ground, waiting for start) -> takeoff ->
# offboard -> landing -> landed | released (the pilot has it) | done.
WAITING_PHASES = frozenset({"ready", "waiting_start", "waiting"})
FLYING_PHASE = "offboard"
DOWN_PHASES = frozenset({"landed", "released", "done", "disarmed"})

# The agents' control rate for a virtual swarm, by the law the scenario flies. The law as
# printed needs 50 Hz: Table 2's formation gain beta = 5 with six agents all-to-all is a loop
# gain of beta * N = 30 1/s, i.e. 1.5 per tick at 20 Hz, and with the one-tick age of telemetry
# and neighbours' states the loop rings (thesis test 1: formation term +-5..10 m/s, never at
# rest in 60 s); at 50 Hz it is 0.6 per tick. The compensated law caps that gain per tick
# itself (companion.control.delay: beta (deg + 1) dt <= 1) and predicts across the tick, so it
# flies at half the rate: six agents and the stub then leave room on two cores.
PRINTED_LAW_RATE_HZ = 50.0
COMPENSATED_RATE_HZ = 25.0


def default_rate_hz(scenario: Scenario) -> float:
    """The virtual swarm's control rate for the law this scenario flies [Hz]."""
    return COMPENSATED_RATE_HZ if scenario.compensation.enabled else PRINTED_LAW_RATE_HZ

PX4_RENUMBER_ATTEMPTS = 3  # new instance numbers tried when another PX4 takes ours first
SAMPLE_PERIOD_S = 0.1   # trajectory sampling [s] (agents publish at 20 Hz)
VIEW_PERIOD_S = 0.5     # live table refresh [s]
JUDGE_PERIOD_S = 0.5    # how often "located?" is evaluated [s]
# With PX4 members (GPS-grade positions) the centroid must have settled for this long [s]
SETTLE_WINDOW_S = 5.0
FRESH_S = 1.5           # an agent whose last state is older than this is not counted


def python_entry(module: str, function: str = "main") -> list[str]:
    """argv that runs `module.function()` with this interpreter (no PATH lookup)."""
    return [sys.executable, "-c",
            f"import sys; from {module} import {function}; sys.exit({function}())"]


@dataclass
class TimedAction:
    """Something a test (or a demo) does `at_s` seconds after the start command
    (`after="start"`) or after every agent is flying offboard (`after="offboard"`).

    `run(ctx)` may be a plain function or a coroutine function; ctx is the SwarmContext."""

    at_s: float
    run: Callable[["SwarmContext"], Any | Awaitable[Any]]
    name: str = "action"
    after: str = "start"  # "start" | "offboard"

    def due(self, t: float, t_offboard: float | None) -> bool:
        if self.after == "offboard":
            return t_offboard is not None and t - t_offboard >= self.at_s
        return t >= self.at_s


@dataclass
class SwarmOptions:
    scenario_path: Path = DEFAULT_SCENARIO
    agents: int | None = None           # resize a circle scenario
    mocap_agents: int = 0               # first K agents take poses from the virtual OptiTrack
    timeout_s: float = 120.0            # mission time limit after start [s]
    run_dir: Path | None = None         # default: a new temporary directory
    swarm_name: str | None = None       # default: unique per run (Zenoh key prefix)
    rate_hz: float | None = None  # None: default_rate_hz(scenario)
    startup_timeout_s: float = 90.0     # SITL ready + agents airborne and waiting
    land_timeout_s: float = 60.0        # from the land command until every agent exited (each lands, then disarms)
    stop_when_located: bool = True
    agent_env: dict[int, dict[str, str]] = field(default_factory=dict)  # by agent index
    config_overrides: dict[int, dict[str, Any]] = field(default_factory=dict)
    failsafe: dict[str, Any] | None = None  # extra failsafe.* keys for every agent
    sitl_args: list[str] = field(default_factory=list)
    actions: list[TimedAction] = field(default_factory=list)
    on_agents_started: Callable[["SwarmContext"], Any] | None = None  # tests: watch start-up
    validate_configs: bool = True       # tests turn this off to hand a bad config to an agent
    # Real PX4: a SITL build folder (bin/px4, etc/); None flies every agent on the stub.
    px4_dir: Path | None = None
    px4_agents: int | None = None       # the last K agents fly PX4 (None: all of them)
    px4_instances: tuple[int, int] = DEFAULT_INSTANCES  # instance numbers it may take
    origin: GeoOrigin = field(default_factory=GeoOrigin)  # the world's (0, 0) on the globe


@dataclass
class SwarmContext:
    """What a running launcher exposes to TimedActions (tests)."""

    scenario: Scenario
    ports: SwarmPorts
    ready: dict[str, Any]
    plans: list[AgentPlan]
    agents: dict[int, Child]            # by agent index
    sitl: Child | None                  # None when every agent flies PX4
    observer: SwarmObserver
    run_dir: Path
    swarm_name: str = ""
    px4: dict[int, Px4Vehicle] = field(default_factory=dict)  # by agent index
    t_start: float | None = None        # time.monotonic() of the start command
    notes: dict[str, Any] = field(default_factory=dict)  # actions leave results here

    def mission_time(self) -> float:
        return 0.0 if self.t_start is None else time.monotonic() - self.t_start


@dataclass
class SwarmResult:
    exit_code: int
    scenario: Scenario | None
    run_dir: Path | None
    error: str | None = None
    located: bool = False
    collision: bool = False             # an agent and an obstacle
    agent_collision: bool = False       # two agents closer than two agent radii
    metrics: Any = None                 # companion.sim.metrics.TrialMetrics
    eps_m: float | None = None          # [14], the default success tolerance
    summary: dict[str, Any] | None = None
    times: np.ndarray | None = None     # (T,) [s since start]
    positions: np.ndarray | None = None  # (T, N, 2) [m, world]
    members: np.ndarray | None = None   # (N,) bool: agents counted for "located"
    wall_launch_to_start_s: float | None = None
    t_all_offboard_s: float | None = None  # mission time when every agent was flying offboard
    t_flight_end_s: float | None = None    # mission time when the flight ended (located, timeout, ...)
    wall_start_to_located_s: float | None = None
    wall_launch_to_located_s: float | None = None
    phases: dict[int, list[tuple[float | None, str]]] = field(default_factory=dict)
    agent_exit_codes: dict[int, int | None] = field(default_factory=dict)
    sitl_exit_code: int | None = None
    logs: dict[str, Path] = field(default_factory=dict)
    records: list[Path] = field(default_factory=list)
    notes: dict[str, Any] = field(default_factory=dict)
    px4: list[dict[str, Any]] = field(default_factory=list)  # Px4Vehicle.summary() per PX4 agent
    px4_dir: Path | None = None


class LaunchError(RuntimeError):
    """The swarm could not be brought up (a child died or a step timed out).

    exit_code 2 when the cause is a config an agent refused (it exited 2 at start-up)."""

    def __init__(self, message: str, exit_code: int = 1) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def make_run_dir(opts: SwarmOptions, scenario_name: str) -> Path:
    if opts.run_dir is not None:
        opts.run_dir.mkdir(parents=True, exist_ok=True)
        return opts.run_dir.resolve()
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(tempfile.mkdtemp(prefix=f"companion-swarm-{scenario_name}-{stamp}-"))


def sitl_argv(scenario_path: Path, ports: SwarmPorts, with_natnet: bool,
              extra: list[str]) -> list[str]:
    argv = [*python_entry("sitl.cli"), "--scenario", str(scenario_path),
            "--base-port", str(ports.mavlink_base), "--control-port", str(ports.sitl_control)]
    if with_natnet:
        # Unicast: each agent's NatNet client subscribes on the command port. Multicast on
        # loopback depends on the host's lo flags and routes; unicast always works there.
        argv += ["--natnet", "--natnet-unicast", "--natnet-command-port", str(ports.natnet_command),
                 "--natnet-data-port", str(ports.natnet_data)]
    return argv + list(extra)


def natnet_from_ready(ready: dict[str, Any], count: int) -> dict[str, Any] | None:
    """The NatNet settings agents need, from the SITL ready line's "natnet" entry.

    Vehicle i's rigid body: the `rigid_bodies` entry with `"vehicle": i`, else
    `vehicles[i]["mocap_id"]` (H3's ready line), else id i + 1."""
    nat = ready.get("natnet")
    if not nat:
        return None
    bodies = [b for b in (nat.get("rigid_bodies") or []) if isinstance(b, dict)]
    by_vehicle = {b["vehicle"]: b.get("id") for b in bodies if "vehicle" in b}
    vehicles = ready.get("vehicles") or []
    ids = []
    for i in range(count):
        rid = by_vehicle.get(i)
        if rid is None and i < len(vehicles):
            rid = vehicles[i].get("mocap_id", vehicles[i].get("rigid_body_id"))
        ids.append(int(rid) if rid is not None else i + 1)
    return {
        "command_port": nat.get("command_port"),
        "data_port": nat.get("data_port"),
        "multicast_group": nat.get("multicast_group"),
        "rigid_body_ids": ids,
        "up_axis": nat.get("up_axis", "y"),
    }


class Launcher:
    """Runs one virtual swarm flight. `supervisor` is passed in so that the caller can
    still SIGKILL everything synchronously if the event loop itself is torn down."""

    def __init__(self, opts: SwarmOptions, supervisor: ProcessSupervisor,
                 display: LiveDisplay | None, observer_factory: Callable[..., SwarmObserver]):
        self.opts = opts
        self.sup = supervisor
        self.display = display
        self.observer_factory = observer_factory
        self.result = SwarmResult(exit_code=1, scenario=None, run_dir=None)
        self._px4_launch: tuple[Px4Build, Path] | None = None  # build folder, binary to start
        self._landing_tasks: dict[int, asyncio.Future[LandingOutcome]] = {}  # by agent index
        self.landings: dict[int, LandingOutcome] = {}  # the launcher's landings, by agent index
        self._exits_said: set[int] = set()  # agent indices whose exit the launcher announced

    def say(self, text: str) -> None:
        if self.display is not None:
            self.display.message(text)

    # -------------------------------------------------------------------------------- run
    async def run(self) -> SwarmResult:
        t_launch = time.monotonic()
        opts, res = self.opts, self.result
        base_scenario = load_scenario(opts.scenario_path)  # ConfigError -> caller, exit 2
        count = opts.agents if opts.agents is not None else base_scenario.agents.count
        if not 0 <= opts.mocap_agents <= count:
            raise ConfigError(base_scenario.path, "agents.count",
                              f"--mocap-agents {opts.mocap_agents} must be between 0 and {count}")
        build, px4_indices = self._px4_choice(base_scenario, count)  # bad folder: before anything
        run_dir = make_run_dir(opts, base_scenario.name)
        res.run_dir = run_dir
        try:
            scenario, scenario_path = resize_scenario(base_scenario, opts.agents, run_dir)
        except ConfigError:
            if opts.run_dir is None and not any(run_dir.iterdir()):
                run_dir.rmdir()  # leave no empty temporary directory behind a refusal
            raise
        res.scenario = scenario
        n = scenario.agents.count
        swarm_name = opts.swarm_name or f"sitl-{os.getpid()}-{int(time.time() * 1000) % 10**8}"
        ports = allocate_swarm_ports(n)
        self.sup.log_dir = run_dir / "logs"
        with_stub = len(px4_indices) < n  # every agent on PX4: no stub to run

        sitl: Child | None = None
        agents: dict[int, Child] = {}
        px4: dict[int, Px4Vehicle] = {}
        plans: list[AgentPlan] = []
        truth: Px4Truth | None = None
        try:
            if with_stub:
                sitl = await self.sup.spawn(
                    "sitl", sitl_argv(scenario_path, ports, opts.mocap_agents > 0, opts.sitl_args),
                    tier=0)
                res.logs["sitl"] = run_dir / "logs" / "sitl.log"
            if build is not None:
                await self._start_px4(build, scenario, px4_indices, run_dir, px4)
            ready = await self._wait_autopilots(sitl, px4, ports, n) if with_stub or px4 else {}
            if px4:
                truth = Px4Truth(opts.origin)
                for i, v in px4.items():
                    truth.follow(i, bound_udp_ports(v.instance)["gcs"], v.system_id)
            natnet = natnet_from_ready(ready, n) if with_stub else None
            if opts.mocap_agents and natnet is None:
                raise LaunchError("--mocap-agents needs the SITL world's virtual OptiTrack, "
                                  "but its ready line announced no NatNet stream")

            links = {i: AutopilotLink(v.url, v.system_id)
                     for i, v in px4.items()}
            plans = write_drone_configs(
                scenario=scenario, scenario_path=scenario_path, ports=ports, run_dir=run_dir,
                swarm_name=swarm_name, mocap_agents=opts.mocap_agents, natnet=natnet,
                mission_timeout_s=opts.timeout_s + 30.0,
                rate_hz=opts.rate_hz if opts.rate_hz is not None else default_rate_hz(scenario),
                barrier_timeout_s=opts.startup_timeout_s, failsafe=opts.failsafe,
                overrides=opts.config_overrides, links=links, world_origin=opts.origin.latlon)
            if opts.validate_configs:
                for p in plans:
                    validate_drone_config(p.config_path, scenario)  # ConfigError -> exit 2

            observer = self.observer_factory(
                swarm_name=swarm_name, listen=ports.observer_endpoint,
                connect=[p.zenoh_endpoint for p in plans], agent_ids=[p.agent_id for p in plans])
            observer.open()
            try:
                for p in plans:
                    env = {**os.environ, **opts.agent_env.get(p.index, {})}
                    agents[p.index] = await self.sup.spawn(
                        f"agent-{p.agent_id}",
                        [sys.executable, "-m", "companion", "run", "--config", str(p.config_path)],
                        env=env, tier=1)
                    res.logs[f"agent-{p.agent_id}"] = run_dir / "logs" / f"agent-{p.agent_id}.log"
                ctx = SwarmContext(scenario=scenario, ports=ports, ready=ready, plans=plans,
                                   agents=agents, sitl=sitl, observer=observer, run_dir=run_dir,
                                   swarm_name=swarm_name, px4=px4)
                on_px4 = f", {len(px4)} on PX4 SITL" if px4 else ""
                self.say(f"[swarm] {n} agents of {scenario.name}{on_px4} starting; run directory {run_dir}")
                if opts.on_agents_started is not None:
                    opts.on_agents_started(ctx)
                await self._wait_ready(ctx)
                ctx.t_start = time.monotonic()
                res.wall_launch_to_start_s = ctx.t_start - t_launch
                self.say(f"[swarm] all {n} agents ready (on the ground, waiting) after "
                         f"{res.wall_launch_to_start_s:.1f} s: start")
                track = await self._fly(ctx)
                if sitl is not None:
                    # The stub's truth covers its own vehicles only; PX4 vehicles are judged,
                    # like every vehicle, from what their agents say on the mesh, and their
                    # collisions again on SIH's ground truth (companion.swarm.px4_truth).
                    res.notes["sitl_status_at_end"] = await _sitl_status(ctx)
                if res.wall_start_to_located_s is not None:
                    res.wall_launch_to_located_s = res.wall_launch_to_start_s + res.wall_start_to_located_s
                await self._land(ctx)
                res.notes.update(ctx.notes)
            finally:
                task = asyncio.current_task()
                if task is not None and task.cancelling():
                    self.say(f"[swarm] interrupted: every agent lands (SIGTERM; SIGKILL after "
                             f"{self.sup.grace_s:.0f} s), then the autopilots stop; "
                             "Ctrl-C again ends everything at once")
                # agents land, the launcher lands what a dead agent left in the air, then the
                # autopilots stop
                await asyncio.shield(self._end_agents(plans, agents))
                stats = getattr(observer, "stats", None)
                if stats is not None:
                    res.notes["observer_mesh_stats"] = stats
                observer.close()
        finally:
            # Whatever happened above (a refused config, a dead child, Ctrl-C): nothing we
            # started outlives this call, PX4 instances included.
            await asyncio.shield(self.sup.stop_all())
            res.px4 = [v.summary() for _, v in sorted(px4.items())]
            if truth is not None:
                truth.close()
            # also after Ctrl-C: every record is readable when the launcher returns
            res.records = sorted(q for p in plans if p.records_dir.is_dir()
                                 for q in p.records_dir.rglob("*") if q.is_file())
            self._repair_records(res.records)
            self._merge_records(res.records, run_dir, scenario)
            res.notes["launcher_landings"] = {
                plans[i].agent_id: {"outcome": o.outcome, "detail": o.detail, "seconds": round(o.seconds, 2)}
                for i, o in sorted(self.landings.items())}
        res.sitl_exit_code = None if sitl is None else sitl.returncode
        res.agent_exit_codes = {p.agent_id: agents[p.index].returncode for p in plans if p.index in agents}
        self._evaluate(scenario, track)
        if truth is not None and ctx.t_start is not None:
            self._judge_truth(scenario, track, truth, {i: px4[i].agent_id for i in sorted(px4)},
                              ctx.t_start)
        return res

    # ------------------------------------------------------------------------ autopilots
    def _px4_choice(self, scenario: Scenario, count: int) -> tuple[Px4Build | None, list[int]]:
        """The PX4 build folder (validated) and the agent indices that fly it: the last K."""
        opts = self.opts
        if opts.px4_dir is None:
            if opts.px4_agents:
                raise ConfigError(scenario.path, "--px4-agents", "needs a PX4 build folder "
                                  "(--px4 DIR or COMPANION_PX4_DIR)")
            return None, []
        build = find_px4_build(opts.px4_dir)
        self.result.px4_dir = build.root
        k = count if opts.px4_agents is None else opts.px4_agents
        if not 0 <= k <= count:
            raise ConfigError(scenario.path, "--px4-agents", f"must be between 0 and {count}, got {k}")
        if opts.mocap_agents + k > count:
            raise ConfigError(scenario.path, "--px4-agents",
                              f"{k} PX4 agents and {opts.mocap_agents} mocap agents are more than "
                              f"{count} agents (mocap agents fly the stub)")
        if 0 < k < count:
            _check_stub_origin(opts.origin, scenario)
        return build, list(range(count - k, count))

    async def _start_px4(self, build: Px4Build, scenario: Scenario, indices: list[int],
                         run_dir: Path, out: dict[int, Px4Vehicle]) -> None:
        """One PX4 SIH process per index, each homed at its agent's start in the world; each
        enters `out` (by agent index) as soon as it runs, so the summary names it whatever
        happens next."""
        if not indices:
            return
        try:
            instances = allocate_instances(len(indices), self.opts.px4_instances)
        except Px4StartError as exc:
            raise LaunchError(str(exc)) from None
        starts = [tuple(map(float, scenario.start_positions()[i])) for i in indices]
        vehicles = plan_vehicles(indices, starts, self.opts.origin, instances, run_dir)
        binary = link_px4_commands(build, run_dir / "px4" / "bin")
        self._px4_launch = (build, binary)
        for v in vehicles:
            await self._spawn_px4(v)
            out[v.index] = v

    async def _spawn_px4(self, v: Px4Vehicle) -> None:
        assert self._px4_launch is not None
        build, binary = self._px4_launch
        fresh_dir(v.workdir)  # a fresh instance: no parameters or dataman of an earlier run
        v.child = await self.sup.spawn(v.name, px4_argv(binary, build, v.instance),
                                       env=px4_env(v.home, os.environ), cwd=v.workdir, tier=0,
                                       end_with_launcher=True)
        assert self.sup.log_dir is not None
        self.result.logs[v.name] = self.sup.log_dir / f"{v.name}.log"
        self.say(f"[swarm] agent {v.agent_id}: PX4 instance {v.instance} (pid {v.child.pid}), "
                 f"home {v.home[0]:.7f}, {v.home[1]:.7f}")

    async def _renumber_px4(self, v: Px4Vehicle, taken: set[int]) -> None:
        """Start `v` again on another free instance number: another PX4 started on its number
        between our check and our start (two launchers at once)."""
        try:
            [n] = allocate_instances(1, self.opts.px4_instances, exclude=taken)
        except Px4StartError as exc:
            raise LaunchError(f"agent {v.agent_id}: lost PX4 instance {v.instance} to another "
                              f"PX4 and {exc}") from None
        self.say(f"[swarm] agent {v.agent_id}: PX4 instance {v.instance} was taken by another "
                 f"PX4 starting at the same time: instance {n}")
        v.instance = n
        v.workdir = v.workdir.with_name(f"instance-{n}")
        await self._spawn_px4(v)

    async def _wait_autopilots(self, sitl: Child | None, px4: dict[int, Px4Vehicle],
                               ports: SwarmPorts, n: int) -> dict[str, Any]:
        """Every autopilot ready: the stub's JSON ready line, each PX4's "Ready for takeoff!"."""
        timeout = self.opts.startup_timeout_s

        async def stub() -> dict[str, Any]:
            assert sitl is not None
            try:
                ready = await sitl.wait_for_line(parse_ready_line, timeout, "JSON ready line")
            except (ChildExited, TimeoutError) as exc:
                raise LaunchError(f"the SITL world did not start: {exc}") from None
            if len(ready["vehicles"]) != n:
                raise LaunchError(f"SITL started {len(ready['vehicles'])} vehicles, the scenario has {n}")
            for i, v in enumerate(ready["vehicles"]):
                if v["mavlink_port"] != ports.mavlink_base + i:
                    raise LaunchError(f"SITL vehicle {i} sends to port {v['mavlink_port']}, "
                                      f"expected {ports.mavlink_base + i}")
            return ready

        async def one_px4(v: Px4Vehicle) -> None:
            taken = {x.instance for x in px4.values()}
            for attempt in range(PX4_RENUMBER_ATTEMPTS + 1):
                assert v.child is not None
                try:
                    await v.child.wait_for_line(ready_line, timeout, "'Ready for takeoff!'")
                    return
                except Px4StartError as exc:
                    if attempt == PX4_RENUMBER_ATTEMPTS:
                        raise LaunchError(f"agent {v.agent_id}: {exc}") from None
                except (ChildExited, TimeoutError) as exc:
                    raise LaunchError(f"PX4 instance {v.instance} for agent {v.agent_id} did not "
                                      f"start: {exc} (log {v.child.log_path})") from None
                await v.child.wait(timeout=10.0)  # it exits by itself; its log is complete
                taken.add(v.instance)
                await self._renumber_px4(v, taken | {x.instance for x in px4.values()})

        waits = [asyncio.ensure_future(stub())] if sitl is not None else []
        waits += [asyncio.ensure_future(one_px4(v)) for v in px4.values()]
        try:
            done = await asyncio.gather(*waits)
        except BaseException:
            for w in waits:
                w.cancel()
            await asyncio.gather(*waits, return_exceptions=True)
            raise
        return done[0] if sitl is not None else {}

    # ------------------------------------------------------------------------- start-up
    def _check_children(self, ctx: SwarmContext, waiting_for: str) -> None:
        if ctx.sitl is not None and not ctx.sitl.alive:
            raise LaunchError(str(ChildExited(ctx.sitl, waiting_for)))
        for v in ctx.px4.values():
            if v.child is not None and not v.child.alive:
                raise LaunchError(f"PX4 instance {v.instance} for agent {v.agent_id}: "
                                  f"{ChildExited(v.child, waiting_for)}")
        for child in ctx.agents.values():
            if not child.alive:
                # An agent that refuses its config exits 2 before touching the autopilot;
                # nobody has armed yet (agents arm only after the start command).
                code = 2 if child.returncode == 2 else 1
                raise LaunchError(str(ChildExited(child, waiting_for)), exit_code=code)

    def _record_phases(self, ctx: SwarmContext, states: dict[int, ObservedState]) -> None:
        """Each agent's phase changes, stamped with mission time (None before start)."""
        t = round(ctx.mission_time(), 2) if ctx.t_start is not None else None
        for aid, st in states.items():
            hist = self.result.phases.setdefault(aid, [])
            if not hist or hist[-1][1] != st.phase:
                hist.append((t, st.phase))

    async def _wait_ready(self, ctx: SwarmContext) -> None:
        deadline = time.monotonic() + self.opts.startup_timeout_s
        ids = {p.agent_id for p in ctx.plans}
        while True:
            self._check_children(ctx, "every agent to be ready for start")
            alive = ctx.observer.alive_ids()
            states = ctx.observer.latest()
            self._record_phases(ctx, states)
            self._show(ctx, states, "starting", None)
            waiting = {a for a, s in states.items()
                       if s.phase in WAITING_PHASES and time.monotonic() - s.received_at < FRESH_S}
            if ids <= alive and ids <= waiting:
                break
            if time.monotonic() > deadline:
                missing = sorted(ids - (alive & waiting))
                detail = ", ".join(
                    f"agent {a}: {'alive' if a in alive else 'not alive on the mesh'}, "
                    f"phase {states[a].phase if a in states else 'none seen'}" for a in missing)
                raise LaunchError(f"agents not ready after {self.opts.startup_timeout_s:.0f} s: {detail}")
            await asyncio.sleep(0.2)
        ctx.observer.send_command("start")

    # ----------------------------------------------------------------------------- flight
    async def _fly(self, ctx: SwarmContext) -> TrackRecorder:
        opts, res = self.opts, self.result
        plans = ctx.plans
        track = TrackRecorder(tuple(str(p.agent_id) for p in plans))
        pending = list(opts.actions)
        action_tasks: list[asyncio.Task[Any]] = []
        next_view = next_judge = 0.0
        last_start_resend = time.monotonic()
        judge = _LocatedJudge(ctx.scenario, by_centroid=bool(ctx.px4))
        lost: set[str] = set()
        try:
            while True:
                now = time.monotonic()
                t = now - (ctx.t_start or now)
                states = ctx.observer.latest()
                self._record_phases(ctx, states)
                for aid, st in states.items():
                    track.update(str(aid), *st.position)
                track.sample(t)
                # start is idempotent: re-send until nobody is still waiting for it
                if (any(s.phase in WAITING_PHASES for s in states.values())
                        and now - last_start_resend > 1.0 and t < 10.0):
                    ctx.observer.send_command("start")
                    last_start_resend = now
                for action in [a for a in pending if a.due(t, res.t_all_offboard_s)]:
                    pending.remove(action)
                    self.say(f"[swarm] t={t:.1f} s: {action.name}")
                    outcome = action.run(ctx)
                    if inspect.isawaitable(outcome):
                        action_tasks.append(asyncio.ensure_future(outcome))
                if (res.t_all_offboard_s is None and len(states) == len(plans)
                        and all(s.phase == FLYING_PHASE for s in states.values())):
                    res.t_all_offboard_s = t
                    self.say(f"[swarm] t={t:.1f} s: every agent flying offboard")
                members = self._members(ctx, states, now)
                if t >= next_judge:
                    next_judge = t + JUDGE_PERIOD_S
                    times, positions = track.arrays()
                    if judge.located(times, positions, members) and opts.stop_when_located:
                        res.wall_start_to_located_s = t
                        self.say(f"[swarm] target located at t={t:.1f} s "
                                 f"(centroid error {judge.last_error:.2f} m)")
                        break
                if t >= next_view:
                    next_view = t + VIEW_PERIOD_S
                    self._show(ctx, states, "flying", t, track, members)
                if t >= opts.timeout_s:
                    self.say(f"[swarm] timeout after {opts.timeout_s:.0f} s: landing")
                    break
                if ctx.sitl is not None and not ctx.sitl.alive:
                    raise LaunchError(str(ChildExited(ctx.sitl, "the end of the mission")))
                # A PX4 process that ends in flight is one vehicle lost (its agent's link-loss
                # failsafe answers it), not the end of the world the others fly in.
                for v in ctx.px4.values():
                    if v.child is not None and not v.child.alive and v.name not in lost:
                        lost.add(v.name)
                        self.say(f"[swarm] t={t:.1f} s: PX4 instance {v.instance} (agent "
                                 f"{v.agent_id}) exited with code {v.child.returncode}")
                for p in ctx.plans:
                    self._land_if_orphaned(p, ctx.agents.get(p.index), f"t={t:.1f} s")
                if not any(c.alive for c in ctx.agents.values()):
                    self.say("[swarm] every agent process has exited")
                    break
                await asyncio.sleep(SAMPLE_PERIOD_S)
        finally:
            for task in action_tasks:
                if not task.done():
                    task.cancel()
            if action_tasks:
                done = await asyncio.gather(*action_tasks, return_exceptions=True)
                for outcome in done:
                    if isinstance(outcome, BaseException) and not isinstance(
                            outcome, asyncio.CancelledError):
                        raise outcome
        self.result.members = self._members(ctx, ctx.observer.latest(), time.monotonic())
        self.result.t_flight_end_s = round(ctx.mission_time(), 2)
        return track

    def _members(self, ctx: SwarmContext, states: dict[int, ObservedState], now: float) -> np.ndarray:
        """Agents counted for "located": alive, fresh, and not landed or landing.

        An agent killed mid-flight, or one that landed on a failsafe, no longer belongs to
        the formation the others are converging with."""
        out = np.zeros(len(ctx.plans), dtype=bool)
        for p in ctx.plans:
            st = states.get(p.agent_id)
            out[p.index] = (
                ctx.agents[p.index].alive and st is not None
                and now - st.received_at < FRESH_S and st.phase not in DOWN_PHASES
                and "land" not in st.phase
            )
        return out

    def _show(self, ctx: SwarmContext, states: dict[int, ObservedState], stage: str,
              t: float | None, track: TrackRecorder | None = None,
              members: np.ndarray | None = None) -> None:
        if self.display is None:
            return
        now = time.monotonic()
        target = np.asarray(ctx.scenario.target, dtype=float)
        views = []
        for p in ctx.plans:
            st = states.get(p.agent_id)
            views.append(AgentView(
                agent_id=f"{p.agent_id}{'*' if p.pose_source == 'mocap' else ''}"
                         f"{'^' if p.autopilot == 'px4' else ''}",
                phase=st.phase if st else "-",
                modes=st.modes if st else "",
                distance_m=float(np.linalg.norm(np.asarray(st.position) - target)) if st else None,
                neighbours=st.neighbours if st else None,
                loop_hz=st.loop_hz if st else None,
                age_s=now - st.received_at if st else None,
                alive=ctx.agents[p.index].alive,
                gone=describe_exit(ctx.agents[p.index].returncode),
            ))
        err = speed = None
        if track is not None and len(track) and members is not None and members.any():
            times, positions = track.arrays()
            cent = centroid_path(positions, members)
            err = float(np.linalg.norm(cent[-1] - target))
            speed = centroid_speed(times, cent)
        self.display.update(now, views, SwarmView(stage, t, err, speed,
                                                  _LocatedJudge.tolerance(ctx.scenario)))

    # ---------------------------------------------------------------------------- landing
    async def _land(self, ctx: SwarmContext) -> None:
        """Land everyone: the land command, re-sent; then SIGTERM (lands too) for any agent
        that has not exited by the deadline; stop_all finishes the job."""
        ctx.observer.send_command("land")
        deadline = time.monotonic() + self.opts.land_timeout_s
        last_send = time.monotonic()
        while any(c.alive for c in ctx.agents.values()) and time.monotonic() < deadline:
            states = ctx.observer.latest()
            self._record_phases(ctx, states)
            self._show(ctx, states, "landing", ctx.mission_time())
            if time.monotonic() - last_send > 1.0:
                ctx.observer.send_command("land")
                last_send = time.monotonic()
            await asyncio.sleep(0.2)
        still = [c for c in ctx.agents.values() if c.alive]
        if still:
            self.say(f"[swarm] {len(still)} agent(s) still running after the land command: "
                     f"SIGTERM ({', '.join(c.name for c in still)})")
            await self.sup.stop(still, grace_s=20.0)

    # ------------------------------------------------------------------- dead agents' vehicles
    def _land_if_orphaned(self, plan: AgentPlan, child: Child | None, when: str,
                          announce_clean: bool = True) -> None:
        """An agent that ended other than cleanly may have left its vehicle in the air (killed,
        crashed, or let go of it): land it through the agent's own autopilot link, once.
        A clean exit (0) is an agent that landed its vehicle, or never took it."""
        if child is None or child.alive or plan.index in self._landing_tasks:
            return
        if child.returncode == 0:
            if announce_clean and plan.index not in self._exits_said:
                self._exits_said.add(plan.index)
                self.say(f"[swarm] {when}: agent {plan.agent_id} {describe_exit(0)}")
            return
        self._exits_said.add(plan.index)
        self.say(f"[swarm] {when}: agent {plan.agent_id} {describe_exit(child.returncode)}: the "
                 f"launcher lands its vehicle ({plan.autopilot_url}, system {plan.system_id})")
        task = asyncio.ensure_future(asyncio.to_thread(land_vehicle, plan.autopilot_url, plan.system_id))

        def report(t: asyncio.Future[LandingOutcome]) -> None:
            if t.cancelled():
                return
            outcome = t.result()
            self.landings[plan.index] = outcome
            self.say(f"[swarm] the launcher's landing of agent {plan.agent_id}'s vehicle: {outcome.describe()}")

        task.add_done_callback(report)
        self._landing_tasks[plan.index] = task

    async def _end_agents(self, plans: list[AgentPlan], agents: dict[int, Child]) -> None:
        """Stop every agent (each lands on SIGTERM; SIGKILL after the grace period), land what
        the dead ones left in the air, then stop everything else (the autopilots)."""
        await self.sup.stop(list(agents.values()))
        for p in plans:
            self._land_if_orphaned(p, agents.get(p.index), "at the end", announce_clean=False)
        if self._landing_tasks:
            await asyncio.gather(*self._landing_tasks.values(), return_exceptions=True)
        await self.sup.stop_all()

    def _repair_records(self, records: list[Path]) -> None:
        """Every flight record readable by the standard MCAP reader: a killed agent's (no
        footer) is rewritten with what it holds (companion.app.records.repair_record)."""
        from companion.app.records import COMPLETE, repair_record

        repaired = []
        for path in records:
            if path.suffix != ".mcap":
                continue
            outcome = repair_record(path)
            if outcome.state != COMPLETE:
                repaired.append({"record": str(path), "state": outcome.state,
                                 "messages": outcome.messages, "detail": outcome.detail})
                self.say(f"[swarm] flight record {path.name} was not finished by its agent: "
                         f"{outcome.state}, {outcome.messages} messages ({outcome.detail})")
        self.result.notes["records_repaired"] = repaired

    def _merge_records(self, records: list[Path], run_dir: Path, scenario: Scenario) -> None:
        """The one-swarm record, RUN_DIR/swarm.mcap (companion.app.records.merge_records)."""
        from companion.app.records import merge_records

        mcaps = [p for p in records if p.suffix == ".mcap"]
        if not mcaps:
            return
        out = run_dir / "swarm.mcap"
        try:
            n = merge_records(mcaps, out, scenario)
        except Exception as e:   # the flight's outcome stands without it; say why it is missing
            self.say(f"[swarm] no swarm record: {e!r}")
            return
        self.result.notes["swarm_record"] = str(out)
        self.say(f"[swarm] swarm record (every agent, one time axis; Foxglove): {out} ({n} messages)")

    # ------------------------------------------------------------------------- evaluation
    def _judge_truth(self, scenario: Scenario, track: TrackRecorder, truth: Px4Truth,
                     agent_ids: dict[int, int], t_start: float) -> None:
        """Collisions judged again on SIH's ground truth of the PX4 vehicles (among themselves
        and with the obstacles): what the agents estimate is not where the vehicles are."""
        res = self.result
        times, _ = track.arrays()
        if len(times) == 0:
            return
        indices = list(agent_ids)
        positions = truth.positions_at(times + t_start, indices)
        points, radii = _obstacle_points(scenario)
        judged = truth_judgement(positions, points, radii, scenario.agents.agent_radius, times)
        judged["agents"] = [agent_ids[i] for i in indices]
        judged["samples"] = {str(agent_ids[i]): len(truth.tracks[i].times) for i in indices}
        if truth.errors:
            judged["errors"] = {str(agent_ids[i]): e for i, e in truth.errors.items()}
        res.notes["px4_truth"] = judged
        res.collision |= bool(judged["collision"])
        res.agent_collision |= bool(judged["agent_collision"])
        if res.collision or res.agent_collision:
            res.exit_code = 1

    def _evaluate(self, scenario: Scenario, track: TrackRecorder) -> None:
        res = self.result
        times, positions = track.arrays()
        res.times, res.positions = times, positions
        if len(times) == 0:
            res.exit_code = 1
            return
        eps = eps_for_scenario(scenario)
        res.eps_m = eps
        members = res.members if res.members is not None else np.ones(positions.shape[1], bool)
        metrics = evaluate_members(scenario, times, positions, members, eps)
        res.metrics = metrics
        located_by = _LocatedJudge(scenario, by_centroid=bool(res.px4)).verdict(
            metrics, times, positions, members)
        res.located = located_by is not None
        res.notes["located_by"] = located_by
        res.collision = bool(metrics.collision) or any_collision(scenario, times, positions, eps)
        res.agent_collision = bool(metrics.agent_collision)
        closest = closest_pair(times, fill_unheard(positions)[:, members, :])
        if closest is not None:
            sep, t, i, j = closest
            ids = [int(a) for a, m in zip(track.agent_ids, members) if m]
            a, b = ids[i], ids[j]
            res.notes["closest_pair"] = {
                "separation_m": round(sep, 3), "t_s": round(t, 2), "agents": [a, b],
                "phases": [_phase_at(res.phases.get(a, []), t), _phase_at(res.phases.get(b, []), t)]}
        # two agents closer than two agent radii collided as surely as an agent and an obstacle
        res.exit_code = 0 if res.located and not res.collision and not res.agent_collision else 1


def _phase_at(history: list[tuple[float | None, str]], t: float) -> str | None:
    """An agent's phase at mission time t from its (time, phase) changes."""
    phase = None
    for when, what in history:
        if when is None or when <= t:
            phase = what
    return phase


def _obstacle_points(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """The scenario's obstacle points (M, 2) [m] and their physical radii (M,) [m]."""
    specs = scenario.obstacles or ()
    points = np.array([o.at for o in specs], dtype=float).reshape(-1, 2)
    return points, np.array([o.radius for o in specs], dtype=float)


async def _sitl_status(ctx: SwarmContext) -> dict[str, Any] | None:
    """The SITL world's own view of its vehicles (truth, not what agents say), or None."""
    try:
        from sitl.faults import query_status

        return await asyncio.to_thread(query_status, int(ctx.ready["control_port"]))
    except Exception as exc:  # a status query must never end a flight
        return {"error": repr(exc)}


def _check_stub_origin(origin: GeoOrigin, scenario: Scenario) -> None:
    """A mixed swarm has one world: the stub's local frame, whose global origin must be the
    origin the PX4 homes are placed around."""
    from sitl.telemetry import GeoRef

    stub = GeoRef()
    if abs(stub.lat0_deg - origin.lat_deg) > 1e-9 or abs(stub.lon0_deg - origin.lon_deg) > 1e-9:
        raise ConfigError(scenario.path, "origin",
                          f"a swarm mixing PX4 and the stub needs the stub's origin "
                          f"({stub.lat0_deg}, {stub.lon0_deg}), got ({origin.lat_deg}, {origin.lon_deg})")


class _LocatedJudge:
    """Decides "located" during the flight with the same metrics the summary uses.

    ``by_centroid``: the swarm flies PX4, whose positions are GPS-grade estimates; located
    is then also reached when the centroid has settled at the target (``centroid_settled``),
    while each agent still hovers about its place.
    """

    def __init__(self, scenario: Scenario, by_centroid: bool = False) -> None:
        self.scenario = scenario
        self.eps_m = eps_for_scenario(scenario)
        self.by_centroid = by_centroid
        self.last_error = math.nan
        self.located_by: str | None = None

    @staticmethod
    def tolerance(scenario: Scenario) -> float | None:
        return scenario.success.tolerance_m or eps_for_scenario(scenario)

    def located(self, times: np.ndarray, positions: np.ndarray, members: np.ndarray) -> bool:
        if len(times) < 5 or not members.any():
            return False
        m = evaluate_members(self.scenario, times, positions, members, self.eps_m)
        self.last_error = float(m.final_centroid_error_m)
        self.located_by = self.verdict(m, times, positions, members)
        return self.located_by is not None

    def verdict(self, metrics, times: np.ndarray, positions: np.ndarray, members: np.ndarray) -> str | None:
        """How the swarm counts as located ("agents at rest", "centroid settled"), or None."""
        if metrics.located:
            return "agents at rest"
        if self.by_centroid and centroid_settled(
                times, centroid_path(positions, members), self.scenario.signal.target,
                self.tolerance(self.scenario), self.scenario.success.rest_speed, SETTLE_WINDOW_S):
            return "centroid settled"
        return None
