"""Readers for pedestrian track files: the standard 4-column format and the Speedway (BlueCity) CSV.

Both return a :class:`Recording`: the rows of one file on one shared clock, validated, with a
:class:`ReadSummary` that counts everything the reader filtered out (other classes, short tracks) — nothing is
dropped silently. A file that cannot be used raises :class:`DataError` (a ValueError) naming the file and, where
there is one, the line: binary or non-UTF-8 content, no data rows; a malformed cell raises its subclass
:class:`DataFormatError`, which also names the column. Frame and agent ids must lie within +-2**53 (they are
exact in a float and their differences fit in int64); nothing downstream allocates by the frame-id range.

Standard format (ETH/UCY as redistributed with Social-GAN, and "bring your own data"): whitespace-separated
``frame_id ped_id x y`` per line, positions in metres, rows sorted by frame; frame ids lie on a grid of
``frame_step`` ids per sample step (10 for ETH/UCY, one step = 0.4 s).

Speedway CSV: header ``frame,agent_id,agent_class,x_m,y_m,speed_kmh,...`` (extra columns ignored), frames at
10 Hz on a shared clock within a file, speed in km/h (converted to m/s here).
"""

from __future__ import annotations

import csv
import io
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = [
    "DataError",
    "DataFormatError",
    "ID_LIMIT",
    "ReadSummary",
    "Recording",
    "SPEEDWAY_COLUMNS",
    "STANDARD_COLUMNS",
    "load_speedway",
    "load_standard",
    "load_standard_file",
]

STANDARD_COLUMNS = ("frame_id", "ped_id", "x", "y")
"""Column names of the standard 4-column format, in order."""

SPEEDWAY_COLUMNS = ("frame", "agent_id", "agent_class", "x_m", "y_m", "speed_kmh")
"""Columns the Speedway reader needs (the header may hold more; they are ignored)."""

KMH_TO_MS = 1.0 / 3.6

ID_LIMIT = 2**53
"""Largest magnitude of a frame or agent id: exact as a float, and differences of two ids fit in int64."""


class DataError(ValueError):
    """A data file that cannot be used: names the file and the 1-based line (None when it is the whole file)."""

    def __init__(self, path: str | Path, problem: str, line: int | None = None) -> None:
        self.path = str(path)
        self.line = line
        self.problem = problem
        super().__init__(f"{self.path}: line {line}: {problem}" if line is not None else f"{self.path}: {problem}")


class DataFormatError(DataError):
    """A malformed data file: names the file, the 1-based line and the 1-based column (with its name)."""

    def __init__(self, path: str | Path, line: int, column: int, column_name: str, problem: str) -> None:
        self.path = str(path)
        self.line = line
        self.column = column
        self.column_name = column_name
        self.problem = problem
        ValueError.__init__(self, f"{self.path}: line {line}, column {column} ({column_name}): {problem}")


def read_text(path: str | Path) -> str:
    """The text of a data file (UTF-8, a leading byte-order mark dropped).

    Raises:
        FileNotFoundError / IsADirectoryError / PermissionError: as ``open`` does.
        DataError: a NUL byte (a binary file) or bytes that are not UTF-8, naming the line.
    """
    path = Path(path)
    data = path.read_bytes()
    nul = data.find(b"\0")
    if nul >= 0:
        raise DataError(path, f"binary content (a NUL byte at offset {nul}); expected a text file",
                        line=data.count(b"\n", 0, nul) + 1)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise DataError(path, f"not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})",
                        line=data.count(b"\n", 0, exc.start) + 1) from None


@dataclass(frozen=True, eq=False)
class ReadSummary:
    """What a reader read and what it filtered out of one file (counts only).

    Fields:
        source: path of the file.
        n_rows: data rows in the file (header and blank lines excluded).
        n_rows_kept: rows in the returned recording.
        n_agents: distinct agent ids in the file, all classes.
        n_agents_kept: distinct agent ids in the returned recording.
        rows_dropped_by_class / agents_dropped_by_class: per agent class not asked for (Speedway only).
        agents_dropped_short / rows_dropped_short: tracks with fewer than ``min_track_length`` rows, and their rows.
        first_frame / last_frame: frame span of all rows of the file, every class (None for an empty file).
    """

    source: str
    n_rows: int
    n_rows_kept: int
    n_agents: int
    n_agents_kept: int
    rows_dropped_by_class: dict[str, int] = field(default_factory=dict)
    agents_dropped_by_class: dict[str, int] = field(default_factory=dict)
    agents_dropped_short: int = 0
    rows_dropped_short: int = 0
    first_frame: int | None = None
    last_frame: int | None = None

    def as_dict(self) -> dict[str, object]:
        return {
            "source": self.source,
            "n_rows": self.n_rows,
            "n_rows_kept": self.n_rows_kept,
            "n_agents": self.n_agents,
            "n_agents_kept": self.n_agents_kept,
            "rows_dropped_by_class": dict(self.rows_dropped_by_class),
            "agents_dropped_by_class": dict(self.agents_dropped_by_class),
            "agents_dropped_short": self.agents_dropped_short,
            "rows_dropped_short": self.rows_dropped_short,
            "first_frame": self.first_frame,
            "last_frame": self.last_frame,
        }


