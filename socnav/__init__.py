"""socnav: a simulation-in-the-loop social navigation evaluator.

May import mairl; mairl never imports socnav.
"""

__version__ = "0.1.0"

# Public names are re-exported below, one block per module.
