"""Evaluation protocols: which windows a predictor is fitted on and which it is tested on, per scene.

- ETH/UCY leave-one-out (Social-GAN splits, laid out as ``<ethucy>/<scene>/{train,val,test}/*.txt``): for each
  of eth, hotel, univ, zara1, zara2 the test windows come from the held-out scene's file(s) and the training
  windows from ``<scene>/train`` (the first ~80% of every other file); ``val`` is not used.
- Speedway (BlueCity LiDAR, 10 Hz): pedestrians only, every 4th frame (2.5 Hz), the first 60% of the resampled
  steps train and the last 40% test; a window belongs to a split only if it lies wholly inside it. Each CSV
  recording is its own scene (``dense`` = 20240325-145445, ``small`` = 20240323-134059), fitted on its own
  training windows (``training="both"``: on both recordings', one intersection in one LiDAR frame).
- Any standard-format data (``sgan``): training and test files given explicitly.

Windows follow :class:`WindowConfig` (observe 8, predict 12, >= 2 complete agents, stride 1).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mairl.data.readers import ReadSummary, Recording, load_speedway, load_standard
from mairl.data.windows import WindowSet, make_windows, resample

__all__ = [
    "ETHUCY_DEV_FILES",
    "ETHUCY_SCENES",
    "SPEEDWAY_RECORDINGS",
    "SPEEDWAY_TRAINING",
    "SceneSplit",
    "WindowConfig",
    "development_splits",
    "ethucy_splits",
    "resolve_ethucy_dir",
    "speedway_split",
    "speedway_splits",
    "standard_split",
]

ETHUCY_SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
"""The five leave-one-out scenes, in the order of the published tables."""

ETHUCY_DEV_FILES = ("crowds_zara03", "uni_examples")
"""ETH/UCY files in every leave-one-out training set and in no test set: the development split's."""

SPEEDWAY_RECORDINGS = {"dense": "speedway_20240325-145445.csv", "small": "speedway_20240323-134059.csv"}
"""Scene name -> file name of the two Speedway recordings."""


@dataclass(frozen=True)
class WindowConfig:
    """How windows are cut (the standard protocol by default)."""

    n_obs: int = 8
    """Observed steps (3.2 s at 2.5 Hz)."""
    n_pred: int = 12
    """Predicted steps (4.8 s at 2.5 Hz)."""
    min_agents: int = 2
    """A window needs at least this many agents present at all n_obs + n_pred steps."""
    stride: int = 1
    """Steps between window starts (1: every start step, as in the reference numbers)."""

    def __post_init__(self) -> None:
        if self.n_obs < 2 or self.n_pred < 1 or self.min_agents < 1 or self.stride < 1:
            raise ValueError(f"bad WindowConfig: {self}")

    @property
    def n_steps(self) -> int:
        return self.n_obs + self.n_pred


@dataclass(frozen=True, eq=False)
class SceneSplit:
    """One evaluation scene: the windows a predictor is fitted on and the windows it is tested on.

    Fields:
        name: scene name (``eth``, ``dense``, ...).
        train: training windows (the only data ``Predictor.fit`` sees).
        test: test windows.
        protocol: one-line description of how the split was made.
        reads: what the readers read and filtered, one summary per file (train files first).
    """

    name: str
    train: WindowSet
    test: WindowSet
    protocol: str
    reads: tuple[ReadSummary, ...] = field(default=())

    def as_dict(self) -> dict[str, object]:
        """Counts for reports (no arrays)."""
        return {
            "name": self.name,
            "protocol": self.protocol,
            "n_train_windows": len(self.train),
            "n_train_agent_windows": self.train.n_agent_windows,
            "n_test_windows": len(self.test),
            "n_test_agent_windows": self.test.n_agent_windows,
            "train_windowing": [s.as_dict() for s in self.train.summaries],
            "test_windowing": [s.as_dict() for s in self.test.summaries],
            "reads": [r.as_dict() for r in self.reads],
        }


def _windows(recordings: Sequence[Recording], config: WindowConfig, **kw: int | None) -> WindowSet:
    return WindowSet.concat(
        make_windows(
            r, n_obs=config.n_obs, n_pred=config.n_pred, min_agents=config.min_agents, stride=config.stride, **kw
        )
        for r in recordings
    )


