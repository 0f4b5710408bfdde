"""Prediction metrics and the evaluation loop (pure: no files, no printing).

Metrics, per scene, over all agent-windows of its test windows (an agent-window = one agent in one window;
averages are over agent-windows, not per window first — that is how the reference numbers are computed):

- ``ade`` [m]: mean over agent-windows and the H predicted steps of the L2 error of the forecast mean.
- ``fde`` [m]: mean over agent-windows of the L2 error of the mean at the last step.
- ``min_ade_20`` / ``min_fde_20`` [m]: K = 20 independent trajectory samples of the forecast
  (:func:`independent_samples`: the field's convention, like for like with published best-of-20 numbers); per
  agent-window the smallest ADE (FDE) over the samples (each minimum taken on its own), then averaged.
- ``min_ade_20_lattice`` / ``min_fde_20_lattice`` [m]: the same from 20 lattice draws of the same forecast
  (:func:`lattice_samples`: modes by systematic sampling of the weights, each mode's normal pairs a randomized
  lattice; every draw still marginally a draw from the forecast, the 20 spread evenly).
- ``nll`` [nats]: Gaussian negative log-likelihood of the true position under the step's marginal
  N(mean, cov), ``0.5 d^2 + 0.5 log det(cov) + log(2 pi)`` (d^2 the squared Mahalanobis distance), averaged over
  agent-windows and steps. It is the NLL of a 2-D density in m^-2, so it depends on the unit (metres here);
  lower is better, and it may be negative.
- ``coverage_50/90/95``: fraction of (agent-window, step) pairs whose true position lies inside the forecast's
  50/90/95% ellipse, ``d^2 <= chi2_2.ppf(p) = -2 log(1 - p)``; a calibrated forecast scores p.
- ``n_windows``, ``n_agent_windows``: counts.

Gaussian-mixture forecasts (:class:`mairl.types.GaussianMixtureForecast`, K modes; a Gaussian is K = 1 and is scored
exactly as above, bit for bit): ADE/FDE of the mixture mean; best-of-20 by the same two draw conventions as every
forecast (:data:`BEST_OF_DRAWS`; a Gaussian and its K = 1 mixture get identical draws); NLL of the mixture
density -log sum_k w_k N(x; mu_k, S_k); coverage of the highest-density region (HDR): the truth is inside the
level-p region when the mixture mass of {x : p(x) > p(truth)} is at most p. That mass is estimated per
(agent-window, step) from ``HDR_SAMPLES`` samples of the step's marginal mixture (the fraction whose density exceeds
the truth's) and stored as the equivalent chi-square statistic -2 log(1 - mass), so the coverage rule is the same
for both types (for a Gaussian the HDR is the Mahalanobis ellipse and the statistic is d^2 itself).

The scene ``"mean"`` averages each metric over the scenes (unweighted); its counts are totals.
"""

from __future__ import annotations

import time
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from mairl.data.protocols import SceneSplit
from mairl.data.windows import Window
from mairl.goals import TrackHistory
from mairl.predictors import Predictor, SceneContext, ScenePredictor, get_predictor
from mairl.types import GaussianForecast, GaussianMixtureForecast, as_mixture

__all__ = [
    "COVERAGE_LEVELS",
    "Evaluation",
    "ForecastScores",
    "MEAN_SCENE",
    "ade",
    "coverage",
    "displacement_error",
    "evaluate",
    "fde",
    "error_mahalanobis2",
    "error_nll",
    "gaussian_nll",
    "hdr_statistic",
    "BEST_OF_DRAWS",
    "independent_samples",
    "lattice_normals",
    "lattice_samples",
    "mode_groups",
    "mahalanobis2",
    "mixture_density_nll",
    "metric_units",
    "min_ade_fde",
    "score_forecast",
    "score_windows",
    "stratified_samples",
    "summarize",
]

COVERAGE_LEVELS = (0.50, 0.90, 0.95)
"""Nominal levels of the coverage metrics."""

MEAN_SCENE = "mean"
"""Name of the pseudo-scene that averages the scenes."""

LOG_2PI = float(np.log(2.0 * np.pi))

HDR_SAMPLES = 400
"""Samples per (agent-window, step) that estimate a mixture's highest-density-region mass (binomial standard
error <= 0.025 per point; coverage averages thousands of points)."""


