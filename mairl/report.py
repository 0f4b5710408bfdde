"""The one report writer of the experiments: ``metrics.json`` + ``table.md`` + figures (+ side files) in one folder.

Used by ``mairl evaluate`` (:mod:`mairl.evaluate_report`), ``socnav realism`` (:mod:`socnav.realism`) and the
paper experiment (``experiments/paper.py``); each caller keeps its own content (the document, the table, what each
figure draws). The writer owns the layout: ``metrics.json`` always starts with the command that made it and the
versions of the packages involved, figures are drawn with matplotlib's Agg backend (imported here lazily, only
when there are figures, so :mod:`mairl` stays importable without matplotlib).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

__all__ = ["jsonable", "write_report"]

FigureFn = Callable[[Path], None]
"""Draws one figure into the given path (a .png)."""


def jsonable(x: object) -> object:
    """Plain JSON types: numpy scalars and arrays to Python numbers and lists, non-finite floats to None."""
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.floating):
        return jsonable(float(x))
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [jsonable(v) for v in x]
    return x


def _metrics_text(command: str, versions: Mapping[str, str], document: Mapping[str, object], indent: int,
                  default: Callable[[object], object] | None) -> str:
    if "command" in document and document["command"] != command:
        raise ValueError(f"write_report: the document's command {document['command']!r} differs from {command!r}")
    body = {k: v for k, v in document.items() if k != "command"}
    head: dict[str, object] = {"command": command}
    for name, version in versions.items():  # a version the document already places stays where it is
        key = f"{name}_version"
        if key not in body:
            head[key] = version
    return json.dumps(head | body, indent=indent, default=default) + "\n"


def write_report(
    out_dir: str | Path,
    *,
    command: str,
    versions: Mapping[str, str],
    document: Mapping[str, object],
    table: str,
    figures: Mapping[str, FigureFn] | None = None,
    files: Mapping[str, str] | None = None,
    indent: int = 2,
    json_default: Callable[[object], object] | None = None,
) -> dict[str, Path]:
    """Write ``out_dir/metrics.json`` ({"command", "<name>_version"..., **document}), ``out_dir/table.md``, the text
    ``files`` ({file name: content}, e.g. timing.json, README.md) and the ``figures`` ({file name: draw(path)}).

    versions: {package name: version}, stored as ``<name>_version`` right after the command unless ``document``
    already holds that key. indent / json_default: as json.dumps. Returns {"metrics", "table", then each file and
    figure name without its suffix, lower case: path}. Raises ValueError when ``document`` names another command.
    """
    out = Path(out_dir)
    metrics = _metrics_text(command, versions, document, indent, json_default)  # before anything is written
    out.mkdir(parents=True, exist_ok=True)
    paths = {"metrics": out / "metrics.json", "table": out / "table.md"}
    paths["metrics"].write_text(metrics)
    paths["table"].write_text(table)
    for name, text in (files or {}).items():
        paths[Path(name).stem.lower()] = out / name
        paths[Path(name).stem.lower()].write_text(text)
    if figures:
        import matplotlib

        matplotlib.use("Agg")
        for name, draw in figures.items():
            paths[Path(name).stem.lower()] = out / name
            draw(out / name)
    return paths
