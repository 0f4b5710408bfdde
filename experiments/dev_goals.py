"""Development-split study of the goal posterior and of how the most-likely forecast is formed (issue 15).

The expensive parts of ``mairl_goals`` (the endpoint-trained game weights, every hypothesis' mode mean) are computed
once per development set; the posterior variants are then closed-form scores. For each set
(:func:`mairl.data.development_splits`) it fits the default predictor on the set's fitting windows, solves every
(agent, hypothesis) game of a seeded subsample of the fitting windows (where posterior parameters are fitted) and of
the scored windows, and prints ADE / FDE of the most-likely forecast for each variant of the posterior and of the
point forecast, with cv, the keep-going mode alone and the oracle (best hypothesis per agent) as references.

    python experiments/dev_goals.py --data-dir ../shared/data [--sets ethucy-dev,dense-dev,small-dev]
    python experiments/dev_goals.py --data-dir ../shared/data --study sampling    # best-of-20 (third pass)
    python experiments/dev_goals.py --data-dir ../shared/data --study posterior   # multi-start fit (fourth pass)
    python experiments/dev_goals.py --data-dir ../shared/data --study fifth       # best-of-20 levers (fifth pass)
    python experiments/dev_goals.py --data-dir ../shared/data --study predictor [--config error_scales=2]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pickle
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from mairl.data import development_splits
from mairl.goals import GoalPosterior, GoalSet, frame_key
from mairl.predictors.goals import GoalMixtureConfig, GoalMixturePredictor


@dataclass
class Cached:
    """Per agent-window arrays of a set of windows (A agent-windows, M = 1 + G_max hypotheses)."""

    means: np.ndarray  # (A, M, H, 2) mode means (unused hypotheses: copies of keep going)
    valid: np.ndarray  # (A, M) hypothesis exists
    xy: list  # observed positions per window
    goals: list  # GoalSet per window
    truth: np.ndarray  # (A, H, 2)
    cv: np.ndarray  # (A, H, 2) constant-velocity mean
    cov: np.ndarray  # (A, H, 2, 2) cv covariance
    dt: float
    x0: np.ndarray  # (A, 4) start states of the modes


def cache(model: GoalMixturePredictor, windows, own_tracks_out: bool, contexts=None, train=None) -> Cached:
    """Modes of every hypothesis of the windows; goals from ``contexts`` (scored windows) or, for fitting windows
    (``own_tracks_out``), as the posterior fit sees them (``model.selection_goals``; ``train``: the windows the
    goal sets were learned from)."""
    g_max = 1 + max((g.n_goals for g in (model.goal_sets or {}).values()), default=0)
    means, valid, xys, goal_list, truth, cvm, cov, x0s = [], [], [], [], [], [], [], []
    selection = model.selection_goals(windows, train) if own_tracks_out else None
    for i, w in enumerate(windows):
        obs = w.observation
        if contexts is not None:
            goals = model.scene_goals(contexts[i])
        elif selection is not None:
            goals = selection[i]
        else:
            goals = (model.goal_sets or {}).get(frame_key(w.source), GoalSet.empty())
        x0, vpref, hyp = model._hypotheses(obs, w.n_pred, goals)
        x0s.append(x0)
        m = model._mode_means(obs, w.n_pred, x0, vpref, hyp, model.weights)
        n, g1 = m.shape[:2]
        full = np.repeat(m[:, :1], g_max, axis=1)
        full[:, :g1] = m
        ok = np.zeros((n, g_max), bool)
        ok[:, :g1] = True
        means.append(full)
        valid.append(ok)
        xys.append(obs.xy)
        goal_list.append(goals)
        truth.append(w.future)
        f = model.cv.predict(obs, w.n_pred, np.random.default_rng(0))
        cvm.append(f.mean)
        cov.append(f.cov)
    return Cached(np.concatenate(means), np.concatenate(valid), xys, goal_list, np.concatenate(truth),
                  np.concatenate(cvm), np.concatenate(cov), windows[0].dt, np.concatenate(x0s))


def terms_of(c: Cached, g_max: int) -> tuple[np.ndarray, np.ndarray]:
    """(6, A, G_max - 1) posterior terms and (A,) moving mask."""
    out, moving = [], []
    for xy, goals in zip(c.xy, c.goals, strict=True):
        t = np.zeros((6, xy.shape[0], g_max - 1))
        if goals.n_goals:
            t[:, :, :goals.n_goals] = GoalPosterior().terms(xy, c.dt, goals)
        out.append(t)
        moving.append(np.linalg.norm(xy[:, -1] - xy[:, -2], axis=-1) / c.dt > GoalPosterior().v_min)
    return np.concatenate(out, axis=1), np.concatenate(moving)


def posterior_weights(params: np.ndarray, terms: np.ndarray, valid: np.ndarray, moving: np.ndarray,
                      temperature: float = 1.0) -> np.ndarray:
    """(A, M) softmax posterior of GoalPosterior's score with params (kappa, kappa_last, prior, dist, keep, turn,
    local) over the valid hypotheses; standing agents keep going."""
    kappa, kappa_last, prior_power, dist_power, keep_bias, turn, local = params[:7]
    s_goal = (kappa * terms[0] + kappa_last * terms[1] + prior_power * terms[2] + dist_power * terms[3]
              + turn * terms[4] + local * terms[5])
    s = np.concatenate([np.full((s_goal.shape[0], 1), kappa + kappa_last + keep_bias), s_goal], axis=1) / temperature
    s = np.where(valid, s, -np.inf)
    s[~moving, 1:] = -np.inf
    s[~moving, 0] = 0.0
    p = np.exp(s - s.max(axis=1, keepdims=True))
    return p / p.sum(axis=1, keepdims=True)


def extended_features(c: Cached, g_max: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Goal features (A, G_max - 1, D), keep-going features (A, D + E) and the moving mask (A,).

    Goal features: mean cos of the observed headings to the goal's bearing, present cos, cos two steps earlier,
    progress (distance gained toward the goal over the observed path length), log prior share, log distance,
    turning, log(1 + field count), present cos x present speed. Keep going takes the ideal value of the heading
    terms (cos 1, progress 1, speed x 1) and 0 for the others, plus its own bias, present speed and observed
    absolute turning rate [rad/s]."""
    feats, keeps, moving = [], [], []
    for xy, goals in zip(c.xy, c.goals, strict=True):
        n = xy.shape[0]
        v = np.diff(xy, axis=1) / c.dt  # (N, T-1, 2)
        speed = np.linalg.norm(v, axis=-1)
        f = np.zeros((n, g_max - 1, 9))
        if goals.n_goals:
            t = GoalPosterior().terms(xy, c.dt, goals)  # (6, N, G)
            to_goal = goals.centers[None, None] - xy[:, 1:, None]  # (N, T-1, G, 2)
            dist = np.linalg.norm(to_goal, axis=-1)
            cos = np.einsum("ntk,ntgk->ntg", v, to_goal) / np.maximum(speed[..., None] * dist, 1e-9)
            d0 = np.linalg.norm(goals.centers[None] - xy[:, 0, None], axis=-1)  # (N, G)
            path = np.maximum(speed.sum(axis=1) * c.dt, 1e-3)[:, None]
            prog = (d0 - dist[:, -1]) / path
            g = goals.n_goals
            f[:, :g] = np.stack([t[0], t[1], cos[:, -3], prog, t[2], t[3], t[4], t[5], t[1] * speed[:, -1:]],
                                axis=-1)
        ang = np.arctan2(v[..., 1], v[..., 0])
        dang = np.abs(np.angle(np.exp(1j * np.diff(ang, axis=1))))  # (N, T-2)
        ok = (speed[:, 1:] > 0.2) & (speed[:, :-1] > 0.2)
        turn_rate = np.where(ok, dang, 0).sum(axis=1) / np.maximum(ok.sum(axis=1), 1) / c.dt
        k = np.zeros((n, 12))
        k[:, [0, 1, 2, 3]] = 1.0
        k[:, 8] = speed[:, -1]
        k[:, 9] = 1.0
        k[:, 10] = speed[:, -1]
        k[:, 11] = turn_rate
        feats.append(f)
        keeps.append(k)
        moving.append(speed[:, -1] > GoalPosterior().v_min)
    return np.concatenate(feats), np.concatenate(keeps), np.concatenate(moving)


