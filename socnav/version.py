"""The socnav version (part of every batch job's identity: a new version re-runs finished jobs)."""

__version__ = "0.1.0"
