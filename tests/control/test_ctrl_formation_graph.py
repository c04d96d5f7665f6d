"""Formations [15], [16], [24], the formation term [9], switching 2.3.2, lambda_2, [14]."""

import math

import numpy as np
import pytest

from companion.control import (algebraic_connectivity, all_to_all, convergence_radius,
                               formation_offsets, laplacian, range_graph, rotated_offsets)
from companion.control.formation import formation_velocity, goto_velocity, switched_gain


def test_circle_eq15():
    F = formation_offsets("circle", 6, 0.5)
    i = np.arange(1, 7)
    np.testing.assert_allclose(F, 0.5 * np.stack([np.cos(2 * i * np.pi / 6), np.sin(2 * i * np.pi / 6)], 1))


def test_asymmetric_eq16():
    np.testing.assert_allclose(formation_offsets("asymmetric4", 4, 2.0),
                               [[2.0, 4.0 / 3.0], [1.0, 2.2], [0.0, 0.0], [-1.0, 1.0]])
    with pytest.raises(ValueError):
        formation_offsets("asymmetric4", 3, 1.0)


def test_rotating_circle_eq24():
    F0 = formation_offsets("rotating_circle", 3, 1.0)
    Ft = rotated_offsets(F0, 0.5, 2.0)  # omega t = 1 rad
    i = np.arange(1, 4)
    np.testing.assert_allclose(Ft, np.stack([np.cos(2 * i * np.pi / 3 + 1.0), np.sin(2 * i * np.pi / 3 + 1.0)], 1))


def test_list_formation_checks_rows():
    with pytest.raises(ValueError):
        formation_offsets("list", 3, 1.0, offsets=[[0, 0], [1, 1]])


def test_formation_term_over_the_actual_neighbours():
    e = np.array([[1.0], [0.0]])  # own r - F
    nb_e = np.array([[[0.0], [2.0], [5.0]], [[0.0], [1.0], [5.0]]])
    mask = np.array([[1.0], [1.0], [0.0]])  # third not heard
    u = formation_velocity(2.0, e, nb_e, mask, 1)
    np.testing.assert_allclose(u[:, 0], [-2.0 * ((1 - 0) + (1 - 2)), -2.0 * ((0 - 0) + (0 - 1))])


def test_switching_gain():
    assert switched_gain(5.0, np.array([True, False]), "hard").tolist() == [0.0, 5.0]
    assert switched_gain(5.0, np.array([True, False]), "off").tolist() == [5.0, 5.0]


def test_goto_term():
    np.testing.assert_allclose(goto_velocity(0.5, np.array([[1.0], [2.0]]), (4.0, -1.54))[:, 0],
                               [1.5, -1.77])


def test_lambda2():
    assert algebraic_connectivity(all_to_all(6)) == pytest.approx(6.0)
    path = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]])
    assert algebraic_connectivity(path) == pytest.approx(1.0)
    two = np.zeros((4, 4)); two[0, 1] = two[1, 0] = two[2, 3] = two[3, 2] = 1
    assert algebraic_connectivity(two) == 0.0
    np.testing.assert_allclose(laplacian(path), [[1, -1, 0], [-1, 2, -1], [0, -1, 1]])
    g = range_graph(np.array([[0, 0], [1, 0], [3, 0]]), 1.5)
    assert g.tolist() == [[0, 1, 0], [1, 0, 0], [0, 0, 0]]


def test_convergence_radius_eq14():
    # test 1: 2 * 1.8 * sqrt(6) * 1 / (5 * 6)
    assert convergence_radius(1.8, 5.0, 6, 6.0) == pytest.approx(2 * 1.8 * math.sqrt(6) / 30)
    assert convergence_radius(1.8, 5.0, 6, 0.0) == math.inf


def test_stack_pair_is_np_stack_of_two_rows():
    from companion.control.layout import stack_pair

    a = np.arange(6.0).reshape(2, 3)
    for b in (-a, a > 2.0):
        got = stack_pair(a > 1.0, b) if b.dtype == bool else stack_pair(a, b)
        want = np.stack([a > 1.0, b]) if b.dtype == bool else np.stack([a, b])
        assert got.dtype == want.dtype and np.array_equal(got, want)