def resolve_ethucy_dir(data_dir: str | Path) -> Path:
    """The ETH/UCY folder: ``data_dir`` itself, or ``data_dir/ethucy`` (so the shared data root works too)."""
    data_dir = Path(data_dir)
    if (data_dir / "ethucy").is_dir() and not (data_dir / ETHUCY_SCENES[0]).is_dir():
        data_dir = data_dir / "ethucy"
    if not data_dir.is_dir():
        raise FileNotFoundError(f"ETH/UCY data directory not found: {data_dir}")
    return data_dir


def standard_split(
    name: str,
    train: str | Path | Sequence[str | Path],
    test: str | Path | Sequence[str | Path],
    *,
    config: WindowConfig = WindowConfig(),
    frame_step: int = 10,
    dt: float = 0.4,
    protocol: str | None = None,
) -> SceneSplit:
    """A scene from standard-format files or directories: ``train`` to fit on, ``test`` to evaluate on."""
    train_recs = load_standard(train, frame_step=frame_step, dt=dt)
    test_recs = load_standard(test, frame_step=frame_step, dt=dt)
    return SceneSplit(
        name=name,
        train=_windows(train_recs, config),
        test=_windows(test_recs, config),
        protocol=protocol
        or f"standard format, {frame_step} frame ids per step, dt {dt} s; train and test files given explicitly",
        reads=tuple(r.summary for r in (*train_recs, *test_recs)),
    )


def ethucy_splits(
    data_dir: str | Path, scenes: Sequence[str] = ETHUCY_SCENES, *, config: WindowConfig = WindowConfig()
) -> tuple[SceneSplit, ...]:
    """The ETH/UCY leave-one-out scenes: fit on ``<scene>/train``, test on ``<scene>/test``."""
    root = resolve_ethucy_dir(data_dir)
    unknown = [s for s in scenes if s not in ETHUCY_SCENES]
    if unknown:
        raise ValueError(f"unknown ETH/UCY scene(s) {unknown}; known: {', '.join(ETHUCY_SCENES)}")
    return tuple(
        standard_split(
            scene,
            root / scene / "train",
            root / scene / "test",
            config=config,
            protocol=f"ETH/UCY leave-one-out (sgan splits): test {scene}/test, train {scene}/train, 2.5 Hz",
        )
        for scene in scenes
    )


def speedway_split(
    path: str | Path,
    name: str,
    *,
    config: WindowConfig = WindowConfig(),
    every: int = 4,
    train_fraction: float = 0.6,
    classes: Sequence[str] = ("pedestrian",),
) -> SceneSplit:
    """One Speedway recording as a scene.

    The file is resampled to every ``every``-th frame counted from its first frame (all classes); its S resampled
    steps are split into the first ``floor(train_fraction * S)`` (train) and the rest (test). Windows must lie
    wholly inside their split, so windows straddling the cut are used by neither.
    """
    if not 0.0 < train_fraction < 1.0:
        raise ValueError(f"train_fraction must be in (0, 1), got {train_fraction}")
    rec = load_speedway(path, classes=classes)
    summary = rec.summary
    if summary.first_frame is None or summary.last_frame is None:
        raise ValueError(f"{path}: no rows")
    rec = resample(rec, every, origin=summary.first_frame)
    n_steps = (summary.last_frame - summary.first_frame) // rec.frame_step + 1
    n_train = int(train_fraction * n_steps)
    cut = summary.first_frame + n_train * rec.frame_step  # first test frame
    return SceneSplit(
        name=name,
        train=_windows([rec], config, last_frame=cut - rec.frame_step),
        test=_windows([rec], config, first_frame=cut),
        protocol=(
            f"Speedway {Path(path).name}: classes {', '.join(classes)}, every {every}th frame "
            f"({1 / rec.dt:g} Hz); train = first {n_train} of {n_steps} steps (frames < {cut}), "
            "test = the rest, windows wholly inside their split"
        ),
        reads=(summary,),
    )


SPEEDWAY_TRAINING = ("own", "both")
"""How a Speedway scene is fitted (:func:`speedway_splits`): on the training windows of its own recording only
(the protocol's default), or of both recordings."""


