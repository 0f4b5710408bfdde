"""`mairl`, `maxent`, `mairl:NAME`: an adapter around a mairl predictor, fed the per-pedestrian position
histories resampled at the predictor's step. It emits Gaussian-mixture forecasts (mairl.types.
GaussianMixtureForecast): one mode per goal hypothesis, the goals learned online from the pedestrians that have left
the scene (a predictor that returns one Gaussian and has no goals yet gives K = 1)."""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np

from mairl.types import GaussianMixtureForecast, as_mixture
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

    Calibration (when `with_default_weights` takes `calibration`): the covariance scales fitted on recorded
    tracks ("recorded") for the `replay` crowd, which moves the pedestrians along real recordings, and those
    fitted on simulated episodes of the game crowd ("simulated", with the mean's per-lead displacement gains
    fitted on the same episodes) for every simulated crowd.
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

    Goals (``max_modes`` > 1): a pedestrian who was present and is no longer has left the scene; its first and
    last positions and its path (one point per forecast step) are kept. Before each refresh, the start and end
    points of the tracks that have ended are clustered into at most ``n_goals`` goals
    (:func:`mairl.goals.online_goal_set`'s k-means and track field), so only the past is used. A predictor with
    ``predict_in_scene`` (e.g. ``mairl:mairl_goals``) is handed that history as a SceneContext and makes its own
    mixture. Otherwise (``mairl``, ``maxent``) the forecast of the inferred goal is the keep-going mode and each of
    the most probable goals (:class:`mairl.goals.GoalPosterior` with its default, hand-set parameters: no
    simulator data is fitted) is one more game solve toward it (``predict_toward``, the goal placed by
    ``goal_hypothesis``). Every forecast has exactly ``max_modes`` modes (zero-weight modes repeat mode 0), so the
    episode's forecast log has one shape; the robot row is always keep going.
    """

    def __init__(self, name: str = "mairl", setup: ForecastSetup | None = None, include_robot: bool = True,
                 max_modes: int = 5, n_goals: int = 12) -> None:
        if max_modes < 1 or n_goals < 1:
            raise ValueError(f"MairlForecaster: max_modes and n_goals must be >= 1, got {max_modes}, {n_goals}")
        self.setup = setup or ForecastSetup()
        self.name = name
        self.include_robot = include_robot
        self.max_modes = int(max_modes)
        self.n_goals = int(n_goals)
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
        self._paths: dict[int, list[tuple[int, np.ndarray]]] = {}  # pedestrian -> [(step, position)]
        self._ended: list[int] = []  # pedestrians whose track ended, in order
        self._prev_active: np.ndarray | None = None
        self._next_step_time = -np.inf
        self._step = 0

    def _record_tracks(self, time: float, pos: np.ndarray, active: np.ndarray) -> None:
        """Keep every present pedestrian's path (one point per forecast step) and note the ones that left."""
        if not hasattr(self, "_paths"):
            self._paths, self._ended, self._prev_active, self._next_step_time, self._step = {}, [], None, -np.inf, 0
        prev = self._prev_active
        if prev is not None and prev.shape == active.shape:
            for i in np.flatnonzero(prev & ~active):
                if int(i) in self._paths and int(i) not in self._ended:
                    self._ended.append(int(i))
        self._prev_active = active.copy()
        if time + 1e-9 >= self._next_step_time:
            self._next_step_time = time + self.setup.dt
            self._step += 1
            for i in np.flatnonzero(active):
                if int(i) not in self._ended:
                    self._paths.setdefault(int(i), []).append((self._step, pos[i].copy()))

    def scene_history(self):
        """(TrackHistory of the recorded paths, current step): the source is ``"socnav"``, agent ids are the
        pedestrian indices, frames the forecast-step counter (nothing after the present)."""
        from mairl.goals import TrackHistory

        rows = [(i, st, p) for i, path in self._paths.items() for st, p in path]
        if not rows:
            return TrackHistory(np.zeros(0, dtype=object), np.zeros(0, np.int64), np.zeros(0, np.int64),
                                np.zeros((0, 2))), self._step
        rows.sort(key=lambda r: (r[0], r[1]))
        return TrackHistory(np.full(len(rows), "socnav", dtype=object), np.array([r[0] for r in rows], np.int64),
                            np.array([r[1] for r in rows], np.int64), np.array([r[2] for r in rows])), self._step

    def _goal_set(self):
        """The goals of the tracks that have ended so far (an empty set before any)."""
        from mairl.goals import GoalSet, goal_set_of_tracks

        if not getattr(self, "_ended", None):
            return GoalSet.empty()
        history, _ = self.scene_history()
        return goal_set_of_tracks(history.rows(np.isin(history.agent, np.asarray(self._ended))), self.n_goals, 0)

    def _predict_mixture(self, obs, horizon: int, robot_row: bool) -> GaussianMixtureForecast:
        """The predictor's forecast of obs as a mixture of exactly ``max_modes`` modes."""
        from mairl.goals import GoalPosterior
        from mairl.predictors import SceneContext, ScenePredictor

        pred = self.predictor
        if self.max_modes > 1 and isinstance(pred, ScenePredictor):
            history, step = self.scene_history()
            out = as_mixture(pred.predict_in_scene(obs, horizon, self._rng, SceneContext("socnav", step, history)))
            return _pad_modes(out, self.max_modes)
        base = pred.predict(obs, horizon, self._rng)
        goals = self._goal_set() if self.max_modes > 1 else None
        if goals is None or goals.n_goals == 0 or not callable(getattr(pred, "predict_toward", None)):
            return _pad_modes(as_mixture(base), self.max_modes)
        probs = GoalPosterior().weights(obs.xy, obs.dt, goals)  # (N, 1 + G): keep going first
        if robot_row:
            probs[-1] = 0.0
            probs[-1, 0] = 1.0
        k = min(self.max_modes, probs.shape[1])
        order = np.argsort(-probs, axis=1, kind="stable")[:, :k]  # (N, k)
        w = np.take_along_axis(probs, order, axis=1)
        w /= w.sum(axis=1, keepdims=True)
        base_m = as_mixture(base)
        n = obs.n_agents
        mean = np.repeat(base_m.mean, self.max_modes, axis=1)  # (N, M, H, 2)
        cov = np.repeat(base_m.cov, self.max_modes, axis=1)
        weights = np.zeros((n, self.max_modes))
        centers = np.concatenate([np.zeros((1, 2)), goals.centers])  # index 0 = keep going (unused)
        for j in range(k):
            hyp = order[:, j]
            if j == 0 and np.all(hyp == 0):
                weights[:, 0] = w[:, 0]
                continue
            use = hyp > 0  # agents whose j-th hypothesis is a goal (the others keep going there)
            bearing = np.where(use[:, None], centers[hyp], obs.position)
            if use.any():
                fc = pred.predict_toward(obs, horizon, self._rng, pred.goal_hypothesis(obs, horizon, bearing))
                mean[use, j], cov[use, j] = fc.mean[use], fc.cov[use]
            weights[:, j] = w[:, j]
        return GaussianMixtureForecast(weights, mean, cov, float(base.dt))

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

    def forecast(self, observation: Observation) -> GaussianMixtureForecast:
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
        self._record_tracks(float(observation.time), pos, active)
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
        m_modes = self.max_modes
        mean = np.repeat(pos[:, None, None, :], s.horizon, axis=2).repeat(m_modes, axis=1)  # (N, M, H, 2)
        cov = np.zeros((*mean.shape, 2))
        weights = np.zeros((pos.shape[0], m_modes))
        weights[:, 0] = 1.0
        if agents.size:
            ids = np.where(agents == pos.shape[0], -1, agents)
            out = self._predict_mixture(MairlObservation(xy=xy[agents], dt=s.dt, agent=ids), s.horizon,
                                        robot_row=self.include_robot)
            m, c = np.asarray(out.mean, dtype=float), np.asarray(out.cov, dtype=float)
            if m.shape != (agents.size, m_modes, s.horizon, 2) or not np.isclose(float(out.dt), s.dt):
                raise ValueError(f"mairl predictor '{self.name}': forecast of shape {m.shape} at dt {out.dt}, "
                                 f"expected {(agents.size, m_modes, s.horizon, 2)} at dt {s.dt}")
            mean[rows], cov[rows], weights[rows] = m[: rows.size], c[: rows.size], out.weights[: rows.size]
        for k in range(m_modes):
            absent_rows(mean[:, k], cov[:, k], pos, active)
        self._last = (observation.tick, active.copy(), float(observation.time), pos.copy(), mean, cov, weights)
        return GaussianMixtureForecast(weights, mean, cov, s.dt)

    def _shifted(self, last, time: float, pos: np.ndarray, active: np.ndarray) -> GaussianMixtureForecast:
        """The last forecast moved to ``time``: lead times shifted, every mode re-anchored at the present."""
        s = self.setup
        _, _, t0, p0, mean0, cov0, weights = last
        n, m_modes = weights.shape
        H = s.horizon
        mean0 = mean0.reshape(n * m_modes, H, 2)
        cov0 = cov0.reshape(n * m_modes, H, 2, 2)
        p0 = np.repeat(p0, m_modes, axis=0)
        track = np.concatenate([p0[:, None], mean0], axis=1)  # (N M, H+1, 2): lead 0..H steps from t0
        ctrack = np.concatenate([np.zeros_like(cov0[:, :1]), cov0], axis=1)  # (N M, H+1, 2, 2)
        lead = (time - t0) / s.dt + np.arange(0, H + 1)  # (H+1,): now and the H steps ahead, in old steps
        j0 = np.clip(np.floor(lead).astype(int), 0, H - 1)
        w = (lead - j0)[None, :, None]  # extrapolates linearly past the old horizon
        m = (1 - w) * track[:, j0] + w * track[:, j0 + 1]  # (N, H+1, 2)
        c = (1 - w[..., None]) * ctrack[:, j0] + w[..., None] * ctrack[:, j0 + 1]
        mean = (m[:, 1:] + (np.repeat(pos, m_modes, axis=0) - m[:, 0])[:, None]).reshape(n, m_modes, H, 2)
        cov = c[:, 1:].reshape(n, m_modes, H, 2, 2)
        for k in range(m_modes):
            absent_rows(mean[:, k], cov[:, k], pos, active)
        return GaussianMixtureForecast(weights.copy(), mean, cov, s.dt)


def _pad_modes(forecast: GaussianMixtureForecast, modes: int) -> GaussianMixtureForecast:
    """The mixture with exactly ``modes`` modes: the lightest dropped (weights renormalized) or zero-weight
    copies of mode 0 appended."""
    k = forecast.n_modes
    if k == modes:
        return forecast
    if k > modes:
        order = np.argsort(-forecast.weights, axis=1, kind="stable")[:, :modes]
        w = np.take_along_axis(forecast.weights, order, axis=1)
        idx = order[..., None, None]
        return GaussianMixtureForecast(w / w.sum(axis=1, keepdims=True),
                                       np.take_along_axis(forecast.mean, idx, axis=1),
                                       np.take_along_axis(forecast.cov, idx[..., None], axis=1), forecast.dt)
    extra = modes - k
    w = np.concatenate([forecast.weights, np.zeros((forecast.n_agents, extra))], axis=1)
    mean = np.concatenate([forecast.mean, np.repeat(forecast.mean[:, :1], extra, axis=1)], axis=1)
    cov = np.concatenate([forecast.cov, np.repeat(forecast.cov[:, :1], extra, axis=1)], axis=1)
    return GaussianMixtureForecast(w, mean, cov, forecast.dt)


