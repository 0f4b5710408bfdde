"""Fit the simulated crowd's weights and noise level on real walkers (issue 14): whole tracks, at the game step the
crowd plays, on the exact demonstrated-action likelihood, from two starts.

    python experiments/fit_crowd.py --dataset ethucy --data-dir ../shared/data/ethucy --out crowd_ethucy.json
    python experiments/fit_crowd.py --dataset speedway --data-dir ../shared/data/speedway --out crowd_speedway.json
    python experiments/fit_crowd.py --dataset all --data-dir ../shared/data --out crowd_all.json

Data: ETH/UCY = the TRAINING files of the pooled sgan split (``ethucy/_pooled/train/*.txt``; never the test or
val files of any scene); Speedway = both recordings (pedestrian label). ``all`` = both.

Demonstrations (what the crowd plays, MairlCrowdParams defaults): every track is resampled onto the crowd's game
step (0.3 s; every 3rd frame of Speedway's 10 Hz, a cubic spline through ETH/UCY's 0.4 s samples) and cut into
consecutive games of ``horizon`` steps on one clock per recording; the walkers present through a game (median
speed of their track in [0.3, 2) m/s: movers above 2 m/s and people standing are removed) are grouped as the crowd
groups them (mairl.grouping, 6 m, at most 4 agents) and everybody else present within 6 m enters as a
constant-velocity obstacle. Each walker's goal is where the crowd would put it: tau v_pref ahead on the straight
line to the end of its track (tau = equilibrium_lookahead_time of the weights, v_pref = the track's median
speed; tau from the first start's weights, the same goals for both starts; the provenance records tau of the
start and of the fitted weights). Velocities are backward differences over one step,
controls velocity differences, as in mairl.irl.

Fit: mairl.irl.fit_shared_weights (one weight vector for all, L-BFGS-B on log theta, exact likelihood, central
differences; with ``--solve-from-rest`` every evaluation solves the games from rest, so that the objective does not
depend on the optimizer's path) from two starts; the weights file holds the first start's result, and its
provenance both fits' weights, objectives, gradient norms and their largest relative difference. Noise:
mairl.irl.estimate_action_noise at the fitted weights (behavioural acceleration noise, tracker jitter removed by the
lag-1 autocovariance).

The file is written to ``--out`` (never into the packages: a path inside mairl/ or socnav/ is refused); ship it by
copying it to mairl/weights/.
"""

from __future__ import annotations

import argparse
import hashlib
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

import mairl
from mairl.data.readers import load_speedway, load_standard_file
from mairl.dynamics import DoubleIntegrator
from mairl.features import CROWD_FEATURES, FeatureParams
from mairl.grouping import closest_approach, group_neighbours
from mairl.irl import NOISE_CRITERION, Demonstration, IRLConfig, estimate_action_noise, fit_shared_weights
from mairl.population import DEFAULT_PROXIMITY_RATE, SimNoise, WeightPopulation
from mairl.solver import Game, GameSolverConfig
from socnav.crowds.mairl import equilibrium_lookahead_time
from socnav.scenario.schema import MairlCrowdParams

REPO = Path(__file__).resolve().parents[1]
WALKER_MAX_SPEED = 2.0
"""Tracks with a median speed at or above this [m/s] are movers (scooters, cyclists, runners), not walkers."""
WALKER_MIN_SPEED = 0.3
"""Tracks with a median speed below this [m/s] are people standing (the crowd's pedestrians walk to goals)."""
RADIUS = 0.25
"""Disc radius of every agent [m] (the scenarios' flows use 0.25)."""
MAX_GAME = 4
NEIGHBOUR_RADIUS = 6.0
SOLVER_TOL = 1e-5
SOLVER_ITERATIONS = 200
"""Iteration cap of each game solve in the fit. At 60 (the earlier fixed cap) 1-2 of the 40 games of the crowd_all
fit did not converge near start B's end, the finite-difference gradient there was noise and B's line search failed
(L-BFGS-B ABNORMAL) 0.012 nats above A's optimum, on a slope that falls all the way to it; at 200 they converge."""


def _solves(fit) -> dict:
    return {"unconverged_solves": fit.unconverged_solves, "unconverged_evaluations": fit.unconverged_evaluations,
            "evaluations": fit.evaluations, "iterations": fit.iterations, "message": fit.message}


