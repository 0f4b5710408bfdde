"""Realism measures: pure functions of two `Tracks` (real and simulated) on the same frame clock.

- ADE / FDE [m]: per agent, the mean (final) distance between simulated and real positions over the real track's
  frames; then the mean over agents (each agent weighs equally).
- Distributions, compared by the Wasserstein-1 distance (scipy.stats.wasserstein_distance), each sample computed
  the same way on both sets, over frames where the agent is present:
  speed |p_{f+1} - p_f| / dt [m/s]; acceleration |p_{f+2L} - 2 p_{f+L} + p_f| / (L dt)^2 [m/s^2] and turn rate
  |angle between p_{f+L} - p_f and p_{f+2L} - p_{f+L}| / (L dt) [deg/s] over steps of L dt = MOTION_STEP, the turn
  rate only where both steps are at least HEADING_MIN_SPEED (a standing agent has no heading); nearest-neighbour
  (NN) distance centre to centre [m], among the agents of the set present at that frame.
- contact_rate: the share of an agent subset's present pedestrian-frames whose nearest neighbour is closer than
  CONTACT_DISTANCE (two 0.25 m radii, centre to centre); frames where the agent is alone count as no contact.
- lateral_dev_m: for lone walkers (agents with no other agent within LONE_RADIUS at any of their real frames), the
  mean over present frames of the distance from the segment start -> goal (the real first and last points), then
  the mean over lone walkers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import wasserstein_distance

from socnav.geometry import point_segment_distance

WALKING_SPEED_MAX = 2.0
"""Real tracks with a median speed below this [m/s] form the 'walking' subset (the dense Speedway recording's
pedestrian label includes many agents at 2-2.5 m/s, likely scooters or runners; see the data README)."""
HEADING_MIN_SPEED = 0.5
"""Both steps of a turn-rate sample must be at least this fast [m/s]: below it a track's heading is mostly tracker
jitter (a walker's normal speed is 1-1.5 m/s)."""
CONTACT_DISTANCE = 0.5
"""Centres closer than this [m] are a contact (two simulated radii of 0.25 m)."""
MOTION_STEP = 0.4
"""Time step [s] of the acceleration and turn-rate samples (every 4th frame at 10 Hz, every frame of ETH/UCY): at
0.1 s the second difference of a tracked position amplifies tracker jitter 16-fold (the small Speedway
recording's walkers: median 1.96 m/s^2 and 46 deg/s at 0.1 s), and one time scale makes data sets comparable."""
LONE_RADIUS = 3.0
"""A lone walker has no other agent within this distance [m] at any of its real frames (beyond the social zone)."""


@dataclass(frozen=True, eq=False)
class Tracks:
    """Positions of N agents at F frames of a shared clock: position (N, F, 2) [m] at times f dt [s], present
    (N, F) bool (rows of absent frames are ignored by the distributions), dt [s]."""

    position: np.ndarray
    present: np.ndarray
    dt: float


def _mask(tracks: Tracks, agents: np.ndarray | None) -> np.ndarray:
    return np.ones(tracks.present.shape[0], dtype=bool) if agents is None else np.asarray(agents, dtype=bool)


def compute_speeds(tracks: Tracks, agents: np.ndarray | None = None) -> np.ndarray:
    """Speeds (K,) [m/s] |p_{f+1} - p_f| / dt over consecutive frames where the agent is present at both;
    agents: optional (N,) bool mask of the agents to include."""
    both = tracks.present[:, 1:] & tracks.present[:, :-1] & _mask(tracks, agents)[:, None]  # (N, F-1)
    step = np.linalg.norm(np.diff(tracks.position, axis=1), axis=-1)  # (N, F-1)
    return step[both] / tracks.dt


def motion_lag(dt: float, lag: int | None = None) -> int:
    """Frames per step of the acceleration and turn-rate samples: `lag`, else MOTION_STEP / dt (at least 1)."""
    return max(1, int(round(MOTION_STEP / dt))) if lag is None else int(lag)


def _three_points(tracks: Tracks, agents: np.ndarray | None, lag: int):
    """Points p_f, p_{f+L}, p_{f+2L} (N, F-2L, 2) and the mask (N, F-2L) where all three are present."""
    p, ok, n2 = tracks.position, tracks.present, 2 * lag
    frames = p.shape[1]
    if frames <= n2:
        empty = np.zeros((p.shape[0], 0, 2))
        return empty, empty, empty, np.zeros((p.shape[0], 0), dtype=bool)
    keep = ok[:, n2:] & ok[:, lag:frames - lag] & ok[:, :frames - n2] & _mask(tracks, agents)[:, None]
    return p[:, :frames - n2], p[:, lag:frames - lag], p[:, n2:], keep


def compute_accelerations(tracks: Tracks, agents: np.ndarray | None = None, lag: int | None = None) -> np.ndarray:
    """Acceleration magnitudes (K,) [m/s^2] |p_{f+2L} - 2 p_{f+L} + p_f| / (L dt)^2 where the three frames are
    present, L = motion_lag(dt, lag) (steps of MOTION_STEP)."""
    lag = motion_lag(tracks.dt, lag)
    p0, p1, p2, keep = _three_points(tracks, agents, lag)
    return np.linalg.norm(p2 - 2.0 * p1 + p0, axis=-1)[keep] / (lag * tracks.dt) ** 2


def compute_turn_rates(tracks: Tracks, agents: np.ndarray | None = None, min_speed: float = HEADING_MIN_SPEED,
                       lag: int | None = None) -> np.ndarray:
    """Heading change rates (K,) [deg/s]: |the angle from step p_{f+L} - p_f to step p_{f+2L} - p_{f+L}| / (L dt),
    where the three frames are present and both steps are at least `min_speed` [m/s], L = motion_lag(dt, lag)."""
    lag = motion_lag(tracks.dt, lag)
    p0, p1, p2, keep = _three_points(tracks, agents, lag)
    a, b = p1 - p0, p2 - p1  # (N, F-2L, 2)
    fast = min_speed * lag * tracks.dt
    keep = keep & (np.linalg.norm(a, axis=-1) >= fast) & (np.linalg.norm(b, axis=-1) >= fast)
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = np.sum(a * b, axis=-1)
    return np.degrees(np.abs(np.arctan2(cross, dot)))[keep] / (lag * tracks.dt)


def nearest_neighbour_table(tracks: Tracks) -> np.ndarray:
    """Centre distance (N, F) [m] from each present agent to the nearest other present agent at each frame (inf
    where the agent is absent or alone)."""
    n, frames = tracks.present.shape
    out = np.full((n, frames), np.inf)
    for f in range(frames):
        idx = np.flatnonzero(tracks.present[:, f])
        if idx.size < 2:
            continue
        p = tracks.position[idx, f]  # (P, 2)
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)  # (P, P)
        np.fill_diagonal(d, np.inf)
        out[idx, f] = d.min(axis=1)
    return out


