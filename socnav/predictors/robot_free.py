"""`robot_free`: the pedestrians' own future in the counterfactual run without the robot (a privileged diagnostic,
not an upper bound; formerly called `oracle`)."""

from __future__ import annotations

import numpy as np

from mairl.types import GaussianForecast
from socnav.crowds import make_crowd
from socnav.episode import Episode, Observation
from socnav.predictors.base import ForecastSetup, absent_rows, require_finite_present
from socnav.rollout import run_counterfactual
from socnav.scenario import Scenario


class RobotFreeForecaster:
    """`robot_free` (a privileged diagnostic): the pedestrians' future in the counterfactual run of the same
    scenario and seed without the robot (socnav.rollout.run_counterfactual, same crowd model), run once in reset
    (or taken from ForecastSetup.counterfactual).

    Why the counterfactual: the crowd reacts to the robot, and the robot's future depends on these very forecasts,
    so the episode's own future cannot be known in advance; the robot-free future is the one a perfect
    non-interactive predictor would give. Mean: the counterfactual's motion from the present position,
    mu_ih = p_i(t) + x_i^cf(t + tau_h) - x_i^cf(t) (x^cf linearly interpolated between its instants, held at the
    point where the pedestrian left), so it equals x^cf exactly while the pedestrian is undisturbed and stays
    anchored once the robot has pushed it aside; a pedestrian absent from the counterfactual at t is predicted to
    stand still. Covariance zero (metrics floor it, see MetricThresholds.nll_cov_floor).

    Not an upper bound: it is exact only while nobody reacts to the robot and the crowd is deterministic. Among a
    reactive or noisy crowd (mairl samples its actions, everyone avoids the robot) the real future departs from it,
    and with zero covariance a planner trusts it fully: measured in issue 16, mpc with this forecaster had the most
    collision episodes of the MPC variants (22 of 40 at the intersections, against 6 with cv).
    """

    def __init__(self, setup: ForecastSetup | None = None) -> None:
        self.setup = setup or ForecastSetup()
        self.future: Episode | None = None

    def reset(self, scenario: Scenario, seed: int) -> None:
        cf = self.setup.counterfactual
        if cf is not None:
            if (cf.scenario, cf.seed) != (scenario.name, int(seed)):
                raise ValueError(f"robot_free: the counterfactual is of {cf.scenario!r} seed {cf.seed}, "
                                 f"not {scenario.name!r} seed {seed}")
            self.future = cf
            return
        crowd = self.setup.crowd or scenario.crowd.model
        self.future = run_counterfactual(scenario, make_crowd(crowd), seed, data_dir=self.setup.data_dir,
                                         crowd_name=crowd)

    def forecast(self, observation: Observation) -> GaussianForecast:
        if self.future is None:
            raise RuntimeError("robot_free: call reset(scenario, seed) first")
        fut, h, dt = self.future, self.setup.horizon, self.setup.dt
        ws = observation.pedestrians
        pos = np.asarray(ws.position, dtype=float)
        require_finite_present("robot_free", observation, pos, np.asarray(ws.active, dtype=bool))
        n = pos.shape[0]
        if fut.num_pedestrians != n:
            raise ValueError(f"robot_free: the counterfactual has {fut.num_pedestrians} pedestrians, "
                             f"the observation {n}")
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
        absent_rows(mean, cov, pos, np.asarray(ws.active, dtype=bool))
        return GaussianForecast(mean=mean, cov=cov, dt=dt)


# ----------------------------------------------------------------------------------------------------------------
# mairl adapter
# ----------------------------------------------------------------------------------------------------------------


