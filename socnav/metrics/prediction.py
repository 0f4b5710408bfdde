"""Closed-loop prediction quality: the forecasts the planner used (Episode.forecasts) against what the pedestrians
then did (Episode.ped_states).

A forecast made at tick k (time t_k) predicts pedestrian i at lead times tau_h = (h + 1) dt_f, h = 0..H-1, with
mean mu_kih and covariance Sigma_kih. The truth x_i(t_k + tau) is the recorded position, linearly interpolated
between instants; a (k, i, tau) pair counts when i is present at t_k and at the instants around t_k + tau, and
t_k + tau lies within the episode (pedestrians leave at their goals: their futures beyond are not scored).

- ADE@T = mean over pairs (k, i) scorable up to T of mean_{tau = dt, 2 dt, .., T} |mu_ki(tau) - x_i(t_k + tau)|,
  on the episode's tick grid dt, with the mean forecast linearly interpolated in lead time (mu_ki(0) = x_i(t_k)),
  as a planner resamples it; FDE@T = mean over the same pairs of |mu_ki(T) - x_i(t_k + T)| [m]. NaN when the
  forecasts do not reach T or no pair is scorable. T = H dt_f gives the full-horizon ADE/FDE.
- NLL = mean over scorable (k, i, h) of 0.5 e^T S^-1 e + 0.5 log det(2 pi S), e = x - mu, S = Sigma + floor I [nats].
- coverage@p = share of scorable (k, i, h) with e^T S^-1 e <= chi2_2(p) = -2 ln(1 - p) (0.5 for a calibrated
  forecast at p = 0.5, and so on) [1].

Gaussian-mixture forecasts (a ForecastLog with modes): ADE/FDE of the logged mixture mean; NLL of the mixture
density -log sum_k w_k N(x; mu_k, S_k), S_k = Sigma_k + floor I; coverage of the mixture's highest-density region
(mairl.evaluate.hdr_statistic: the HDR mass of the truth estimated from ``HDR_SAMPLES`` samples, seed 0, as its
chi-square equivalent). Rows whose weight sits on one mode are scored exactly as that Gaussian.
"""

from __future__ import annotations

import numpy as np

from mairl.evaluate import coverage, error_mahalanobis2, error_nll, hdr_statistic, mixture_density_nll
from mairl.types import GaussianMixtureForecast
from socnav.episode import Episode

PREDICTION_HORIZONS_S: tuple[float, ...] = (1.0, 2.0, 4.0)
"""Lead times [s] of the per-horizon ADE/FDE entries of the registry."""

COVERAGE_LEVELS: tuple[float, ...] = (0.5, 0.9, 0.95)
"""Probability levels of the coverage entries of the registry."""

_EPS = 1e-9

HDR_SAMPLES = 200
"""Samples per (forecast, pedestrian, step) of the mixture HDR coverage."""

_CHUNK = 256
"""(forecast, pedestrian) rows scored at once (bounds the HDR samples' memory)."""


