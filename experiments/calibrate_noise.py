"""Calibrate the simulated crowd's noise level (issue 14) by simulation, on the weights file's FITTING data only.

    python experiments/calibrate_noise.py --weights mairl/weights/crowd_ethucy.json --dataset sgan \
        --tracks ../shared/data/ethucy/_pooled/train/biwi_hotel_train.txt ... --max-frames 300 \
        --scales 0,0.05,0.15,0.3,0.6,1 --out results/crowd_fit/calibrate_ethucy.json [--write]

For each covariance scale c of the grid (c = 0: mean actions) the mairl crowd replays the given recordings exactly as
`socnav realism` does (socnav.realism.recordings: every track piece spawns at its real first position, time and
velocity and walks to its real last point at its median speed), with the weights file's sim_noise set to c, and its
walkers (real median speed below socnav.realism.measures.WALKING_SPEED_MAX) are measured against the real walkers:

    score(c) = W1 accel / median real accel + W1 turn rate / median real turn rate

(both W1 as in `socnav realism`: 0.4 s steps; the two are made dimensionless by the real medians so neither
dominates), pooled over the recordings and seeds. Before measuring, the simulated positions get the tracker's
position jitter of the fitting data (N(0, jitter^2) per axis, jitter = the file's sim_noise.jitter_std_m, estimated
on the same data by mairl.irl.estimate_action_noise), so that jitter in the real tracks is not matched by behaviour
noise. The chosen scale is the smallest grid scale whose score is within ``--tolerance`` (default 5 %) of the
lowest score: a scale moves off mean actions only where the fitting data clearly prefer it (single-seed scores
differ by a few % from seed to seed; on the Speedway fit seed 0 chose c = 0.03 and seeds 1 and 2 c = 0). ADE,
FDE, W1 speed and W1 NN are reported per scale for information only.

Optionally (``--interaction-scales``), at the chosen noise a second grid multiplies the interaction weights
(proximity and ttc) by s, scored by W1 NN / median real NN on the same walkers; s = 1 is always in the grid, and
the chosen s is the one nearest 1 (in log) whose score is within the same tolerance of the lowest.

Inputs are bounded: ``--max-frames`` crops every recording to its first frames (tracks cut by the crop end where
the crop ends; pieces left shorter than the recording's min_frames are dropped), ``--max-pedestrians`` caps the
tracks kept per recording (the first ones in time), at most MAX_GRID grid points and MAX_SEEDS seeds.

``--out`` holds the table of every grid point and the choice; with ``--write`` the chosen value is written into the
weights file's ``sim_noise`` (covariance_scale, criterion, calibration record) and, when an interaction scale other
than 1 is chosen, its interaction weights are multiplied by it (recorded in its provenance). Realism must then be
measured on the OTHER data set (leave one data set out).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mairl.population import SimNoise, WeightPopulation
from socnav.realism.measures import RealismMetrics, Tracks, compute_realism, walking_subset
from socnav.realism.recordings import (
    RealRecording,
    load_sgan_recording,
    load_speedway_recording,
    realism_scenario,
    simulate_recording,
)

REPO = Path(__file__).resolve().parents[1]
INTERACTION_FEATURES = ("proximity", "ttc")
"""The weights an interaction scale multiplies."""
MAX_GRID = 12
MAX_SEEDS = 5
DEFAULT_SCALES = (0.0, 0.05, 0.15, 0.3, 0.6, 1.0)
DEFAULT_TOLERANCE = 0.05
"""A grid point is chosen over a simpler one (smaller c; s nearer 1) only if its score is lower by more than this
share of the lowest score."""
CRITERION = ("simulation-matched on the fitting data's walkers (experiments/calibrate_noise.py): the smallest grid "
             "scale within the tolerance of the lowest W1 accel / median real accel + W1 turn rate / median real "
             "turn rate, simulated tracks with the fitting data's tracker jitter added")


# ----------------------------------------------------------------------------------------------------------------
# Bounded inputs
# ----------------------------------------------------------------------------------------------------------------


def crop_recording(rec: RealRecording, max_frames: int, max_pedestrians: int | None = None) -> RealRecording:
    """The first `max_frames` frames of `rec`: every track clipped to them, those left with fewer than
    rec.min_frames frames dropped, then at most `max_pedestrians` tracks (the first ones; they are ordered by first
    frame). The clipped tracks end at the crop (their goal becomes their last point inside it)."""
    if max_frames < 1:
        raise ValueError(f"crop_recording: max_frames must be >= 1, got {max_frames}")
    t = rec.tracks
    frames = min(max_frames, t.present.shape[1])
    present = t.present[:, :frames]
    keep = np.flatnonzero(present.sum(axis=1) >= rec.min_frames)
    if max_pedestrians is not None:
        keep = keep[:max_pedestrians]
    if keep.size == 0:
        raise ValueError(f"crop_recording: no track of {rec.name} has {rec.min_frames} frames in the first {frames}")
    tracks = Tracks(t.position[keep, :frames].copy(), present[keep].copy(), t.dt)
    return replace(rec, tracks=tracks, agent_id=rec.agent_id[keep],
                   dropped=rec.dropped + int(rec.count - keep.size))


def add_jitter(tracks: Tracks, std: float, rng: np.random.Generator) -> Tracks:
    """`tracks` with i.i.d. N(0, std^2) position noise per axis [m] (the tracker's jitter); std 0: unchanged."""
    if std <= 0:
        return tracks
    return Tracks(tracks.position + std * rng.standard_normal(tracks.position.shape), tracks.present, tracks.dt)


def scaled_population(pop: WeightPopulation, covariance_scale: float,
                      interaction_scale: float = 1.0) -> WeightPopulation:
    """`pop` with sim_noise.covariance_scale = c (other sim_noise fields kept) and its interaction weights
    (INTERACTION_FEATURES present in it) multiplied by `interaction_scale`."""
    if not (interaction_scale > 0 and math.isfinite(interaction_scale)):
        raise ValueError(f"interaction scale must be > 0, got {interaction_scale!r}")
    noise = pop.sim_noise or SimNoise(1.0)
    log_mean = pop.log_mean.copy()
    for k, f in enumerate(pop.features):
        if f in INTERACTION_FEATURES:
            log_mean[k] += math.log(interaction_scale)
    return replace(pop, log_mean=log_mean, sim_noise=replace(noise, covariance_scale=float(covariance_scale)))


# ----------------------------------------------------------------------------------------------------------------
# Scores and the grid search
# ----------------------------------------------------------------------------------------------------------------


FLOORS = {"accel": 1e-3, "turn": 1e-2, "nn": 1e-2}
"""Floors of the real medians dividing the W1 distances (m/s^2, deg/s, m): real walkers on straight lines have a
zero median turn rate."""


def noise_score(m: RealismMetrics) -> float:
    """W1 accel / median real accel + W1 turn rate / median real turn rate (dimensionless; lower is closer)."""
    return float(m.w1_accel_mps2 / max(m.real_accel_median_mps2, FLOORS["accel"])
                 + m.w1_turn_rate_dps / max(m.real_turn_rate_median_dps, FLOORS["turn"]))


def interaction_score(m: RealismMetrics) -> float:
    """W1 nearest-neighbour distance / median real NN distance (dimensionless; lower is closer)."""
    return float(m.w1_nn_m / max(m.real_nn_median_m, FLOORS["nn"]))


Simulator = Callable[[RealRecording, WeightPopulation, int], Tracks]
"""(recording, population, seed) -> simulated tracks on the recording's frame clock (same shape as its tracks)."""


def mairl_simulator(rec: RealRecording, pop: WeightPopulation, seed: int) -> Tracks:
    """The mairl crowd replaying `rec` as `socnav realism` does, playing `pop` (written to a temporary file)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "weights.json"
        pop.save(path)
        scenario = realism_scenario(rec, weights=str(path))
        return simulate_recording(rec, scenario, "mairl", seed).simulated


@dataclass(frozen=True)
class GridPoint:
    """One grid point: covariance_scale c, interaction_scale s, its score, and the pooled walker metrics."""

    covariance_scale: float
    interaction_scale: float
    score: float
    metrics: RealismMetrics
    wall_time_s: float

    def as_dict(self) -> dict:
        m = self.metrics
        return {"covariance_scale": self.covariance_scale, "interaction_scale": self.interaction_scale,
                "score": self.score, "ade_m": m.ade_m, "fde_m": m.fde_m, "w1_speed_mps": m.w1_speed_mps,
                "w1_nn_m": m.w1_nn_m, "w1_accel_mps2": m.w1_accel_mps2, "w1_turn_rate_dps": m.w1_turn_rate_dps,
                "contact_rate": m.contact_rate, "sim_accel_median_mps2": m.sim_accel_median_mps2,
                "real_accel_median_mps2": m.real_accel_median_mps2,
                "sim_turn_rate_median_dps": m.sim_turn_rate_median_dps,
                "real_turn_rate_median_dps": m.real_turn_rate_median_dps, "sim_nn_median_m": m.sim_nn_median_m,
                "real_nn_median_m": m.real_nn_median_m, "agents": m.agents, "wall_time_s": self.wall_time_s}


def evaluate_point(recordings: Sequence[RealRecording], pop: WeightPopulation, seeds: Sequence[int],
                   jitter_std: float, simulate: Simulator) -> tuple[RealismMetrics, float]:
    """Pooled walker metrics of `pop` over recordings x seeds, the simulated tracks jittered by `jitter_std` [m]
    (generator seeded per recording and seed, the same draws for every grid point)."""
    pairs, masks = [], []
    t0 = time.perf_counter()
    for i, rec in enumerate(recordings):
        walking = walking_subset(rec.tracks)
        for seed in seeds:
            sim = simulate(rec, pop, seed)
            sim = add_jitter(sim, jitter_std, np.random.default_rng([int(seed), i, 7919]))
            pairs.append((rec.tracks, sim))
            masks.append(walking)
    return compute_realism(pairs, masks), time.perf_counter() - t0


def calibrate(recordings: Sequence[RealRecording], pop: WeightPopulation, scales: Sequence[float],
              seeds: Sequence[int], *, jitter_std: float = 0.0, interaction_scales: Sequence[float] = (1.0,),
              simulate: Simulator = mairl_simulator, log: Callable[[str], None] | None = None,
              tolerance: float = DEFAULT_TOLERANCE) -> tuple[float, float, list[GridPoint]]:
    """Grid search of the covariance scale (then, at the chosen one, of the interaction scale when
    `interaction_scales` holds more than 1). The choice is the simplest point whose score is at most
    (1 + tolerance) x the lowest: the smallest c, the s nearest 1 in log (tolerance 0: the lowest score). Returns
    (chosen c, chosen s, every grid point evaluated)."""
    if not (0.0 <= tolerance < 1.0):
        raise ValueError(f"tolerance: a share in [0, 1), got {tolerance!r}")
    if not scales or len(scales) > MAX_GRID or any(not (c >= 0 and math.isfinite(c)) for c in scales):
        raise ValueError(f"scales: 1 to {MAX_GRID} finite values >= 0, got {list(scales)}")
    if not seeds or len(seeds) > MAX_SEEDS:
        raise ValueError(f"seeds: 1 to {MAX_SEEDS} seeds, got {list(seeds)}")
    if len(interaction_scales) > MAX_GRID:
        raise ValueError(f"interaction scales: at most {MAX_GRID}, got {len(interaction_scales)}")
    points: list[GridPoint] = []
    for c in scales:
        m, wall = evaluate_point(recordings, scaled_population(pop, c), seeds, jitter_std, simulate)
        points.append(GridPoint(float(c), 1.0, noise_score(m), m, wall))
        if log:
            log(f"c={c:g}: score {points[-1].score:.4f} (W1 accel {m.w1_accel_mps2:.3f}, W1 turn "
                f"{m.w1_turn_rate_dps:.2f}, ADE {m.ade_m:.3f}, W1 NN {m.w1_nn_m:.3f}) {wall:.0f} s")
    lowest = min(p.score for p in points)
    best_c = min(p.covariance_scale for p in points if p.score <= (1.0 + tolerance) * lowest)
    best_s = 1.0
    grid_s = sorted({float(s) for s in interaction_scales} | {1.0})
    if len(grid_s) > 1:
        base = next(p for p in points if p.covariance_scale == best_c)
        inter = [(interaction_score(base.metrics), 1.0)]
        for s in grid_s:
            if s == 1.0:
                continue
            m, wall = evaluate_point(recordings, scaled_population(pop, best_c, s), seeds, jitter_std, simulate)
            points.append(GridPoint(best_c, s, noise_score(m), m, wall))
            inter.append((interaction_score(m), s))
            if log:
                log(f"c={best_c:g} s={s:g}: W1 NN / median {inter[-1][0]:.4f} (W1 NN {m.w1_nn_m:.3f}, ADE "
                    f"{m.ade_m:.3f}) {wall:.0f} s")
        lowest_s = min(score for score, _ in inter)
        best_s = min((x for x in inter if x[0] <= (1.0 + tolerance) * lowest_s),
                     key=lambda x: (abs(math.log(x[1])), x[0]))[1]
    return best_c, best_s, points


def calibrated_criterion(previous_scale: float, interaction_scale: float) -> str:
    """The sim_noise criterion string written with a calibrated scale."""
    return (CRITERION + f"; accel_std_mps2 and jitter_std_m are the residual estimate (mairl.irl.estimate_action_noise,"
            f" which gave covariance_scale {previous_scale:.3g}), the jitter is the one added"
            + (f"; interaction weights (proximity, ttc) x {interaction_scale:g}, chosen on W1 NN"
               if interaction_scale != 1.0 else ""))


# ----------------------------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------------------------


def _floats(text: str, name: str, parser: argparse.ArgumentParser) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        parser.error(f"{name}: expected comma-separated numbers, got '{text}'")


def _relative(p: str | Path) -> str:
    p = Path(p).resolve()
    for base in (REPO, REPO.parent):
        try:
            rel = p.relative_to(base)
        except ValueError:
            continue
        return str(rel) if base == REPO else str(Path("..") / rel)
    return p.name


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="experiments/calibrate_noise.py", description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", required=True, help="weights file to calibrate (its sim_noise is replaced)")
    parser.add_argument("--dataset", required=True, choices=("speedway", "sgan", "auto"),
                        help="format of the fitting data: Speedway CSVs, sgan-format text files, or auto (by file "
                        "name: .csv Speedway, else sgan; for a file fitted on both, e.g. crowd_all.json)")
    parser.add_argument("--tracks", nargs="+", required=True, help="the fitting data's files (never the data set "
                        "the realism is then measured on)")
    parser.add_argument("--scales", default=",".join(f"{c:g}" for c in DEFAULT_SCALES),
                        help="covariance scales c to try (0 = mean actions)")
    parser.add_argument("--interaction-scales", default="1", help="multipliers of proximity and ttc to try at the "
                        "chosen noise (default: 1 only, no interaction calibration)")
    parser.add_argument("--seeds", default="0", help="comma-separated seeds")
    parser.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE,
                        help="a point is chosen over a simpler one only if its score is lower by more than this share "
                        f"of the lowest (default {DEFAULT_TOLERANCE:g}; 0: the lowest score)")
    parser.add_argument("--max-frames", type=int, default=300, help="crop every recording to its first frames")
    parser.add_argument("--max-pedestrians", type=int, default=200, help="at most this many tracks per recording")
    parser.add_argument("--jitter", default="file", help="tracker jitter std [m] added to simulated tracks, or "
                        "'file' (the weights file's sim_noise.jitter_std_m; 0 when absent)")
    parser.add_argument("--out", required=True, help="JSON of the grid and the choice")
    parser.add_argument("--write", action="store_true", help="write the choice into the weights file")
    args = parser.parse_args(argv)

    scales = _floats(args.scales, "--scales", parser)
    inter = _floats(args.interaction_scales, "--interaction-scales", parser)
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        parser.error(f"--seeds: expected comma-separated integers, got '{args.seeds}'")
    if not 1 <= len(scales) <= MAX_GRID or any(c < 0 for c in scales):
        parser.error(f"--scales: 1 to {MAX_GRID} values >= 0")
    if len(inter) > MAX_GRID or any(s <= 0 for s in inter):
        parser.error(f"--interaction-scales: at most {MAX_GRID} values > 0")
    if not 1 <= len(seeds) <= MAX_SEEDS:
        parser.error(f"--seeds: 1 to {MAX_SEEDS} seeds")
    if not 0.0 <= args.tolerance < 1.0:
        parser.error(f"--tolerance: a share in [0, 1), got {args.tolerance:g}")
    if args.max_frames < 1 or args.max_pedestrians < 1:
        parser.error("--max-frames and --max-pedestrians must be >= 1")
    try:
        pop = WeightPopulation.load(args.weights)
    except (OSError, ValueError) as err:
        parser.error(f"--weights: {err}")
    if args.jitter == "file":
        j = pop.sim_noise.jitter_std_m if pop.sim_noise is not None else 0.0
        jitter = float(j) if math.isfinite(j) else 0.0
    else:
        try:
            jitter = float(args.jitter)
        except ValueError:
            parser.error(f"--jitter: expected a number or 'file', got '{args.jitter}'")
    recs = []
    for f in args.tracks:
        if not Path(f).is_file():
            parser.error(f"--tracks: no such file: {f}")
        fmt = args.dataset if args.dataset != "auto" else ("speedway" if f.lower().endswith(".csv") else "sgan")
        load = load_speedway_recording if fmt == "speedway" else load_sgan_recording
        try:
            rec = load(f)
            recs.append(crop_recording(rec, args.max_frames, args.max_pedestrians))
        except ValueError as err:  # DataError is a ValueError
            parser.error(f"--tracks: {err}")
    for r in recs:
        print(f"{r.name}: {r.count} tracks ({int(walking_subset(r.tracks).sum())} walking), "
              f"{r.tracks.present.shape[1]} frames of {r.frame_dt:g} s", file=sys.stderr)
    c, s, points = calibrate(recs, pop, scales, seeds, jitter_std=jitter, interaction_scales=inter,
                             log=lambda msg: print(msg, file=sys.stderr, flush=True), tolerance=args.tolerance)
    command = "python experiments/calibrate_noise.py " + " ".join(
        shlex.quote(_relative(a) if Path(a).exists() else a) for a in (argv or sys.argv[1:]))
    record = {"command": command, "weights": _relative(args.weights), "dataset": args.dataset,
              "tracks": [_relative(f) for f in args.tracks], "seeds": seeds, "max_frames": args.max_frames,
              "max_pedestrians": args.max_pedestrians, "jitter_std_m": jitter, "tolerance": args.tolerance,
              "recordings": {r.name: {"tracks": r.count, "walking": int(walking_subset(r.tracks).sum()),
                                      "frames": int(r.tracks.present.shape[1])} for r in recs},
              "previous_covariance_scale": pop.sim_noise_scale, "chosen_covariance_scale": c,
              "chosen_interaction_scale": s, "criterion": CRITERION, "grid": [p.as_dict() for p in points]}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(record, indent=2) + "\n")
    print(f"chosen covariance scale {c:g} (was {pop.sim_noise_scale:g}), interaction scale {s:g}; "
          f"table in {args.out}", file=sys.stderr)
    if args.write:
        new = scaled_population(pop, c, s)
        noise = replace(new.sim_noise, criterion=calibrated_criterion(pop.sim_noise_scale, s))
        prov = dict(new.provenance or {})
        prov["noise_calibration"] = {k: v for k, v in record.items() if k != "grid"}
        prov["noise_calibration"]["previous_sim_noise"] = pop.sim_noise.to_dict() if pop.sim_noise else None
        if s != 1.0:
            prov["interaction_scale"] = {"scale": s, "features": list(INTERACTION_FEATURES)}
        replace(new, sim_noise=noise, provenance=prov).save(args.weights)
        print(f"wrote {args.weights}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
