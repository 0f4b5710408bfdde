"""Experiments above the library: scripts run from the repository root as ``python experiments/NAME.py ...``.

Nothing in :mod:`mairl` or :mod:`socnav` imports them, and nothing here writes into the installed packages; the
tests import them as ``experiments.NAME`` (tests/conftest.py puts the repository root on ``sys.path``).

- ``paper.py``: the MAIRL paper's Speedway experiment (results/paper).
- ``calibrate_sim_cov.py``: the simulator calibration of the mairl forecaster's mean and covariance
  (``sim_mean_gain``, ``sim_cov_scale``),
  written into a weights file the user names (shipping it is a copy, see results/planners/README.md).
- ``dev_predict.py``: the game predictors' settings on a development split (results/prediction/dev*.md).
- ``summarize_planners.py``: the planner comparison table of results/planners/README.md.
"""
