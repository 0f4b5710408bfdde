"""The built wheel is self-contained: installed outside the clone it ships the weights and the scenario files, and
`socnav run NAME` finds a shipped scenario by name from any directory."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w",
                           str(out), str(REPO)], capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        pytest.fail(f"pip wheel failed: {proc.stderr[-2000:]}")
    (whl,) = out.glob("socnav-*.whl")
    return whl


def test_the_wheel_holds_the_weights_and_every_scenario_file(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "mairl/weights/speedway_dense.json" in names
    shipped = {p.relative_to(REPO / "scenarios").as_posix() for p in (REPO / "scenarios").rglob("*.toml")}
    assert shipped and {f"socnav/scenario_files/{s}" for s in shipped} <= names


def test_installed_outside_the_clone_socnav_runs_a_shipped_scenario_by_name(wheel: Path, tmp_path: Path) -> None:
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
                   check=True, capture_output=True, timeout=300)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = dict(os.environ, PYTHONPATH=str(target))
    code = "import socnav, mairl; print(socnav.__file__); print(mairl.__file__)"
    where = subprocess.run([sys.executable, "-c", code], env=env, cwd=work, capture_output=True, text=True,
                           check=True).stdout.split()
    assert all(Path(w).is_relative_to(target) for w in where), where  # the installed copy, not the clone
    proc = subprocess.run([sys.executable, "-m", "socnav.cli", "run", "intersection_wes", "--planner", "goal_seek",
                           "--seeds", "0", "--no-counterfactual", "--no-progress", "--out", "runs/x"],
                          env=env, cwd=work, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    table = (work / "runs" / "x" / "episodes.csv").read_text().splitlines()
    assert len(table) == 2 and table[1].startswith("intersection_wes,0,goal_seek")
