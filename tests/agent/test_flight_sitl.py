"""Real flights of ONE agent process against the SITL stub, through MAVSDK and Zenoh.

Each test: sitl + `companion run` in their own process groups on free loopback ports; an
operator session sends `companion mission` commands; a second MAVLink client watches the
vehicle itself.
"""

import signal
import time

import pytest

from companion.app.records import read_records

from .sitl_harness import SoloFlight

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

# The flights are independent (own ports, processes, vehicle): the selected ones fly CONCURRENTLY,
# PARALLEL at a time, once per module, and each test below checks its own flight's outcome (its
# failure and traceback are that flight's). Wall time is a few flights, not the sum of nine.
PARALLEL = 3


def _fly(scenario, tmp):
    made = []

    def make(**kw):
        f = SoloFlight(tmp, **kw)
        made.append(f)
        return f

    make.notes = []                  # measured numbers a flight reports (printed by its test)
    try:
        scenario(make, tmp)
        return make.notes
    finally:
        for f in made:
            f.close()


@pytest.fixture(scope="module")
def flown(request, tmp_path_factory):
    from concurrent.futures import ThreadPoolExecutor

    here = request.module.__name__
    wanted = [item.originalname[len("test_"):] for item in request.session.items
              if item.module.__name__ == here and item.originalname.startswith("test_")]
    scenarios = {name: globals()["flight_" + name] for name in wanted}
    with ThreadPoolExecutor(PARALLEL) as pool:
        futures = {name: pool.submit(_fly, fn, tmp_path_factory.mktemp(f"f{i}"))
                   for i, (name, fn) in enumerate(scenarios.items())}
        for fut in futures.values():
            fut.exception()          # wait for all; each test re-raises its own
    return futures


def _fly_until_moving(f: SoloFlight, min_speed: float = 0.3) -> None:
    f.out.wait_for("ready: waiting for `companion mission start`", 25)
    f.command("start")
    f.out.wait_for("armed", 10)
    f.out.wait_for("offboard: flying the control law", 20)
    f.open_probe()
    deadline = time.monotonic() + 12
    while f.vehicle_speed()[1] < min_speed:
        assert time.monotonic() < deadline, "the vehicle never moved under offboard velocity control:\n" + f.out.text()


def flight_arms_takes_off_flies_offboard_and_lands_on_mission_land(flight, tmp_path):
    """Also: a short stall (a 0.4 s scheduling hiccup, injected) is zeroed by the watchdog and
    the flight resumes."""
    f = flight(extra_env={"COMPANION_FREEZE_S": "0.4"})
    _fly_until_moving(f)
    f.agent.send_signal(signal.SIGUSR1)
    f.out.wait_for("control loop stalled", 3)
    f.out.wait_for("s (watchdog sent zero velocity): resuming", 3)
    deadline = time.monotonic() + 3
    while f.vehicle_speed()[1] < 0.3:
        assert time.monotonic() < deadline, "did not resume after a short stall"
    time.sleep(1.0)  # fly on a little, so the record has a leg to check
    import subprocess
    import sys

    mission = subprocess.run([sys.executable, "-m", "companion", "mission", "land", "--swarm", f.swarm,
                              "--connect", f"tcp/127.0.0.1:{f.zenoh_port}", "--discover", "1.0", "--timeout", "5"],
                             capture_output=True, text=True, timeout=30, start_new_session=True)
    assert mission.returncode == 0, mission.stdout + mission.stderr   # the agent acknowledged
    f.out.wait_for("landing (land command)", 5)
    f.out.wait_for("landed and disarmed", 20)
    assert f.wait_exit(10) == 0
    ticks = [m for topic, m in read_records(next(f.records.glob("*.mcap"))) if topic == "/agent/tick"]
    flying = [t for t in ticks if t["action"] == "FLY"]
    assert len(flying) > 10
    # the record holds what was commanded and what was measured: commanded +x towards (3, 0)
    assert all(t["v_cmd"][0] > 0.0 for t in flying[5:])
    assert max(t["v_meas"][0] for t in flying) > 0.2
    assert flying[-1]["position"][0] > flying[0]["position"][0] + 0.2
    for key in ("J", "J_q", "gradient", "gradient_valid", "terms", "neighbours", "neighbour_age_s"):
        assert key in flying[-1]
    _check_event_driven(ticks, flying, rate_hz=20.0)


