"""`socnav run` writes one episode and one CSV row per (scenario, seed); `socnav show` draws them; bad arguments
are errors that name the argument."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest

from socnav.cli import main
from socnav.episode import load_episode

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture()
def short_corridor(tmp_path: Path) -> Path:
    text = (REPO / "scenarios" / "corridor.toml").read_text().replace("duration = 40.0", "duration = 4.0")
    path = tmp_path / "corridor_short.toml"
    path.write_text(text)
    return path


def test_run_writes_episodes_and_a_csv_row_per_episode_then_show_draws_one(short_corridor: Path,
                                                                          tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["run", str(short_corridor), "--seeds", "0:2", "--crowd", "straight_line", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert [r["seed"] for r in rows] == ["0", "1"]
    for col in ("scenario", "seed", "planner", "crowd", "outcome", "duration_s", "min_clearance_m", "collisions"):
        assert col in rows[0]
    assert {r["planner"] for r in rows} == {"goal_seek"} and {r["crowd"] for r in rows} == {"straight_line"}
    ep = load_episode(out / rows[0]["episode"])
    assert ep.scenario == "corridor" and ep.outcome.value == rows[0]["outcome"] == "timeout"
    assert float(rows[0]["duration_s"]) == pytest.approx(4.0)
    # a column per metric, with units and the thresholds in the sidecar
    from socnav.metrics import metric_names

    assert set(metric_names()) <= set(rows[0]) and rows[0]["predictor"] == "none"
    side = json.loads((out / "episodes.units.json").read_text())
    assert side["columns"]["min_clearance_m"]["unit"] == "m" and set(rows[0]) == set(side["columns"])
    assert side["thresholds"]["personal_distance"] == 1.2
    assert rows[0]["ped_deviation_mean_m"] != "nan"  # the counterfactual ran
    png, gif = tmp_path / "ep.png", tmp_path / "ep.gif"
    assert main(["show", str(out / rows[0]["episode"]), "--out", str(png)]) == 0
    assert main(["show", str(out / rows[0]["episode"]), "--out", str(gif), "--every", "10"]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG" and gif.read_bytes()[:3] == b"GIF"


@pytest.mark.parametrize(("argv", "words"), [
    (["run", "{s}", "--seeds", "5:2", "--out", "{o}"], "argument --seeds: expected A:B"),
    (["run", "{s}", "--planner", "teleport", "--out", "{o}"], "argument --planner: unknown planner 'teleport'"),
    (["run", "{s}", "--crowd", "zombies", "--out", "{o}"], "argument --crowd: unknown crowd model 'zombies'"),
    (["run", "{s}", "--predictor", "psychic", "--out", "{o}"], "argument --predictor: unknown predictor 'psychic'"),
    (["run", "{s}", "--predictor", "mairl:nope", "--out", "{o}"], "argument --predictor: predictor 'nope'"),
    (["run", "missing.toml", "--out", "{o}"], "argument SCENARIO: no such file"),
    (["show", "nowhere", "--out", "{o}/x.png"], "argument EPISODE: no episode at 'nowhere'"),
    (["show", "nowhere", "--out", "x.svg"], "argument --out: expected a .png or .gif"),
])
def test_bad_arguments_are_errors_naming_the_argument(argv: list[str], words: str, short_corridor: Path,
                                                      tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main([a.format(s=short_corridor, o=tmp_path) for a in argv])
    assert info.value.code == 2
    assert words in capsys.readouterr().err


def test_a_bad_scenario_file_is_reported_with_file_and_key(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text((REPO / "scenarios" / "corridor.toml").read_text().replace("radius = 0.3", "radius = -0.3"))
    with pytest.raises(SystemExit):
        main(["run", str(bad), "--out", str(tmp_path / "o")])
    assert f"{bad}: robot.radius: must be > 0" in capsys.readouterr().err


def test_run_with_a_predictor_records_its_forecasts_and_scores_them(short_corridor: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert main(["run", str(short_corridor), "--seeds", "3", "--crowd", "straight_line", "--planner", "social_force",
                 "--predictor", "cv", "--no-counterfactual", "--out", str(out)]) == 0
    (row,) = list(csv.DictReader((out / "episodes.csv").open()))
    assert row["planner"] == "social_force" and row["predictor"] == "cv" and "__cv__straight_line__" in row["episode"]
    ep = load_episode(out / row["episode"])
    assert ep.predictor == "cv" and ep.forecasts is not None and ep.forecasts.mean.shape[0] == ep.num_ticks
    assert float(row["pred_ade_1s_m"]) >= 0.0 and math.isnan(float(row["ped_delay_mean_s"]))