@dataclass(frozen=True, eq=False)
class Recording:
    """The tracks of one file on one shared clock, one entry per row (M rows), sorted by frame.

    Fields:
        frame: (M,) int64 frame ids, non-decreasing, on a grid of ``frame_step`` ids.
        agent: (M,) int64 agent ids; (frame, agent) pairs are unique.
        xy: (M, 2) positions [m].
        speed: (M,) speeds reported by the tracker [m/s], or None when the format has none.
        frame_step: frame ids per sample step.
        dt: duration of one sample step [s].
        source: path of the file (or a label).
        summary: what was read and what was filtered.
        line: (M,) int64 1-based line of each row in the file, or None (to name a row in a caller's error).
        extra: {column name: (M,) str values (stripped)} of the extra columns a reader was asked for.
        column: {column name: its 1-based column in the file} of every column the reader used (empty when the
            format has no header).
    """

    frame: np.ndarray
    agent: np.ndarray
    xy: np.ndarray
    speed: np.ndarray | None
    frame_step: int
    dt: float
    source: str
    summary: ReadSummary
    line: np.ndarray | None = None
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    column: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        m = self.frame.shape[0]
        if self.frame.shape != (m,) or self.agent.shape != (m,) or self.xy.shape != (m, 2):
            raise ValueError(
                f"Recording fields disagree: frame {self.frame.shape}, agent {self.agent.shape}, xy {self.xy.shape}"
            )
        if self.line is not None and self.line.shape != (m,):
            raise ValueError(f"Recording.line must have shape ({m},), got {self.line.shape}")
        for name, values in self.extra.items():
            if values.shape != (m,):
                raise ValueError(f"Recording.extra[{name!r}] must have shape ({m},), got {values.shape}")
        if self.speed is not None and self.speed.shape != (m,):
            raise ValueError(f"Recording.speed must have shape ({m},), got {self.speed.shape}")
        if self.frame_step < 1 or not self.dt > 0:
            raise ValueError(f"bad clock: frame_step={self.frame_step}, dt={self.dt}")

    @property
    def n_rows(self) -> int:
        return int(self.frame.shape[0])

    @property
    def agent_ids(self) -> np.ndarray:
        """(A,) sorted distinct agent ids."""
        return np.unique(self.agent)


# --------------------------------------------------------------------------------------------------------------
# Field parsers: each raises DataFormatError naming the cell.


def parse_float(path: Path, line: int, col: int, name: str, token: str) -> float:
    """A finite float from one cell, or DataFormatError naming file, line, column and column name."""
    try:
        value = float(token)
    except ValueError:
        raise DataFormatError(path, line, col, name, f"non-numeric value {token!r}") from None
    if not math.isfinite(value):
        raise DataFormatError(path, line, col, name, f"value {token!r} is not finite (NaN or inf)")
    return value


def parse_int(path: Path, line: int, col: int, name: str, token: str) -> int:
    """An integer (also written as an integral float) from one cell, or DataFormatError naming the cell."""
    try:
        return int(token)
    except ValueError:
        pass
    value = parse_float(path, line, col, name, token)
    if value != round(value):
        raise DataFormatError(path, line, col, name, f"value {token!r} is not an integer")
    return int(round(value))


