"""The edge of the prediction benchmark: progress bar, metrics.json, table.md and figures.

Everything that touches files, the terminal or matplotlib lives here (matplotlib with the Agg backend and tqdm
are imported lazily, inside the functions that need them); :mod:`mairl.evaluate` stays pure.

Outputs of :func:`write_report` in ``out_dir``:
- ``metrics.json``: ``results[predictor][scene][metric]`` (scene ``"mean"`` included), units, definitions,
  protocol per scene, data counts (what the readers and the windowing kept and filtered), the command.
- ``timing.json``: wall time of fitting and of predicting per (predictor, scene); kept apart so that
  ``metrics.json`` is identical from run to run.
- ``table.md``: the same numbers as Markdown tables.
- ``rmse_cdf.png``: cumulative distribution of per-trajectory RMSE, every predictor, per scene and pooled.
- ``qualitative.png``: a few of the densest test windows: observed past and true future (solid; the future
  faded) against each predictor's mean forecast (dashed).
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mairl import __version__
from mairl.data.protocols import SceneSplit
from mairl.evaluate import MEAN_SCENE, Evaluation, evaluate, metric_units, scene_contexts
from mairl.predictors import ScenePredictor
from mairl.report import jsonable
from mairl.report import write_report as write_experiment_report
from mairl.types import as_mixture

__all__ = ["evaluate_with_progress", "write_report"]

DEFINITIONS = {
    "ade": "mean over agent-windows and predicted steps of the L2 error of the forecast mean (of a mixture: the "
    "mixture mean)",
    "fde": "mean over agent-windows of the L2 error of the forecast mean at the last step",
    "min_ade_K": "per agent-window, the smallest ADE over K independent trajectory samples of the forecast (mode by "
    "weight, then a trajectory); averaged over agent-windows",
    "min_fde_K": "per agent-window, the smallest FDE over K independent trajectory samples; averaged over "
    "agent-windows",
    "min_ade_K_lattice": "as min_ade_K from K lattice draws of the same forecast: modes by systematic sampling of "
    "the weights, each mode's normal pairs a randomly shifted polar rank-1 lattice (each draw marginally exact); "
    "the same rule for a Gaussian (K = 1) and a mixture",
    "min_fde_K_lattice": "as min_fde_K from the K lattice draws",
    "nll": "Gaussian negative log-likelihood of the true position under each step's marginal, "
    "0.5 d^2 + 0.5 log det(cov) + log(2 pi), nats, positions in metres; averaged over agent-windows and steps "
    "(of a mixture: -log sum_k w_k N(x; mu_k, S_k))",
    "coverage_P": "fraction of (agent-window, step) pairs with squared Mahalanobis distance <= chi2_2.ppf(P) (of a "
    "mixture: inside its highest-density region of mass P, the truth's HDR mass estimated from 400 samples of the "
    "step's marginal)",
    "n_windows": "test windows (20 steps, >= 2 agents present at all 20)",
    "n_agent_windows": "(agent, window) pairs scored",
    "mean": "scene 'mean' = unweighted average of the scenes' metrics; its counts are totals",
}


def evaluate_with_progress(
    predictors: Sequence[str],
    scenes: Sequence[SceneSplit],
    *,
    seed: int = 0,
    k: int = 20,
    show: bool = True,
) -> Evaluation:
    """:func:`mairl.evaluate.evaluate` with a tqdm progress bar on stderr (one tick per scored test window).

    The bar appears only when ``show`` is true and stderr is a terminal.
    """
    from tqdm import tqdm

    total = len(predictors) * sum(len(s.test) for s in scenes)
    # disable=None: tqdm shows the bar only when stderr is a terminal (no bar noise in CI logs).
    with tqdm(total=total, desc="evaluate", unit="window", disable=None if show else True, file=sys.stderr) as bar:
        return evaluate(predictors, scenes, seed=seed, k=k, progress=bar.update)


def _round(x: float, nd: int = 6) -> float:
    return round(float(x), nd) if isinstance(x, float) else x


def metrics_document(evaluation: Evaluation, *, dataset: str, command: str) -> dict[str, object]:
    """The content of metrics.json (plain JSON types; non-finite values become null)."""
    results = {
        p: {s: {m: _round(v) for m, v in row.items()} for s, row in per_scene.items()}
        for p, per_scene in evaluation.results().items()
    }
    fits = {p: {s: evaluation.fitted[p, s].fit_report for s in evaluation.scene_names
                if getattr(evaluation.fitted.get((p, s)), "fit_report", None)}
            for p in evaluation.predictors}
    fits = {p: v for p, v in fits.items() if v}
    extra = {"fits": fits} if fits else {}  # what the fits learned (weights, gradient norm), where a model says
    return jsonable(
        {
            **extra,
            "command": command,
            "dataset": dataset,
            "mairl_version": __version__,
            "seed": evaluation.seed,
            "k": evaluation.k,
            "predictors": list(evaluation.predictors),
            "scenes": [*evaluation.scene_names, MEAN_SCENE],
            "units": metric_units(evaluation.k),
            "definitions": DEFINITIONS,
            "results": results,
            "protocol": {s.name: s.protocol for s in evaluation.scenes},
            "data": {s.name: s.as_dict() for s in evaluation.scenes},
        }
    )  # type: ignore[return-value]


def timing_document(evaluation: Evaluation) -> dict[str, object]:
    return {
        p: {
            s: {
                "fit_s": round(evaluation.fit_seconds.get((p, s), float("nan")), 4),
                "predict_s": round(evaluation.predict_seconds.get((p, s), float("nan")), 4),
            }
            for s in evaluation.scene_names
        }
        for p in evaluation.predictors
    }


def _fmt(x: float | None, nd: int = 2) -> str:
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def table_markdown(evaluation: Evaluation, *, dataset: str, command: str) -> str:
    """Markdown tables: ADE/FDE, minADE/minFDE@K, NLL, coverage, counts; predictors x scenes."""
    res = evaluation.results()
    scenes = [*evaluation.scene_names, MEAN_SCENE]
    k = evaluation.k
    head = "| predictor | " + " | ".join(scenes) + " |\n|---|" + "---:|" * len(scenes) + "\n"

    def table(title: str, cell: object) -> str:
        rows = "".join(
            f"| {p} | " + " | ".join(cell(res[p][s]) for s in scenes) + " |\n"  # type: ignore[operator]
            for p in evaluation.predictors
        )
        return f"### {title}\n\n{head}{rows}\n"

    out = [
        f"# Prediction benchmark: {dataset}\n\n",
        f"Command: `{command}`\n\n",
        f"Observe 8 steps, predict 12 (2.5 Hz); averages over agent-windows; `mean` = unweighted mean of the "
        f"scenes (counts: totals). Best-of-{k} from {k} trajectory samples of each forecast, seed "
        f"{evaluation.seed}.\n\n",
        table("ADE / FDE [m] (forecast mean)", lambda r: f"{_fmt(r['ade'])} / {_fmt(r['fde'])}"),
        table(f"minADE / minFDE @{k} [m], independent draws: {k} independent draws of every forecast (modes by "
              "weight, then a trajectory; the field's convention)",
              lambda r: f"{_fmt(r[f'min_ade_{k}'])} / {_fmt(r[f'min_fde_{k}'])}"),
        table(f"minADE / minFDE @{k} [m], lattice draws: {k} draws of every forecast, modes by systematic sampling "
              "and each mode's normal pairs a randomized lattice (each draw marginally exact, the draws spread "
              "evenly; a Gaussian and a mixture drawn alike)",
              lambda r: f"{_fmt(r[f'min_ade_{k}_lattice'])} / {_fmt(r[f'min_fde_{k}_lattice'])}"),
        table("NLL of the forecast density (Gaussian, or the Gaussian mixture's) [nats per agent per step, positions "
              "in m]", lambda r: _fmt(r["nll"])),
        table(
            "Coverage of the 50 / 90 / 95 % regions: Mahalanobis ellipses of a Gaussian, highest-density regions of a "
            "mixture (nominal 0.50 / 0.90 / 0.95)",
            lambda r: f"{_fmt(r['coverage_50'])} / {_fmt(r['coverage_90'])} / {_fmt(r['coverage_95'])}",
        ),
        table("Test windows / agent-windows", lambda r: f"{r['n_windows']} / {r['n_agent_windows']}"),
        "### Protocol\n\n",
        "".join(f"- **{s.name}**: {s.protocol}; {len(s.train)} training windows\n" for s in evaluation.scenes),
        "\nMetric definitions and the data counts (what the readers and the windowing filtered) are in "
        "metrics.json.\n",
    ]
    return "".join(out)


def _plot_rmse_cdf(evaluation: Evaluation, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [*evaluation.scene_names, "all scenes"]
    ncol = min(len(panels), 3)
    nrow = math.ceil(len(panels) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.4 * nrow), squeeze=False)
    for ax, panel in zip(axes.flat, panels, strict=False):
        for p in evaluation.predictors:
            if panel == "all scenes":
                rmse = np.concatenate([evaluation.scores[p, s].rmse for s in evaluation.scene_names])
            else:
                rmse = evaluation.scores[p, panel].rmse
            if rmse.size == 0:
                continue
            x = np.sort(rmse)
            ax.step(x, np.arange(1, x.size + 1) / x.size, where="post", label=f"{p} (median {np.median(x):.2f} m)")
        ax.set_title(panel)
        ax.set_xlabel("per-trajectory RMSE [m]")
        ax.set_ylabel("fraction of agent-windows")
        ax.set_ylim(0, 1)
        ax.set_xlim(left=0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
    for ax in list(axes.flat)[len(panels) :]:
        ax.set_visible(False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _densest_windows(evaluation: Evaluation, n: int) -> list[tuple[SceneSplit, int]]:
    """Up to n (scene, window index) pairs: the densest test windows, taken round-robin over the scenes."""
    ranked = []
    for s in evaluation.scenes:
        counts = np.array([w.n_agents for w in s.test.windows])
        order = np.argsort(-counts, kind="stable")
        # Skip windows that overlap a chosen one by more than half, so panels differ.
        chosen: list[int] = []
        for i in order:
            if all(abs(int(i) - j) >= 10 for j in chosen):
                chosen.append(int(i))
            if len(chosen) >= n:
                break
        ranked.append((s, chosen))
    picks: list[tuple[SceneSplit, int]] = []
    for r in range(n):
        for s, chosen in ranked:
            if r < len(chosen) and len(picks) < n:
                picks.append((s, chosen[r]))
    return picks


def _plot_qualitative(evaluation: Evaluation, path: Path, n_panels: int = 4) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    picks = _densest_windows(evaluation, n_panels)
    if not picks:
        return
    ncol = min(len(picks), 2)
    nrow = math.ceil(len(picks) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(6.0 * ncol, 5.2 * nrow), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    rng = np.random.default_rng(evaluation.seed)
    for ax, (scene, wi) in zip(axes.flat, picks, strict=False):
        w = scene.test.windows[wi]
        for a in range(w.n_agents):
            obs, fut = w.xy[a, : w.n_obs], w.xy[a, w.n_obs - 1 :]
            ax.plot(obs[:, 0], obs[:, 1], "-", color="k", lw=1.4)
            ax.plot(fut[:, 0], fut[:, 1], "-", color="k", lw=1.4, alpha=0.3)
            ax.plot(*obs[-1], "o", color="k", ms=3)
        for pi, p in enumerate(evaluation.predictors):
            model = evaluation.fitted[p, scene.name]
            if isinstance(model, ScenePredictor):  # its scene context: the test file up to the window's present
                forecast = model.predict_in_scene(w.observation, w.n_pred, rng, scene_contexts(scene.test.windows)[wi])
            else:
                forecast = model.predict(w.observation, w.n_pred, rng)
            fmean = as_mixture(forecast).mixture_mean()  # (N, H, 2); a Gaussian's own mean
            mean = np.concatenate([w.xy[:, w.n_obs - 1 : w.n_obs], fmean], axis=1)  # (N, H + 1, 2)
            for a in range(w.n_agents):
                ax.plot(mean[a, :, 0], mean[a, :, 1], "--", color=colors[pi % len(colors)], lw=1.2,
                        label=p if a == 0 else None)
        ax.plot([], [], "-", color="k", label="observed (8 steps)")
        ax.plot([], [], "-", color="k", alpha=0.3, label="true future (12 steps)")
        ax.set_title(f"{scene.name}: window {wi}, {w.n_agents} agents, frames {w.frame[0]}-{w.frame[-1]}", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="best")
    for ax in list(axes.flat)[len(picks) :]:
        ax.set_visible(False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(
    evaluation: Evaluation, out_dir: str | Path, *, dataset: str, command: str, figures: bool = True
) -> dict[str, Path]:
    """Write metrics.json, timing.json, table.md and (unless ``figures`` is False) the figures with
    :func:`mairl.report.write_report`; return the paths."""
    drawings = {
        "rmse_cdf.png": lambda path: _plot_rmse_cdf(evaluation, path),
        "qualitative.png": lambda path: _plot_qualitative(evaluation, path),
    }
    return write_experiment_report(
        out_dir,
        command=command,
        versions={"mairl": __version__},
        document=metrics_document(evaluation, dataset=dataset, command=command),
        table=table_markdown(evaluation, dataset=dataset, command=command),
        files={"timing.json": json.dumps(timing_document(evaluation), indent=2) + "\n"},
        figures=drawings if figures else None,
    )
