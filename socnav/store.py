"""Results on disk: atomic writes, one row per episode, resume after any interruption (even kill -9).

Layout of a run directory DIR (`RunStore`):

    DIR/run.json               the job list (every job's identity and hash), versions, thresholds, the command
    DIR/episodes/STEM.npz      one episode's arrays (socnav.episode.save_episode), STEM.json its other fields
    DIR/rows/HASH.json         the episode's row (identification columns, every metric, the failure reason);
                               its existence is what marks job HASH as finished
    DIR/episodes.csv           the table, one row per finished job in job-list order, regenerated from rows/
    DIR/episodes.units.json    units and descriptions of the columns, and the metric thresholds
    DIR/.lock                  held (flock) while a run writes the directory

Why a kill cannot lose, repeat or truncate anything: every file is written to a hidden temporary file in the
directory it belongs to and renamed into place (os.replace, atomic on POSIX), so a file either exists complete or
not at all. A job writes its episode files first and its row last: the row is the commit record. A job killed
before its row was renamed is not finished and runs again on resume (overwriting its episode files with the same
content); a job with a row is never run again. The CSV is never appended to: it is rebuilt from rows/ when a run
starts (so it is current after a kill) and when it ends, and replaced atomically. Leftover temporary files of a
killed run are removed when the next run takes the lock.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import io
import json
import math
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from socnav.episode import Episode, episode_paths, save_episode
from socnav.metrics import MetricThresholds, units

ID_UNITS: dict[str, dict[str, str]] = {
    "scenario": {"unit": "", "description": "scenario name"},
    "seed": {"unit": "", "description": "episode seed"},
    "planner": {"unit": "", "description": "robot planner (registered name or package.module:Class)"},
    "predictor": {"unit": "", "description": "predictor the planner used ('none': no forecasts)"},
    "crowd": {"unit": "", "description": "crowd model"},
    "duration_s": {"unit": "s", "description": "simulated time of the episode"},
    "spawn_delayed": {"unit": "count", "description": "pedestrians whose spawn waited for a free start"},
    "num_pedestrians": {"unit": "count", "description": "pedestrians of the episode (spawned or not)"},
    "error": {"unit": "", "description": "message of a failure ('' otherwise)"},
    "failure": {"unit": "category", "description": "'' or why the job failed: planner_raised, planner_nan, "
                "predictor_error (the episode ended as planner_error), wall_clock (over --episode-timeout; no "
                "episode), crash (the simulation itself raised; no episode)"},
    "wall_time_s": {"unit": "s", "description": "wall-clock time of the job (counterfactual, episode, metrics)"},
    "job": {"unit": "", "description": "job hash (socnav.batch.JobSpec.hash): the row file rows/HASH.json"},
    "episode": {"unit": "", "description": "episode file, relative to the table ('' when the job failed without "
                "an episode)"},
}
"""Units of the non-metric columns of episodes.csv."""

RUN_FORMAT = 1
"""Version of the run.json layout."""


def write_atomic(path: str | os.PathLike[str], data: str | bytes, *, fsync: bool = True) -> Path:
    """Write `data` to `path` through a hidden temporary file in the same directory and os.replace: readers (and a
    resumed run after a kill) see the old file or the complete new one, never a part. fsync before the rename makes
    the file survive a power loss too, not just a killed process."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with tmp.open("wb") as fh:
        fh.write(data.encode() if isinstance(data, str) else data)
        if fsync:
            fh.flush()
            os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path


_write_atomic = write_atomic  # the name used before the run store existed


def format_value(value: object) -> str:
    """CSV text of one value: floats with 6 significant digits ('nan', 'inf' as such), others as str."""
    if isinstance(value, float):
        return repr(value) if math.isinf(value) or math.isnan(value) else f"{value:.6g}"
    return str(value)


def column_units(columns: Sequence[str]) -> dict[str, dict[str, str]]:
    """unit and description of each column (identification columns and registered metrics)."""
    known = ID_UNITS | units()
    return {c: known.get(c, {"unit": "", "description": ""}) for c in columns}


