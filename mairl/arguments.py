"""Command-line argument checks shared by the `mairl` and `socnav` command lines: a bad value is a usage error
(exit 2) whose one line names the argument. argparse only; imports nothing else of mairl."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path

__all__ = ["check_out_dir", "check_out_file", "int_at_least", "positive_float"]


def int_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer >= low."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {value}")
        return value

    parse.__name__ = f"integer >= {low}"
    return parse


def positive_float(text: str) -> float:
    """An argparse type: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {text!r}")
    return value


def _blocking_file(path: Path) -> Path | None:
    """The first existing ancestor of `path` that is not a directory (so `path` cannot be created), or None."""
    for parent in path.parents:
        if parent.exists():
            return None if parent.is_dir() else parent
    return None


def check_out_dir(parser: argparse.ArgumentParser, out: str | Path, option: str = "--out") -> None:
    """parser.error unless `out` is a directory or can be made one (no part of it is an existing file)."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        parser.error(f"argument {option}: '{out}' is a file, not a directory (give a directory)")
    blocking = _blocking_file(path)
    if blocking is not None:
        parser.error(f"argument {option}: '{out}' cannot be made: {blocking} is a file")


def check_out_file(parser: argparse.ArgumentParser, out: str | Path, option: str = "--out") -> None:
    """parser.error unless `out` can be written as a file (not an existing directory; its directory can be made)."""
    path = Path(out)
    if path.is_dir():
        parser.error(f"argument {option}: '{out}' is a directory, expected a file to write")
    blocking = _blocking_file(path)
    if blocking is not None:
        parser.error(f"argument {option}: '{out}' cannot be made: {blocking} is a file")