def _check_event_driven(ticks, flying, rate_hz):
    """The step ran on the autopilot's poses (MAVSDK's callback woke it), under the rate ceiling,
    with each datum's age recorded. Bounds, not speed: the benchmark holds the latency targets."""
    on_pose = [t for t in flying if t["trigger"] == "pose"]
    assert len(on_pose) >= len(flying) // 3, f"only {len(on_pose)} of {len(flying)} ticks ran on a new pose"
    lat = sorted(t["pose_to_setpoint_s"] for t in on_pose if t["pose_to_setpoint_s"] is not None)
    assert lat and lat[0] >= 0.0
    assert lat[len(lat) // 2] < 1.0 / rate_hz, "the median pose waited a whole period: not woken by the pose"
    assert all(t["pose_age_s"] is not None and t["pose_age_s"] >= 0.0 for t in flying)
    times = [t["t"] for t in ticks]
    for t0 in times:                           # the rate is a ceiling over any second
        assert sum(1 for t in times if t0 <= t < t0 + 1.0) <= rate_hz + 2


def flight_sigterm_lands_before_exit(flight, tmp_path):
    """Flown as a physical lab drone is: pose from the (virtual) OptiTrack, forwarded to the
    autopilot as vision, and the vehicle's EKF has no other position source (so it could not
    arm or take off if the forwarding did not work)."""
    f = flight(pose="mocap", vision_only=True)
    _fly_until_moving(f)
    f.agent.send_signal(signal.SIGTERM)
    f.out.wait_for("SIGTERM: land before exit", 5)
    f.out.wait_for("landed and disarmed", 20)
    assert f.wait_exit(10) == 0
    assert f.current_speed() < 0.1


class NotifySocket:
    """A systemd stand-in: the AF_UNIX datagram socket of NOTIFY_SOCKET, timestamps each message."""

    def __init__(self, path):
        import socket
        import threading

        self.path = str(path)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.2)
        self.messages = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except OSError:
                continue
            self.messages.append((time.monotonic(), data.decode()))

    def watchdog_times(self):
        return [t for t, m in self.messages if "WATCHDOG=1" in m.split("\n")]

    def close(self):
        self._stop.set()
        self._thread.join(1)
        self.sock.close()


def flight_frozen_event_loop_vehicle_stops_within_a_few_periods(flight, tmp_path):
    """SIGUSR1 blocks the agent's event loop for 3.5 s (fault-injection hook); MAVSDK would keep
    re-sending the last velocity. The watchdog thread must zero it (we time the vehicle), then,
    the loop still stuck after 2 s (failsafe.pose_stale_land_s), land it from its own thread.
    Under systemd the keep-alive WATCHDOG=1 must stop for as long as the loop is stuck."""
    notify = NotifySocket(tmp_path / "notify.sock")
    try:
        _frozen_loop(flight, notify)
    finally:
        notify.close()


