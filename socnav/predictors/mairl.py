"""`mairl`, `maxent`, `mairl:NAME`: an adapter around a mairl predictor, fed the per-pedestrian position
histories resampled at the predictor's step."""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np

from mairl.types import GaussianForecast
from socnav.episode import Observation
from socnav.predictors.base import MAIRL_PREFIX, ForecastSetup, absent_rows, require_finite_present
from socnav.scenario import Scenario


def mairl_predictor_name(predictor: str) -> str | None:
    """The mairl.predictors name a socnav predictor name adapts (`mairl`, `maxent`, `mairl:NAME` -> NAME), or None
    for the other forecasters (none, cv, robot_free, plug-ins)."""
    if predictor in ("mairl", "maxent"):
        return predictor
    if predictor.startswith(MAIRL_PREFIX) and len(predictor) > len(MAIRL_PREFIX):
        return predictor[len(MAIRL_PREFIX):]
    return None


def resolve_mairl_predictor(name: str, crowd: str = "") -> Any:
    """A ready-to-predict mairl predictor registered under `name`.

    `mairl.predictors.get_predictor(name)` gives an unfitted predictor. If it says it is not fitted (a `fitted`
    attribute that is False) it must offer `with_default_weights()` returning a fitted copy (the package's
    default/shipped weights); otherwise this is a ValueError telling how to pass a fitted predictor. A missing
    shipped weights file is a mairl.population.MissingWeightsError (a ValueError too) naming the file.

    The weights are read here, once: socnav.batch calls this when it sets up a job and hands the fitted predictor
    to the forecaster (ForecastSetup.predictor); a MairlForecaster built without one calls it in its constructor.

    Covariance calibration (when `with_default_weights` takes `calibration`): the scales fitted on recorded
    tracks ("recorded") for the `replay` crowd, which moves the pedestrians along real recordings, and those
    fitted on simulated episodes of the game crowd ("simulated") for every simulated crowd.
    """
    from mairl.predictors import get_predictor, predictor_names

    try:
        predictor = get_predictor(name)
    except Exception as exc:
        try:
            known = ", ".join(predictor_names())
        except Exception:  # the registry itself failed to load
            known = "?"
        raise ValueError(f"predictor '{name}': mairl.predictors.get_predictor({name!r}) failed "
                         f"({type(exc).__name__}: {exc}); registered mairl predictors: {known}. Use --predictor cv "
                         f"or robot_free, or give MairlForecaster an already fitted predictor") from exc
    if getattr(predictor, "fitted", True) is False:
        default = getattr(predictor, "with_default_weights", None)
        if not callable(default):
            raise ValueError(f"predictor '{name}': the mairl predictor is not fitted and has no default weights "
                             "(with_default_weights()); fit it (predictor.fit(train_windows)) and pass it as "
                             "ForecastSetup(predictor=...)")
        params = inspect.signature(default).parameters
        kwargs: dict[str, Any] = {}
        if "joint" in params and hasattr(predictor, "joint"):  # a shared constructor must keep maxent single-agent
            kwargs["joint"] = predictor.joint
        if "calibration" in params:
            kwargs["calibration"] = "recorded" if crowd == "replay" else "simulated"
        predictor = default(**kwargs)
    return predictor


