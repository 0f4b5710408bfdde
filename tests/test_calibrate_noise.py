"""experiments/calibrate_noise.py: the simulation-matched noise level of the crowd (issue 14)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from experiments import calibrate_noise as cal
from mairl.population import SimNoise, WeightPopulation
from socnav.realism.measures import Tracks
from socnav.realism.recordings import RealRecording, load_sgan_recording, tracks_from_rows

DT = 0.4


def curved_walkers(num: int, frames: int, noise_std: float, seed: int, params_seed: int = 1) -> Tracks:
    """`num` walkers on arcs (speed 0.8-1.4 m/s, turn rate -15..15 deg/s, fixed by params_seed) over `frames`
    frames of DT, each velocity kicked every frame by N(0, noise_std^2 DT^2) per axis (noise_std [m/s^2])."""
    p = np.random.default_rng(params_seed)
    speed = p.uniform(0.8, 1.4, num)
    omega = np.deg2rad(p.uniform(-15.0, 15.0, num))
    heading = p.uniform(-np.pi, np.pi, num)
    start = p.uniform(-50.0, 50.0, (num, 2)) * np.array([1.0, 0.0]) + np.arange(num)[:, None] * [0.0, 5.0]
    rng = np.random.default_rng(seed)
    pos = np.zeros((num, frames, 2))
    pos[:, 0] = start
    kick = np.zeros((num, 2))
    for f in range(1, frames):
        h = heading + omega * (f - 1) * DT
        kick = kick + noise_std * DT * rng.standard_normal((num, 2))
        vel = speed[:, None] * np.stack([np.cos(h), np.sin(h)], axis=1) + kick
        pos[:, f] = pos[:, f - 1] + vel * DT
    return Tracks(pos, np.ones((num, frames), dtype=bool), DT)


def recording(tracks: Tracks) -> RealRecording:
    n, frames = tracks.present.shape
    return RealRecording(name="synthetic", dataset="sgan", source="synthetic", tracks=tracks,
                         agent_id=np.arange(n), dropped=0, min_frames=5)


def synthetic_simulator(sigma: float):
    """A 'crowd' that walks the recording's arcs (the same walker parameters) with velocity kicks of std
    sqrt(c) sigma, c the population's covariance scale: the calibration must recover c."""
    def simulate(rec: RealRecording, pop: WeightPopulation, seed: int) -> Tracks:
        n, frames = rec.tracks.present.shape
        return curved_walkers(n, frames, math.sqrt(pop.sim_noise_scale) * sigma, seed=1000 + seed)
    return simulate


POP = WeightPopulation(("goal", "speed", "effort", "proximity", "ttc"), np.log([0.01, 0.4, 0.1, 0.2, 0.01]),
                       1e-4 * np.eye(5), 10, {"source": "test"}, SimNoise(0.7, jitter_std_m=0.0))


def test_noise_free_walkers_give_zero_noise() -> None:
    rec = recording(curved_walkers(60, 40, 0.0, seed=5))
    c, s, points = cal.calibrate([rec], POP, [0.0, 0.1, 0.3, 1.0], [0, 1], simulate=synthetic_simulator(0.8))
    assert c == 0.0 and s == 1.0
    assert points[0].score == pytest.approx(0.0, abs=1e-9)  # the noise-free simulation is the real data itself
    assert all(p.score > 0.1 for p in points[1:])
    assert [p.score for p in points] == sorted(p.score for p in points)  # more noise, farther


def test_known_noise_scale_is_recovered() -> None:
    sigma = 0.8
    real = recording(curved_walkers(80, 40, math.sqrt(0.3) * sigma, seed=99))  # generated at c = 0.3
    c, _, points = cal.calibrate([real], POP, [0.0, 0.1, 0.3, 1.0, 3.0], [0, 1], simulate=synthetic_simulator(sigma))
    assert c == 0.3
    assert len(points) == 5 and all(p.interaction_scale == 1.0 for p in points)


