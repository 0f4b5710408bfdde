"""Metrics on hand-built cases with known answers, the evaluation loop, the report, `mairl evaluate`, and the
reference cv numbers on real data (skipped without the shared data)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2, multivariate_normal

from mairl.cli import main
from mairl.data import Window, WindowSet, ethucy_splits, speedway_splits
from mairl.data.protocols import SceneSplit
from mairl.evaluate import (
    MEAN_SCENE,
    ForecastScores,
    ade,
    coverage,
    displacement_error,
    error_mahalanobis2,
    error_nll,
    evaluate,
    fde,
    gaussian_nll,
    mahalanobis2,
    mean_over_scenes,
    min_ade_fde,
    score_forecast,
    summarize,
)
from mairl.evaluate_report import write_report
from mairl.types import GaussianForecast

REPO = Path(__file__).resolve().parents[1]
DT = 0.4

# Reference ADE/FDE [m] of constant velocity from the last step (shared data README).
ETHUCY_CV_REFERENCE = {"eth": (1.00, 2.23), "hotel": (0.32, 0.62), "zara1": (0.43, 0.96), "zara2": (0.33, 0.73)}
SPEEDWAY_CV_REFERENCE = {"dense": (2.12, 4.11, 25, 674), "small": (0.65, 1.25, 22, 144)}


def require(sub: str) -> Path:
    d = Path(os.environ.get("SOCNAV_DATA", REPO.parent / "shared" / "data")) / sub
    if not d.is_dir():
        pytest.skip(f"shared data not found at {d} (set SOCNAV_DATA to the shared data directory)")
    return d


# ---- fixture builders ------------------------------------------------------------------------------------------


def forecast(mean: np.ndarray, sigma: float = 1.0) -> GaussianForecast:
    n, h, _ = mean.shape
    return GaussianForecast(mean=mean, cov=np.broadcast_to(sigma**2 * np.eye(2), (n, h, 2, 2)).copy(), dt=DT)


def straight_walkers_window(n_agents: int = 2, start_frame: int = 0) -> Window:
    """Agents walking in straight lines at 1 m/s: constant velocity predicts them exactly."""
    t = np.arange(20) * DT
    xy = np.stack([np.stack([t, np.full(20, float(a))], axis=-1) for a in range(n_agents)])
    return Window(xy=xy, agent=np.arange(n_agents), frame=start_frame + np.arange(20) * 10, dt=DT, n_obs=8,
                  source="toy")


def turning_window() -> Window:
    """Two agents that turn by 90 degrees at the present: constant velocity misses."""
    w = straight_walkers_window()
    xy = w.xy.copy()
    tf = np.arange(1, 13) * DT
    xy[:, 8:, 0] = xy[:, 7:8, 0]
    xy[:, 8:, 1] = xy[:, 7:8, 1] + tf
    return Window(xy=xy, agent=w.agent, frame=w.frame, dt=DT, n_obs=8, source="toy")


def toy_scene(name: str, test: list[Window]) -> SceneSplit:
    train = [straight_walkers_window(), turning_window()]
    return SceneSplit(name=name, train=WindowSet(tuple(train), ()), test=WindowSet(tuple(test), ()), protocol="toy")


# ---- metric kernels --------------------------------------------------------------------------------------------


def test_a_forecast_off_by_one_metre_has_ade_and_fde_one():
    truth = np.zeros((3, 12, 2))
    err = displacement_error(truth + np.array([0.6, 0.8]), truth)  # 3-4-5 triangle scaled: 1 m
    assert ade(err) == pytest.approx(1.0) and fde(err) == pytest.approx(1.0)


def test_ade_averages_steps_and_fde_takes_the_last():
    truth = np.zeros((1, 4, 2))
    mean = np.zeros((1, 4, 2))
    mean[0, :, 0] = [1.0, 2.0, 3.0, 4.0]  # error grows linearly
    err = displacement_error(mean, truth)
    assert ade(err) == pytest.approx(2.5) and fde(err) == pytest.approx(4.0)


def test_ade_is_averaged_over_agent_windows_not_per_window_first():
    one = score_forecast(forecast(np.ones((1, 12, 2)) * [1.0, 0.0]), np.zeros((1, 12, 2)), np.random.default_rng(0))
    three = score_forecast(forecast(np.zeros((3, 12, 2))), np.zeros((3, 12, 2)), np.random.default_rng(0))
    both = ForecastScores.concat([one, three], k=20, horizon=12)
    assert summarize(both)["ade"] == pytest.approx(0.25)  # (1 + 0 + 0 + 0) / 4, not (1 + 0) / 2
    assert both.window.tolist() == [0, 1, 1, 1]


def test_min_ade_picks_the_best_sample_per_agent_independently():
    truth = np.zeros((2, 3, 2))
    samples = np.zeros((3, 2, 3, 2))
    samples[0, 0] = [[5.0, 0.0]] * 3  # agent 0: sample 0 bad, sample 1 exact
    samples[2, 1] = [[0.0, 2.0]] * 3  # agent 1: sample 2 bad, samples 0/1 exact
    samples[:, 1, -1] += np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 0.0]])  # agent 1's FDE best for sample 0
    min_ade, min_fde = min_ade_fde(samples, truth)
    np.testing.assert_allclose(min_ade, [0.0, 0.0])
    np.testing.assert_allclose(min_fde, [0.0, 0.0])
    min_ade, _ = min_ade_fde(samples[:1], truth)
    np.testing.assert_allclose(min_ade, [5.0, 0.0])


def test_nll_of_a_known_gaussian_equals_the_formula():
    sigma, d = 0.5, np.array([0.3, -0.4])  # |d| = 0.5 m
    f = forecast(np.zeros((1, 1, 2)), sigma=sigma)
    nll = gaussian_nll(f, d.reshape(1, 1, 2))[0, 0]
    assert nll == pytest.approx(np.log(2 * np.pi * sigma**2) + 0.5 * (0.5 / sigma) ** 2)
    # A full covariance agrees with scipy.
    cov = np.array([[0.7, 0.3], [0.3, 0.4]])
    mean = np.array([1.0, -2.0])
    x = np.array([1.5, -1.2])
    f = GaussianForecast(mean=mean.reshape(1, 1, 2), cov=cov.reshape(1, 1, 2, 2), dt=DT)
    assert gaussian_nll(f, x.reshape(1, 1, 2))[0, 0] == pytest.approx(-multivariate_normal(mean, cov).logpdf(x))
    assert mahalanobis2(f, x.reshape(1, 1, 2))[0, 0] == pytest.approx((x - mean) @ np.linalg.solve(cov, x - mean))


def test_coverage_of_truth_drawn_from_the_forecast_itself_is_nominal():
    rng = np.random.default_rng(0)
    n, h = 500, 12
    mean = rng.normal(0.0, 3.0, (n, h, 2))
    a = rng.normal(0.0, 1.0, (n, h, 2, 2))
    cov = a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(2)
    f = GaussianForecast(mean=mean, cov=cov, dt=DT)
    truth = f.sample(1, rng)[0]  # (N, H, 2), one draw from each marginal
    m2 = mahalanobis2(f, truth)
    for level in (0.5, 0.9, 0.95):
        assert coverage(m2, level) == pytest.approx(level, abs=0.015)  # 6,000 draws: 3 sigma < 0.02
    assert -2 * np.log1p(-0.9) == pytest.approx(chi2.ppf(0.9, 2))


def test_the_scores_of_errors_are_the_scores_of_forecasts_for_any_batch_shape():
    """error_mahalanobis2 / error_nll on (M, 2) errors, the functions socnav's closed-loop metrics use, are the
    forecast scores on the same numbers, and agree with a linear solve and scipy."""
    rng = np.random.default_rng(1)
    a = rng.normal(0.0, 1.0, (7, 2, 2))
    cov = a @ np.swapaxes(a, -1, -2) + 0.05 * np.eye(2)  # (7, 2, 2)
    err = rng.normal(0.0, 1.0, (7, 2))
    f = GaussianForecast(mean=np.zeros((7, 1, 2)), cov=cov[:, None], dt=DT)
    assert np.array_equal(error_mahalanobis2(err, cov), mahalanobis2(f, err[:, None])[:, 0])
    assert np.array_equal(error_nll(err, cov), gaussian_nll(f, err[:, None])[:, 0])
    np.testing.assert_allclose(error_mahalanobis2(err, cov), np.einsum("mi,mi->m", err, np.linalg.solve(
        cov, err[..., None])[..., 0]), rtol=1e-12)
    np.testing.assert_allclose(error_nll(err, cov), [-multivariate_normal(np.zeros(2), c).logpdf(e)
                                                     for e, c in zip(err, cov, strict=True)], rtol=1e-12)


def test_coverage_of_no_scores_is_nan():
    assert np.isnan(coverage(np.zeros(0), 0.9))


def test_summarize_reports_every_metric_and_mean_scene_averages_and_sums_counts():
    s = score_forecast(forecast(np.ones((2, 12, 2))), np.zeros((2, 12, 2)), np.random.default_rng(0))
    row = summarize(s)
    expected = {"ade", "fde", "min_ade_20", "min_fde_20", "min_ade_20_lattice", "min_fde_20_lattice", "nll",
                "coverage_50", "coverage_90", "coverage_95",
                "n_windows", "n_agent_windows"}
    assert set(row) == expected
    assert row["ade"] == pytest.approx(np.sqrt(2))
    m = mean_over_scenes([{"ade": 1.0, "n_windows": 3}, {"ade": 2.0, "n_windows": 5}])
    assert m == {"ade": 1.5, "n_windows": 8}


# ---- the evaluation loop and the report ------------------------------------------------------------------------


def test_evaluate_fits_on_train_scores_test_and_is_reproducible():
    scenes = [toy_scene("straight", [straight_walkers_window(3)]), toy_scene("turn", [turning_window()])]
    ev = evaluate(["cv"], scenes, seed=1)
    res = ev.results()["cv"]
    assert res["straight"]["ade"] == pytest.approx(0.0, abs=1e-12)
    assert res["turn"]["ade"] > 1.0
    assert res[MEAN_SCENE]["ade"] == pytest.approx(0.5 * res["turn"]["ade"])
    assert res[MEAN_SCENE]["n_windows"] == 2 and res[MEAN_SCENE]["n_agent_windows"] == 5
    again = evaluate(["cv"], scenes[::-1], seed=1).results()["cv"]
    assert again["turn"] == res["turn"]  # generators depend on names, not order


def test_write_report_writes_metrics_table_and_figures(tmp_path):
    ev = evaluate(["cv"], [toy_scene("straight", [straight_walkers_window(3)]), toy_scene("turn", [turning_window()])])
    paths = write_report(ev, tmp_path / "out", dataset="toy", command="mairl evaluate --toy")
    doc = json.loads(paths["metrics"].read_text())
    assert doc["command"] == "mairl evaluate --toy"
    assert set(doc["results"]["cv"]) == {"straight", "turn", MEAN_SCENE}
    assert doc["results"]["cv"]["turn"]["n_windows"] == 1
    assert doc["units"]["ade"] == "m" and doc["units"]["nll"] == "nats"
    assert "| cv |" in paths["table"].read_text()
    for key in ("rmse_cdf", "qualitative"):
        assert paths[key].stat().st_size > 1000


def test_cli_unknown_predictor_is_a_usage_error_listing_the_registered_ones(capsys, tmp_path):
    with pytest.raises(SystemExit) as info:
        main(["evaluate", "--dataset", "sgan", "--train", str(tmp_path), "--test", str(tmp_path),
              "--predictors", "cv,nope", "--out", str(tmp_path / "o")])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "unknown predictor(s) nope" in err and "registered predictors: cv" in err


def test_cli_sgan_evaluates_bring_your_own_standard_files(tmp_path, capsys):
    rows = [f"{10 * t}\t{a}\t{0.4 * t:.2f}\t{float(a):.2f}" for t in range(25) for a in (1, 2)]
    (tmp_path / "train.txt").write_text("\n".join(rows) + "\n")
    (tmp_path / "mine.txt").write_text("\n".join(rows) + "\n")
    out = tmp_path / "out"
    rc = main(["evaluate", "--dataset", "sgan", "--train", str(tmp_path / "train.txt"), "--test",
               str(tmp_path / "mine.txt"), "--predictors", "cv", "--out", str(out), "--no-figures", "--no-progress"])
    assert rc == 0
    doc = json.loads((out / "metrics.json").read_text())
    row = doc["results"]["cv"]["mine"]
    assert row["n_windows"] == 6 and row["n_agent_windows"] == 12
    assert row["ade"] == pytest.approx(0.0, abs=1e-9)
    assert doc["command"].startswith("mairl evaluate --dataset sgan --train")


def test_cli_bad_data_file_is_reported_with_file_line_and_column(tmp_path, capsys):
    (tmp_path / "bad.txt").write_text("0\t1\t0.0\t0.0\n10\t1\tx\t0.0\n")
    with pytest.raises(SystemExit) as info:
        main(["evaluate", "--dataset", "sgan", "--train", str(tmp_path / "bad.txt"), "--test",
              str(tmp_path / "bad.txt"), "--out", str(tmp_path / "o"), "--no-progress"])
    assert info.value.code == 2
    assert f"{tmp_path / 'bad.txt'}: line 2, column 3 (x): non-numeric" in capsys.readouterr().err


# ---- reference numbers on the real data ------------------------------------------------------------------------


def test_cv_reproduces_the_reference_ethucy_numbers_on_a_subset_of_scenes():
    splits = ethucy_splits(require("ethucy"), scenes=tuple(ETHUCY_CV_REFERENCE))
    res = evaluate(["cv"], splits).results()["cv"]
    for scene, (ref_ade, ref_fde) in ETHUCY_CV_REFERENCE.items():
        assert res[scene]["ade"] == pytest.approx(ref_ade, abs=0.01), scene
        assert res[scene]["fde"] == pytest.approx(ref_fde, abs=0.01), scene


def test_cv_reproduces_the_reference_speedway_numbers_via_the_cli(tmp_path):
    out = tmp_path / "speedway"
    assert main(["evaluate", "--dataset", "speedway", "--data-dir", str(require("speedway")), "--predictors", "cv",
                 "--out", str(out), "--no-figures", "--no-progress"]) == 0
    res = json.loads((out / "metrics.json").read_text())["results"]["cv"]
    for scene, (ref_ade, ref_fde, n_win, n_agent_win) in SPEEDWAY_CV_REFERENCE.items():
        assert (res[scene]["n_windows"], res[scene]["n_agent_windows"]) == (n_win, n_agent_win)
        assert res[scene]["ade"] == pytest.approx(ref_ade, abs=0.01)
        assert res[scene]["fde"] == pytest.approx(ref_fde, abs=0.01)


def test_speedway_scenes_are_reported_separately():
    assert [s.name for s in speedway_splits(require("speedway"))] == ["dense", "small"]
