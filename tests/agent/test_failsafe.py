"""The failsafe state machines, driven with made-up times."""

from companion.app.failsafe import (Action, BarrierVerdict, FailsafeSupervisor, LinkMonitor, NeighbourTimeout,
                                    OffboardGuard, OffboardState, PoseStaleness, PoseVerdict, StallDetector,
                                    StartBarrier, TickInputs)
from companion.config import FailsafeSettings


def _ticks(t0: float, t1: float, dt: float = 0.02):
    """Tick times of a loop that runs on time from t0 up to (not including) t1."""
    n = int(round((t1 - t0) / dt))
    return [t0 + k * dt for k in range(n)]


def test_stale_pose_holds_then_lands_and_landing_is_latched():
    m = PoseStaleness(hold_after_s=0.5, land_after_s=3.0)
    assert m.update(10.0, 10.0) is PoseVerdict.OK
    assert all(m.update(t, 10.0) is PoseVerdict.OK for t in _ticks(10.02, 10.48))
    assert m.update(10.50, 10.0) is PoseVerdict.HOLD
    assert m.update(10.52, 10.51) is PoseVerdict.OK          # pose back before land: resume
    verdicts = [m.update(t, 10.51) for t in _ticks(10.54, 13.56)]
    assert set(verdicts[:-2]) == {PoseVerdict.OK, PoseVerdict.HOLD} and verdicts[-1] is PoseVerdict.LAND
    assert m.update(13.6, 13.6) is PoseVerdict.LAND          # a pose that comes back does not undo it
    assert PoseStaleness(0.5, 3.0).update(0.0, None) is PoseVerdict.HOLD


def test_a_pose_that_waited_for_our_starved_loop_is_not_stale():
    m = PoseStaleness(hold_after_s=0.5, land_after_s=3.0)
    assert m.update(10.0, 10.0) is PoseVerdict.OK
    # Our loop did not run for 4 s; when it does, the newest pose it finds is that old (it
    # was still queued) and a fresher one comes with the next tick: neither is stale.
    assert m.update(14.0, 10.0) is PoseVerdict.OK
    assert m.update(14.02, 14.01) is PoseVerdict.OK
    # A pose that really stopped ages while we are awake, even when we are starved too.
    verdicts = [m.update(14.02 + 0.5 * k, 14.01) for k in range(1, 40)]
    assert PoseVerdict.HOLD in verdicts and verdicts[-1] is PoseVerdict.LAND


def test_link_lost_on_silence_or_disconnect():
    m = LinkMonitor(lost_after_s=1.5)
    assert not m.update(4.0, 4.0, True)
    assert not any(m.update(t, 4.0, True) for t in _ticks(4.02, 5.48))
    assert m.update(5.5, 4.0, True)                           # silent 1.5 s while we were awake
    assert not m.update(5.52, 5.51, True)                     # back
    assert not any(m.update(t, t, False) for t in _ticks(5.54, 7.02))
    assert m.update(7.04, 7.04, False)                        # MAVSDK said disconnected for 1.5 s
    assert not m.update(7.06, 7.06, True)
    assert LinkMonitor(1.5).update(0.0, None, True)           # never heard at all


def test_link_is_not_lost_when_only_our_own_loop_was_late():
    m = LinkMonitor(lost_after_s=1.5)
    assert not m.update(4.0, 4.0, True)
    # The process was starved for 3 s: telemetry and MAVSDK's heartbeat watchdog were just as
    # late. The first tick back finds old telemetry and "disconnected"; the next, fresh data.
    assert not m.update(7.0, 4.0, False)
    assert not m.update(7.02, 7.01, True)
    # A link that really dropped is judged lost even by a loop that runs late every tick.
    assert any(m.update(7.02 + 0.4 * k, 7.01, True) for k in range(1, 20))


def test_offboard_guard_never_reenters_after_a_takeover():
    g = OffboardGuard()
    assert g.may_start_offboard() and not g.may_command()
    assert g.update("HOLD") is OffboardState.NOT_ENGAGED    # before we engage, modes are not ours
    g.engaged()
    assert g.may_command() and not g.may_start_offboard()
    assert g.update("OFFBOARD") is OffboardState.ENGAGED
    assert g.update("POSCTL") is OffboardState.TAKEN_OVER
    assert g.taken_over_mode == "POSCTL"
    assert g.update("OFFBOARD") is OffboardState.TAKEN_OVER  # even if the mode comes back
    g.engaged()
    assert g.state is OffboardState.TAKEN_OVER and not g.may_command() and not g.may_start_offboard()


def test_offboard_guard_expects_mode_changes_we_asked_for():
    g = OffboardGuard()
    g.engaged()
    g.released()
    assert g.update("LAND") is OffboardState.RELEASED
    assert not g.may_start_offboard()


def test_no_neighbours_holds_after_the_timeout_and_resumes():
    m = NeighbourTimeout(hold_after_s=3.0)
    assert not m.update(0.0, 2, True)
    assert not m.update(2.9, 0, True)
    assert m.update(3.0, 0, True)
    assert not m.update(3.1, 1, True)
    assert not m.update(6.0, 0, True)
    assert m.update(6.2, 0, True)
    assert not NeighbourTimeout(3.0, hold_when_alone=False).update(100.0, 0, False)
    never = NeighbourTimeout(3.0)
    assert not never.update(0.0, 0, True) and never.update(3.0, 0, True)  # never saw anyone


