"""The predictor interface: the Predictor protocol and the registry of predictors (one place).

:mod:`mairl.predictors` registers the built-in predictors (``cv``, ``maxent``, ``mairl``) when it is imported, so
``get_predictor`` and ``predictor_names`` always see them; the types a predictor exchanges (Observation,
GaussianForecast, Window) are in :mod:`mairl.types`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from mairl.goals import TrackHistory
from mairl.types import GaussianForecast, GaussianMixtureForecast, Observation, Window

__all__ = [
    "Predictor",
    "SceneContext",
    "ScenePredictor",
    "UnknownPredictorError",
    "get_predictor",
    "predictor_names",
    "register_predictor",
]


@runtime_checkable
class Predictor(Protocol):
    """A trajectory predictor: fitted on training windows, then queried one scene at a time.

    ``fit`` returns a fitted predictor (a new object; the receiver is not changed) and may use only the
    windows it is given: the evaluation passes the training split, never the test split. ``predict`` sees the
    observed past of every agent in the scene and returns a forecast for ``horizon`` steps of ``observation.dt``;
    ``rng`` is the only source of randomness (the same seed gives the same forecast).
    """

    name: str

    def fit(self, train: Sequence[Window]) -> Predictor: ...

    def predict(self, observation: Observation, horizon: int, rng: np.random.Generator
                ) -> GaussianForecast | GaussianMixtureForecast: ...


@dataclass(frozen=True, eq=False)
class SceneContext:
    """What a predictor may know about a window besides its observation: the recording it comes from and the
    rows of that recording's tracks up to the window's last observed frame (never later).

    source: the recording (its coordinate frame is :func:`mairl.goals.frame_key` of it).
    frame: the frame id of the window's last observed step.
    history: rows of ``source`` at frames <= ``frame`` (:meth:`mairl.goals.TrackHistory.until`).
    """

    source: str
    frame: int
    history: TrackHistory

    def __post_init__(self) -> None:
        if self.history.n_rows and int(self.history.frame.max()) > self.frame:
            raise ValueError(f"SceneContext: history holds frame {int(self.history.frame.max())} after the last "
                             f"observed frame {self.frame}")


@runtime_checkable
class ScenePredictor(Protocol):
    """A predictor that can also use a :class:`SceneContext` (e.g. to build scene goals from earlier tracks)."""

    name: str

    def predict_in_scene(self, observation: Observation, horizon: int, rng: np.random.Generator,
                         context: SceneContext | None) -> GaussianForecast | GaussianMixtureForecast: ...


PredictorFactory = Callable[[], Predictor]

_REGISTRY: dict[str, PredictorFactory] = {}


class UnknownPredictorError(KeyError):
    """Raised by :func:`get_predictor` for a name that is not registered; the message lists the known names."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


def register_predictor(name: str, factory: PredictorFactory) -> None:
    """Register ``factory`` (a zero-argument callable returning an unfitted predictor) under ``name``.

    Duplicate names are rejected.
    """
    if not name or not name.isidentifier():
        raise ValueError(f"predictor name must be a non-empty identifier, got {name!r}")
    if name in _REGISTRY:
        raise ValueError(f"predictor {name!r} is already registered")
    _REGISTRY[name] = factory


def predictor_names() -> tuple[str, ...]:
    """Names of all registered predictors, in registration order."""
    return tuple(_REGISTRY)


def get_predictor(name: str) -> Predictor:
    """A new, unfitted predictor registered under ``name``; unknown names raise :class:`UnknownPredictorError`."""
    try:
        factory = _REGISTRY[name]
    except KeyError:
        known = ", ".join(_REGISTRY) or "(none)"
        raise UnknownPredictorError(f"unknown predictor {name!r}; registered predictors: {known}") from None
    return factory()