def write_episode_table(path: str | os.PathLike[str], rows: Sequence[Mapping[str, object]],
                        thresholds: MetricThresholds) -> tuple[Path, Path]:
    """Write rows (in column order; the columns are the union of the rows' keys in first-seen order, a missing
    value is written as '') to `path` (episodes.csv) and the units sidecar `path` with suffix .units.json:
    {"columns": {name: {"unit", "description"}}, "thresholds": {...}}. Both atomically. Returns both paths."""
    path = Path(path)
    columns: list[str] = list(dict.fromkeys(c for r in rows for c in r)) if rows else list(ID_UNITS)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(columns)
    for r in rows:
        writer.writerow([format_value(r[c]) if c in r else "" for c in columns])
    write_atomic(path, buf.getvalue())
    sidecar = {"columns": column_units(columns), "thresholds": thresholds.to_dict()}
    side = path.with_name(path.stem + ".units.json")
    write_atomic(side, json.dumps(sidecar, indent=1) + "\n")
    return path, side


def read_episode_table(path: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """Rows of an episodes.csv with numbers as floats (columns whose unit in the sidecar is neither '' nor
    'category'; 'seed' as int), the rest as strings."""
    path = Path(path)
    side = path.with_name(path.stem + ".units.json")
    col_units = json.loads(side.read_text())["columns"] if side.is_file() else column_units([])
    rows = []
    with path.open(newline="") as fh:
        for raw in csv.DictReader(fh):
            row: dict[str, Any] = {}
            for k, v in raw.items():
                unit = col_units.get(k, {}).get("unit", "")
                if k == "seed":
                    row[k] = int(v)
                elif unit not in ("", "category"):
                    row[k] = float(v) if v != "" else math.nan
                else:
                    row[k] = v
            rows.append(row)
    return rows


class RunBusyError(RuntimeError):
    """Another process holds the run directory's lock."""


class RunStore:
    """One run directory (see the module docstring). Methods that write are safe against a kill at any point."""

    def __init__(self, root: str | os.PathLike[str]) -> None:
        self.root = Path(root)
        self.episodes_dir = self.root / "episodes"
        self.rows_dir = self.root / "rows"
        self.run_json = self.root / "run.json"
        self.table = self.root / "episodes.csv"

    # -- the lock and leftovers ---------------------------------------------------------------------------------

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold DIR/.lock (flock, released by the kernel when the holder dies, even by kill -9)."""
        self.root.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.root / ".lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise RunBusyError(f"{self.root} is being written by another socnav run") from None
            yield
        finally:
            os.close(fd)

    def clean_temporaries(self) -> list[Path]:
        """Remove the temporary files (and episode staging directories) a killed run left. Call under the lock."""
        removed = []
        for d in (self.root, self.episodes_dir, self.rows_dir):
            if not d.is_dir():
                continue
            for p in d.iterdir():
                if p.name.startswith(".") and p.name.endswith(".tmp"):
                    p.unlink(missing_ok=True)
                    removed.append(p)
                elif p.name.startswith(".staging-") and p.is_dir():
                    shutil.rmtree(p, ignore_errors=True)
                    removed.append(p)
        return removed

    # -- the job list -------------------------------------------------------------------------------------------

    def load_run(self) -> dict[str, Any] | None:
        """run.json, or None before the first run."""
        return json.loads(self.run_json.read_text()) if self.run_json.is_file() else None

    def merge_jobs(self, jobs: Sequence[Mapping[str, Any]], meta: Mapping[str, Any]) -> list[dict[str, Any]]:
        """Merge this invocation's jobs (dicts with at least 'hash' and 'stem') into run.json and write it.

        A directory accumulates grids: jobs of earlier invocations stay (a second `socnav run` with another planner
        into the same DIR adds its jobs). A job with the stem of an earlier one but another hash (the scenario file,
        the counterfactual switch, the package version or the shipped weights changed) replaces it, and the old
        row is removed, so no (scenario, planner, predictor, crowd, seed) appears twice. Returns the merged job
        list."""
        previous = (self.load_run() or {}).get("jobs", [])
        new_by_stem = {j["stem"]: dict(j) for j in jobs}
        merged: list[dict[str, Any]] = []
        superseded: list[str] = []
        for old in previous:
            new = new_by_stem.pop(old["stem"], None)
            if new is None:
                merged.append(old)
            else:
                merged.append(new)
                if new["hash"] != old["hash"]:
                    superseded.append(old["hash"])
        merged.extend(new_by_stem.values())
        doc = {"format": RUN_FORMAT, **meta, "jobs": merged}
        write_atomic(self.run_json, json.dumps(doc, indent=1, allow_nan=True) + "\n")
        for h in superseded:  # after run.json no longer names them
            (self.rows_dir / f"{h}.json").unlink(missing_ok=True)
        return merged

    def update_run(self, **fields: Any) -> None:
        """Set top-level fields of run.json (e.g. the summary at the end of a run)."""
        doc = self.load_run() or {"format": RUN_FORMAT, "jobs": []}
        doc.update(fields)
        write_atomic(self.run_json, json.dumps(doc, indent=1, allow_nan=True) + "\n")

    def finished(self) -> set[str]:
        """Hashes of the jobs with a row (finished, successfully or as a recorded failure)."""
        if not self.rows_dir.is_dir():
            return set()
        return {p.stem for p in self.rows_dir.glob("*.json") if not p.name.startswith(".")}

    # -- one job's files ----------------------------------------------------------------------------------------

    def episode_path(self, stem: str) -> str:
        """The episode column: the .npz path relative to DIR."""
        return f"episodes/{stem}.npz"

    def write_episode(self, stem: str, episode: Episode) -> str:
        """Save the episode into a staging directory, then rename its .npz and .json into episodes/. Returns the
        episode column value."""
        self.episodes_dir.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".staging-{os.getpid()}-", dir=self.episodes_dir))
        try:
            npz, js = save_episode(episode, staging / stem)
            self._commit_staged(stem, npz, js)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
        return self.episode_path(stem)

    def write_episode_bytes(self, stem: str, npz: bytes, js: str) -> str:
        """Like write_episode, from the bytes of a saved episode (made on another machine)."""
        final_npz, final_js = episode_paths(self.episodes_dir / stem)
        write_atomic(final_npz, npz)
        write_atomic(final_js, js)
        return self.episode_path(stem)

    def _commit_staged(self, stem: str, npz: Path, js: Path) -> None:
        final_npz, final_js = episode_paths(self.episodes_dir / stem)
        for staged, final in ((npz, final_npz), (js, final_js)):
            with staged.open("rb") as fh:
                os.fsync(fh.fileno())
            os.replace(staged, final)

    def write_row(self, job: Mapping[str, Any], row: Mapping[str, Any]) -> Path:
        """Commit a finished job: rows/HASH.json with the job and its row. Write the episode files first."""
        doc = {"job": dict(job), "row": dict(row)}
        return write_atomic(self.rows_dir / f"{job['hash']}.json", json.dumps(doc, allow_nan=True) + "\n")

    def read_row(self, job_hash: str) -> dict[str, Any]:
        return json.loads((self.rows_dir / f"{job_hash}.json").read_text())["row"]

    # -- the table ----------------------------------------------------------------------------------------------

    def write_table(self, jobs: Sequence[Mapping[str, Any]], thresholds: MetricThresholds) -> tuple[Path, Path]:
        """Rebuild episodes.csv (and its sidecar) from the rows of the finished `jobs`, in their order."""
        done = self.finished()
        rows = [self.read_row(j["hash"]) for j in jobs if j["hash"] in done]
        return write_episode_table(self.table, rows, thresholds)
