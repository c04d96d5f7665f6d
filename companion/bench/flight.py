"""Benchmarks 3-5: a virtual swarm flying in SITL (stub + one agent process per drone).

Each flight is `companion swarm` run programmatically (H6's `run_swarm`): the SITL world, N
`companion run` agent processes at 20 Hz, thesis test 1 resized to N agents, flown for a fixed
window after every agent is in offboard (`stop_when_located` off). During the flight a sampler
reads each agent's /proc (RSS, CPU time) once a second, and a profile of one agent (and of the
SITL world) is taken with py-spy when it is installed. Afterwards the agents' own flight
records (MCAP, H5's `/agent/tick`) give, per control tick:

- `pose_to_setpoint_s`: from the moment the pose reached the agent process (stamped on the
  thread that received it: MAVSDK's callback thread, or NatNet's) to the moment MAVSDK took the
  velocity setpoint (stamped after its call returned). It spans the wake-up of the event loop,
  the failsafe step, the law and the send. Each pose counts once, at the first setpoint made
  from it (`pose_fresh`): a tick at the deadline that reuses the last pose is not that pose's
  latency again, and is counted in `ticks_on_deadline` instead, with its age in `pose_age_s`.
  Records without it (an older agent) fall back to the upper bound `pose_age_s` + `compute_s`
  over every tick;
- `pose_age_s`: the pose's age at tick start (from its capture time), `compute_s`: tick start
  to after the record row was built;
- `neighbour_age_s`: age of the oldest neighbour state used this tick (its sample time on our
  clock, through the sender's estimated clock offset);
- `trigger` / `late_s`: whether the tick ran on a new pose or at the deadline without one, and
  how long after it was due it started. A missed deadline is a tick that started more than half
  a period after it was due (records without `late_s`: an interval above 1.5 periods), and the
  agent's own `overruns` counter.

Start-up: from each agent process' start to its first control tick in offboard, minus the time
it spent on the ground waiting for the swarm's start command (which depends on the slowest
agent, not on this one), from the record's event log times.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import subprocess
import tempfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.bench import procstat
from companion.bench.results import BenchmarkResult, NotReady, Target

RATE_HZ = 20.0
PERIOD_S = 1.0 / RATE_HZ
LATE_FACTOR = 1.5  # a tick interval above 1.5 periods is a missed deadline
SCALE_SIZES = (8, 16, 24, 32)
MISSED_LIMIT = 0.01

TARGETS = [
    Target("SITL, 6 agents at 20 Hz: pose sample -> setpoint sent, p50",
           "flight.agents6.pose_to_setpoint_ms", "p50", "<=", 2.0, "ms"),
    Target("SITL, 6 agents at 20 Hz: pose sample -> setpoint sent, p99",
           "flight.agents6.pose_to_setpoint_ms", "p99", "<=", 10.0, "ms"),
    Target("SITL, 6 agents: neighbour data age when used, p99",
           "flight.agents6.neighbour_age_periods", "p99", "<=", 1.5, "periods"),
    Target("largest virtual swarm at 20 Hz with < 1 % missed deadlines",
           "flight.scale.largest_swarm", "value", ">=", 32.0, "agents"),
    Target("agent resident memory in flight (largest of 6 agents)",
           "flight.agents6.agent_rss_mb", "max", "<=", 100.0, "MB"),
]


@dataclass
class Flight:
    """What one SITL flight produced."""

    agents: int
    window_s: float
    ok: bool = False
    error: str = ""
    ticks: dict[int, list[dict]] = field(default_factory=dict)  # agent id -> offboard tick rows
    events: dict[int, list[tuple[float, str]]] = field(default_factory=dict)  # (wall s, text)
    proc: dict[str, list[procstat.ProcSample]] = field(default_factory=dict)  # "agent-3", "sitl"
    started_wall: dict[str, float] = field(default_factory=dict)  # process start [wall s]
    start_cmd_wall: float | None = None
    machine_cpu: tuple[float, float, float] | None = None  # (cpu_s start, cpu_s end, wall s)
    profiles: dict[str, list[str]] = field(default_factory=dict)
    launch_to_start_s: float | None = None
    all_offboard_s: float | None = None  # mission time when every agent flew offboard (None: never)
    reached_offboard: int = 0
    agent_errors: list[str] = field(default_factory=list)  # most common ERROR lines of the agents
    agent_threads: list[tuple[str, float]] = field(default_factory=list)  # one agent's CPU by thread [% core]


def _wall_from_monotonic(mono: float) -> float:
    return time.time() - (time.monotonic() - mono)


async def _sampler(ctx, flight: Flight, window_s: float, settle_s: float) -> None:
    """Wait until every agent flies offboard, then sample /proc once a second for the window."""
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline:
        states = ctx.observer.latest()
        if len(states) == len(ctx.plans) and all(s.phase == "offboard" for s in states.values()):
            break
        await asyncio.sleep(0.2)
    await asyncio.sleep(settle_s)
    pids = {f"agent-{p.agent_id}": ctx.agents[p.index].pid for p in ctx.plans}
    pids["sitl"] = ctx.sitl.pid
    c0, w0 = procstat.machine_cpu_s(), time.monotonic()
    first_agent = pids[f"agent-{ctx.plans[0].agent_id}"]
    threads0 = procstat.thread_cpu(first_agent)
    end = time.monotonic() + window_s
    while time.monotonic() < end:
        for name, pid in pids.items():
            s = procstat.sample(pid)
            if s is not None:
                flight.proc.setdefault(name, []).append(s)
        await asyncio.sleep(1.0)
    threads1 = procstat.thread_cpu(first_agent)
    flight.agent_threads = procstat.thread_cpu_share(threads0, threads1, time.monotonic() - w0, first_agent)
    flight.machine_cpu = (c0, procstat.machine_cpu_s(), time.monotonic() - w0)


async def _profile(ctx, flight: Flight, seconds: float, settle_s: float) -> None:
    """py-spy on one agent and on the SITL world while all fly (skipped without py-spy)."""
    spy = shutil.which("py-spy") or str(Path(__import__("sys").executable).with_name("py-spy"))
    if not Path(spy).exists():
        flight.profiles["note"] = ["py-spy not installed: no profile"]
        return
    deadline = time.monotonic() + 20.0  # a swarm that never gets there is profiled while it struggles
    while time.monotonic() < deadline:
        states = ctx.observer.latest()
        if len(states) == len(ctx.plans) and all(s.phase == "offboard" for s in states.values()):
            break
        await asyncio.sleep(0.2)
    await asyncio.sleep(settle_s)
    alive = [p for p in ctx.plans if ctx.agents[p.index].alive] or ctx.plans[:1]
    targets = {f"agent-{alive[0].agent_id}": ctx.agents[alive[0].index].pid, "sitl": ctx.sitl.pid}
    out_dir = Path(tempfile.mkdtemp(prefix="bench-pyspy-"))
    procs = {}
    for name, pid in targets.items():
        out = out_dir / f"{name}.txt"
        procs[name] = (await asyncio.create_subprocess_exec(
            spy, "record", "-p", str(pid), "-d", str(int(seconds)), "-r", "500", "-f", "raw",
            "--nonblocking", "-o", str(out), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE), out)
    for name, (proc, out) in procs.items():
        _, err = await proc.communicate()
        if out.exists():
            flight.profiles[name] = summarise_collapsed(
                out.read_text(), focus="_tick" if name.startswith("agent") else None)
        else:
            flight.profiles[name] = [f"py-spy failed: {err.decode(errors='replace')[-300:]}"]
    shutil.rmtree(out_dir, ignore_errors=True)


def summarise_collapsed(text: str, top: int = 12, focus: str | None = None) -> list[str]:
    """Top functions of py-spy's raw (collapsed-stack) output, by own and by inclusive share;
    with `focus` (a function name, e.g. "_tick"), also what the samples inside it were doing."""
    own: Counter = Counter()
    incl: Counter = Counter()
    inside: Counter = Counter()
    total = inside_total = 0
    for line in text.splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack or not count.isdigit():
            continue
        n = int(count)
        total += n
        frames = stack.split(";")
        own[frames[-1]] += n
        for f in set(frames):
            incl[f] += n
        if focus is not None:
            at = next((i for i, f in enumerate(frames) if f.split(" (")[0].endswith(focus)), None)
            if at is not None:
                inside_total += n
                below = frames[at + 1:]
                for f in set(below[:3]):  # the focus' callees, up to three levels down
                    inside[f] += n
                if not below:
                    inside["(own code)"] += n
    if not total:
        return ["(no samples: the process was idle or py-spy could not read it)"]
    lines = [f"-- py-spy: {total} samples of busy threads; top by own time (% of samples)"]
    lines += [f"{100.0 * c / total:5.1f} %  {f}" for f, c in own.most_common(top)]
    lines.append("-- top by inclusive time (% of samples)")
    lines += [f"{100.0 * c / total:5.1f} %  {f}" for f, c in incl.most_common(top)]
    if focus is not None and inside_total:
        lines.append(f"-- inside {focus}: {inside_total} samples; callees up to 3 levels (% of those)")
        lines += [f"{100.0 * c / inside_total:5.1f} %  {f}" for f, c in inside.most_common(top)]
    return lines


def fly(repo: Path, agents: int, window_s: float, *, profile_s: float = 0.0, log=print) -> Flight:
    """One SITL flight of `agents` agents; `window_s` of measurement once all fly offboard."""
    from companion.app.records import read_records
    from companion.swarm.launcher import LaunchError, SwarmOptions, TimedAction
    from companion.swarm.procs import ProcessSupervisor

    flight = Flight(agents, window_s)
    run_dir = Path(tempfile.mkdtemp(prefix=f"bench-flight-{agents}-"))
    settle_s = 1.0
    # mission timeout counts from the start command: takeoff + offboard entry + window
    takeoff_allowance_s = 60.0 + 2.5 * agents  # arming, takeoff, offboard entry on a loaded machine

    def stamp(ctx) -> None:
        flight.start_cmd_wall = _wall_from_monotonic(ctx.t_start)
        for p in ctx.plans:
            flight.started_wall[f"agent-{p.agent_id}"] = _wall_from_monotonic(ctx.agents[p.index].started_at)

    actions = [TimedAction(0.0, stamp, "bench: stamp"),
               TimedAction(0.0, lambda ctx: _sampler(ctx, flight, window_s, settle_s), "bench: sampler")]
    if profile_s > 0:
        actions.append(TimedAction(0.0, lambda ctx: _profile(ctx, flight, profile_s, settle_s + 1.0),
                                   "bench: profile"))

    opts = SwarmOptions(agents=agents, timeout_s=takeoff_allowance_s + window_s + settle_s + 2.0,
                        run_dir=run_dir, rate_hz=RATE_HZ, stop_when_located=False,
                        startup_timeout_s=60.0 + 3.0 * agents, actions=actions)
    sup = ProcessSupervisor()
    t0 = time.monotonic()
    try:
        res = run_swarm_until(opts, sup, lambda: flight.machine_cpu is not None)
    except LaunchError as exc:
        flight.error = f"launch failed: {exc}"
        return flight
    finally:
        sup.kill_all_now()
    log(f"    flight of {agents}: {time.monotonic() - t0:.0f} s wall, exit {res.exit_code}")
    flight.launch_to_start_s = res.wall_launch_to_start_s
    flight.all_offboard_s = res.t_all_offboard_s
    for path in res.records:
        if path.suffix != ".mcap":
            continue
        rows = [msg for topic, msg in read_records(path) if topic == "/agent/tick"]
        if rows:
            aid = int(rows[0]["agent"])
            flight.ticks[aid] = rows
            flight.events[aid] = read_event_times(path)
    flight.reached_offboard = sum(1 for hist in res.phases.values() if any(ph == "offboard" for _, ph in hist))
    flight.agent_errors = common_errors(res.logs)
    flight.ok = bool(flight.ticks) and flight.machine_cpu is not None and flight.all_offboard_s is not None
    if not flight.ok:
        flight.error = (f"{flight.reached_offboard} of {agents} agents reached offboard"
                        + (" but never all at once" if flight.all_offboard_s is None else "")
                        + f"; exit {res.exit_code}" + (f", {res.error}" if res.error else "")
                        + (f"; agents' errors: {' | '.join(flight.agent_errors)}" if flight.agent_errors else ""))
    return flight


def common_errors(logs: dict[str, Path], top: int = 3) -> list[str]:
    """The most frequent ERROR / CRITICAL lines in the agents' logs, with their counts."""
    seen: Counter = Counter()
    for name, path in logs.items():
        if not name.startswith("agent") or not Path(path).exists():
            continue
        for line in Path(path).read_text(errors="replace").splitlines():
            for level in (" ERROR ", " CRITICAL "):
                if level in line:
                    text = line.split(level, 1)[1].split(": ", 1)[-1]
                    seen[text[:110]] += 1
    return [f"{n}x {text}" for text, n in seen.most_common(top)]


