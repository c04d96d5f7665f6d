"""Delay compensation (companion.control.delay) and the delay margins (companion.control.margins):
each equation against an independent computation that fails when it is wrong."""

import math

import numpy as np
import pytest

from companion.control.delay import (CommandHistory, CompensationParams, CurvatureEstimate,
                                     Predictor, extrapolate_neighbours, gradient_taper,
                                     speed_for_distance, stopping_distance)
from companion.control.margins import delay_margin, formation_gain, gradient_gain, tick_coefficient
from companion.control.graph import all_to_all
from companion.control.safety import braking_factor
from companion.sim.dynamics import Dynamics

DT = 0.02


def _fly(commands, delay_s, lag_s, dt=DT):
    """The simulator's own vehicle (dead time + first-order lag), flown with the given commands
    (S, 2): positions (S + 1, 2) and velocities (S + 1, 2) before each step."""
    dyn = Dynamics(dt, (2, 1), lag_s=lag_s, delay_s=delay_s)
    pos = np.zeros((2, 1))
    out_p, out_v = [pos[:, 0].copy()], [dyn.velocity[:, 0].copy() if np.ndim(dyn.velocity) else np.zeros(2)]
    for c in commands:
        pos = dyn.step(pos, np.asarray(c, dtype=float).reshape(2, 1))
        out_p.append(pos[:, 0].copy())
        out_v.append(np.asarray(dyn.velocity)[:, 0].copy())
    return np.array(out_p), np.array(out_v)