class MairlForecaster:
    """Adapter: a mairl predictor (mairl.predictors.Predictor) as a Forecaster.

    The adapter keeps every tick's positions and presence since reset. Each tick it hands the predictor a
    mairl.types.Observation of the present pedestrians (and, with include_robot, the robot as the last agent, so
    interaction-aware predictors see it; its forecast row is dropped) with observed_steps positions at the
    predictor's step dt, at t - (T_obs - 1) dt, ..., t: linear interpolation of the tick history; before an
    agent's first record its earliest velocity is extrapolated backwards (zero if it was seen once). The
    predictor's rng is seeded from the episode seed in reset. Agent ids are the pedestrian indices (robot: -1).
    """

    def __init__(self, name: str = "mairl", setup: ForecastSetup | None = None, include_robot: bool = True) -> None:
        self.setup = setup or ForecastSetup()
        self.name = name
        self.include_robot = include_robot
        self.predictor = (self.setup.predictor if self.setup.predictor is not None
                          else resolve_mairl_predictor(name, self.setup.crowd))
        self._times: list[float] = []
        self._pos: list[np.ndarray] = []
        self._act: list[np.ndarray] = []
        self._rng = np.random.default_rng(0)

    def reset(self, scenario: Scenario, seed: int) -> None:
        self._times, self._pos, self._act = [], [], []
        self._rng = np.random.default_rng(seed)
        self._last = None

    def history(self, tick_dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Resampled histories of all N pedestrians and the robot (N+1, T_obs, 2) [m], and which rows have a
        current record (N+1,) bool."""
        s = self.setup
        t = np.asarray(self._times)  # (M,)
        pos, act = np.stack(self._pos), np.stack(self._act)  # (M, A, 2), (M, A)
        m = t.shape[0]
        run = np.cumprod(act[::-1], axis=0).sum(axis=0)  # (A,): trailing run of presence
        first = np.clip(m - run, 0, m - 1)  # (A,)
        second = np.minimum(first + 1, m - 1)
        cols = np.arange(pos.shape[1])
        span = t[second] - t[first]  # (A,)
        v0 = np.where((span > 0.0)[:, None], (pos[second, cols] - pos[first, cols])
                      / np.where(span > 0.0, span, 1.0)[:, None], 0.0)  # (A, 2): earliest velocity
        target = t[-1] - s.dt * np.arange(s.observed_steps - 1, -1, -1)  # (T_obs,)
        f = np.clip((target - t[0]) / tick_dt, 0.0, m - 1)  # (T_obs,) fractional records
        j0 = np.floor(f + 1e-9).astype(np.int64)
        j1 = np.minimum(j0 + 1, m - 1)
        w = (f - j0)[:, None, None]
        x = (1.0 - w) * pos[j0] + w * pos[j1]  # (T_obs, A, 2)
        before = target[:, None] < t[first][None, :] - 1e-9  # (T_obs, A)
        back = pos[first, cols][None] + (target[:, None] - t[first][None, :])[..., None] * v0[None]
        x = np.where(before[..., None], back, x)
        return x.transpose(1, 0, 2), act[-1]

    def forecast(self, observation: Observation) -> GaussianForecast:
        from mairl.types import Observation as MairlObservation

        s = self.setup
        ws = observation.pedestrians
        pos = np.asarray(ws.position, dtype=float)
        active = np.asarray(ws.active, dtype=bool)
        require_finite_present(f"mairl forecaster '{self.name}'", observation, pos, active)
        robot = np.asarray(observation.robot.position, dtype=float)
        if self.include_robot and not np.isfinite(robot).all():
            raise ValueError(f"mairl forecaster '{self.name}': the robot position {robot.tolist()} at tick "
                             f"{observation.tick} is not finite")
        self._times.append(float(observation.time))
        self._pos.append(np.vstack([pos, robot[None]]))
        self._act.append(np.concatenate([active, [True]]))
        keep = int(np.ceil((s.observed_steps - 1) * s.dt / observation.dt - 1e-9)) + 2
        del self._times[:-keep], self._pos[:-keep], self._act[:-keep]

        last = getattr(self, "_last", None)
        if (last is not None and observation.tick - last[0] < s.refresh_every
                and np.array_equal(last[1], active)):
            return self._shifted(last, float(observation.time), pos, active)
        xy, _ = self.history(float(observation.dt))  # (N+1, T_obs, 2)
        rows = np.flatnonzero(active)
        agents = np.append(rows, pos.shape[0]) if self.include_robot else rows
        mean = np.repeat(pos[:, None, :], s.horizon, axis=1)
        cov = np.zeros((*mean.shape, 2))
        if agents.size:
            ids = np.where(agents == pos.shape[0], -1, agents)
            out = self.predictor.predict(MairlObservation(xy=xy[agents], dt=s.dt, agent=ids), s.horizon, self._rng)
            m, c = np.asarray(out.mean, dtype=float), np.asarray(out.cov, dtype=float)
            if m.shape != (agents.size, s.horizon, 2) or not np.isclose(float(out.dt), s.dt):
                raise ValueError(f"mairl predictor '{self.name}': forecast of shape {m.shape} at dt {out.dt}, "
                                 f"expected {(agents.size, s.horizon, 2)} at dt {s.dt}")
            mean[rows], cov[rows] = m[: rows.size], c[: rows.size]
        absent_rows(mean, cov, pos, active)
        self._last = (observation.tick, active.copy(), float(observation.time), pos.copy(), mean, cov)
        return GaussianForecast(mean=mean, cov=cov, dt=s.dt)

    def _shifted(self, last, time: float, pos: np.ndarray, active: np.ndarray) -> GaussianForecast:
        """The last forecast moved to ``time``: lead times shifted, positions re-anchored at the present."""
        s = self.setup
        _, _, t0, p0, mean0, cov0 = last
        H = s.horizon
        track = np.concatenate([p0[:, None], mean0], axis=1)  # (N, H+1, 2): lead 0..H steps from t0
        ctrack = np.concatenate([np.zeros_like(cov0[:, :1]), cov0], axis=1)  # (N, H+1, 2, 2)
        lead = (time - t0) / s.dt + np.arange(0, H + 1)  # (H+1,): now and the H steps ahead, in old steps
        j0 = np.clip(np.floor(lead).astype(int), 0, H - 1)
        w = (lead - j0)[None, :, None]  # extrapolates linearly past the old horizon
        m = (1 - w) * track[:, j0] + w * track[:, j0 + 1]  # (N, H+1, 2)
        c = (1 - w[..., None]) * ctrack[:, j0] + w[..., None] * ctrack[:, j0 + 1]
        mean = m[:, 1:] + (pos - m[:, 0])[:, None]  # re-anchored at the current positions
        cov = c[:, 1:]
        absent_rows(mean, cov, pos, active)
        return GaussianForecast(mean=mean, cov=cov, dt=s.dt)


