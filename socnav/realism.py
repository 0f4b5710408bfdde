"""Realism of crowd models against real tracks: simulate the real pedestrians' starts, goals, spawn times and
preferred speeds with a crowd model, and compare the simulated tracks with the real ones.

Measures (pure functions of two `Tracks` on the same clock):
- ADE / FDE [m]: per agent, the mean (final) distance between simulated and real positions over the real track's
  frames, time-aligned from its spawn to its last frame; then the mean over agents (each agent weighs equally).
- W1 speed [m/s] and W1 NN distance [m]: the Wasserstein-1 distance (scipy.stats.wasserstein_distance) between
  the simulated and the real distributions of speed (|p_{f+1} - p_f| / dt over consecutive present frames, the
  same finite difference for both) and of nearest-neighbour distance (centre to centre, per agent and frame,
  among the agents of the set present at that frame).

The real set (`replay_tracks_scenario`) is a Speedway recording read through the scenario's replay window: one
pedestrian per maximal run of at least `min_frames` consecutive frames (start, goal = its first and last points,
spawn at its first frame, preferred speed = its median speed), in an open world (the recording's buildings are not
modelled). Simulated pedestrians may leave at their goal only after their real track's last frame (the replay
rule), so an early arriver stays near its goal until then.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.stats import wasserstein_distance

from mairl import __version__ as mairl_version
from mairl.data import DataError, load_speedway
from mairl.report import write_report
from socnav.crowds import make_crowd
from socnav.episode import Episode
from socnav.rollout import Parked, run_episode
from socnav.scenario import (
    SPEEDWAY_FRAME_DT,
    CrowdSpec,
    MairlCrowdParams,
    Pedestrians,
    ReplaySpec,
    RobotSpec,
    Scenario,
    WorldSpec,
    expand_pedestrians,
)
from socnav.version import __version__ as socnav_version

MAX_REPLAY_FRAMES = 36_000
"""Default cap on the frames a realism replay simulates (1 h at 10 Hz; the shipped recordings have 401 and 439).
The replay runs every frame from 0 to the recording's last frame id, so one far-off frame id would otherwise mean
an episode (and per-track arrays) of that many frames; raise it with ``max_frames`` / ``--max-frames``."""

WALKING_SPEED_MAX = 2.0
"""Real tracks with a median speed below this [m/s] form the 'walking' subset (the dense recording's pedestrian
label includes many agents at 2-2.5 m/s, likely scooters or runners; see the data README)."""


@dataclass(frozen=True, eq=False)
class Tracks:
    """Positions of N agents at F frames of a shared clock: position (N, F, 2) [m] at times f dt [s], present
    (N, F) bool (rows of absent frames are ignored by the distributions), dt [s]."""

    position: np.ndarray
    present: np.ndarray
    dt: float


@dataclass(frozen=True)
class RealismMetrics:
    """Realism of one simulated track set against the real one (see the module docstring for definitions).

    agents: number of agents compared; ade_m, fde_m [m]; w1_speed_mps [m/s]; w1_nn_m [m];
    median speeds and NN distances of both sets for context [m/s, m]; samples: counts of speed and NN samples.
    """

    agents: int
    ade_m: float
    fde_m: float
    w1_speed_mps: float
    w1_nn_m: float
    sim_speed_median_mps: float
    real_speed_median_mps: float
    sim_nn_median_m: float
    real_nn_median_m: float
    speed_samples: tuple[int, int] = field(default=(0, 0))
    """(simulated, real)"""
    nn_samples: tuple[int, int] = field(default=(0, 0))
    """(simulated, real)"""


# ----------------------------------------------------------------------------------------------------------------
# Pure measures
# ----------------------------------------------------------------------------------------------------------------


def compute_speeds(tracks: Tracks, agents: np.ndarray | None = None) -> np.ndarray:
    """Speeds (K,) [m/s] |p_{f+1} - p_f| / dt over consecutive frames where the agent is present at both;
    agents: optional (N,) bool mask of the agents to include."""
    both = tracks.present[:, 1:] & tracks.present[:, :-1]  # (N, F-1)
    if agents is not None:
        both = both & agents[:, None]
    step = np.linalg.norm(np.diff(tracks.position, axis=1), axis=-1)  # (N, F-1)
    return step[both] / tracks.dt


def compute_nearest_neighbour_distances(tracks: Tracks, agents: np.ndarray | None = None) -> np.ndarray:
    """Centre distances (K,) [m] from each present agent (of the `agents` mask, default all) to the nearest other
    present agent of the whole set, per frame; frames with a single present agent give nothing."""
    out = []
    for f in range(tracks.present.shape[1]):
        idx = np.flatnonzero(tracks.present[:, f])
        if idx.size < 2:
            continue
        p = tracks.position[idx, f]  # (P, 2)
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)  # (P, P)
        np.fill_diagonal(d, np.inf)
        nn = d.min(axis=1)
        out.append(nn if agents is None else nn[agents[idx]])
    return np.concatenate(out) if out else np.zeros(0)


def compute_displacement_errors(real: Tracks, simulated_position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-agent ADE and FDE (N,) [m] of simulated positions (N, F, 2) against the real tracks over each real
    track's present frames (NaN for an agent with none)."""
    err = np.linalg.norm(simulated_position - real.position, axis=-1)  # (N, F)
    count = real.present.sum(axis=1)
    ade = np.where(count > 0, np.sum(np.where(real.present, err, 0.0), axis=1) / np.maximum(count, 1), np.nan)
    last = real.present.shape[1] - 1 - np.argmax(real.present[:, ::-1], axis=1)  # (N,)
    fde = np.where(count > 0, err[np.arange(err.shape[0]), last], np.nan)
    return ade, fde