def _frozen_loop(flight, notify):
    f = flight(extra_env={"COMPANION_FREEZE_S": "3.5", "NOTIFY_SOCKET": notify.path, "WATCHDOG_USEC": "400000"})
    _fly_until_moving(f)
    assert any(m.startswith("READY=1") for _, m in notify.messages)
    t0 = time.monotonic()
    f.agent.send_signal(signal.SIGUSR1)
    stopped_at = None
    while time.monotonic() - t0 < 2.5:
        t, speed, _ = f.vehicle_speed()
        if speed < 0.05:
            stopped_at = t
            break
    assert stopped_at is not None, "vehicle still moving 2.5 s into the freeze"
    reaction = stopped_at - t0
    flight.notes.append(f"frozen loop: vehicle below 0.05 m/s {reaction:.3f} s after the freeze began")
    flight.notes.append("frozen loop: " + f.out.wait_for("control loop stalled for", 2).split(": ", 1)[1])
    # watchdog 3 periods (0.15 s) + MAVLink + the stub's 0.15 s velocity lag to settle below 0.05 m/s
    assert reaction < 1.2
    # still frozen: the watchdog itself lands the vehicle (PX4 LAND: it descends)
    f.out.wait_for("landing from the watchdog", 4)
    t_land = time.monotonic() - t0
    z0 = f.probe.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1).z
    time.sleep(0.8)
    while f.probe.recv_match(type="LOCAL_POSITION_NED", blocking=False) is not None:
        pass
    z1 = f.probe.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=1).z
    assert z1 > z0 + 0.1, f"not descending while the loop is frozen (NED z {z0:.2f} -> {z1:.2f})"
    assert t_land < 3.2, "the watchdog landed only after the loop woke up"
    flight.notes.append(f"frozen loop: watchdog LAND {t_land:.2f} s into the freeze")
    f.out.wait_for("failsafe: LAND (control loop stalled)", 10)
    f.out.wait_for("landed and disarmed", 20)
    assert f.wait_exit(10) == 1
    # keep-alives every 0.2 s while healthy, none during the 3 s freeze, STOPPING=1 at the end
    pings = notify.watchdog_times()
    before = [t for t in pings if t < t0]
    assert len(before) >= 5 and max(b - a for a, b in zip(before[-5:], before[-4:])) < 0.35
    around = [t for t in pings if t0 - 0.5 < t < t0 + 6.0]
    gap = max(b - a for a, b in zip(around, around[1:]))   # the freeze: the longest silence
    assert gap > 3.2, f"WATCHDOG=1 kept coming while the loop was frozen (longest gap {gap:.2f} s)"
    assert any(m.startswith("STOPPING=1") for _, m in notify.messages)


def flight_pilot_leaving_offboard_wins_and_the_agent_never_reenters_it(flight, tmp_path):
    from pymavlink import mavutil

    f = flight()
    _fly_until_moving(f)
    # The pilot switches to POSCTL (main mode 3), as an RC switch or QGroundControl would.
    f.probe.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0,
                                  mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3, 0, 0, 0, 0, 0)
    f.out.wait_for("failsafe: STOP (offboard left for POSCTL: the pilot has it)", 5)
    f.out.wait_for("not commanding any more", 5)
    assert f.wait_exit(10) == 1
    # and nobody switched it back to OFFBOARD (main mode 6) afterwards
    deadline = time.monotonic() + 1.5
    while time.monotonic() < deadline:
        hb = f.probe.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if hb is not None and hb.get_srcSystem() == 1:
            assert (hb.custom_mode >> 16) & 0xFF != 6
    assert "landing" not in f.out.text()
    # systemd restarts the agent (Restart=on-failure): the new process finds the vehicle in
    # the air and must not take it back from the pilot, start command or not.
    f.restart_agent()
    f.out.wait_for("autopilot connected", 20)
    f.command("start")
    f.out.wait_for("vehicle already armed and in the air at start: it is not ours", 10)
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline:
        hb = f.probe.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if hb is not None and hb.get_srcSystem() == 1:
            assert (hb.custom_mode >> 16) & 0xFF != 6, "the restarted agent re-entered OFFBOARD"
    assert f.wait_exit(10) == 0
    assert "offboard: flying" not in f.out.text()


def flight_autopilot_link_lost_stops_commanding_and_says_so(flight, tmp_path):
    from sitl.faults import send_fault

    f = flight()
    _fly_until_moving(f)
    t0 = time.monotonic()
    send_fault(f.control_port, 0, "drop_link")
    line = f.out.wait_for("failsafe: STOP (autopilot link lost)", 5)
    reaction = time.monotonic() - t0
    flight.notes.append(f"link lost: agent stopped commanding {reaction:.2f} s after the link dropped")
    assert reaction < 1.5 + 1.0
    f.out.wait_for("not commanding any more", 5)
    assert f.wait_exit(10) == 1
    assert line


def flight_exception_in_a_task_holds_lands_and_exits_non_zero(flight, tmp_path):
    f = flight()
    _fly_until_moving(f)
    f.agent.send_signal(signal.SIGUSR2)   # fault injection: the control task raises
    f.out.wait_for("task control failed", 5)
    f.out.wait_for("landed and disarmed", 20)
    assert f.wait_exit(10) == 1
    assert f.current_speed() < 0.1