def linear_posterior(theta: np.ndarray, f: np.ndarray, k: np.ndarray, valid: np.ndarray, moving: np.ndarray,
                     log: bool = False) -> np.ndarray:
    d = f.shape[-1]
    s = np.concatenate([(k[:, :d] @ theta[:d] + k[:, d:] @ theta[d:])[:, None], f @ theta[:d]], axis=1)
    s = np.where(valid, s, -np.inf)
    s[~moving, 1:] = -np.inf
    s[~moving, 0] = 0.0
    s = s - s.max(axis=1, keepdims=True)
    logp = s - np.log(np.exp(s).sum(axis=1, keepdims=True))
    return logp if log else np.exp(logp)


def fit_linear(objective: str, f, k, valid, moving, means, truth, cov, mask=None, reg: float = 1e-3):
    """Fit theta (D + E) on fitting windows by an objective: 'ce' (log posterior of the hypothesis whose mode is
    nearest the truth), 'mse' (squared error of the mixture mean), 'ade' (its L2 error), 'nll' (mixture NLL with
    the cv covariance times a fitted scale). mask (D + E,) bool: parameters free (others 0)."""
    from scipy.optimize import minimize

    n_p = f.shape[-1] + k.shape[-1] - f.shape[-1]
    mask = np.ones(n_p, bool) if mask is None else mask
    err = np.linalg.norm(means - truth[:, None], axis=-1).mean(axis=-1)
    err = np.where(valid, err, np.inf)
    label = np.argmin(err, axis=1)
    e = truth[:, None] - means
    m2 = np.einsum("amhi,ahij,amhj->amh", e, np.linalg.inv(cov), e)
    logdet = np.log(np.linalg.det(cov))
    mv = moving

    def loss(x):
        th = np.zeros(n_p)
        th[mask] = x[:mask.sum()]
        if objective == "ce":
            lp = linear_posterior(th, f, k, valid, moving, log=True)
            val = -lp[np.arange(label.size), label][mv].mean()
        elif objective in ("mse", "ade"):
            w = linear_posterior(th, f, k, valid, moving)
            d = point(w, means) - truth
            val = (d ** 2).sum(-1).mean() if objective == "mse" else np.sqrt((d ** 2).sum(-1) + 1e-6).mean()
        else:
            ls = x[-1]
            lp = linear_posterior(th, f, k, valid, moving, log=True)
            comp = lp[..., None] - 0.5 * m2 * np.exp(-ls) - ls - 0.5 * logdet[:, None] - np.log(2 * np.pi)
            top = comp.max(axis=1)
            val = -np.mean(top + np.log(np.exp(comp - top[:, None]).sum(axis=1)))
        return val + reg * float(x[:mask.sum()] @ x[:mask.sum()])

    x0 = np.zeros(mask.sum() + (1 if objective == "nll" else 0))
    res = minimize(loss, x0, method="L-BFGS-B", options={"maxiter": 500})
    th = np.zeros(n_p)
    th[mask] = res.x[:mask.sum()]
    return th, res


def top_k(p: np.ndarray, k: int) -> np.ndarray:
    order = np.argsort(-p, axis=1, kind="stable")
    out = np.zeros_like(p)
    rows = np.arange(p.shape[0])[:, None]
    out[rows, order[:, :k]] = p[rows, order[:, :k]]
    return out / out.sum(axis=1, keepdims=True)


def best_of(w: np.ndarray, means: np.ndarray, cov: np.ndarray, truth: np.ndarray, k: int, rng,
            systematic: bool = False) -> tuple[float, float, float]:
    """minADE, minFDE over k samples of the mixture (weights (A, M), means (A, M, H, 2), shared covariance
    (A, H, 2, 2)): a mode per sample (by weight; ``systematic``: one uniform per agent, u + j / k), then one
    standard normal pair shared by the steps; and the mixture NLL per agent and step."""
    a = w.shape[0]
    u = rng.random((k, a))
    if systematic:
        u = (rng.random(a)[None] + np.arange(k)[:, None]) / k
    cdf = np.cumsum(w, axis=1)
    mode = np.minimum((u[..., None] > cdf[None]).sum(axis=-1), w.shape[1] - 1)  # (k, A)
    chol = np.linalg.cholesky(cov + 1e-12 * np.eye(2))  # (A, H, 2, 2)
    z = rng.standard_normal((k, a, 2))
    s = means[np.arange(a)[None], mode] + np.einsum("ahij,kaj->kahi", chol, z)  # (k, A, H, 2)
    e = np.linalg.norm(s - truth[None], axis=-1)
    d = truth[:, None] - means
    m2 = np.einsum("amhi,ahij,amhj->amh", d, np.linalg.inv(cov), d)
    with np.errstate(divide="ignore"):
        comp = np.log(w)[..., None] - 0.5 * m2 - 0.5 * np.log(np.linalg.det(cov))[:, None] - np.log(2 * np.pi)
    top = comp.max(axis=1)
    nll = -(top + np.log(np.exp(comp - top[:, None]).sum(axis=1)))
    return float(e.mean(axis=-1).min(axis=0).mean()), float(e[..., -1].min(axis=0).mean()), float(nll.mean())


