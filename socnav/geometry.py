"""Plane geometry shared by the scenario checks, the physics adapter's callers, the crowds and the planners.

Points are (x, y) [m] in the world frame. Segments are arrays (S, 2, 2): segment s goes from [s, 0] to [s, 1].
Everything is vectorized over points and segments (no Python loops over pairs).
"""

from __future__ import annotations

import numpy as np

_TINY_LENGTH2 = 1e-18
"""Squared segment lengths below this [m^2] are treated as points (their closest point is the first end)."""


def closest_points(points: np.ndarray, segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest point of each segment to each point: points (P, 2), segments (S, 2, 2) [m] -> points (S, P, 2) [m]
    and their parameters u (S, P) in [0, 1] along the segments (0: first end, 1: second end)."""
    a = segments[:, None, 0]  # (S, 1, 2)
    ab = segments[:, None, 1] - a  # (S, 1, 2)
    denom = np.maximum(np.sum(ab * ab, axis=-1), _TINY_LENGTH2)  # (S, 1)
    u = np.clip(np.sum((points[None] - a) * ab, axis=-1) / denom, 0.0, 1.0)  # (S, P)
    return a + u[..., None] * ab, u


def point_segment_distance(points: np.ndarray, segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each point to each segment, and the closest points.

    points (P, 2) [m]; segments (S, 2, 2) [m] -> distance (P, S) [m], closest (P, S, 2) [m].
    """
    q, _ = closest_points(points, segments)  # (S, P, 2)
    closest = np.swapaxes(q, 0, 1)  # (P, S, 2)
    return np.linalg.norm(points[:, None, :] - closest, axis=-1), closest


def segment_distances(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Minimum distance from any of points (P, 2) to each segment (S, 2, 2): (S,) [m]."""
    q, _ = closest_points(points, segments)  # (S, P, 2)
    return np.min(np.linalg.norm(points[None] - q, axis=-1), axis=1)


def point_in_polygon(point: np.ndarray, polygon: np.ndarray) -> bool:
    """Even-odd rule; point (2,), polygon (V, 2) [m]."""
    x, y = point
    xi, yi = polygon[:, 0], polygon[:, 1]
    xj, yj = np.roll(xi, 1), np.roll(yi, 1)
    crosses = (yi > y) != (yj > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = xi + (y - yi) * (xj - xi) / (yj - yi)
    return bool(np.count_nonzero(crosses & (x < x_at)) % 2)


def polygon_segments(points: np.ndarray, closed: bool) -> np.ndarray:
    """Edges (S, 2, 2) [m] of a polygon (closed: the last vertex joins the first) or polyline with vertices
    (V, 2)."""
    p = np.asarray(points, dtype=float)
    q = np.roll(p, -1, axis=0) if closed else p[1:]
    p = p if closed else p[:-1]
    return np.stack([p, q], axis=1)


__all__ = ["closest_points", "point_in_polygon", "point_segment_distance", "polygon_segments", "segment_distances"]


def time_to_contact(rel_position: np.ndarray, rel_velocity: np.ndarray, distance: np.ndarray | float) -> np.ndarray:
    """Constant-velocity time to contact [s] of discs at relative positions (..., 2) [m] and velocities (..., 2)
    [m/s] whose centres touch at `distance` (broadcast, ...) [m]: the first t >= 0 with |r + t w| = R solves
    a t^2 + b t + c = 0, a = w.w, b = 2 r.w, c = r.r - R^2: 0 if c <= 0 (overlapping), (-b - sqrt(b^2 - 4ac)) / 2a
    if b < 0 and b^2 - 4ac >= 0, else inf (never that close). Shape (...)."""
    r, w = np.asarray(rel_position, dtype=float), np.asarray(rel_velocity, dtype=float)
    a = np.sum(w * w, axis=-1)
    b = 2.0 * np.sum(r * w, axis=-1)
    c = np.sum(r * r, axis=-1) - np.asarray(distance, dtype=float) ** 2
    disc = b * b - 4.0 * a * c
    approaching = (b < 0.0) & (disc >= 0.0) & (a > 0.0)
    t = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * np.where(a > 0.0, a, 1.0))
    return np.where(c <= 0.0, 0.0, np.where(approaching, np.maximum(t, 0.0), np.inf))
