import math

import numpy as np
import pytest

from sitl.dynamics import DynamicsSpec, make_dynamics


def run(spec, u, seconds, dt=0.01):
    d = make_dynamics(spec, (0.0, 0.0, 0.0))
    for _ in range(round(seconds / dt)):
        d.step(dt, u)
    return d


def test_single_integrator_moves_exactly_u_t():
    d = run(DynamicsSpec(model="single_integrator"), (1.0, -0.5, 0.2), 2.0)
    np.testing.assert_allclose(d.position, [2.0, -1.0, 0.4], atol=1e-6 + 0.01)  # first half-step ramps
    np.testing.assert_allclose(d.velocity, [1.0, -0.5, 0.2])


def test_first_order_lag_reaches_63_percent_at_its_time_constant():
    d = run(DynamicsSpec(model="first_order", lag_s=0.5), (1.0, 0.0, 0.0), 0.5)
    assert d.velocity[0] == pytest.approx(1 - math.exp(-1), abs=1e-6)
    slow = run(DynamicsSpec(model="first_order", lag_s=1.5), (1.0, 0.0, 0.0), 0.5)
    assert slow.velocity[0] < d.velocity[0]   # a heterogeneous swarm: the hexarotor answers slower


def test_transport_delay_holds_the_command_back():
    spec = DynamicsSpec(model="single_integrator", delay_s=0.7)
    d = run(spec, (1.0, 0.0, 0.0), 0.69)
    assert d.velocity[0] == 0.0 and d.position[0] == 0.0
    d = run(spec, (1.0, 0.0, 0.0), 1.0)
    assert d.velocity[0] == 1.0
    assert d.position[0] == pytest.approx(0.3, abs=0.02)


def test_acceleration_limit_bounds_dv_dt():
    d = run(DynamicsSpec(model="single_integrator", accel_limit=2.0), (10.0, 0.0, 0.0), 1.0)
    assert d.velocity[0] == pytest.approx(2.0, abs=1e-9)


def test_noise_is_on_the_report_not_the_truth():
    d = run(DynamicsSpec(model="single_integrator", noise_std=0.05, seed=3), (0.0, 0.0, 0.0), 0.1)
    samples = np.array([d.measured_position() for _ in range(2000)])
    assert np.all(d.position == 0.0)
    assert samples.std(axis=0) == pytest.approx([0.05] * 3, rel=0.1)


def test_bad_specs_and_commands_are_refused():
    with pytest.raises(ValueError, match="unknown"):
        DynamicsSpec(model="teleport")
    with pytest.raises(ValueError, match="lag_s"):
        DynamicsSpec(model="first_order", lag_s=0.0)
    d = make_dynamics(DynamicsSpec(), (0, 0, 0))
    with pytest.raises(ValueError, match="finite"):
        d.step(0.01, (math.nan, 0, 0))


def test_sensing_delay_reports_the_state_that_old_and_keeps_the_truth():
    d = make_dynamics(DynamicsSpec(model="single_integrator", sense_delay_s=0.2), [0.0, 0.0, 0.0])
    for _ in range(100):                        # 1 s at 1 m/s along x
        d.step(0.01, [1.0, 0.0, 0.0])
    assert d.position[0] == pytest.approx(1.0, abs=0.006)   # trapezoidal: half a step at the start
    assert d.measured_position()[0] == pytest.approx(d.position[0] - 0.2, abs=0.011)
    assert d.measured_velocity()[0] == pytest.approx(1.0)
    for _ in range(30):                         # stopped: the report catches up 0.2 s later
        d.step(0.01, [0.0, 0.0, 0.0])
    assert d.measured_position()[0] == pytest.approx(d.position[0])
    assert d.measured_velocity()[0] == pytest.approx(0.0)
