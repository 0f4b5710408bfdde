"""Named fixture builders for the batch, compare and check tests (not a test module)."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def write_short_scenarios(d: Path, duration: float = 4.0) -> Path:
    """d/corridor_short.toml and d/crossing_short.toml: the shipped corridor and crossing_low scenarios cut to
    `duration` seconds (scenario names stay 'corridor' and 'crossing_low')."""
    d.mkdir(parents=True, exist_ok=True)
    for src, dst in (("corridor.toml", "corridor_short.toml"), ("crossing_low.toml", "crossing_short.toml")):
        text = (REPO / "scenarios" / src).read_text().replace("duration = 40.0", f"duration = {duration}")
        (d / dst).write_text(text)
    return d
