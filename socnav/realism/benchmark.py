"""The realism benchmark: every recording of a data set simulated by every crowd model and seed, measured against the
real tracks per agent subset, and its report (metrics.json + table.md + figure via mairl.report.write_report).

Data sets: `speedway` (both recordings of the intersection), `ethucy` (the test file(s) of each of the five
ETH/UCY scenes), `sgan` (any files in the standard format). Subsets: `all` tracks, and `walking` (real median speed
below WALKING_SPEED_MAX). The mairl crowd plays, on each data set, the weights file named for that data set (leave
one data set out: fitted without it), default the shipped file; metrics.json records which (path, md5, provenance).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mairl import __version__ as mairl_version
from mairl.data import DataError
from mairl.population import WeightPopulation, shipped_weights_path
from mairl.report import write_report
from socnav.realism.measures import (
    CONTACT_DISTANCE,
    HEADING_MIN_SPEED,
    LONE_RADIUS,
    MOTION_STEP,
    WALKING_SPEED_MAX,
    DistributionStats,
    RealismMetrics,
    compute_realism,
    lone_walkers,
    real_stats,
    realism_samples,
    track_endpoints,
    walking_subset,
)
from socnav.realism.recordings import (
    MAX_PEDESTRIANS,
    MAX_REPLAY_FRAMES,
    RealismRun,
    RealRecording,
    file_md5,
    load_sgan_recording,
    load_speedway_recording,
    realism_scenario,
    simulate_recording,
)
from socnav.version import __version__ as socnav_version

DATASETS = ("speedway", "ethucy", "sgan")
"""Data sets of `socnav realism --dataset`."""
REALISM_RECORDINGS = ("speedway_20240325-145445.csv", "speedway_20240323-134059.csv")
"""Speedway recordings: the dense one (the intersection's crowd) and the small one (slower walkers)."""
ETHUCY_SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
"""ETH/UCY scenes; each one's test files are `<data-dir>/<scene>/test/*.txt` (univ: students001 and 003)."""
SUBSETS = ("all", "walking")
"""Agent subsets reported: every selected track, and those with a real median speed below WALKING_SPEED_MAX."""
DEFAULT_CROWDS = ("mairl", "social_force", "orca", "straight_line")
"""Crowd models compared by default (straight_line: the non-reactive constant-speed walker)."""
MAX_SEEDS = 50
"""Cap on the seeds of one realism run."""
MEASURES = (("ade_m", "ADE [m]"), ("fde_m", "FDE [m]"), ("w1_speed_mps", "W1 speed [m/s]"),
            ("w1_nn_m", "W1 NN [m]"), ("w1_accel_mps2", "W1 accel [m/s^2]"), ("w1_turn_rate_dps", "W1 turn [deg/s]"))
"""The six closeness measures (lower is closer to the real tracks)."""
TARGET_BASELINES = ("social_force", "orca")
"""Issue 14's target: MAIRL closer than all of these on the same measure, on at least TARGET_WINS of the MEASURES,
on every recording."""
TARGET_WINS = 5


# ----------------------------------------------------------------------------------------------------------------
# Data sets
# ----------------------------------------------------------------------------------------------------------------


def dataset_files(dataset: str, data_dir: str | os.PathLike[str] | None = None,
                  tracks: list[str] | None = None, recordings: list[str] | None = None) -> list[tuple[str, Path]]:
    """(name, path) of each recording of a data set. speedway: `recordings` (CSV names in data_dir, default both);
    ethucy: `recordings` (scene names, default all five), each scene's test files, named scene/file; sgan: the
    `tracks` files, named by file name. FileNotFoundError / ValueError naming what is missing."""
    if dataset == "speedway":
        names = list(recordings or REALISM_RECORDINGS)
        out = [(n, Path(data_dir) / n) for n in names]
    elif dataset == "ethucy":
        out = []
        for scene in recordings or ETHUCY_SCENES:
            if scene not in ETHUCY_SCENES:
                raise ValueError(f"unknown ETH/UCY scene '{scene}' (choose from {', '.join(ETHUCY_SCENES)})")
            found = sorted((Path(data_dir) / scene / "test").glob("*.txt"))
            if not found:
                raise FileNotFoundError(f"no test files: {Path(data_dir) / scene / 'test' / '*.txt'}")
            out += [(f"{scene}/{f.name}", f) for f in found]
    elif dataset == "sgan":
        out = [(Path(t).name, Path(t)) for t in tracks or []]
        names = [n for n, _ in out]
        for i, n in enumerate(names):
            if n in names[:i]:
                raise ValueError(f"two track files are named '{n}' (names label the recordings)")
    else:
        raise ValueError(f"unknown data set '{dataset}' (choose from {', '.join(DATASETS)})")
    for _, p in out:
        if not p.is_file():
            raise FileNotFoundError(f"no such file: {p}")
    return out


def load_dataset(dataset: str, files: list[tuple[str, Path]], *, min_frames: int | None = None,
                 max_frames: int = MAX_REPLAY_FRAMES, max_pedestrians: int = MAX_PEDESTRIANS) -> list[RealRecording]:
    """Read every file of `dataset_files` with its format's reader (DataError naming the file)."""
    out = []
    for name, path in files:
        if dataset == "speedway":
            out.append(load_speedway_recording(path, name=name, min_frames=min_frames, max_frames=max_frames,
                                               max_pedestrians=max_pedestrians))
        else:
            out.append(load_sgan_recording(path, name=name, dataset=dataset, min_frames=min_frames,
                                           max_frames=max_frames, max_pedestrians=max_pedestrians))
    return out


# ----------------------------------------------------------------------------------------------------------------
# Weights of the mairl crowd, per data set
# ----------------------------------------------------------------------------------------------------------------


def parse_weights_spec(text: str) -> dict[str, str]:
    """`DATASET=PATH[,DATASET=PATH]` -> {data set: path}; a single bare PATH applies to every data set ("*"); ""
    -> {} (the shipped file). ValueError naming the bad entry."""
    out: dict[str, str] = {}
    entries = [e.strip() for e in text.split(",")] if text.strip() else []
    if len(entries) == 1 and "=" not in entries[0]:
        return {"*": entries[0]}
    for e in entries:
        key, sep, path = e.partition("=")
        key, path = key.strip(), path.strip()
        if not sep or not key or not path:
            raise ValueError(f"expected DATASET=PATH entries separated by commas, got '{e}'")
        if key not in DATASETS:
            raise ValueError(f"unknown data set '{key}' in '{e}' (choose from {', '.join(DATASETS)})")
        if key in out:
            raise ValueError(f"data set '{key}' is given twice")
        out[key] = path
    return out


@dataclass(frozen=True)
class WeightsChoice:
    """The weights file the mairl crowd plays on a data set: path (as given, or the shipped file relative to the
    repository), file (where it is read), md5 of its bytes, provenance (the population's)."""

    path: str
    file: str
    md5: str
    provenance: dict | None

    def as_dict(self) -> dict:
        return {"path": self.path, "md5": self.md5, "provenance": self.provenance}


def choose_weights(spec: dict[str, str], dataset: str) -> WeightsChoice:
    """The weights for `dataset` from a parsed spec (its entry, else "*", else the shipped file). ValueError naming
    the file when it is missing or not a weight population."""
    path = spec.get(dataset, spec.get("*", ""))
    if path:
        file = Path(path)
        shown = path
    else:
        file = shipped_weights_path()
        shown = f"mairl/weights/{file.name} (shipped)"
    if not file.is_file():
        raise ValueError(f"no such weights file for data set '{dataset}': '{file}'")
    population = WeightPopulation.load(file)  # ValueError naming the file
    return WeightsChoice(path=shown, file=str(file), md5=file_md5(file), provenance=population.provenance)


# ----------------------------------------------------------------------------------------------------------------
# The evaluation
# ----------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class RecordingResult:
    """One recording: rec (its tracks), walking (N,) and lone (N,) masks of the real tracks, metrics[crowd][subset],
    real[subset] (the real tracks' own values), runs[crowd] (one per seed), weights (what the mairl crowd played)."""

    rec: RealRecording
    walking: np.ndarray
    lone: np.ndarray
    metrics: dict[str, dict[str, RealismMetrics]]
    real: dict[str, DistributionStats]
    runs: dict[str, list[RealismRun]]
    weights: WeightsChoice | None


def evaluate_realism(recordings: list[RealRecording], crowds: list[str], seeds: list[int], *,
                     weights: WeightsChoice | None = None, progress: bool = False) -> list[RecordingResult]:
    """Simulate every recording with every crowd model and seed and measure realism per agent subset.

    weights: the mairl crowd's weights file (None: the shipped file). Seeds are pooled: ADE/FDE and rates average
    over seeds, the distributions are concatenated (deterministic models give the same run for every seed).
    progress: a tqdm bar over the episodes on stderr.
    """
    from tqdm import tqdm

    out = []
    with tqdm(total=len(recordings) * len(crowds) * len(seeds), desc="realism", unit="ep",
              disable=not progress) as bar:
        for rec in recordings:
            scenario = realism_scenario(rec, weights=weights.file if weights else "")
            walking, lone = walking_subset(rec.tracks), lone_walkers(rec.tracks)
            ends = track_endpoints(rec.tracks)
            metrics: dict[str, dict[str, RealismMetrics]] = {}
            runs: dict[str, list[RealismRun]] = {}
            for crowd in crowds:
                runs[crowd] = []
                for seed in seeds:
                    bar.set_postfix_str(f"{rec.name} {crowd} seed {seed}")
                    runs[crowd].append(simulate_recording(rec, scenario, crowd, seed))
                    bar.update(1)
                pairs = [(rec.tracks, r.simulated) for r in runs[crowd]]
                lones = [lone] * len(pairs)
                metrics[crowd] = {"all": compute_realism(pairs, lone=lones, endpoints=ends),
                                  "walking": compute_realism(pairs, [walking] * len(pairs), lones, ends)}
            all_agents = np.ones(rec.count, dtype=bool)
            real = {"all": real_stats(rec.tracks, all_agents, lone), "walking": real_stats(rec.tracks, walking, lone)}
            out.append(RecordingResult(rec=rec, walking=walking, lone=lone, metrics=metrics, real=real, runs=runs,
                                       weights=weights if "mairl" in crowds else None))
    return out


# ----------------------------------------------------------------------------------------------------------------
# Report
# ----------------------------------------------------------------------------------------------------------------


def _plain(m: RealismMetrics | DistributionStats) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(m).items()}