class _RowChecker:
    """Checks, row by row, that frames never decrease and that (frame, agent) pairs are unique.

    ``per_track``: frames need only increase along each agent's rows (the file may list one track after another).
    """

    def __init__(self, path: Path, frame_col: tuple[int, str], agent_col: tuple[int, str],
                 per_track: bool = False) -> None:
        self.path = path
        self.frame_col = frame_col
        self.agent_col = agent_col
        self.per_track = per_track
        self.prev_frame: int | None = None
        self.prev_line = 0
        self.current: dict[int, int] = {}  # agent -> line, for the current frame
        self.last: dict[int, tuple[int, int]] = {}  # per_track: agent -> (its last frame, line)

    def check(self, line: int, frame: int, agent: int) -> None:
        for value, (col, name) in ((frame, self.frame_col), (agent, self.agent_col)):
            if abs(value) > ID_LIMIT:
                raise DataFormatError(self.path, line, col, name, f"id {value} is out of range (|id| <= 2**53)")
        if self.per_track:
            prev = self.last.get(agent)
            if prev is not None and frame == prev[0]:
                col, name = self.agent_col
                raise DataFormatError(self.path, line, col, name,
                                      f"duplicate row for frame {frame}, agent {agent} (first at line {prev[1]})")
            if prev is not None and frame < prev[0]:
                col, name = self.frame_col
                raise DataFormatError(self.path, line, col, name,
                                      f"agent {agent}: frame {frame} comes after its frame {prev[0]} (line "
                                      f"{prev[1]}); a track's frames must increase")
            self.last[agent] = (frame, line)
            return
        if self.prev_frame is not None and frame < self.prev_frame:
            col, name = self.frame_col
            raise DataFormatError(
                self.path, line, col, name,
                f"frame {frame} comes after frame {self.prev_frame} (line {self.prev_line}); "
                "frames must be non-decreasing",
            )
        if frame != self.prev_frame:
            self.current = {}
        if agent in self.current:
            col, name = self.agent_col
            raise DataFormatError(
                self.path, line, col, name,
                f"duplicate row for frame {frame}, agent {agent} (first at line {self.current[agent]})",
            )
        self.current[agent] = line
        self.prev_frame = frame
        self.prev_line = line


def _check_clock(frame_step: int, dt: float) -> None:
    if isinstance(frame_step, bool) or int(frame_step) != frame_step or frame_step < 1:
        raise ValueError(f"frame_step must be an integer >= 1, got {frame_step!r}")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")


def _drop_short_tracks(
    frame: np.ndarray, agent: np.ndarray, min_track_length: int
) -> tuple[np.ndarray, int, int]:
    """Boolean keep mask (M,) for rows of agents with >= min_track_length rows; plus counts dropped."""
    if min_track_length <= 1 or agent.size == 0:
        return np.ones(agent.shape, dtype=bool), 0, 0
    ids, inverse, counts = np.unique(agent, return_inverse=True, return_counts=True)
    keep = counts[inverse] >= min_track_length
    return keep, int((counts < min_track_length).sum()), int((~keep).sum())


# --------------------------------------------------------------------------------------------------------------
# Standard 4-column format