START_A = np.array([0.05, 1.0, 0.5, 0.2, 0.5])
"""The first start (goal, speed, effort, proximity, ttc)."""
START_B_FACTORS = np.array([3.0, 0.4, 2.5, 0.3, 3.0])
"""The second start is the first one's result times these factors (far from it on every weight)."""


@dataclass
class Track:
    """A track piece on the game clock: grid indices k0..k0+len-1, positions (L, 2) [m], its median speed."""

    k0: int
    xy: np.ndarray
    speed: float
    walker: bool


def _tracks(frame_t: np.ndarray, agent: np.ndarray, xy: np.ndarray, native_dt: float, dt: float) -> list[Track]:
    """Contiguous pieces of every agent's track, resampled onto the grid k dt (one clock per recording)."""
    out = []
    step = dt / native_dt
    exact = abs(step - round(step)) < 1e-9
    for a in np.unique(agent):
        rows = np.flatnonzero(agent == a)
        t = frame_t[rows]
        order = np.argsort(t)
        t, p = t[order], xy[rows][order]
        breaks = np.flatnonzero(np.diff(t) > 1.5 * native_dt) + 1  # tracker fragments: contiguous pieces only
        for tt, pp in zip(np.split(t, breaks), np.split(p, breaks), strict=True):
            if tt.shape[0] < 4:
                continue
            k = np.arange(int(np.ceil(tt[0] / dt - 1e-9)), int(np.floor(tt[-1] / dt + 1e-9)) + 1)
            if k.shape[0] < 4:
                continue
            if exact:
                idx = np.searchsorted(tt, k * dt - 1e-9)
                ok = np.abs(tt[np.minimum(idx, len(tt) - 1)] - k * dt) < 1e-6
                if not ok.all():
                    continue
                q = pp[idx]
            else:
                q = CubicSpline(tt, pp, axis=0)(k * dt)
            speed = float(np.median(np.linalg.norm(np.diff(q, axis=0), axis=1)) / dt)
            out.append(Track(int(k[0]), q, speed, WALKER_MIN_SPEED <= speed < WALKER_MAX_SPEED))
    return out


def load_recordings(dataset: str, data_dir: Path, dt: float) -> tuple[list[tuple[str, list[Track]]], list[Path]]:
    """(name, tracks) per recording, and the files read."""
    recs, files = [], []
    if dataset in ("ethucy", "all"):
        root = data_dir / "ethucy" if dataset == "all" else data_dir
        for path in sorted((root / "_pooled" / "train").glob("*.txt")):
            rec = load_standard_file(path, frame_step=10, dt=0.4)
            t = (rec.frame - rec.frame.min()) / rec.frame_step * rec.dt
            recs.append((path.name, _tracks(t, rec.agent, rec.xy, rec.dt, dt)))
            files.append(path)
    if dataset in ("speedway", "all"):
        root = data_dir / "speedway" if dataset == "all" else data_dir
        for path in sorted(root.glob("speedway_*.csv")):
            rec = load_speedway(path, classes=("pedestrian",), dt=0.1)
            t = (rec.frame - rec.frame.min()) * rec.dt
            recs.append((path.name, _tracks(t, rec.agent, rec.xy, rec.dt, dt)))
            files.append(path)
    if not files:
        raise SystemExit(f"fit_crowd: no data files for --dataset {dataset} under {data_dir}")
    return recs, files


@dataclass
class GameData:
    """One demonstrated game before its goals are set: states (T+1, M, 4), controls (T, M, 2), destinations
    (M, 2), v_pref (M,), obstacles (T+1, K, 2) and their velocities (or None)."""

    states: np.ndarray
    controls: np.ndarray
    dest: np.ndarray
    v_pref: np.ndarray
    obstacles: np.ndarray | None
    obstacle_velocities: np.ndarray | None
    source: str = ""