def realism_to_dict(results: list[RecordingResult]) -> dict:
    """JSON-ready metrics per recording (units in the key names): models[crowd][subset], models.real[subset], run
    diagnostics per model, and the mairl crowd's weights file."""
    doc: dict = {}
    for r in results:
        models: dict = {}
        for crowd, by_subset in r.metrics.items():
            runs = r.runs[crowd]
            models[crowd] = {**{sub: _plain(m) for sub, m in by_subset.items()},
                             "seeds": [run.seed for run in runs],
                             "spawn_delayed": [run.spawn_delayed for run in runs],
                             "ped_ped_contacts": [run.ped_ped_contacts for run in runs],
                             "wall_time_s": [round(run.wall_time_s, 3) for run in runs]}
        models["real"] = {sub: _plain(s) for sub, s in r.real.items()}
        doc[r.rec.name] = {"dataset": r.rec.dataset, "tracks": r.rec.count, "dropped_short_pieces": r.rec.dropped,
                           "min_frames": r.rec.min_frames, "frame_dt_s": r.rec.frame_dt,
                           "frames": int(r.rec.tracks.present.shape[1]),
                           "walking_tracks": int(np.count_nonzero(r.walking)),
                           "lone_walkers": int(np.count_nonzero(r.lone)),
                           "mairl_weights": r.weights.as_dict() if r.weights else None, "models": models}
    return doc


