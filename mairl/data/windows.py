"""Observation/prediction windows for the standard protocol.

A window is T = n_obs + n_pred consecutive sample steps of one recording (20 = 8 + 12 by default, 8 s at
2.5 Hz). An agent belongs to the window if it is present at all T steps; a window is kept if it has at least
``min_agents`` such agents (2). Windows start at every step (stride 1), as in Social-GAN's loader, which is what
the reference numbers use. A predictor sees only :attr:`Window.observation` — the first n_obs steps — and
velocities are backward differences of those steps (see :class:`mairl.types.Observation`).

Everything left out is counted in a :class:`WindowSummary`: start steps with too few complete agents, and
agent-windows of agents present for only part of a window.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace

import numpy as np

from mairl.data.readers import Recording
from mairl.types import Window

__all__ = ["Window", "WindowSet", "WindowSummary", "make_windows", "resample"]


@dataclass(frozen=True, eq=False)
class WindowSummary:
    """What windowing one recording kept and left out (counts).

    Fields:
        source: the recording.
        n_starts: candidate start steps (windows that fit in the recording and the frame range).
        n_windows: windows kept.
        n_starts_few_agents: candidate starts dropped because fewer than ``min_agents`` agents were complete.
        n_agent_windows: (agent, window) pairs kept.
        n_agent_windows_partial: (agent, start) pairs of agents present for part of a candidate window only.
    """

    source: str
    n_starts: int
    n_windows: int
    n_starts_few_agents: int
    n_agent_windows: int
    n_agent_windows_partial: int

    def as_dict(self) -> dict[str, object]:
        return {
            "source": self.source,
            "n_starts": self.n_starts,
            "n_windows": self.n_windows,
            "n_starts_few_agents": self.n_starts_few_agents,
            "n_agent_windows": self.n_agent_windows,
            "n_agent_windows_partial": self.n_agent_windows_partial,
        }


@dataclass(frozen=True, eq=False)
class WindowSet:
    """Windows cut from one or more recordings, with one summary per recording.

    Fields:
        windows: the windows, in recording order then start order.
        summaries: one :class:`WindowSummary` per recording.
    """

    windows: tuple[Window, ...]
    summaries: tuple[WindowSummary, ...]

    def __len__(self) -> int:
        return len(self.windows)

    def __iter__(self) -> Iterator[Window]:
        return iter(self.windows)

    def __getitem__(self, i: int) -> Window:
        return self.windows[i]

    @property
    def n_agent_windows(self) -> int:
        return sum(w.n_agents for w in self.windows)

    @staticmethod
    def concat(sets: Iterable[WindowSet]) -> WindowSet:
        sets = list(sets)
        return WindowSet(
            windows=tuple(w for s in sets for w in s.windows),
            summaries=tuple(m for s in sets for m in s.summaries),
        )


def resample(recording: Recording, every: int, *, origin: int | None = None) -> Recording:
    """Keep every ``every``-th step of a recording (10 Hz -> 2.5 Hz: every=4).

    Steps are counted from ``origin`` (a frame id; default the recording's first frame, which is what the
    reference Speedway numbers use). The new step is ``every`` times longer (``frame_step`` and ``dt`` are
    scaled); frame ids are unchanged.
    """
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    if recording.n_rows == 0 or every == 1:
        return replace(recording, frame_step=recording.frame_step * every, dt=recording.dt * every)
    first = int(recording.frame.min()) if origin is None else int(origin)
    keep = ((recording.frame - first) // recording.frame_step) % every == 0
    return replace(
        recording,
        frame=recording.frame[keep],
        agent=recording.agent[keep],
        xy=recording.xy[keep],
        speed=None if recording.speed is None else recording.speed[keep],
        line=None if recording.line is None else recording.line[keep],
        extra={name: values[keep] for name, values in recording.extra.items()},
        frame_step=recording.frame_step * every,
        dt=recording.dt * every,
    )


def make_windows(
    recording: Recording,
    *,
    n_obs: int = 8,
    n_pred: int = 12,
    min_agents: int = 2,
    stride: int = 1,
    first_frame: int | None = None,
    last_frame: int | None = None,
) -> WindowSet:
    """Cut the standard-protocol windows out of one recording.

    Args:
        recording: tracks on a grid of ``recording.frame_step`` frame ids per step.
        n_obs, n_pred: observed and predicted steps (T = n_obs + n_pred).
        min_agents: a window needs at least this many agents present at all T steps.
        stride: steps between consecutive start steps (1 = every step, the reference protocol).
        first_frame, last_frame: if given, only windows wholly inside [first_frame, last_frame] (inclusive).

    Returns:
        A :class:`WindowSet` with one summary.

    Memory and time are proportional to the rows of the recording, not to its frame-id range: frames are indexed
    sparsely (runs of consecutive steps per agent), so a far-off frame id costs one row.
    """
    t_win = n_obs + n_pred
    if n_obs < 2 or n_pred < 1 or min_agents < 1 or stride < 1:
        raise ValueError(f"bad window parameters: n_obs={n_obs}, n_pred={n_pred}, min_agents={min_agents}, "
                         f"stride={stride}")
    empty = WindowSet((), (WindowSummary(recording.source, 0, 0, 0, 0, 0),))
    if recording.n_rows == 0:
        return empty
    # Sparse indexing: memory and time are proportional to the rows, never to the frame-id range (a file with
    # frame ids 0, 10 and 10**12 is three steps of data, not 10**11). Step s of the recording is frame
    # f0 + s * frame_step; candidate starts are the multiples of ``stride`` in [lo, hi].
    fs = int(recording.frame_step)
    f0 = int(recording.frame.min())
    step = (recording.frame - f0) // fs  # (M,) int64
    n_steps = int(step.max()) + 1
    if n_steps < t_win:
        return empty
    lo, hi = 0, n_steps - t_win
    if first_frame is not None:
        lo = max(lo, -((f0 - int(first_frame)) // fs))  # start_frame >= first_frame
    if last_frame is not None:
        hi = min(hi, (int(last_frame) - f0) // fs - (t_win - 1))  # end_frame <= last_frame
    ids, a_idx = np.unique(recording.agent, return_inverse=True)
    order = np.lexsort((step, a_idx))  # rows by (agent, step)
    sa, ss, xy = a_idx[order], step[order], recording.xy[order]  # (M,), (M,), (M, 2)
    m = ss.size
    # Runs of consecutive steps of one agent: an agent is complete in the window starting at s iff one run
    # covers s .. s + T - 1.
    new_run = np.concatenate([[True], (sa[1:] != sa[:-1]) | (ss[1:] != ss[:-1] + 1)])
    r0 = np.flatnonzero(new_run)  # (R,) first sorted row of each run
    r_len = np.diff(np.append(r0, m))  # (R,)
    n_pairs = np.maximum(r_len - t_win + 1, 0)  # (R,) complete starts per run
    run = np.repeat(np.arange(r0.size), n_pairs)  # (K,), K <= M
    offset = np.arange(run.size) - np.repeat(np.cumsum(n_pairs) - n_pairs, n_pairs)
    c_start = ss[r0[run]] + offset  # (K,) start step of each complete (agent, start) pair
    c_row = r0[run] + offset  # (K,) sorted row of its first step
    c_agent = sa[r0[run]]  # (K,)
    ok = (c_start >= lo) & (c_start <= hi) & (c_start % stride == 0)
    c_start, c_row, c_agent = c_start[ok], c_row[ok], c_agent[ok]
    by_start = np.lexsort((c_agent, c_start))
    c_start, c_row, c_agent = c_start[by_start], c_row[by_start], c_agent[by_start]
    u_start, u_first, u_count = np.unique(c_start, return_index=True, return_counts=True)
    windows = []
    offsets = np.arange(t_win)
    for s, first, count in zip(u_start, u_first, u_count, strict=True):
        if count < min_agents:
            continue
        rows = c_row[first : first + count]
        windows.append(
            Window(
                xy=xy[rows[:, None] + offsets[None, :]],  # (n, T, 2), agents ascending
                agent=ids[c_agent[first : first + count]],
                frame=f0 + (int(s) + offsets) * fs,
                dt=recording.dt,
                n_obs=n_obs,
                source=recording.source,
            )
        )
    # Agent-windows with the agent present at some but not all steps: (agent, candidate start) pairs whose
    # window meets the agent's steps, minus the complete ones. The starts whose window meets step t are
    # t - T + 1 .. t; those of one agent merge into intervals where its steps are at most T apart.
    new_group = np.concatenate([[True], (sa[1:] != sa[:-1]) | (ss[1:] - ss[:-1] > t_win)])
    g0 = np.flatnonzero(new_group)
    g1 = np.append(g0[1:], m) - 1
    a = np.maximum(ss[g0] - t_win + 1, lo)
    b = np.minimum(ss[g1], hi)
    meets = np.where(a <= b, b // stride - (-(-a // stride)) + 1, 0)
    n_starts = max(hi // stride - (-(-lo // stride)) + 1, 0) if lo <= hi else 0
    summary = WindowSummary(
        source=recording.source,
        n_starts=int(n_starts),
        n_windows=len(windows),
        n_starts_few_agents=int(n_starts - len(windows)),
        n_agent_windows=int(sum(w.n_agents for w in windows)),
        n_agent_windows_partial=int(meets.sum() - c_start.size),
    )
    return WindowSet(tuple(windows), (summary,))