def test_jitter_is_added_to_the_simulated_tracks_only() -> None:
    # noise-free walkers seen through a tracker with 5 cm jitter: without the jitter model the calibration
    # matches the jitter with behaviour noise; with it, it picks zero noise.
    rng = np.random.default_rng(3)
    clean = curved_walkers(80, 40, 0.0, seed=5)
    real = recording(cal.add_jitter(clean, 0.05, rng))
    sim = synthetic_simulator(0.8)
    c_naive, _, _ = cal.calibrate([real], POP, [0.0, 0.1, 0.3, 1.0], [0], simulate=sim)
    c_jit, _, _ = cal.calibrate([real], POP, [0.0, 0.1, 0.3, 1.0], [0], jitter_std=0.05, simulate=sim)
    assert c_naive > 0.0 and c_jit == 0.0


def test_scaled_population_sets_the_noise_and_multiplies_only_interaction_weights() -> None:
    out = cal.scaled_population(POP, 0.25, 2.0)
    assert out.sim_noise.covariance_scale == 0.25 and out.sim_noise.jitter_std_m == 0.0
    ratio = out.median / POP.median
    assert ratio == pytest.approx([1.0, 1.0, 1.0, 2.0, 2.0])
    np.testing.assert_array_equal(out.log_cov, POP.log_cov)
    with pytest.raises(ValueError, match="interaction scale"):
        cal.scaled_population(POP, 0.1, 0.0)
    with pytest.raises(ValueError, match="covariance_scale"):
        cal.scaled_population(POP, -1.0)


def test_crop_keeps_the_first_frames_and_drops_short_pieces() -> None:
    frame = np.r_[np.arange(0, 20), np.arange(8, 30)]
    agent = np.r_[np.zeros(20, int), np.ones(22, int)]
    xy = np.c_[frame * 0.5, agent * 3.0].astype(float)
    rec = tracks_from_rows(frame, agent, xy, DT, name="r", dataset="sgan", source="r", min_frames=5)
    out = cal.crop_recording(rec, 12)
    assert out.count == 1 and out.tracks.present.shape == (1, 12)  # agent 1 has 4 frames (8..11) < 5 in the crop
    assert out.agent_id.tolist() == [0] and out.dropped == rec.dropped + 1
    assert cal.crop_recording(rec, 100, max_pedestrians=1).count == 1
    with pytest.raises(ValueError, match="no track"):
        cal.crop_recording(rec, 3)


def write_sgan(path: Path) -> Path:
    rows = []
    for ped, (start, vel) in enumerate([((0.0, 0.0), (1.0, 0.0)), ((12.0, 1.0), (-1.0, 0.0)),
                                        ((5.0, -6.0), (0.0, 1.1))]):
        for k in range(15):
            p = np.array(start) + np.array(vel) * DT * k
            rows.append((k, ped, f"{k * 10}\t{ped}\t{p[0]:.6f}\t{p[1]:.6f}"))
    path.write_text("\n".join(r for *_, r in sorted(rows)) + "\n")
    return path


def test_mairl_crowd_prefers_mean_actions_against_its_own_noise_free_walk(tmp_path: Path) -> None:
    # the real mairl crowd: the 'real' tracks are its own mean-action replay of three straight walkers, so the
    # grid's c = 0 reproduces them (up to the replay's respawn) and noise only moves away from them.
    pop = POP
    src = load_sgan_recording(write_sgan(tmp_path / "toy.txt"))
    sim = cal.mairl_simulator(src, cal.scaled_population(pop, 0.0), 0)
    real = recording(Tracks(sim.position, src.tracks.present, src.frame_dt))
    c, _, points = cal.calibrate([real], pop, [0.0, 0.5], [0])
    assert c == 0.0 and points[0].score < points[1].score


