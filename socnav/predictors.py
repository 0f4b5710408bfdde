"""Predictor plug-ins for planners: Forecasters by name (`none`, `cv`, `oracle`, `mairl`, `maxent`, `mairl:NAME`).

A Forecaster (socnav.rollout.Forecaster) is reset once per episode and asked every tick for Gaussian futures of all
N pedestrians (socnav.episode.Forecast: mean (N, H, 2), cov (N, H, 2, 2), step dt). Rows of absent pedestrians hold
their current position with zero covariance (planners and metrics ignore them). Forecasters see only what the
observation holds, tick by tick, and keep their own history; none of them looks into the simulator, except the
labelled upper bound `oracle`.

- `none`: no forecast (make_forecaster returns None; planners treat pedestrians as they please, e.g. static).
- `cv`: constant velocity estimated from the forecaster's own position history (ConstantVelocityForecaster).
- `oracle`: the pedestrians' own future in the counterfactual run of the same scenario and seed without the robot
  (OracleForecaster). An UPPER BOUND for any predictor that does not model the robot's influence: exact for
  non-reactive crowds (cv, replay) until a physical contact with the robot, and for a reactive crowd exact until
  the robot starts to influence a pedestrian.
- `mairl`, `maxent`, `mairl:NAME`: an adapter around a mairl predictor (MairlForecaster), fed the per-pedestrian
  position histories resampled at the predictor's step.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from socnav.episode import Episode, Forecast, Observation
from socnav.rollout import Forecaster, run_counterfactual
from socnav.scenario import Scenario

MAIRL_PREFIX = "mairl:"
"""`mairl:NAME` adapts any predictor registered in mairl.forecast under NAME."""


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
    """Crowd model of the episodes (the oracle's counterfactual run; "" = the scenario's crowd.model)."""
    data_dir: str | os.PathLike[str] | None = None
    """Real-data directory for replay scenarios (the oracle's counterfactual run)."""
    counterfactual: Episode | None = None
    """A counterfactual episode already run (socnav.rollout.run_counterfactual) for the oracle to use instead of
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


Factory = Callable[[ForecastSetup], Forecaster | None]
_REGISTRY: dict[str, Factory] = {}


def register_forecaster(name: str, factory: Factory) -> None:
    """Add a forecaster factory under `name` (a duplicate name is an error)."""
    if name in _REGISTRY:
        raise ValueError(f"predictor '{name}' is already registered")
    _REGISTRY[name] = factory


def forecaster_names() -> list[str]:
    """Registered predictor names, sorted (plus any `mairl:NAME`)."""
    return sorted(_REGISTRY)


def make_forecaster(name: str, setup: ForecastSetup | None = None) -> Forecaster | None:
    """A fresh forecaster by name (None for `none`). ValueError for an unknown name, or for a mairl predictor that
    cannot be used (not registered, or not fitted and without default weights)."""
    setup = setup or ForecastSetup()
    if name.startswith(MAIRL_PREFIX) and len(name) > len(MAIRL_PREFIX):
        return MairlForecaster(name[len(MAIRL_PREFIX):], setup)
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown predictor '{name}' (registered: {', '.join(forecaster_names())}, "
                         f"or {MAIRL_PREFIX}NAME for a mairl predictor)") from None
    return factory(setup)


def _require_finite_present(who: str, observation: Observation, position: np.ndarray, active: np.ndarray) -> None:
    """ValueError naming the pedestrian and the tick when a present pedestrian's position is NaN or inf. Absent
    pedestrians may hold placeholders (they are never used). Each tick is checked as it enters a forecaster's
    history, so every observed step of a forecast is covered, not only the present one."""
    bad = np.flatnonzero(active & ~np.isfinite(position).all(axis=1))
    if bad.size:
        ped = int(bad[0])
        raise ValueError(f"{who}: pedestrian {ped} is present at tick {observation.tick} (t = {observation.time} s) "
                         f"with a non-finite position {position[ped].tolist()}")


def _absent_rows(mean: np.ndarray, cov: np.ndarray, position: np.ndarray, active: np.ndarray) -> None:
    """In place: rows of absent pedestrians hold their current position with zero covariance."""
    mean[~active] = position[~active, None, :]
    cov[~active] = 0.0


# ----------------------------------------------------------------------------------------------------------------
# cv
# ----------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ConstantVelocityConfig:
    """Settings of the `cv` forecaster (hand-set: nothing is fitted)."""

    velocity_window: float = 0.4
    """Velocity = displacement over the last this many seconds of a pedestrian's history / elapsed time [s]."""
    static_speed: float = 0.1
    """Below this estimated speed a pedestrian counts as standing: isotropic covariance [m/s]."""
    std_along_rate: float = 0.25
    """Growth of the position standard deviation along the walking direction [m per s of lead time]."""
    std_across_rate: float = 0.15
    """Growth of the standard deviation across the walking direction (and of a standing pedestrian's, isotropic,
    is std_along_rate) [m/s]."""
    std_min: float = 0.05
    """Standard deviation at lead time 0 [m] (keeps every covariance positive definite)."""


class ConstantVelocityForecaster:
    """`cv`: each pedestrian continues at the velocity estimated from the forecaster's own history.

    History: the positions and presence of every tick seen since reset. Velocity v_i = (p_i(t) - p_i(t - w)) / w
    over the last w <= velocity_window seconds during which i was continuously present (0 when seen once).
    Mean mu_ih = p_i + tau_h v_i, tau_h = (h + 1) dt. Covariance in the track frame (e along v, n across):
    Sigma_ih = s_a(tau)^2 e e^T + s_c(tau)^2 n n^T, s_a = std_min + std_along_rate tau, s_c = std_min +
    std_across_rate tau; isotropic s_a(tau)^2 I for a standing pedestrian.
    """

    def __init__(self, setup: ForecastSetup | None = None, config: ConstantVelocityConfig | None = None) -> None:
        self.setup = setup or ForecastSetup()
        self.config = config or ConstantVelocityConfig()
        self._times: list[float] = []
        self._pos: list[np.ndarray] = []
        self._act: list[np.ndarray] = []

    def reset(self, scenario: Scenario, seed: int) -> None:
        self._times, self._pos, self._act = [], [], []

    def _remember(self, observation: Observation) -> None:
        ws = observation.pedestrians
        _require_finite_present("cv forecaster", observation, np.asarray(ws.position, dtype=float),
                                np.asarray(ws.active, dtype=bool))
        self._times.append(float(observation.time))
        self._pos.append(np.asarray(ws.position, dtype=float).copy())
        self._act.append(np.asarray(ws.active, dtype=bool).copy())
        keep = int(np.ceil(self.config.velocity_window / observation.dt - 1e-9)) + 1
        del self._times[:-keep], self._pos[:-keep], self._act[:-keep]

    def velocity(self) -> np.ndarray:
        """(N, 2) [m/s] estimated velocities from the kept history."""
        t = np.asarray(self._times)  # (M,)
        pos, act = np.stack(self._pos), np.stack(self._act)  # (M, N, 2), (M, N)
        run = np.cumprod(act[::-1], axis=0).sum(axis=0)  # (N,): trailing run of presence, in records
        first = np.clip(act.shape[0] - run, 0, act.shape[0] - 1)  # (N,): first record of that run
        elapsed = t[-1] - t[first]  # (N,)
        disp = pos[-1] - pos[first, np.arange(pos.shape[1])]  # (N, 2)
        return np.where((elapsed > 0.0)[:, None], disp / np.where(elapsed > 0.0, elapsed, 1.0)[:, None], 0.0)

    def forecast(self, observation: Observation) -> Forecast:
        self._remember(observation)
        cfg, h, dt = self.config, self.setup.horizon, self.setup.dt
        ws = observation.pedestrians
        pos = np.asarray(ws.position, dtype=float)
        v = self.velocity()  # (N, 2)
        tau = dt * np.arange(1, h + 1)  # (H,)
        mean = pos[:, None, :] + tau[None, :, None] * v[:, None, :]  # (N, H, 2)
        speed = np.linalg.norm(v, axis=1)
        moving = speed >= cfg.static_speed
        e = np.where(moving[:, None], v / np.maximum(speed, 1e-12)[:, None], np.array([1.0, 0.0]))  # (N, 2)
        n = np.stack([-e[:, 1], e[:, 0]], axis=1)
        s_a = cfg.std_min + cfg.std_along_rate * tau  # (H,)
        s_c = np.where(moving[:, None], cfg.std_min + cfg.std_across_rate * tau[None, :], s_a[None, :])  # (N, H)
        ee = np.einsum("ni,nj->nij", e, e)[:, None]  # (N, 1, 2, 2)
        nn = np.einsum("ni,nj->nij", n, n)[:, None]
        cov = (s_a**2)[None, :, None, None] * ee + (s_c**2)[..., None, None] * nn  # (N, H, 2, 2)
        _absent_rows(mean, cov, pos, np.asarray(ws.active, dtype=bool))
        return Forecast(mean=mean, cov=cov, dt=dt)


# ----------------------------------------------------------------------------------------------------------------
# oracle
# ----------------------------------------------------------------------------------------------------------------


class OracleForecaster:
    """`oracle` (an upper bound, not a predictor): the pedestrians' future in the counterfactual run of the same
    scenario and seed without the robot (socnav.rollout.run_counterfactual, same crowd model), run once in reset
    (or taken from ForecastSetup.counterfactual).

    Why the counterfactual: the crowd reacts to the robot, and the robot's future depends on these very forecasts,
    so the episode's own future cannot be known in advance; the robot-free future is the one a perfect
    non-interactive predictor would give. Mean: the counterfactual's motion from the present position,
    mu_ih = p_i(t) + x_i^cf(t + tau_h) - x_i^cf(t) (x^cf linearly interpolated between its instants, held at the
    point where the pedestrian left), so it equals x^cf exactly while the pedestrian is undisturbed and stays
    anchored once the robot has pushed it aside; a pedestrian absent from the counterfactual at t is predicted to
    stand still. Covariance zero (metrics floor it, see MetricThresholds.nll_cov_floor).
    """

    def __init__(self, setup: ForecastSetup | None = None) -> None:
        self.setup = setup or ForecastSetup()
        self.future: Episode | None = None

    def reset(self, scenario: Scenario, seed: int) -> None:
        from socnav.crowds import make_crowd

        cf = self.setup.counterfactual
        if cf is not None:
            if (cf.scenario, cf.seed) != (scenario.name, int(seed)):
                raise ValueError(f"oracle: the counterfactual is of {cf.scenario!r} seed {cf.seed}, "
                                 f"not {scenario.name!r} seed {seed}")
            self.future = cf
            return
        crowd = self.setup.crowd or scenario.crowd.model
        self.future = run_counterfactual(scenario, make_crowd(crowd), seed, data_dir=self.setup.data_dir,
                                         crowd_name=crowd)

    def forecast(self, observation: Observation) -> Forecast:
        if self.future is None:
            raise RuntimeError("oracle: call reset(scenario, seed) first")
        fut, h, dt = self.future, self.setup.horizon, self.setup.dt
        ws = observation.pedestrians
        pos = np.asarray(ws.position, dtype=float)
        _require_finite_present("oracle", observation, pos, np.asarray(ws.active, dtype=bool))
        n = pos.shape[0]
        if fut.num_pedestrians != n:
            raise ValueError(f"oracle: the counterfactual has {fut.num_pedestrians} pedestrians, the observation {n}")
        act = fut.ped_active  # (T+1, N)
        last = act.shape[0] - 1 - np.argmax(act[::-1], axis=0)  # (N,): last present instant in the counterfactual
        now = int(round(float(observation.time) / fut.dt))
        known = (now <= act.shape[0] - 1) & act[min(now, act.shape[0] - 1)]  # (N,): present there now
        f = (float(observation.time) + dt * np.arange(1, h + 1)) / fut.dt  # (H,) fractional instants
        f = np.minimum(f[:, None], last[None, :])  # (H, N): a pedestrian that left stays where it left
        i0 = np.floor(f + 1e-9).astype(np.int64)
        i1 = np.minimum(i0 + 1, last[None, :])
        w = np.clip(f - i0, 0.0, 1.0)[..., None]  # (H, N, 1)
        cols = np.arange(n)
        p = fut.ped_states[:, :, :2]
        x = (1.0 - w) * p[i0, cols] + w * p[i1, cols]  # (H, N, 2)
        x0 = p[min(now, act.shape[0] - 1)]  # (N, 2)
        shifted = pos[None] + x - x0[None]  # (H, N, 2): the counterfactual's motion from the present position
        mean = np.where(known[None, :, None], shifted, pos[None]).transpose(1, 0, 2).copy()  # (N, H, 2)
        cov = np.zeros((*mean.shape, 2))
        _absent_rows(mean, cov, pos, np.asarray(ws.active, dtype=bool))
        return Forecast(mean=mean, cov=cov, dt=dt)


# ----------------------------------------------------------------------------------------------------------------
# mairl adapter
# ----------------------------------------------------------------------------------------------------------------


def resolve_mairl_predictor(name: str, crowd: str = "") -> Any:
    """A ready-to-predict mairl predictor registered under `name`.

    `mairl.forecast.get_predictor(name)` gives an unfitted predictor. If it says it is not fitted (a `fitted`
    attribute that is False) it must offer `with_default_weights()` returning a fitted copy (the package's
    default/shipped weights); otherwise this is a ValueError telling how to pass a fitted predictor.

    Covariance calibration (when `with_default_weights` takes `calibration`): the scales fitted on recorded
    tracks ("recorded") for the `replay` crowd, which moves the pedestrians along real recordings, and those
    fitted on simulated episodes of the game crowd ("simulated") for every simulated crowd.
    """
    from mairl.forecast import get_predictor, predictor_names

    try:
        predictor = get_predictor(name)
    except Exception as exc:
        try:
            known = ", ".join(predictor_names())
        except Exception:  # the registry itself failed to load
            known = "?"
        raise ValueError(f"predictor '{name}': mairl.forecast.get_predictor({name!r}) failed "
                         f"({type(exc).__name__}: {exc}); registered mairl predictors: {known}. Use --predictor cv "
                         f"or oracle, or give MairlForecaster an already fitted predictor") from exc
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
    """Adapter: a mairl predictor (mairl.forecast.Predictor) as a Forecaster.

    The adapter keeps every tick's positions and presence since reset. Each tick it hands the predictor a
    mairl.forecast.Observation of the present pedestrians (and, with include_robot, the robot as the last agent, so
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

    def forecast(self, observation: Observation) -> Forecast:
        from mairl.forecast import Observation as MairlObservation

        s = self.setup
        ws = observation.pedestrians
        pos = np.asarray(ws.position, dtype=float)
        active = np.asarray(ws.active, dtype=bool)
        _require_finite_present(f"mairl forecaster '{self.name}'", observation, pos, active)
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
        _absent_rows(mean, cov, pos, active)
        self._last = (observation.tick, active.copy(), float(observation.time), pos.copy(), mean, cov)
        return Forecast(mean=mean, cov=cov, dt=s.dt)

    def _shifted(self, last, time: float, pos: np.ndarray, active: np.ndarray) -> Forecast:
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
        _absent_rows(mean, cov, pos, active)
        return Forecast(mean=mean, cov=cov, dt=s.dt)


register_forecaster("none", lambda setup: None)
register_forecaster("cv", ConstantVelocityForecaster)
register_forecaster("oracle", OracleForecaster)
register_forecaster("mairl", lambda setup: MairlForecaster("mairl", setup))
register_forecaster("maxent", lambda setup: MairlForecaster("maxent", setup))