def flight_stale_mocap_pose_holds_then_lands(flight, tmp_path):
    """The virtual OptiTrack stops tracking the body: hold (zero velocity) after 0.5 s, land
    after 2 s of no pose (failsafe.pose_stale_land_s of the test config)."""
    from sitl.faults import send_fault

    f = flight(pose="mocap")
    _fly_until_moving(f)
    t0 = time.monotonic()
    send_fault(f.control_port, 0, "stop_mocap")
    f.out.wait_for("failsafe: HOLD (pose stale)", 3)
    t_hold = time.monotonic() - t0
    stopped = None
    while time.monotonic() - t0 < 2.5:
        t, speed, _ = f.vehicle_speed()
        if speed < 0.05:
            stopped = t - t0
            break
    assert stopped is not None, "vehicle still moving after the pose went stale"
    f.out.wait_for("failsafe: LAND (pose stale too long)", 5)
    t_land = time.monotonic() - t0
    flight.notes.append(f"stale pose: HOLD at {t_hold:.2f} s, vehicle < 0.05 m/s at {stopped:.2f} s, LAND at {t_land:.2f} s")
    assert 0.4 < t_hold < 1.2 and stopped < 1.8 and 1.9 < t_land < 3.0
    f.out.wait_for("landed and disarmed", 20)
    assert f.wait_exit(10) == 1


DUO_SCENARIO = """
name: duo-goto
algorithm: 2
signal: {kind: quadratic, target: [3.0, 0.0], P: [[1, 0], [0, 1]]}
obstacles: []
agents: {count: 2, formation: rotating_circle, radius: 0.5, omega: 0.01, center: [3.0, 0.0],
         center_gain: 0.5, start: [0.0, 0.0]}
max_speed: 0.5
"""


class FakePeer:
    """Agent 2 as the mesh sees it: a real Zenoh peer with a liveliness token, publishing a
    state at 20 Hz while ``publishing`` is set (the test turns its messages off and on)."""

    def __init__(self, swarm, endpoint):
        import threading

        from companion.mesh import Mesh, MeshConfig, StateMessage, new_boot_id

        self.mesh = Mesh(MeshConfig(swarm=swarm, agent_id=2, connect=(endpoint,))).open()
        self.publishing = threading.Event()
        self.publishing.set()
        self._stop = threading.Event()
        boot = new_boot_id()

        def run():
            seq = 0
            while not self._stop.wait(0.05):
                if self.publishing.is_set():
                    seq += 1
                    self.mesh.publish_state(StateMessage(
                        agent_id=2, seq=seq, boot=boot, position=(-0.5, 0.0, 1.25), velocity=(0.0, 0.0, 0.0),
                        J=12.25, J_q=12.25, shared_signal=12.25, slot=1, phase="offboard"))

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def close(self):
        self._stop.set()
        self._thread.join(1)
        self.mesh.close()


def flight_no_neighbours_for_too_long_holds_and_resumes_when_they_return(flight, tmp_path):
    f = flight(members=(1, 2), scenario=DUO_SCENARIO, failsafe=", neighbours_lost_hold_s: 1.0")
    peer = FakePeer(f.swarm, f"tcp/127.0.0.1:{f.zenoh_port}")
    try:
        f.out.wait_for("start barrier passed: members [1, 2] alive", 20)
        _fly_until_moving(f, min_speed=0.2)
        t0 = time.monotonic()
        peer.publishing.clear()               # still alive, but its states stop coming
        f.out.wait_for("failsafe: HOLD (no neighbours)", 4)
        t_hold = time.monotonic() - t0
        deadline = time.monotonic() + 2
        while f.vehicle_speed()[1] > 0.05:
            assert time.monotonic() < deadline, "still moving while holding for neighbours"
        # the law stops using a neighbour once its sample is older than mesh.neighbour_max_age_s
        # (0.5 s), and the failsafe counts the law's neighbours: HOLD after that + 1 s
        flight.notes.append(f"no neighbours: HOLD {t_hold:.2f} s after the last state (max age 0.5 s + 1 s)")
        assert 1.2 < t_hold < 3.0
        peer.publishing.set()
        f.out.wait_for("failsafe: FLY", 4)
        deadline = time.monotonic() + 4
        while f.vehicle_speed()[1] < 0.2:
            assert time.monotonic() < deadline, "did not resume when the neighbour came back"
        f.command("land")
        f.out.wait_for("landed and disarmed", 20)
        assert f.wait_exit(10) == 0
    finally:
        peer.close()


