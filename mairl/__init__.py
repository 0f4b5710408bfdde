"""mairl: learning and predicting pedestrians with multi-agent maximum-entropy inverse RL.

numpy/scipy only; never imports socnav, pymunk or cvxpy.
"""

__version__ = "0.1.0"

# Public names are re-exported below, one block per module.