def _antithetic(mode: np.ndarray, rng) -> np.ndarray:
    """Antithetic pairs z, -z within each (agent, mode) group (dropped variant)."""
    from mairl.evaluate import mode_groups

    z = rng.standard_normal(mode.shape + (2,))
    rank, _ = mode_groups(mode)
    prev = np.concatenate([z[:1], z[:-1]], axis=0)
    return np.where((rank % 2 == 1)[..., None], -prev, z)


def _polar(mode: np.ndarray, rng) -> np.ndarray:
    """Polar stratification with a random permutation of the radius strata (dropped variant: the lattice pairs
    the angles and radii better)."""
    from mairl.evaluate import mode_groups

    k, n = mode.shape
    m = int(mode.max()) + 1
    phi, v = rng.random((n, m)), rng.random((n, m))
    rank, size = mode_groups(mode)
    perm, _ = mode_groups(mode, key=rng.random((k, n)))
    a = np.arange(n)[None]
    angle = 2 * np.pi * (phi[a, mode] + rank / size)
    radius = np.sqrt(-2 * np.log1p(-(v[a, mode] + perm) / size))
    return np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)


def best_of_normals(w, means, cov, truth, normals: str, k: int = 20, seeds: int = 10) -> tuple[float, float]:
    """minADE, minFDE over k samples of the mixture (weights (A, M), means (A, M, H, 2), covariances
    (A, M, H, 2, 2)), modes by systematic sampling, the normal pairs ``independent``, ``antithetic``, ``polar`` or
    ``lattice`` (:func:`mairl.evaluate.lattice_normals`); the mean over ``seeds`` seeds."""
    from mairl.evaluate import lattice_normals

    out = []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        a = w.shape[0]
        u = (rng.random(a)[None] + np.arange(k)[:, None]) / k
        mode = np.minimum((u[..., None] > np.cumsum(w, axis=1)[None]).sum(axis=-1), w.shape[1] - 1)
        z = {"independent": lambda m, r: r.standard_normal(m.shape + (2,)), "antithetic": _antithetic,
             "polar": _polar, "lattice": lattice_normals}[normals](mode, rng)
        idx = np.arange(a)[None]
        chol = np.linalg.cholesky(cov[idx, mode] + 1e-12 * np.eye(2))
        x = means[idx, mode] + np.einsum("kahij,kaj->kahi", chol, z)
        e = np.linalg.norm(x - truth[None], axis=-1)
        out.append((e.mean(-1).min(0).mean(), e[..., -1].min(0).mean()))
    return tuple(float(v) for v in np.mean(out, axis=0))


def nll_coverage(w, means, cov, truth, dt) -> tuple[float, float]:
    """Mixture NLL per step and coverage_90 of the HDR (as ``mairl.evaluate`` scores them)."""
    from mairl.evaluate import hdr_statistic, mixture_density_nll
    from mairl.types import GaussianMixtureForecast

    f = GaussianMixtureForecast(w, means, np.ascontiguousarray(cov), dt)
    stat = hdr_statistic(f, truth, np.random.default_rng(0))
    return float(mixture_density_nll(f, truth[None])[0].mean()), float(np.mean(stat <= -2 * np.log(0.1)))


