"""The robot's effect on pedestrians, against a counterfactual rerun of the same scenario and seed without the
robot (socnav.rollout.run_counterfactual). Both episodes expand the same pedestrians (same indices).

Per pedestrian i, over its present instants:
- path length increase  L_i - L_i^cf [m], L = sum |p_k+1 - p_k| over consecutive present instants;
- arrival delay         a_i - a_i^cf [s], a the time of the first instant after it left at its goal;
- mean deviation        mean over instants present in both of |p_i(t_k) - p_i^cf(t_k)| [m].
The first two need the whole trip in both episodes (spawned and arrived before each episode's end) and are NaN
for the others; an episode that ends early (the robot reached its goal) therefore compares fewer pedestrians.
With a stochastic crowd, the difference also holds the divergence of the sampled actions once the two runs differ.
Summaries are the mean and max over the pedestrians where the value is defined (NaN when none is).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from socnav.episode import Episode


@dataclass(frozen=True, eq=False)
class PedestrianEffects:
    """Per-pedestrian effects, all (N,), NaN where undefined: path_increase [m], delay [s], deviation [m]."""

    path_increase: np.ndarray
    delay: np.ndarray
    deviation: np.ndarray


def _path_length(ep: Episode) -> np.ndarray:
    """(N,) [m]: driven length over consecutive present instants."""
    step = np.linalg.norm(np.diff(ep.ped_states[:, :, :2], axis=0), axis=-1)  # (T, N)
    both = ep.ped_active[:-1] & ep.ped_active[1:]
    return np.where(both, step, 0.0).sum(axis=0)


def _arrival_time(ep: Episode) -> np.ndarray:
    """(N,) [s]: time of the first absent instant after having been present; NaN if never spawned or still
    present at the episode's end."""
    act = ep.ped_active  # (T+1, N)
    seen = act.any(axis=0)
    last = act.shape[0] - 1 - np.argmax(act[::-1], axis=0)  # (N,): last present instant
    left = seen & (last < act.shape[0] - 1)
    return np.where(left, ep.time[np.minimum(last + 1, act.shape[0] - 1)], np.nan)


def compute_pedestrian_effects(ep: Episode, counterfactual: Episode) -> PedestrianEffects:
    """Per-pedestrian effects of the robot (see the module docstring for the formulas)."""
    if (ep.scenario, ep.seed, ep.num_pedestrians) != (counterfactual.scenario, counterfactual.seed,
                                                      counterfactual.num_pedestrians):
        raise ValueError(f"counterfactual mismatch: episode {ep.scenario!r} seed {ep.seed} with {ep.num_pedestrians} "
                         f"pedestrians vs {counterfactual.scenario!r} seed {counterfactual.seed} with "
                         f"{counterfactual.num_pedestrians}")
    arrive, arrive_cf = _arrival_time(ep), _arrival_time(counterfactual)
    complete = np.isfinite(arrive) & np.isfinite(arrive_cf)
    path = np.where(complete, _path_length(ep) - _path_length(counterfactual), np.nan)
    delay = np.where(complete, arrive - arrive_cf, np.nan)
    m = min(ep.ped_states.shape[0], counterfactual.ped_states.shape[0])
    common = ep.ped_active[:m] & counterfactual.ped_active[:m]  # (M, N)
    dist = np.linalg.norm(ep.ped_states[:m, :, :2] - counterfactual.ped_states[:m, :, :2], axis=-1)  # (M, N)
    count = common.sum(axis=0)
    deviation = np.where(count > 0, np.where(common, dist, 0.0).sum(axis=0) / np.maximum(count, 1), np.nan)
    return PedestrianEffects(path_increase=path, delay=delay, deviation=deviation)


def nan_mean(x: np.ndarray) -> float:
    """Mean of the finite entries (NaN if none)."""
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


def nan_max(x: np.ndarray) -> float:
    """Max of the finite entries (NaN if none)."""
    x = x[np.isfinite(x)]
    return float(x.max()) if x.size else float("nan")