def compute_realism(pairs: list[tuple[Tracks, Tracks]], agents: list[np.ndarray] | None = None) -> RealismMetrics:
    """All measures of simulated against real track sets, pooled over `pairs` of (real, simulated) — e.g. several
    seeds of one model; each pair has the same agents, frames and dt, and NN distances are taken within a pair.

    simulated.position must hold a position at every frame of each real track (e.g. held while waiting to spawn or
    after leaving, see `simulated_tracks`); simulated.present says where it counts in the distributions.
    agents: optional per-pair (N,) bool subsets (distances to neighbours still use everyone present).
    """
    ade, fde, sim_v, real_v, sim_nn, real_nn = [], [], [], [], [], []
    for k, (real, sim) in enumerate(pairs):
        if real.position.shape != sim.position.shape or not math.isclose(real.dt, sim.dt):
            raise ValueError(f"compute_realism: real {real.position.shape} at dt {real.dt} and simulated "
                             f"{sim.position.shape} at dt {sim.dt} must match")
        mask = np.ones(real.present.shape[0], dtype=bool) if agents is None else agents[k]
        mask = mask & real.present.any(axis=1)
        a, f = compute_displacement_errors(real, sim.position)
        ade.append(a[mask])
        fde.append(f[mask])
        sim_v.append(compute_speeds(sim, mask))
        real_v.append(compute_speeds(real, mask))
        sim_nn.append(compute_nearest_neighbour_distances(sim, mask))
        real_nn.append(compute_nearest_neighbour_distances(real, mask))
    ade_all, fde_all = np.concatenate(ade), np.concatenate(fde)
    sv, rv, snn, rnn = (np.concatenate(x) for x in (sim_v, real_v, sim_nn, real_nn))

    def w1(a: np.ndarray, b: np.ndarray) -> float:
        return float(wasserstein_distance(a, b)) if a.size and b.size else math.nan

    def median(a: np.ndarray) -> float:
        return float(np.median(a)) if a.size else math.nan

    return RealismMetrics(
        agents=int(ade_all.size // max(len(pairs), 1)), ade_m=float(np.mean(ade_all)) if ade_all.size else math.nan,
        fde_m=float(np.mean(fde_all)) if fde_all.size else math.nan, w1_speed_mps=w1(sv, rv), w1_nn_m=w1(snn, rnn),
        sim_speed_median_mps=median(sv), real_speed_median_mps=median(rv), sim_nn_median_m=median(snn),
        real_nn_median_m=median(rnn), speed_samples=(int(sv.size), int(rv.size)),
        nn_samples=(int(snn.size), int(rnn.size)))


def realism_samples(real: Tracks, simulated: Tracks, agents: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The raw distributions behind the W1 distances (for figures): speeds and NN distances of both sets."""
    mask = np.ones(real.present.shape[0], dtype=bool) if agents is None else agents
    return {"sim_speed": compute_speeds(simulated, mask), "real_speed": compute_speeds(real, mask),
            "sim_nn": compute_nearest_neighbour_distances(simulated, mask),
            "real_nn": compute_nearest_neighbour_distances(real, mask)}


# ----------------------------------------------------------------------------------------------------------------
# From recordings and episodes
# ----------------------------------------------------------------------------------------------------------------


def real_tracks(pedestrians: Pedestrians) -> Tracks:
    """The recorded tracks of replayed pedestrians (N, F) on the frame clock (frame f at time f track_dt)."""
    if pedestrians.track is None or pedestrians.track_valid is None:
        raise ValueError("real_tracks: the pedestrians carry no recorded tracks (not a replay scenario)")
    if pedestrians.track_t0 != 0.0:
        raise ValueError("real_tracks: expected tracks starting at t = 0")
    return Tracks(pedestrians.track, pedestrians.track_valid, pedestrians.track_dt)


def simulated_tracks(episode: Episode, window: np.ndarray, start: np.ndarray) -> Tracks:
    """The episode's pedestrians on the frame clock of `window` (N, F) bool (each real track's frames; the episode
    must run at the frame period). Before its actual spawn a pedestrian is at `start` (N, 2) [m] (a delayed spawn
    waits there); after leaving it stays where it left (the episode keeps that position), so ADE/FDE are defined
    over every real frame. present = window & spawned: it may leave at its goal only from its real track's last
    frame on (the replay rule), where the position it left at still counts."""
    n, frames = window.shape
    if not math.isclose(episode.dt, SPEEDWAY_FRAME_DT):
        raise ValueError(f"simulated_tracks: the episode dt {episode.dt} must equal the frame period "
                         f"{SPEEDWAY_FRAME_DT}")
    k = min(frames, episode.ped_states.shape[0])
    pos = np.repeat(episode.ped_states[k - 1, :, None, :2], frames, axis=1)  # (N, F, 2): held past the episode
    active = np.zeros((n, frames), dtype=bool)
    pos[:, :k] = episode.ped_states[:k, :, :2].transpose(1, 0, 2)
    active[:, :k] = episode.ped_active[:k].T
    spawned = np.maximum.accumulate(active, axis=1)  # (N, F)
    return Tracks(np.where(spawned[..., None], pos, start[:, None, :]), window & spawned, SPEEDWAY_FRAME_DT)


def load_recording(path: str | os.PathLike[str], classes: tuple[str, ...] = ("pedestrian",)):
    """A Speedway CSV read and validated by mairl.data.load_speedway (rows of `classes`; the summary spans every
    class). Raises mairl.data.DataError naming the file (and line, column) for a malformed, binary, non-UTF-8,
    empty or header-only file."""
    return load_speedway(path, classes=classes)


def recording_bounds(path: str | os.PathLike[str], classes: tuple[str, ...] = ("pedestrian",),
                     pad: float = 1.0, recording=None) -> tuple[float, float, float, float]:
    """(xmin, xmax, ymin, ymax) [m] of all points of `classes` in a Speedway CSV, padded (`recording`: the file
    already read by `load_recording` with these classes)."""
    rec = recording if recording is not None else load_recording(path, classes)
    if rec.n_rows == 0:
        raise ValueError(f"{path}: no rows of classes {classes}")
    xs, ys = rec.xy[:, 0], rec.xy[:, 1]
    return (float(xs.min()) - pad, float(xs.max()) + pad, float(ys.min()) - pad, float(ys.max()) + pad)


def replay_tracks_scenario(data_dir: str | os.PathLike[str], file: str, *, min_frames: int = 20,
                           radius: float = 0.25, weights: str = "", max_speed: float = 6.0,
                           max_accel: float = 5.0, mairl: MairlCrowdParams | None = None,
                           max_frames: int = MAX_REPLAY_FRAMES) -> Scenario:
    """An open-world scenario replaying all of a Speedway recording's pedestrian tracks of >= min_frames frames,
    for any crowd model: no walls, the robot parked far outside and invisible, the pedestrian speed limit raised
    to `max_speed` [m/s] (real 'pedestrians' reach 3+ m/s) with acceleration limit `max_accel` [m/s^2], weights
    for the mairl crowd from `weights` (or all its settings from `mairl`).

    Raises FileNotFoundError, mairl.data.DataError (a file the reader rejects; frames 0 .. last frame id
    exceeding `max_frames`) or ValueError (no pedestrian rows)."""
    path = Path(data_dir) / file
    if not path.is_file():
        raise FileNotFoundError(f"recording not found: {path}")
    rec = load_recording(path)
    bounds = recording_bounds(path, recording=rec)
    frames = _frame_count(rec, max_frames)
    far = (bounds[0] - 100.0, bounds[2] - 100.0)
    params = mairl or MairlCrowdParams()
    if weights:
        params = replace(params, weights=str(weights))
    return Scenario(
        name=f"realism_{Path(file).stem}",
        robot=RobotSpec(start=far, goal=(far[0] - 10.0, far[1])),
        dt=SPEEDWAY_FRAME_DT, duration=frames * SPEEDWAY_FRAME_DT,
        world=WorldSpec(bounds=bounds),
        replay=ReplaySpec(file=str(file), duration=frames * SPEEDWAY_FRAME_DT, classes=("pedestrian",),
                          radius=radius, min_frames=min_frames),
        crowd=CrowdSpec(robot_visibility=0.0, max_speed=max_speed, max_accel=max_accel, mairl=params),
        source=str(path))


def _frame_count(rec, max_frames: int) -> int:
    """Frames 0 .. the last frame id of any class (the replay clock), at most `max_frames`."""
    last = max(int(rec.summary.last_frame), 0)
    if last + 1 > max_frames:
        raise DataError(rec.source, f"the last frame id is {last}: the replay would simulate frames 0..{last} "
                        f"({last + 1} frames at 10 Hz), more than the cap of {max_frames} (raise it with "
                        "--max-frames)")
    return last + 1


@dataclass(frozen=True, eq=False)
class RealismRun:
    """One crowd model on one recording: the real and simulated tracks, the episode's spawn delays and timing."""

    crowd: str
    seed: int
    real: Tracks
    simulated: Tracks
    spawn_delayed: int
    wall_time_s: float
    ped_ped_contacts: int


def simulate_recording(scenario: Scenario, crowd: str, seed: int,
                       data_dir: str | os.PathLike[str]) -> RealismRun:
    """Run `crowd` on a replay-tracks scenario and return the real and simulated tracks."""
    import time

    peds = expand_pedestrians(scenario, np.random.default_rng(0), data_dir)  # replay expansion uses no randomness
    real = real_tracks(peds)
    t0 = time.perf_counter()
    ep = run_episode(replace(scenario, crowd=replace(scenario.crowd, model=crowd)), Parked(),
                     make_crowd(crowd), seed, data_dir=data_dir, planner_name="parked", crowd_name=crowd)
    wall = time.perf_counter() - t0
    if ep.num_pedestrians != peds.count:
        raise RuntimeError("simulate_recording: the episode's pedestrians differ from the expanded ones")
    c = ep.contacts
    return RealismRun(crowd=crowd, seed=seed, real=real, simulated=simulated_tracks(ep, real.present, peds.start),
                      spawn_delayed=ep.spawn_delayed, wall_time_s=wall,
                      ped_ped_contacts=int(np.count_nonzero((c.a >= 0) & (c.b >= 0))))


def walking_subset(real: Tracks) -> np.ndarray:
    """(N,) bool: real tracks whose median speed is below WALKING_SPEED_MAX."""
    med = np.array([np.median(s) if s.size else np.inf
                    for s in (compute_speeds(Tracks(real.position[i:i + 1], real.present[i:i + 1], real.dt))
                              for i in range(real.present.shape[0]))])
    return med < WALKING_SPEED_MAX


# ----------------------------------------------------------------------------------------------------------------
# The evaluation over recordings, models and seeds, and its report
# ----------------------------------------------------------------------------------------------------------------

REALISM_RECORDINGS = ("speedway_20240325-145445.csv", "speedway_20240323-134059.csv")
"""Default recordings: the dense one (the intersection's crowd) and the small one (slower walkers)."""

SUBSETS = ("all", "walking")
"""Agent subsets reported: every selected track, and those with a real median speed below WALKING_SPEED_MAX."""


@dataclass(frozen=True, eq=False)
class RecordingResult:
    """One recording: tracks (selected pieces), dropped (pieces shorter than min_frames), walking (walking-subset
    size); metrics[crowd][subset]; runs[crowd] (one per seed) for figures and diagnostics."""

    recording: str
    tracks: int
    dropped: int
    walking: int
    metrics: dict[str, dict[str, RealismMetrics]]
    runs: dict[str, list[RealismRun]]


def evaluate_realism(data_dir: str | os.PathLike[str], crowds: list[str], seeds: list[int], *,
                     recordings: tuple[str, ...] = REALISM_RECORDINGS, weights: str = "",
                     min_frames: int = 20, max_frames: int = MAX_REPLAY_FRAMES) -> list[RecordingResult]:
    """Simulate every recording with every crowd model and seed and measure realism per agent subset.

    data_dir: the directory holding the Speedway CSVs (e.g. ../shared/data/speedway); weights: the mairl crowd's
    weights JSON (empty: the default population). Seeds are pooled: ADE/FDE average over seeds, the distributions
    are concatenated (deterministic models give the same run for every seed).
    """
    out = []
    for rec in recordings:
        scenario = replay_tracks_scenario(data_dir, rec, min_frames=min_frames, weights=weights,
                                          max_frames=max_frames)
        peds = expand_pedestrians(scenario, np.random.default_rng(0), data_dir)
        if peds.count == 0:
            raise DataError(Path(data_dir) / rec, f"no pedestrian track piece of >= {min_frames} consecutive frames")
        metrics: dict[str, dict[str, RealismMetrics]] = {}
        runs: dict[str, list[RealismRun]] = {}
        walking = None
        for crowd in crowds:
            runs[crowd] = [simulate_recording(scenario, crowd, seed, data_dir) for seed in seeds]
            walking = walking_subset(runs[crowd][0].real)
            pairs = [(r.real, r.simulated) for r in runs[crowd]]
            metrics[crowd] = {"all": compute_realism(pairs),
                              "walking": compute_realism(pairs, [walking] * len(pairs))}
        out.append(RecordingResult(recording=rec, tracks=peds.count, dropped=peds.dropped_tracks,
                                   walking=int(np.count_nonzero(walking)) if walking is not None else 0,
                                   metrics=metrics, runs=runs))
    return out


def realism_to_dict(results: list[RecordingResult]) -> dict:
    """JSON-ready metrics (units in the key names), with per-model run diagnostics."""
    doc: dict = {}
    for r in results:
        models = {}
        for crowd, by_subset in r.metrics.items():
            runs = r.runs[crowd]
            models[crowd] = {
                **{sub: {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(m).items()}
                   for sub, m in by_subset.items()},
                "spawn_delayed": [run.spawn_delayed for run in runs],
                "ped_ped_contacts": [run.ped_ped_contacts for run in runs],
                "wall_time_s": [round(run.wall_time_s, 3) for run in runs],
            }
        doc[r.recording] = {"tracks": r.tracks, "dropped_short_pieces": r.dropped, "walking_tracks": r.walking,
                            "models": models}
    return doc


MEASURES = (("ade_m", "ADE [m]"), ("fde_m", "FDE [m]"), ("w1_speed_mps", "W1 speed [m/s]"),
            ("w1_nn_m", "W1 NN dist [m]"))


def realism_table(results: list[RecordingResult]) -> list[str]:
    """Markdown lines: one table per recording, rows = model x subset; then which of MAIRL and social force is
    closer to the real tracks on each measure (lower is closer)."""
    lines: list[str] = []
    for r in results:
        lines += [f"### {r.recording}: {r.tracks} tracks of >= min_frames frames ({r.walking} walking-speed), "
                  f"{r.dropped} shorter pieces left out", "",
                  "| model | agents | " + " | ".join(label for _, label in MEASURES)
                  + " | median speed sim / real [m/s] | median NN sim / real [m] | ped-ped contacts |",
                  "|---" * (len(MEASURES) + 5) + "|"]
        for sub in SUBSETS:
            for crowd, by_subset in r.metrics.items():
                m = by_subset[sub]
                contacts = "/".join(str(run.ped_ped_contacts) for run in r.runs[crowd]) if sub == "all" else ""
                lines.append(f"| {crowd} ({sub}) | {m.agents} | "
                             + " | ".join(f"{getattr(m, k):.3f}" for k, _ in MEASURES)
                             + f" | {m.sim_speed_median_mps:.2f} / {m.real_speed_median_mps:.2f} | "
                             f"{m.sim_nn_median_m:.2f} / {m.real_nn_median_m:.2f} | {contacts} |")
        if "mairl" in r.metrics and "social_force" in r.metrics:
            lines.append("")
            for sub in SUBSETS:
                a, b = r.metrics["mairl"][sub], r.metrics["social_force"][sub]
                closer = [label for k, label in MEASURES if getattr(a, k) < getattr(b, k)]
                farther = [label for k, label in MEASURES if getattr(a, k) >= getattr(b, k)]
                lines.append(f"- {sub}: MAIRL closer to real than social force on {len(closer)} of {len(MEASURES)} "
                             f"measures ({', '.join(closer) or 'none'}); not closer on "
                             f"{', '.join(farther) or 'none'}.")
        lines.append("")
    return lines


def save_realism_figure(results: list[RecordingResult], path: str | os.PathLike[str]) -> None:
    """Histograms of speed and nearest-neighbour distance, real (filled) vs each model (lines), one row per
    recording (all agents, every seed pooled)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 2, figsize=(11, 3.4 * len(results)), squeeze=False)
    for row, r in zip(axes, results, strict=True):
        for ax, (key, label, hi) in zip(row, (("speed", "speed [m/s]", 4.0), ("nn", "nearest-neighbour distance [m]",
                                                                               None)), strict=True):
            samples = {crowd: [realism_samples(run.real, run.simulated) for run in runs]
                       for crowd, runs in r.runs.items()}
            first = next(iter(samples.values()))[0]
            real = first[f"real_{key}"]
            top = hi if hi is not None else float(np.percentile(real, 98)) if real.size else 1.0
            bins = np.linspace(0.0, top, 41)
            ax.hist(real, bins=bins, density=True, color="0.8", label="real")
            for crowd, per_seed in samples.items():
                sim = np.concatenate([s[f"sim_{key}"] for s in per_seed])
                ax.hist(sim, bins=bins, density=True, histtype="step", linewidth=1.5, label=crowd)
            ax.set_xlabel(label)
            ax.set_ylabel("density")
            ax.set_title(r.recording, fontsize=9)
            ax.legend(fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


REALISM_NOTES = (
    "Protocol: every pedestrian-labelled track piece of >= min_frames consecutive frames becomes one simulated "
    "pedestrian (start and goal = its first and last points, spawn at its first frame, preferred speed = its median "
    "speed, radius 0.25 m) in an open world (no walls: the recording's buildings are not modelled); the other "
    "agents of the recording (short pieces, cyclists, cars) are absent. Simulated pedestrians spawn at rest (real "
    "pieces start in motion: the tracker fragments tracks), which costs every model a start-up lag, the more the "
    "slower it accelerates. A pedestrian may leave at its goal only after its real track's end. ADE/FDE: per agent "
    "over its real frames, then the mean over agents and seeds. W1: scipy.stats.wasserstein_distance between the "
    "pooled samples of speed (|p_{f+1} - p_f| / 0.1 s, the same finite difference for both) and of centre-to-centre "
    "nearest-neighbour distance among the simulated set vs the real set. 'walking' = tracks with a real median "
    f"speed below {WALKING_SPEED_MAX} m/s; in the dense recording most 'pedestrians' move at 2-2.5 m/s (scooters "
    "or runners are likely among them; see the data README), so the 'all' rows are not a crowd of walkers."
)


def write_realism_report(results: list[RecordingResult], out: str | os.PathLike[str], *, command: str,
                         meta: dict) -> list[Path]:
    """Write out/metrics.json, out/table.md and out/realism.png with mairl.report.write_report; returns the
    paths."""
    lines = ["# Crowd realism against real Speedway tracks", "", f"`{command}`", "",
             f"Weights of the mairl crowd: {meta.get('weights_source', '?')}. Seeds: {meta.get('seeds')}. "
             "Lower is closer to the real tracks on every measure.", "", *realism_table(results),
             "![speed and nearest-neighbour distance histograms](realism.png)", "", REALISM_NOTES, ""]
    paths = write_report(out, command=command, versions={"socnav": socnav_version, "mairl": mairl_version},
                         document={**meta, "notes": REALISM_NOTES, "recordings": realism_to_dict(results)},
                         table="\n".join(lines), indent=1, json_default=float,
                         figures={"realism.png": lambda path: save_realism_figure(results, path)})
    return [paths["metrics"], paths["table"], paths["realism"]]
