"""`socnav compare`: families, rates, efficiency only where every method succeeded, paired differences against
the baseline, and the report with its figures."""

from __future__ import annotations

from pathlib import Path

import pytest
from short_scenarios import write_short_scenarios

from socnav.cli import main
from socnav.compare import compare_rows, family_of, method_labels


def row(scenario: str, seed: int, planner: str, outcome: str, path_length: float, clearance: float,
        predictor: str = "none") -> dict:
    return {"scenario": scenario, "seed": seed, "planner": planner, "predictor": predictor, "crowd": "cv",
            "outcome": outcome, "path_length_m": path_length, "min_clearance_m": clearance}


def two_planners() -> list[dict]:
    """fast succeeds on seeds 0-2; careful succeeds on 0-1 and times out on 2 (after a long path)."""
    return [row("crossing_low", 0, "fast", "success", 10.0, 0.5), row("crossing_low", 1, "fast", "success", 12.0, 0.1),
            row("crossing_low", 2, "fast", "success", 14.0, -0.1),
            row("crossing_low", 0, "careful", "success", 11.0, 1.0),
            row("crossing_low", 1, "careful", "success", 13.0, 1.2),
            row("crossing_low", 2, "careful", "timeout", 40.0, 1.1)]


def test_families_are_the_scenario_name_up_to_the_first_underscore() -> None:
    assert [family_of(s) for s in ("crossing_low", "intersection_wes", "corridor")] == [
        "crossing", "intersection", "corridor"]


def test_efficiency_metrics_count_only_episodes_where_every_planner_succeeded() -> None:
    c = compare_rows(two_planners(), baseline="fast", metrics=["path_length_m", "min_clearance_m"], resamples=200)
    g = c.groups["overall"]
    assert g.efficiency_keys == 2
    assert g.means["path_length_m"]["fast"].value == pytest.approx(11.0)  # seeds 0 and 1 only
    assert g.means["path_length_m"]["careful"].value == pytest.approx(12.0)
    assert g.means["min_clearance_m"]["fast"].value == pytest.approx(0.5 / 3)  # safety: every episode
    assert g.paired["path_length_m"]["careful"].value == pytest.approx(1.0) and g.paired["path_length_m"][
        "careful"].n == 2
    assert g.paired["min_clearance_m"]["careful"].value == pytest.approx((0.5 + 1.1 + 1.2) / 3)
    assert g.rates["careful"]["success"].value == pytest.approx(2 / 3)
    assert g.rates["careful"]["timeout"].n == 3
    assert g.paired["success"]["careful"].value == pytest.approx(-1 / 3)


def test_the_paired_difference_of_a_planner_with_itself_is_exactly_zero() -> None:
    rows = two_planners()
    rows += [dict(r, planner="copy") for r in rows if r["planner"] == "fast"]
    c = compare_rows(rows, baseline="fast", metrics=["path_length_m", "min_clearance_m"], resamples=200)
    for metric in ("path_length_m", "min_clearance_m", "success", "collision"):
        d = c.groups["overall"].paired[metric]["copy"]
        assert (d.value, d.lo, d.hi) == (0.0, 0.0, 0.0), metric


def test_methods_include_the_predictor_when_there_are_several_and_the_baseline_must_be_unambiguous() -> None:
    rows = [row("a_x", 0, "mpc", "success", 1.0, 1.0, "cv"), row("a_x", 0, "mpc", "success", 1.0, 1.0, "mairl"),
            row("a_x", 0, "goal_seek", "success", 1.0, 1.0, "cv")]
    assert method_labels(rows) == ["mpc/cv", "mpc/mairl", "goal_seek/cv"]
    assert compare_rows(rows, baseline="goal_seek", metrics=[], resamples=200).baseline == "goal_seek/cv"
    assert compare_rows(rows, baseline="mpc/mairl", metrics=[], resamples=200).baseline == "mpc/mairl"
    with pytest.raises(ValueError, match="ambiguous: choose one of mpc/cv, mpc/mairl"):
        compare_rows(rows, baseline="mpc", metrics=[])
    with pytest.raises(ValueError, match="not in this run"):
        compare_rows(rows, baseline="teleport", metrics=[])


