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
