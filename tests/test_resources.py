"""Explicit resources of a job: the MAIRL weights are resolved against the scenario file's directory and loaded once
per job at its setup, shared by the counterfactual run and the episode; a job's identity hashes the weights file it
reads; a missing shipped weights file is an error naming the file and how to make it."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import mairl.population
import socnav.batch
from mairl.population import (
    MissingWeightsError,
    WeightPopulation,
    hand_set_population,
    load_default_population,
    shipped_crowd_weights_path,
    shipped_weights_path,
)
from socnav.batch import Job, expand_grid, job_resources, job_weights_sha256, run_job, shipped_weights_sha256
from socnav.cli import main
from socnav.crowds import MairlCrowd, make_crowd
from socnav.crowds.mairl import load_weight_population, weights_path
from socnav.planners import make_planner
from socnav.rollout import run_episode
from socnav.scenario import ScenarioError, expand_pedestrians, load_scenario

REPO = Path(__file__).resolve().parents[1]


def mairl_crossing(d: Path, weights: str = "", duration: float = 4.0) -> Path:
    """d/crossing_mairl.toml: the shipped low-density crossing with the mairl crowd, `duration` s long, naming
    `weights` as its crowd.mairl.weights when given."""
    d.mkdir(parents=True, exist_ok=True)
    text = (REPO / "scenarios" / "crossing_low.toml").read_text()
    text = text.replace('model = "social_force"', 'model = "mairl"').replace("duration = 40.0",
                                                                          f"duration = {duration}")
    if weights:
        text += f'\n[crowd.mairl]\nweights = "{weights}"\n'
    path = d / "crossing_mairl.toml"
    path.write_text(text)
    return path


def spread_population(scale: float = 1.0) -> WeightPopulation:
    """The hand-set prior with its median weights times `scale` (a population unlike the shipped one)."""
    pop = hand_set_population()
    return WeightPopulation(pop.features, pop.log_mean + np.log(scale), pop.log_cov, 0, {"source": "test"})


@pytest.fixture()
def load_calls(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    """Every WeightPopulation.load call's path, in order."""
    calls: list[Path] = []
    real = WeightPopulation.load

    def counting(path: str | Path) -> WeightPopulation:
        calls.append(Path(path).resolve())
        return real(path)

    monkeypatch.setattr(WeightPopulation, "load", staticmethod(counting))
    return calls


# ----------------------------------------------------------------------------------------------------------------
# Resolution and loading
# ----------------------------------------------------------------------------------------------------------------


