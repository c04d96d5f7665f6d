"""companion.flight.setpoint: the mixed setpoint (horizontal velocity, z position target)."""

import math

import pytest

from companion.flight.setpoint import altitude_target_down, compose


def test_with_a_target_the_setpoint_holds_z_and_flies_xy():
    sp = compose(1.0, -0.5, 0.3, -1.7, 90.0)
    pos = sp.position_ned
    assert math.isnan(pos[0]) and math.isnan(pos[1]) and pos[2] == -1.7
    assert (sp.north_m_s, sp.east_m_s) == (1.0, -0.5)
    assert sp.down_m_s == 0.0          # the target owns the vertical
    assert sp.yaw_deg == 90.0


def test_without_a_target_it_is_velocity_only():
    sp = compose(0.2, 0.0, 0.0, None, 0.0)
    assert sp.position_ned is None and sp.down_m is None
    assert (sp.north_m_s, sp.east_m_s, sp.down_m_s) == (0.2, 0.0, 0.0)


@pytest.mark.parametrize("v", [(math.nan, 0, 0), (0, math.inf, 0), (0, 0, -math.inf)])
def test_a_non_finite_velocity_is_refused(v):
    with pytest.raises(ValueError, match="velocity"):
        compose(*v, -1.0, 0.0)


def test_a_non_finite_target_is_refused():
    with pytest.raises(ValueError, match="altitude target"):
        compose(0.0, 0.0, 0.0, math.nan, 0.0)


def test_altitude_target_is_above_home_not_above_local_zero():
    # GPS height: home sits at local down +0.4 m; 1.5 m above home is down -1.1 m
    assert altitude_target_down(0.4, 1.5) == pytest.approx(-1.1)
    with pytest.raises(ValueError):
        altitude_target_down(math.nan, 1.5)


class RecordingOffboard:
    """Stands in for MAVSDK's blocking Offboard plugin: records what would go out."""

    def __init__(self):
        self.sent = []

    def set_velocity_ned(self, v):
        self.sent.append(("velocity", None, (v.north_m_s, v.east_m_s, v.down_m_s)))

    def set_position_velocity_ned(self, p, v):
        self.sent.append(("position_velocity", (p.north_m, p.east_m, p.down_m), (v.north_m_s, v.east_m_s, v.down_m_s)))


def flight_with_target(down_target):
    from companion.flight.mavsdk_link import MavsdkFlight

    f = MavsdkFlight("udpin://127.0.0.1:14540", 1)
    f._offboard_blocking = RecordingOffboard()
    f.down_target_m = down_target
    return f


def test_the_law_and_the_watchdog_both_keep_the_altitude_target():
    import threading

    f = flight_with_target(-1.2)
    assert f.set_velocity_world([0.5, 0.25])          # world x north, y west
    kind, pos, vel = f._offboard_blocking.sent[-1]
    assert kind == "position_velocity" and pos[2] == pytest.approx(-1.2)
    assert vel == pytest.approx((0.5, -0.25, 0.0))
    t = threading.Thread(target=f.watchdog_zero, args=("test stall",))
    t.start()
    t.join(5)
    kind, pos, vel = f._offboard_blocking.sent[-1]
    assert kind == "position_velocity" and pos[2] == pytest.approx(-1.2) and vel == (0.0, 0.0, 0.0)
    assert not f.set_velocity_world([1.0, 0.0])       # the gate stays shut after the watchdog


def test_before_the_target_is_known_setpoints_are_velocity_only():
    f = flight_with_target(None)
    f.hold_velocity()
    assert f._offboard_blocking.sent[-1] == ("velocity", None, (0.0, 0.0, 0.0))


def test_home_down_is_the_median_of_steady_close_pairs():
    from companion.flight.setpoint import HomeDown

    h = HomeDown(samples=5)
    assert h.estimate is None
    for i, noise in enumerate((0.1, -0.1, 0.0, 0.3, -0.05)):
        h.add(-1.0 + noise, 10.0 + i, 1.4 - noise, 10.02 + i, 0.0)   # home at down 0.4
    assert h.estimate == pytest.approx(0.4)
    # a climbing pair (skewed in time) and a pair too far apart are not taken
    assert h.add(-0.5, 20.0, 0.5, 20.05, -0.8) == pytest.approx(0.4)
    assert h.add(-0.5, 21.0, 2.0, 21.3, 0.0) == pytest.approx(0.4)
    # the window moves on: after five new pairs, a new home (PX4 re-homes at arming)
    for i in range(5):
        h.add(-1.0, 30.0 + i, 1.2, 30.0 + i, 0.05)
    assert h.estimate == pytest.approx(0.2)


def test_takeoff_is_reached_above_home_not_at_local_z():
    import numpy as np

    from companion.flight.mavsdk_link import Telemetry, takeoff_reached

    # GPS height: local z reads 1.6 m but the vehicle is 0.9 m above home
    t = Telemetry(position=np.array([0.0, 0.0, 1.6]), landed_state="IN_AIR", relative_alt_m=0.9,
                  flight_mode="TAKEOFF", seen_takeoff_mode=True)
    assert not takeoff_reached(t, 1.5)
    t.relative_alt_m = 1.36
    assert takeoff_reached(t, 1.5)
    # PX4's own takeoff over (TAKEOFF -> HOLD) within its acceptance radius: 0.7 of it will do
    t.relative_alt_m, t.flight_mode = 1.1, "HOLD"
    assert takeoff_reached(t, 1.5)
    t.seen_takeoff_mode = False            # HOLD from before the takeoff command is not its end
    assert not takeoff_reached(t, 1.5)
    t.landed_state = "ON_GROUND"
    t.relative_alt_m = 2.0
    assert not takeoff_reached(t, 1.5)
    # vision only (no global position): local z above the floor
    v = Telemetry(position=np.array([0.0, 0.0, 0.95]), landed_state="IN_AIR")
    assert takeoff_reached(v, 1.0)


