"""Readers: the standard 4-column format and the Speedway CSV; every kind of bad input names file, line, column."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from mairl.data import DataFormatError, load_speedway, load_standard, load_standard_file

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    return Path(os.environ.get("SOCNAV_DATA", REPO.parent / "shared" / "data"))


def speedway_dir() -> Path:
    d = shared_data_dir() / "speedway"
    if not d.is_dir():
        pytest.skip(f"Speedway data not found at {d} (set SOCNAV_DATA to the shared data directory)")
    return d


# ---- fixture builders ------------------------------------------------------------------------------------------


def write_standard(path: Path, rows: list[str]) -> Path:
    path.write_text("\n".join(rows) + "\n")
    return path


def two_walkers_rows() -> list[str]:
    """Two agents walking along x at 1 m per step for 3 steps (frames 0, 10, 20), sgan-style floats."""
    return [
        "0.0\t1.0\t0.00\t0.00",
        "0.0\t2.0\t0.00\t1.00",
        "10.0\t1.0\t1.00\t0.00",
        "10.0\t2.0\t1.00\t1.00",
        "20.0\t1.0\t2.00\t0.00",
        "20.0\t2.0\t2.00\t1.00",
    ]


SPEEDWAY_HEADER = "frame,agent_id,agent_class,x_m,y_m,speed_kmh,rotation_rad,width_m,length_m"


def write_speedway(path: Path, rows: list[str], header: str = SPEEDWAY_HEADER) -> Path:
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def mixed_speedway_rows() -> list[str]:
    """A pedestrian at 3.6 km/h (1 m/s), a bicycle and a car, three frames."""
    rows = []
    for f in range(3):
        rows.append(f"{f},7,pedestrian,{0.1 * f:.4f},0.0,3.6,,,")
        rows.append(f"{f},8,bicycle,{0.5 * f:.4f},5.0,18.0,,,")
        if f < 2:
            rows.append(f"{f},9,car,{1.0 * f:.4f},9.0,36.0,,,")
    return rows


def assert_located(exc: DataFormatError, path: Path, line: int, column: int) -> None:
    assert exc.path == str(path)
    assert (exc.line, exc.column) == (line, column)
    msg = str(exc)
    assert str(path) in msg and f"line {line}" in msg and f"column {column}" in msg


# ---- standard format -------------------------------------------------------------------------------------------


def test_standard_reader_reads_positions_ids_and_clock(tmp_path):
    rec = load_standard_file(write_standard(tmp_path / "a.txt", two_walkers_rows()))
    assert rec.frame.tolist() == [0, 0, 10, 10, 20, 20]
    assert rec.agent.tolist() == [1, 2, 1, 2, 1, 2]
    np.testing.assert_allclose(rec.xy[rec.agent == 2], [[0, 1], [1, 1], [2, 1]])
    assert rec.frame_step == 10 and rec.dt == pytest.approx(0.4) and rec.speed is None
    assert rec.summary.n_rows == rec.summary.n_rows_kept == 6
    assert rec.summary.n_agents == rec.summary.n_agents_kept == 2
    assert (rec.summary.first_frame, rec.summary.last_frame) == (0, 20)


def test_standard_reader_accepts_spaces_and_blank_lines(tmp_path):
    rows = ["", *(r.replace("\t", "  ") for r in two_walkers_rows()), "", ""]
    rec = load_standard_file(write_standard(tmp_path / "a.txt", rows))
    assert rec.n_rows == 6


def test_standard_reader_reads_a_directory_file_by_file_in_name_order(tmp_path):
    write_standard(tmp_path / "b.txt", two_walkers_rows())
    write_standard(tmp_path / "a.txt", two_walkers_rows()[:2])
    (tmp_path / "notes.md").write_text("not data")
    recs = load_standard(tmp_path)
    assert [Path(r.source).name for r in recs] == ["a.txt", "b.txt"]
    assert [r.n_rows for r in recs] == [2, 6]


def test_standard_reader_counts_the_short_tracks_it_filters(tmp_path):
    rows = [*two_walkers_rows(), "20.0\t3.0\t5.0\t5.0"]  # agent 3: a single row
    rec = load_standard_file(write_standard(tmp_path / "a.txt", rows), min_track_length=2)
    assert set(rec.agent.tolist()) == {1, 2}
    s = rec.summary
    assert (s.n_rows, s.n_rows_kept, s.agents_dropped_short, s.rows_dropped_short) == (7, 6, 1, 1)
    assert (s.n_agents, s.n_agents_kept) == (3, 2)


def test_missing_file_or_empty_directory_is_an_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_standard(tmp_path / "nope.txt")
    with pytest.raises(FileNotFoundError, match="no \\*.txt files"):
        load_standard(tmp_path)


@pytest.mark.parametrize(
    ("bad_line", "line", "column", "words"),
    [
        ("10.0\t1.0\t1.00", 3, 4, "missing"),  # missing column y
        ("10.0\t1.0", 3, 3, "missing"),  # missing x (and y)
        ("10.0\t1.0\tabc\t0.00", 3, 3, "non-numeric"),
        ("10.0\tone\t1.00\t0.00", 3, 2, "non-numeric"),
        ("10.0\t1.0\tnan\t0.00", 3, 3, "not finite"),
        ("10.0\t1.0\t1.00\tinf", 3, 4, "not finite"),
        ("10.0\t1.0\t1.00\t-Infinity", 3, 4, "not finite"),
        ("10.5\t1.0\t1.00\t0.00", 3, 1, "not an integer"),
        ("15.0\t1.0\t1.00\t0.00", 3, 1, "off the grid"),
        ("10.0\t1.0\t1.00\t0.00\t7", 3, 5, "extra column"),
    ],
)
def test_bad_cells_name_file_line_and_column(tmp_path, bad_line, line, column, words):
    rows = two_walkers_rows()
    rows[2] = bad_line
    path = write_standard(tmp_path / "bad.txt", rows)
    with pytest.raises(DataFormatError, match=words) as info:
        load_standard_file(path)
    assert_located(info.value, path, line, column)


def test_duplicate_frame_and_id_names_both_lines(tmp_path):
    rows = two_walkers_rows()
    rows.insert(4, "10.0\t1.0\t1.10\t0.00")  # line 5 repeats (frame 10, ped 1) of line 3
    path = write_standard(tmp_path / "dup.txt", rows)
    with pytest.raises(DataFormatError, match="duplicate row for frame 10, agent 1 \\(first at line 3\\)") as info:
        load_standard_file(path)
    assert_located(info.value, path, 5, 2)


def test_decreasing_frames_are_an_error(tmp_path):
    rows = two_walkers_rows()
    rows[4], rows[2] = rows[2], rows[4]  # frame 20 on line 3, then frame 10 on line 4
    path = write_standard(tmp_path / "order.txt", rows)
    with pytest.raises(DataFormatError, match="frame 10 comes after frame 20") as info:
        load_standard_file(path)
    assert_located(info.value, path, 4, 1)


# ---- Speedway CSV ----------------------------------------------------------------------------------------------


def test_speedway_reader_converts_kmh_and_counts_filtered_classes(tmp_path):
    rec = load_speedway(write_speedway(tmp_path / "s.csv", mixed_speedway_rows()))
    assert rec.dt == pytest.approx(0.1) and rec.frame_step == 1
    assert rec.agent.tolist() == [7, 7, 7]
    np.testing.assert_allclose(rec.speed, 1.0)  # 3.6 km/h = 1 m/s
    s = rec.summary
    assert (s.n_rows, s.n_rows_kept, s.n_agents, s.n_agents_kept) == (8, 3, 3, 1)
    assert s.rows_dropped_by_class == {"bicycle": 3, "car": 2}
    assert s.agents_dropped_by_class == {"bicycle": 1, "car": 1}


def test_speedway_reader_keeps_all_classes_when_asked(tmp_path):
    rec = load_speedway(write_speedway(tmp_path / "s.csv", mixed_speedway_rows()), classes=None)
    assert rec.n_rows == 8 and rec.summary.rows_dropped_by_class == {}
    np.testing.assert_allclose(rec.speed[rec.agent == 9], 10.0)  # 36 km/h


def test_speedway_missing_header_column_is_named(tmp_path):
    header = "frame,agent_id,agent_class,x_m,y_m"
    path = write_speedway(tmp_path / "s.csv", ["0,1,pedestrian,0,0"], header=header)
    with pytest.raises(DataFormatError, match="missing column 'speed_kmh'") as info:
        load_speedway(path)
    assert_located(info.value, path, 1, 6)


@pytest.mark.parametrize(
    ("bad_row", "column", "words"),
    [
        ("1,7,pedestrian,0.1", 5, "missing"),  # short row: y_m missing
        ("1,7,pedestrian,zero,0.0,3.6,,,", 4, "non-numeric"),
        ("1,7,pedestrian,0.1,nan,3.6,,,", 5, "not finite"),
        ("1,7,pedestrian,0.1,0.0,inf,,,", 6, "not finite"),
        ("x,7,pedestrian,0.1,0.0,3.6,,,", 1, "non-numeric"),
        ("1,7,,0.1,0.0,3.6,,,", 3, "empty class"),
    ],
)
def test_speedway_bad_cells_name_file_line_and_column(tmp_path, bad_row, column, words):
    rows = mixed_speedway_rows()
    rows[3] = bad_row  # file line 5 (header is line 1)
    path = write_speedway(tmp_path / "s.csv", rows)
    with pytest.raises(DataFormatError, match=words) as info:
        load_speedway(path)
    assert_located(info.value, path, 5, column)


def test_speedway_duplicate_and_decreasing_frames_are_errors(tmp_path):
    rows = mixed_speedway_rows()
    dup = write_speedway(tmp_path / "dup.csv", [*rows[:3], rows[0]])  # line 5 repeats line 2
    with pytest.raises(DataFormatError, match="duplicate row for frame 0, agent 7 \\(first at line 2\\)") as info:
        load_speedway(dup)
    assert_located(info.value, dup, 5, 2)
    back = write_speedway(tmp_path / "back.csv", [rows[3], rows[0]])
    with pytest.raises(DataFormatError, match="frame 0 comes after frame 1") as info:
        load_speedway(back)
    assert_located(info.value, back, 3, 1)


def test_duplicates_of_filtered_classes_are_still_errors(tmp_path):
    rows = mixed_speedway_rows()
    path = write_speedway(tmp_path / "s.csv", [*rows[:3], rows[1]])  # the bicycle row twice
    with pytest.raises(DataFormatError, match="duplicate"):
        load_speedway(path)


# ---- the real files (skipped without the shared data) ----------------------------------------------------------


def test_speedway_dense_file_counts_match_the_data_readme():
    rec = load_speedway(speedway_dir() / "speedway_20240325-145445.csv")
    s = rec.summary
    assert s.n_agents == 1218 and s.n_agents_kept == 1056
    assert s.agents_dropped_by_class == {"bicycle": 147, "car": 15}
    assert (s.first_frame, s.last_frame) == (0, 438)


def test_speedway_speed_in_ms_matches_the_displacement_per_frame():
    """After km/h -> m/s, the reported speed equals displacement / 0.1 s (median ratio over consecutive frames)."""
    rec = load_speedway(speedway_dir() / "speedway_20240323-134059.csv", classes=None)
    ratios = []
    for a in np.unique(rec.agent):
        m = rec.agent == a
        consecutive = np.diff(rec.frame[m]) == 1
        moved = np.linalg.norm(np.diff(rec.xy[m], axis=0), axis=1)[consecutive] / rec.dt
        speed = rec.speed[m][1:][consecutive]
        ok = moved > 0.05
        ratios.append(speed[ok] / moved[ok])
    assert np.median(np.concatenate(ratios)) == pytest.approx(1.0, abs=0.05)