def test_compare_writes_a_report_with_families_paired_differences_and_figures(tmp_path: Path) -> None:
    scen = write_short_scenarios(tmp_path / "scenarios", duration=3.0)
    out = tmp_path / "out"
    assert main(["run", str(scen), "--planners", "goal_seek,social_force", "--crowd", "straight_line", "--seeds", "0:3",
                 "--no-progress", "--out", str(out)]) == 0
    assert main(["compare", str(out), "--baseline", "social_force", "--resamples", "200"]) == 0
    report = (out / "report.md").read_text()
    for words in ("## Overall", "## Family: corridor", "## Family: crossing", "baseline social_force",
                  "| goal_seek - social_force | scen. |", "## Per scenario", "| corridor |",
                  "**Outcome rates** (Wilson 95% interval)", "min_clearance_m",
                  "figures/clearance_cdf.png", "Worst episode of goal_seek"):
        assert words in report, words
    for name in ("metrics.png", "clearance_cdf.png", "worst_goal_seek.png", "worst_social_force.png"):
        assert (out / "figures" / name).read_bytes()[:4] == b"\x89PNG", name


def test_compare_without_a_table_is_an_error_naming_the_argument(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["compare", str(tmp_path)])
    assert "argument DIR:" in capsys.readouterr().err


def test_a_gain_on_one_scenario_only_is_settled_over_seeds_but_not_over_scenarios() -> None:
    # "new" shortens the path by 2 m on scenario a_1 (every seed) and by nothing on a_2: resampling pairs sees a
    # consistent mean gain of 1 m; resampling the two scenarios draws {a_1, a_1}, {a_1, a_2}, {a_2, a_2} with
    # probabilities 1/4, 1/2, 1/4, so its 95% interval is [-2, 0]: the gain may be one scenario's.
    rows = []
    for seed in range(10):
        rows += [row("a_1", seed, "old", "success", 10.0 + 0.1 * seed, 1.0),
                 row("a_1", seed, "new", "success", 8.0 + 0.1 * seed, 1.0),
                 row("a_2", seed, "old", "success", 10.0 + 0.1 * seed, 1.0),
                 row("a_2", seed, "new", "success", 10.0 + 0.1 * seed, 1.0)]
    g = compare_rows(rows, baseline="old", metrics=["path_length_m"], resamples=2000).groups["overall"]
    seeds, scen = g.paired["path_length_m"]["new"], g.paired_by_scenario["path_length_m"]["new"]
    assert seeds.value == pytest.approx(-1.0) and scen.value == pytest.approx(-1.0)
    assert seeds.hi < 0.0  # excludes zero over seeds
    assert scen.lo == pytest.approx(-2.0) and scen.hi == pytest.approx(0.0)


def test_the_crowd_filter_keeps_only_that_crowds_episodes_and_names_the_run_crowds_when_absent() -> None:
    from socnav.compare import select_crowds

    rows = [dict(r, crowd="mairl") for r in two_planners()] + [
        dict(r, crowd="orca", path_length_m=r["path_length_m"] + 100.0) for r in two_planners()]
    mairl_only = compare_rows(select_crowds(rows, ["mairl"]), baseline="careful", metrics=["path_length_m"])
    # only the mairl rows: the common successes are seeds 0 and 1 (fast 10, 12; careful 11, 13)
    assert mairl_only.groups["overall"].means["path_length_m"]["fast"].value == pytest.approx(11.0)
    assert len(mairl_only.rows) == 6
    assert len(select_crowds(rows, None)) == 12
    with pytest.raises(ValueError, match=r"crowd 'social_force' is not in this run \(crowds: mairl, orca\)"):
        select_crowds(rows, ["social_force"])


def test_compare_writes_the_crowd_restricted_report_into_out(tmp_path: Path,
                                                             capsys: pytest.CaptureFixture[str]) -> None:
    scen = write_short_scenarios(tmp_path / "scenarios", duration=3.0)
    run = tmp_path / "run"
    assert main(["run", str(scen), "--planners", "goal_seek,social_force", "--crowd", "straight_line", "--seeds", "0:2",
                 "--no-progress", "--out", str(run)]) == 0
    rep = tmp_path / "rep"
    assert main(["compare", str(run), "--crowd", "straight_line", "--out", str(rep), "--resamples", "200",
                 "--no-figures"]) == 0
    assert "crowd: straight_line." in (rep / "report.md").read_text()
    assert not (run / "report.md").exists()
    with pytest.raises(SystemExit):
        main(["compare", str(run), "--crowd", "orca", "--no-figures"])
    assert "argument --crowd: crowd 'orca' is not in this run (crowds: straight_line)" in capsys.readouterr().err