def read_event_times(path: Path) -> list[tuple[float, str]]:
    """(wall time [s], text) of each /agent/event, from the MCAP log time."""
    from mcap.reader import make_reader

    out = []
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(topics=["/agent/event"]):
            out.append((message.log_time / 1e9, json.loads(message.data).get("text", "")))
    return out


def run_swarm_until(opts, sup, done):
    """run_swarm, but end the mission (land) as soon as `done()`: a watcher action makes the
    launcher's flight loop see every agent's work as finished by shortening its timeout."""
    from companion.swarm.cli import run_swarm
    from companion.swarm.launcher import TimedAction

    async def watch(ctx) -> None:
        while not done():
            await asyncio.sleep(0.2)
        opts.timeout_s = ctx.mission_time()  # the flight loop checks t >= timeout_s each pass

    opts.actions.append(TimedAction(0.0, watch, "bench: end after the window"))
    return run_swarm(opts, sup, None)


def sitl_alone_cpu(vehicles: int, seconds: float) -> float | None:
    """CPU of the SITL world with `vehicles` vehicles and no client [% of one core]: what the
    stub itself costs (physics + PX4-rate telemetry) before any agent connects."""
    import sys

    from companion.swarm.ports import PortAllocator

    with PortAllocator() as alloc:  # reserve, then release just before the stub binds them
        base = alloc.block(vehicles)[0]
        control = alloc.one()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl.cli", "--vehicles", str(vehicles), "--base-port", str(base),
         "--control-port", str(control)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:  # the JSON ready line comes first
            line = proc.stdout.readline() if proc.stdout else ""
            if not line or line.startswith("{"):
                break
        time.sleep(1.0)
        a = procstat.sample(proc.pid)
        time.sleep(seconds)
        b = procstat.sample(proc.pid)
        if a is None or b is None:
            return None
        return cpu_percent([a, b])
    finally:
        os.killpg(proc.pid, 15)
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, 9)
            proc.wait()