BEST_OF_DRAWS = ("independent", "lattice")
"""The two ways every forecast's best-of-k samples are drawn, both reported: ``independent``
(:func:`independent_samples`, metrics ``min_ade_K`` / ``min_fde_K``) and ``lattice`` (:func:`lattice_samples`,
``min_ade_K_lattice`` / ``min_fde_K_lattice``). The same rule for a Gaussian (K = 1) and for a mixture."""


# --------------------------------------------------------------------------------------------------------------
# Metric kernels


def displacement_error(mean: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(N, H) L2 distance [m] between predicted (N, H, 2) and true (N, H, 2) positions."""
    return np.linalg.norm(mean - truth, axis=-1)


def ade(error: np.ndarray) -> float:
    """Average displacement error [m]: mean of an (A, H) error array over agents and steps."""
    return float(np.mean(error))


def fde(error: np.ndarray) -> float:
    """Final displacement error [m]: mean of the last column of an (A, H) error array."""
    return float(np.mean(error[:, -1]))


def min_ade_fde(samples: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best-of-K errors per agent: samples (K, N, H, 2), truth (N, H, 2) -> (min ADE (N,), min FDE (N,)) [m].

    The two minima are taken independently (the sample with the best ADE need not have the best FDE).
    """
    err = np.linalg.norm(samples - truth[None], axis=-1)  # (K, N, H)
    return err.mean(axis=2).min(axis=0), err[:, :, -1].min(axis=0)


def error_mahalanobis2(error: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """(...) squared Mahalanobis distance e^T S^-1 e of errors e = truth - mean (..., 2) [m] under covariances
    S (..., 2, 2) [m^2] (the off-diagonal symmetrized); singular covariances give inf or NaN."""
    a, b, cc = cov[..., 0, 0], 0.5 * (cov[..., 0, 1] + cov[..., 1, 0]), cov[..., 1, 1]  # (...) each
    det = a * cc - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        return (cc * error[..., 0] ** 2 - 2.0 * b * error[..., 0] * error[..., 1] + a * error[..., 1] ** 2) / det


def error_nll(error: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """(...) negative log-density [nats] of errors e = truth - mean (..., 2) [m] under 2-D N(0, S), S (..., 2, 2)
    [m^2]: ``0.5 e^T S^-1 e + 0.5 log det(S) + log(2 pi)``; singular covariances give inf."""
    det = cov[..., 0, 0] * cov[..., 1, 1] - cov[..., 0, 1] * cov[..., 1, 0]  # (...)
    with np.errstate(divide="ignore", invalid="ignore"):
        return 0.5 * error_mahalanobis2(error, cov) + 0.5 * np.log(det) + LOG_2PI


def mahalanobis2(forecast: GaussianForecast, truth: np.ndarray) -> np.ndarray:
    """(N, H) squared Mahalanobis distance of truth (N, H, 2) [m] under each step's N(mean, cov)."""
    return error_mahalanobis2(truth - forecast.mean, forecast.cov)


def gaussian_nll(forecast: GaussianForecast, truth: np.ndarray) -> np.ndarray:
    """(N, H) negative log-density [nats] of truth (N, H, 2) [m] under each step's 2-D N(mean, cov)
    (:func:`error_nll` of the errors)."""
    return error_nll(truth - forecast.mean, forecast.cov)


def coverage(m2: np.ndarray, level: float) -> float:
    """Fraction of squared Mahalanobis distances (any shape) inside the ``level`` ellipse of a 2-D Gaussian,
    m2 <= chi2_2(level) = -2 ln(1 - level) [1]; NaN when there are none."""
    return float(np.mean(m2 <= -2.0 * np.log1p(-level))) if m2.size else float("nan")


def mixture_density_nll(forecast: GaussianMixtureForecast, points: np.ndarray) -> np.ndarray:
    """(S, N, H) negative log-density [nats] of points (S, N, H, 2) [m] under each agent's and step's marginal
    mixture sum_k w_k N(mean_k, cov_k) (zero-weight modes contribute nothing)."""
    e = points[:, :, None] - forecast.mean[None]  # (S, N, K, H, 2)
    comp = error_nll(e, forecast.cov[None])  # (S, N, K, H)
    with np.errstate(divide="ignore"):
        logw = np.log(forecast.weights)[None, :, :, None]  # (1, N, K, 1)
    lc = np.where(np.isfinite(logw), logw - comp, -np.inf)
    top = np.max(lc, axis=2)  # (S, N, H)
    return -(top + np.log(np.sum(np.exp(lc - top[:, :, None]), axis=2)))


def hdr_statistic(forecast: GaussianMixtureForecast, truth: np.ndarray, rng: np.random.Generator,
                  n_samples: int = HDR_SAMPLES) -> np.ndarray:
    """(N, H) chi-square equivalent -2 log(1 - m) of the estimated HDR mass m of the truth (N, H, 2) [m]: m is the
    fraction of ``n_samples`` draws from each step's marginal mixture whose density exceeds the truth's (module
    docstring); m = 1 is mapped to +inf (outside every region)."""
    n, k, h = forecast.mean.shape[:3]
    u = rng.random((n_samples, n, h))
    cdf = np.cumsum(forecast.weights, axis=1)  # (N, K)
    mode = np.minimum((u[..., None] > cdf[None, :, None, :]).sum(axis=-1), k - 1)  # (S, N, H)
    ni, hi = np.arange(n)[None, :, None], np.arange(h)[None, None, :]
    chol = np.linalg.cholesky(forecast.cov + 1e-12 * np.eye(2))  # (N, K, H, 2, 2)
    z = rng.standard_normal((n_samples, n, h, 2))
    pts = forecast.mean[ni, mode, hi] + np.einsum("snhij,snhj->snhi", chol[ni, mode, hi], z)  # (S, N, H, 2)
    nll_pts = mixture_density_nll(forecast, pts)  # (S, N, H)
    nll_truth = mixture_density_nll(forecast, truth[None])[0]  # (N, H)
    mass = np.mean(nll_pts < nll_truth[None], axis=0)
    with np.errstate(divide="ignore"):
        return -2.0 * np.log1p(-mass)


# --------------------------------------------------------------------------------------------------------------
# Scores of many forecasts


@dataclass(frozen=True, eq=False)
class ForecastScores:
    """Per agent-window scores of one predictor on a list of windows; A agent-windows, H steps.

    Fields:
        window: (A,) index of the window each row comes from.
        error: (A, H) L2 error of the forecast mean [m].
        min_ade: (A,) best-of-K ADE [m], independent draws.
        min_fde: (A,) best-of-K FDE [m], independent draws.
        mahalanobis2: (A, H) squared Mahalanobis distance of the truth.
        nll: (A, H) Gaussian negative log-likelihood [nats].
        k: number of samples behind min_ade / min_fde.
        n_windows: number of windows scored.
        min_ade_lattice: (A,) best-of-K ADE [m], lattice draws.
        min_fde_lattice: (A,) best-of-K FDE [m], lattice draws.
    """

    window: np.ndarray
    error: np.ndarray
    min_ade: np.ndarray
    min_fde: np.ndarray
    mahalanobis2: np.ndarray
    nll: np.ndarray
    k: int
    n_windows: int
    min_ade_lattice: np.ndarray
    min_fde_lattice: np.ndarray

    @property
    def n_agent_windows(self) -> int:
        return int(self.window.shape[0])

    @property
    def rmse(self) -> np.ndarray:
        """(A,) per-trajectory RMSE of the mean [m]: sqrt of the mean over steps of the squared error."""
        return np.sqrt(np.mean(self.error**2, axis=1))

    @staticmethod
    def concat(parts: Sequence[ForecastScores], k: int, horizon: int) -> ForecastScores:
        if not parts:
            empty = np.zeros((0, horizon))
            return ForecastScores(np.zeros(0, dtype=np.int64), empty, np.zeros(0), np.zeros(0), empty, empty, k, 0,
                                  np.zeros(0), np.zeros(0))
        offsets = np.cumsum([0] + [p.n_windows for p in parts[:-1]])
        return ForecastScores(
            window=np.concatenate([p.window + o for p, o in zip(parts, offsets, strict=True)]),
            error=np.concatenate([p.error for p in parts]),
            min_ade=np.concatenate([p.min_ade for p in parts]),
            min_fde=np.concatenate([p.min_fde for p in parts]),
            mahalanobis2=np.concatenate([p.mahalanobis2 for p in parts]),
            nll=np.concatenate([p.nll for p in parts]),
            k=k,
            n_windows=int(sum(p.n_windows for p in parts)),
            min_ade_lattice=np.concatenate([p.min_ade_lattice for p in parts]),
            min_fde_lattice=np.concatenate([p.min_fde_lattice for p in parts]),
        )


def score_forecast(
    forecast: GaussianForecast | GaussianMixtureForecast, truth: np.ndarray, rng: np.random.Generator, k: int = 20,
    lattice_rng: np.random.Generator | None = None,
) -> ForecastScores:
    """Score one forecast against the truth (N, H, 2) [m].

    Best-of-``k`` under both conventions (:data:`BEST_OF_DRAWS`): ``k`` independent draws from ``rng``, then ``k``
    lattice draws from ``lattice_rng`` (default: ``rng``, after the independent ones). A Gaussian is scored as its
    K = 1 mixture (identical draws and numbers); a mixture's HDR coverage then draws from ``rng``.
    """
    mixture = as_mixture(forecast)
    mean = mixture.mixture_mean()
    if mean.shape != truth.shape:
        raise ValueError(f"forecast mean {mean.shape} and truth {truth.shape} differ in shape")
    min_a, min_f = min_ade_fde(independent_samples(mixture, k, rng), truth)
    lat_a, lat_f = min_ade_fde(lattice_samples(mixture, k, rng if lattice_rng is None else lattice_rng), truth)
    if mixture.n_modes == 1:  # a Gaussian: its HDR is the Mahalanobis ellipse, exact
        single = mixture.top_mode()
        m2, nll = mahalanobis2(single, truth), gaussian_nll(single, truth)
    else:
        m2, nll = hdr_statistic(mixture, truth, rng), mixture_density_nll(mixture, truth[None])[0]
    return ForecastScores(
        window=np.zeros(truth.shape[0], dtype=np.int64),
        error=displacement_error(mean, truth),
        min_ade=min_a,
        min_fde=min_f,
        mahalanobis2=m2,
        nll=nll,
        k=k,
        n_windows=1,
        min_ade_lattice=lat_a,
        min_fde_lattice=lat_f,
    )


def mode_groups(mode: np.ndarray, key: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rank and size (both (k, N) int) of each sample's group in a mode assignment mode (k, N) (sample j of
    agent n draws mode ``mode[j, n]``): a group is the samples of one agent and one mode; the rank orders them by
    sample index, or by ``key`` (k, N) when given (random keys: a uniformly random order)."""
    k, n = mode.shape
    first = np.broadcast_to(np.arange(k)[:, None], (k, n)) if key is None else key
    order = np.lexsort((first, mode), axis=0)  # (k, N): by mode, then by the key
    sorted_mode = np.take_along_axis(mode, order, axis=0)
    new = np.ones((k, n), bool)
    new[1:] = sorted_mode[1:] != sorted_mode[:-1]
    start = np.maximum.accumulate(np.where(new, np.arange(k)[:, None], 0), axis=0)  # first sorted row of the group
    rank = np.empty((k, n), np.int64)
    np.put_along_axis(rank, order, np.arange(k)[:, None] - start, axis=0)
    size = (mode[:, None, :] == mode[None, :, :]).sum(axis=1)  # (k, N)
    return rank, size


def _lattice_generator(n: int) -> int:
    """The generator g of the n-point rank-1 lattice (j / n, j g / n mod 1): the integer coprime to n nearest to
    n (1 - 1 / golden ratio) (a Fibonacci lattice when n is a Fibonacci number; g = 1 for n <= 3)."""
    target = n * (1.0 - 2.0 / (1.0 + np.sqrt(5.0)))
    return min((g for g in range(1, n + 1) if np.gcd(g, n) == 1), key=lambda g: (abs(g - target), g))


def lattice_normals(mode: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(k, N, 2) standard normal pairs for k samples per agent whose modes are ``mode`` (k, N): a randomly shifted
    rank-1 lattice in polar coordinates within each group of n samples of one agent and mode
    (:func:`mode_groups`; ranks j = 0..n-1). Sample j gets the angle 2 pi (phi + j / n) and the radius
    sqrt(-2 log(1 - u)), u = (v + (j g + c mod n)) / n, with g = :func:`_lattice_generator` (n), phi, v uniform
    on [0, 1) and c uniform on {0, .., n-1}, drawn per group.

    Each sample is marginally exactly N(0, I): its angle is uniform (phi is), its u is uniform (j g + c mod n is
    uniform on {0, .., n-1}, v on [0, 1)), the two are independent, and a uniform angle with a Rayleigh radius is
    the Box-Muller construction of a standard normal pair. So, with the mode drawn from the weights, every sample
    is marginally a draw from the mixture (the distribution being scored). Jointly the n samples of a group are not
    independent: they are spread evenly in direction and in probability radius (randomized quasi-Monte Carlo), so
    best-of-k covers the mode's Gaussian with fewer gaps and clusters than k independent draws. A group of one
    sample is one ordinary normal draw."""
    k, n = mode.shape
    m = int(mode.max()) + 1
    phi, v, c = rng.random((n, m)), rng.random((n, m)), rng.random((n, m))
    rank, size = mode_groups(mode)
    table = np.ones(k + 1, np.int64)
    for i in np.unique(size):  # the group sizes present, not all of 1..k
        table[i] = _lattice_generator(int(i))
    agent = np.arange(n)[None]
    shift = np.minimum(np.floor(c[agent, mode] * size), size - 1).astype(np.int64)
    u = (v[agent, mode] + (rank * table[size] + shift) % size) / size
    angle = 2.0 * np.pi * (phi[agent, mode] + rank / size)
    radius = np.sqrt(-2.0 * np.log1p(-u))
    return np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)


def stratified_samples(forecast: GaussianMixtureForecast, k: int, rng: np.random.Generator,
                       normals: str = "independent") -> np.ndarray:
    """(k, N, H, 2) trajectory samples of a mixture with the modes drawn by systematic (stratified) sampling:
    per agent one uniform u, sample j takes the mode whose cumulative weight interval holds (u + j) / k (each
    draw is marginally a draw from the mixture; each mode gets floor or ceil of k w_k of the samples, not a
    multinomial count), then one standard normal pair per (sample, agent) shared by all steps, scaled by the
    mode's Cholesky factors (as :meth:`GaussianMixtureForecast.sample`).

    normals: ``independent`` (the pairs drawn independently) or ``lattice`` (:func:`lattice_normals`: each pair
    still marginally N(0, I), the pairs of one mode's samples spread evenly; what the scores use)."""
    n = forecast.n_agents
    u = (rng.random(n)[None] + np.arange(k)[:, None]) / k  # (k, N)
    cdf = np.cumsum(forecast.weights, axis=1)  # (N, M)
    mode = np.minimum((u[..., None] > cdf[None]).sum(axis=-1), forecast.n_modes - 1)  # (k, N)
    if normals == "independent":
        z = rng.standard_normal((k, n, 2))
    elif normals == "lattice":
        z = lattice_normals(mode, rng)
    else:
        raise ValueError(f"stratified_samples: normals must be 'independent' or 'lattice', got {normals!r}")
    return _mode_samples(forecast, mode, z)


def _mode_samples(forecast: GaussianMixtureForecast, mode: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(k, N, H, 2) samples: sample j of agent n is mode ``mode[j, n]``'s mean plus its Cholesky factors times the
    normal pair ``z[j, n]`` (k, N, 2), shared by all steps."""
    idx = np.arange(forecast.n_agents)[None]
    chol = np.linalg.cholesky(forecast.cov[idx, mode] + 1e-12 * np.eye(2))  # (k, N, H, 2, 2)
    return forecast.mean[idx, mode] + np.einsum("knhij,knj->knhi", chol, z)


def independent_samples(forecast: GaussianMixtureForecast, k: int, rng: np.random.Generator) -> np.ndarray:
    """(k, N, H, 2) k independent trajectory draws of each agent's forecast (the field's best-of-k convention):
    per (sample, agent) a mode by weight (inverse CDF of a uniform; a one-mode forecast needs no draw), then one
    standard normal pair shared by all steps, scaled by the mode's Cholesky factors. A K = 1 mixture draws
    exactly what :meth:`GaussianForecast.sample` draws."""
    n = forecast.n_agents
    if forecast.n_modes == 1:
        mode = np.zeros((k, n), np.int64)
    else:
        u = rng.random((k, n))
        mode = np.minimum((u[..., None] > np.cumsum(forecast.weights, axis=1)[None]).sum(axis=-1),
                          forecast.n_modes - 1)  # (k, N)
    return _mode_samples(forecast, mode, rng.standard_normal((k, n, 2)))


def lattice_samples(forecast: GaussianMixtureForecast, k: int, rng: np.random.Generator) -> np.ndarray:
    """(k, N, H, 2) k lattice draws of each agent's forecast: modes by systematic sampling, normal pairs by
    :func:`lattice_normals` (:func:`stratified_samples` with ``normals="lattice"``); each draw marginally a draw
    from the forecast, the k spread evenly (never worse in expectation than independent draws on a Gaussian,
    ``tests/test_evaluate_best_of.py``)."""
    return stratified_samples(forecast, k, rng, normals="lattice")


def scene_contexts(windows: Sequence[Window]) -> list[SceneContext]:
    """Each window's :class:`SceneContext`: its recording and that recording's rows (the union of the windows'
    rows) at frames up to the window's last observed frame."""
    history = TrackHistory.from_windows(windows)
    by_source = {str(src): history.of_source(src) for src in set(history.source.tolist())}
    out = []
    for w in windows:
        last = int(w.frame[w.n_obs - 1])
        out.append(SceneContext(w.source, last, by_source[w.source].until(last)))
    return out


def score_windows(
    predictor: Predictor,
    windows: Sequence[Window],
    rng: np.random.Generator,
    *,
    k: int = 20,
    progress: Callable[[int], None] | None = None,
    lattice_rng: np.random.Generator | None = None,
) -> ForecastScores:
    """Predict every window from its observation only and score it against its future.

    ``rng`` drives the predictor and the independent best-of-k draws; ``lattice_rng`` the lattice draws (default
    ``rng``; :func:`evaluate` passes a generator of its own, so that adding the lattice column left every earlier
    independent-draw number unchanged).

    ``progress`` (if given) is called with 1 after each window. A :class:`ScenePredictor` is given each
    window's :class:`SceneContext` (:func:`scene_contexts`: nothing after the window's last observed frame).
    """
    parts = []
    contexts = scene_contexts(windows) if isinstance(predictor, ScenePredictor) else None
    for i, w in enumerate(windows):
        if contexts is not None:
            forecast = predictor.predict_in_scene(w.observation, w.n_pred, rng, contexts[i])
        else:
            forecast = predictor.predict(w.observation, w.n_pred, rng)
        parts.append(score_forecast(forecast, w.future, rng, k, lattice_rng))
        if progress is not None:
            progress(1)
    horizon = windows[0].n_pred if windows else 0
    return ForecastScores.concat(parts, k, horizon)


def metric_units(k: int = 20) -> dict[str, str]:
    """Metric name -> unit, in report order."""
    units = {"ade": "m", "fde": "m", f"min_ade_{k}": "m", f"min_fde_{k}": "m", f"min_ade_{k}_lattice": "m",
             f"min_fde_{k}_lattice": "m", "nll": "nats"}
    units.update({f"coverage_{round(100 * p)}": "fraction" for p in COVERAGE_LEVELS})
    units.update({"n_windows": "count", "n_agent_windows": "count"})
    return units


def summarize(scores: ForecastScores) -> dict[str, float]:
    """The scene metrics (see the module docstring) from per agent-window scores."""
    if scores.n_agent_windows == 0:
        out = {name: float("nan") for name in metric_units(scores.k)}
        out.update(n_windows=scores.n_windows, n_agent_windows=0)
        return out
    out: dict[str, float] = {
        "ade": ade(scores.error),
        "fde": fde(scores.error),
        f"min_ade_{scores.k}": float(np.mean(scores.min_ade)),
        f"min_fde_{scores.k}": float(np.mean(scores.min_fde)),
        f"min_ade_{scores.k}_lattice": float(np.mean(scores.min_ade_lattice)),
        f"min_fde_{scores.k}_lattice": float(np.mean(scores.min_fde_lattice)),
        "nll": float(np.mean(scores.nll)),
    }
    for p in COVERAGE_LEVELS:
        out[f"coverage_{round(100 * p)}"] = coverage(scores.mahalanobis2, p)
    out["n_windows"] = scores.n_windows
    out["n_agent_windows"] = scores.n_agent_windows
    return out


# --------------------------------------------------------------------------------------------------------------
# The evaluation loop


def _scene_rng(seed: int, predictor: str, scene: str) -> np.random.Generator:
    """A generator that depends only on (seed, predictor name, scene name), not on evaluation order."""
    words = [seed, zlib.crc32(predictor.encode()), zlib.crc32(scene.encode())]
    return np.random.default_rng(np.random.SeedSequence(words))


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Scores of several predictors on several scenes.

    Fields:
        predictors: predictor names, in order.
        scenes: the scene splits, in order.
        scores: (predictor, scene) -> per agent-window scores on the scene's test windows.
        fitted: (predictor, scene) -> the predictor fitted on that scene's training windows.
        fit_seconds / predict_seconds: (predictor, scene) -> wall time of fitting / of predicting and scoring.
        seed, k: the evaluation seed and the number of samples per forecast.
    """

    predictors: tuple[str, ...]
    scenes: tuple[SceneSplit, ...]
    scores: dict[tuple[str, str], ForecastScores]
    fitted: dict[tuple[str, str], Predictor]
    fit_seconds: dict[tuple[str, str], float] = field(default_factory=dict)
    predict_seconds: dict[tuple[str, str], float] = field(default_factory=dict)
    seed: int = 0
    k: int = 20

    @property
    def scene_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.scenes)

    def results(self) -> dict[str, dict[str, dict[str, float]]]:
        """``results[predictor][scene][metric]``, plus the scene ``"mean"`` (metrics averaged, counts summed)."""
        out: dict[str, dict[str, dict[str, float]]] = {}
        for p in self.predictors:
            per_scene = {s: summarize(self.scores[p, s]) for s in self.scene_names}
            out[p] = dict(per_scene)
            out[p][MEAN_SCENE] = mean_over_scenes(list(per_scene.values()))
        return out


def mean_over_scenes(rows: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """Average of per-scene metrics (unweighted); counts (``n_*``) are summed."""
    if not rows:
        return {}
    out: dict[str, float] = {}
    for key in rows[0]:
        values = [float(r[key]) for r in rows]
        out[key] = int(sum(values)) if key.startswith("n_") else float(np.mean(values))
    return out


def evaluate(
    predictors: Sequence[str] | Mapping[str, Predictor],
    scenes: Sequence[SceneSplit],
    *,
    seed: int = 0,
    k: int = 20,
    progress: Callable[[int], None] | None = None,
) -> Evaluation:
    """Fit each predictor on each scene's training windows, then score it on that scene's test windows.

    Args:
        predictors: registered names, or name -> unfitted predictor.
        scenes: the scene splits.
        seed: evaluation seed; each (predictor, scene) gets its own generator derived from it and the names.
        k: samples per forecast for the best-of-K metrics.
        progress: called with 1 after each scored test window.
    """
    if isinstance(predictors, Mapping):
        unfitted = dict(predictors)
    else:
        unfitted = {name: get_predictor(name) for name in predictors}
    scores: dict[tuple[str, str], ForecastScores] = {}
    fitted: dict[tuple[str, str], Predictor] = {}
    fit_s: dict[tuple[str, str], float] = {}
    pred_s: dict[tuple[str, str], float] = {}
    for scene in scenes:
        for name, predictor in unfitted.items():
            t0 = time.perf_counter()
            model = predictor.fit(scene.train.windows)
            t1 = time.perf_counter()
            scores[name, scene.name] = score_windows(
                model, scene.test.windows, _scene_rng(seed, name, scene.name), k=k, progress=progress,
                lattice_rng=_scene_rng(seed, f"{name}|lattice", scene.name),
            )
            fit_s[name, scene.name] = t1 - t0
            pred_s[name, scene.name] = time.perf_counter() - t1
            fitted[name, scene.name] = model
    return Evaluation(
        predictors=tuple(unfitted),
        scenes=tuple(scenes),
        scores=scores,
        fitted=fitted,
        fit_seconds=fit_s,
        predict_seconds=pred_s,
        seed=seed,
        k=k,
    )
