"""Realism measures on hand-built tracks with known answers (constant turn rate on a circle, a straight lone walker,
two walkers 0.4 m apart, a constant acceleration), spawning at the real velocity, the straight_line crowd on
straight tracks reproducing them exactly, the --weights mapping, bad sgan files, and `socnav realism` end to end
on synthetic files; real-data runs skip without /work/shared/data."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mairl.data import DataError
from mairl.population import WeightPopulation, hand_set_population
from socnav.cli import main
from socnav.crowds import make_crowd
from socnav.realism import (
    REALISM_RECORDINGS,
    Tracks,
    compute_accelerations,
    compute_contact_rate,
    compute_displacement_errors,
    compute_lateral_deviations,
    compute_nearest_neighbour_distances,
    compute_realism,
    compute_speeds,
    compute_turn_rates,
    evaluate_realism,
    load_sgan_recording,
    load_speedway_recording,
    lone_walkers,
    parse_weights_spec,
    real_stats,
    realism_scenario,
    simulate_recording,
    walking_subset,
)
from socnav.rollout import Parked, run_episode

STRAIGHT = "straight_line"
"""The non-reactive crowd that walks straight to its targets (named cv before issue 13's rename)."""
COLUMNS = "frame,agent_id,agent_class,x_m,y_m,speed_kmh,rotation_rad,width_m,length_m"
DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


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
    assert m.w1_accel_mps2 == 0.0 and m.w1_turn_rate_dps == 0.0


def test_measures_of_hand_built_tracks() -> None:
    real = straight_tracks()
    speeds = compute_speeds(real)
    assert speeds.size == 39 + 29  # consecutive present pairs
    assert np.allclose(np.sort(speeds), np.r_[np.full(39, 1.2), np.full(29, 1.5)])
    nn = compute_nearest_neighbour_distances(real)
    assert nn.size == 2 * 30  # frames 5..34 have both agents, each with the other as its neighbour
    gap_x = 10.0 - 2.7 * np.arange(5, 35) * 0.1
    assert np.allclose(np.sort(nn), np.sort(np.repeat(np.hypot(gap_x, 3.0), 2)))
    assert np.allclose(compute_accelerations(real), 0.0, atol=1e-9)  # straight lines at constant speed
    assert np.allclose(compute_turn_rates(real), 0.0, atol=1e-6)
    shifted = Tracks(real.position + np.array([0.0, 0.5]), real.present, 0.1)
    ade, fde = compute_displacement_errors(real, shifted.position)
    assert np.allclose(ade, 0.5) and np.allclose(fde, 0.5)
    m = compute_realism([(real, shifted)])
    assert m.ade_m == pytest.approx(0.5) and m.w1_speed_mps == pytest.approx(0.0, abs=1e-9)
    fast = real.position.copy()
    fast[0, :, 0] *= 2.0
    m = compute_realism([(real, Tracks(fast, real.present, 0.1))], [np.array([True, False])])
    assert m.agents == 1 and m.w1_speed_mps == pytest.approx(1.2)
    assert m.fde_m == pytest.approx(1.2 * 3.9)  # at the last frame, 3.9 s in


def test_walker_on_a_circle_has_its_constant_turn_rate_and_centripetal_acceleration() -> None:
    """1.3 m/s on a circle of radius 4 m: omega = v / R = 18.62 deg/s; over steps of h = 0.4 s (4 frames) the
    second difference of points on the circle gives |a| = (2 R / h^2)(1 - cos(omega h)) = v^2 / R to O(h^2)."""
    v, r, dt = 1.3, 4.0, 0.1
    omega, h = v / r, 0.4
    ang = omega * dt * np.arange(60)
    pos = np.stack([r * np.cos(ang), r * np.sin(ang)], axis=-1)[None]
    tr = Tracks(pos, np.ones((1, 60), dtype=bool), dt)
    assert compute_turn_rates(tr).size == 60 - 8  # three points 4 frames apart
    assert np.allclose(compute_turn_rates(tr), np.degrees(omega), rtol=1e-9)
    assert np.allclose(compute_accelerations(tr), 2 * r / h**2 * (1 - np.cos(omega * h)), rtol=1e-9)
    assert compute_accelerations(tr)[0] == pytest.approx(v**2 / r, rel=1e-2)
    one = compute_accelerations(tr, lag=1)  # one-frame steps: the same centripetal acceleration, closer
    assert np.allclose(one, 2 * r / dt**2 * (1 - np.cos(omega * dt)), rtol=1e-9)
    slow = Tracks(pos * 0.01, tr.present, dt)  # 0.013 m/s: below the heading speed threshold, no samples
    assert compute_turn_rates(slow).size == 0


def test_straight_lone_walker_has_zero_lateral_deviation_and_an_arc_has_its_sagitta() -> None:
    x = np.linspace(0.0, 10.0, 51)
    pos = np.zeros((2, 51, 2))
    pos[0, :, 0] = x  # along y = 0
    pos[1, :, 0], pos[1, :, 1] = x, 20.0 + 0.1 * x * (10 - x)  # a parabola 20 m away: no neighbour within 3 m
    tr = Tracks(pos, np.ones((2, 51), dtype=bool), 0.1)
    assert lone_walkers(tr).tolist() == [True, True]
    dev = compute_lateral_deviations(tr, pos[:, 0], pos[:, -1])
    assert dev[0] == pytest.approx(0.0, abs=1e-12)
    assert dev[1] == pytest.approx(np.mean(0.1 * x * (10 - x)), rel=1e-9)  # the chord is y = 20
    close = Tracks(np.stack([pos[0], pos[0] + [0.0, 2.0]]), tr.present, 0.1)
    assert lone_walkers(close).tolist() == [False, False]  # 2 m apart: within the 3 m radius


def test_two_walkers_0_4_m_apart_are_in_contact_every_frame() -> None:
    pos = np.zeros((3, 30, 2))
    pos[:, :, 0] = 1.2 * 0.1 * np.arange(30)
    pos[1, :, 1] = 0.4
    pos[2, :, 1] = 10.0  # a third, far away: never in contact
    tr = Tracks(pos, np.ones((3, 30), dtype=bool), 0.1)
    assert compute_contact_rate(tr, np.array([True, True, False])) == 1.0
    assert compute_contact_rate(tr) == pytest.approx(2.0 / 3.0)
    st = real_stats(tr, np.ones(3, dtype=bool))
    assert st.contact_rate == pytest.approx(2.0 / 3.0) and st.nn_median_m == pytest.approx(0.4)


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


TOY_TRACKS = [(1, 0, np.array([0.0, 0.0]), np.array([1.2, 0.0])),
              (2, 5, np.array([0.0, 8.0]), np.array([0.0, -1.4])),  # crosses far behind agent 1
              (3, 3, np.array([20.0, 0.0]), np.array([-1.0, 1.0]))]


def synthetic_recording(tmp_path: Path) -> Path:
    tmp_path.mkdir(parents=True, exist_ok=True)
    write_recording(tmp_path / "toy.csv", TOY_TRACKS)
    return tmp_path


def write_sgan(path: Path, tracks: list[tuple[int, int, np.ndarray, np.ndarray]], steps: int = 12) -> Path:
    """A standard-format file: (ped_id, first step, start, velocity) straight tracks of `steps` 0.4 s steps."""
    rows = []
    for ped, first, start, vel in tracks:
        for k in range(steps):
            p = start + vel * 0.4 * k
            rows.append((first + k, ped, f"{(first + k) * 10}\t{ped}\t{p[0]:.6f}\t{p[1]:.6f}"))
    path.write_text("\n".join(r for *_, r in sorted(rows)) + "\n")
    return path


def test_pedestrians_spawn_at_their_real_first_position_and_velocity(tmp_path: Path) -> None:
    rec = load_speedway_recording(synthetic_recording(tmp_path) / "toy.csv")
    assert rec.count == 3 and rec.agent_id.tolist() == [1, 3, 2]  # ordered by first frame
    scenario = realism_scenario(rec)
    for crowd in ("social_force", "mairl", "orca", STRAIGHT):
        ep = run_episode(scenario, Parked(), make_crowd(crowd), 0)
        for i, (_, first, start, vel) in enumerate(sorted(TOY_TRACKS, key=lambda t: t[1])):
            k = ep.ped_spawn_tick[i]
            assert k == first  # spawned at its real first frame (10 Hz = the control period)
            assert np.allclose(ep.ped_states[k, i, :2], start, atol=1e-6)
            assert np.allclose(ep.ped_states[k, i, 2:], vel, atol=1e-5)  # moving at the real velocity


def test_straight_line_crowd_on_straight_tracks_reproduces_them_exactly(tmp_path: Path) -> None:
    rec = load_speedway_recording(synthetic_recording(tmp_path) / "toy.csv")
    run = simulate_recording(rec, realism_scenario(rec), STRAIGHT, 0)
    assert rec.tracks.present.shape == (3, 35) and rec.tracks.present.sum() == 90
    assert run.spawn_delayed == 0
    m = compute_realism([(rec.tracks, run.simulated)])
    assert m.agents == 3
    assert m.ade_m == pytest.approx(0.0, abs=1e-6) and m.fde_m == pytest.approx(0.0, abs=1e-6)
    assert m.w1_speed_mps == pytest.approx(0.0, abs=1e-6) and m.w1_nn_m == pytest.approx(0.0, abs=1e-6)
    assert m.w1_accel_mps2 == pytest.approx(0.0, abs=1e-4) and m.w1_turn_rate_dps == pytest.approx(0.0, abs=1e-3)
    assert walking_subset(rec.tracks).tolist() == [True, True, True]


def test_sgan_tracks_are_simulated_on_their_0_4_s_clock(tmp_path: Path) -> None:
    path = write_sgan(tmp_path / "toy.txt", [(1, 0, np.array([0.0, 0.0]), np.array([1.2, 0.0])),
                                             (2, 3, np.array([0.0, 9.0]), np.array([1.0, 0.5]))])
    rec = load_sgan_recording(path)
    assert rec.frame_dt == 0.4 and rec.tracks.present.shape == (2, 15) and rec.min_frames == 5
    [res] = evaluate_realism([rec], [STRAIGHT], [0])
    m = res.metrics[STRAIGHT]["all"]
    assert m.ade_m == pytest.approx(0.0, abs=1e-6) and m.w1_speed_mps == pytest.approx(0.0, abs=1e-6)
    assert res.real["all"].speed_median_mps == pytest.approx(np.median([1.2] * 11 + [np.hypot(1.0, 0.5)] * 11))


def test_weights_mapping_parses_and_names_bad_entries() -> None:
    assert parse_weights_spec("") == {}
    assert parse_weights_spec("w.json") == {"*": "w.json"}
    assert parse_weights_spec("speedway=a.json, ethucy=b.json") == {"speedway": "a.json", "ethucy": "b.json"}
    for bad, words in (("speedway=a.json,nope=b.json", "unknown data set 'nope'"),
                       ("speedway=a.json,speedway=b.json", "given twice"), ("speedway=", "DATASET=PATH")):
        with pytest.raises(ValueError, match=words):
            parse_weights_spec(bad)


def test_bad_sgan_file_is_named(tmp_path: Path) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("0\t1\t0.0\t0.0\n10\t1\tx\t0.0\n")
    with pytest.raises(DataError, match=str(bad)):
        load_sgan_recording(bad)
    short = write_sgan(tmp_path / "short.txt", [(1, 0, np.zeros(2), np.ones(2))], steps=3)
    with pytest.raises(DataError, match="no track piece of >= 5"):
        load_sgan_recording(short)


def run_cli(argv: list[str], capsys: pytest.CaptureFixture) -> str:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    return capsys.readouterr().err.strip().splitlines()[-1]


def test_realism_command_errors_name_the_argument(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    data = synthetic_recording(tmp_path / "data")
    out = str(tmp_path / "out")
    base = ["realism", "--data-dir", str(data), "--recordings", "toy.csv", "--crowd", f"mairl,{STRAIGHT}",
            "--seeds", "0", "--out", out]
    line = run_cli([*base, "--weights", "speedway=a.json,nope=b.json"], capsys)
    assert "argument --weights" in line and "unknown data set 'nope'" in line
    line = run_cli([*base, "--weights", f"speedway={tmp_path / 'missing.json'}"], capsys)
    assert "argument --weights" in line and "missing.json" in line
    (tmp_path / "bad.json").write_text("{}")
    line = run_cli([*base, "--weights", f"speedway={tmp_path / 'bad.json'}"], capsys)
    assert "argument --weights" in line and "bad.json" in line
    bad = tmp_path / "bad.txt"
    bad.write_text("0\t1\t0.0\n")
    line = run_cli(["realism", "--dataset", "sgan", "--tracks", str(bad), "--crowd", STRAIGHT, "--out", out], capsys)
    assert "argument --tracks" in line and str(bad) in line
    line = run_cli(["realism", "--dataset", "sgan", "--crowd", STRAIGHT, "--out", out], capsys)
    assert "argument --tracks" in line
    line = run_cli([*base, "--seeds", "0:60"], capsys)
    assert "argument --seeds" in line and "cap of 50" in line
    line = run_cli([*base, "--max-pedestrians", "2"], capsys)
    assert "argument --recordings" in line and "cap of 2 pedestrians" in line


def test_realism_command_writes_metrics_table_and_figure(tmp_path: Path) -> None:
    data = synthetic_recording(tmp_path / "data")
    out = tmp_path / "out"
    weights = tmp_path / "w.json"
    hand_set_population().save(weights)
    crowds = f"mairl,social_force,orca,{STRAIGHT}"
    assert main(["realism", "--data-dir", str(data), "--recordings", "toy.csv", "--crowd", crowds, "--seeds", "0",
                 "--out", str(out), "--weights", f"speedway={weights},ethucy={weights}", "--no-progress"]) == 0
    doc = json.loads((out / "metrics.json").read_text())
    rec = doc["recordings"]["toy.csv"]
    assert set(rec["models"]) == {"mairl", "social_force", "orca", STRAIGHT, "real"}
    keys = {"ade_m", "fde_m", "w1_speed_mps", "w1_nn_m", "w1_accel_mps2", "w1_turn_rate_dps", "contact_rate",
            "lateral_dev_m"}
    for sub in ("all", "walking"):
        assert set(rec["models"]["mairl"][sub]) >= keys
        assert set(rec["models"]["real"][sub]) >= {"contact_rate", "lateral_dev_m", "speed_median_mps"}
    assert rec["mairl_weights"]["md5"] == __import__("hashlib").md5(weights.read_bytes()).hexdigest()
    assert rec["mairl_weights"]["provenance"] == WeightPopulation.load(weights).provenance
    assert (out / "weights_used.json").read_bytes() == weights.read_bytes()
    assert doc["command"].startswith("socnav realism --dataset speedway --data-dir")
    table = (out / "table.md").read_text()
    assert "| mairl (all) | 3 |" in table and "MAIRL closer to real than social_force" in table
    assert "closer than orca on every recording" in table
    assert "issue 14's target (closer than social_force and orca on the same measure, on at least 5 of the 6" in table
    assert (out / "realism.png").stat().st_size > 1000


@pytest.mark.skipif(not (DATA / "ethucy" / "zara1" / "test").is_dir(), reason="no ETH/UCY data in ../shared/data")
def test_ethucy_scene_loads_with_its_test_file() -> None:
    from socnav.realism import dataset_files, load_dataset

    files = dataset_files("ethucy", DATA / "ethucy", recordings=["zara1", "univ"])
    assert [n for n, _ in files] == ["zara1/crowds_zara01.txt", "univ/students001.txt", "univ/students003.txt"]
    [rec] = load_dataset("ethucy", files[:1])
    assert rec.frame_dt == 0.4 and rec.count > 100 and rec.dataset == "ethucy"


@pytest.mark.skipif(not (DATA / "speedway").is_dir(), reason="no Speedway data in ../shared/data")
def test_speedway_small_recording_loads_its_tracks() -> None:
    rec = load_speedway_recording(DATA / "speedway" / REALISM_RECORDINGS[1])
    assert rec.count == 23 and rec.dropped == 23  # as in results/realism before the change


def test_the_target_counts_measures_closer_than_both_baselines_at_once() -> None:
    """MAIRL closer than social force on five measures and than ORCA on five others (four shared): each baseline
    alone is beaten on 5 of 6, both together on 4 only, so the target is not met; better on one more, it is."""
    from types import SimpleNamespace

    from socnav.realism.benchmark import MEASURES, closer_than_all, summary_lines

    keys = [k for k, _ in MEASURES]  # ade, fde, speed, nn, accel, turn

    def metrics(values):
        return SimpleNamespace(**dict(zip(keys, values, strict=True)))

    def result(mairl):
        models = {"mairl": mairl, "social_force": metrics([2, 2, 2, 2, 0.5, 2]),
                  "orca": metrics([2, 2, 2, 0.5, 2, 2])}
        return SimpleNamespace(rec=SimpleNamespace(name="rec"), metrics={m: {"all": v, "walking": v}
                                                                         for m, v in models.items()})

    r = result(metrics([1, 1, 1, 1, 1, 1]))  # loses W1 accel to social force and W1 NN to ORCA
    assert closer_than_all(r, "all", ["social_force"]) == [label for k, label in MEASURES if k != "w1_accel_mps2"]
    assert len(closer_than_all(r, "all", ["social_force", "orca"])) == 4
    assert "met on 0 of 1 recordings" in summary_lines([r], "toy")[-1]
    better = result(metrics([1, 1, 1, 0.1, 1, 1]))  # now closer than ORCA on W1 NN too
    assert len(closer_than_all(better, "all", ["social_force", "orca"])) == 5
    assert "met on 1 of 1 recordings (rec)" in summary_lines([better], "toy")[-1]
