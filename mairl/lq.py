"""The coupled feedback-Nash backward pass of an LQ game, with max-ent policy covariances.

Player i minimizes, over t = 0..T-1 plus a terminal cost at T,

    c_i,t = 1/2 x^T Q_i,t x + l_i,t^T x + sum_j (1/2 u_j^T R_ij,t u_j + r_ij,t^T u_j)

subject to x_{t+1} = A_t x_t + sum_j B_j,t u_j,t. The feedback-Nash equilibrium (Basar & Olsder, Cor. 6.1;
with the linear terms as in DESIGN.md section 2) has u_i,t = -P_i,t x_t - alpha_i,t. The maximum-entropy
equilibrium (Mehr et al., T-RO 2023) has the same means and adds the Gaussian covariance
Sigma_i,t = lambda inv(S_ii,t) with S_ii,t = R_ii,t + B_i,t^T Z_i,t+1 B_i,t.

Shapes: T steps, N players, n joint state dimension, d control dimension per player.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.linalg import _umath_linalg
from scipy.linalg.lapack import dgesv as _gesv


class Repair(StrEnum):
    """How to repair a block S_ii that is not positive definite (the tractability-rationality trick)."""

    EIG_CLIP = "eig_clip"
    """Clip the eigenvalues of S_ii from below at a floor (the smallest eigenvalue of R_ii)."""
    DIAG_SHIFT = "diag_shift"
    """S_ii + (|lambda_min| + shift * mean|diag S_ii|) I, as in the paper's code but scaled by the diagonal."""
    NONE = "none"
    """No repair: a non-positive-definite S_ii is an error."""


@dataclass(frozen=True, eq=False)
class LQGameSolution:
    """Solution of the LQ game. Policy: u_i,t = -P[t, i] x_t - alpha[t, i] + w, w ~ N(0, Sigma[t, i]).

    P: (T, N, d, n) feedback gains.
    alpha: (T, N, d) feedforward terms.
    Sigma: (T, N, d, d) max-ent policy covariances (symmetric positive definite).
    Z: (N, T+1, n, n) value Hessians, V_i,t(x) = 1/2 x^T Z[i, t] x + zeta[i, t]^T x + const.
    zeta: (N, T+1, n) value gradients.
    repaired: (T, N) bool, True where S_ii was not positive definite and was repaired.
    entropy_change: (T, N) [nats] 0.5 log det(Sigma~) - 0.5 log det(lambda |S_ii|^-1) of each repaired block
        (|S_ii| has the absolute eigenvalues of S_ii, since the unrepaired "covariance" is not one); 0 elsewhere.
    """

    P: np.ndarray
    alpha: np.ndarray
    Sigma: np.ndarray
    Z: np.ndarray
    zeta: np.ndarray
    repaired: np.ndarray
    entropy_change: np.ndarray

    @property
    def num_repaired(self) -> int:
        """Number of repaired (t, i) blocks."""
        return int(np.count_nonzero(self.repaired))


