"""Table 1 barrier functions (2.3.3) and the scaling [17], at known points."""

import math

import numpy as np
import pytest

from companion.control import BARRIER_FUNCTIONS, make_barrier

RHO = 0.4
Z = 0.1

EXPECTED = {  # Table 1 evaluated by hand at z = 0.1, rho = 0.4
    "scaled_log": -(0.1 - 0.4) ** 2 * math.log(1 / 0.1),
    "weakly_scaled_log": -abs(0.1 - 0.4) * math.log(1 / 0.1),
    "unscaled_log": -math.log(1 / 0.1),
    "scaled_inverse": -(0.1 - 0.4) ** 2 / 0.1,
    "weakly_scaled_inverse": -abs(0.1 - 0.4) / 0.1,
    "unscaled_inverse": -1 / 0.1,
    "strongly_scaled_inverse": -(0.4 - 0.1) ** 3 / 0.1,
    "strongly_scaled_inverse_squared": -(0.4 - 0.1) ** 4 / 0.1 ** 2,
}


def test_all_eight_table1_functions_are_registered_in_order():
    assert list(BARRIER_FUNCTIONS) == list(EXPECTED)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_value_at_a_known_point(name):
    B = make_barrier(name, RHO, 1e-4, 1e12)
    assert B(np.array([Z]))[0] == pytest.approx(EXPECTED[name], rel=1e-12)


@pytest.mark.parametrize("name", list(EXPECTED))
def test_zero_outside_the_repulsion_region_and_finite_at_zero(name):
    z_min = 1e-4
    B = make_barrier(name, RHO, z_min, 1e12)
    v = B(np.array([RHO, RHO + 0.01, 5.0, 0.0, 1e-300, z_min]))
    assert np.all(v[:3] == 0.0)
    assert np.all(np.isfinite(v))
    # as z -> 0 the value is the capped value at z_min, the most negative one
    assert v[3] == v[4] == v[5] == pytest.approx(BARRIER_FUNCTIONS[name](z_min, RHO))
    zs = np.linspace(z_min, RHO * 0.999, 50)
    assert np.all(B(zs) <= 0.0)


def test_scaled_functions_tend_to_zero_at_rho_continuously():
    for name in ("scaled_log", "weakly_scaled_log", "scaled_inverse", "weakly_scaled_inverse",
                 "strongly_scaled_inverse", "strongly_scaled_inverse_squared"):
        B = make_barrier(name, RHO, 1e-4, 1e12)
        assert abs(B(np.array([RHO - 1e-9]))[0]) < 1e-6


def test_signal_scaling_eq17():
    B = make_barrier("strongly_scaled_inverse_squared", RHO, 1e-4, 1e12)
    J = np.array([-3.0])
    assert B(np.array([Z]), J)[0] == pytest.approx(-(abs(-3.0) + 1) ** 2 * (0.4 - 0.1) ** 4 / 0.1 ** 2)


def test_cap_holds_for_absurd_signal():
    B = make_barrier("unscaled_inverse", RHO, 1e-4, 1e9)
    v = B(np.array([1e-6]), np.array([-1e300]))
    assert np.isfinite(v[0]) and v[0] == -1e9


def test_unknown_name_is_refused_with_the_known_ones():
    with pytest.raises(ValueError, match="strongly_scaled_inverse_squared"):
        make_barrier("strongly_inverse", RHO, 1e-4, 1e9)
