"""Windows (20 steps, complete agents, >= 2 agents, stride 1) and the ETH/UCY and Speedway protocols."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from mairl.data import (
    ETHUCY_SCENES,
    ReadSummary,
    Recording,
    WindowConfig,
    ethucy_splits,
    make_windows,
    resample,
    speedway_splits,
    standard_split,
)

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    return Path(os.environ.get("SOCNAV_DATA", REPO.parent / "shared" / "data"))


def require(sub: str) -> Path:
    d = shared_data_dir() / sub
    if not d.is_dir():
        pytest.skip(f"shared data not found at {d} (set SOCNAV_DATA to the shared data directory)")
    return d


# ---- fixture builders ------------------------------------------------------------------------------------------


def recording_from_tracks(tracks: dict[int, tuple[int, np.ndarray]], frame_step: int = 10, dt: float = 0.4):
    """Recording from {agent: (first step, (L, 2) positions)}; rows sorted by frame."""
    rows = []
    for agent, (start, xy) in tracks.items():
        for i, p in enumerate(xy):
            rows.append(((start + i) * frame_step, agent, p[0], p[1]))
    rows.sort(key=lambda r: (r[0], r[1]))
    arr = np.array(rows, dtype=float)
    summary = ReadSummary("test", len(rows), len(rows), len(tracks), len(tracks))
    return Recording(
        frame=arr[:, 0].astype(np.int64), agent=arr[:, 1].astype(np.int64), xy=arr[:, 2:4],
        speed=None, frame_step=frame_step, dt=dt, source="test", summary=summary,
    )


def walker(n_steps: int, start=(0.0, 0.0), velocity=(1.0, 0.0), dt: float = 0.4) -> np.ndarray:
    """(n_steps, 2) positions of an agent walking at constant velocity [m/s]."""
    t = np.arange(n_steps)[:, None] * dt
    return np.asarray(start) + t * np.asarray(velocity)


def three_agents() -> Recording:
    """Agents 1 and 2 present at steps 0..24; agent 3 only at steps 5..24 (complete for starts 5)."""
    return recording_from_tracks({
        1: (0, walker(25)),
        2: (0, walker(25, start=(0.0, 2.0), velocity=(0.0, 1.0))),
        3: (5, walker(20, start=(5.0, 5.0), velocity=(-1.0, 0.0))),
    })


# ---- windows ---------------------------------------------------------------------------------------------------


def test_windows_start_at_every_step_and_need_complete_agents():
    ws = make_windows(three_agents())
    assert len(ws) == 6  # starts 0..5 in 25 steps
    assert [w.n_agents for w in ws] == [2, 2, 2, 2, 2, 3]
    assert [int(w.frame[0]) for w in ws] == [0, 10, 20, 30, 40, 50]
    s = ws.summaries[0]
    assert (s.n_starts, s.n_windows, s.n_starts_few_agents, s.n_agent_windows) == (6, 6, 0, 13)
    assert s.n_agent_windows_partial == 5  # agent 3 in starts 0..4


def test_window_shapes_split_observation_and_future():
    w = make_windows(three_agents())[5]
    assert w.xy.shape == (3, 20, 2) and w.agent.tolist() == [1, 2, 3]
    obs = w.observation
    assert obs.xy.shape == (3, 8, 2) and w.future.shape == (3, 12, 2)
    np.testing.assert_array_equal(obs.xy, w.xy[:, :8])
    np.testing.assert_array_equal(w.future, w.xy[:, 8:])
    np.testing.assert_array_equal(np.diff(w.frame), 10)


def test_velocities_are_backward_differences_of_observed_steps():
    w = make_windows(three_agents())[0]
    v = w.observation.velocity
    assert v.shape == (2, 8, 2)
    np.testing.assert_allclose(v[0], np.tile([1.0, 0.0], (8, 1)))  # 1 m/s along x
    np.testing.assert_allclose(v[1], np.tile([0.0, 1.0], (8, 1)))
    np.testing.assert_allclose(w.observation.last_velocity, (w.xy[:, 7] - w.xy[:, 6]) / 0.4)


def test_windows_with_too_few_complete_agents_are_counted_not_kept():
    ws = make_windows(three_agents(), min_agents=3)
    assert len(ws) == 1
    assert ws.summaries[0].n_starts_few_agents == 5


def test_a_gap_in_a_track_excludes_the_agent_from_windows_spanning_it():
    track = walker(25)
    rec = recording_from_tracks({1: (0, walker(25)), 2: (0, track[:10]), 22: (11, track[11:])})
    # Agent 2 is missing at step 10 (its rest is filed under id 22): no start has two complete agents.
    assert len(make_windows(rec)) == 0
    assert len(make_windows(rec, min_agents=1)) == 6


def test_frame_range_keeps_only_windows_wholly_inside():
    ws = make_windows(three_agents(), first_frame=10, last_frame=220)
    assert [int(w.frame[0]) for w in ws] == [10, 20, 30]  # a window covers 190 frame ids: 30..220 fits
    assert all(w.frame[0] >= 10 and w.frame[-1] <= 220 for w in ws)


def test_stride_skips_start_steps():
    assert [int(w.frame[0]) for w in make_windows(three_agents(), stride=2)] == [0, 20, 40]


def test_resample_keeps_every_fourth_step_and_scales_the_clock():
    rec = recording_from_tracks({1: (0, walker(9, dt=0.1)), 2: (1, walker(8, dt=0.1))}, frame_step=1, dt=0.1)
    r4 = resample(rec, 4)
    assert r4.frame_step == 4 and r4.dt == pytest.approx(0.4)
    assert sorted(set(r4.frame.tolist())) == [0, 4, 8]
    np.testing.assert_allclose(r4.xy[r4.agent == 1][:, 0], [0.0, 0.4, 0.8])


def test_standard_split_reads_train_and_test_files(tmp_path):
    rows = [f"{10 * t}\t{a}\t{0.5 * t}\t{a}" for t in range(22) for a in (1, 2)]
    (tmp_path / "train.txt").write_text("\n".join(rows) + "\n")
    (tmp_path / "test.txt").write_text("\n".join(rows[:40]) + "\n")  # 20 steps: one window
    split = standard_split("toy", tmp_path / "train.txt", tmp_path / "test.txt")
    assert (len(split.train), len(split.test)) == (3, 1)
    assert split.as_dict()["n_test_agent_windows"] == 2
    assert [r.n_rows for r in split.reads] == [44, 40]


def test_window_config_rejects_nonsense():
    with pytest.raises(ValueError):
        WindowConfig(n_obs=1)


# ---- protocols on the real data (skipped without the shared data) ----------------------------------------------


def test_ethucy_leave_one_out_test_windows_match_the_reference_counts():
    root = require("ethucy")
    splits = ethucy_splits(root, scenes=("eth", "hotel"))
    assert [(s.name, len(s.test), s.test.n_agent_windows) for s in splits] == [("eth", 70, 181), ("hotel", 301, 1053)]
    # Training windows come from the other scenes' train files only.
    assert all("biwi_eth" not in w.source for w in splits[0].train)
    assert all("/train/" in w.source for s in splits for w in s.train)
    assert ethucy_splits(root.parent, scenes=("eth",))[0].name == "eth"  # the data root works too
    assert set(ETHUCY_SCENES) == {"eth", "hotel", "univ", "zara1", "zara2"}


def test_speedway_protocol_matches_the_reference_counts_and_split():
    dense, small = speedway_splits(require("speedway"))
    assert (dense.name, len(dense.test), dense.test.n_agent_windows) == ("dense", 25, 674)
    assert (small.name, len(small.test), small.test.n_agent_windows) == ("small", 22, 144)
    for split, cut in ((dense, 264), (small, 240)):  # first 60% of the 2.5 Hz steps: 66 of 110, 60 of 101
        assert all(w.frame[-1] < cut for w in split.train)
        assert all(w.frame[0] >= cut for w in split.test)
        assert all(np.all(w.frame % 4 == 0) and np.all(np.diff(w.frame) == 4) for w in split.test)
        assert split.test.windows[0].dt == pytest.approx(0.4)
        assert split.reads[0].agents_dropped_by_class  # the other classes are counted
