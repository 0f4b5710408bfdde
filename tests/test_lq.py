"""The LQ game backward pass: LQR and DARE for one player, best responses for several, errors."""

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from mairl.dynamics import DoubleIntegrator
from mairl.lq import solve_lq_game, solve_lq_games_batched


def random_lq_game(rng, num_players=2, n=5, d=2, horizon=6, cross=True):
    """A random LQ game with linear terms l, r and cross control costs R_ij (all S_ii positive definite)."""
    A = np.eye(n) + 0.3 * rng.normal(size=(horizon, n, n))
    B = rng.normal(size=(horizon, num_players, n, d))

    def psd(k, *lead):
        m = rng.normal(size=lead + (k, k))
        return m @ np.swapaxes(m, -1, -2) / k

    Q = psd(n, num_players, horizon + 1)
    l = rng.normal(size=(num_players, horizon + 1, n))
    R = psd(d, num_players, horizon, num_players) * (1.0 if cross else 0.0)
    idx = np.arange(num_players)
    R[idx, :, idx] += np.eye(d)  # R_ii positive definite
    r = rng.normal(size=(num_players, horizon, num_players, d))
    return A, B, Q, l, R, r


def soft_best_response(A, B, Q, l, R, r, sol, i, temperature):
    """Player i's max-ent (soft) LQR best response to the others' Gaussian policies from ``sol``.

    Independent of solve_lq_game: player i faces x' = F x + B_i u + c + noise, with the others' controls
    u_j = -P_j x - alpha_j + w_j folded into its dynamics and cost (the noise only adds constants).
    """
    T, N = B.shape[0], B.shape[1]
    others = [j for j in range(N) if j != i]
    Z, z = Q[i, T].copy(), l[i, T].copy()
    out_P, out_a, out_S = [], [], []
    for t in range(T - 1, -1, -1):
        F = A[t] - sum(B[t, j] @ sol.P[t, j] for j in others)
        c = -sum(B[t, j] @ sol.alpha[t, j] for j in others)
        Qx = Q[i, t] + sum(sol.P[t, j].T @ R[i, t, j] @ sol.P[t, j] for j in others)
        qx = l[i, t] + sum(sol.P[t, j].T @ (R[i, t, j] @ sol.alpha[t, j] - r[i, t, j]) for j in others)
        Bi = B[t, i]
        Huu = R[i, t, i] + Bi.T @ Z @ Bi
        Hux = Bi.T @ Z @ F
        hu = r[i, t, i] + Bi.T @ (Z @ c + z)
        K = np.linalg.solve(Huu, Hux)
        k = np.linalg.solve(Huu, hu)
        out_P.append(K)
        out_a.append(k)
        out_S.append(temperature * np.linalg.inv(Huu))
        Z_new = Qx + F.T @ Z @ F - Hux.T @ K
        z = qx + F.T @ (Z @ c + z) - Hux.T @ k
        Z = 0.5 * (Z_new + Z_new.T)
    return np.array(out_P[::-1]), np.array(out_a[::-1]), np.array(out_S[::-1])