# ------------------------------------------------------------------------------- analysis

def tick_arrays(flight: Flight, skip_s: float = 1.0) -> dict[str, np.ndarray]:
    """Concatenate every agent's offboard ticks after the first skip_s of mission time."""
    keys = ("pose_age_s", "compute_s", "neighbour_age_s", "loop_dt_s")
    out: dict[str, list[float]] = {k: [] for k in keys + ("pose_to_setpoint_s", "on_deadline")}
    for rows in flight.ticks.values():
        for r in rows:
            if r.get("t", 0.0) < skip_s or r.get("action") != "FLY":
                continue
            if any(r.get(k) is None for k in keys):
                continue
            for k in keys:
                out[k].append(float(r[k]))
            measured = r.get("pose_to_setpoint_s")
            if r.get("pose_fresh", True):   # each pose once, at the first setpoint made from it
                out["pose_to_setpoint_s"].append(float(measured) if measured is not None
                                                 else float(r["pose_age_s"]) + float(r["compute_s"]))
            out["on_deadline"].append(1.0 if r.get("trigger") == "deadline" else 0.0)
    return {k: np.asarray(v) for k, v in out.items()}


def missed_fraction(flight: Flight, skip_s: float = 1.0) -> tuple[float, float, int]:
    """(late-tick fraction, agent-counted overrun fraction, ticks) over all agents."""
    late = ticks = overruns = 0
    for rows in flight.ticks.values():
        rows = [r for r in rows if r.get("t", 0.0) >= skip_s and r.get("loop_dt_s") is not None]
        if len(rows) < 2:
            continue
        ticks += len(rows)
        late += sum(1 for r in rows if _late(r))
        overruns += max(0, int(rows[-1].get("overruns") or 0) - int(rows[0].get("overruns") or 0))
    if not ticks:
        return float("nan"), float("nan"), 0
    return late / ticks, overruns / ticks, ticks