def _fmt(x: float, digits: int = 3) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def closer_measures(a: RealismMetrics, b: RealismMetrics) -> list[str]:
    """Labels of the MEASURES on which `a` is closer to the real tracks than `b` (strictly lower)."""
    return [label for k, label in MEASURES
            if math.isfinite(getattr(a, k)) and math.isfinite(getattr(b, k)) and getattr(a, k) < getattr(b, k)]


def closer_than_all(result: RecordingResult, subset: str, baselines: Sequence[str]) -> list[str]:
    """The measures (labels) on which MAIRL is closer to the real tracks than every one of `baselines`."""
    sets = [set(closer_measures(result.metrics["mairl"][subset], result.metrics[b][subset])) for b in baselines]
    return [label for _, label in MEASURES if all(label in s for s in sets)]


def summary_lines(results: list[RecordingResult], dataset: str) -> list[str]:
    """Per subset and baseline: on how many recordings MAIRL is closer, per measure (the data set's summary)."""
    if not results or "mairl" not in results[0].metrics:
        return [f"- {dataset}: no mairl rows, no comparison."]
    baselines = [c for c in results[0].metrics if c != "mairl"]
    n = len(results)
    lines = []
    for sub in SUBSETS:
        for b in baselines:
            wins = {label: sum(label in closer_measures(r.metrics["mairl"][sub], r.metrics[b][sub]) for r in results)
                    for _, label in MEASURES}
            every = [label for label, w in wins.items() if w == n]
            counts = ", ".join(f"{label} {w}/{n}" for label, w in wins.items())
            lines.append(f"- {dataset} ({sub}): MAIRL closer than {b} on every recording on "
                         f"{', '.join(every) or 'no measure'} ({counts}).")
        target = [b for b in TARGET_BASELINES if b in baselines]
        if target:
            met = [r.rec.name for r in results if len(closer_than_all(r, sub, target)) >= TARGET_WINS]
            lines.append(f"- {dataset} ({sub}): issue 14's target (closer than {' and '.join(target)} on the same "
                         f"measure, on at least {TARGET_WINS} of the {len(MEASURES)} measures) met on {len(met)} of "
                         f"{n} recordings" + (f" ({', '.join(met)})." if met else "."))
    return lines


