"""What every forecaster shares: ForecastSetup (what a factory is given), the forecaster registry (one
socnav.registry.Registry, like planners and crowds) and the row helpers. The forecasters live one per module:
socnav.predictors.cv, .robot_free, .mairl; socnav.predictors.make_forecaster builds one by name."""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from socnav.episode import Episode, Observation
from socnav.registry import Registry
from socnav.rollout import Forecaster

MAIRL_PREFIX = "mairl:"
"""`mairl:NAME` adapts any predictor registered in mairl.predictors under NAME."""


@dataclass(frozen=True, eq=False)
class ForecastSetup:
    """What a forecaster factory is given. All forecasters predict `horizon` steps of `dt`."""

    horizon: int = 12
    """Forecast steps H (12 x 0.4 s = 4.8 s, the standard prediction protocol)."""
    dt: float = 0.4
    """Forecast step [s]; mairl predictors observe and predict at this step (it must match their fitting)."""
    observed_steps: int = 8
    """History length T_obs handed to mairl predictors (8 x 0.4 s = 3.2 s)."""
    crowd: str = ""
    """Crowd model of the episodes (robot_free's counterfactual run; "" = the scenario's crowd.model)."""
    data_dir: str | os.PathLike[str] | None = None
    """Real-data directory for replay scenarios (robot_free's counterfactual run)."""
    counterfactual: Episode | None = None
    """A counterfactual episode already run (socnav.rollout.run_counterfactual) for robot_free to use instead of
    running its own; it must be of the same scenario and seed."""
    predictor: Any = None
    """mairl adapters: an already fitted mairl predictor to use instead of resolving one by name."""
    refresh_every: int = 4
    """mairl adapters: solve the games every this many ticks (4 ticks = one 0.4 s forecast step at 10 Hz); in
    between, the last forecast is shifted to the present by linear interpolation in lead time and re-anchored at
    the current positions. A change of the set of present pedestrians forces a refresh."""

    def __post_init__(self) -> None:
        if self.horizon < 1 or self.observed_steps < 2 or self.refresh_every < 1:
            raise ValueError("ForecastSetup: horizon must be >= 1, observed_steps >= 2 and refresh_every >= 1")
        if not self.dt > 0.0:
            raise ValueError(f"ForecastSetup.dt must be > 0, got {self.dt}")


FORECASTERS: Registry[Forecaster | None] = Registry(
    "predictor", Forecaster, "reset(scenario, seed) and forecast(observation) -> GaussianForecast")
"""The forecaster registry: factories called with a ForecastSetup (registered names and package.module:Class
plug-ins)."""


def register_forecaster(name: str, factory: Callable[[ForecastSetup], Forecaster | None]) -> None:
    """Add a forecaster factory under `name` (a duplicate name is an error)."""
    FORECASTERS.register(name, factory)


def forecaster_names() -> list[str]:
    """Registered predictor names, sorted (plus any `mairl:NAME`)."""
    return FORECASTERS.names()


def require_finite_present(who: str, observation: Observation, position: np.ndarray, active: np.ndarray) -> None:
    """ValueError naming the pedestrian and the tick when a present pedestrian's position is NaN or inf. Absent
    pedestrians may hold placeholders (they are never used). Each tick is checked as it enters a forecaster's
    history, so every observed step of a forecast is covered, not only the present one."""
    bad = np.flatnonzero(active & ~np.isfinite(position).all(axis=1))
    if bad.size:
        ped = int(bad[0])
        raise ValueError(f"{who}: pedestrian {ped} is present at tick {observation.tick} (t = {observation.time} s) "
                         f"with a non-finite position {position[ped].tolist()}")


def absent_rows(mean: np.ndarray, cov: np.ndarray, position: np.ndarray, active: np.ndarray) -> None:
    """In place: rows of absent pedestrians hold their current position with zero covariance."""
    mean[~active] = position[~active, None, :]
    cov[~active] = 0.0


# ----------------------------------------------------------------------------------------------------------------
# cv
# ----------------------------------------------------------------------------------------------------------------


