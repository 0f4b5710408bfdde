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

Damaged files (edited by hand, a full disk, a copy cut short) never block a resume: when a run starts, a row file
that is not a row (not valid JSON, not the {"job": {"hash": HASH, ...}, "row": {...}} of its own name) is moved
aside to rows/HASH.json.corrupt with a warning naming both paths, and its job runs again. A run.json that is not a
job list is moved aside to run.json.corrupt (a warning again) and the job list is rebuilt from the row files and
the jobs of the command that runs; the same happens when run.json is missing while rows/ is not.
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
    "failure": {"unit": "category", "description": "'' or why the job failed (socnav.episode.FailureKind): "
                "planner_raised, planner_nan, "
                "predictor_error (the episode ended as planner_error), wall_clock (over --episode-timeout; no "
                "episode), crash (the simulation itself raised; no episode), worker_died (the job ended or tried to "
                "end the process running it: os._exit, sys.exit, a KeyboardInterrupt of its own, a C-level abort or "
                "a fatal signal; error names the exit code or signal; no episode)"},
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


class CorruptFileError(ValueError):
    """A file of a run directory does not hold what it should (the message names the file and what to do)."""


def _json_problem(path: Path) -> tuple[object, str]:
    """(the parsed JSON, '') or (None, what is wrong with the file)."""
    try:
        return json.loads(path.read_bytes().decode("utf-8")), ""
    except UnicodeDecodeError as exc:
        return None, f"is not UTF-8 text ({exc.reason} at byte {exc.start})"
    except json.JSONDecodeError as exc:
        return None, f"is not valid JSON ({exc})"
    except OSError as exc:
        return None, f"cannot be read ({exc.strerror or exc})"


def load_row_file(path: str | os.PathLike[str]) -> tuple[dict[str, Any] | None, str]:
    """(the document, '') of the row file `path`, or (None, what is wrong with it). A row file holds
    {"job": {"hash": its stem, "stem": ..., ...}, "row": {...}}."""
    path = Path(path)
    doc, problem = _json_problem(path)
    if problem:
        return None, problem
    if not (isinstance(doc, dict) and isinstance(doc.get("job"), dict) and isinstance(doc.get("row"), dict)):
        return None, 'does not hold a row (expected {"job": {...}, "row": {...}})'
    if doc["job"].get("hash") != path.stem or not isinstance(doc["job"].get("stem"), str):
        return None, f"holds the row of job {doc['job'].get('hash')!r}, not of job {path.stem!r} (its file name)"
    return doc, ""


def row_problem(path: str | os.PathLike[str]) -> str:
    """What is wrong with the row file `path` ('' when it is a row)."""
    return load_row_file(path)[1]


def run_problem(doc: object) -> str:
    """What is wrong with a parsed run.json ('' when it is a job list: {"jobs": [{"hash", "stem", ...}, ...]})."""
    if not isinstance(doc, dict) or not isinstance(doc.get("jobs"), list):
        return 'does not hold a job list (expected {"jobs": [...], ...})'
    for i, job in enumerate(doc["jobs"]):
        if not (isinstance(job, dict) and isinstance(job.get("hash"), str) and isinstance(job.get("stem"), str)):
            return f"jobs[{i}] is not a job (expected an object with 'hash' and 'stem')"
    return ""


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
        """run.json, or None before the first run. CorruptFileError when it is not a job list."""
        if not self.run_json.is_file():
            return None
        doc, problem = _json_problem(self.run_json)
        problem = problem or run_problem(doc)
        if problem:
            raise CorruptFileError(f"{self.run_json} {problem}: move it aside (the next `socnav run` into "
                                   f"{self.root} rebuilds it from {self.rows_dir})")
        return doc  # type: ignore[return-value]

    def quarantine(self, path: Path, problem: str) -> str:
        """Move the damaged file `path` to PATH.corrupt; the warning that says so."""
        aside = path.with_name(path.name + ".corrupt")
        os.replace(path, aside)
        return f"warning: {path} {problem}; moved it to {aside}"

    def check_files(self) -> list[str]:
        """Move every damaged row file and a damaged run.json aside (see the module docstring); the warnings. Call
        under the lock, before merge_jobs."""
        warnings = []
        if self.rows_dir.is_dir():
            for p in sorted(self.rows_dir.glob("*.json")):
                if not p.name.startswith(".") and (problem := row_problem(p)):
                    warnings.append(self.quarantine(p, problem) + ", and its job runs again")
        if self.run_json.is_file():
            doc, problem = _json_problem(self.run_json)
            if problem := problem or run_problem(doc):
                warnings.append(self.quarantine(self.run_json, problem)
                                + f"; the job list is rebuilt from {self.rows_dir} and this command's jobs")
        return warnings

    def jobs_of_rows(self) -> list[dict[str, Any]]:
        """The jobs of the (valid) row files, by stem."""
        by_stem: dict[str, dict[str, Any]] = {}
        for p in sorted(self.rows_dir.glob("*.json")) if self.rows_dir.is_dir() else ():
            doc, _ = load_row_file(p) if not p.name.startswith(".") else (None, "")
            if doc is not None:
                by_stem.setdefault(doc["job"]["stem"], doc["job"])
        return [by_stem[k] for k in sorted(by_stem)]

    def merge_jobs(self, jobs: Sequence[Mapping[str, Any]], meta: Mapping[str, Any]) -> list[dict[str, Any]]:
        """Merge this invocation's jobs (dicts with at least 'hash' and 'stem') into run.json and write it.

        A directory accumulates grids: jobs of earlier invocations stay (a second `socnav run` with another planner
        into the same DIR adds its jobs). A job with the stem of an earlier one but another hash (the scenario file,
        the counterfactual switch, the package version or the shipped weights changed) replaces it, and the old
        row is removed, so no (scenario, planner, predictor, crowd, seed) appears twice. Without a run.json (a
        first run, or one moved aside by check_files) the jobs of the row files that this invocation does not name
        follow its jobs, by stem. Returns the merged job list."""
        run = self.load_run()
        new_by_stem = {j["stem"]: dict(j) for j in jobs}
        merged: list[dict[str, Any]] = []
        superseded: list[str] = []
        if run is None:
            merged = list(new_by_stem.values())
            for old in self.jobs_of_rows():
                new = new_by_stem.get(old["stem"])
                if new is None:
                    merged.append(old)
                elif new["hash"] != old["hash"]:
                    superseded.append(old["hash"])
        else:
            for old in run["jobs"]:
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
        """The row of finished job `job_hash`. CorruptFileError when its file is not a row."""
        path = self.rows_dir / f"{job_hash}.json"
        doc, problem = load_row_file(path)
        if doc is None:
            raise CorruptFileError(f"{path} {problem}: delete it (or run `socnav run` again, which moves it aside) "
                                   "and that job runs again")
        return doc["row"]

    # -- the table ----------------------------------------------------------------------------------------------

    def write_table(self, jobs: Sequence[Mapping[str, Any]], thresholds: MetricThresholds) -> tuple[Path, Path]:
        """Rebuild episodes.csv (and its sidecar) from the rows of the finished `jobs`, in their order."""
        done = self.finished()
        rows = [self.read_row(j["hash"]) for j in jobs if j["hash"] in done]
        return write_episode_table(self.table, rows, thresholds)