def test_one_player_backward_pass_is_finite_horizon_lqr():
    rng = np.random.default_rng(0)
    A, B, Q, l, R, r = random_lq_game(rng, num_players=1, n=4, d=2, horizon=10)
    l[:] = 0.0
    r[:] = 0.0
    sol = solve_lq_game(A, B, Q, l, R, r)
    X = Q[0, -1]
    for t in range(9, -1, -1):  # the textbook Riccati recursion
        K = np.linalg.solve(R[0, t, 0] + B[t, 0].T @ X @ B[t, 0], B[t, 0].T @ X @ A[t])
        np.testing.assert_allclose(sol.P[t, 0], K, rtol=1e-10, atol=1e-12)
        X = Q[0, t] + A[t].T @ X @ (A[t] - B[t, 0] @ K)
        X = 0.5 * (X + X.T)
        np.testing.assert_allclose(sol.Z[0, t], X, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(sol.alpha, 0.0, atol=1e-14)


def test_long_horizon_first_gain_matches_the_discrete_algebraic_riccati_equation():
    a, b = DoubleIntegrator(0.1).agent_matrices()
    q, rr = np.diag([1.0, 2.0, 0.5, 0.3]), np.diag([0.7, 1.1])
    T = 600
    A = np.broadcast_to(a, (T, 4, 4))
    B = np.broadcast_to(b, (T, 1, 4, 2))
    Q = np.broadcast_to(q, (1, T + 1, 4, 4))
    R = np.broadcast_to(rr, (1, T, 1, 2, 2))
    sol = solve_lq_game(A, B, Q, np.zeros((1, T + 1, 4)), R, np.zeros((1, T, 1, 2)))
    X = solve_discrete_are(a, b, q, rr)
    K = np.linalg.solve(rr + b.T @ X @ b, b.T @ X @ a)
    np.testing.assert_allclose(sol.P[0, 0], K, atol=1e-8)
    np.testing.assert_allclose(sol.Z[0, 0], X, rtol=1e-8)


@pytest.mark.parametrize("num_players", [2, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_player_plays_its_soft_best_response(num_players, seed):
    rng = np.random.default_rng(seed)
    A, B, Q, l, R, r = random_lq_game(rng, num_players=num_players)
    temperature = 0.7
    sol = solve_lq_game(A, B, Q, l, R, r, temperature=temperature)
    assert sol.num_repaired == 0
    for i in range(num_players):
        P_i, a_i, S_i = soft_best_response(A, B, Q, l, R, r, sol, i, temperature)
        np.testing.assert_allclose(sol.P[:, i], P_i, atol=1e-9, rtol=1e-9)
        np.testing.assert_allclose(sol.alpha[:, i], a_i, atol=1e-9, rtol=1e-9)
        np.testing.assert_allclose(sol.Sigma[:, i], S_i, atol=1e-9, rtol=1e-9)


def test_without_repair_sigma_is_exactly_the_inverse_of_s_ii():
    rng = np.random.default_rng(5)
    A, B, Q, l, R, r = random_lq_game(rng, num_players=3)
    sol = solve_lq_game(A, B, Q, l, R, r, temperature=2.0, repair="none")
    assert sol.num_repaired == 0 and np.all(sol.entropy_change == 0)
    for t in range(A.shape[0]):
        for i in range(3):
            S_ii = R[i, t, i] + B[t, i].T @ sol.Z[i, t + 1] @ B[t, i]
            np.testing.assert_allclose(sol.Sigma[t, i], 2.0 * np.linalg.inv(S_ii), rtol=1e-12)


def test_the_linear_control_term_shifts_the_feedforward():
    rng = np.random.default_rng(6)
    A, B, Q, l, R, r = random_lq_game(rng, num_players=2)
    with_r = solve_lq_game(A, B, Q, l, R, r)
    without_r = solve_lq_game(A, B, Q, l, R, np.zeros_like(r))
    np.testing.assert_allclose(with_r.P, without_r.P, atol=1e-12)  # r changes only the affine part
    assert np.max(np.abs(with_r.alpha - without_r.alpha)) > 1e-3


def test_repair_makes_every_covariance_positive_definite():
    rng = np.random.default_rng(7)
    A, B, Q, l, R, r = random_lq_game(rng, num_players=2)
    Q[:, -1] -= 6.0 * np.eye(A.shape[1])  # an indefinite terminal cost: S_ii not PD at the last step
    with pytest.raises(ValueError, match=r"not positive definite at t=5"):
        solve_lq_game(A, B, Q, l, R, r, repair="none")
    for repair in ("eig_clip", "diag_shift"):
        sol = solve_lq_game(A, B, Q, l, R, r, repair=repair)
        assert sol.num_repaired >= 1
        np.testing.assert_allclose(sol.Sigma, np.swapaxes(sol.Sigma, -1, -2), atol=1e-12)
        assert np.linalg.eigvalsh(sol.Sigma).min() > 0
        assert np.all(sol.entropy_change[~sol.repaired] == 0)


@pytest.mark.parametrize(
    "name, index, shape",
    [("A", 0, (3, 5, 4)), ("B", 1, (3, 2, 5, 3, 1)), ("Q", 2, (2, 3, 5, 5)), ("l", 3, (2, 4, 6)),
     ("R", 4, (2, 3, 2, 2)), ("r", 5, (2, 3, 2))],
)
def test_bad_shapes_name_the_argument_and_both_shapes(name, index, shape):
    args = list(random_lq_game(np.random.default_rng(8), num_players=2, horizon=3))
    args[index] = np.zeros(shape)
    with pytest.raises(ValueError, match=name) as err:
        solve_lq_game(*args)
    if name != "A":
        assert str(shape) in str(err.value)


@pytest.mark.parametrize("index, name", [(2, "Q"), (3, "l"), (5, "r")])
def test_non_finite_inputs_are_rejected(index, name):
    args = list(random_lq_game(np.random.default_rng(9), num_players=2, horizon=3))
    args[index] = args[index].copy()
    args[index].flat[3] = np.nan
    with pytest.raises(ValueError, match=f"{name} contains NaN"):
        solve_lq_game(*args)


def test_singular_s_names_the_time_step():
    # Scalar players with terminal values -1/2: S = [[0.5, -0.5], [-0.5, 0.5]] is singular, S_ii are not.
    A = np.ones((1, 1, 1))
    B = np.ones((1, 2, 1, 1))
    Q = np.full((2, 2, 1, 1), -0.5)
    R = np.zeros((2, 1, 2, 1, 1))
    R[0, 0, 0] = R[1, 0, 1] = 1.0
    with pytest.raises(ValueError, match="S is singular at t=0"):
        solve_lq_game(A, B, Q, np.zeros((2, 2, 1)), R, np.zeros((2, 1, 2, 1)))


def test_batched_backward_pass_equals_one_game_at_a_time():
    rng = np.random.default_rng(12)
    A, B, _, _, _, _ = random_lq_game(rng, num_players=3, horizon=5)
    games = [random_lq_game(np.random.default_rng(100 + k), num_players=3, horizon=5)[2:] for k in range(4)]
    Q, l, R, r = (np.stack([g[k] for g in games]) for k in range(4))
    batch = solve_lq_games_batched(A, B, Q, l, R, r, temperature=0.5)
    assert batch.ok.all()
    for k in range(4):
        one = solve_lq_game(A, B, Q[k], l[k], R[k], r[k], temperature=0.5)
        np.testing.assert_allclose(batch.P[k], one.P, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(batch.alpha[k], one.alpha, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(batch.Sigma[k], one.Sigma, rtol=1e-10, atol=1e-12)
