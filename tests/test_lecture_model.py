"""The lecture's 4-DOF model in (theta, s, w, psi) and its constrained forms."""
import numpy as np
import pytest

import butterfly_edu as be
from butterfly_edu.lecture_model import LectureModel

ROBOT = be.ButterflyRobot()
MODEL = LectureModel(ROBOT)
RNG = np.random.default_rng(11)


def random_state(w_scale=3e-3):
    q = np.array([RNG.uniform(-3, 3), RNG.uniform(-0.5, 0.5), RNG.uniform(-w_scale, w_scale), RNG.uniform(-3, 3)])
    dq = RNG.uniform(-2, 2, 4) * np.array([1, 0.1, 0.01, 10])
    return q, dq


def test_free_model_conserves_energy_along_the_flow():
    """Free ball (no contact) and free frame: dE/dt = u theta_d, by a finite difference."""
    for _ in range(10):
        q, dq = random_state()
        u = RNG.uniform(-0.05, 0.05)
        ddq = MODEL.free_dynamics(q, dq, u)
        h = 1e-5
        forward = MODEL.energy(q + h * dq + 0.5 * h * h * ddq, dq + h * ddq)
        backward = MODEL.energy(q - h * dq + 0.5 * h * h * ddq, dq - h * ddq)
        assert (forward - backward) / (2 * h) == pytest.approx(u * dq[0], rel=1e-5, abs=1e-10)


def test_free_ball_falls_with_gravity():
    """With no contact the ball centre accelerates at exactly (0, -g) whatever the frame does."""
    for _ in range(10):
        q, dq = random_state()
        ddq = MODEL.free_dynamics(q, dq, 0.03)
        h = 1e-4
        positions = [MODEL.ball_position(q + k * h * dq + 0.5 * (k * h) ** 2 * ddq) for k in (-1, 0, 1)]
        # Second difference of r along the quadratic path equals r_dd (up to O(h) terms of q_ddd).
        r_dd = (positions[0] - 2 * positions[1] + positions[2]) / h**2
        assert r_dd == pytest.approx(np.array([0.0, -ROBOT.params.gravity]), abs=1e-3)


def test_mass_matrix_derivative_minus_two_c_is_skew():
    """M_dot - 2C is skew-symmetric for the 4-DOF model (w != 0 exercises kappa' terms)."""
    for _ in range(10):
        q, dq = random_state()
        h = 1e-6
        M_dot = (MODEL.M(q + h * dq) - MODEL.M(q - h * dq)) / (2 * h)
        N = M_dot - 2 * MODEL.C(q, dq)
        assert np.allclose(N + N.T, 0, atol=1e-8 * np.abs(MODEL.M(q)).max() * np.abs(dq).max())


def test_sliding_disk_conserves_energy_and_spin():
    """w = 0 without friction: F_n does no work and the ball's absolute spin is constant."""
    for _ in range(10):
        q, dq = random_state()
        q[2] = dq[2] = 0.0
        ddq, forces = MODEL.constrained_dynamics(q, dq, 0.0, constraints=("contact",))
        assert ddq[2] == pytest.approx(0.0, abs=1e-12)
        assert ddq[0] + ddq[3] == pytest.approx(0.0, abs=1e-9)  # J_b (theta_dd + psi_dd) = 0
        h = 1e-5
        forward = MODEL.energy(q + h * dq + 0.5 * h * h * ddq, dq + h * ddq)
        backward = MODEL.energy(q - h * dq + 0.5 * h * h * ddq, dq - h * ddq)
        assert (forward - backward) / (2 * h) == pytest.approx(0.0, abs=1e-10)
        assert "F_n" in forces and "F_t" not in forces


def test_sliding_normal_force_matches_newton():
    """F_n of the sliding disk equals the normal part of m r_dd - m g_vec."""
    for _ in range(10):
        q, dq = random_state()
        q[2] = dq[2] = 0.0
        u = RNG.uniform(-0.05, 0.05)
        ddq, forces = MODEL.constrained_dynamics(q, dq, u, constraints=("contact",))
        h = 1e-4
        positions = [MODEL.ball_position(q + k * h * dq + 0.5 * (k * h) ** 2 * ddq) for k in (-1, 0, 1)]
        r_dd = (positions[0] - 2 * positions[1] + positions[2]) / h**2
        force = ROBOT.params.mass * (r_dd + np.array([0.0, ROBOT.params.gravity]))
        point = ROBOT.curve.at_s(q[1])
        theta = q[0]
        normal = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]]) @ point.normal
        assert force @ normal == pytest.approx(forces["F_n"], rel=1e-4, abs=1e-7)


def test_bad_shapes_and_constraint_names():
    with pytest.raises(ValueError, match=r"\(4, ...\)"):
        MODEL.M([0.0, 0.1])
    with pytest.raises(ValueError, match="unknown constraints"):
        MODEL.constrained_dynamics(np.zeros(4), np.zeros(4), 0.0, constraints=("glue",))


def test_vectorised_over_states():
    q = np.zeros((4, 3))
    q[1] = [0.0, 0.1, 0.2]
    ddq, forces = MODEL.constrained_dynamics(q, np.zeros((4, 3)), 0.0)
    assert ddq.shape == (4, 3) and forces["F_n"].shape == (3,)
    single, single_forces = MODEL.constrained_dynamics(q[:, 1], np.zeros(4), 0.0)
    assert np.allclose(ddq[:, 1], single) and forces["F_t"][1] == pytest.approx(single_forces["F_t"])