def truth_at(ep: Episode, lead: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Recorded positions at t_k + lead for every forecast tick k: (K, L, N, 2) [m] and whether they are
    scorable (K, L, N) bool. lead (L,) [s] > 0; K = number of forecasts (the ticks 0..K-1)."""
    assert ep.forecasts is not None
    k = ep.forecasts.mean.shape[0]
    last = ep.ped_states.shape[0] - 1
    f = np.arange(k)[:, None] + np.asarray(lead, dtype=float)[None, :] / ep.dt  # (K, L) fractional instants
    i0 = np.clip(np.floor(f + _EPS).astype(np.int64), 0, last)  # (K, L)
    w = np.clip(f - i0, 0.0, 1.0)  # (K, L)
    i1 = np.clip(np.where(w > _EPS, i0 + 1, i0), 0, last)
    pos = ep.ped_states[:, :, :2]
    x = (1.0 - w)[..., None, None] * pos[i0] + w[..., None, None] * pos[i1]  # (K, L, N, 2)
    ok = (f <= last + _EPS)[..., None] & ep.ped_active[i0] & ep.ped_active[i1] & ep.ped_active[:k, None, :]
    return x, ok


def _mean_at(ep: Episode, lead: np.ndarray) -> np.ndarray:
    """Forecast mean interpolated in lead time (K, L, N, 2) [m], from the present position at lead 0."""
    assert ep.forecasts is not None
    fc = ep.forecasts
    k = fc.mean.shape[0]
    nodes = np.concatenate([ep.ped_states[:k, :, None, :2], fc.mean], axis=2)  # (K, N, H+1, 2)
    s = np.asarray(lead, dtype=float) / fc.dt  # (L,) in forecast steps
    j0 = np.clip(np.floor(s + _EPS).astype(np.int64), 0, fc.mean.shape[2] - 1)
    w = np.clip(s - j0, 0.0, 1.0)
    j1 = np.minimum(j0 + 1, fc.mean.shape[2])
    m = (1.0 - w)[None, None, :, None] * nodes[:, :, j0] + w[None, None, :, None] * nodes[:, :, j1]  # (K, N, L, 2)
    return np.swapaxes(m, 1, 2)  # (K, L, N, 2)


def compute_ade_fde(ep: Episode, horizon: float | None = None) -> tuple[float, float]:
    """(ADE@T, FDE@T) [m] for T = horizon [s] (None: the forecasts' full horizon H dt_f); NaN without forecasts."""
    fc = ep.forecasts
    if fc is None or fc.mean.shape[0] == 0 or fc.mean.shape[2] == 0:
        return float("nan"), float("nan")
    full = fc.mean.shape[2] * fc.dt
    t = full if horizon is None else float(horizon)
    if t > full + _EPS:
        return float("nan"), float("nan")
    steps = int(np.floor(t / ep.dt + _EPS))
    lead = ep.dt * np.arange(1, steps + 1)
    if steps == 0 or abs(lead[-1] - t) > 1e-6:
        lead = np.append(lead[lead < t - 1e-6], t)  # the grid, ending exactly at T
    x, ok = truth_at(ep, lead)  # (K, L, N, 2), (K, L, N)
    err = np.linalg.norm(_mean_at(ep, lead) - x, axis=-1)  # (K, L, N)
    pair = ok.all(axis=1)  # (K, N): scorable up to T
    if not pair.any():
        return float("nan"), float("nan")
    ade = err.mean(axis=1)[pair].mean()
    fde = err[:, -1][pair].mean()
    return float(ade), float(fde)


def score_forecasts(ep: Episode, cov_floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Squared Mahalanobis distances e^T S^-1 e and NLLs [nats] of the scorable (k, i, h) at the forecast's own
    steps, both (M,); empty without forecasts. The scores are mairl's (mairl.evaluate.error_mahalanobis2 and
    error_nll), on S = Sigma + cov_floor I."""
    fc = ep.forecasts
    if fc is None or fc.mean.shape[0] == 0 or fc.mean.shape[2] == 0:
        return np.zeros(0), np.zeros(0)
    lead = fc.dt * np.arange(1, fc.mean.shape[2] + 1)  # (H,)
    x, ok = truth_at(ep, lead)  # (K, H, N, 2), (K, H, N)
    ok = np.swapaxes(ok, 1, 2)  # (K, N, H)
    if fc.mode_weights is not None and fc.mode_mean is not None and fc.mode_cov is not None:
        return _score_mixtures(fc, np.swapaxes(x, 1, 2), ok, cov_floor)
    e = np.swapaxes(x, 1, 2)[ok] - fc.mean[ok]  # (M, 2)
    s = fc.cov[ok] + cov_floor * np.eye(2)  # (M, 2, 2)
    return error_mahalanobis2(e, s), error_nll(e, s)


def _score_mixtures(fc, truth: np.ndarray, ok: np.ndarray, cov_floor: float) -> tuple[np.ndarray, np.ndarray]:
    """(chi-square statistics, NLLs) of the scorable (k, i, h) under logged mixtures; truth (K, N, H, 2)."""
    k, n, m = fc.mode_weights.shape
    h = fc.mode_mean.shape[3]
    w = fc.mode_weights.reshape(k * n, m)
    mean = fc.mode_mean.reshape(k * n, m, h, 2)
    cov = fc.mode_cov.reshape(k * n, m, h, 2, 2) + cov_floor * np.eye(2)
    x = truth.reshape(k * n, h, 2)
    rows = np.flatnonzero(ok.reshape(k * n, h).any(axis=1))
    m2 = np.full((k * n, h), np.nan)
    nll = np.full((k * n, h), np.nan)
    single = w.max(axis=1) >= 1.0 - 1e-12  # one mode carries all the weight: exactly that Gaussian
    top = np.argmax(w, axis=1)
    one = rows[single[rows]]
    if one.size:
        e = x[one] - mean[one, top[one]]
        m2[one] = error_mahalanobis2(e, cov[one, top[one]])
        nll[one] = error_nll(e, cov[one, top[one]])
    many = rows[~single[rows]]
    rng = np.random.default_rng(0)
    for start in range(0, many.size, _CHUNK):
        r = many[start:start + _CHUNK]
        f = GaussianMixtureForecast(w[r], mean[r], cov[r], fc.dt)
        m2[r] = hdr_statistic(f, x[r], rng, HDR_SAMPLES)
        nll[r] = mixture_density_nll(f, x[r][None])[0]
    sel = ok.reshape(k * n, h)
    return m2[sel], nll[sel]


def nll_of(nll: np.ndarray) -> float:
    """Mean of the per-sample NLLs [nats] (NaN if none)."""
    return float(nll.mean()) if nll.size else float("nan")


coverage_of = coverage
"""Share of squared Mahalanobis distances within chi2_2(level) (mairl.evaluate.coverage; NaN if none)."""


def compute_nll(ep: Episode, cov_floor: float = 1e-4) -> float:
    """Mean Gaussian negative log-likelihood of the truth under the forecasts [nats] (NaN without forecasts)."""
    return nll_of(score_forecasts(ep, cov_floor)[1])


def compute_coverage(ep: Episode, level: float, cov_floor: float = 1e-4) -> float:
    """Share of the truth inside the forecast's `level` ellipse: mean [e^T S^-1 e <= -2 ln(1 - level)] [1]."""
    return coverage_of(score_forecasts(ep, cov_floor)[0], level)