@pytest.mark.parametrize("delay_s, lag_s", [(0.0, 0.0), (0.3, 0.0), (0.7, 0.3), (0.2, 0.1)])
def test_P1_predicts_where_the_vehicle_will_be_when_the_command_acts(delay_s, lag_s):
    """(P1) against the vehicle itself: r(t + H) from r(t), v(t) and the commands already sent,
    whatever comes after (the commands after t cannot act before t + H). A fine step, so that
    the simulator's discretisation of the lag stays below the tolerance."""
    dt = 0.002
    rng = np.random.default_rng(3)
    steps = 1000
    cmds = np.repeat(rng.uniform(-1.5, 1.5, (steps // 50, 2)), 50, axis=0)
    pos, vel = _fly(cmds, delay_s, lag_s, dt)
    p = CompensationParams(estimate=False, prior_delay_s=delay_s, prior_lag_s=lag_s)
    pred = Predictor.initial(p, (1,), dt)
    H = int(round(delay_s / dt))
    errs = []
    for k in range(steps - H - 1):
        t = k * dt
        # what the predictor knows at tick k: the commands before k, the state at k; the
        # velocity the vehicle flies during step k is set by commands up to k - H
        at = pred.predict(t, pos[k].reshape(2, 1), vel[k].reshape(2, 1) if k else None)
        pred.history.push(t, cmds[k].reshape(2, 1))
        errs.append(np.abs(at[:, 0] - pos[k + H]).max())
    assert max(errs[H + 1:]) < 2e-3, max(errs[H + 1:])


def test_P1_without_prediction_would_be_wrong_by_the_distance_in_flight():
    """The check above can fail: predicting with the wrong dead time misses by about v * dH."""
    cmds = np.tile([1.0, 0.0], (100, 1))
    pos, vel = _fly(cmds, 0.5, 0.0)
    pred = Predictor.initial(CompensationParams(estimate=False, prior_delay_s=0.2, prior_lag_s=0.0),
                             (1,), DT)
    for k in range(60):
        at = pred.predict(k * DT, pos[k].reshape(2, 1), vel[k].reshape(2, 1))
        pred.history.push(k * DT, cmds[k].reshape(2, 1))
    assert abs(at[0, 0] - pos[59 + 25][0]) == pytest.approx(0.3, abs=0.03)


@pytest.mark.parametrize("delay_s, lag_s", [(0.3, 0.0), (0.7, 0.3), (0.1, 0.1), (1.0, 0.2)])
def test_P2_measures_the_dead_time_and_lag_from_manoeuvres(delay_s, lag_s):
    rng = np.random.default_rng(int(delay_s * 10))
    steps = 800
    # a manoeuvre every half second, held in between (what a formation and a gradient do)
    cmds = np.repeat(rng.uniform(-1, 1, (steps // 25, 2)), 25, axis=0)
    pos, vel = _fly(cmds, delay_s, lag_s)
    pred = Predictor.initial(CompensationParams(prior_delay_s=0.1, prior_lag_s=0.2), (1,), DT)
    for k in range(steps):
        pred.observe(k * DT, vel[k].reshape(2, 1))
        pred.history.push(k * DT, cmds[k].reshape(2, 1))
    assert pred.lag_s[0] == pytest.approx(lag_s, abs=0.051)
    assert pred.delay_s[0] == pytest.approx(delay_s, abs=0.03)


def test_P2_keeps_the_prior_while_nothing_manoeuvres():
    pred = Predictor.initial(CompensationParams(prior_delay_s=0.25, prior_lag_s=0.1), (1,), DT)
    for k in range(-100, 0):  # cruising before the estimator listens
        pred.history.push(k * DT, np.array([[0.5], [0.0]]))
    for k in range(300):
        pred.observe(k * DT, np.array([[0.5], [0.0]]))
        pred.history.push(k * DT, np.array([[0.5], [0.0]]))
    assert pred.delay_s[0] == pytest.approx(0.25, abs=0.011)
    assert pred.lag_s[0] == pytest.approx(0.1)


def test_history_integral_is_piecewise_constant_and_starts_at_rest():
    h = CommandHistory(1.0, 0.1, (1,), np.array([0.0]))
    h.push(0.0, np.array([[1.0], [0.0]]))
    h.push(0.5, np.array([[-2.0], [1.0]]))
    x, _ = h.state_at(np.array([0.8]))
    assert x[:, 0] == pytest.approx([0.5 - 0.6, 0.3])
    x0, _ = h.state_at(np.array([-3.0]))
    assert np.all(x0 == 0.0)
    with pytest.raises(ValueError):
        h.push(0.4, np.zeros((2, 1)))


def test_P3_extrapolation_is_bounded_by_its_horizon():
    pred = np.zeros((2, 2, 1))
    v = np.ones((2, 2, 1))
    out = extrapolate_neighbours(pred, v, np.array([[0.1], [5.0]]), 0.5)
    assert out[0, :, 0] == pytest.approx([0.1, 0.5])


def test_stopping_distance_and_its_inverse():
    for v, H, a in [(1.5, 0.7, 2.0), (0.3, 0.0, 1.0), (2.0, 1.2, 3.0)]:
        d = stopping_distance(v, H, a)
        assert d == pytest.approx(v * H + v * v / (2 * a))
        assert float(speed_for_distance(d, H, a)) == pytest.approx(v)
    assert float(speed_for_distance(-1.0, 0.5, 2.0)) == 0.0


def braking_limit(v, *args, **kw):
    return v * braking_factor(v, *args, **kw)


def test_braking_limit_slows_to_the_stopping_speed_and_never_turns_round():
    v = np.array([[1.0], [0.0]])
    to = np.array([[[2.0]], [[0.0]]])  # hazard straight ahead in +x, 2 m
    out = braking_limit(v, to, np.array([[0.1]]), np.ones((1, 1)), np.array([0.5]), 2.0, 1)
    allowed = float(speed_for_distance(0.1, 0.5, 2.0))
    assert out[0, 0] == pytest.approx(allowed) and out[1, 0] == 0.0
    away = braking_limit(-v, to, np.array([[0.1]]), np.ones((1, 1)), np.array([0.5]), 2.0, 1)
    assert np.array_equal(away, -v)
    # five hazards ahead: still only slowed, not reversed
    many = np.repeat(to, 5, axis=1)
    out = braking_limit(v, many, np.full((5, 1), 0.1), np.ones((5, 1)), np.array([0.5]), 2.0, 1)
    assert out[0, 0] == pytest.approx(allowed)
    # a hazard flying along at the same velocity is no hazard
    along = braking_limit(v, to, np.array([[0.1]]), np.ones((1, 1)), np.array([0.5]), 2.0, 1,
                          hazard_v=np.array([[[1.0]], [[0.0]]]))
    assert np.array_equal(along, v)


def test_gradient_taper_is_continuous_and_only_acts_near_the_target():
    g = np.stack([np.linspace(0, 2, 201), np.zeros(201)])
    f = gradient_taper(g, 1.8, np.full(201, 2.0), np.full(201, 0.7), np.full(201, 0.3))
    width = 2 * 1.8 * 2.0 * 1.0
    assert np.all(np.diff(f) >= 0) and f[0] == 0.0
    assert np.all(f[g[0] >= width] == 1.0)
    assert np.max(np.abs(np.diff(f))) <= 0.01 / width + 1e-12


def test_curvature_estimate_recovers_2P_of_the_quadratic_signal_and_ignores_turning():
    c = CurvatureEstimate((1,))
    P = np.diag([1.0, 1.0])
    for k in range(10):
        r = np.array([[0.1 * k], [0.0]])  # straight toward the target
        g = -2 * P @ (r[:, 0] - np.array([6.0, 0.0]))
        c.update(np.array([True]), r, g.reshape(2, 1), np.array([True]))
    assert c.value[0] == pytest.approx(2.0)
    # the estimate turning at constant magnitude (a formation forming) is not curvature
    t = CurvatureEstimate((1,))
    for k in range(10):
        a = 0.5 * k
        t.update(np.array([True]), np.array([[0.05 * k], [0.0]]),
                 np.array([[math.cos(a)], [math.sin(a)]]), np.array([True]))
    assert t.value[0] == pytest.approx(0.0, abs=1e-12)


def _delayed_integrator_peak(gain, lag_s, delay_s, seconds=40.0, dt=0.001):
    """|x| late in a run of x' = v, tau_l v' = -gain x(t - delay) - v from x = 1."""
    n = int(round(delay_s / dt))
    xs = [1.0] * (n + 1)
    v = 0.0
    for _ in range(int(seconds / dt)):
        u = -gain * xs[-1 - n]
        v = u if lag_s == 0 else v + dt / lag_s * (u - v)
        xs.append(xs[-1] + dt * v)
    return max(abs(x) for x in xs[-int(5 / dt):])


@pytest.mark.parametrize("gain, lag_s", [(6.0, 0.0), (3.0, 0.3), (1.0, 0.2)])
def test_M1_delay_margin_separates_stable_from_unstable(gain, lag_s):
    m = delay_margin(gain, lag_s)
    assert _delayed_integrator_peak(gain, lag_s, 0.8 * m) < 0.5
    assert _delayed_integrator_peak(gain, lag_s, 1.2 * m) > 1.0


def test_M1_without_lag_is_pi_over_2k_and_the_gains():
    assert delay_margin(6.0) == pytest.approx(math.pi / 12)
    assert formation_gain(5.0, all_to_all(6)) == pytest.approx(30.0)
    assert gradient_gain(1.8, 2.0, "saturate", 0.1) == pytest.approx(36.0)
    assert gradient_gain(1.8, 2.0, "selective", 0.1) == pytest.approx(3.6)
    assert math.isinf(gradient_gain(1.8, 2.0, "always", 0.1))
    assert tick_coefficient(5.0, 0.02, 11) == pytest.approx(1.1)


def test_M2_one_tick_late_consensus_is_unstable_past_a_equal_1():
    """x_{k+1} = x_k - a (x_k - x_{k-1}) settles for a < 1 and diverges for a > 1."""
    def late(a):
        x_prev, x = 0.0, 1.0
        for _ in range(400):
            x, x_prev = x - a * (x - x_prev), x
        return abs(x - x_prev)
    assert late(0.9) < 1e-3
    assert late(1.1) > 1.0



def _formation_scale(model_error_s, beta=5.0, neighbours=5, tick_s=0.04):
    params = CompensationParams(prior_delay_s=0.3, prior_lag_s=0.2, estimate=False,
                                model_error_s=model_error_s)
    pred = Predictor.initial(params, (1,), tick_s)
    pred.history.push(0.0, np.zeros((2, 1)))
    return float(pred.formation_scale(tick_s, beta, np.ones((neighbours, 1)), 1)[0])


def test_P4_formation_gain_is_capped_by_the_tick_period_and_by_the_model_error():
    # beta (deg + 1) = 30 /s on six agents all to all
    assert _formation_scale(0.0) == pytest.approx((1 / 0.04) / 30.0)
    assert _formation_scale(0.01) == pytest.approx((1 / 0.04) / 30.0)  # the tick is the tighter
    assert _formation_scale(0.1) == pytest.approx(1 / (2 * 0.1) / 30.0)
    assert _formation_scale(0.1, beta=0.1) == 1.0  # a gain under both caps is left alone
    assert _formation_scale(0.1, beta=5.0, neighbours=0) == 1.0  # alone: k = beta


def test_P4_capped_formation_gain_rests_with_a_predictor_wrong_by_the_model_error():
    """What remains of the loop when the predictor misjudges its horizon by e is an integrator
    behind that much dead time: the capped gain rests, the tick-only cap rings."""
    e = 0.1
    capped = 30.0 * _formation_scale(e)
    assert capped * e == pytest.approx(0.5)
    assert _delayed_integrator_peak(capped, 0.0, e) < 0.05
    tick_only = 30.0 * _formation_scale(0.0)
    assert _delayed_integrator_peak(tick_only, 0.0, e) > 1.0


def _measured_model_error(true_delay_s, true_lag_s, resolution_s, seconds=20.0, dt=0.04):
    """(P5) after flying a manoeuvring command through the simulator's own vehicle."""
    dyn = Dynamics(dt, (2, 1), lag_s=true_lag_s, delay_s=true_delay_s)
    pred = Predictor.initial(CompensationParams(resolution_s=resolution_s), (1,), dt)
    pos = np.zeros((2, 1))
    for k in range(int(seconds / dt)):
        t = k * dt
        u = np.array([[math.copysign(1.0, math.sin(1.3 * t))], [math.cos(0.9 * t)]])
        pred.observe(t, np.asarray(dyn.velocity, dtype=float).reshape(2, 1))
        pred.history.push(t, u)
        pos = dyn.step(pos, u)
    return float(pred.model_error_s[0])


def test_P5_model_error_is_small_when_the_model_fits_and_the_misjudgement_when_it_cannot():
    assert _measured_model_error(0.3, 0.2, resolution_s=0.02) < 0.04
    # dead-time candidates 0.2 s apart and a vehicle halfway between two of them: no candidate
    # fits its steps, the best is off by up to 0.1 s, and (P5) says so
    assert 0.04 < _measured_model_error(0.1, 0.0, resolution_s=0.2) < 0.12