def build_games(recs: list[tuple[str, list[Track]]], dt: float, horizon: int) -> tuple[list[GameData], dict]:
    """Consecutive games of `horizon` steps on each recording's clock (see the module docstring)."""
    games, stats = [], {"walker_tracks": 0, "walker_steps": 0, "walker_steps_in_games": 0, "mover_tracks": 0}
    for name, tracks in recs:
        if not tracks:
            continue
        stats["walker_tracks"] += sum(t.walker for t in tracks)
        stats["mover_tracks"] += sum(not t.walker for t in tracks)
        stats["walker_steps"] += sum(t.xy.shape[0] for t in tracks if t.walker)
        k_end = max(t.k0 + t.xy.shape[0] for t in tracks)
        k_start = min(t.k0 for t in tracks)
        for k in range(k_start + 1, k_end - horizon - 1, horizon):  # needs k-1 .. k+horizon+... (T+2 samples)
            walkers, others = [], []
            for t in tracks:
                a, b = k - 1 - t.k0, k + horizon - t.k0  # local sample indices needed: a .. b
                if a >= 0 and b < t.xy.shape[0] and t.walker:
                    walkers.append(t.xy[a:b + 1])  # (T+2, 2): p_{-1} .. p_T
                    walkers[-1] = (walkers[-1], t)
                elif 0 <= k - t.k0 < t.xy.shape[0] and k - t.k0 >= 1:
                    j = k - t.k0
                    others.append((t.xy[j], (t.xy[j] - t.xy[j - 1]) / dt))
            if not walkers:
                continue
            pos = np.stack([w[0] for w in walkers])  # (M, T+2, 2)
            vel = np.diff(pos, axis=1) / dt  # (M, T+1, 2): v_0 .. v_T (backward differences)
            p = pos[:, 1:]  # p_0 .. p_T
            states = np.concatenate([p, vel], axis=-1).transpose(1, 0, 2)  # (T+1, M, 4)
            controls = (np.diff(vel, axis=1) / dt).transpose(1, 0, 2)  # (T, M, 2)
            dest = np.stack([w[1].xy[-1] for w in walkers])
            v_pref = np.array([w[1].speed for w in walkers])
            groups = group_neighbours(p[:, 0], NEIGHBOUR_RADIUS, MAX_GAME, None, vel[:, 0], horizon * dt, None, 1.0)
            for g in groups:
                m = g.members
                rest = [i for i in range(len(walkers)) if i not in set(m.tolist())]
                op = [p[i, 0] for i in rest] + [o[0] for o in others]
                ov = [vel[i, 0] for i in rest] + [o[1] for o in others]
                obstacles = obstacle_v = None
                if op:
                    op, ov = np.array(op), np.array(ov)
                    near = np.any(closest_approach(op, ov, 1.0, p[m, 0], vel[m, 0]) < NEIGHBOUR_RADIUS, axis=1)
                    if near.any():
                        tt = dt * np.arange(horizon + 1)
                        obstacles = (op[near][None] + ov[near][None] * tt[:, None, None])  # (T+1, K, 2)
                        obstacle_v = np.broadcast_to(ov[near][None], obstacles.shape).copy()
                games.append(GameData(states[:, m], controls[:, m], dest[m], v_pref[m], obstacles, obstacle_v,
                                      "speedway" if name.startswith("speedway") else "ethucy"))
                stats["walker_steps_in_games"] += horizon * m.shape[0]
    return games, stats


def lookahead_time(weights: np.ndarray, params: MairlCrowdParams) -> float:
    """The crowd's lookahead time tau [s] of weights (F,) (at the scenarios' control step 0.1 s)."""
    return float(equilibrium_lookahead_time(weights[:1], weights[1:2], weights[2:3], params.game_dt, params.horizon,
                                            params.terminal_goal_scale, params.replan_every * 0.1)[0])


def demonstrations(games: list[GameData], weights: np.ndarray, params: MairlCrowdParams,
                   proximity_rate: float = DEFAULT_PROXIMITY_RATE) -> list[Demonstration]:
    """The games with each walker's goal tau v_pref ahead toward its track's end, tau from `weights`, the proximity
    kernel (a d + 1)^-10 at rate a = `proximity_rate` [1/m]."""
    dt, horizon = params.game_dt, params.horizon
    tau = lookahead_time(weights, params)
    out = []
    for g in games:
        p0 = g.states[0, :, :2]
        e = g.dest - p0
        e = e / np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-9)
        goals = p0 + e * (tau * g.v_pref)[:, None]
        fp = FeatureParams.create(goals, g.v_pref, RADIUS, obstacles=g.obstacles, obstacle_radii=RADIUS,
                                  proximity_rate=proximity_rate, obstacle_velocities=g.obstacle_velocities)
        game = Game(DoubleIntegrator(dt), horizon, fp, CROWD_FEATURES, params.terminal_goal_scale)
        out.append(Demonstration(game, g.states, g.controls, np.zeros(g.states.shape[1], dtype=int)))
    return out


