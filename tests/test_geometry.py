"""socnav.geometry: the one implementation of point-segment distances and polygons (scenario, crowds, MPC)."""

from __future__ import annotations

import numpy as np

from socnav.geometry import (
    closest_points,
    point_in_polygon,
    point_segment_distance,
    polygon_segments,
    segment_distances,
)

SEG = np.array([[[-1.0, 0.0], [1.0, 0.0]], [[3.0, -1.0], [3.0, 1.0]]])  # (2, 2, 2): a horizontal and a vertical one


def test_known_distances_to_segments_inside_and_beyond_their_ends() -> None:
    pts = np.array([[0.0, 1.0], [2.0, 0.0], [-4.0, 4.0], [3.0, 0.5]])
    d, closest = point_segment_distance(pts, SEG)  # (4, 2), (4, 2, 2)
    assert np.allclose(d[:, 0], [1.0, 1.0, 5.0, np.hypot(2.0, 0.5)])
    assert np.allclose(d[:, 1], [3.0, 1.0, np.hypot(7.0, 3.0), 0.0])
    assert np.allclose(closest[0, 0], [0.0, 0.0]) and np.allclose(closest[1, 0], [1.0, 0.0])
    q, u = closest_points(pts, SEG)  # (2, 4, 2), (2, 4)
    assert np.array_equal(np.swapaxes(q, 0, 1), closest)
    assert np.allclose(u[0], [0.5, 1.0, 0.0, 1.0]) and np.all((u >= 0) & (u <= 1))
    assert np.array_equal(segment_distances(pts, SEG), d.min(axis=0))


def test_a_zero_length_segment_is_a_point() -> None:
    d, closest = point_segment_distance(np.array([[3.0, 4.0]]), np.array([[[0.0, 0.0], [0.0, 0.0]]]))
    assert d[0, 0] == 5.0 and np.array_equal(closest[0, 0], [0.0, 0.0])


def test_polygon_edges_and_the_even_odd_rule() -> None:
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    closed, open_ = polygon_segments(square, True), polygon_segments(square, False)
    assert closed.shape == (4, 2, 2) and open_.shape == (3, 2, 2)
    assert np.array_equal(closed[-1], [[0.0, 2.0], [0.0, 0.0]])
    lengths = np.linalg.norm(closed[:, 1] - closed[:, 0], axis=1)
    assert np.allclose(lengths, 2.0)
    assert point_in_polygon(np.array([1.0, 1.0]), square)
    assert not point_in_polygon(np.array([3.0, 1.0]), square)
    assert not point_in_polygon(np.array([1.0, -0.1]), square)


def test_time_to_contact_of_known_approaches() -> None:
    from socnav.geometry import time_to_contact

    r = np.array([[5.0, 0.0], [5.0, 0.0], [5.0, 2.0], [0.3, 0.0], [5.0, 0.0], [5.0, 0.0]])
    w = np.array([[-1.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [-2.0, 0.0]])
    t = time_to_contact(r, w, 1.0)
    # head-on from 5 m closing at 1 m/s touches at 1 m: 4 s; receding: never; a 2 m offset with a 1 m contact
    # distance passes by: never; already overlapping: 0; at rest: never; closing at 2 m/s: 2 s
    np.testing.assert_allclose(t, [4.0, np.inf, np.inf, 0.0, np.inf, 2.0])
    # grazing geometry: offset 0.6 with contact distance 1 touches when the along gap is 0.8
    np.testing.assert_allclose(time_to_contact(np.array([5.0, 0.6]), np.array([-1.0, 0.0]), 1.0), 4.2)
