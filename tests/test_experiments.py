"""The experiments above the library (experiments/): no module of mairl or socnav imports them, each is a script
with a docstring and an argparse --help, and the simulator calibration never writes into the packages."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest

from experiments import (
    calibrate_noise,
    calibrate_sim_cov,
    dev_goals,
    dev_predict,
    fit_crowd,
    paper,
    parked_robot,
    summarize_planners,
)

REPO = Path(__file__).resolve().parents[1]
SCRIPTS = {"paper": paper, "calibrate_sim_cov": calibrate_sim_cov, "dev_predict": dev_predict,
           "summarize_planners": summarize_planners, "fit_crowd": fit_crowd, "parked_robot": parked_robot,
           "calibrate_noise": calibrate_noise, "dev_goals": dev_goals}


def imported_names(path: Path) -> set[str]:
    """Every module an import statement of the file names (inside functions too)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module)
    return out


def test_no_module_of_mairl_or_socnav_imports_the_experiments() -> None:
    files = [f for pkg in ("mairl", "socnav") for f in (REPO / pkg).rglob("*.py")]
    assert len(files) > 40
    for f in files:
        bad = {m for m in imported_names(f) if m.split(".")[0] == "experiments"}
        assert not bad, f"{f}: imports {sorted(bad)}"
    assert not (REPO / "mairl" / "paper.py").exists()


def test_the_walker_sees_an_import_inside_a_function(tmp_path: Path) -> None:
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from experiments.paper import main\n    import experiments.dev_predict\n")
    assert imported_names(f) == {"experiments.paper", "experiments.dev_predict"}


def test_every_script_in_experiments_is_covered_and_has_a_docstring_and_help(capsys) -> None:
    names = {f.stem for f in (REPO / "experiments").glob("*.py") if f.stem != "__init__"}
    assert names == set(SCRIPTS)
    for name, module in SCRIPTS.items():
        assert module.__doc__ and f"experiments/{name}.py" in module.__doc__, name
        with pytest.raises(SystemExit) as info:
            module.main(["--help"])
        assert info.value.code == 0
        assert f"usage: experiments/{name}.py" in capsys.readouterr().out


@pytest.mark.parametrize("flag", ["--out-weights", "--out"])
@pytest.mark.parametrize("package", ["mairl", "socnav"])
def test_calibration_refuses_to_write_into_a_package(tmp_path: Path, capsys, flag: str, package: str) -> None:
    target = REPO / package / "weights" / "calibrated.json"
    argv = ["--seeds", "20:21", "--out", str(tmp_path / "scales.json"), "--out-weights", str(tmp_path / "w.json")]
    argv[argv.index(flag) + 1] = str(target)
    with pytest.raises(SystemExit) as info:
        calibrate_sim_cov.main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {flag}" in err and "inside the package directory" in err and str(target) in err
    assert not target.exists() and not (tmp_path / "scales.json").exists()


def test_calibration_refuses_a_symlink_into_the_package(tmp_path: Path, capsys) -> None:
    link = tmp_path / "weights_dir"
    link.symlink_to(REPO / "mairl" / "weights", target_is_directory=True)
    with pytest.raises(SystemExit) as info:
        calibrate_sim_cov.main(["--out", str(tmp_path / "s.json"), "--out-weights", str(link / "speedway_dense.json")])
    assert info.value.code == 2
    assert "argument --out-weights" in capsys.readouterr().err


def test_calibration_has_no_option_that_writes_the_shipped_file() -> None:
    options = {o for a in calibrate_sim_cov.build_parser()._actions for o in a.option_strings}
    assert "--write-weights" not in options
    assert {"--out", "--out-weights", "--weights", "--seeds", "--scenarios"} <= options


@pytest.mark.parametrize(("seeds", "message"), [("20", "expected A:B"), ("5:5", "0 <= A < B"), ("-1:2", "0 <= A")])
def test_calibration_bad_seeds_name_the_argument(tmp_path: Path, capsys, seeds: str, message: str) -> None:
    with pytest.raises(SystemExit) as info:
        calibrate_sim_cov.main([f"--seeds={seeds}", "--out", str(tmp_path / "s.json")])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "argument --seeds" in err and message in err


def test_calibrated_weights_are_a_copy_with_the_scales_in_the_provenance() -> None:
    base = json.loads((REPO / "mairl" / "weights" / "speedway_dense.json").read_text())
    before = json.dumps(base, sort_keys=True)
    scale = [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]
    doc = calibrate_sim_cov.weights_document(base, scale, [10, 10, 2], "0:1", ["intersection_wes"], "cmd")
    assert json.dumps(base, sort_keys=True) == before  # the base document is not modified
    assert doc["provenance"]["sim_cov_scale"] == scale
    assert doc["provenance"]["sim_cov_scale_fit"].startswith("cmd: ") and "[10, 10, 2]" in doc["provenance"][
        "sim_cov_scale_fit"]
    assert {k: v for k, v in doc.items() if k != "provenance"} == {k: v for k, v in base.items() if k != "provenance"}


def test_planner_summary_counts_outcomes_and_collisions(tmp_path: Path, capsys) -> None:
    run = tmp_path / "run"
    run.mkdir()
    header = ("planner,predictor,crowd,outcome,collisions,collisions_at_fault,time_to_goal_s,personal_time_s,"
              "intimate_time_s,min_clearance_m,plan_time_median_ms")
    rows = ["mpc,cv,mairl,success,0,0,20,1.0,0.0,0.5,4", "mpc,cv,mairl,collision,2,1,nan,3.0,1.0,0.1,6",
            "goal_seek,none,mairl,success,0,0,10,0.0,0.0,1.0,1", "mpc,cv,orca,timeout,0,0,nan,0.0,0.0,1.0,4",
            "mpc,cv,orca,failed,0,0,nan,0.0,0.0,1.0,4"]
    (run / "episodes.csv").write_text("\n".join([header, *rows]) + "\n")
    assert summarize_planners.main([str(run), "--crowd", "mairl"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[2] == "| mpc | cv | 2 | 1/2 | 1 | 2 (1) | 2.00 | 0.50 | 0.300 | 20.0 | 5.00 | 0 | 0 |"
    assert lines[3].startswith("| goal_seek | none | 1 | 1/1 | 0 | 0 (0) |")
    assert summarize_planners.main([str(run)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[2].startswith("| mpc | cv | 4 | 1/4 | 1 | 2 (1) |") and lines[2].endswith("| 1 | 1 |")
    with pytest.raises(SystemExit):
        summarize_planners.main([str(run), "--crowd", "social_force"])
    assert "no episodes of crowd 'social_force'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        summarize_planners.main([str(tmp_path / "nowhere")])
    assert info.value.code == 2
    assert "no episodes.csv" in capsys.readouterr().err


@pytest.mark.parametrize("jobs", ["0", "-2"])
def test_calibration_bad_jobs_name_the_argument(tmp_path: Path, capsys, jobs: str) -> None:
    with pytest.raises(SystemExit) as info:
        calibrate_sim_cov.main([f"--jobs={jobs}", "--out", str(tmp_path / "s.json")])
    assert info.value.code == 2
    assert "argument --jobs" in capsys.readouterr().err
    assert not (tmp_path / "s.json").exists()