def compute_nearest_neighbour_distances(tracks: Tracks, agents: np.ndarray | None = None,
                                        table: np.ndarray | None = None) -> np.ndarray:
    """Centre distances (K,) [m] from each present agent (of the `agents` mask, default all) to the nearest other
    present agent of the whole set, per frame; frames with a single present agent give nothing. table: the
    set's `nearest_neighbour_table` if already computed."""
    nn = nearest_neighbour_table(tracks) if table is None else table
    return nn[np.isfinite(nn) & _mask(tracks, agents)[:, None]]


def compute_contact_rate(tracks: Tracks, agents: np.ndarray | None = None, table: np.ndarray | None = None,
                         distance: float = CONTACT_DISTANCE) -> float:
    """Share of the `agents`' present pedestrian-frames whose nearest neighbour is closer than `distance` [m]
    (NaN without any present frame)."""
    nn = nearest_neighbour_table(tracks) if table is None else table
    frames = tracks.present & _mask(tracks, agents)[:, None]  # (N, F)
    total = int(np.count_nonzero(frames))
    return float(np.count_nonzero(frames & (nn < distance)) / total) if total else math.nan


def lone_walkers(tracks: Tracks, table: np.ndarray | None = None, radius: float = LONE_RADIUS) -> np.ndarray:
    """(N,) bool: agents present at >= 2 frames with no other agent within `radius` [m] at any of them."""
    nn = nearest_neighbour_table(tracks) if table is None else table
    near = np.any(tracks.present & (nn < radius), axis=1)
    return (tracks.present.sum(axis=1) >= 2) & ~near


