"""Equilibrium and stiffness: residuals, free lengths, K_x against finite differences."""

from __future__ import annotations

import numpy as np
import pytest

from cdpr_damping.statics import (
    cable_wrench,
    equilibrium_from_free_lengths,
    equilibrium_residual,
    stiffness_matrix,
    tension_distribution,
)


def fd_stiffness(robot, x, h=1e-6):
    n = robot.n
    K = np.zeros((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        K[:, j] = -(cable_wrench(robot, x + e) - cable_wrench(robot, x - e)) / (2 * h)
    return K


@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_equilibrium_residual(name, request):
    robot = request.getfixturevalue(name)
    assert np.abs(equilibrium_residual(robot)).max() < 1e-9
    assert robot.tau_e.min() > 0


@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_stiffness_matches_finite_differences(name, request):
    robot = request.getfixturevalue(name)
    K = stiffness_matrix(robot)
    K_fd = fd_stiffness(robot, robot.x_e)
    assert np.abs(K - K_fd).max() <= 1e-6 * np.abs(K).max()


@pytest.mark.parametrize("name", ["planar", "spatial"])
def test_stiffness_away_from_equilibrium(name, request):
    # the analytic derivative holds at any pose (with the non-zero moment term there)
    robot = request.getfixturevalue(name)
    rng = np.random.default_rng(1)
    x = robot.x_e + rng.normal(0, 0.02, robot.n)
    K = stiffness_matrix(robot, x)
    assert np.abs(K - fd_stiffness(robot, x)).max() <= 1e-6 * np.abs(K).max()


def test_stiffness_positive_definite(planar, spatial):
    for robot in (planar, spatial):
        K = stiffness_matrix(robot)
        np.testing.assert_allclose(K, K.T, atol=1e-9 * np.abs(K).max())
        assert np.linalg.eigvalsh(K).min() > 0


def test_free_lengths_closed_form(planar):
    # tau = k_s / l2 (l1 - l2) with l2 = l1 / (1 + tau / k_s)
    from cdpr_damping.kinematics import cable_lengths

    l1 = cable_lengths(planar, planar.x_e)
    np.testing.assert_allclose(planar.k_s / planar.l2 * (l1 - planar.l2), planar.tau_e)


def test_forward_statics_recovers_pose(spatial):
    moved = equilibrium_from_free_lengths(spatial, spatial.l2, x_guess=np.full(6, 0.05))
    np.testing.assert_allclose(moved.x_e, spatial.x_e, atol=1e-9)


def test_forward_statics_shorter_cable_moves_platform(planar):
    l2 = planar.l2.copy()
    l2[0] *= 0.99
    moved = equilibrium_from_free_lengths(planar, l2)
    assert np.abs(equilibrium_residual(moved)).max() < 1e-9
    assert moved.x_e[0] < 0  # pulled towards anchor 1 (at y = -1.5)


def test_redundant_distribution_respects_minimum():
    rng = np.random.default_rng(0)
    W = rng.normal(size=(3, 6))
    t_true = rng.uniform(1, 5, 6)
    w = W @ t_true
    tau = tension_distribution(W, w, tension_min=1.0)
    np.testing.assert_allclose(W @ tau, w, atol=1e-8)
    assert tau.min() >= 1.0 - 1e-9
    # minimum norm among feasible: no better than the feasible t_true
    assert tau @ tau <= t_true @ t_true + 1e-9