def test_the_track_is_the_commanded_velocity_integrated_from_where_the_vehicle_was():
    from companion.flight.setpoint import HorizontalHold

    h = HorizontalHold(max_lead_m=10.0)
    assert h.advance(1.0, -0.5, 100.0, (2.0, 3.0)) == (2.0, 3.0)   # starts where it hovers
    # the first command was in force for 0.1 s, then (0, 2) for 0.2 s
    assert h.advance(0.0, 2.0, 100.1, (2.05, 2.98)) == pytest.approx((2.1, 2.95))
    assert h.advance(0.0, 0.0, 100.3, (2.1, 3.3)) == pytest.approx((2.1, 3.35))
    # a commanded zero holds the track where it is, whatever the vehicle's estimate does
    assert h.advance(0.0, 0.0, 101.3, (2.0, 3.4)) == pytest.approx((2.1, 3.35))


def test_the_track_never_leads_the_vehicle_by_more_than_the_lead():
    from companion.flight.setpoint import HorizontalHold

    h = HorizontalHold(max_lead_m=0.25)
    h.advance(1.0, 0.0, 0.0, (0.0, 0.0))
    # the vehicle did not move in 1 s at 1 m/s: the track stops 0.25 m ahead of it
    assert h.advance(1.0, 0.0, 1.0, (0.0, 0.0)) == pytest.approx((0.25, 0.0))
    # a reversal: the track comes back at the commanded speed from its clamped lead
    assert h.advance(-1.0, 0.0, 1.1, (0.05, 0.0)) == pytest.approx((0.30, 0.0))
    assert h.advance(-1.0, 0.0, 1.4, (0.1, 0.0)) == pytest.approx((0.0, 0.0))
    # sideways too: the lead is a distance, not per axis
    n, e = h.advance(1.0, 1.0, 3.0, (0.0, 0.0))
    assert math.hypot(n, e) == pytest.approx(0.25)


def test_no_position_or_no_lead_means_velocity_only_and_the_track_starts_over():
    from companion.flight.setpoint import HorizontalHold

    h = HorizontalHold(max_lead_m=0.5)
    assert h.advance(1.0, 0.0, 0.0, None) is None
    h.advance(1.0, 0.0, 1.0, (0.0, 0.0))
    assert h.advance(1.0, 0.0, 2.0, (math.nan, 0.0)) is None
    assert h.advance(0.0, 0.0, 3.0, (5.0, 5.0)) == (5.0, 5.0)    # restarted where the vehicle is
    assert HorizontalHold(0.0).advance(1.0, 0.0, 0.0, (1.0, 1.0)) is None
    with pytest.raises(ValueError, match="lead"):
        HorizontalHold(-0.1)


def test_a_track_goes_out_as_the_position_beside_the_velocity():
    sp = compose(0.5, 0.0, 0.0, -1.5, 0.0, (1.25, -2.0))
    assert sp.position_ned == (1.25, -2.0, -1.5)
    sp = compose(0.5, 0.0, 0.1, None, 0.0, (1.25, -2.0))        # no altitude target yet
    n, e, d = sp.position_ned
    assert (n, e) == (1.25, -2.0) and math.isnan(d) and sp.down_m_s == 0.1
    with pytest.raises(ValueError, match="track"):
        compose(0.5, 0.0, 0.0, -1.5, 0.0, (math.nan, 0.0))


def test_in_offboard_the_law_sends_the_track_and_a_failsafe_zero_does_not():
    import threading

    f = flight_with_target(-1.2)
    f._tracking = True                       # as start_offboard leaves it
    f.telemetry.local_ne = (1.0, 2.0)
    f.set_velocity_world([0.5, 0.0])         # world x north
    kind, pos, vel = f._offboard_blocking.sent[-1]
    assert kind == "position_velocity" and pos == pytest.approx((1.0, 2.0, -1.2))
    assert vel == pytest.approx((0.5, 0.0, 0.0))
    f.telemetry.local_ne = (1.01, 2.0)
    f.set_velocity_world([0.5, 0.0])
    kind, pos, vel = f._offboard_blocking.sent[-1]
    assert pos[0] > 1.0 and pos[1] == pytest.approx(2.0)      # the track moves on with the command
    # a failsafe's hold stops the vehicle where its brakes leave it: velocity only
    f.hold_velocity()
    kind, pos, vel = f._offboard_blocking.sent[-1]
    assert vel == (0.0, 0.0, 0.0) and math.isnan(pos[0]) and math.isnan(pos[1]) and pos[2] == pytest.approx(-1.2)
    # the law resumes: the track starts again where the vehicle is
    f.telemetry.local_ne = (1.3, 2.1)
    f.set_velocity_world([0.0, 0.0])
    assert f._offboard_blocking.sent[-1][1][:2] == pytest.approx((1.3, 2.1))
    t = threading.Thread(target=f.watchdog_zero, args=("test stall",))
    t.start()
    t.join(5)
    kind, pos, vel = f._offboard_blocking.sent[-1]
    assert vel == (0.0, 0.0, 0.0) and math.isnan(pos[0]) and math.isnan(pos[1])   # the watchdog's too