def realism_table(results: list[RecordingResult]) -> list[str]:
    """Markdown lines: one table per recording (rows = model x subset, then the real tracks' own values), then per
    subset on which measures MAIRL is closer than each baseline."""
    lines: list[str] = []
    for r in results:
        rec = r.rec
        lines += [f"### {rec.name}: {rec.count} tracks of >= {rec.min_frames} frames ({np.count_nonzero(r.walking)} "
                  f"walking-speed, {np.count_nonzero(r.lone)} lone walkers), {rec.dropped} shorter pieces left out; "
                  f"frames of {rec.frame_dt:g} s", "",
                  "| model (subset) | agents | " + " | ".join(label for _, label in MEASURES)
                  + " | contact rate | lateral dev [m] | median speed [m/s] | median NN [m] | ped-ped contacts |",
                  "|---" * (len(MEASURES) + 7) + "|"]
        for sub in SUBSETS:
            for crowd, by_subset in r.metrics.items():
                m = by_subset[sub]
                contacts = "/".join(str(run.ped_ped_contacts) for run in r.runs[crowd]) if sub == "all" else ""
                lines.append(f"| {crowd} ({sub}) | {m.agents} | " + " | ".join(_fmt(getattr(m, k)) for k, _ in MEASURES)
                             + f" | {_fmt(m.contact_rate, 4)} | {_fmt(m.lateral_dev_m, 2)} | "
                             f"{_fmt(m.sim_speed_median_mps, 2)} | {_fmt(m.sim_nn_median_m, 2)} | {contacts} |")
            s = r.real[sub]
            lines.append(f"| **real** ({sub}) | {s.agents} | " + " | ".join("" for _ in MEASURES)
                         + f" | {_fmt(s.contact_rate, 4)} | {_fmt(s.lateral_dev_m, 2)} | {_fmt(s.speed_median_mps, 2)}"
                         f" | {_fmt(s.nn_median_m, 2)} | |")
        if "mairl" in r.metrics:
            lines.append("")
            for sub in SUBSETS:
                parts = []
                for b in (c for c in r.metrics if c != "mairl"):
                    closer = closer_measures(r.metrics["mairl"][sub], r.metrics[b][sub])
                    parts.append(f"{b} on {len(closer)} of {len(MEASURES)} ({', '.join(closer) or 'none'})")
                real_c = r.real[sub].contact_rate
                ratio = r.metrics["mairl"][sub].contact_rate / real_c if real_c and math.isfinite(real_c) else math.nan
                lines.append(f"- {sub}: MAIRL closer to real than " + "; ".join(parts)
                             + f". MAIRL contact rate / real: {_fmt(ratio, 2)}.")
        lines.append("")
    return lines