def test_cli_writes_the_choice_into_the_weights_file(tmp_path: Path) -> None:
    weights = tmp_path / "w.json"
    POP.save(weights)
    data = write_sgan(tmp_path / "toy.txt")
    out = tmp_path / "cal.json"
    assert cal.main(["--weights", str(weights), "--dataset", "auto", "--tracks", str(data), "--scales", "0,0.5",
                     "--out", str(out), "--write"]) == 0
    record = json.loads(out.read_text())
    new = WeightPopulation.load(weights)
    assert new.sim_noise.covariance_scale == record["chosen_covariance_scale"]
    assert "calibrate_noise" in new.sim_noise.criterion
    assert new.provenance["noise_calibration"]["previous_covariance_scale"] == 0.7
    assert new.provenance["noise_calibration"]["previous_sim_noise"]["covariance_scale"] == 0.7
    np.testing.assert_allclose(new.log_mean, POP.log_mean)  # interaction scale 1: weights unchanged
    assert [p["covariance_scale"] for p in record["grid"]] == [0.0, 0.5]


@pytest.mark.parametrize("argv, message", [
    (["--scales", "a,b"], "--scales"), (["--scales", "-1"], "--scales"), (["--seeds", "0.5"], "--seeds"),
    (["--interaction-scales", "0"], "--interaction-scales"), (["--max-frames", "0"], "--max-frames"),
    (["--tolerance", "-0.1"], "--tolerance")])
def test_cli_errors_name_the_argument(tmp_path: Path, capsys: pytest.CaptureFixture, argv: list[str],
                                      message: str) -> None:
    weights = tmp_path / "w.json"
    POP.save(weights)
    base = ["--weights", str(weights), "--dataset", "sgan", "--tracks", str(write_sgan(tmp_path / "t.txt")),
            "--out", str(tmp_path / "o.json")]
    with pytest.raises(SystemExit) as err:
        cal.main(base + argv)
    assert err.value.code == 2 and message in capsys.readouterr().err


def test_a_point_is_chosen_over_a_simpler_one_only_beyond_the_tolerance(monkeypatch: pytest.MonkeyPatch) -> None:
    """Scores by grid point (c, s): c = 0.1 is 3 % below mean actions, c = 0.3 8 % below; at c = 0.3, s = 2 is 4 %
    below s = 1 and s = 0.25 7 % below. The choice is the simplest point within 5 % of the lowest score: c = 0.3
    (0 and 0.1 are farther), then among s = 0.25 and 2 (s = 1 is 7.5 % above) the one nearer 1; with tolerance 0
    the lowest score."""
    noise = {0.0: 1.00, 0.1: 0.97, 0.3: 0.92, 1.0: 1.40}
    inter = {1.0: 0.500, 2.0: 0.480, 0.25: 0.465, 0.5: 0.490}

    def fake_point(recordings, pop, seeds, jitter_std, simulate):
        return (pop.sim_noise_scale, float(np.exp(pop.log_mean[3] - POP.log_mean[3]))), 0.0

    monkeypatch.setattr(cal, "evaluate_point", fake_point)
    monkeypatch.setattr(cal, "noise_score", lambda m: noise[round(m[0], 6)])
    monkeypatch.setattr(cal, "interaction_score", lambda m: inter[round(m[1], 6)])
    c, s, points = cal.calibrate([], POP, [0.0, 0.1, 0.3, 1.0], [0], interaction_scales=[0.25, 0.5, 2.0])
    assert (c, s) == (0.3, 2.0) and len(points) == 7
    assert cal.calibrate([], POP, [0.0, 0.3], [0], interaction_scales=[0.25, 2.0], tolerance=0.0)[:2] == (0.3, 0.25)
    c, s, _ = cal.calibrate([], POP, [0.0, 0.1, 0.3, 1.0], [0], interaction_scales=[0.5, 2.0])
    assert (c, s) == (0.3, 1.0)  # s = 2 is only 4 % lower, s = 0.5 2 %
    c, s, _ = cal.calibrate([], POP, [0.0, 0.1, 1.0], [0], interaction_scales=[2.0])
    assert (c, s) == (0.0, 1.0)  # c = 0.1 is only 3 % lower
    c, s, _ = cal.calibrate([], POP, [0.0, 0.1, 1.0], [0], interaction_scales=[2.0], tolerance=0.0)
    assert (c, s) == (0.1, 2.0)
    with pytest.raises(ValueError, match="tolerance"):
        cal.calibrate([], POP, [0.0], [0], tolerance=1.0)