def compute_lateral_deviations(tracks: Tracks, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Per agent (N,) [m]: the mean over its present frames of the distance from the segment start -> goal
    (start, goal (N, 2) [m]); NaN for an agent never present."""
    n, frames = tracks.present.shape
    seg = np.stack([start, goal], axis=1)  # (N, 2, 2)
    out = np.full(n, np.nan)
    for i in np.flatnonzero(tracks.present.any(axis=1)):
        d, _ = point_segment_distance(tracks.position[i, tracks.present[i]], seg[i:i + 1])  # (P, 1)
        out[i] = float(d.mean())
    return out


def compute_displacement_errors(real: Tracks, simulated_position: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-agent ADE and FDE (N,) [m] of simulated positions (N, F, 2) against the real tracks over each real
    track's present frames (NaN for an agent with none)."""
    err = np.linalg.norm(simulated_position - real.position, axis=-1)  # (N, F)
    count = real.present.sum(axis=1)
    ade = np.where(count > 0, np.sum(np.where(real.present, err, 0.0), axis=1) / np.maximum(count, 1), np.nan)
    last = real.present.shape[1] - 1 - np.argmax(real.present[:, ::-1], axis=1)  # (N,)
    fde = np.where(count > 0, err[np.arange(err.shape[0]), last], np.nan)
    return ade, fde


def walking_subset(real: Tracks) -> np.ndarray:
    """(N,) bool: real tracks whose median speed is below WALKING_SPEED_MAX."""
    med = np.array([np.median(s) if s.size else np.inf
                    for s in (compute_speeds(Tracks(real.position[i:i + 1], real.present[i:i + 1], real.dt))
                              for i in range(real.present.shape[0]))])
    return med < WALKING_SPEED_MAX


# ----------------------------------------------------------------------------------------------------------------
# One set's distributions, and the comparison of simulated with real sets
# ----------------------------------------------------------------------------------------------------------------

DISTRIBUTIONS = ("speed", "nn", "accel", "turn_rate")
"""The sampled distributions, in table order."""


@dataclass(frozen=True, eq=False)
class TrackSamples:
    """The distributions of one track set for an agent subset: speed [m/s], nn [m], accel [m/s^2], turn_rate
    [deg/s] samples (K,); contact_rate; lateral (L,) [m] per lone walker of the subset."""

    speed: np.ndarray
    nn: np.ndarray
    accel: np.ndarray
    turn_rate: np.ndarray
    contact_rate: float
    lateral: np.ndarray


def track_samples(tracks: Tracks, agents: np.ndarray, lone: np.ndarray, start: np.ndarray,
                  goal: np.ndarray) -> TrackSamples:
    """Samples of `tracks` for the agent mask `agents` (N,); `lone` (N,) the lone walkers (chosen on the real
    tracks, so both sets measure the same agents); start, goal (N, 2) [m] their straight lines."""
    table = nearest_neighbour_table(tracks)
    lat = compute_lateral_deviations(tracks, start, goal)
    sel = agents & lone
    return TrackSamples(speed=compute_speeds(tracks, agents), nn=compute_nearest_neighbour_distances(tracks, agents,
                                                                                                    table),
                        accel=compute_accelerations(tracks, agents), turn_rate=compute_turn_rates(tracks, agents),
                        contact_rate=compute_contact_rate(tracks, agents, table),
                        lateral=lat[sel & np.isfinite(lat)])


def _median(a: np.ndarray) -> float:
    return float(np.median(a)) if a.size else math.nan


def _mean(a: np.ndarray) -> float:
    return float(np.mean(a)) if a.size else math.nan


def _w1(a: np.ndarray, b: np.ndarray) -> float:
    return float(wasserstein_distance(a, b)) if a.size and b.size else math.nan


@dataclass(frozen=True)
class DistributionStats:
    """One track set's own values for an agent subset (real tracks: models.real[subset]): agents, lone_walkers,
    the medians of speed [m/s], NN distance [m], acceleration [m/s^2] and turn rate [deg/s], contact_rate,
    lateral_dev_m [m] (mean over lone walkers), samples {distribution: count}."""

    agents: int
    lone_walkers: int
    speed_median_mps: float
    nn_median_m: float
    accel_median_mps2: float
    turn_rate_median_dps: float
    contact_rate: float
    lateral_dev_m: float
    samples: dict[str, int] = field(default_factory=dict)


def distribution_stats(samples: list[TrackSamples], agents: int) -> DistributionStats:
    """Pooled over `samples` (e.g. several seeds); contact rate averaged over them."""
    cat = {k: np.concatenate([getattr(s, k) for s in samples]) for k in (*DISTRIBUTIONS, "lateral")}
    return DistributionStats(
        agents=agents, lone_walkers=int(samples[0].lateral.size) if samples else 0,
        speed_median_mps=_median(cat["speed"]), nn_median_m=_median(cat["nn"]),
        accel_median_mps2=_median(cat["accel"]), turn_rate_median_dps=_median(cat["turn_rate"]),
        contact_rate=_mean(np.array([s.contact_rate for s in samples if math.isfinite(s.contact_rate)])),
        lateral_dev_m=_mean(cat["lateral"]), samples={k: int(cat[k].size) for k in DISTRIBUTIONS})


@dataclass(frozen=True)
class RealismMetrics:
    """Realism of simulated track sets against the real one for an agent subset (see the module docstring).

    agents: number of agents compared; ade_m, fde_m [m]; w1_speed_mps [m/s]; w1_nn_m [m]; w1_accel_mps2 [m/s^2];
    w1_turn_rate_dps [deg/s]; contact_rate and lateral_dev_m [m] of the simulated set (the real set's are in
    DistributionStats); medians of both sets for context; samples: counts of (simulated, real) samples.
    """

    agents: int
    ade_m: float
    fde_m: float
    w1_speed_mps: float
    w1_nn_m: float
    w1_accel_mps2: float = math.nan
    w1_turn_rate_dps: float = math.nan
    contact_rate: float = math.nan
    lateral_dev_m: float = math.nan
    sim_speed_median_mps: float = math.nan
    real_speed_median_mps: float = math.nan
    sim_nn_median_m: float = math.nan
    real_nn_median_m: float = math.nan
    sim_accel_median_mps2: float = math.nan
    real_accel_median_mps2: float = math.nan
    sim_turn_rate_median_dps: float = math.nan
    real_turn_rate_median_dps: float = math.nan
    speed_samples: tuple[int, int] = (0, 0)
    nn_samples: tuple[int, int] = (0, 0)
    accel_samples: tuple[int, int] = (0, 0)
    turn_rate_samples: tuple[int, int] = (0, 0)


def compute_realism(pairs: list[tuple[Tracks, Tracks]], agents: list[np.ndarray] | None = None,
                    lone: list[np.ndarray] | None = None, endpoints: tuple[np.ndarray, np.ndarray] | None = None,
                    ) -> RealismMetrics:
    """All measures of simulated against real track sets, pooled over `pairs` of (real, simulated) — e.g. several
    seeds of one model; each pair has the same agents, frames and dt, and NN distances are taken within a pair.

    simulated.position must hold a position at every frame of each real track (e.g. held while waiting to spawn or
    after leaving); simulated.present says where it counts in the distributions. agents: optional per-pair (N,)
    bool subsets (distances to neighbours still use everyone present). lone: per-pair (N,) lone walkers (default:
    `lone_walkers` of the real set); endpoints: (start, goal) (N, 2) of the straight lines (default: each real
    track's first and last present points).
    """
    ade, fde, sim, real = [], [], [], []
    for k, (r, s) in enumerate(pairs):
        if r.position.shape != s.position.shape or not math.isclose(r.dt, s.dt):
            raise ValueError(f"compute_realism: real {r.position.shape} at dt {r.dt} and simulated "
                             f"{s.position.shape} at dt {s.dt} must match")
        mask = (_mask(r, None if agents is None else agents[k])) & r.present.any(axis=1)
        start, goal = endpoints if endpoints is not None else track_endpoints(r)
        lw = lone_walkers(r) if lone is None else lone[k]
        a, f = compute_displacement_errors(r, s.position)
        ade.append(a[mask])
        fde.append(f[mask])
        sim.append(track_samples(s, mask, lw, start, goal))
        real.append(track_samples(r, mask, lw, start, goal))
    ade_all, fde_all = np.concatenate(ade), np.concatenate(fde)
    cat_s = {k: np.concatenate([getattr(x, k) for x in sim]) for k in DISTRIBUTIONS}
    cat_r = {k: np.concatenate([getattr(x, k) for x in real]) for k in DISTRIBUTIONS}
    ss = distribution_stats(sim, 0)
    return RealismMetrics(
        agents=int(ade_all.size // max(len(pairs), 1)), ade_m=_mean(ade_all), fde_m=_mean(fde_all),
        w1_speed_mps=_w1(cat_s["speed"], cat_r["speed"]), w1_nn_m=_w1(cat_s["nn"], cat_r["nn"]),
        w1_accel_mps2=_w1(cat_s["accel"], cat_r["accel"]),
        w1_turn_rate_dps=_w1(cat_s["turn_rate"], cat_r["turn_rate"]),
        contact_rate=ss.contact_rate, lateral_dev_m=ss.lateral_dev_m,
        sim_speed_median_mps=_median(cat_s["speed"]), real_speed_median_mps=_median(cat_r["speed"]),
        sim_nn_median_m=_median(cat_s["nn"]), real_nn_median_m=_median(cat_r["nn"]),
        sim_accel_median_mps2=_median(cat_s["accel"]), real_accel_median_mps2=_median(cat_r["accel"]),
        sim_turn_rate_median_dps=_median(cat_s["turn_rate"]), real_turn_rate_median_dps=_median(cat_r["turn_rate"]),
        **{f"{k}_samples": (int(cat_s[k].size), int(cat_r[k].size)) for k in DISTRIBUTIONS})


def track_endpoints(tracks: Tracks) -> tuple[np.ndarray, np.ndarray]:
    """Each agent's first and last present positions (N, 2) [m] (zeros for an agent never present)."""
    n, frames = tracks.present.shape
    first = np.argmax(tracks.present, axis=1)
    last = frames - 1 - np.argmax(tracks.present[:, ::-1], axis=1)
    rows = np.arange(n)
    return tracks.position[rows, first], tracks.position[rows, last]


def real_stats(real: Tracks, agents: np.ndarray, lone: np.ndarray | None = None) -> DistributionStats:
    """The real tracks' own distribution values for the agent subset `agents` (N,) (models.real[subset])."""
    mask = agents & real.present.any(axis=1)
    start, goal = track_endpoints(real)
    lw = lone_walkers(real) if lone is None else lone
    return distribution_stats([track_samples(real, mask, lw, start, goal)], int(np.count_nonzero(mask)))


def realism_samples(real: Tracks, simulated: Tracks, agents: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The raw distributions behind the W1 distances (for figures): sim_<d> and real_<d> for d in DISTRIBUTIONS."""
    mask = _mask(real, agents)
    out = {}
    for prefix, t in (("sim", simulated), ("real", real)):
        out[f"{prefix}_speed"] = compute_speeds(t, mask)
        out[f"{prefix}_nn"] = compute_nearest_neighbour_distances(t, mask)
        out[f"{prefix}_accel"] = compute_accelerations(t, mask)
        out[f"{prefix}_turn_rate"] = compute_turn_rates(t, mask)
    return out
