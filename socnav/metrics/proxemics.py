"""Proxemics (Hall): time the robot spends in the intimate and personal zones of pedestrians, and intrusions.

Zones are measured in surface distance d (centre distance minus both radii) to the nearest present pedestrian,
so they are exclusive: intimate d < d_int, personal d_int <= d < d_pers (defaults 0.45 m and 1.2 m). Tick k
counts with its start instant t_k.
"""

from __future__ import annotations

import numpy as np

from socnav.episode import Episode
from socnav.metrics.safety import rising_edges, robot_clearance, surface_distance


def compute_zone_time(ep: Episode, inner: float, outer: float) -> float:
    """dt x #{k in 0..T-1 : inner <= min_i d_i(t_k) < outer} [s] (inner = -inf for the intimate zone)."""
    d = robot_clearance(ep)[: ep.num_ticks]  # (T,)
    return float(ep.dt * np.count_nonzero((d >= inner) & (d < outer)))


def compute_intimate_time(ep: Episode, intimate_distance: float = 0.45) -> float:
    """Time in the intimate zone of some pedestrian: dt x #{k : min_i d_i(t_k) < d_int} [s]."""
    return compute_zone_time(ep, -np.inf, intimate_distance)


def compute_personal_time(ep: Episode, intimate_distance: float = 0.45, personal_distance: float = 1.2) -> float:
    """Time in the personal (but no intimate) zone: dt x #{k : d_int <= min_i d_i(t_k) < d_pers} [s]."""
    return compute_zone_time(ep, intimate_distance, personal_distance)


def count_intrusions(ep: Episode, distance: float) -> int:
    """Entries into a pedestrian's zone: rising edges over instants of d_i(t_k) < distance, summed over
    pedestrians i [count] (one per pedestrian per entry; a pedestrian spawning inside counts once)."""
    return int(np.count_nonzero(rising_edges(surface_distance(ep) < distance)))


def compute_space_compliance(ep: Episode, distance: float = 0.5) -> float:
    """Space compliance (Francis et al. 2023): the share of ticks k in 0..T-1 at which the robot keeps at least
    `distance` [m] surface distance to every present pedestrian (a tick with nobody present complies) [1]."""
    d = robot_clearance(ep)[: ep.num_ticks]  # (T,)
    return float(np.mean(d >= distance)) if d.size else 1.0
