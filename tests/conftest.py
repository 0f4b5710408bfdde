"""Shared fixtures of the test suite."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # the experiments (REPO/experiments, scripts above the library) import as a package
    sys.path.insert(0, str(REPO))


def data_dir() -> Path:
    """The shared real-data directory: $SOCNAV_DATA or <repo>/../shared/data."""
    return Path(os.environ.get("SOCNAV_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture
def shared_data() -> Path:
    """The real-data directory; skips the test with a reason when it is absent."""
    path = data_dir()
    if not path.is_dir():
        pytest.skip(f"real pedestrian data not found at {path} (set SOCNAV_DATA to its directory)")
    return path
