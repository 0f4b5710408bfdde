"""`socnav check SUITE`: golden episodes compared within stated tolerances, metric bands with rounding-proof edges, a
table of what moved, exit codes; suite files (and the scenarios they name) with located errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from short_scenarios import write_short_scenarios

from socnav.check import (
    GOLDEN_TOLERANCES,
    SuiteCase,
    SuiteError,
    check_band,
    golden_path,
    is_suite_file,
    load_suite,
    run_case,
)
from socnav.cli import main

REPO = Path(__file__).resolve().parents[1]


def write_suite(d: Path, band: str = "[10.0, 20.0]") -> Path:
    """A suite with a golden goal_seek corridor case and a banded goal_seek crossing case."""
    write_short_scenarios(d / "scenarios", duration=3.0)
    suite = d / "suite.toml"
    suite.write_text(f'''
description = "test suite"
golden_dir = "golden"

[[case]]
name = "corridor"
scenario = "scenarios/corridor_short.toml"
crowd = "straight_line"
golden = true
counterfactual = false

[[case]]
name = "crossing"
scenario = "scenarios/crossing_short.toml"
crowd = "straight_line"
seeds = [0, 1]
duration = 20.0
counterfactual = false
[case.expected]
time_to_goal_s = {band}
collisions = [0, 0]
''')
    return suite


def test_golden_episodes_pass_within_their_tolerance_and_a_real_move_is_reported(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    suite = write_suite(tmp_path)
    assert main(["check", str(suite)]) == 1  # no golden file yet
    assert "missing" in capsys.readouterr().out
    assert main(["check", str(suite), "--update"]) == 0
    gold = golden_path(load_suite(suite), load_suite(suite).cases[0], 0)
    assert gold == tmp_path / "golden" / "corridor__seed0000.npz" and gold.is_file()
    assert main(["check", str(suite)]) == 0
    assert "all 5 checks passed" in capsys.readouterr().out
    with np.load(gold) as data:
        original = {k: data[k] for k in data.files}

    def rewrite(**changes: np.ndarray) -> None:
        np.savez_compressed(gold, **(original | changes))

    # what another CPU does (reassociated sums: a few ulps everywhere) passes and says it moved within tolerance
    ulps = original["robot_states"] * (1.0 + 4 * np.finfo(float).eps) + 2.2e-16
    rewrite(robot_states=ulps, ped_states=np.nextafter(original["ped_states"], np.inf))
    assert not np.array_equal(ulps, original["robot_states"])
    assert main(["check", str(suite)]) == 0
    assert "all 5 checks passed" in capsys.readouterr().out
    result = run_case(load_suite(suite), load_suite(suite).cases[0])
    assert [(r.check, r.got, r.ok) for r in result] == [("golden", "within tolerance", True)]
    assert result[0].moved.startswith("max |d| ")
    # 1 nm is still rounding-sized next to the tolerance (1 um); 0.1 mm at tick 5 is a real move and is reported
    moved = original["robot_states"].copy()
    moved[5, 0] += 1e-9
    rewrite(robot_states=moved)
    assert main(["check", str(suite)]) == 0
    capsys.readouterr()
    moved[5, 0] += 1e-4
    rewrite(robot_states=moved)
    assert main(["check", str(suite)]) == 1
    out = capsys.readouterr().out
    assert "1 of 5 checks FAILED" in out
    (line,) = [ln for ln in out.splitlines() if "robot_states" in ln]
    assert "within 1e-06 + 1e-06 |golden|" in line and "1 rows differ" in line
    assert "at index (5, 0); first row 5" in line
    # integer fields are exact: one contact attributed to another body fails
    tol = GOLDEN_TOLERANCES["contacts.b"]
    assert tol.exact and GOLDEN_TOLERANCES["outcome"].exact and GOLDEN_TOLERANCES["ped_active"].exact
    presence = original["ped_active"].copy()
    presence[3, 0] = not presence[3, 0]
    rewrite(ped_active=presence)
    assert main(["check", str(suite)]) == 1
    assert "ped_active" in capsys.readouterr().out


def test_update_keeps_a_golden_file_within_tolerance_and_rewrites_one_that_moved(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    suite = write_suite(tmp_path)
    assert main(["check", str(suite), "--update", "--case", "corridor"]) == 0
    gold = golden_path(load_suite(suite), load_suite(suite).cases[0], 0)
    with np.load(gold) as data:
        original = {k: data[k] for k in data.files}
    np.savez_compressed(gold, **(original | {"robot_states": np.nextafter(original["robot_states"], np.inf)}))
    within = gold.read_bytes()
    assert main(["check", str(suite), "--update", "--case", "corridor"]) == 0
    assert gold.read_bytes() == within  # no churn from rounding-sized differences
    np.savez_compressed(gold, **(original | {"robot_states": original["robot_states"] + 1e-3}))
    assert main(["check", str(suite), "--update", "--case", "corridor"]) == 0
    with np.load(gold) as data:
        assert np.array_equal(data["robot_states"], original["robot_states"])


def test_a_metric_outside_its_band_fails_with_how_far_it_moved(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    suite = write_suite(tmp_path, band="[10.0, 12.0]")  # goal_seek needs 15.4 s to cross
    assert main(["check", str(suite), "--case", "crossing"]) == 1
    out = capsys.readouterr().out
    lines = [ln.split() for ln in out.splitlines() if ln.startswith("crossing ") and "time_to_goal_s" in ln]
    assert len(lines) == 2  # both seeds
    assert lines[0][1:] == ["0", "time_to_goal_s", "[10,", "12]", "15.4", "+3.4", "above", "hi"]
    assert "collisions" not in out.split("FAILED")[-1]  # passing checks are not in the table


@pytest.mark.parametrize(("change", "words"), [
    (("golden = true", "golden = 1"), "suite.toml: case[0].golden: expected true or false, got 1"),
    (("crowd = \"straight_line\"\ngolden", "colour = 3\ngolden"),
     "suite.toml: case[0].colour: unknown key (allowed: name,"),
    (("[0, 0]", "[1, 0]"), "suite.toml: case[1].expected.collisions: band must be [lo, hi] with lo <= hi"),
    (("collisions =", "colisions ="), "suite.toml: case[1].expected.colisions: unknown column"),
    (("corridor_short.toml", "nowhere.toml"), "suite.toml: case[0].scenario: no such file"),
    (("name = \"crossing\"", "name = \"corridor\""), "suite.toml: case[1].name: duplicate case name 'corridor'"),
    (("name = \"corridor\"", "name = \"../../x\""), "suite.toml: case[0].name: must be a plain name"),
    (("name = \"corridor\"", "name = \"/tmp/x\""), "suite.toml: case[0].name: must be a plain name"),
    (("crowd = \"straight_line\"\ngolden", "crowd = \"straight_line\"\nplanner = \"teleport\"\ngolden"),
     "suite.toml: case[0].planner: unknown planner 'teleport'"),
    (("crowd = \"straight_line\"\ngolden", "crowd = \"crowdz\"\ngolden"),
     "suite.toml: case[0].crowd: unknown crowd model"),
    (("seeds = [0, 1]", "seeds = [1, 1]"), "suite.toml: case[1].seeds: seeds must be distinct and >= 0"),
    (("duration = 20.0", "duration = inf"), "suite.toml: case[1].duration: expected a finite number, got inf"),
    (("duration = 20.0", "duration = 20.05"), "suite.toml: case[1].duration:"),
    (("[10.0, 20.0]", "[inf, inf]"), "suite.toml: case[1].expected.time_to_goal_s: band edges must be numbers"),
    (("[10.0, 20.0]", "[10.0]"), "suite.toml: case[1].expected.time_to_goal_s: expected an array of 2 values"),
    (("[10.0, 20.0]", "[nan, 20.0]"),
     "suite.toml: case[1].expected.time_to_goal_s[0]: expected a finite number, got nan"),
])
def test_suite_file_errors_name_the_file_and_the_key(change: tuple[str, str], words: str, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    suite = write_suite(tmp_path)
    suite.write_text(suite.read_text().replace(*change, 1))
    with pytest.raises(SystemExit) as info:
        main(["check", str(suite)])
    assert info.value.code == 2
    assert words in capsys.readouterr().err


def test_a_case_whose_scenario_is_invalid_is_one_line_naming_the_suite_key_the_scenario_file_and_its_key(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    suite = write_suite(tmp_path)
    scen = tmp_path / "scenarios" / "corridor_short.toml"
    scen.write_text(scen.read_text().replace("radius = 0.3", "radius = -0.3", 1))
    with pytest.raises(SystemExit) as info:
        main(["check", str(suite)])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "suite.toml: case[0].scenario:" in err and "corridor_short.toml: robot.radius: must be > 0" in err
    assert "Traceback" not in err


@pytest.mark.parametrize(("content", "words"), [
    (b"\x89PNG\r\n\x1a\n\x00\xff", "not a UTF-8 text file"), (b"case = [", "invalid TOML"),
    (b"", "a suite needs at least one [[case]]")])
def test_a_binary_broken_or_empty_suite_file_is_one_line_naming_it(content: bytes, words: str, tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    suite = tmp_path / "suite.toml"
    suite.write_bytes(content)
    with pytest.raises(SystemExit) as info:
        main(["check", str(suite)])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"{suite}:" in err and words in err


def test_no_golden_file_is_ever_written_outside_golden_dir(tmp_path: Path) -> None:
    suite = load_suite(write_suite(tmp_path / "s"))
    with pytest.raises(ValueError, match="must be a plain name"):  # a case cannot even be made with such a name
        SuiteCase(name="../../escaped", scenario=suite.cases[0].scenario, crowd="straight_line", golden=True)
    evil = dataclasses.replace(suite.cases[0], name="ok")
    object.__setattr__(evil, "name", "../../escaped")  # forced past the check: golden_path still refuses
    with pytest.raises(ValueError, match="not a plain name"):
        golden_path(suite, evil, 0)
    with pytest.raises(ValueError, match="not a plain name"):
        run_case(suite, evil, update=True)
    assert not (tmp_path / "escaped__seed0000.npz").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["s"]
    suite_file = tmp_path / "s" / "suite.toml"
    suite_file.write_text(suite_file.read_text().replace('name = "corridor"', 'name = "../../escaped"'))
    with pytest.raises(SuiteError, match=r"case\[0\]\.name: must be a plain name"):
        load_suite(suite_file)


@pytest.mark.parametrize(("value", "ok"), [
    (1.0, True), (1.0 + 2.2e-16, True), (0.95 - 1e-17, True), (1.0 + 1e-6, False), (0.9499, False),
    (float("nan"), False)])
def test_a_band_edge_does_not_fail_on_rounding_but_a_real_excess_fails(value: float, ok: bool) -> None:
    result = check_band("c", 0, "path_efficiency", (0.95, 1.0), value)
    assert result.ok is ok
    if not ok and value == value:
        assert ("above hi" if value > 1 else "below lo") in result.moved
    assert check_band("c", 0, "min_clearance_m", (0.5, float("inf")), 1e300).ok
    assert check_band("c", 0, "collisions", (0.0, 0.0), 0).ok and not check_band("c", 0, "collisions", (0, 0), 1).ok


def test_the_shipped_smoke_suite_is_valid_and_has_its_golden_files() -> None:
    suite = load_suite(REPO / "scenarios" / "regression.toml")
    golden = [(c, s) for c in suite.cases if c.golden for s in c.seeds]
    assert golden and all(golden_path(suite, c, s).is_file() for c, s in golden)
    assert any(c.expected for c in suite.cases) and {c.planner for c in suite.cases} >= {"goal_seek", "mpc"}


def test_socnav_run_on_a_directory_skips_suite_files(tmp_path: Path) -> None:
    assert is_suite_file(REPO / "scenarios" / "regression.toml")
    assert not is_suite_file(REPO / "scenarios" / "corridor.toml")
    d = write_short_scenarios(tmp_path / "d", duration=1.0)
    (d / "crossing_short.toml").unlink()
    (d / "regression.toml").write_text((REPO / "scenarios" / "regression.toml").read_text())
    out = tmp_path / "out"
    assert main(["run", str(d), "--seeds", "0", "--crowd", "straight_line", "--no-progress", "--out", str(out)]) == 0
    assert len((out / "episodes.csv").read_text().splitlines()) == 2  # header + the corridor episode