def _late(row: dict) -> bool:
    """A missed deadline: started over half a period after due (older records: a long interval)."""
    if row.get("late_s") is not None:
        return row["late_s"] > (LATE_FACTOR - 1.0) * PERIOD_S
    return row["loop_dt_s"] > LATE_FACTOR * PERIOD_S


def cpu_percent(samples: list[procstat.ProcSample]) -> float | None:
    """CPU use between the first and last sample [% of one core]."""
    if len(samples) < 2 or samples[-1].t <= samples[0].t:
        return None
    return 100.0 * (samples[-1].cpu_s - samples[0].cpu_s) / (samples[-1].t - samples[0].t)


def cpu_per_agent(flight: Flight) -> list[float]:
    """Each agent's CPU use over the window [% of one core]."""
    out = [cpu_percent(ss) for name, ss in flight.proc.items() if name.startswith("agent-")]
    return [c for c in out if c is not None]


def startup_times(flight: Flight) -> list[float]:
    """Process start -> first offboard tick, minus the wait on the ground for the start command."""
    out = []
    for aid, events in flight.events.items():
        started = flight.started_wall.get(f"agent-{aid}")
        rows = flight.ticks.get(aid) or []
        if started is None or not rows or flight.start_cmd_wall is None:
            continue
        ready = next((t for t, text in events if text.startswith("ready")), None)
        first_tick = next((t for t, text in events if text.startswith("offboard")), None)
        if ready is None or first_tick is None:
            continue
        waiting = max(0.0, flight.start_cmd_wall - ready)
        out.append(first_tick - started - waiting)
    return out


