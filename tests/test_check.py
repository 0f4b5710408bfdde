"""`socnav check SUITE`: golden episodes compared bit for bit, metric bands, a table of what moved, exit codes;
suite files with located errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from short_scenarios import write_short_scenarios

from socnav.check import golden_path, is_suite_file, load_suite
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
crowd = "cv"
golden = true
counterfactual = false

[[case]]
name = "crossing"
scenario = "scenarios/crossing_short.toml"
crowd = "cv"
seeds = [0, 1]
duration = 20.0
counterfactual = false
[case.expected]
time_to_goal_s = {band}
collisions = [0, 0]
''')
    return suite


def test_golden_episodes_are_compared_bit_for_bit_and_a_moved_one_is_reported(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    suite = write_suite(tmp_path)
    assert main(["check", str(suite)]) == 1  # no golden file yet
    assert "missing" in capsys.readouterr().out
    assert main(["check", str(suite), "--update"]) == 0
    gold = golden_path(load_suite(suite), load_suite(suite).cases[0], 0)
    assert gold == tmp_path / "golden" / "corridor__seed0000.npz" and gold.is_file()
    assert main(["check", str(suite)]) == 0
    assert "all 5 checks passed" in capsys.readouterr().out
    # move one robot position by 1 nm at tick 5: the check fails and says where
    with np.load(gold) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["robot_states"][5, 0] += 1e-9
    np.savez_compressed(gold, **arrays)
    assert main(["check", str(suite)]) == 1
    out = capsys.readouterr().out
    assert "1 of 5 checks FAILED" in out
    (line,) = [ln for ln in out.splitlines() if "robot_states" in ln]
    assert "bit-identical" in line and "1 rows differ" in line and "max |d| 1e-09 at index (5, 0); first row 5" in line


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
    (("golden = true", "golden = 1"), "suite.toml: case[0].golden: expected bool, got 1"),
    (("crowd = \"cv\"\ngolden", "colour = 3\ngolden"), "suite.toml: case[0].colour: unknown key (allowed: name,"),
    (("[0, 0]", "[1, 0]"), "suite.toml: case[1].expected.collisions: band must be [lo, hi] with lo <= hi"),
    (("collisions =", "colisions ="), "suite.toml: case[1].expected.colisions: unknown column"),
    (("corridor_short.toml", "nowhere.toml"), "suite.toml: case[0].scenario: no such file"),
    (("name = \"crossing\"", "name = \"corridor\""), "suite.toml: case[1].name: duplicate case name 'corridor'"),
])
def test_suite_file_errors_name_the_file_and_the_key(change: tuple[str, str], words: str, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    suite = write_suite(tmp_path)
    suite.write_text(suite.read_text().replace(*change, 1))
    with pytest.raises(SystemExit) as info:
        main(["check", str(suite)])
    assert info.value.code == 2
    assert words in capsys.readouterr().err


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
    assert main(["run", str(d), "--seeds", "0", "--crowd", "cv", "--no-progress", "--out", str(out)]) == 0
    assert len((out / "episodes.csv").read_text().splitlines()) == 2  # header + the corridor episode
