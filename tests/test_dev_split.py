"""The development split (mairl.data.development_splits) shares no window with any protocol's test windows."""

import os
from pathlib import Path

import pytest

from mairl.data import ETHUCY_DEV_FILES, development_splits, ethucy_splits, speedway_splits


@pytest.fixture(scope="module")
def data_root():
    d = Path(os.environ.get("SOCNAV_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    if not (d / "ethucy").is_dir() or not (d / "speedway").is_dir():
        pytest.skip(f"shared data not found at {d} (set SOCNAV_DATA to the shared data directory)")
    return d


def _keys(windows):
    return {(w.source.split("/")[-1], int(w.frame[0])) for w in windows}


def test_development_files_are_never_test_files(data_root):
    for split in ethucy_splits(data_root / "ethucy"):
        test_files = {w.source.split("/")[-1] for w in split.test}
        assert not any(f.startswith(dev) for f in test_files for dev in ETHUCY_DEV_FILES), split.name
        train_files = {w.source.split("/")[-1] for w in split.train}
        assert all(any(f.startswith(dev) for f in train_files) for dev in ETHUCY_DEV_FILES), split.name


def test_development_windows_lie_in_protocol_training_data_only(data_root):
    dev = {sp.name: sp for sp in development_splits(data_root)}
    assert set(dev) == {"ethucy-dev", "dense-dev", "small-dev"}
    assert len(dev["ethucy-dev"].train) > 100 and len(dev["ethucy-dev"].test) > 50
    for split in speedway_splits(data_root / "speedway"):
        d = dev[f"{split.name}-dev"]
        assert len(d.train) > 0 and len(d.test) > 0
        fit, score = _keys(d.train), _keys(d.test)
        assert fit <= _keys(split.train) and score <= _keys(split.train)
        assert not (fit | score) & _keys(split.test)
        # fitting windows end before every scored window starts: no overlap in time
        assert max(int(w.frame[-1]) for w in d.train) < min(int(w.frame[0]) for w in d.test)