def run(ctx) -> BenchmarkResult:
    import companion.app.agent  # noqa: F401 - ImportError: agent not landed
    import companion.swarm.launcher  # noqa: F401
    import sitl.cli  # noqa: F401

    result = BenchmarkResult("flight", targets=list(TARGETS))
    window = 4.0 if ctx.quick else 20.0
    sizes = () if ctx.quick or not getattr(ctx, "scale", True) else SCALE_SIZES
    n_main = 2 if ctx.quick else 6
    result.facts = {"rate_hz": RATE_HZ, "window_s": window, "scenario": "paper-test1 resized",
                    "late_tick": f"started > {LATE_FACTOR - 1.0:g} periods after due "
                                 f"(older records: interval > {LATE_FACTOR} periods)",
                    "scale_sizes": list(sizes)}
    repeats = 1 if ctx.quick else 3
    result.facts["main_flights"] = repeats
    flights = []
    for r in range(repeats):
        ctx.say(f"  SITL flight {r + 1}/{repeats} with {n_main} agents, {window:.0f} s window")
        fl = fly(ctx.repo, n_main, window, profile_s=5.0 if (r == 0 and not ctx.quick) else 0.0, log=ctx.say)
        if not fl.ok:
            result.notes.append(f"{n_main}-agent flight {r + 1}: incomplete: {fl.error}")
        if fl.ticks and fl.machine_cpu is not None:
            flights.append(fl)
    if not flights:
        raise NotReady(f"no {n_main}-agent SITL flight produced records: "
                       + "; ".join(result.notes) if result.notes else "no records")
    key = f"flight.agents{n_main}"
    arrays = [tick_arrays(fl) for fl in flights]
    a = {k: np.concatenate([x[k] for x in arrays]) for k in arrays[0]}
    if a["pose_age_s"].size == 0:
        raise NotReady("flight records have no FLY ticks with timing fields")
    result.add(f"{key}.pose_to_setpoint_ms", "ms", 1000.0 * a["pose_to_setpoint_s"],
               f"pose reached the agent process -> setpoint handed to MAVSDK, "
               f"every FLY tick of every agent, {len(flights)} flights pooled")
    result.add(f"{key}.ticks_on_deadline", "%",
               [100.0 * float(np.mean(x["on_deadline"])) for x in arrays if x["on_deadline"].size],
               "FLY ticks that ran at the deadline without a new pose, per flight")
    per_flight = [1000.0 * x["pose_to_setpoint_s"] for x in arrays if x["pose_age_s"].size]
    result.add(f"{key}.pose_to_setpoint_p50_by_flight_ms", "ms", [float(np.median(v)) for v in per_flight])
    result.add(f"{key}.pose_to_setpoint_p99_by_flight_ms", "ms", [float(np.percentile(v, 99)) for v in per_flight])
    result.add(f"{key}.pose_age_ms", "ms", 1000.0 * a["pose_age_s"], "pose age at tick start")
    result.add(f"{key}.tick_compute_ms", "ms", 1000.0 * a["compute_s"],
               "tick start -> setpoint sent and record row built")
    result.add(f"{key}.neighbour_age_ms", "ms", 1000.0 * a["neighbour_age_s"],
               "oldest neighbour state used, age at use")
    result.add(f"{key}.neighbour_age_periods", "periods", a["neighbour_age_s"] / PERIOD_S)
    result.add(f"{key}.tick_interval_ms", "ms", 1000.0 * a["loop_dt_s"])
    result.add(f"{key}.missed_deadlines", "%", [100.0 * missed_fraction(fl)[0] for fl in flights],
               "late ticks (interval > 1.5 periods), per flight")
    rss = [s.rss_mb for fl in flights for name, ss in fl.proc.items() if name.startswith("agent-") for s in ss]
    if rss:
        result.add(f"{key}.agent_rss_mb", "MB", rss, "VmRSS of each agent, sampled once a second in flight")
    cpu = [c for fl in flights for c in cpu_per_agent(fl)]
    if cpu:
        result.add(f"{key}.agent_cpu_percent", "% core", cpu)
    st = [t for fl in flights for t in startup_times(fl)]
    if st:
        result.add(f"{key}.startup_to_first_setpoint_s", "s", st,
                   "process start -> first offboard tick, minus the wait for the start command")
    ready = [fl.launch_to_start_s for fl in flights if fl.launch_to_start_s is not None]
    if ready:
        result.add(f"{key}.launch_to_all_ready_s", "s", ready,
                   "companion swarm launch -> every agent connected and waiting for start")
    main = flights[0]
    result.info += [
        (f"SITL {n_main} agents: pose age at tick start / tick compute", [f"{key}.pose_age_ms", f"{key}.tick_compute_ms"], "median,p99"),
        (f"SITL {n_main} agents: neighbour data age", f"{key}.neighbour_age_ms", "median,p99"),
        (f"SITL {n_main} agents: missed deadlines (per flight: median, max)", f"{key}.missed_deadlines", "median,max"),
        (f"SITL {n_main} agents: ticks without a new pose (per flight: median, max)", f"{key}.ticks_on_deadline", "median,max"),
        (f"agent CPU in flight ({n_main} agents)", f"{key}.agent_cpu_percent", "median"),
        ("agent RSS in flight", f"{key}.agent_rss_mb", "median,max"),
        ("start-up to first setpoint (own time, without the wait for start)", f"{key}.startup_to_first_setpoint_s", "median,max"),
        ("launch to all agents waiting for start", f"{key}.launch_to_all_ready_s", "median"),
        ("pose -> setpoint p50 / p99, flight by flight", [f"{key}.pose_to_setpoint_p50_by_flight_ms", f"{key}.pose_to_setpoint_p99_by_flight_ms"], "min,max"),
    ]
    if main.agent_threads:
        result.profile.append(f"== CPU by thread of one agent in the {n_main}-agent flight (% of a core, /proc) ==")
        result.profile.extend(f"{pct:6.2f} %  {name}" for name, pct in main.agent_threads[:10])
    for name, lines in main.profiles.items():
        result.profile.append(f"== py-spy, {name}, {n_main}-agent flight ==")
        result.profile.extend(lines)
    keys = []
    for n in sizes:
        c = sitl_alone_cpu(n, 4.0)
        if c is not None:
            keys.append(f"flight.sitl_alone.vehicles{n}.cpu_percent")
            result.add(keys[-1], "% core", [c], f"sitl --vehicles {n}, no client connected")
    if keys:
        result.info.append((f"SITL world alone (no agents), {'/'.join(map(str, sizes))} vehicles, CPU",
                            keys, "value"))
    largest = 0
    for n in sizes:
        ctx.say(f"  scale: {n} agents")
        fl = fly(ctx.repo, n, window, profile_s=5.0 if n >= 16 else 0.0, log=ctx.say)
        for name, lines in fl.profiles.items():
            result.profile.append(f"== py-spy, {name}, {n}-agent flight ==")
            result.profile.extend(lines)
        if not fl.ok:
            result.notes.append(f"scale {n} agents: FAILED: {fl.error}")
            result.add(f"flight.scale.agents{n}.reached_offboard", "agents", [fl.reached_offboard])
            skipped = [m for m in sizes if m > n]
            if skipped:
                result.notes.append(f"scale {skipped} agents: not tried, {n} already failed")
            break
        late, over, nt = missed_fraction(fl)
        result.add(f"flight.scale.agents{n}.missed_deadlines", "%", [100.0 * late], f"{nt} ticks")
        result.add(f"flight.scale.agents{n}.agent_overruns", "%", [100.0 * over])
        cpu = cpu_per_agent(fl)
        if cpu:
            result.add(f"flight.scale.agents{n}.agent_cpu_percent", "% core", cpu)
        if fl.machine_cpu is not None:
            c0, c1, w = fl.machine_cpu
            result.add(f"flight.scale.agents{n}.machine_cpu_percent", "% machine",
                       [100.0 * (c1 - c0) / w / max(1, len(os.sched_getaffinity(0)))],
                       "every process on the machine (other users included)")
        sitl_cpu = cpu_percent(fl.proc.get("sitl", []))
        if sitl_cpu is not None:
            result.add(f"flight.scale.agents{n}.sitl_cpu_percent", "% core", [sitl_cpu])
            cores = max(1, len(os.sched_getaffinity(0)))
            result.add(f"flight.scale.agents{n}.swarm_cpu_percent", "% machine",
                       [(sum(cpu) + sitl_cpu) / cores], "agents + SITL world, share of all cores")
        if late < MISSED_LIMIT:
            largest = max(largest, n)
    if sizes:
        result.add("flight.scale.largest_swarm", "agents", [float(largest)],
                   f"largest of {list(sizes)} with < {100 * MISSED_LIMIT:g} % late ticks")
        result.info.append((f"missed deadlines at {'/'.join(map(str, sizes))} agents",
                            [f"flight.scale.agents{n}.missed_deadlines" for n in sizes], "value"))
        result.info.append((f"agent CPU at {'/'.join(map(str, sizes))} agents",
                            [f"flight.scale.agents{n}.agent_cpu_percent" for n in sizes], "median"))
        result.info.append((f"SITL world CPU at {'/'.join(map(str, sizes))} agents",
                            [f"flight.scale.agents{n}.sitl_cpu_percent" for n in sizes], "value"))
        result.info.append((f"swarm (agents + SITL) CPU, share of the machine, at {'/'.join(map(str, sizes))} agents",
                            [f"flight.scale.agents{n}.swarm_cpu_percent" for n in sizes], "value"))
        result.info.append((f"whole machine CPU (other users included) at {'/'.join(map(str, sizes))} agents",
                            [f"flight.scale.agents{n}.machine_cpu_percent" for n in sizes], "value"))
    return result
