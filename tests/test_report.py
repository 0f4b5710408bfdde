"""The one report writer (mairl.report.write_report): metrics.json starts with the command and the versions,
table.md, side files and figures drawn by callables; matplotlib is imported only when there are figures."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mairl.report import jsonable, write_report


def test_metrics_start_with_the_command_and_versions_and_keep_the_document(tmp_path: Path) -> None:
    drawn = []

    def draw(path: Path) -> None:
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots()
        ax.plot([0, 1], [0, 1])
        fig.savefig(path)
        plt.close(fig)
        drawn.append(path)

    paths = write_report(tmp_path / "out", command="exp --x 1", versions={"mairl": "9.9", "socnav": "8.8"},
                         document={"socnav_version": "placed", "results": {"ade": 0.5}}, table="# T\n",
                         files={"timing.json": "{}\n", "README.md": "hello\n"}, figures={"fig.png": draw})
    doc = json.loads(paths["metrics"].read_text())
    assert list(doc) == ["command", "mairl_version", "socnav_version", "results"]
    assert doc["command"] == "exp --x 1" and doc["mairl_version"] == "9.9"
    assert doc["socnav_version"] == "placed"  # a version the document places itself is kept
    assert paths["table"].read_text() == "# T\n"
    assert paths["readme"].read_text() == "hello\n" and paths["timing"].read_text() == "{}\n"
    assert drawn == [tmp_path / "out" / "fig.png"] and paths["fig"].stat().st_size > 500


def test_a_document_naming_another_command_is_refused_before_anything_is_written(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="'other'.*'exp'"):
        write_report(tmp_path / "out", command="exp", versions={}, document={"command": "other"}, table="")
    assert not (tmp_path / "out").exists()


def test_jsonable_turns_numpy_values_into_plain_json() -> None:
    doc = jsonable({"a": np.float64(0.25), "b": np.int64(3), "c": np.array([1.0, np.nan]), 4: (np.inf,)})
    assert doc == {"a": 0.25, "b": 3, "c": [1.0, None], "4": [None]}
    assert type(doc["b"]) is int
    json.dumps(doc, allow_nan=False)


def test_importing_the_writer_does_not_import_matplotlib() -> None:
    code = "import sys, mairl.report, mairl.evaluate_report; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