def flight_start_barrier_times_out_without_arming(flight, tmp_path):
    f = flight(members=(1, 7), scenario=DUO_SCENARIO, barrier_timeout_s=2)
    f.out.wait_for("start barrier timed out after 2 s: missing [7]; nothing armed", 20)
    assert f.wait_exit(10) == 1
    assert "armed" not in f.out.text().replace("nothing armed", "")
    f.open_probe()
    hb = f.probe.recv_match(type="HEARTBEAT", blocking=True, timeout=2)
    assert hb is not None and not hb.base_mode & 128   # MAV_MODE_FLAG_SAFETY_ARMED


def _mission_cli(f: SoloFlight, kind: str):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "companion", "mission", kind, "--swarm", f.swarm,
                           "--connect", f"tcp/127.0.0.1:{f.zenoh_port}", "--discover", "1.0", "--timeout", "5"],
                          capture_output=True, text=True, timeout=30, start_new_session=True)


def flight_mission_stop_holds_and_start_resumes(flight, tmp_path):
    f = flight()
    _fly_until_moving(f)
    stop = _mission_cli(f, "stop")
    assert stop.returncode == 0, stop.stdout + stop.stderr        # acknowledged by the agent
    f.out.wait_for("failsafe: HOLD (stop requested)", 3)
    deadline = time.monotonic() + 3
    while f.current_speed() > 0.05:
        assert time.monotonic() < deadline, "still moving after `companion mission stop`"
    start = _mission_cli(f, "start")
    assert start.returncode == 0, start.stdout + start.stderr
    f.out.wait_for("swarm command start: resuming", 3)
    deadline = time.monotonic() + 4
    while f.vehicle_speed()[1] < 0.3:
        assert time.monotonic() < deadline, "did not resume after `companion mission start`"
    f.command("land")
    f.out.wait_for("landed and disarmed", 20)
    assert f.wait_exit(10) == 0


# ---------------------------------------------------------------- the tests: one per flight


def test_arms_takes_off_flies_offboard_and_lands_on_mission_land(flown):
    for note in flown["arms_takes_off_flies_offboard_and_lands_on_mission_land"].result():
        print(note)


def test_sigterm_lands_before_exit(flown):
    for note in flown["sigterm_lands_before_exit"].result():
        print(note)


def test_frozen_event_loop_vehicle_stops_within_a_few_periods(flown):
    for note in flown["frozen_event_loop_vehicle_stops_within_a_few_periods"].result():
        print(note)


def test_pilot_leaving_offboard_wins_and_the_agent_never_reenters_it(flown):
    for note in flown["pilot_leaving_offboard_wins_and_the_agent_never_reenters_it"].result():
        print(note)


def test_autopilot_link_lost_stops_commanding_and_says_so(flown):
    for note in flown["autopilot_link_lost_stops_commanding_and_says_so"].result():
        print(note)


def test_exception_in_a_task_holds_lands_and_exits_non_zero(flown):
    for note in flown["exception_in_a_task_holds_lands_and_exits_non_zero"].result():
        print(note)


def test_stale_mocap_pose_holds_then_lands(flown):
    for note in flown["stale_mocap_pose_holds_then_lands"].result():
        print(note)


def test_no_neighbours_for_too_long_holds_and_resumes_when_they_return(flown):
    for note in flown["no_neighbours_for_too_long_holds_and_resumes_when_they_return"].result():
        print(note)


def test_start_barrier_times_out_without_arming(flown):
    for note in flown["start_barrier_times_out_without_arming"].result():
        print(note)


def test_mission_stop_holds_and_start_resumes(flown):
    for note in flown["mission_stop_holds_and_start_resumes"].result():
        print(note)
