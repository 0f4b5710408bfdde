"""`mairl data import-speedway`: a published Speedway pickle (plain dicts) becomes the CSV the readers take, and a
pickle that refers to any class or function is refused without running it."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from mairl.cli import main
from mairl.data.pickles import import_speedway_pickle, load_plain_pickle
from mairl.data.readers import KMH_TO_MS, DataError, load_speedway


def recording() -> dict:
    """Two pedestrians walking east at 1.2 m/s (4.32 km/h) for 5 frames, and one car (class 3) standing."""
    peds = {str(100 + i): {"class": 10, "frames": {f: {"x": 0.12 * f, "y": float(i), "speed": 4.32} for f in range(5)}}
            for i in range(2)}
    car = {"777": {"class": 3, "frames": {f: {"x": 5.0, "y": -2.0, "speed": 0.0, "rotation": 0.5, "width": 1.8,
                                              "length": 4.2} for f in range(3)}}}
    return peds | car


def test_a_published_pickle_becomes_a_csv_that_the_speedway_reader_reads_back(tmp_path: Path) -> None:
    src, dst = tmp_path / "trajectory.pkl", tmp_path / "speedway.csv"
    src.write_bytes(pickle.dumps(recording()))
    assert import_speedway_pickle(src, dst) == 13
    assert dst.read_text().splitlines()[0] == ("frame,agent_id,agent_class,x_m,y_m,speed_kmh,rotation_rad,width_m,"
                                               "length_m")
    peds = load_speedway(dst)  # pedestrians only (the default)
    assert sorted(set(peds.agent.tolist())) == [100, 101] and peds.frame.shape == (10,)
    np.testing.assert_allclose(peds.speed, 4.32 * KMH_TO_MS)  # km/h in the file, m/s from the reader
    mine = peds.xy[peds.agent == 101]
    np.testing.assert_allclose(mine, np.stack([0.12 * np.arange(5), np.ones(5)], axis=1), atol=1e-4)
    everyone = load_speedway(dst, classes=None)
    assert everyone.summary.n_agents == 3 and "car" in dst.read_text()


def test_a_pickle_that_refers_to_a_class_is_refused_without_running_it(tmp_path: Path) -> None:
    ran = tmp_path / "ran"

    class Evil:
        def __reduce__(self):
            return (Path.touch, (ran,))

    src = tmp_path / "evil.pkl"
    src.write_bytes(pickle.dumps({"1": {"class": 10, "frames": {0: Evil()}}}))
    with pytest.raises(DataError, match=r"refers to pathlib\.Path\.touch; refusing to load classes or functions"):
        load_plain_pickle(src)
    assert not ran.exists()  # nothing in the file ran
    arr = tmp_path / "numpy.pkl"
    arr.write_bytes(pickle.dumps({"1": {"class": 10, "frames": {0: {"x": np.float64(1.0), "y": 0.0, "speed": 1.0}}}}))
    with pytest.raises(DataError, match="refers to numpy"):
        load_plain_pickle(arr)


@pytest.mark.parametrize(("data", "words"), [
    ([1, 2], "expected a non-empty dict of objects"),
    ({"abc": {"class": 10, "frames": {}}}, "object 'abc': expected an integer id"),
    ({"1": {"frames": {}}}, "object '1': expected a dict with 'class' and 'frames'"),
    ({"1": {"class": 10, "frames": {0: {"x": 1.0, "y": 2.0}}}}, "frame 0: expected a dict with 'x', 'y' and 'speed'"),
    ({"1": {"class": 10, "frames": {0: {"x": float("nan"), "y": 2.0, "speed": 1.0}}}}, "frame 0: x: not a finite"),
])
def test_a_pickle_of_another_layout_is_an_error_naming_the_object_and_frame(data, words: str, tmp_path: Path) -> None:
    src = tmp_path / "x.pkl"
    src.write_bytes(pickle.dumps(data))
    with pytest.raises(DataError, match=words):
        import_speedway_pickle(src, tmp_path / "x.csv")


def test_the_command_line_converts_and_reports_bad_files_in_one_line(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    src = tmp_path / "trajectory.pkl"
    src.write_bytes(pickle.dumps(recording()))
    assert main(["data", "import-speedway", str(src), str(tmp_path / "out.csv")]) == 0
    assert "13 rows, 3 objects, frames 0..4" in capsys.readouterr().out
    (tmp_path / "junk.pkl").write_bytes(b"not a pickle at all")
    with pytest.raises(SystemExit) as info:
        main(["data", "import-speedway", str(tmp_path / "junk.pkl"), str(tmp_path / "o.csv")])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "argument IN.pkl:" in err and "junk.pkl" in err and "Traceback" not in err