def _check(name: str, arr, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(arr, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"solve_lq_game: {name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"solve_lq_game: {name} contains NaN or inf (first at index {tuple(int(k) for k in bad)})")
    return arr


def _not_positive_definite(blocks: np.ndarray) -> np.ndarray:
    """(N, d, d) -> (N,) True where the symmetric part is not positive definite (Cholesky would fail)."""
    if blocks.shape[-1] == 2:
        a, b, c = blocks[:, 0, 0], 0.5 * (blocks[:, 0, 1] + blocks[:, 1, 0]), blocks[:, 1, 1]
        return ~((a > 0) & (a * c - b * b > 0))
    sym = 0.5 * (blocks + np.swapaxes(blocks, -1, -2))
    return np.linalg.eigvalsh(sym)[:, 0] <= 0


def _inv_spd(blocks: np.ndarray) -> np.ndarray:
    """Symmetric inverse of (N, d, d) positive definite blocks (closed form for d = 2)."""
    if blocks.shape[-1] == 2:
        a, b, c = blocks[:, 0, 0], 0.5 * (blocks[:, 0, 1] + blocks[:, 1, 0]), blocks[:, 1, 1]
        det = a * c - b * b
        out = np.empty_like(blocks)
        out[:, 0, 0] = c / det
        out[:, 1, 1] = a / det
        out[:, 0, 1] = out[:, 1, 0] = -b / det
        return out
    inv = np.linalg.inv(0.5 * (blocks + np.swapaxes(blocks, -1, -2)))
    return 0.5 * (inv + np.swapaxes(inv, -1, -2))


def _repair_blocks(
    s_diag: np.ndarray, bad: np.ndarray, r_diag: np.ndarray, repair: Repair, shift: float
) -> tuple[np.ndarray, np.ndarray]:
    """Repair the blocks marked ``bad``. s_diag, r_diag (N, d, d) -> (S~ (N, d, d), entropy change (N,) [nats]).

    The repaired block is symmetric positive definite; blocks not marked bad are returned unchanged.
    """
    sym = 0.5 * (s_diag + np.swapaxes(s_diag, -1, -2))
    eig, vec = np.linalg.eigh(sym)  # (N, d), (N, d, d)
    if repair is Repair.EIG_CLIP:
        r_sym = 0.5 * (r_diag + np.swapaxes(r_diag, -1, -2))
        floor = np.maximum(np.linalg.eigvalsh(r_sym)[:, :1], 1e-9)
        new_eig = np.maximum(eig, floor)
    else:  # DIAG_SHIFT
        scale = np.maximum(np.mean(np.abs(np.diagonal(sym, axis1=-2, axis2=-1)), axis=-1, keepdims=True), 1e-9)
        new_eig = eig + (np.abs(eig[:, :1]) + shift * scale)
    rebuilt = np.einsum("nij,nj,nkj->nik", vec, new_eig, vec)
    fixed = np.where(bad[:, None, None], rebuilt, s_diag)
    # Entropy of N(0, lam M^-1) is 0.5 log det(2 pi e lam M^-1): the change is 0.5 sum log(|eig| / eig~).
    abs_eig = np.maximum(np.abs(eig), 1e-300)
    dh = 0.5 * np.sum(np.log(abs_eig) - np.log(new_eig), axis=-1)
    return fixed, np.where(bad, dh, 0.0)


def solve_lq_game(
    A,
    B,
    Q,
    l,
    R,
    r,
    temperature: float = 1.0,
    repair: Repair | str = Repair.NONE,
    repair_shift: float = 1e-3,
) -> LQGameSolution:
    """Coupled feedback-Nash backward pass with max-ent covariances (DESIGN.md section 2).

    Args:
        A: (T, n, n) state transition.
        B: (T, N, n, d) control matrices, B[t, j] multiplies u_j,t.
        Q: (N, T+1, n, n) state cost Hessians of each player (Q[:, T] is the terminal cost).
        l: (N, T+1, n) state cost gradients.
        R: (N, T, N, d, d) R[i, t, j] is player i's Hessian with respect to u_j at t.
        r: (N, T, N, d) r[i, t, j] is player i's gradient with respect to u_j at t.
        temperature: lambda > 0 [cost units]; Sigma_i = lambda inv(S_ii).
        repair: what to do where S_ii is not positive definite (see :class:`Repair`); applied only there, to
            both the gain solve and the covariance.
        repair_shift: relative extra shift of :attr:`Repair.DIAG_SHIFT`.

    Raises:
        ValueError naming the argument, expected and actual shape for bad shapes or NaN/inf; naming t for a
        singular S, or (t, i) for a non-positive-definite S_ii with ``repair="none"``.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if not (np.isfinite(temperature) and temperature > 0):
        raise ValueError(f"solve_lq_game: temperature must be positive and finite, got {temperature!r}")
    if A.ndim != 3 or A.shape[1] != A.shape[2]:
        raise ValueError(f"solve_lq_game: A must have shape (T, n, n), got {A.shape}")
    T, n, _ = A.shape
    if B.ndim != 4:
        raise ValueError(f"solve_lq_game: B must have shape (T, N, n, d) = ({T}, N, {n}, d), got {B.shape}")
    N, d = B.shape[1], B.shape[3]
    A = _check("A", A, (T, n, n))
    B = _check("B", B, (T, N, n, d))
    Q = _check("Q", Q, (N, T + 1, n, n))
    l = _check("l", l, (N, T + 1, n))
    R = _check("R", R, (N, T, N, d, d))
    r = _check("r", r, (N, T, N, d))
    return _backward_pass(A, B, Q, l, R, r, float(temperature), Repair(repair), float(repair_shift))


def _backward_pass(A, B, Q, l, R, r, temperature: float, repair: Repair, repair_shift: float) -> LQGameSolution:
    """The backward pass of :func:`solve_lq_game` on validated float arrays."""
    T, N, n, d = B.shape
    Q = 0.5 * (Q + np.swapaxes(Q, -1, -2))  # symmetric Hessians keep every Z symmetric without re-symmetrizing
    R = 0.5 * (R + np.swapaxes(R, -1, -2))

    nd = N * d
    P = np.empty((T, N, d, n))
    alpha = np.empty((T, N, d))
    Z = np.empty((N, T + 1, n, n))
    zeta = np.empty((N, T + 1, n))
    repaired = np.zeros((T, N), dtype=bool)
    dh = np.zeros((T, N))
    Sdiag = np.empty((T, N, d, d))  # the (repaired) blocks S_ii
    Z[:, T] = Q[:, T]
    zeta[:, T] = l[:, T]
    idx = np.arange(N)

    # Precomputed for all t: B_i^T, [B_1 .. B_N], R as block-diagonal (N d, N d) matrices.
    BT = np.swapaxes(B, -1, -2)  # (T, N, d, n)
    Bcat = B.transpose(0, 2, 1, 3).reshape(T, n, nd)  # (T, n, N d)
    Rbd = np.zeros((N, T, N, d, N, d))  # Rbd[i, t] = blockdiag_j R[i, t, j]
    Rbd[:, :, idx, :, idx, :] = np.moveaxis(R, 2, 0)
    Rbd = Rbd.reshape(N, T, nd, nd)
    Rii = R[idx, :, idx]  # (N, T, d, d): R[i, t, i]
    Sbd = np.zeros((T, N, d, N, d))  # blockdiag_i R[i, t, i]
    Sbd[:, idx, :, idx, :] = Rii
    Sbd = Sbd.reshape(T, nd, nd)
    rii = r[idx, :, idx]  # (N, T, d)
    rcat = r.reshape(N, T, nd)

    for t in range(T - 1, -1, -1):
        Zt, zt = Z[:, t + 1], zeta[:, t + 1]  # (N, n, n), (N, n)
        BtZ = BT[t] @ Zt  # (N, d, n): B_i^T Z_i
        # S[i, j] = delta_ij R_ii + B_i^T Z_i B_j as one (N d, N d) matrix.
        S = (BtZ @ Bcat[t]).reshape(nd, nd) + Sbd[t]
        S4 = S.reshape(N, d, N, d)
        if d == 2:  # cheap positive-definiteness test of the 2x2 blocks S_ii on diagonal views
            diag, upper = S.diagonal(), S.diagonal(1)
            a, b, c = diag[0::2], upper[0::2], diag[1::2]
            bad = ~((a > 0) & (a * c - b * b > 0))
        else:
            bad = _not_positive_definite(S4[idx, :, idx, :])
        if bad.any():
            if repair is Repair.NONE:
                i_bad = int(np.flatnonzero(bad)[0])
                raise ValueError(
                    f"solve_lq_game: S_ii is not positive definite at t={t}, i={i_bad}; "
                    "use repair='eig_clip' or 'diag_shift'"
                )
            fixed, dh[t] = _repair_blocks(S4[idx, :, idx, :], bad, Rii[:, t], repair, repair_shift)
            S4[idx, :, idx, :] = fixed
            repaired[t] = bad
        Sdiag[t] = S4[idx, :, idx, :]
        rhs = np.empty((N, d, n + 1))
        np.matmul(BtZ, A[t], out=rhs[:, :, :n])  # Y_P[i] = B_i^T Z_i A
        rhs[:, :, n] = (BT[t] @ zt[:, :, None])[:, :, 0] + rii[:, t]  # Y_a[i] = B_i^T zeta_i + r_ii
        _, _, sol, info = _gesv(S, rhs.reshape(nd, n + 1))
        if info != 0:
            raise ValueError(f"solve_lq_game: S is singular at t={t}")
        Pcat = sol[:, :n]  # (N d, n)
        acat = sol[:, n]  # (N d,)
        P[t] = Pcat.reshape(N, d, n)
        alpha[t] = acat.reshape(N, d)

        F = A[t] - Bcat[t] @ Pcat  # (n, n)
        beta = -Bcat[t] @ acat  # (n,)
        RbP = Rbd[:, t] @ Pcat  # (N, N d, n)
        Z[:, t] = F.T @ (Zt @ F) + Q[:, t] + Pcat.T @ RbP  # + sum_j P_j^T R_ij P_j (symmetric: Q, R are)
        PRa = (Rbd[:, t] @ acat - rcat[:, t]) @ Pcat  # (N, n): sum_j P_j^T (R_ij alpha_j - r_ij)
        zeta[:, t] = (zt + (Zt @ beta)) @ F + l[:, t] + PRa
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(alpha))):
        raise ValueError("solve_lq_game: S is numerically singular (non-finite gains)")
    Sigma = temperature * _inv_spd(Sdiag.reshape(T * N, d, d)).reshape(T, N, d, d)
    return LQGameSolution(P=P, alpha=alpha, Sigma=Sigma, Z=Z, zeta=zeta, repaired=repaired, entropy_change=dh)



@dataclass(frozen=True, eq=False)
class LQPolicyBatch:
    """Policies of D same-shaped LQ games solved together (no value functions kept).

    P: (D, T, N, d, n) gains; alpha: (D, T, N, d) feedforward; Sigma: (D, T, N, d, d) covariances;
    ok: (D,) False where the game's S was singular (its entries are then NaN).
    """

    P: np.ndarray
    alpha: np.ndarray
    Sigma: np.ndarray
    ok: np.ndarray


def solve_lq_games_batched(A, B, Q, l, R, r, temperature: float = 1.0, repair: Repair | str = Repair.EIG_CLIP,
                           repair_shift: float = 1e-3) -> LQPolicyBatch:
    """The backward pass of :func:`solve_lq_game` for D games sharing A (T, n, n) and B (T, N, n, d).

    Q (D, N, T+1, n, n), l (D, N, T+1, n), R (D, N, T, N, d, d), r (D, N, T, N, d). The recursion is the same;
    the batch axis is carried through every product, which amortizes numpy's per-call cost when many small
    games are solved at once (inverse RL evaluates hundreds of them). Non-positive-definite blocks S_ii are
    repaired as in :func:`solve_lq_game` (``repair="none"`` marks the game not ok instead of raising).
    """
    repair = Repair(repair)
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    T, N, n, d = B.shape
    D = Q.shape[0]
    nd = N * d
    Q = 0.5 * (Q + np.swapaxes(Q, -1, -2))
    R = 0.5 * (R + np.swapaxes(R, -1, -2))
    idx = np.arange(N)
    BT = np.swapaxes(B, -1, -2)  # (T, N, d, n)
    Bcat = B.transpose(0, 2, 1, 3).reshape(T, n, nd)
    Rbd = np.zeros((D, N, T, N, d, N, d))
    Rbd[:, :, :, idx, :, idx, :] = np.moveaxis(R, 3, 0)  # (N_j, D, N_i, T, d, d)
    Rbd = Rbd.reshape(D, N, T, nd, nd)
    Rii = R[:, idx, :, idx]  # (N, D, T, d, d)
    Sbd = np.zeros((D, T, N, d, N, d))
    Sbd[:, :, idx, :, idx, :] = Rii  # (N, D, T, d, d)
    Sbd = Sbd.reshape(D, T, nd, nd)
    rii = np.moveaxis(r[:, idx, :, idx], 0, 1)  # (D, N, T, d)
    rcat = r.reshape(D, N, T, nd)
    P = np.empty((D, T, N, d, n))
    alpha = np.empty((D, T, N, d))
    Sdiag = np.empty((D, T, N, d, d))
    ok = np.ones(D, dtype=bool)
    Zt, zt = Q[:, :, T], l[:, :, T]  # (D, N, n, n), (D, N, n)
    for t in range(T - 1, -1, -1):
        BtZ = BT[t] @ Zt  # (D, N, d, n)
        S = (BtZ @ Bcat[t]).reshape(D, nd, nd) + Sbd[:, t]
        S4 = S.reshape(D, N, d, N, d)
        blocks = np.moveaxis(S4[:, idx, :, idx, :], 0, 1)  # (D, N, d, d)
        bad = _not_positive_definite(blocks.reshape(D * N, d, d)).reshape(D, N)
        if bad.any():
            if repair is Repair.NONE:
                ok &= ~bad.any(axis=1)
            else:
                fixed, _ = _repair_blocks(blocks.reshape(D * N, d, d), bad.reshape(-1),
                                          np.moveaxis(Rii[:, :, t], 0, 1).reshape(D * N, d, d), repair, repair_shift)
                blocks = fixed.reshape(D, N, d, d)
                S4[:, idx, :, idx, :] = np.moveaxis(blocks, 1, 0)
        Sdiag[:, t] = blocks
        rhs = np.empty((D, N, d, n + 1))
        rhs[..., :n] = BtZ @ A[t]
        rhs[..., n] = (BT[t] @ zt[..., None])[..., 0] + rii[:, :, t]
        try:
            sol = np.linalg.solve(S, rhs.reshape(D, nd, n + 1))
        except np.linalg.LinAlgError:  # some game is singular: solve one by one to find it
            sol = np.full((D, nd, n + 1), np.nan)
            for k in range(D):
                try:
                    sol[k] = np.linalg.solve(S[k], rhs[k].reshape(nd, n + 1))
                except np.linalg.LinAlgError:
                    ok[k] = False
        Pcat, acat = sol[..., :n], sol[..., n]  # (D, nd, n), (D, nd)
        P[:, t] = Pcat.reshape(D, N, d, n)
        alpha[:, t] = acat.reshape(D, N, d)
        F = A[t] - Bcat[t] @ Pcat  # (D, n, n)
        beta = -(Bcat[t] @ acat[..., None])[..., 0]  # (D, n)
        RbP = Rbd[:, :, t] @ Pcat[:, None]  # (D, N, nd, n)
        Fb = F[:, None]
        Znew = np.swapaxes(Fb, -1, -2) @ (Zt @ Fb) + Q[:, :, t] + np.swapaxes(Pcat, -1, -2)[:, None] @ RbP
        PRa = ((Rbd[:, :, t] @ acat[:, None, :, None])[..., 0] - rcat[:, :, t])[..., None, :] @ Pcat[:, None]
        zt = ((zt + (Zt @ beta[:, None, :, None])[..., 0])[..., None, :] @ Fb)[..., 0, :] + l[:, :, t] \
            + PRa[..., 0, :]
        Zt = Znew
    ok &= np.all(np.isfinite(P.reshape(D, -1)), axis=1) & np.all(np.isfinite(alpha.reshape(D, -1)), axis=1)
    Sd = np.where(ok[:, None, None, None, None], Sdiag, np.eye(d))
    Sigma = temperature * _inv_spd(Sd.reshape(-1, d, d)).reshape(D, T, N, d, d)
    return LQPolicyBatch(P=P, alpha=alpha, Sigma=Sigma, ok=ok)


@dataclass(frozen=True, eq=False)
class OwnControlBatch:
    """Policies of D same-shaped LQ games whose control costs are each player's own (R_ij = 0 and r_ij = 0 for
    j != i, R_ii = c_i I), solved together by :func:`solve_double_integrator_games`. Time-major for the forward
    pass.

    P: (T, D, N d, n) gains; alpha: (T, D, N d) feedforward; Sigma: (T, D, N, d, d) covariances;
    repaired: (D,) repaired blocks S_ii per game; ok: (D,) False where S was singular or the gains not finite
    (that game's entries are then meaningless).
    """

    P: np.ndarray
    alpha: np.ndarray
    Sigma: np.ndarray
    repaired: np.ndarray
    ok: np.ndarray


def component_major(num_agents: int) -> np.ndarray:
    """The state permutation of :func:`solve_double_integrator_games`: index (n,) of the agent-major joint state
    (p_1, v_1, ..., p_N, v_N) at each component-major position (p_1 .. p_N, v_1 .. v_N), i.e.
    x_component_major = x_agent_major[component_major(N)]."""
    k = np.arange(num_agents)
    return np.concatenate([(4 * k[:, None] + np.arange(2)).reshape(-1),
                           (4 * k[:, None] + 2 + np.arange(2)).reshape(-1)])


def solve_double_integrator_games(dt: float, Z_T: np.ndarray, q_index: np.ndarray, q_values: np.ndarray,
                                  l: np.ndarray, c: np.ndarray, r: np.ndarray, temperature: float = 1.0,
                                  repair: Repair | str = Repair.EIG_CLIP, repair_shift: float = 1e-3,
                                  players: np.ndarray | None = None) -> OwnControlBatch:
    """The backward pass of :func:`solve_lq_game` for D games of N double-integrator agents (u_i enters p_i with
    dt^2 / 2 and v_i with dt) whose control costs are each player's own (R_ij = 0, r_ij = 0 for j != i,
    R_ii = c_i I: the games whose only control feature is effort, where sum_j P_j^T R_ij P_j = c_i P_i^T P_i),
    batched, in the component-major state layout x = (p_1 .. p_N, v_1 .. v_N)
    (:func:`component_major`): A = [[I, dt I], [0, I]] and B = [dt^2 / 2 I; dt I], so every product by A or B is
    a sum of two contiguous halves instead of a dense matrix product.

    c (D, N): R_ii = c_i I. players: None (every player of every game) or (M,) the flat indices game * N + i of
    the players that have costs; every other player (padding) has Q = 0, l = 0, r = 0, hence zero value
    functions, gains and feedforward, and is carried only as its rows c_i I of S. Z_T (M, n, n) (or (D, N, n, n)
    without players): terminal state Hessians of those players; q_index (L,) distinct flat indices into their
    (M, n, n) Hessians and q_values (T, L) the values there of Q at t = 0..T-1 (the features' sparse agent-local
    and pair blocks; every other entry is zero); l (T+1, M, n), r (T, M, 2) (or (T+1, D, N, n), (T, D, N, 2));
    all states component-major. The gains P (T, D, N d, n) are returned in the same layout.

    Per step, with Y_i = B^T Z_i A and S~_i = B^T Z_i B + R_i: the gains solve S [P; alpha] = [Y; B^T zeta + r]
    with row-block i from player i, and the value Hessian is Z_i <- A^T Z_i A + H_i + H_i^T,
    H_i = P^T (S~_i P / 2 - Y_i), which is F^T Z_i F + P^T R_i P for the closed loop F = A - B P (the quantity of
    solve_lq_game, with fewer flops and exactly symmetric).

    The blocks S_ii are positive definite whenever every Z_i is positive semi-definite (c_i > 0), which PSD
    Gauss-Newton Hessians keep; so the pass runs without the per-step test and checks all blocks at the end; only
    if some block is not positive definite is it re-run with the test and repair at every step (the same result
    as testing throughout).
    """
    D, N = c.shape
    n = Z_T.shape[-1]
    if players is None:
        players = np.arange(D * N)
        Z_T, l, r = Z_T.reshape(D * N, n, n), l.reshape(l.shape[0], D * N, n), r.reshape(r.shape[0], D * N, 2)
    args = (dt, Z_T, q_index, q_values, l, c, r, temperature, Repair(repair), repair_shift, players)
    out = _double_integrator_pass(*args, check=False)
    return out if out is not None else _double_integrator_pass(*args, check=True)


def _batched_solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """numpy.linalg.solve's LAPACK kernel (dgesv per matrix) called directly on (D, k, k) and (D, k, m) float
    arrays, without the wrapper's checks: the same results for regular systems, NaN where a system is singular
    (instead of a LinAlgError for the whole stack)."""
    return _umath_linalg.solve(a, b, signature="dd->d")


def _pd2(blocks: np.ndarray) -> np.ndarray:
    """(..., 2, 2) -> (...) True where the block is positive definite by its upper triangle (solve_lq_game's
    test: a > 0 and a c - b^2 > 0 with b the upper off-diagonal entry)."""
    a, b, cc = blocks[..., 0, 0], blocks[..., 0, 1], blocks[..., 1, 1]
    return (a > 0) & (a * cc - b * b > 0)


def _double_integrator_pass(dt, Z_T, q_index, q_values, l, c, r, temperature: float, repair: Repair,
                            repair_shift: float, players: np.ndarray, check: bool) -> OwnControlBatch | None:
    """The recursion of :func:`solve_double_integrator_games` over the M players with costs; check=False: no
    per-step test, None if a block S_ii turns out not to be positive definite."""
    T = r.shape[0]
    D, N = c.shape
    M, n = l.shape[1:]
    d = 2
    nd = N * d  # = n / 2: the position half of the state
    h, h2 = float(dt), 0.5 * float(dt) ** 2
    game, own_i = np.divmod(players, N)  # (M,) each player's game and index in it
    ar = np.arange(M)
    idx = np.arange(N)
    S0 = np.zeros((D, nd * nd))  # blockdiag R_ii: the rows of every player without costs stay these
    S0[:, np.arange(nd) * (nd + 1)] = np.repeat(c, d, axis=1)
    cp = c.reshape(-1)[players]  # (M,)
    own = cp[:, None, None] * np.eye(d)  # (M, d, d)
    P = np.empty((T, D, nd, n))
    alpha = np.empty((T, D, nd))
    Sall = np.empty((T, D, nd, nd))  # the (repaired) S of every step, for the covariances
    repaired = np.zeros(D, dtype=np.int64)
    ok = np.ones(D, dtype=bool)
    own_full = np.zeros((M, 1, nd))  # P_i^T v_i as a row times P: v_i at player i's own columns
    own_cols = own_full.reshape(M, N, d)
    rhs = np.zeros((D * N, d, n + 1))
    Zt, zt = Z_T, l[T]
    for t in range(T - 1, -1, -1):
        BtZ = h2 * Zt[:, :nd] + h * Zt[:, nd:]  # B^T Z_i (M, N d, n)
        Sf = h2 * BtZ[..., :nd] + h * BtZ[..., nd:]  # B^T Z_i B (M, N d, N d)
        btz = h2 * zt[..., :nd] + h * zt[..., nd:]  # B^T zeta_i (M, N d)
        YB = np.concatenate([BtZ, btz[..., None]], axis=-1)  # [B^T Z_i A | B^T zeta_i]: velocity cols += dt pos
        YB[..., nd:n] += h * BtZ[..., :nd]
        S = S0.copy()
        S.reshape(D * N, d, nd)[players] += Sf.reshape(M, N, d, nd)[ar, own_i]  # row block i from player i
        S = S.reshape(D, nd, nd)
        if check:
            S4 = S.reshape(D, N, d, N, d)
            blocks = S4[:, idx, :, idx, :]  # (N, D, d, d)
            bad = ~_pd2(blocks)
            if bad.any():
                if repair is Repair.NONE:
                    ok &= ~bad.any(axis=0)
                else:
                    r_diag = c.T.reshape(N * D)[:, None, None] * np.eye(d)
                    fixed, _ = _repair_blocks(blocks.reshape(N * D, d, d), bad.reshape(-1), r_diag, repair,
                                              repair_shift)
                    S4[:, idx, :, idx, :] = fixed.reshape(N, D, d, d)
                    repaired += bad.sum(axis=0)
        Sall[t] = S
        rhs[players] = YB.reshape(M, N, d, n + 1)[ar, own_i]
        rhs[players, :, n] += r[t]  # + r_ii
        with np.errstate(all="ignore"):  # numpy.linalg.solve's kernel: a singular game's entries come out NaN
            sol = _batched_solve(S, rhs.reshape(D, nd, n + 1))  # (that game fails the finiteness test below)
        Pc, ac = sol[..., :n], sol[..., n]  # (D, N d, n), (D, N d)
        P[t], alpha[t] = Pc, ac
        Pg, ag = Pc[game], ac[game]  # (M, N d, n), (M, N d): the gains each player's value sees
        # value Hessians: A^T Z A + H + H^T, H = P^T (S~ P / 2 - Y)
        Sf.reshape(M, N, d, N, d)[ar, own_i, :, own_i, :] += own  # S~_i = B^T Z_i B + R_i (own block)
        U = 0.5 * (Sf @ Pg) - YB[..., :n]  # (M, N d, n)
        H = np.swapaxes(Pg, -1, -2) @ U  # (M, n, n)
        AZA = Zt.copy()
        AZA[:, nd:] += h * Zt[:, :nd]  # velocity rows += dt position rows
        AZA[..., nd:] += h * AZA[..., :nd]  # velocity columns += dt position columns
        AZA += H
        AZA += np.swapaxes(H, -1, -2)
        AZA.reshape(-1)[q_index] += q_values[t]
        # value gradients: F^T (zeta + Z beta) + l + P_i^T (c_i alpha_i - r_i), beta = -B alpha
        w = zt - (ag[:, None, :] @ BtZ)[:, 0, :]  # zeta_i - Z_i B alpha (Z symmetric: (B^T Z)^T)
        own_cols[ar, own_i] = cp[:, None] * ag.reshape(M, N, d)[ar, own_i] - r[t]
        row = own_full - (h2 * w[..., :nd] + h * w[..., nd:])[:, None, :]  # v_i - B^T w
        w[..., nd:] += h * w[..., :nd]  # A^T w
        zt = w + (row @ Pg)[:, 0, :] + l[t]
        Zt = AZA
    blocks = Sall.reshape(T, D, N, d, N, d)[:, :, idx, :, idx, :]  # (N, T, D, d, d)
    if not check and not _pd2(blocks).all():
        return None
    ok &= np.all(np.isfinite(P.reshape(T, D, -1)), axis=(0, 2)) & np.all(np.isfinite(alpha), axis=(0, 2))
    Sd = np.where(ok[None, None, :, None, None], blocks, np.eye(d))
    Sigma = temperature * _inv_spd(Sd.reshape(-1, d, d)).reshape(N, T, D, d, d).transpose(1, 2, 0, 3, 4)
    return OwnControlBatch(P=P, alpha=alpha, Sigma=Sigma, repaired=repaired, ok=ok)
