"""The population of pedestrian cost weights: a log-normal distribution fitted to per-agent weights.

Used as the prior for agents never seen in training (prediction) and to draw the weights of simulated pedestrians.
Weights are positive, so the model is Gaussian in log theta: log theta ~ N(log_mean, log_cov).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mairl.features import DEFAULT_FEATURES
from mairl.scenes import DEFAULT_THETA

DEFAULT_PROXIMITY_RATE = 0.2
"""The proximity kernel's rate a [1/m], f(d) = (a d + 1)^-10, of a weights file without a ``proximity_rate`` field
(every file made before it was fitted: the paper's kernel, mairl.features.FeatureParams' default)."""

DEFAULT_SIM_NOISE_SCALE = 1.0
"""The simulation noise scale of a weights file without a ``sim_noise`` field (files made before issue 14): 1, the
policy covariance at temperature 1, which is how those files were played (their episodes are unchanged)."""


@dataclass(frozen=True)
class SimNoise:
    """The action noise of simulated pedestrians, fitted separately from the weights (the temperature is not
    identifiable jointly with them: it is a scale convention, DESIGN.md section 2).

    covariance_scale: c >= 0; a simulated pedestrian's control noise is N(0, c Sigma), Sigma the max-ent policy
        covariance at temperature 1 (0: mean actions).
    accel_std_mps2: the behavioural acceleration noise per axis [m/s^2] the scale was matched to.
    jitter_std_m: the tracker position noise per axis [m] removed from the residuals.
    dt: the time step [s] of the estimate (the game step the crowd plays).
    criterion: how it was estimated (one line).
    """

    covariance_scale: float
    accel_std_mps2: float = float("nan")
    jitter_std_m: float = float("nan")
    dt: float = float("nan")
    criterion: str = ""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.covariance_scale) and self.covariance_scale >= 0):
            raise ValueError(f"SimNoise: covariance_scale must be finite and >= 0, got {self.covariance_scale!r}")

    def to_dict(self) -> dict:
        return {"covariance_scale": self.covariance_scale, "accel_std_mps2": self.accel_std_mps2,
                "jitter_std_m": self.jitter_std_m, "dt": self.dt, "criterion": self.criterion}

    @staticmethod
    def from_dict(d: dict, source: str = "<dict>") -> SimNoise:
        if not isinstance(d, dict) or "covariance_scale" not in d:
            raise ValueError(f"{source}: sim_noise must be an object with a 'covariance_scale' field")
        try:
            return SimNoise(float(d["covariance_scale"]), float(d.get("accel_std_mps2", "nan")),
                            float(d.get("jitter_std_m", "nan")), float(d.get("dt", "nan")), str(d.get("criterion", "")))
        except (TypeError, ValueError) as err:
            raise ValueError(f"{source}: sim_noise: {err}") from None


@dataclass(frozen=True, eq=False)
class WeightPopulation:
    """Log-normal distribution of per-agent weight vectors.

    features: names of the F features (column order).
    log_mean: (F,) mean of log theta.
    log_cov: (F, F) covariance of log theta (symmetric positive semi-definite).
    num_agents: how many per-agent weight vectors it was fitted to (0 for a hand-set prior).
    provenance: free-form record of where it came from (data files, command, version, date).
    sim_noise: the fitted action noise of simulated pedestrians (None: DEFAULT_SIM_NOISE_SCALE, see
        :attr:`sim_noise_scale`).
    proximity_rate: the rate a [1/m] of the proximity kernel (a d + 1)^-10 the weights were fitted with and the
        crowd plays them with (larger: shorter range; 0.2, the paper's, reaches several metres).
    """

    features: tuple[str, ...]
    log_mean: np.ndarray
    log_cov: np.ndarray
    num_agents: int = 0
    provenance: dict | None = None
    sim_noise: SimNoise | None = None
    proximity_rate: float = DEFAULT_PROXIMITY_RATE

    @property
    def sim_noise_scale(self) -> float:
        """The covariance scale c of simulated pedestrians' action noise: the file's sim_noise, else
        DEFAULT_SIM_NOISE_SCALE (1: files made before issue 14)."""
        return DEFAULT_SIM_NOISE_SCALE if self.sim_noise is None else float(self.sim_noise.covariance_scale)

    def __post_init__(self) -> None:
        F = len(self.features)
        mean = np.asarray(self.log_mean, dtype=float)
        cov = np.asarray(self.log_cov, dtype=float)
        if mean.shape != (F,) or cov.shape != (F, F):
            raise ValueError(f"WeightPopulation: log_mean must be ({F},) and log_cov ({F}, {F}), got "
                             f"{mean.shape} and {cov.shape}")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
            raise ValueError("WeightPopulation: log_mean and log_cov must be finite")
        if np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() < -1e-9:
            raise ValueError("WeightPopulation: log_cov must be positive semi-definite")
        if not (np.isfinite(self.proximity_rate) and self.proximity_rate > 0):
            raise ValueError(f"WeightPopulation: proximity_rate must be finite and > 0, got {self.proximity_rate!r}")
        object.__setattr__(self, "log_mean", mean)
        object.__setattr__(self, "log_cov", 0.5 * (cov + cov.T))

    @staticmethod
    def fit(weights: np.ndarray, features: tuple[str, ...], shrinkage: float = 1e-3,
            provenance: dict | None = None) -> WeightPopulation:
        """Fit to per-agent weights (K, F) > 0: the sample mean and covariance of log theta (+ shrinkage I)."""
        w = np.asarray(weights, dtype=float)
        if w.ndim != 2 or w.shape[1] != len(features) or w.shape[0] < 1:
            raise ValueError(f"WeightPopulation.fit: weights must be (K >= 1, {len(features)}), got {w.shape}")
        if np.any(w <= 0) or not np.all(np.isfinite(w)):
            raise ValueError("WeightPopulation.fit: weights must be positive and finite")
        logs = np.log(w)
        cov = np.cov(logs.T, ddof=1) if w.shape[0] > 1 else np.zeros((w.shape[1], w.shape[1]))
        cov = np.atleast_2d(cov) + shrinkage * np.eye(w.shape[1])
        return WeightPopulation(tuple(features), logs.mean(axis=0), cov, int(w.shape[0]), provenance)

    @staticmethod
    def default() -> WeightPopulation:
        """A hand-set prior (the demo weights, 20% log-spread), for code that wants weights independent of the
        learned ones (also by name: :func:`hand_set_population`); never a silent stand-in for missing weights."""
        mean = np.log([DEFAULT_THETA[f] for f in DEFAULT_FEATURES])
        return WeightPopulation(DEFAULT_FEATURES, mean, 0.2**2 * np.eye(len(DEFAULT_FEATURES)), 0,
                                {"source": "hand-set default (mairl.scenes.DEFAULT_THETA), not learned"})

    @property
    def median(self) -> np.ndarray:
        """(F,) the median weights exp(log_mean)."""
        return np.exp(self.log_mean)

    def sample(self, num: int, rng: np.random.Generator) -> np.ndarray:
        """(num, F) weight vectors drawn from the population with an explicit generator."""
        return np.exp(rng.multivariate_normal(self.log_mean, self.log_cov, size=num, method="eigh"))

    def log_density(self, weights: np.ndarray) -> np.ndarray:
        """log N(log theta | log_mean, log_cov) of weights (..., F) (density of log theta, not of theta)."""
        z = np.log(np.asarray(weights, dtype=float)) - self.log_mean
        cov = self.log_cov + 1e-12 * np.eye(len(self.features))
        sol = np.linalg.solve(cov, z[..., None])[..., 0]
        _, logdet = np.linalg.slogdet(cov)
        return -0.5 * (np.sum(z * sol, axis=-1) + logdet + len(self.features) * np.log(2 * np.pi))

    def to_dict(self) -> dict:
        out = {"features": list(self.features), "log_mean": self.log_mean.tolist(),
               "log_cov": self.log_cov.tolist(), "median": self.median.tolist(), "num_agents": self.num_agents,
               "provenance": self.provenance or {}, "proximity_rate": self.proximity_rate}
        if self.sim_noise is not None:
            out["sim_noise"] = self.sim_noise.to_dict()
        return out

    @staticmethod
    def from_dict(d: dict, source: str = "<dict>") -> WeightPopulation:
        if not isinstance(d, dict):
            raise ValueError(f"{source}: expected a JSON object holding a weight population, got {type(d).__name__}")
        try:
            noise = None if d.get("sim_noise") is None else SimNoise.from_dict(d["sim_noise"], source)
            return WeightPopulation(tuple(d["features"]), np.asarray(d["log_mean"], dtype=float),
                                    np.asarray(d["log_cov"], dtype=float), int(d.get("num_agents", 0)),
                                    d.get("provenance"), noise,
                                    float(d.get("proximity_rate", DEFAULT_PROXIMITY_RATE)))
        except KeyError as err:
            raise ValueError(f"{source}: missing field {err.args[0]!r} of a weight population") from None
        except (TypeError, ValueError) as err:
            raise ValueError(f"{source}: not a weight population ({err})") from None

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @staticmethod
    def load(path: str | Path) -> WeightPopulation:
        path = Path(path)
        try:
            data = json.loads(path.read_bytes().decode("utf-8"))
        except UnicodeDecodeError as err:
            raise ValueError(f"{path}: not a UTF-8 JSON text file (byte offset {err.start})") from None
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: not valid JSON ({err})") from None
        if isinstance(data, dict) and "population" in data:
            data = data["population"]
        return WeightPopulation.from_dict(data, source=str(path))


SHIPPED_WEIGHTS_RECIPE = ("mairl fit --dataset speedway --data-dir DATA/speedway --scenes dense --goals endpoint "
                          "--settings shipped --out weights.json, then the covariance calibration "
                          "(README, 'Learning pedestrian rewards'), and copy the file there")
"""How the shipped weights file is made (the README's commands), quoted by MissingWeightsError."""


SHIPPED_CROWD_WEIGHTS_RECIPE = ("python experiments/fit_crowd.py --dataset all --data-dir DATA --out crowd_all.json, "
                                "and copy the file there (mairl/weights/README.md)")
"""How the shipped crowd weights file is made, quoted by MissingWeightsError for that file."""


class MissingWeightsError(FileNotFoundError, ValueError):
    """The shipped learned weights file is not where the package expects it (path: the expected file; recipe: how
    to make it). Both a FileNotFoundError and a ValueError, so that callers reporting bad inputs as ValueError
    report it too."""

    def __init__(self, path: Path, recipe: str = SHIPPED_WEIGHTS_RECIPE) -> None:
        super().__init__(f"{path}: the shipped MAIRL weights file is missing; make it with {recipe} "
                         "(for the hand-set prior instead, use mairl.population.hand_set_population())")
        self.path = path


def shipped_weights_path() -> Path:
    """Where the package's default learned weights live (mairl/weights/speedway_dense.json)."""
    return Path(__file__).with_name("weights") / "speedway_dense.json"


def shipped_crowd_weights_path() -> Path:
    """Where the simulated crowd's default weights and noise level live (mairl/weights/crowd_all.json: fitted for
    simulation on the walkers of ETH/UCY's training files and both Speedway recordings, experiments/fit_crowd.py;
    the predictor's default stays :func:`shipped_weights_path`)."""
    return Path(__file__).with_name("weights") / "crowd_all.json"


def load_default_crowd_population() -> WeightPopulation:
    """The shipped crowd population (:func:`shipped_crowd_weights_path`); MissingWeightsError when it is absent."""
    path = shipped_crowd_weights_path()
    if not path.is_file():
        raise MissingWeightsError(path, SHIPPED_CROWD_WEIGHTS_RECIPE)
    return WeightPopulation.load(path)


def hand_set_population() -> WeightPopulation:
    """The hand-set prior (:meth:`WeightPopulation.default`: the demo weights, 20% log-spread), by name, for tests
    and code that want weights that do not depend on the shipped file."""
    return WeightPopulation.default()


def load_default_population() -> WeightPopulation:
    """The shipped learned population (:func:`shipped_weights_path`). MissingWeightsError, naming the expected path
    and how to make the file, when it is absent: there is no silent fallback (use :func:`hand_set_population` for
    the hand-set prior)."""
    path = shipped_weights_path()
    if not path.is_file():
        raise MissingWeightsError(path)
    return WeightPopulation.load(path)
