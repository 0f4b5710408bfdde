"""The Quick start demo: solve a 3-pedestrian crossing game, draw it, and summarize it.

Writes OUT/crossing.png (nominal trajectories, sampled max-ent rollouts, 1-sigma position ellipses) and
OUT/summary.txt (solver status, timing, separations, goal errors, repair diagnostics).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from mairl.policy import propagate_moments, sample_rollouts
from mairl.scenes import three_agent_crossing
from mairl.solver import GameSolverConfig, solve_game

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple")


def run_demo(out_dir: str | Path, seed: int = 0, num_samples: int = 30) -> int:
    """Solve the crossing game, write the figure and the summary; returns 0 when the solver converged."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    game, x0, theta = three_agent_crossing()
    config = GameSolverConfig(temperature=0.3)
    t0 = time.perf_counter()
    sol = solve_game(game, x0, theta, config)
    solve_ms = 1e3 * (time.perf_counter() - t0)
    policy = sol.policy()
    rollouts = sample_rollouts(policy, x0, num_samples, np.random.default_rng(seed))
    moments = propagate_moments(policy, x0)

    fig, ax = plt.subplots(figsize=(6.5, 6.5))
    N = game.num_agents
    for i in range(N):
        c = COLORS[i % len(COLORS)]
        for m in range(num_samples):
            ax.plot(rollouts.states[m, :, i, 0], rollouts.states[m, :, i, 1], color=c, alpha=0.12, lw=0.8)
        traj = sol.agent_states[:, i]
        ax.plot(traj[:, 0], traj[:, 1], color=c, lw=2.2, label=f"pedestrian {i} (nominal)")
        for t in range(0, game.horizon + 1, 5):
            block = moments.cov[t, 4 * i:4 * i + 2, 4 * i:4 * i + 2]
            vals, vecs = np.linalg.eigh(block)
            angle = np.degrees(np.arctan2(vecs[1, 1], vecs[0, 1]))
            w, h = 2 * np.sqrt(np.maximum(vals[::-1], 0))
            ax.add_patch(Ellipse(traj[t, :2], w, h, angle=angle, fill=False, color=c, lw=0.8, alpha=0.8))
            circle = plt.Circle(traj[t, :2], game.params.radii[i], color=c, alpha=0.25)
            ax.add_patch(circle)
        ax.plot(*game.params.goals[i], marker="*", ms=14, color=c, mec="k")
        ax.plot(*traj[0, :2], marker="o", ms=7, color=c, mec="k")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"Max-ent feedback Nash crossing: {N} pedestrians, {game.horizon} x {game.dynamics.dt} s\n"
                 f"thin: {num_samples} sampled rollouts, ellipses: 1-sigma every 1 s, discs: radius")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "crossing.png", dpi=130)
    plt.close(fig)

    summary = [
        "socnav demo: 3-pedestrian crossing, max-ent feedback Nash game (mairl.solve_game)",
        sol.summary(),
        f"solve time: {solve_ms:.1f} ms (one run, includes first-call overheads)",
        f"temperature: {config.temperature}, sampled rollouts: {num_samples} (seed {seed})",
        f"final position std per agent: "
        f"{np.array2string(np.sqrt(moments.cov[-1].diagonal().reshape(N, 4)[:, :2].mean(1)), precision=3)} m",
        f"figure: {out / 'crossing.png'}",
    ]
    text = "\n".join(summary) + "\n"
    (out / "summary.txt").write_text(text)
    print(text, end="")
    return 0 if sol.converged else 1
