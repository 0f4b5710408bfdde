"""Pedestrian data: file readers, observation/prediction windows and evaluation protocols."""

from mairl.data.protocols import (
    ETHUCY_DEV_FILES,
    ETHUCY_SCENES,
    SPEEDWAY_RECORDINGS,
    SceneSplit,
    WindowConfig,
    development_splits,
    ethucy_splits,
    resolve_ethucy_dir,
    speedway_split,
    speedway_splits,
    standard_split,
)
from mairl.data.readers import (
    SPEEDWAY_COLUMNS,
    STANDARD_COLUMNS,
    DataFormatError,
    ReadSummary,
    Recording,
    load_speedway,
    load_standard,
    load_standard_file,
)
from mairl.data.windows import Window, WindowSet, WindowSummary, make_windows, resample

__all__ = [
    "DataFormatError",
    "ETHUCY_DEV_FILES",
    "ETHUCY_SCENES",
    "ReadSummary",
    "Recording",
    "SPEEDWAY_COLUMNS",
    "SPEEDWAY_RECORDINGS",
    "STANDARD_COLUMNS",
    "SceneSplit",
    "Window",
    "WindowConfig",
    "WindowSet",
    "WindowSummary",
    "development_splits",
    "ethucy_splits",
    "load_speedway",
    "load_standard",
    "load_standard_file",
    "make_windows",
    "resample",
    "resolve_ethucy_dir",
    "speedway_split",
    "speedway_splits",
    "standard_split",
]