def top_modes(w_all: np.ndarray, means: np.ndarray, k: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """The prediction's K modes: weights (A, K) renormalized and means (A, K, H, 2) of the k most probable."""
    order = np.argsort(-w_all, axis=1, kind="stable")[:, :k]
    wk = np.take_along_axis(w_all, order, 1)
    return wk / wk.sum(axis=1, keepdims=True), np.take_along_axis(means, order[..., None, None], 1)


def speed_modes(w, means, start, delta, a):
    """Each mode at speeds 1 - delta, 1, 1 + delta (positions start + s (mean - start)) with weights a, 1 - 2a,
    a: the mixture mean is unchanged."""
    ms = [start + s * (means - start) for s in (1 - delta, 1.0, 1 + delta)]
    return np.concatenate([w * a, w * (1 - 2 * a), w * a], 1), np.concatenate(ms, 1)


def along_across_cov(c: Cached, s_along: float, s_across: float) -> np.ndarray:
    """(A, H, 2, 2) cv covariance with its along-track part (the last velocity's direction, from cv's mean)
    scaled by s_along and the rest by s_across (standing agents: the geometric mean)."""
    d = c.cv[:, -1] - np.concatenate([xy[:, -1] for xy in c.xy])
    nrm = np.linalg.norm(d, axis=-1, keepdims=True)
    u = np.where(nrm > 1e-6, d / np.maximum(nrm, 1e-9), 0.0)
    uu = np.einsum("ai,aj->aij", u, u)[:, None]  # (A, 1, 2, 2)
    along = uu @ c.cov @ uu
    moving = (nrm[:, 0] > 1e-6)[:, None, None, None]
    return np.where(moving, s_along * along + s_across * (c.cov - along), np.sqrt(s_along * s_across) * c.cov)


def sampling_study(name: str, model: GoalMixturePredictor, fit_c: Cached, test_c: Cached, params, rows) -> None:
    """Best-of-20 variants (third pass): how the normal pairs are drawn (the forecast unchanged), speed
    hypotheses per mode and an along-track covariance scale (fitted by the mixture NLL of the fitting windows)."""
    from scipy.optimize import minimize

    g_max = fit_c.means.shape[1]
    fit_t, fit_mv = terms_of(fit_c, g_max)
    test_t, test_mv = terms_of(test_c, g_max)
    fw, fm = top_modes(posterior_weights(params, fit_t, fit_c.valid, fit_mv), fit_c.means)
    tw, tm = top_modes(posterior_weights(params, test_t, test_c.valid, test_mv), test_c.means)
    k = tw.shape[1]

    def row(variant, w, m, cov, normals=("independent", "lattice")):
        e = np.linalg.norm(np.einsum("am,amhi->ahi", w, m) - test_c.truth, axis=-1)
        nll, cov90 = nll_coverage(w, m, cov, test_c.truth, test_c.dt)
        for nm in normals:
            ma, mf = best_of_normals(w, m, cov, test_c.truth, nm)
            rows.append({"set": name, "variant": f"{variant}, {nm} normals", "ade": float(e.mean()),
                         "fde": float(e[:, -1].mean()), "min_ade_20": ma, "min_fde_20": mf, "nll": nll,
                         "coverage_90": cov90})
            print(f"| {name} | {variant}, {nm} normals | {e.mean():.3f} / {e[:, -1].mean():.3f} | {ma:.3f} / "
                  f"{mf:.3f} | {nll:.3f} | {cov90:.3f} |", flush=True)

    base_cov = np.repeat((model.cov_scale * test_c.cov)[:, None], k, axis=1)
    row("default", tw, tm, base_cov, ("independent", "antithetic", "polar", "lattice"))

    def speed_params(x):
        return 0.8 / (1 + np.exp(-x[0])), 0.5 / (1 + np.exp(-x[1])), float(np.exp(x[2]))

    def speed_obj(x):
        delta, a, sc = speed_params(x)
        w, m = speed_modes(fw, fm, fit_c.x0[:, None, None, :2], delta, a)
        return mixture_nll_modes(w, m, np.broadcast_to(sc * fit_c.cov[:, None], m.shape + (2,)), fit_c.truth)

    res = minimize(speed_obj, np.array([-1.0, -1.0, np.log(model.cov_scale)]), method="L-BFGS-B")
    delta, a, sc = speed_params(res.x)
    w, m = speed_modes(tw, tm, test_c.x0[:, None, None, :2], delta, a)
    row(f"speed modes (delta {delta:.2f}, a {a:.3f}, scale {sc:.2f})", w, m,
        np.broadcast_to(sc * test_c.cov[:, None], m.shape + (2,)))

    def along_obj(x):
        cov = along_across_cov(fit_c, *np.exp(x))[:, None]
        return mixture_nll_modes(fw, fm, np.broadcast_to(cov, fm.shape + (2,)), fit_c.truth)

    res = minimize(along_obj, np.log([model.cov_scale] * 2), method="L-BFGS-B")
    s_a, s_c = np.exp(res.x)
    row(f"along / across scales {s_a:.2f} / {s_c:.2f}", tw, tm,
        np.broadcast_to(along_across_cov(test_c, s_a, s_c)[:, None], tm.shape + (2,)))


def residual_correlation(w: np.ndarray, m: np.ndarray, cov: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(H, H) correlation in time of the whitened residuals u_h = L_h^-1 (truth_h - mu_kh) of a mixture (weights
    (A, K), means (A, K, H, 2), one covariance per agent and step (A, H, 2, 2), L_h its Cholesky factor), each
    agent's modes weighted by their responsibility for the whole observed future, averaged over both components."""
    chol = np.linalg.cholesky(cov + 1e-12 * np.eye(2))
    e = truth[:, None] - m
    u = np.linalg.solve(np.broadcast_to(chol[:, None], e.shape + (2,)), e[..., None])[..., 0]  # (A, K, H, 2)
    with np.errstate(divide="ignore"):
        ll = np.log(w) - 0.5 * (u ** 2).sum(axis=(-1, -2))
    ll = np.where(np.isfinite(ll), ll, -1e300)
    r = np.exp(ll - ll.max(1, keepdims=True))
    r /= r.sum(1, keepdims=True)
    c = np.einsum("ak,akhc,akgc->hg", r, u, u) / (2 * len(w))
    d = np.sqrt(np.diag(c))
    return c / d[:, None] / d[None]


def correlation_factor(corr: np.ndarray, rank: int | None = None) -> np.ndarray:
    """(H, r) factor A of a time correlation, A A^T = corr (``rank``: its leading ``rank`` eigenvectors, rows
    rescaled to unit norm so that every step's marginal stays exact)."""
    lam, vec = np.linalg.eigh(corr)
    lam, vec = lam[::-1].clip(0.0), vec[:, ::-1]
    a = vec * np.sqrt(lam)
    if rank is not None:
        a = a[:, :rank] / np.linalg.norm(a[:, :rank], axis=1, keepdims=True)
    return a


def best_of_draws(w, m, cov, truth, factor=None, lattice: bool = False, k: int = 20, seeds: int = 10):
    """minADE, minFDE@k of a mixture (weights (A, K), means (A, K, H, 2), covariances (A, K, H, 2, 2)), the mean
    over ``seeds`` seeds. Independent draws (the headline, as ``mairl.evaluate.independent_samples``): a mode by
    weight, then the normals; ``lattice``: as ``mairl.evaluate.lattice_samples``. ``factor`` (H, r): the normals
    correlated in time as x_h = mu_h + L_h sum_j factor_hj z_j (None: one pair shared by all steps, the default)."""
    from mairl.evaluate import lattice_normals

    a, out = w.shape[0], []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        u = (rng.random(a)[None] + np.arange(k)[:, None]) / k if lattice else rng.random((k, a))
        mode = np.minimum((u[..., None] > np.cumsum(w, 1)[None]).sum(-1), w.shape[1] - 1)
        idx = np.arange(a)[None]
        chol = np.linalg.cholesky(cov[idx, mode] + 1e-12 * np.eye(2))  # (k, A, H, 2, 2)
        if factor is None:
            z = lattice_normals(mode, rng) if lattice else rng.standard_normal((k, a, 2))
            x = m[idx, mode] + np.einsum("kahij,kaj->kahi", chol, z)
        else:
            z = np.einsum("hj,kajc->kahc", factor, rng.standard_normal((k, a, factor.shape[1], 2)))
            x = m[idx, mode] + np.einsum("kahij,kahj->kahi", chol, z)
        e = np.linalg.norm(x - truth[None], axis=-1)
        out.append((e.mean(-1).min(0).mean(), e[..., -1].min(0).mean()))
    return tuple(float(v) for v in np.mean(out, axis=0))


def geometric_median(w, m, cov, n_r: int = 8, n_t: int = 16, iters: int = 50) -> np.ndarray:
    """(A, H, 2) per-step spatial median of a mixture with one covariance per agent and step (A, H, 2, 2): the
    point that minimises the expected distance (the ADE loss) under the forecast; Weiszfeld iterations on a fixed
    polar quadrature of each mode's Gaussian (n_r Rayleigh-quantile radii x n_t angles)."""
    q = (np.arange(n_r) + 0.5) / n_r
    rad = np.sqrt(-2 * np.log1p(-q))
    ang = 2 * np.pi * (np.arange(n_t) + 0.5 * (np.arange(n_r)[:, None] % 2)) / n_t
    z = np.stack([rad[:, None] * np.cos(ang), rad[:, None] * np.sin(ang)], -1).reshape(-1, 2)
    chol = np.linalg.cholesky(cov + 1e-12 * np.eye(2))
    pts = m[:, :, :, None, :] + np.einsum("ahij,sj->ahsi", chol, z)[:, None]  # (A, K, H, S, 2)
    wt = np.broadcast_to((w / z.shape[0])[:, :, None, None], pts.shape[:-1])
    pts = pts.transpose(0, 2, 1, 3, 4).reshape(m.shape[0], m.shape[2], -1, 2)
    wt = wt.transpose(0, 2, 1, 3).reshape(m.shape[0], m.shape[2], -1)
    p = np.einsum("ak,akhi->ahi", w, m)
    for _ in range(iters):
        c = wt / np.maximum(np.linalg.norm(pts - p[:, :, None], axis=-1), 1e-9)
        p = np.einsum("ahs,ahsi->ahi", c, pts) / c.sum(-1)[..., None]
    return p


def mixture_nll_modes(w, m, cov, truth) -> float:
    """Mean mixture NLL per agent and step with a covariance per mode (A, K, H, 2, 2)."""
    d = truth[:, None] - m
    m2 = np.einsum("amhi,amhij,amhj->amh", d, np.linalg.inv(cov), d)
    with np.errstate(divide="ignore"):
        comp = np.log(w)[..., None] - 0.5 * m2 - 0.5 * np.log(np.linalg.det(cov)) - np.log(2 * np.pi)
    comp = np.where(np.isfinite(comp), comp, -1e300)
    top = comp.max(axis=1)
    return float(-(top + np.log(np.exp(comp - top[:, None]).sum(axis=1))).mean())


def fifth_study(name: str, model: GoalMixturePredictor, fit_c: Cached, test_c: Cached, params, rows) -> None:
    """Fifth pass: what limits best-of-20 with independent draws and the mixture-mean ADE. Everything fitted on the
    fitting windows (``fit_c``), scored on the scored windows: the point forecast (mixture mean or the per-step
    spatial median), the time correlation of the samples (one normal pair shared by all steps, or the residuals'
    fitted correlation, full or of rank 2 / 3; marginals unchanged), a per-step covariance profile (EM),
    separate covariance scales of keep going and of the goal modes (NLL), the modes' speed (displacement scaled
    about the start), the within-mode scale (diagnostic only) and the number of modes K."""
    from scipy.optimize import minimize

    g_max = fit_c.means.shape[1]
    fit_t, fit_mv = terms_of(fit_c, g_max)
    test_t, test_mv = terms_of(test_c, g_max)
    wf_all = posterior_weights(params, fit_t, fit_c.valid, fit_mv)
    wt_all = posterior_weights(params, test_t, test_c.valid, test_mv)
    fw, fm = top_modes(wf_all, fit_c.means)
    tw, tm = top_modes(wt_all, test_c.means)
    keep_f = np.argsort(-wf_all, 1, kind="stable")[:, :fw.shape[1]] == 0
    keep_t = np.argsort(-wt_all, 1, kind="stable")[:, :tw.shape[1]] == 0
    s0 = model.cov_scale

    def per_mode(c: Cached, keep, s_keep, s_goal, base=None):
        f = np.where(keep, s_keep, s_goal)[:, :, None, None, None]
        return f * (c.cov if base is None else base)[:, None]

    def row(variant, w, m, cov, pred=None, factor=None):
        e = np.linalg.norm((point(w, m) if pred is None else pred) - test_c.truth, axis=-1)
        nll, cov90 = nll_coverage(w, m, np.ascontiguousarray(cov), test_c.truth, test_c.dt)
        ia, if_ = best_of_draws(w, m, cov, test_c.truth, factor)
        la, lf = (float("nan"),) * 2 if factor is not None else best_of_draws(w, m, cov, test_c.truth, lattice=True)
        rows.append({"set": name, "variant": variant, "ade": float(e.mean()), "fde": float(e[:, -1].mean()),
                     "min_ade_20": ia, "min_fde_20": if_, "min_ade_20_lattice": la, "min_fde_20_lattice": lf,
                     "nll": nll, "coverage_90": cov90})
        print(f"| {name} | {variant} | {e.mean():.4f} / {e[:, -1].mean():.4f} | {ia:.4f} / {if_:.4f} | "
              f"{la:.4f} / {lf:.4f} | {nll:.4f} | {cov90:.3f} |", flush=True)

    print("| set | variant | ADE / FDE | minADE / minFDE@20 independent | lattice | NLL | cov_90 |", flush=True)
    base = per_mode(test_c, keep_t, s0, s0)
    row("default (mixture mean, shared normals)", tw, tm, base)
    row("point forecast: per-step spatial median", tw, tm, base,
        pred=geometric_median(tw, tm, s0 * test_c.cov))
    corr = residual_correlation(fw, fm, s0 * fit_c.cov, fit_c.truth)
    print(f"residual time correlation (fitting windows): first row {np.round(corr[0], 2).tolist()}; "
          f"eigenvalues {np.round(np.linalg.eigvalsh(corr)[::-1][:4], 2).tolist()}", flush=True)
    for lab, fac in (("fitted", correlation_factor(corr)), ("fitted, rank 2", correlation_factor(corr, 2)),
                     ("fitted, rank 3", correlation_factor(corr, 3)), ("independent steps", np.eye(corr.shape[0]))):
        row(f"normals correlated in time: {lab}", tw, tm, base, factor=fac)
    prof = np.ones(fit_c.cov.shape[1])
    for _ in range(30):  # EM for a per-step factor of the covariance, shared by the modes
        c = s0 * fit_c.cov * prof[None, :, None, None]
        e = fit_c.truth[:, None] - fm
        m2 = np.einsum("akhi,ahij,akhj->akh", e, np.linalg.inv(c), e)
        with np.errstate(divide="ignore"):
            ll = np.log(fw)[..., None] - 0.5 * m2
        ll = np.where(np.isfinite(ll), ll, -1e300)
        r = np.exp(ll - ll.max(1, keepdims=True))
        r /= r.sum(1, keepdims=True)
        prof = prof * (r * m2).sum(axis=(0, 1)) / (2 * len(fw))
    row(f"per-step covariance profile (EM, {np.round(prof[[0, 5, 11]], 2).tolist()} at steps 1/6/12)", tw, tm,
        per_mode(test_c, keep_t, s0, s0, test_c.cov * prof[None, :, None, None]))
    res = minimize(lambda x: mixture_nll_modes(fw, fm, per_mode(fit_c, keep_f, *np.exp(x)), fit_c.truth),
                   np.log([s0, s0]), method="L-BFGS-B")
    sk, sg = np.exp(res.x)
    row(f"keep-going / goal-mode scales {sk:.2f} / {sg:.2f} (NLL on fitting windows)", tw, tm,
        per_mode(test_c, keep_t, sk, sg))
    x0f, x0t = fit_c.x0[:, None, None, :2], test_c.x0[:, None, None, :2]
    for gain in (0.95, 1.05):
        nf = mixture_nll_modes(fw, x0f + gain * (fm - x0f), per_mode(fit_c, keep_f, s0, s0), fit_c.truth)
        row(f"modes' speed x {gain} (fitting-window NLL {nf:.3f} against "
            f"{mixture_nll_modes(fw, fm, per_mode(fit_c, keep_f, s0, s0), fit_c.truth):.3f})",
            tw, x0t + gain * (tm - x0t), base)
    for f in (0.8, 1.25):
        row(f"diagnostic: within-mode scale x {f}", tw, tm, f * base)
    for kk in (1, 3, 8, 13):
        wk, mk = top_modes(wt_all, test_c.means, kk)
        row(f"K = {kk} modes", wk, mk, per_mode(test_c, np.zeros(wk.shape, bool), s0, s0))

    def two_scales(w, m, c: Cached, x):  # each mode two components: weights 1 - q, q; covariances s_1 C, s_2 C
        q = 1.0 / (1.0 + np.exp(-x[2]))
        cov = np.repeat(c.cov[:, None], w.shape[1], axis=1)
        return (np.concatenate([w * (1 - q), w * q], 1), np.concatenate([m, m], 1),
                np.concatenate([np.exp(x[0]) * cov, np.exp(x[1]) * cov], 1))

    ls = np.log(s0)
    fits = [minimize(lambda x: mixture_nll_modes(*two_scales(fw, fm, fit_c, x), fit_c.truth), np.array(x0),
                     method="L-BFGS-B")
            for x0 in ([ls - np.log(2), ls + np.log(2), 0.0], [ls - np.log(5), ls + np.log(3), -1.0],
                       [ls - np.log(1.5), ls + np.log(5), -2.5])]
    x = min(fits, key=lambda r: r.fun).x
    q = 1.0 / (1.0 + np.exp(-x[2]))
    row(f"two-scale error mixture ({1 - q:.2f} x {np.exp(x[0]):.3f}, {q:.2f} x {np.exp(x[1]):.3f}; NLL on fitting "
        f"windows)", *two_scales(tw, tm, test_c, x))


def joint_study(name: str, model: GoalMixturePredictor, train, test_c: Cached, rows) -> None:
    """Fifth pass: the posterior's 7 parameters refitted jointly with the two-scale error mixture
    (:func:`mairl.predictors.goals.error_scale_nll`, L-BFGS-B from the sequential fit: the predictor's posterior, then
    :func:`mairl.predictors.goals.fit_error_scales`) on the predictor's own selection windows, and the top-5 mixture
    mean of both posteriors scored on the scored windows (does a heavy-tailed error model move the posterior?)."""
    from scipy.optimize import minimize

    from mairl.predictors.goals import ERROR_SCALE_BOUNDS, POSTERIOR_BOUNDS, error_scale_nll, fit_error_scales
    cfg = model.config
    rng = np.random.default_rng(cfg.seed)
    rng.choice(len(train), size=min(cfg.fit_windows, len(train)), replace=False)  # the weights' windows
    sel = np.sort(rng.choice(len(train), size=min(cfg.select_windows, len(train)), replace=False))
    data = model.selection_data([train[int(i)] for i in sel], train)
    p = model.posterior
    params = np.array([p.kappa, p.kappa_last, p.prior_power, p.dist_power, p.keep_bias, p.turn_weight, p.local_power])
    mix, nll_seq, _ = fit_error_scales(params, data, model.cov_scale)
    x0 = np.concatenate([params, np.log(mix[:, 1]), [np.log(mix[1, 0] / mix[0, 0])]])
    res = minimize(lambda x: error_scale_nll(x[7:], x[:7], data), x0, method="L-BFGS-B",
                   bounds=list(POSTERIOR_BOUNDS[:7]) + list(ERROR_SCALE_BOUNDS), options={"maxiter": 300})
    test_t, test_mv = terms_of(test_c, test_c.means.shape[1])
    for label, pr, nll in (("sequential", params, nll_seq), ("joint", res.x[:7], float(res.fun))):
        w, m = top_modes(posterior_weights(pr, test_t, test_c.valid, test_mv), test_c.means)
        a, f = ade_fde(point(w, m), test_c.truth)
        rows.append({"set": name, "fit": label, "selection_nll": nll, "ade": a, "fde": f, "params": pr.tolist()})
        print(f"| {name} | {label} | {nll:.4f} | {a:.4f} / {f:.4f} | {np.round(pr, 2).tolist()} |", flush=True)


def posterior_study(name: str, model: GoalMixturePredictor, train, test_c: Cached, rows,
                    seeds: tuple[int, ...] = (0, 1, 2)) -> None:
    """Fourth pass: the posterior refitted with the third pass's starts (``random``: three fixed and six seeded
    uniform ones, finite differences) and with the fixed ``grid`` design (exact gradient), on the selection
    subsample of each seed in ``seeds`` (drawn as ``GoalMixturePredictor.fit`` draws it; seed 0 is the
    predictor's own), the game weights and goal sets held at the fitted model's. Each refit is scored on the
    scored windows (top-5 mixture mean, mixture NLL, coverage_90) with the spread over the seeds."""
    from mairl.predictors.goals import fit_posterior, posterior_starts
    cfg = model.config
    subsamples = {}
    for seed in seeds:
        rng = np.random.default_rng(seed)
        rng.choice(len(train), size=min(cfg.fit_windows, len(train)), replace=False)  # the weights' windows
        subsamples[seed] = np.sort(rng.choice(len(train), size=min(cfg.select_windows, len(train)), replace=False))
    pool = np.unique(np.concatenate(list(subsamples.values())))
    t0 = time.perf_counter()
    data = model.selection_data([train[int(i)] for i in pool], train)
    print(f"## {name}: selection data of {pool.size} windows in {time.perf_counter() - t0:.0f} s", flush=True)
    g_max = test_c.means.shape[1]
    test_t, test_mv = terms_of(test_c, g_max)
    print("| set | design | seed | selection NLL | starts at best / starts | |grad| | keep_bias | ADE / FDE | NLL | "
          "cov_90 | s |", flush=True)
    for design in ("random", "grid"):
        out = []
        for seed in seeds:
            sub = data.rows(np.searchsorted(pool, subsamples[seed]))
            t1 = time.perf_counter()
            post, scale, nll, grad, rep = fit_posterior(sub, "nll", posterior_starts(design, cfg.posterior_starts,
                                                                                      seed), exact=design == "grid")
            secs = time.perf_counter() - t1
            params = np.array([post.kappa, post.kappa_last, post.prior_power, post.dist_power, post.keep_bias,
                               post.turn_weight, post.local_power])
            w, m = top_modes(posterior_weights(params, test_t, test_c.valid, test_mv), test_c.means)
            a, f = ade_fde(point(w, m), test_c.truth)
            tnll, cov90 = nll_coverage(w, m, np.repeat((scale * test_c.cov)[:, None], w.shape[1], axis=1),
                                       test_c.truth, test_c.dt)
            out.append((a, f, tnll))
            rows.append({"set": name, "design": design, "seed": seed, "selection_nll": nll, "ade": a, "fde": f,
                         "nll": tnll, "coverage_90": cov90, "posterior": dataclasses.asdict(post), "scale": scale,
                         "gradient_norm": float(np.linalg.norm(grad)), **rep})
            print(f"| {name} | {design} | {seed} | {nll:.5f} | {rep['posterior_starts_at_best']} / "
                  f"{rep['posterior_n_starts']} | {np.linalg.norm(grad):.1e} | {post.keep_bias:.2f} | {a:.3f} / "
                  f"{f:.3f} | {tnll:.3f} | {cov90:.3f} | {secs:.0f} |", flush=True)
        o = np.array(out)
        print(f"| {name} | {design} | mean (range) over seeds | | | | | {o[:, 0].mean():.3f} / {o[:, 1].mean():.3f} "
              f"({np.ptp(o[:, 0]):.3f} / {np.ptp(o[:, 1]):.3f}) | {o[:, 2].mean():.3f} ({np.ptp(o[:, 2]):.3f}) | | |",
              flush=True)


def predictor_scores(name: str, config: GoalMixtureConfig, train, test, label: str) -> dict:
    """Fifth pass: ``mairl_goals`` with ``config`` fitted on the fitting windows and scored on the scored windows by
    ``mairl.evaluate.score_windows`` (as ``mairl evaluate`` scores a test scene: ADE / FDE of the mixture mean,
    best-of-20 from independent and from lattice draws, mixture NLL, HDR coverage_90), seed 0."""
    from mairl.evaluate import score_windows, summarize

    t0 = time.perf_counter()
    model = GoalMixturePredictor(config=config).fit(train)
    m = summarize(score_windows(model, test, np.random.default_rng(0)))
    mix = model.fit_report.get("error_mix")
    extra = f"; keep_bias {model.posterior.keep_bias:.2f}"
    extra += "" if mix is None else (f"; error mix (weight, scale) {np.round(mix, 3).tolist()}, |grad| "
                                    f"{model.fit_report['error_mix_gradient_norm']:.1e}")
    print(f"| {name} | {label} | {m['ade']:.4f} / {m['fde']:.4f} | {m['min_ade_20']:.4f} / {m['min_fde_20']:.4f} | "
          f"{m['min_ade_20_lattice']:.4f} / {m['min_fde_20_lattice']:.4f} | {m['nll']:.4f} | {m['coverage_90']:.3f} | "
          f"scale {model.cov_scale:.3f}{extra} ({time.perf_counter() - t0:.0f} s) |", flush=True)
    return {"set": name, "config": label, **m, "cov_scale": model.cov_scale, "error_mix": mix}


def reference_scores(name: str, train, test) -> list[dict]:
    """cv and mairl fitted on the fitting windows and scored as :func:`predictor_scores` scores (seed 0)."""
    from mairl.evaluate import score_windows, summarize
    from mairl.predictors.cv import ConstantVelocity
    from mairl.predictors.game import MAIRLPredictor

    out = []
    for label, model in (("cv", ConstantVelocity()), ("mairl", MAIRLPredictor())):
        m = summarize(score_windows(model.fit(train), test, np.random.default_rng(0)))
        print(f"| {name} | {label} | {m['ade']:.4f} / {m['fde']:.4f} | {m['min_ade_20']:.4f} / {m['min_fde_20']:.4f} | "
              f"{m['min_ade_20_lattice']:.4f} / {m['min_fde_20_lattice']:.4f} | {m['nll']:.4f} | "
              f"{m['coverage_90']:.3f} | |", flush=True)
        out.append({"set": name, "config": label, **m})
    return out


def ade_fde(pred: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    e = np.linalg.norm(pred - truth, axis=-1)
    return float(e.mean()), float(e[:, -1].mean())


def point(w: np.ndarray, means: np.ndarray) -> np.ndarray:
    return np.einsum("am,amhi->ahi", w, means)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="experiments/dev_goals.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data-dir", type=Path, default=Path("../shared/data"))
    ap.add_argument("--sets", default="ethucy-dev,dense-dev,small-dev")
    ap.add_argument("--out", type=Path, default=None, help="also write the rows as JSON here")
    ap.add_argument("--config", default="",
                    help="GoalMixtureConfig fields, e.g. speed_gain=none,pref_speed=mean (default: the defaults)")
    ap.add_argument("--dev-fraction", type=float, default=0.6,
                    help="Speedway dev sets: the start-frame quantile that splits each recording's training windows "
                         "(mairl.data.development_splits; fitting windows end before it, scored ones start after it)")
    ap.add_argument("--speedway-training", choices=["own", "both"], default="own",
                    help="Speedway dev sets: fit each on its own recording's fitting windows (default) or on both "
                         "recordings' (mairl.data.development_splits speedway_training; dev_goals15.md, sixth pass)")
    ap.add_argument("--references", action="store_true", help="--study predictor: also fit and score cv and mairl")
    ap.add_argument("--cache", type=Path, default=None, help="pickle the fitted model and solved modes here (reused)")
    ap.add_argument("--study", choices=["all", "sampling", "posterior", "fifth", "predictor", "joint"], default="all",
                    help="sampling: only the best-of-20 study (third pass); posterior: the multi-start posterior "
                         "fit (fourth pass); fifth: best-of-20 and point-forecast levers (fifth pass); predictor: the "
                         "predictor (with --config) fitted and scored by mairl.evaluate (fifth pass); joint: the "
                         "posterior refitted with the two-scale error mixture (fifth pass); all: the first "
                         "and second passes' studies")
    args = ap.parse_args(argv)
    from mairl.evaluate import scene_contexts

    rows = []
    config = GoalMixtureConfig()
    for item in filter(None, args.config.split(",")):
        key, value = item.split("=")
        if key not in {f.name for f in fields(GoalMixtureConfig)}:
            ap.error(f"argument --config: unknown GoalMixtureConfig field {key!r}")
        old = getattr(config, key)
        config = replace(config, **{key: None if value == "none" else type(old or 1.0)(value)
                                    if not isinstance(old, str) else value})
    for split in development_splits(args.data_dir, dev_fraction=args.dev_fraction,
                                    speedway_training=args.speedway_training):
        if split.name not in args.sets.split(","):
            continue
        train, test = list(split.train), list(split.test)
        if args.study == "predictor":
            rows.append(predictor_scores(split.name, config, train, test, args.config or "default"))
            if args.references:
                rows.extend(reference_scores(split.name, train, test))
            continue
        tag = "" if not args.config else "-" + args.config.replace("=", "").replace(",", "-")
        path = args.cache / f"{split.name}{tag}.pkl" if args.cache else None
        if path is not None and path.exists():
            model, fit_c, test_c = pickle.loads(path.read_bytes())
        else:
            t0 = time.perf_counter()
            model = GoalMixturePredictor(config=config).fit(train)
            print(f"track {model.track}", flush=True)
            print(f"## {split.name}: fit {time.perf_counter() - t0:.0f} s; {json.dumps(model.fit_report)}",
                  flush=True)
            rng = np.random.default_rng(model.config.seed + 1)
            sel = np.sort(rng.choice(len(train), size=min(model.config.select_windows, len(train)), replace=False))
            fit_c = None if args.study == "posterior" else cache(model, [train[int(i)] for i in sel],
                                                                 own_tracks_out=True, train=train)
            test_c = cache(model, test, own_tracks_out=False, contexts=scene_contexts(test))
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(pickle.dumps((model, fit_c, test_c)))
        if args.study == "posterior":
            print(f"## {split.name}: cv {ade_fde(test_c.cv, test_c.truth)}; {json.dumps(model.fit_report)}")
            posterior_study(split.name, model, train, test_c, rows)
            continue
        g_max = fit_c.means.shape[1]
        fit_t, fit_mv = terms_of(fit_c, g_max)
        test_t, test_mv = terms_of(test_c, g_max)
        p = model.posterior
        params = np.array([p.kappa, p.kappa_last, p.prior_power, p.dist_power, p.keep_bias, p.turn_weight,
                           p.local_power])

        if args.study == "joint":
            joint_study(split.name, model, train, test_c, rows)
            continue
        if args.study == "fifth":
            print(f"## {split.name}: cv {ade_fde(test_c.cv, test_c.truth)}; {json.dumps(model.fit_report)}")
            fifth_study(split.name, model, fit_c, test_c, params, rows)
            continue
        if args.study == "sampling":
            print(f"## {split.name}: cv {ade_fde(test_c.cv, test_c.truth)}; {json.dumps(model.fit_report)}")
            print("| set | variant | ADE / FDE | minADE / minFDE@20 | NLL | coverage_90 |", flush=True)
            sampling_study(split.name, model, fit_c, test_c, params, rows)
            continue

        def report(name, pred, s=split.name, truth=test_c.truth):
            a, f = ade_fde(pred, truth)
            rows.append({"set": s, "variant": name, "ade": a, "fde": f})
            print(f"| {s} | {name} | {a:.3f} | {f:.3f} |", flush=True)

        report("cv", test_c.cv)
        report("keep-going mode", test_c.means[:, 0])
        err = np.linalg.norm(test_c.means - test_c.truth[:, None], axis=-1).mean(axis=-1)  # (A, M)
        err = np.where(test_c.valid, err, np.inf)
        best = np.argmin(err, axis=1)
        report("oracle hypothesis", test_c.means[np.arange(best.size), best])
        w = posterior_weights(params, test_t, test_c.valid, test_mv)
        report("default: fitted NLL posterior, top-5 mixture mean", point(top_k(w, 5), test_c.means))
        report("default posterior, all-hypotheses mixture mean", point(w, test_c.means))
        top = np.argmax(w, axis=1)
        report("default posterior, top mode", test_c.means[np.arange(top.size), top])
        # shrinkage of the mixture mean toward the keep-going mode: keep + lam (mix - keep), lam by least squares on
        # the fitting windows (one scalar), and lam = a + b * (1 - max weight) (flat posterior: shrink more)
        wf = top_k(posterior_weights(params, fit_t, fit_c.valid, fit_mv), 5)
        wt = top_k(w, 5)
        dfit = point(wf, fit_c.means) - fit_c.means[:, 0]
        rfit = fit_c.truth - fit_c.means[:, 0]
        lam = float((dfit * rfit).sum() / max((dfit * dfit).sum(), 1e-12))
        report(f"default posterior, shrunk to keep going (lam {lam:.2f})",
               test_c.means[:, 0] + lam * (point(wt, test_c.means) - test_c.means[:, 0]))
        basis_f = np.stack([np.ones(wf.shape[0]), 1 - wf.max(axis=1)], axis=1)  # (A, 2)
        xf = (basis_f[:, None, None, :] * dfit[..., None]).reshape(-1, 2)
        ab = np.linalg.lstsq(xf, rfit.reshape(-1), rcond=None)[0]
        basis_t = np.stack([np.ones(wt.shape[0]), 1 - wt.max(axis=1)], axis=1)
        lam_t = basis_t @ ab
        report(f"default posterior, shrunk by flatness (a {ab[0]:.2f}, b {ab[1]:.2f})",
               test_c.means[:, 0] + lam_t[:, None, None] * (point(wt, test_c.means) - test_c.means[:, 0]))
        cov = model.cov_scale * test_c.cov
        for kk in (5, 8, g_max):
            for sysm in (False, True):
                for temp in (1.0, 1.5, 2.0):
                    wk = top_k(posterior_weights(params, test_t, test_c.valid, test_mv, temperature=temp), kk)
                    ma, mf, nl = best_of(wk, test_c.means, cov, test_c.truth, 20, np.random.default_rng(0), sysm)
                    print(f"| {split.name} | best-of-20: K {kk}, {'systematic' if sysm else 'random'} modes, "
                          f"temperature {temp} | {ma:.3f} | {mf:.3f} | NLL {nl:.3f} |", flush=True)
        ff, fk, fmv = extended_features(fit_c, g_max)
        tf, tk, tmv = extended_features(test_c, g_max)
        n_d, n_e = ff.shape[-1], fk.shape[-1] - ff.shape[-1]
        basic = np.zeros(n_d + n_e, bool)
        basic[[0, 1, 4, 5, 6, 7, n_d]] = True  # the default posterior's terms
        for obj in ("nll", "ce", "mse", "ade"):
            for fname, mask in (("basic", basic), ("extended", None)):
                t1 = time.perf_counter()
                th, res = fit_linear(obj, ff, fk, fit_c.valid, fmv, fit_c.means, fit_c.truth, fit_c.cov, mask)
                w = linear_posterior(th, tf, tk, test_c.valid, tmv)
                gn = float(np.linalg.norm(res.jac)) if res.jac is not None else float("nan")
                tag = f"{obj} fit, {fname} terms (|grad| {gn:.1e}, {time.perf_counter() - t1:.0f} s)"
                report(tag + ", top-5 mean", point(top_k(w, 5), test_c.means))
                report(tag + ", all mean", point(w, test_c.means))
                top = np.argmax(w, axis=1)
                report(tag + ", top mode", test_c.means[np.arange(top.size), top])
                print("theta", np.round(th, 3).tolist(), flush=True)
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
