"""Importing the Speedway recordings as published (pickled dicts in the paper authors' BlueCity example repository)
into the CSV the readers take, without running anything the file holds.

A published recording is a plain nested dict (as the authors' data_processing.py reads it):

    {object_id: {"class": CLASS, "frames": {frame: {"x": x_m, "y": y_m, "speed": speed_kmh, ...}, ...}}, ...}

CLASS is the tracker's class code: 10 pedestrian, 13 bicycle, below 10 a vehicle (`car` in the CSV); other codes
are written as `class_N`; a class that is already a string is kept. Speeds are in km/h (speed / per-frame
displacement is 36 on every track at 10 Hz). Optional per-frame keys `rotation`, `width` and `length` fill the
columns rotation_rad, width_m and length_m.

Safety: `load_plain_pickle` unpickles with an Unpickler whose find_class refuses every class, so only the built-in
containers and scalars of the pickle protocol can be read (dict, list, tuple, str, bytes, int, float, bool, None);
a file that refers to any class or function (which is how a pickle runs code) is a DataError naming it.
"""

from __future__ import annotations

import csv
import io
import math
import pickle
from pathlib import Path
from typing import Any

from mairl.data.readers import DataError

__all__ = ["CSV_COLUMNS", "import_speedway_pickle", "load_plain_pickle", "speedway_rows"]

CSV_COLUMNS = ("frame", "agent_id", "agent_class", "x_m", "y_m", "speed_kmh", "rotation_rad", "width_m", "length_m")
"""Columns of the written CSV (the layout of the shipped development data)."""

CLASS_NAMES = {10: "pedestrian", 13: "bicycle"}
"""Tracker class codes with a name; codes below 10 are vehicles (`car`)."""


class _RefusingUnpickler(pickle.Unpickler):
    """Refuses every class and function reference (the only way a pickle can run code)."""

    def find_class(self, module: str, name: str) -> Any:  # noqa: D102
        raise pickle.UnpicklingError(f"the file refers to {module}.{name}")


def load_plain_pickle(path: str | Path) -> Any:
    """The object of a pickle of plain built-in values. DataError for an unreadable file, a class or function
    reference (refused: nothing in the file may run code) or a file that is not a pickle."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise DataError(path, f"cannot read: {e.strerror}") from None
    try:
        return _RefusingUnpickler(io.BytesIO(data)).load()
    except pickle.UnpicklingError as e:
        msg = str(e)
        if msg.startswith("the file refers to"):
            raise DataError(path, f"{msg}; refusing to load classes or functions (nothing in a data file may run "
                            "code): only plain dicts, lists, numbers and strings are imported") from None
        raise DataError(path, f"not a pickle of plain values ({msg})") from None
    except (EOFError, ValueError, TypeError, IndexError, KeyError, MemoryError) as e:
        raise DataError(path, f"not a readable pickle ({type(e).__name__}: {e})") from None


def _class_name(code: Any) -> str:
    if isinstance(code, str) and not code.strip().lstrip("-").isdigit():
        return code.strip()
    n = int(code)
    return CLASS_NAMES.get(n, "car" if 0 <= n < 10 else f"class_{n}")


def _number(path: Path, where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DataError(path, f"{where}: expected a number, got {value!r}")
    if not math.isfinite(value):
        raise DataError(path, f"{where}: not a finite number ({value!r})")
    return float(value)


def _integer(path: Path, where: str, value: Any) -> int:
    try:
        n = int(value) if not isinstance(value, bool) else None
    except (TypeError, ValueError):
        n = None
    if n is None or (isinstance(value, float) and not value.is_integer()):
        raise DataError(path, f"{where}: expected an integer id, got {value!r}")
    return n


def speedway_rows(data: Any, path: str | Path = "<pickle>") -> list[tuple]:
    """The CSV rows (CSV_COLUMNS) of a published recording (see the module docstring), sorted by frame and agent.
    DataError naming the object and frame for anything that is not of that layout."""
    path = Path(path)
    if not isinstance(data, dict) or not data:
        raise DataError(path, f"expected a non-empty dict of objects, got {type(data).__name__}")
    rows = []
    for obj_id, obj in data.items():
        where = f"object {obj_id!r}"
        agent = _integer(path, where, obj_id)
        if not isinstance(obj, dict) or "frames" not in obj or "class" not in obj:
            raise DataError(path, f"{where}: expected a dict with 'class' and 'frames'")
        try:
            cls = _class_name(obj["class"])
        except (TypeError, ValueError):
            raise DataError(path, f"{where}: class {obj['class']!r} is neither a code nor a name") from None
        frames = obj["frames"]
        if not isinstance(frames, dict):
            raise DataError(path, f"{where}: 'frames' must be a dict of frame -> values")
        for frame_key, value in frames.items():
            at = f"{where}, frame {frame_key!r}"
            frame = _integer(path, at, frame_key)
            if not isinstance(value, dict) or not {"x", "y", "speed"} <= set(value):
                raise DataError(path, f"{at}: expected a dict with 'x', 'y' and 'speed'")
            extra = [_number(path, f"{at}: {k}", value[k]) if value.get(k) is not None else ""
                     for k in ("rotation", "width", "length")]
            rows.append((frame, agent, cls, _number(path, f"{at}: x", value["x"]),
                         _number(path, f"{at}: y", value["y"]), _number(path, f"{at}: speed", value["speed"]),
                         *extra))
    rows.sort(key=lambda r: (r[0], r[1]))
    return rows


def import_speedway_pickle(src: str | Path, dst: str | Path) -> int:
    """Convert a published Speedway pickle `src` into the CSV `dst` (CSV_COLUMNS); returns the number of rows."""
    rows = speedway_rows(load_plain_pickle(src), src)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    for r in rows:
        writer.writerow([r[0], r[1], r[2], *(f"{v:.4f}" if isinstance(v, float) else v for v in r[3:])])
    Path(dst).write_text(buf.getvalue())
    return len(rows)
