"""Realism measures on hand-built tracks with known answers, and the whole protocol on a small synthetic
recording: the straight_line crowd on straight-line tracks reproduces them exactly (ADE 0, W1 0);
`socnav realism` writes its report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from socnav.cli import main
from socnav.realism import (
    Tracks,
    compute_displacement_errors,
    compute_nearest_neighbour_distances,
    compute_realism,
    compute_speeds,
    replay_tracks_scenario,
    simulate_recording,
    walking_subset,
)

COLUMNS = "frame,agent_id,agent_class,x_m,y_m,speed_kmh,rotation_rad,width_m,length_m"


def straight_tracks(frames: int = 40) -> Tracks:
    """Two agents on parallel straight lines 3 m apart at 1.2 and 1.5 m/s, the second from frame 5 to 34."""
    f = np.arange(frames) * 0.1
    pos = np.zeros((2, frames, 2))
    pos[0, :, 0] = 1.2 * f
    pos[1, :, 0], pos[1, :, 1] = 10.0 - 1.5 * f, 3.0
    present = np.ones((2, frames), dtype=bool)
    present[1, :5] = present[1, 35:] = False
    return Tracks(pos, present, 0.1)


def test_identical_tracks_have_zero_errors_and_zero_distribution_distances() -> None:
    real = straight_tracks()
    m = compute_realism([(real, real)])
    assert m.agents == 2
    assert m.ade_m == 0.0 and m.fde_m == 0.0 and m.w1_speed_mps == 0.0 and m.w1_nn_m == 0.0


def test_measures_of_hand_built_tracks() -> None:
    real = straight_tracks()
    speeds = compute_speeds(real)
    assert speeds.size == 39 + 29  # consecutive present pairs
    assert np.allclose(np.sort(speeds), np.r_[np.full(39, 1.2), np.full(29, 1.5)])
    nn = compute_nearest_neighbour_distances(real)
    assert nn.size == 2 * 30  # frames 5..34 have both agents, each with the other as its neighbour
    gap_x = 10.0 - 2.7 * np.arange(5, 35) * 0.1
    assert np.allclose(nn, np.repeat(np.hypot(gap_x, 3.0), 2))
    # a copy shifted 0.5 m sideways: ADE = FDE = 0.5, same speeds and same neighbour distances
    shifted = Tracks(real.position + np.array([0.0, 0.5]), real.present, 0.1)
    ade, fde = compute_displacement_errors(real, shifted.position)
    assert np.allclose(ade, 0.5) and np.allclose(fde, 0.5)
    m = compute_realism([(real, shifted)])
    assert m.ade_m == pytest.approx(0.5) and m.w1_speed_mps == pytest.approx(0.0, abs=1e-9)
    assert m.w1_nn_m == pytest.approx(0.0, abs=1e-9)
    # twice as fast along the same line: W1 of speed = the mean speed difference (same sample counts)
    fast = real.position.copy()
    fast[0, :, 0] *= 2.0
    m = compute_realism([(real, Tracks(fast, real.present, 0.1))], [np.array([True, False])])
    assert m.agents == 1 and m.w1_speed_mps == pytest.approx(1.2)
    assert m.fde_m == pytest.approx(1.2 * 3.9)  # at the last frame, 3.9 s in


def write_recording(path: Path, tracks: list[tuple[int, int, np.ndarray, np.ndarray]]) -> None:
    """A Speedway-format CSV from (agent_id, first_frame, start (2,), velocity (2,)) straight tracks of 30 frames."""
    rows = []
    for agent, first, start, vel in tracks:
        for k in range(30):
            p = start + vel * 0.1 * k
            rows.append((first + k, agent, f"{first + k},{agent},pedestrian,{p[0]:.6f},{p[1]:.6f},"
                         f"{3.6 * np.linalg.norm(vel):.6f},,,"))
    rows.append((0, 99, "0,99,bicycle,0.0,0.0,10.0,,,"))  # another class: ignored
    path.write_text(COLUMNS + "\n" + "\n".join(r for _, _, r in sorted(rows)) + "\n")


def synthetic_recording(tmp_path: Path) -> Path:
    tmp_path.mkdir(parents=True, exist_ok=True)
    write_recording(tmp_path / "toy.csv", [
        (1, 0, np.array([0.0, 0.0]), np.array([1.2, 0.0])),
        (2, 5, np.array([0.0, 8.0]), np.array([0.0, -1.4])),  # crosses far behind agent 1
        (3, 3, np.array([20.0, 0.0]), np.array([-1.0, 1.0])),
    ])
    return tmp_path


def test_cv_crowd_on_straight_line_tracks_reproduces_them_exactly(tmp_path: Path) -> None:
    data = synthetic_recording(tmp_path)
    scenario = replay_tracks_scenario(data, "toy.csv", max_accel=1e3)  # reach v_pref within the first tick
    run = simulate_recording(scenario, "straight_line", 0, data)
    assert run.real.present.shape == (3, 35) and run.real.present.sum() == 90
    assert run.spawn_delayed == 0
    m = compute_realism([(run.real, run.simulated)])
    assert m.agents == 3
    assert m.ade_m == pytest.approx(0.0, abs=1e-6) and m.fde_m == pytest.approx(0.0, abs=1e-6)
    assert m.w1_speed_mps == pytest.approx(0.0, abs=1e-6) and m.w1_nn_m == pytest.approx(0.0, abs=1e-6)
    assert walking_subset(run.real).tolist() == [True, True, True]


def test_realism_command_writes_metrics_table_and_figure(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = synthetic_recording(tmp_path / "data")
    out = tmp_path / "out"
    assert main(["realism", "--data-dir", str(data), "--recordings", "toy.csv",
                 "--crowd", "mairl,social_force,straight_line", "--seeds", "0", "--out", str(out)]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    models = doc["recordings"]["toy.csv"]["models"]
    assert set(models) == {"mairl", "social_force", "straight_line"}
    assert set(models["mairl"]["all"]) >= {"ade_m", "fde_m", "w1_speed_mps", "w1_nn_m"}
    assert doc["command"].startswith("socnav realism --data-dir")
    table = (out / "table.md").read_text()
    assert "| mairl (all) | 3 |" in table and "closer to real than social force" in table
    assert (out / "realism.png").stat().st_size > 1000
    with pytest.raises(SystemExit):
        main(["realism", "--data-dir", str(data), "--recordings", "toy.csv", "--crowd", "replay", "--out", str(out)])
    assert "unknown or unusable" in capsys.readouterr().err
