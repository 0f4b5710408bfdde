"""The double integrator: exact discretization and joint stacking."""

import numpy as np
import pytest

from mairl.dynamics import DoubleIntegrator, agent_slice


def test_constant_acceleration_from_rest_covers_half_a_t_squared():
    dyn = DoubleIntegrator(dt=0.1)
    controls = np.tile([1.0, -0.5], (20, 1, 1))  # 2 s at (1, -0.5) m/s^2
    states = dyn.rollout(np.zeros((1, 4)), controls)
    np.testing.assert_allclose(states[-1, 0, :2], [2.0, -1.0], atol=1e-12)  # a t^2 / 2
    np.testing.assert_allclose(states[-1, 0, 2:], [2.0, -1.0], atol=1e-12)  # a t


def test_constant_velocity_is_the_zero_control_rollout():
    dyn = DoubleIntegrator(dt=0.4)
    x0 = np.array([[0.0, 1.0, 1.3, 0.0], [2.0, 2.0, -0.5, 0.7]])
    np.testing.assert_allclose(dyn.constant_velocity(x0, 12), dyn.rollout(x0, np.zeros((12, 2, 2))), atol=1e-12)
    np.testing.assert_allclose(dyn.constant_velocity(x0, 12)[-1, 0, :2], [1.3 * 4.8, 1.0], atol=1e-12)


def test_joint_matrices_stack_agents_independently():
    dyn = DoubleIntegrator(dt=0.2)
    A, B = dyn.joint(3)
    assert A.shape == (12, 12) and B.shape == (3, 12, 2)
    a1, b1 = dyn.agent_matrices()
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(3, 4)), rng.normal(size=(3, 2))
    joint_next = A @ x.reshape(12) + sum(B[i] @ u[i] for i in range(3))
    np.testing.assert_allclose(joint_next.reshape(3, 4), dyn.step(x, u), atol=1e-12)
    for i in range(3):
        np.testing.assert_array_equal(B[i][agent_slice(i)], b1)
        assert np.count_nonzero(B[i]) == np.count_nonzero(b1)
    np.testing.assert_array_equal(A[agent_slice(1), agent_slice(1)], a1)


@pytest.mark.parametrize("dt", [0.0, -0.1, float("nan")])
def test_bad_time_step_is_rejected(dt):
    with pytest.raises(ValueError, match="dt"):
        DoubleIntegrator(dt)
