"""Speedway scenes fitted on both recordings' training windows (one intersection, one LiDAR frame): the test windows
are unchanged, no training window comes from any recording's test part, and both recordings share a frame key."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mairl.data import SPEEDWAY_TRAINING, development_splits, speedway_splits
from mairl.goals import frame_key

REPO = Path(__file__).resolve().parents[1]
CUT = {"dense": 264, "small": 240}  # first test frame of each recording (tests/test_windows.py)
FILE = {"dense": "speedway_20240325-145445.csv", "small": "speedway_20240323-134059.csv"}


@pytest.fixture(scope="module")
def speedway_dir():
    d = Path(os.environ.get("SOCNAV_DATA", REPO.parent / "shared" / "data")) / "speedway"
    if not d.is_dir():
        pytest.skip(f"shared data not found at {d} (set SOCNAV_DATA to the shared data directory)")
    return d


def _keys(windows):
    return {(Path(w.source).name, int(w.frame[0])) for w in windows}


def test_both_recordings_share_one_frame_key():
    assert frame_key("/data/speedway/speedway_20240325-145445.csv") == "speedway"
    assert frame_key("speedway_20240323-134059") == "speedway"
    assert frame_key("paper_tracks.csv") == "paper_tracks"  # not a recording of the shared clock
    assert frame_key("crowds_zara02_train.txt") == "zara"  # the UCY frames as before


def test_pooled_training_adds_the_other_recordings_training_windows_only(speedway_dir):
    own = {s.name: s for s in speedway_splits(speedway_dir)}  # the default
    both = {s.name: s for s in speedway_splits(speedway_dir, training="both")}
    assert set(both) == {"dense", "small"} and SPEEDWAY_TRAINING == ("own", "both")
    for name, other in (("dense", "small"), ("small", "dense")):
        b, o = both[name], own[name]
        assert _keys(b.test) == _keys(o.test) and len(b.test) == len(o.test)  # scored windows unchanged
        assert len(b.train) == len(o.train) + len(own[other].train)
        assert _keys(b.train) == _keys(o.train) | _keys(own[other].train)
        first = [(Path(w.source).name, int(w.frame[0])) for w in list(b.train)[:len(o.train)]]
        assert first == [(Path(w.source).name, int(w.frame[0])) for w in o.train]  # its own windows first
        for w in b.train:  # every training window lies before its own recording's test cut
            rec = next(k for k, f in FILE.items() if Path(w.source).name == f)
            assert w.frame[-1] < CUT[rec]
        assert not _keys(b.train) & (_keys(both["dense"].test) | _keys(both["small"].test))
        assert "same intersection" in b.protocol and len(b.reads) == 2


def test_pooled_development_sets_fit_on_both_and_score_their_own(speedway_dir):
    own = {s.name: s for s in development_splits(speedway_dir.parent)}
    both = {s.name: s for s in development_splits(speedway_dir.parent, speedway_training="both")}
    assert _keys(both["ethucy-dev"].train) == _keys(own["ethucy-dev"].train)
    for name, other in (("dense-dev", "small-dev"), ("small-dev", "dense-dev")):
        assert _keys(both[name].test) == _keys(own[name].test)
        assert _keys(both[name].train) == _keys(own[name].train) | _keys(own[other].train)


def test_bad_training_choice_names_the_argument(speedway_dir):
    with pytest.raises(ValueError, match="training must be one of own, both"):
        speedway_splits(speedway_dir, training="all")
    with pytest.raises(ValueError, match="speedway_training"):
        development_splits(speedway_dir.parent, speedway_training="pooled")


def test_cli_rejects_speedway_training_for_other_datasets(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mairl.cli", "evaluate", "--dataset", "sgan", "--train", str(tmp_path),
                        "--test", str(tmp_path), "--speedway-training", "both", "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 2 and "--speedway-training is for --dataset speedway" in r.stderr


def test_reports_command_names_a_non_default_training_choice():
    import argparse

    from mairl.cli import _evaluate_command

    base = dict(dataset="speedway", data_dir=Path("d"), scenes=None, predictors=["cv"], out=Path("o"), seed=0, k=20)
    assert "--speedway-training both" in _evaluate_command(argparse.Namespace(**base, speedway_training="both"))
    assert "--speedway-training" not in _evaluate_command(argparse.Namespace(**base, speedway_training="own"))