def test_a_scenario_weights_path_is_resolved_against_the_scenario_file_directory_not_the_working_directory(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    d = tmp_path / "scen"
    path = mairl_crossing(d, weights="w/own.json")
    (d / "w").mkdir()
    spread_population(2.0).save(d / "w" / "own.json")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    s = load_scenario(path)
    assert weights_path(s.crowd.mairl.weights, s.source) == d / "w" / "own.json"
    assert weights_path("", s.source) is None  # the shipped weights
    np.testing.assert_allclose(load_weight_population(s.crowd.mairl.weights, s.source).median,
                               2.0 * hand_set_population().median, rtol=1e-12)
    with pytest.raises(ValueError, match=r"crossing_mairl.toml: crowd.mairl.weights: no such file: .*nope.json"):
        load_weight_population("nope.json", s.source)


def test_a_job_loads_its_weights_once_and_the_counterfactual_and_the_episode_share_them(
        tmp_path: Path, load_calls: list[Path]) -> None:
    d = tmp_path / "scen"
    s = load_scenario(mairl_crossing(d, weights="own.json"))
    spread_population(1.5).save(d / "own.json")
    result = run_job(Job(s, 0, planner="goal_seek", predictor="mairl", crowd="mairl"))
    assert result.counterfactual is not None and result.row["failure"] == ""
    # one read of the crowd's file and one of the shipped file (the mairl forecaster), for both runs
    assert sorted(load_calls) == sorted([(d / "own.json").resolve(), shipped_weights_path().resolve()])
    load_calls.clear()
    res = job_resources(Job(s, 0, predictor="cv", crowd="mairl"))
    assert res.predictor is None and load_calls == [(d / "own.json").resolve()]
    np.testing.assert_allclose(res.population.median, 1.5 * hand_set_population().median, rtol=1e-12)
    load_calls.clear()
    none = job_resources(Job(s, 0, predictor="none", crowd="straight_line"))
    assert none.population is None and none.predictor is None and load_calls == []


def test_a_mairl_crowd_given_a_population_draws_its_weights_from_it_and_reads_no_file(
        tmp_path: Path, load_calls: list[Path]) -> None:
    s = load_scenario(mairl_crossing(tmp_path, weights="missing.json"))  # the named file is never read
    pop = spread_population(3.0)
    crowd = MairlCrowd(pop)
    peds = expand_pedestrians(s, np.random.default_rng(1))
    crowd.reset(s, peds, np.random.default_rng(7))
    np.testing.assert_array_equal(crowd.theta, pop.sample(peds.count, np.random.default_rng(7)))
    assert load_calls == []


def test_a_mairl_crowd_built_in_code_loads_the_scenario_weights_at_its_first_reset_only(
        tmp_path: Path, load_calls: list[Path]) -> None:
    spread_population(1.2).save(tmp_path / "own.json")
    s = load_scenario(mairl_crossing(tmp_path, weights="own.json"))
    crowd = make_crowd("mairl")
    assert isinstance(crowd, MairlCrowd) and crowd.population is None
    peds = expand_pedestrians(s, np.random.default_rng(0))
    for seed in range(3):
        crowd.reset(s, peds, np.random.default_rng(seed))
    assert load_calls == [(tmp_path / "own.json").resolve()]
    np.testing.assert_allclose(crowd.weight_population(s).median, 1.2 * hand_set_population().median, rtol=1e-12)


def test_a_batch_job_with_loaded_resources_gives_the_episode_of_a_crowd_that_loads_its_own(tmp_path: Path) -> None:
    """Behaviour unchanged: the weights passed at setup are the ones the crowd used to read in every reset."""
    spread_population(1.3).save(tmp_path / "own.json")
    for weights in ("own.json", ""):
        s = load_scenario(mairl_crossing(tmp_path, weights=weights, duration=3.0))
        ep = run_job(Job(s, 4, planner="goal_seek", crowd="mairl", counterfactual=False)).episode
        ref = run_episode(s, make_planner("goal_seek"), make_crowd("mairl"), 4, planner_name="goal_seek",
                          crowd_name="mairl", predictor_name="none")
        assert ep.num_pedestrians > 0 and ep.ped_active.any(), weights
        for name in ("ped_states", "ped_commands", "ped_active", "robot_states", "ped_spawn_tick"):
            np.testing.assert_array_equal(getattr(ep, name), getattr(ref, name), err_msg=f"{weights!r} {name}")


# ----------------------------------------------------------------------------------------------------------------
# The identity of a job
# ----------------------------------------------------------------------------------------------------------------


def test_editing_a_scenario_own_weights_file_changes_its_jobs_and_the_shipped_file_does_not(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    spread_population(1.1).save(tmp_path / "own.json")
    path = mairl_crossing(tmp_path, weights="own.json")
    grid = [path], ["goal_seek"], ["none", "mairl"], ["mairl", "straight_line"], [0]
    before = {(j.predictor, j.crowd): j for j in expand_grid(*grid)}
    own_sha = socnav.batch.file_sha256(tmp_path / "own.json")
    assert before["none", "mairl"].weights_sha256 == own_sha
    assert before["mairl", "mairl"].weights_sha256 == f"{own_sha}+{shipped_weights_sha256()}"
    for predictor in ("none", "mairl"):  # the straight_line crowd reads no weights of the scenario: as before
        assert before[predictor, "straight_line"].weights_sha256 == shipped_weights_sha256()
    spread_population(1.2).save(tmp_path / "own.json")  # the scenario's own weights are edited
    edited = {(j.predictor, j.crowd): j for j in expand_grid(*grid)}
    assert edited["none", "mairl"].hash != before["none", "mairl"].hash
    assert edited["mairl", "mairl"].hash != before["mairl", "mairl"].hash
    assert edited["none", "straight_line"].hash == before["none", "straight_line"].hash
    # new shipped weights: the job on its own file without a mairl forecaster keeps its identity
    monkeypatch.setattr(socnav.batch, "shipped_weights_sha256", lambda: "f" * 64)
    shipped = {(j.predictor, j.crowd): j for j in expand_grid(*grid)}
    assert shipped["none", "mairl"].hash == edited["none", "mairl"].hash
    assert shipped["mairl", "mairl"].hash != edited["mairl", "mairl"].hash  # its forecaster reads the shipped file
    assert shipped["none", "straight_line"].hash != edited["none", "straight_line"].hash  # the default identity


def test_jobs_on_the_shipped_weights_keep_the_identity_they_had(tmp_path: Path) -> None:
    """No own weights file: weights_sha256 is the shipped file's hash, the JobSpec default, as before."""
    path = mairl_crossing(tmp_path)
    shipped = socnav.batch.file_sha256(shipped_weights_path())
    crowd = socnav.batch.file_sha256(shipped_crowd_weights_path())
    for spec in expand_grid([path], ["goal_seek"], ["none", "mairl", "robot_free"], ["mairl", "social_force"], [0]):
        if spec.crowd == "mairl":  # the mairl crowd reads the shipped crowd weights (issue 14): their hash first
            assert spec.weights_sha256 == (crowd if spec.predictor in ("none", "robot_free") else
                                           f"{crowd}+{shipped}")
            continue
        assert spec.weights_sha256 == shipped
        default = socnav.batch.JobSpec(spec.scenario, spec.scenario_path, spec.scenario_sha256, spec.planner,
                                       spec.predictor, spec.crowd, spec.seed, spec.counterfactual)
        assert spec.hash == default.hash


def test_a_missing_own_weights_file_is_a_scenario_error_naming_the_key(tmp_path: Path) -> None:
    path = mairl_crossing(tmp_path, weights="gone.json")
    with pytest.raises(ScenarioError, match=r"crossing_mairl.toml: crowd.mairl.weights: no such file: .*gone.json"):
        expand_grid([path], ["goal_seek"], ["none"], ["mairl"], [0])
    assert expand_grid([path], ["goal_seek"], ["none"], ["straight_line"], [0])  # that crowd does not read it
    with pytest.raises(ScenarioError, match="crowd.mairl.weights"):
        job_weights_sha256(load_scenario(path), "mairl", "none")


# ----------------------------------------------------------------------------------------------------------------
# A missing shipped weights file
# ----------------------------------------------------------------------------------------------------------------


@pytest.fixture()
def no_shipped_weights(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The shipped weights file moved away (the package looks for a path that does not exist)."""
    gone = tmp_path / "weights" / "speedway_dense.json"
    gone_crowd = tmp_path / "weights" / "crowd_all.json"  # the shipped crowd weights too
    monkeypatch.setattr(mairl.population, "shipped_weights_path", lambda: gone)
    monkeypatch.setattr(socnav.batch, "shipped_weights_path", lambda: gone)
    monkeypatch.setattr(mairl.population, "shipped_crowd_weights_path", lambda: gone_crowd)
    monkeypatch.setattr(socnav.batch, "shipped_crowd_weights_path", lambda: gone_crowd)
    socnav.batch.shipped_weights_sha256.cache_clear()
    yield gone
    socnav.batch.shipped_weights_sha256.cache_clear()


def test_a_missing_shipped_weights_file_is_an_error_naming_the_path_and_how_to_make_it(
        no_shipped_weights: Path) -> None:
    with pytest.raises(MissingWeightsError) as err:
        load_default_population()
    message = str(err.value)
    assert str(no_shipped_weights) in message and "mairl fit" in message and "--settings shipped" in message
    assert "calibration" in message and "hand_set_population()" in message
    assert err.value.path == no_shipped_weights
    assert isinstance(err.value, FileNotFoundError) and isinstance(err.value, ValueError)
    with pytest.raises(MissingWeightsError, match="crowd_all.json.*fit_crowd.py"):
        load_weight_population("", "")  # the crowd's default: the shipped crowd weights


def test_the_hand_set_prior_is_there_by_name(no_shipped_weights: Path) -> None:
    pop = hand_set_population()
    assert pop.num_agents == 0 and "hand-set" in pop.provenance["source"]
    np.testing.assert_array_equal(pop.log_mean, WeightPopulation.default().log_mean)
    np.testing.assert_allclose(np.diag(pop.log_cov), 0.2**2)


def test_without_shipped_weights_mairl_jobs_are_refused_and_the_others_run(tmp_path: Path,
                                                                          no_shipped_weights: Path) -> None:
    path = mairl_crossing(tmp_path / "scen")
    for crowd, predictor in (("mairl", "none"), ("cv", "mairl"), ("cv", "maxent"), ("cv", "mairl:mairl")):
        with pytest.raises(MissingWeightsError, match=str(no_shipped_weights.parent)):
            expand_grid([path], ["goal_seek"], [predictor], [crowd], [0])
    (spec,) = expand_grid([path], ["goal_seek"], ["cv"], ["social_force"], [0])
    assert spec.weights_sha256 == ""
    # the batch's setup says the same for a job run from code: a crash row naming the file
    outcome = socnav.batch.execute_job(dataclasses.replace(spec, crowd="mairl"), load_scenario(path))
    assert outcome.episode is None and outcome.row["failure"] == "crash"
    assert outcome.row["error"].startswith("MissingWeightsError: ")
    assert str(no_shipped_weights.parent) in outcome.row["error"]


def test_socnav_run_without_shipped_weights_is_a_one_line_error_naming_the_file(
        tmp_path: Path, no_shipped_weights: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = mairl_crossing(tmp_path / "scen")
    for extra in (["--crowd", "mairl"], ["--crowd", "straight_line", "--predictor", "mairl"]):
        with pytest.raises(SystemExit) as err:
            main(["run", str(path), "--seeds", "0", "--no-progress", "--out", str(tmp_path / "out"), *extra])
        assert err.value.code == 2, extra
        lines = [ln for ln in capsys.readouterr().err.splitlines() if "error:" in ln]
        recipe = "fit_crowd.py" if extra[1] == "mairl" else "--settings shipped"  # the crowd's file, the forecaster's
        assert len(lines) == 1 and str(no_shipped_weights.parent) in lines[0] and recipe in lines[0], extra