def load_standard_file(
    path: str | Path, *, frame_step: int = 10, dt: float = 0.4, min_track_length: int = 1
) -> Recording:
    """Read one standard-format file (``frame_id ped_id x y``, whitespace separated, blank lines skipped).

    Args:
        path: the file.
        frame_step: frame ids per sample step; every frame id must be ``first_frame + k * frame_step``.
        dt: duration of one sample step [s].
        min_track_length: tracks with fewer rows are filtered out (and counted in the summary).

    Raises:
        ValueError: frame_step < 1 or dt not a positive finite number.
        DataError: a binary or non-UTF-8 file, or one without data rows.
        DataFormatError: missing or extra columns, non-numeric or non-finite values, non-integer or out-of-range
            ids, frames off the grid, decreasing frames, duplicate (frame, ped_id) rows.
    """
    path = Path(path)
    _check_clock(frame_step, dt)
    frames: list[int] = []
    agents: list[int] = []
    xy: list[tuple[float, float]] = []
    checker = _RowChecker(path, (1, STANDARD_COLUMNS[0]), (2, STANDARD_COLUMNS[1]))
    first_frame: int | None = None
    for lineno, raw in enumerate(io.StringIO(read_text(path), newline=None), start=1):
        tokens = raw.split()
        if not tokens:
            continue
        if len(tokens) < 4:
            col = len(tokens) + 1
            raise DataFormatError(
                path, lineno, col, STANDARD_COLUMNS[col - 1], f"missing (the line has {len(tokens)} of 4 columns)"
            )
        if len(tokens) > 4:
            raise DataFormatError(path, lineno, 5, "extra", f"unexpected extra column {tokens[4]!r}")
        frame = parse_int(path, lineno, 1, STANDARD_COLUMNS[0], tokens[0])
        agent = parse_int(path, lineno, 2, STANDARD_COLUMNS[1], tokens[1])
        x = parse_float(path, lineno, 3, STANDARD_COLUMNS[2], tokens[2])
        y = parse_float(path, lineno, 4, STANDARD_COLUMNS[3], tokens[3])
        checker.check(lineno, frame, agent)
        if first_frame is None:
            first_frame = frame
        elif (frame - first_frame) % frame_step:
            raise DataFormatError(
                path, lineno, 1, STANDARD_COLUMNS[0],
                f"frame {frame} is off the grid of {frame_step} frame ids per step (first frame {first_frame})",
            )
        frames.append(frame)
        agents.append(agent)
        xy.append((x, y))
    if not frames:
        raise DataError(path, "no data rows (expected lines 'frame_id ped_id x y')")
    frame_a = np.asarray(frames, dtype=np.int64)
    agent_a = np.asarray(agents, dtype=np.int64)
    xy_a = np.asarray(xy, dtype=float).reshape(-1, 2)
    keep, n_short, rows_short = _drop_short_tracks(frame_a, agent_a, min_track_length)
    summary = ReadSummary(
        source=str(path),
        n_rows=int(frame_a.size),
        n_rows_kept=int(keep.sum()),
        n_agents=int(np.unique(agent_a).size),
        n_agents_kept=int(np.unique(agent_a[keep]).size),
        agents_dropped_short=n_short,
        rows_dropped_short=rows_short,
        first_frame=frames[0] if frames else None,
        last_frame=frames[-1] if frames else None,
    )
    return Recording(
        frame=frame_a[keep], agent=agent_a[keep], xy=xy_a[keep], speed=None,
        frame_step=frame_step, dt=dt, source=str(path), summary=summary,
    )


def load_standard(
    paths: str | Path | Sequence[str | Path], *, frame_step: int = 10, dt: float = 0.4, min_track_length: int = 1
) -> tuple[Recording, ...]:
    """Read standard-format data from files and/or directories (every ``*.txt`` inside, sorted by name).

    Each file is its own recording (its own clock): windows never span two files.
    """
    if isinstance(paths, str | Path):
        paths = [paths]
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(q for q in p.glob("*.txt") if q.is_file())
            if not found:
                raise FileNotFoundError(f"no *.txt files in directory {p}")
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise FileNotFoundError(f"no such file or directory: {p}")
    return tuple(
        load_standard_file(f, frame_step=frame_step, dt=dt, min_track_length=min_track_length) for f in files
    )


# --------------------------------------------------------------------------------------------------------------
# Speedway CSV