def save_realism_figure(results: list[RecordingResult], path: str | os.PathLike[str]) -> None:
    """Histograms of speed, NN distance, acceleration and turn rate: real (filled) vs each model (lines), one row per
    recording (all agents, every seed pooled)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = (("speed", "speed [m/s]", 4.0), ("nn", "nearest-neighbour distance [m]", None),
            ("accel", "acceleration [m/s^2]", None), ("turn_rate", "turn rate [deg/s]", None))
    fig, axes = plt.subplots(len(results), len(cols), figsize=(18, 3.2 * len(results)), squeeze=False)
    for row, r in zip(axes, results, strict=True):
        samples = {crowd: [realism_samples(r.rec.tracks, run.simulated) for run in runs]
                   for crowd, runs in r.runs.items()}
        first = next(iter(samples.values()))[0]
        for ax, (key, label, hi) in zip(row, cols, strict=True):
            real = first[f"real_{key}"]
            top = hi if hi is not None else float(np.percentile(real, 98)) if real.size else 1.0
            bins = np.linspace(0.0, max(top, 1e-6), 41)
            if real.size:
                ax.hist(real, bins=bins, density=True, color="0.8", label="real")
            for crowd, per_seed in samples.items():
                sim = np.concatenate([s[f"sim_{key}"] for s in per_seed])
                if sim.size:  # else an empty density is 0 / 0
                    ax.hist(sim, bins=bins, density=True, histtype="step", linewidth=1.4, label=crowd)
            ax.set_xlabel(label)
            ax.set_ylabel("density")
            ax.set_title(r.rec.name, fontsize=9)
        row[0].legend(fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


REALISM_NOTES = (
    "Protocol: every pedestrian track piece of >= min_frames consecutive frames becomes one simulated pedestrian: "
    "it spawns at its real first position, time and velocity (the first frame difference), walks to its real last "
    "point at its preferred speed (the median speed of its track), radius 0.25 m, and may leave there only after its "
    "real track's end; open world (no walls: the recordings' buildings are not modelled); other agents of the "
    "recording (short pieces, cyclists, cars) are absent; the robot is parked far away, invisible. The crowd runs at "
    "dt 0.1 s; both sets are measured on the recording's frame clock. ADE/FDE: per agent over its real frames, then "
    "the mean over agents and seeds. W1: scipy.stats.wasserstein_distance between pooled samples, each computed the "
    "same way on both sets: speed |p_{f+1} - p_f| / dt over one frame; acceleration |p_{f+2L} - 2 p_{f+L} + p_f| "
    f"/ (L dt)^2 and turn rate |heading change| / (L dt) over steps of L dt = {MOTION_STEP} s (at 0.1 s tracker "
    f"jitter dominates both), the turn rate over pairs of steps both at least {HEADING_MIN_SPEED} m/s; "
    f"centre-to-centre nearest-neighbour distance. contact rate: share of present pedestrian-frames whose nearest "
    f"neighbour is closer than {CONTACT_DISTANCE} m. lateral dev: lone walkers (no other agent within "
    f"{LONE_RADIUS} m at any of their real frames): mean distance from the segment start -> goal over present "
    "frames, mean over lone walkers. "
    f"'walking' = tracks with a real median speed below {WALKING_SPEED_MAX} m/s (in the dense Speedway recording "
    "most 'pedestrians' move at 2-2.5 m/s: scooters or runners are likely among them, see the data README). Lower "
    "is closer on the six W1/ADE/FDE measures; contact rate and lateral dev are compared with the real row."
)


def write_realism_report(results: list[RecordingResult], out: str | os.PathLike[str], *, command: str,
                         meta: dict) -> list[Path]:
    """Write out/metrics.json, out/table.md and out/realism.png with mairl.report.write_report; returns the
    paths."""
    dataset = meta.get("dataset", "?")
    w = meta.get("weights")
    lines = [f"# Crowd realism against real tracks: {dataset}", "", f"`{command}`", "",
             f"Weights of the mairl crowd: {w['path'] if w else 'n/a'} (md5 {w['md5'] if w else 'n/a'}). "
             f"Seeds: {meta.get('seeds')}. Lower is closer to the real tracks on the six measures.", "",
             "Summary (per subset and baseline):", "", *summary_lines(results, dataset), "",
             *realism_table(results), "![speed, NN distance, acceleration and turn-rate histograms](realism.png)",
             "", REALISM_NOTES, ""]
    paths = write_report(out, command=command, versions={"socnav": socnav_version, "mairl": mairl_version},
                         document={**meta, "notes": REALISM_NOTES, "summary": summary_lines(results, dataset),
                                   "recordings": realism_to_dict(results)},
                         table="\n".join(lines), indent=1, json_default=float,
                         figures={"realism.png": lambda path: save_realism_figure(results, path)})
    return [paths["metrics"], paths["table"], paths["realism"]]


def read_metrics(path: str | os.PathLike[str]) -> dict:
    """A realism metrics.json (for tests and later comparisons)."""
    return json.loads(Path(path).read_text())


__all__ = ["DATASETS", "DEFAULT_CROWDS", "ETHUCY_SCENES", "MAX_SEEDS", "MEASURES", "REALISM_NOTES",
           "REALISM_RECORDINGS", "SUBSETS", "DataError", "RecordingResult", "WeightsChoice", "choose_weights",
           "closer_measures", "dataset_files", "evaluate_realism", "load_dataset", "parse_weights_spec",
           "read_metrics", "realism_table", "realism_to_dict", "save_realism_figure", "summary_lines",
           "write_realism_report"]