def test_a_swarm_of_one_holds_from_the_first_tick_and_says_why():
    """Its gradient would rest on its own samples alone (on PX4, EKF noise spreads them)."""
    assert NeighbourTimeout(3.0).update(0.0, 0, False)
    sup = FailsafeSupervisor.from_settings(FailsafeSettings())
    d = sup.step(TickInputs(now=1.0, last_pose_t=1.0, last_telemetry_t=1.0, connected=True,
                            flight_mode="OFFBOARD", neighbour_count=0, expects_peers=False))
    assert d.action is Action.HOLD
    assert d.reasons == ("alone: no neighbours to estimate the gradient with",)
    flying = FailsafeSupervisor.from_settings(FailsafeSettings(hold_when_alone=False))
    assert flying.step(TickInputs(now=1.0, last_pose_t=1.0, last_telemetry_t=1.0, connected=True,
                                  flight_mode="OFFBOARD", neighbour_count=0, expects_peers=False)).action is Action.FLY


def test_stall_detector_fires_once_escalates_once_and_sees_recovery():
    d = StallDetector(timeout_s=0.15, escalate_after_s=3.0)
    assert d.update(1.0, 0.9) is None
    assert d.update(1.05, 0.9) == "stall"
    assert d.update(1.1, 0.9) is None
    assert d.update(3.9, 0.9) == "escalate"
    assert d.update(4.0, 0.9) is None
    assert d.update(4.1, 4.05) == "recovered"
    assert d.update(4.2, 4.15) is None


def test_start_barrier_passes_when_all_alive_and_times_out_otherwise():
    b = StartBarrier(frozenset({1, 2, 4, 5}), timeout_s=10.0)
    assert b.update(0.0, {1, 2}) is BarrierVerdict.WAITING
    assert b.missing({1, 2}) == [4, 5]
    assert b.update(5.0, {1, 2, 4, 5, 9}) is BarrierVerdict.PASSED
    t = StartBarrier(frozenset({1, 2}), timeout_s=10.0)
    t.update(0.0, {1})
    assert t.update(9.9, {1}) is BarrierVerdict.WAITING
    assert t.update(10.0, {1}) is BarrierVerdict.TIMED_OUT
    assert t.update(11.0, {1, 2}) is BarrierVerdict.TIMED_OUT   # final


def _inputs(now, **kw):
    base = dict(now=now, last_pose_t=now, last_telemetry_t=now, connected=True, flight_mode="OFFBOARD",
                neighbour_count=2, expects_peers=True)
    base.update(kw)
    return TickInputs(**base)


def test_supervisor_priorities():
    s = FailsafeSupervisor.from_settings(FailsafeSettings())
    s.offboard.engaged()
    assert s.step(_inputs(0.0)).action is Action.FLY
    assert s.step(_inputs(1.0, stop_requested=True)).action is Action.HOLD
    for t in _ticks(1.02, 2.0):
        s.step(_inputs(t, last_pose_t=1.0))
    d = s.step(_inputs(2.0, last_pose_t=1.0))
    assert d.action is Action.HOLD and d.reasons == ("pose stale",)
    d = s.step(_inputs(3.0, land_requested=True, stop_requested=True))
    assert d.action is Action.LAND and d.reasons == ("land requested",)
    d = s.step(_inputs(4.0, watchdog_tripped=True))
    assert d.action is Action.LAND and "control loop stalled" in d.reasons
    d = s.step(_inputs(5.0, flight_mode="POSCTL", land_requested=True))
    assert d.action is Action.STOP and "POSCTL" in d.reasons[0]
    assert s.step(_inputs(6.0)).action is Action.STOP           # the take-over is final


def test_supervisor_link_loss_stops_commanding_and_does_not_blame_the_pilot():
    s = FailsafeSupervisor.from_settings(FailsafeSettings(link_lost_s=1.5))
    s.offboard.engaged()
    d = s.step(_inputs(10.0, last_telemetry_t=8.0, flight_mode="OFFBOARD"))
    assert d.action is Action.STOP and d.reasons == ("autopilot link lost",)
    assert s.offboard.state is OffboardState.ENGAGED
    assert s.step(_inputs(10.1)).action is Action.FLY


def test_supervisor_pose_stale_long_lands():
    s = FailsafeSupervisor.from_settings(FailsafeSettings(pose_stale_hold_s=0.5, pose_stale_land_s=3.0))
    s.offboard.engaged()
    assert s.step(_inputs(0.0)).action is Action.FLY
    actions = {round(t, 2): s.step(_inputs(t, last_pose_t=0.0)).action for t in _ticks(0.02, 3.02)}
    assert actions[0.48] is Action.FLY and actions[0.5] is Action.HOLD and actions[2.98] is Action.HOLD
    assert actions[3.0] is Action.LAND