def _md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def _relative(path: Path) -> str:
    """A data path as written in provenance: ../shared/... when under the repository's sibling shared/, else its
    name (runs before this fix recorded names only)."""
    try:
        return str(Path("..") / "shared" / path.resolve().relative_to(REPO.parent.resolve() / "shared"))
    except ValueError:
        return path.name


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="experiments/fit_crowd.py", description=__doc__.splitlines()[0])
    p.add_argument("--dataset", choices=["ethucy", "speedway", "all"], required=True)
    p.add_argument("--data-dir", type=Path, required=True, help="the dataset's directory (all: the data root)")
    p.add_argument("--max-games", type=int, default=120,
                   help="games used (a seeded random subset; all: half from each data set; default 120)")
    p.add_argument("--seed", type=int, default=0, help="seed of the subset")
    p.add_argument("--max-iterations", type=int, default=40, help="L-BFGS-B iterations per fit")
    p.add_argument("--solver-iterations", type=int, default=SOLVER_ITERATIONS,
                   help="iteration cap of each game solve (an unconverged solve makes the objective and its "
                        f"finite-difference gradient noise; default {SOLVER_ITERATIONS})")
    p.add_argument("--gtol", type=float, default=1e-3, help="projected gradient norm of convergence")
    p.add_argument("--solve-from-rest", action="store_true",
                   help="solve every game from rest at every evaluation (mairl.irl.fit_shared_weights "
                        "warm_start=False): the objective is then a function of the weights alone; by default each "
                        "solve starts from the game's last solution, and where the solver ends depends on where it "
                        "starts, so the objective depends on the optimizer's path")
    p.add_argument("--single-start", action="store_true",
                   help="fit from the first start only (no starts agreement; for a time-bounded run)")
    p.add_argument("--proximity-rate", type=float, default=DEFAULT_PROXIMITY_RATE,
                   help="rate a [1/m] of the proximity kernel (a d + 1)^-10 the weights are fitted with and the "
                        f"crowd plays (0 < a < 1 / (2 r) for discs of radius r = {RADIUS} m; default "
                        f"{DEFAULT_PROXIMITY_RATE}: the paper's, several metres of range)")
    p.add_argument("--out", type=Path, required=True, help="weights JSON to write (not inside the packages)")
    args = p.parse_args(argv)
    out = args.out.resolve()
    for pkg in ("mairl", "socnav"):
        if (REPO / pkg).resolve() in out.parents:
            p.error(f"argument --out: {args.out} lies inside the {pkg} package; write elsewhere and copy it")
    if args.solver_iterations < 1:
        p.error(f"argument --solver-iterations: {args.solver_iterations} must be >= 1")
    if not (0.0 < args.proximity_rate < 0.5 / RADIUS):
        p.error(f"argument --proximity-rate: {args.proximity_rate:g} must lie in (0, {0.5 / RADIUS:g}) (the kernel "
                f"(a d + 1)^-10 is singular for overlapping discs of radius {RADIUS} m beyond that)")
    params = MairlCrowdParams()
    t0 = time.perf_counter()
    recs, files = load_recordings(args.dataset, args.data_dir, params.game_dt)
    games, stats = build_games(recs, params.game_dt, params.horizon)
    rng = np.random.default_rng(args.seed)
    kinds = sorted({g.source for g in games})  # all: half of the subset from each data set (ETH/UCY has ~30x more)
    quota = {k: args.max_games // len(kinds) + (i < args.max_games % len(kinds)) for i, k in enumerate(kinds)}
    chosen = []
    for k in kinds:
        mine = [g for g in games if g.source == k]
        pick = np.sort(rng.choice(len(mine), quota[k], replace=False)) if len(mine) > quota[k] else range(len(mine))
        chosen += [mine[i] for i in pick]
    games = chosen
    agents = sum(g.states.shape[1] for g in games)
    print(f"{len(games)} games, {agents} walker-games ({stats})", flush=True)
    config = IRLConfig(solver=GameSolverConfig(tol=SOLVER_TOL, max_iterations=args.solver_iterations))

    def fit(start, demos, label):
        t = time.perf_counter()
        r = fit_shared_weights(demos, start, config, max_iterations=args.max_iterations, gtol=args.gtol,
                               fd_step=1e-2, warm_start=not args.solve_from_rest)
        print(f"{label}: weights {np.round(r.weights, 5).tolist()} objective {r.objective:.5f} gradient norm "
              f"{r.gradient_norm:.2e} ({r.message}; {r.iterations} it, {time.perf_counter() - t:.0f} s; unconverged "
              f"solves {r.unconverged_solves} at the end, {r.unconverged_evaluations} of {r.evaluations} "
              "evaluations had some)", flush=True)
        return r

    demos = demonstrations(games, START_A, params, args.proximity_rate)
    a = fit(START_A, demos, "start A")
    b = None if args.single_start else fit(START_A * START_B_FACTORS, demos, "start B")
    tau_goals, tau_fit = (float(lookahead_time(w, params)) for w in (START_A, a.weights))
    agreement = float("nan") if b is None else float(np.max(np.abs(b.weights / a.weights - 1.0)))
    noise = estimate_action_noise(demos, a.weights, config)
    print(f"starts agree within {100 * agreement:.2f}%; noise: behaviour std "
          f"{np.sqrt(noise.behaviour_var).round(3).tolist()} m/s^2, jitter std "
          f"{np.sqrt(noise.jitter_var).round(3).tolist()} m, policy var {noise.policy_var:.3f}, "
          f"scale {noise.covariance_scale:.4f}", flush=True)
    command = "python experiments/fit_crowd.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    provenance = {
        "source": "experiments/fit_crowd.py: shared crowd weights, exact demonstrated-action likelihood",
        "command": command,
        "code_version": mairl.__version__,
        "data_files_md5": {_relative(f): _md5(f) for f in files},
        "proximity_rate": args.proximity_rate, "dt": params.game_dt, "horizon": params.horizon,
        "terminal_goal_scale": params.terminal_goal_scale,
        "games": len(games), "walker_games": agents, "data": stats,
        "walker_speed_range_mps": [WALKER_MIN_SPEED, WALKER_MAX_SPEED], "radius": RADIUS,
        "objective_nll_per_action": a.objective, "gradient": a.gradient.tolist(),
        "gradient_norm": a.gradient_norm, "converged": a.converged, "iterations": a.iterations,
        "lookahead_time_s": {"goals": tau_goals, "fitted_weights": tau_fit},
        "starts": {"A": {"start": START_A.tolist(), "weights": a.weights.tolist(), "objective": a.objective,
                         "gradient_norm": a.gradient_norm, "converged": a.converged, **_solves(a)},
                   **({} if b is None else {"B": {
                       "start": (START_A * START_B_FACTORS).tolist(), "weights": b.weights.tolist(),
                       "objective": b.objective, "gradient_norm": b.gradient_norm, "converged": b.converged,
                       **_solves(b)}})},
        "starts_max_relative_difference": agreement,
        "noise": {"residual_var": noise.residual_var.tolist(), "lag1_cov": noise.lag1_cov.tolist(),
                  "jitter_var_m2": noise.jitter_var.tolist(), "behaviour_var": noise.behaviour_var.tolist(),
                  "policy_var": noise.policy_var, "num_actions": noise.num_actions},
        "population": "one shared weight vector: log_cov is 1e-4 I (no per-agent heterogeneity is fitted)",
        "fit_seconds": round(time.perf_counter() - t0, 1),
        "games_solved_from_rest": bool(args.solve_from_rest),
        "game_solver": {"tol": SOLVER_TOL, "max_iterations": args.solver_iterations},
    }
    sim_noise = SimNoise(noise.covariance_scale, float(np.sqrt(np.mean(noise.behaviour_var))),
                         float(np.sqrt(np.mean(noise.jitter_var))), noise.dt, NOISE_CRITERION)
    pop = WeightPopulation(CROWD_FEATURES, np.log(a.weights), 1e-4 * np.eye(len(CROWD_FEATURES)), agents,
                           provenance, sim_noise, args.proximity_rate)
    out.parent.mkdir(parents=True, exist_ok=True)
    pop.save(out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