def speedway_splits(
    speedway_dir: str | Path, *, config: WindowConfig = WindowConfig(), every: int = 4, train_fraction: float = 0.6,
    training: str = "own",
) -> tuple[SceneSplit, ...]:
    """Both Speedway recordings (``dense``, ``small``) as two scenes; ``speedway_dir`` holds the CSV files.

    Each scene's test windows are its own recording's last 40 % (:func:`speedway_split`). training: ``"own"``
    (default): a scene is fitted on its own recording's training windows. ``"both"``: on the training windows of
    both recordings (its own first, then the other's). Both recordings are of the same intersection in the same
    LiDAR frame (:func:`mairl.goals.frame_key` maps both to ``speedway``), so the other recording's training part
    is more training data of the same place, as the other UCY files are for a zara fold; no recording's test part
    is used. Not the default: on the development split it helped at one cut and hurt at another
    (results/prediction/dev_goals15.md, "Sixth pass").

    The shared data root (holding ``speedway/``) works too. ``paper_tracks.csv`` is not a recording (its tracks
    are re-indexed to start at frame 0) and is never used here.
    """
    _check_training("speedway_splits", "training", training)
    root = Path(speedway_dir)
    if (root / "speedway").is_dir() and not (root / SPEEDWAY_RECORDINGS["dense"]).exists():
        root = root / "speedway"
    missing = [f for f in SPEEDWAY_RECORDINGS.values() if not (root / f).is_file()]
    if missing:
        raise FileNotFoundError(f"Speedway recording(s) not found in {root}: {', '.join(missing)}")
    own = tuple(
        speedway_split(root / fname, name, config=config, every=every, train_fraction=train_fraction)
        for name, fname in SPEEDWAY_RECORDINGS.items()
    )
    return own if training == "own" else _pooled_training(own)


def _check_training(where: str, argument: str, value: str) -> None:
    if value not in SPEEDWAY_TRAINING:
        raise ValueError(f"{where}: {argument} must be one of {', '.join(SPEEDWAY_TRAINING)}, got {value!r}")


def _pooled_training(splits: Sequence[SceneSplit]) -> tuple[SceneSplit, ...]:
    """Each split fitted on its own training windows followed by every other split's (test windows unchanged)."""
    out = []
    for s in splits:
        others = [o for o in splits if o is not s]
        out.append(replace(
            s, train=WindowSet.concat([s.train] + [o.train for o in others]),
            protocol=s.protocol + "; fitted on the training windows of " + " and ".join(
                [f"{s.name} (own)"] + [o.name for o in others]) + " (same intersection, same frame)",
            reads=s.reads + tuple(r for o in others for r in o.reads)))
    return tuple(out)


def development_splits(
    data_root: str | Path, *, config: WindowConfig = WindowConfig(), dev_fraction: float = 0.6,
    speedway_training: str = "own",
) -> tuple[SceneSplit, ...]:
    """Development scenes for choosing a predictor's settings, disjoint from every protocol's test windows.

    - ``ethucy-dev``: fit on the ``train`` parts of :data:`ETHUCY_DEV_FILES` (from ``<ethucy>/eth/train``; the
      same files are in every fold), score on their ``val`` parts. No ETH/UCY fold tests on these files.
    - ``dense-dev`` / ``small-dev``: each Speedway recording's protocol training windows split again by start
      frame: windows ending before the ``dev_fraction`` quantile of start frames fit, windows starting at or after
      it score. All lie in the protocol's training part. speedway_training ``"both"``: each is fitted on the fitting
      windows of both (as :func:`speedway_splits` with ``training="both"``), scored on its own.

    ``data_root`` holds ``ethucy/`` and ``speedway/``.
    """
    root = Path(data_root)
    eth = resolve_ethucy_dir(root / "ethucy") / "eth"
    out = [standard_split("ethucy-dev", [eth / "train" / f"{f}_train.txt" for f in ETHUCY_DEV_FILES],
                          [eth / "val" / f"{f}_val.txt" for f in ETHUCY_DEV_FILES], config=config,
                          protocol="development: ETH/UCY " + ", ".join(ETHUCY_DEV_FILES) + " train -> val")]
    _check_training("development_splits", "speedway_training", speedway_training)
    speedway = []
    for split in speedway_splits(root / "speedway", config=config, training="own"):
        train = split.train
        cut = np.quantile([w.frame[0] for w in train], dev_fraction)
        fit = [i for i, w in enumerate(train) if w.frame[-1] < cut]
        score = [i for i, w in enumerate(train) if w.frame[0] >= cut]
        speedway.append(SceneSplit(
            name=f"{split.name}-dev",
            train=WindowSet(tuple(train[i] for i in fit), train.summaries),
            test=WindowSet(tuple(train[i] for i in score), train.summaries),
            protocol=f"development: Speedway {split.name} protocol-training windows split at start frame {cut:g}",
            reads=split.reads,
        ))
    return tuple(out) + (tuple(speedway) if speedway_training == "own" else _pooled_training(speedway))
