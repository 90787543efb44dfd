"""What to play, per agent and frame, as CSV: for engines that replay the same clips themselves.

A game engine (or Blender, or a renderer) that has the clips can reproduce the crowd's
animation without crowdsync's poses: each row says which clip plays at which motion time
with which blend weight. :func:`write_play_table` writes the crowd's frames as such a
table; :func:`read_play_table` reads it back into arrays.

Columns (one header line; one row per agent, frame and playing slot, plus one row per
agent and frame for the library's neutral clip, ``slot = -1``):

=================  ======================================================================
``agent``          the agent's id (the crowd's column, or the ids given)
``frame``          the frame index ``k`` (0-based)
``time``           seconds at the frame's end: ``start_time + (k + 1) dt``
``slot``           the action slot (``-1``: the neutral clip's row)
``clip``           the clip's name
``motion_time``    seconds into the clip, synchronized (the clip's own ``tau0``
                   included); empty on the neutral row when the frames carry no neutral
                   clock
``weight``         the blend weight (the weights and the neutral's sum to 1)
``rate``           the agent's playback rate this frame
``neutral_weight`` the neutral clip's weight (the same on every row of the agent-frame)
``support``        the blended support phase: ``DS``, ``RS``, ``LS`` or ``FL``
``footsteps``      bit set of this frame's foot events: 1 left landed, 2 left lifted,
                   4 right landed, 8 right lifted
=================  ======================================================================
"""

from __future__ import annotations

import csv
import pathlib

import numpy as np

from .._engine.algebra import Phase

COLUMNS: tuple[str, ...] = ("agent", "frame", "time", "slot", "clip", "motion_time", "weight", "rate",
                            "neutral_weight", "support", "footsteps")
"""The play table's columns, in order."""

_PHASE_NAMES = tuple(p.name for p in sorted(Phase, key=int))


def _stacked(frames, name):
    """Field ``name`` of the frames as a NumPy array with leading ``[F, N]``."""
    if isinstance(frames, (list, tuple)) and not hasattr(frames, "_fields"):
        if not frames:
            raise ValueError("frames: an empty list")
        vals = [getattr(f, name, None) for f in frames]
        if any(v is None for v in vals):
            return None
        return np.stack([np.asarray(v) for v in vals])
    v = getattr(frames, name, None)
    return None if v is None else np.asarray(v)


def write_play_table(path, library, frames, dt: float, *, agents=None, alive=None,
                     start_time: float = 0.0) -> int:
    """Writes the crowd's frames as a per-agent, per-frame CSV of what to play.

    Args:
      path: the CSV file to write.
      library: the crowd's :class:`crowdsync.ClipLibrary` (clip names).
      frames: the :class:`crowdsync.Frame` stacked over time (``Crowd.run``'s, fields
        ``[F, N, ...]``) or a list of ``Crowd.step`` frames (``[N, ...]`` each).
      dt: seconds per frame (> 0).
      agents: ``int[N]`` the agents' ids (default ``0 .. N-1``).
      alive: ``bool[F, N]`` the agent-frames to write (default all).
      start_time: the time before the first frame, seconds.

    Returns:
      the number of rows written (the header excluded).

    Raises:
      ValueError, TypeError: naming the argument and the value.
    """
    from .._engine import validate as V
    from .._engine.clips import ClipLibrary

    if not isinstance(library, ClipLibrary):
        raise TypeError(f"library: expected a crowdsync.ClipLibrary, got {type(library).__name__}")
    dt = V.check_float("dt", dt, positive=True)
    start_time = V.check_float("start_time", start_time)
    clip = _stacked(frames, "clip")
    if clip is None or clip.ndim != 3:
        raise ValueError(f"frames: clip must be [F, N, A] once stacked, got shape {None if clip is None else clip.shape}")
    f, n, a = clip.shape
    tau = _stacked(frames, "motion_time")
    weight = _stacked(frames, "weight")
    rate = _stacked(frames, "rate")
    neutral = _stacked(frames, "neutral")
    support = _stacked(frames, "support")
    steps = _stacked(frames, "footsteps")
    neutral_time = _stacked(frames, "neutral_time")
    ids = np.arange(n) if agents is None else V.check_array("agents", agents, (n,), "int")
    keep = np.ones((f, n), bool) if alive is None else V.check_array("alive", alive, (f, n), "bool")
    names = list(library.names)
    bad = (clip >= len(names))
    if bad.any():
        k, i, s = (int(x) for x in np.argwhere(bad)[0])
        raise ValueError(f"frames: clip[{k}, {i}, {s}] = {int(clip[k, i, s])} is not in the library "
                         f"({len(names)} clips)")
    neutral_name = names[library.neutral]
    path = pathlib.Path(path)
    rows = 0
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for k in range(f):
            t = repr(start_time + (k + 1) * dt)
            for i in np.flatnonzero(keep[k]):
                common = (repr(float(rate[k, i])), repr(float(neutral[k, i])),
                          _PHASE_NAMES[int(support[k, i])], int(steps[k, i]))
                agent = int(ids[i])
                for s in np.flatnonzero(clip[k, i] >= 0):
                    w.writerow((agent, k, t, int(s), names[int(clip[k, i, s])], repr(float(tau[k, i, s])),
                                repr(float(weight[k, i, s]))) + common)
                nt = "" if neutral_time is None else repr(float(neutral_time[k, i]))
                w.writerow((agent, k, t, -1, neutral_name, nt, repr(float(neutral[k, i]))) + common)
                rows += 1 + int((clip[k, i] >= 0).sum())
    return rows


def read_play_table(path) -> dict[str, np.ndarray]:
    """Reads a play table back: ``{column: array}`` (ints, floats with NaN for empty cells,
    strings for ``clip`` and ``support``).

    Raises:
      ValueError: naming the line and column of a malformed cell or a missing column.
    """
    path = pathlib.Path(path)
    ints, floats = ("agent", "frame", "slot", "footsteps"), ("time", "motion_time", "weight", "rate",
                                                             "neutral_weight")
    cols = {c: [] for c in COLUMNS}
    with open(path, newline="", encoding="utf-8") as fh:
        r = csv.reader(fh)
        header = next(r, None)
        if header is None or [h.strip() for h in header] != list(COLUMNS):
            raise ValueError(f"{path}:1: header: expected {','.join(COLUMNS)}, got {','.join(header or [])!r}")
        for row in r:
            if len(row) != len(COLUMNS):
                raise ValueError(f"{path}:{r.line_num}: expected {len(COLUMNS)} fields, got {len(row)}")
            for c, v in zip(COLUMNS, row):
                try:
                    if c in ints:
                        cols[c].append(int(v))
                    elif c in floats:
                        cols[c].append(float(v) if v != "" else np.nan)
                    else:
                        cols[c].append(v)
                except ValueError:
                    raise ValueError(f"{path}:{r.line_num}: {c}: {v!r} is not a number") from None
    out = {}
    for c in COLUMNS:
        out[c] = np.asarray(cols[c], np.int64 if c in ints else np.float64 if c in floats else object)
    return out