def load_speedway(
    path: str | Path,
    *,
    classes: Sequence[str] | None = ("pedestrian",),
    min_track_length: int = 1,
    dt: float = 0.1,
    extra_columns: Sequence[str] = (),
    frame_order: str = "file",
) -> Recording:
    """Read a Speedway (BlueCity LiDAR) CSV: 10 Hz frames, speed converted from km/h to m/s.

    Args:
        path: the CSV file.
        classes: agent classes to keep (``None`` keeps all); rows of other classes are counted per class in the
            summary.
        min_track_length: tracks (of kept classes) with fewer rows are filtered out and counted.
        dt: duration of one frame [s] (10 Hz).
        extra_columns: further columns the header must hold, returned as strings in ``Recording.extra`` (e.g.
            ``paper_group`` of paper_tracks.csv); every recording carries each row's line (``Recording.line``).
        frame_order: "file" (a recording: frames never decrease down the file) or "track" (frames increase along
            each agent's rows, tracks may follow one another, as in paper_tracks.csv); the rows are returned sorted
            by frame (stably) either way.

    Raises:
        ValueError: dt not a positive finite number.
        DataError: a binary or non-UTF-8 file, or one without data rows (header only).
        DataFormatError: a missing header column, a short row, non-numeric or non-finite values, an empty class,
            out-of-range ids, decreasing frames, duplicate (frame, agent_id) rows.
    """
    path = Path(path)
    _check_clock(1, dt)
    if frame_order not in ("file", "track"):
        raise ValueError(f"frame_order must be 'file' or 'track', got {frame_order!r}")
    keep_classes = None if classes is None else set(classes)
    frames: list[int] = []
    agents: list[int] = []
    xy: list[tuple[float, float]] = []
    speeds: list[float] = []
    lines: list[int] = []
    extras: dict[str, list[str]] = {name: [] for name in extra_columns}
    all_agents: set[int] = set()
    rows_by_class: Counter[str] = Counter()
    agents_by_class: dict[str, set[int]] = {}
    n_rows = 0
    first_frame: int | None = None
    last_frame: int | None = None
    with io.StringIO(read_text(path), newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            raise DataFormatError(path, 1, 1, SPEEDWAY_COLUMNS[0], "empty file (no header)")
        header = [h.strip() for h in header]
        needed = (*SPEEDWAY_COLUMNS, *(c for c in extra_columns if c not in SPEEDWAY_COLUMNS))
        for name in needed:
            if name not in header:
                raise DataFormatError(path, 1, len(header) + 1, name, f"missing column {name!r} in the header")
        idx = {name: header.index(name) for name in needed}
        checker = _RowChecker(
            path, (idx["frame"] + 1, "frame"), (idx["agent_id"] + 1, "agent_id"), per_track=frame_order == "track"
        )
        for row in reader:
            lineno = reader.line_num
            if not row or all(not c.strip() for c in row):
                continue
            n_rows += 1
            for name in needed:
                if idx[name] >= len(row):
                    raise DataFormatError(
                        path, lineno, idx[name] + 1, name, f"missing (the row has {len(row)} of {len(header)} columns)"
                    )
            frame = parse_int(path, lineno, idx["frame"] + 1, "frame", row[idx["frame"]])
            agent = parse_int(path, lineno, idx["agent_id"] + 1, "agent_id", row[idx["agent_id"]])
            cls = row[idx["agent_class"]].strip()
            if not cls:
                raise DataFormatError(path, lineno, idx["agent_class"] + 1, "agent_class", "empty class")
            x = parse_float(path, lineno, idx["x_m"] + 1, "x_m", row[idx["x_m"]])
            y = parse_float(path, lineno, idx["y_m"] + 1, "y_m", row[idx["y_m"]])
            v = parse_float(path, lineno, idx["speed_kmh"] + 1, "speed_kmh", row[idx["speed_kmh"]])
            checker.check(lineno, frame, agent)
            first_frame = frame if first_frame is None else min(first_frame, frame)
            last_frame = frame if last_frame is None else max(last_frame, frame)
            all_agents.add(agent)
            if keep_classes is not None and cls not in keep_classes:
                rows_by_class[cls] += 1
                agents_by_class.setdefault(cls, set()).add(agent)
                continue
            frames.append(frame)
            agents.append(agent)
            xy.append((x, y))
            speeds.append(v * KMH_TO_MS)
            lines.append(lineno)
            for name, values in extras.items():
                values.append(row[idx[name]].strip())
    if n_rows == 0:
        raise DataError(path, "no data rows (the file holds only the header)")
    frame_a = np.asarray(frames, dtype=np.int64)
    agent_a = np.asarray(agents, dtype=np.int64)
    keep, n_short, rows_short = _drop_short_tracks(frame_a, agent_a, min_track_length)
    if frame_order == "track":  # rows sorted by frame, stably (each track's rows keep their order)
        order = np.argsort(frame_a, kind="stable")
        keep = order[keep[order]]  # (K,) indices of the kept rows, in frame order
    summary = ReadSummary(
        source=str(path),
        n_rows=n_rows,
        n_rows_kept=int(keep.sum()) if keep.dtype == bool else int(keep.size),
        n_agents=len(all_agents),
        n_agents_kept=int(np.unique(agent_a[keep]).size),
        rows_dropped_by_class=dict(sorted(rows_by_class.items())),
        agents_dropped_by_class={c: len(a) for c, a in sorted(agents_by_class.items())},
        agents_dropped_short=n_short,
        rows_dropped_short=rows_short,
        first_frame=first_frame,
        last_frame=last_frame,
    )
    return Recording(
        frame=frame_a[keep],
        agent=agent_a[keep],
        xy=np.asarray(xy, dtype=float).reshape(-1, 2)[keep],
        speed=np.asarray(speeds, dtype=float)[keep],
        frame_step=1,
        dt=dt,
        source=str(path),
        summary=summary,
        line=np.asarray(lines, dtype=np.int64)[keep],
        extra={name: np.asarray(values, dtype=str)[keep] for name, values in extras.items()},
        column={name: i + 1 for name, i in idx.items()},
    )
