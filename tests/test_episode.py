"""Episodes survive save/load exactly: every field, including nested logs, plan stats and forecasts."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from mairl.types import GaussianForecast
from socnav.crowds import make_crowd
from socnav.episode import (
    EPISODE_FAILURES,
    Episode,
    FailureKind,
    ForecastLog,
    Observation,
    Outcome,
    PlanOutput,
    episode_paths,
    legacy_failure,
    load_episode,
    save_episode,
)
from socnav.metrics import compute_metrics
from socnav.planners import make_planner
from socnav.predictors import ForecastSetup, make_forecaster
from socnav.rollout import run_episode
from socnav.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]


class PathPlanner:
    """Goal seeking with a (variable-length) planned path and diagnostics, to exercise every PlanLog field."""

    def reset(self, scenario, seed: int) -> None:
        self.speed = scenario.robot.preferred_speed

    def plan(self, observation: Observation) -> PlanOutput:
        d = observation.goal - observation.robot.position
        v = d / max(np.linalg.norm(d), 1e-9) * self.speed
        h = 3 + observation.tick % 3
        path = observation.robot.position + v * observation.dt * np.arange(1, h + 1)[:, None]
        stats = {"slack": 0.1 * observation.tick} if observation.tick % 2 else {"iterations": 4.0}
        return PlanOutput(velocity=v, path=path, status="optimal" if observation.tick % 5 else "fallback",
                          stats=stats)


class Forecasts:
    def reset(self, scenario, seed: int) -> None:
        pass

    def forecast(self, observation: Observation) -> GaussianForecast:
        n = observation.pedestrians.position.shape[0]
        mean = np.repeat(observation.pedestrians.position[:, None, :], 4, axis=1)
        return GaussianForecast(mean=mean, cov=np.tile(np.eye(2), (n, 4, 1, 1)) * 0.2, dt=0.4)


def assert_same(a: object, b: object, where: str = "episode") -> None:
    assert type(a) is type(b), where
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        key = f"{where}.{f.name}"
        if dataclasses.is_dataclass(x):
            assert_same(x, y, key)
        elif isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray) and x.dtype == y.dtype and x.shape == y.shape, key
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), key
        elif hasattr(x, "keys"):
            assert sorted(x) == sorted(y), key
            for k in x:
                assert np.array_equal(x[k], y[k], equal_nan=True), f"{key}[{k}]"
        else:
            assert x == y and type(x) is type(y), key


def test_save_load_round_trip_keeps_every_field(tmp_path: Path) -> None:
    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "corridor.toml"), duration=15.0)
    ep = run_episode(s, PathPlanner(), make_crowd("social_force"), seed=2, predictor=Forecasts(),
                     planner_name="path", crowd_name="social_force")
    assert ep.contacts.count > 0 and ep.forecasts is not None and set(ep.plans.stats) == {"slack", "iterations"}
    npz, js = save_episode(ep, tmp_path / "ep")
    assert (npz.name, js.name) == ("ep.npz", "ep.json")
    back = load_episode(npz)
    assert_same(ep, back)
    assert isinstance(back, Episode) and back.outcome is ep.outcome
    assert np.isnan(back.plans.path[0, 3:]).all() and not np.isnan(back.plans.path[2]).any()
    # readable without pickles, and the json names its fields
    with np.load(npz, allow_pickle=False) as data:
        assert "ped_states" in data.files and "contacts.impulse" in data.files
    assert json.loads(js.read_text())["fields"]["scenario"] == "corridor"


def test_round_trip_without_forecasts_or_paths(tmp_path: Path) -> None:
    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "crossing_low.toml"), duration=2.0)
    ep = run_episode(s, make_planner("goal_seek"), make_crowd("straight_line"), seed=0)
    save_episode(ep, tmp_path / "ep.json")  # any of the two suffixes names the pair
    assert all(p.is_file() for p in episode_paths(tmp_path / "ep"))
    back = load_episode(tmp_path / "ep")
    assert back.forecasts is None and back.plans.path.shape == (ep.num_ticks, 0, 2)
    assert_same(ep, back)


def test_an_episode_written_before_a_field_was_added_loads_with_its_default(tmp_path: Path) -> None:
    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "corridor.toml"), duration=1.0)
    ep = run_episode(s, PathPlanner(), make_crowd("social_force"), seed=0)
    npz, js = save_episode(dataclasses.replace(ep, error="tick 3: planner: boom"), tmp_path / "ep")
    assert load_episode(npz).error == "tick 3: planner: boom"
    doc = json.loads(js.read_text())
    del doc["fields"]["error"], doc["fields"]["predictor"]
    js.write_text(json.dumps(doc))
    old = load_episode(npz)
    assert old.error == "" and old.predictor == ""


class FailsAt:
    """PathPlanner until tick 2, then fails the way `kind` says (the predictor kind: a NaN forecast)."""

    def __init__(self, kind: FailureKind) -> None:
        self.kind = kind

    def reset(self, scenario, seed: int) -> None:
        self.inner = PathPlanner()
        self.inner.reset(scenario, seed)

    def plan(self, observation: Observation) -> PlanOutput:
        if observation.tick == 2 and self.kind is FailureKind.PLANNER_RAISED:
            raise RuntimeError("boom")
        if observation.tick == 2 and self.kind is FailureKind.PLANNER_NAN:
            return PlanOutput(velocity=np.array([np.inf, 0.0]))
        return self.inner.plan(observation)


class NanAt2(Forecasts):
    def forecast(self, observation: Observation) -> GaussianForecast:
        f = super().forecast(observation)
        return GaussianForecast(mean=f.mean * np.nan, cov=f.cov, dt=f.dt) if observation.tick == 2 else f


@pytest.mark.parametrize("kind", EPISODE_FAILURES)
def test_the_failure_kind_is_saved_and_loaded_with_the_episode(kind: FailureKind, tmp_path: Path) -> None:
    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "corridor.toml"), duration=2.0)
    ep = run_episode(s, FailsAt(kind), make_crowd("social_force"), seed=0,
                     predictor=NanAt2() if kind is FailureKind.PREDICTOR_ERROR else None)
    assert ep.failure is kind and ep.outcome is Outcome.PLANNER_ERROR and ep.num_ticks == 2
    _, js = save_episode(ep, tmp_path / "ep")
    assert json.loads(js.read_text())["fields"]["failure"] == kind.value
    back = load_episode(tmp_path / "ep")
    assert_same(ep, back)
    assert back.failure is kind


def test_an_episode_saved_before_failure_existed_gets_its_kind_from_its_message_once_at_load(tmp_path: Path) -> None:
    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "corridor.toml"), duration=2.0)
    for kind in (*EPISODE_FAILURES, FailureKind.NONE):
        ep = run_episode(s, FailsAt(kind), make_crowd("social_force"), seed=0,
                         predictor=NanAt2() if kind is FailureKind.PREDICTOR_ERROR else None)
        _, js = save_episode(ep, tmp_path / kind.name)
        doc = json.loads(js.read_text())
        del doc["fields"]["failure"]  # as written before the field existed
        js.write_text(json.dumps(doc))
        old = load_episode(tmp_path / kind.name)
        assert old.failure is kind and legacy_failure(ep.outcome, ep.error) is kind, kind
    assert legacy_failure(Outcome.TIMEOUT, "") is FailureKind.NONE


def test_an_episode_rejects_a_failure_only_a_batch_row_can_have() -> None:
    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "corridor.toml"), duration=0.5)
    ep = run_episode(s, PathPlanner(), make_crowd("social_force"), seed=0)
    for kind in (FailureKind.WALL_CLOCK, FailureKind.CRASH, FailureKind.WORKER_DIED):
        with pytest.raises(ValueError, match=f"Episode.failure: .*{kind.value}.* not a failure an episode can have"):
            dataclasses.replace(ep, failure=kind)


OLD_EPISODE = REPO / "tests" / "golden" / "episode_format" / "crossing_low_cv_v1"
"""Written by socnav before socnav.episode.GaussianForecast became mairl.types.GaussianForecast: crossing_low for 1 s,
seed 3, goal_seek, the social_force crowd, the cv forecaster with a 4-step horizon."""


def rerun_old_episode() -> Episode:
    s = dataclasses.replace(load_scenario(REPO / "scenarios" / "crossing_low.toml"), duration=1.0)
    return run_episode(s, make_planner("goal_seek"), make_crowd("social_force"), 3,
                       predictor=make_forecaster("cv", ForecastSetup(horizon=4)), planner_name="goal_seek",
                       crowd_name="social_force", predictor_name="cv")


def test_the_forecast_type_is_mairls_one_type() -> None:
    import socnav.episode

    assert not hasattr(socnav.episode, "Forecast")  # no second forecast type in socnav
    ep = rerun_old_episode()
    fc = ep.forecasts.at(2)
    assert type(fc) is GaussianForecast and fc.mean.shape == ep.forecasts.mean.shape[1:]


def test_an_episode_written_before_the_one_forecast_type_loads_and_matches_a_rerun(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import socnav.rollout

    old = load_episode(OLD_EPISODE)
    assert old.forecasts is not None and old.forecasts.mean.shape == (10, 3, 4, 2) and old.predictor == "cv"
    # The file predates flows entering at their preferred speed (issue 14): re-run with its at-rest spawns.
    expand = socnav.rollout.expand_pedestrians
    monkeypatch.setattr(socnav.rollout, "expand_pedestrians",
                        lambda *a, **k: dataclasses.replace(expand(*a, **k), start_velocity=None))
    new = rerun_old_episode()
    for timing in ("crowd_time_s", "physics_time_s"):  # wall clock: never reproducible
        new = dataclasses.replace(new, **{timing: getattr(old, timing)})
    new = dataclasses.replace(new, plans=dataclasses.replace(new.plans, time_s=old.plans.time_s))
    assert_same(old, new)
    # every reader of episode.forecasts: the metrics and the per-tick forecasts
    m_old, m_new = compute_metrics(old), compute_metrics(new)
    np.testing.assert_equal({k: v for k, v in m_old.items() if k.startswith("pred_")},
                            {k: v for k, v in m_new.items() if k.startswith("pred_")})  # NaN == NaN here
    assert np.isfinite(m_old["pred_nll"]) and m_old["pred_coverage_90"] > 0.0


def test_the_forecast_log_gives_back_each_ticks_gaussian_forecast() -> None:
    log = ForecastLog(mean=np.arange(2 * 3 * 4 * 2, dtype=float).reshape(2, 3, 4, 2),
                      cov=np.tile(np.eye(2), (2, 3, 4, 1, 1)) * 0.5, dt=0.4)
    f = log.at(1)
    assert isinstance(f, GaussianForecast) and f.dt == 0.4 and f.n_agents == 3 and f.horizon == 4
    assert np.array_equal(f.mean, log.mean[1]) and np.array_equal(f.cov, log.cov[1])
