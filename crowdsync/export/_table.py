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
    path = pathlib.Path(path)
    times = start_time + (np.arange(f) + 1) * dt
    # Blocks of frames of about 50 000 agent-frames, so that the cells held at once stay small.
    per = max(1, _BLOCK // max(1, n))
    cells = np.array([_cell(name) for name in names], dtype=object)   # the clip names, quoted once
    count = 0
    with open(path, "w", newline="", encoding="utf-8") as fh:
        csv.writer(fh).writerow(COLUMNS)
        for k0 in range(0, f, per):
            b = slice(k0, min(f, k0 + per))
            cols = _rows(cells, library.neutral, keep[b], ids, k0, times[b], clip[b], tau[b], weight[b], rate[b],
                         neutral[b], support[b], steps[b], None if neutral_time is None else neutral_time[b])
            if cols:
                fh.write("\r\n".join(map(",".join, zip(*cols))) + "\r\n")
                count += len(cols[0])
    return count


_BLOCK = 50_000


def _cell(text: str) -> str:
    """``text`` as the csv module writes it in a row (quoted where it must be)."""
    import io

    buf = io.StringIO()
    csv.writer(buf).writerow([text, ""])
    return buf.getvalue()[:-3]  # (the row's "," + empty field + "\r\n" dropped)


def _text(x) -> list[str]:
    """Floats as ``repr(float(x))`` writes them (NumPy's shortest round-trip form, the same)."""
    return np.asarray(x, np.float64).astype(str).tolist()


def _rows(cells, neutral_id, keep, ids, k0, times, clip, tau, weight, rate, neutral, support, steps,
          neutral_time) -> list[list[str]]:
    """A block of frames (the first is frame ``k0``; ``times`` their end times; ``cells`` the
    clip names as written) as the table's
    columns, lists of cells, vectorized over the agent-frames: per frame, the kept agents in
    column order, each with its playing slots in order and then its neutral row (``[]`` when
    nothing is kept)."""
    kk, ii = np.nonzero(keep)                               # frame-major, agents in order
    if kk.size == 0:
        return []
    a = clip.shape[2]
    active = clip[kk, ii] >= 0                              # [M, A]
    per = active.sum(1) + 1                                 # the slots' rows and the neutral's
    g = np.repeat(np.arange(kk.size), per)                  # each row's agent-frame
    pos = np.arange(g.size) - (np.cumsum(per) - per)[g]
    is_neutral = pos == per[g] - 1
    order = np.argsort(~active, axis=1, kind="stable")      # the playing slots first, in order
    slot = np.where(is_neutral, -1, order[g, np.minimum(pos, a - 1)])
    k, i, s = kk[g], ii[g], np.maximum(slot, 0)
    clip_name = cells[np.where(is_neutral, neutral_id, clip[k, i, s])]
    tau_cell = np.array(_text(tau[k, i, s]), dtype=object)
    if neutral_time is None:
        tau_cell[is_neutral] = ""
    else:
        tau_cell[is_neutral] = np.array(_text(neutral_time[k, i][is_neutral]), dtype=object)
    w = np.where(is_neutral, neutral[k, i].astype(np.float64), weight[k, i, s].astype(np.float64))
    time = np.array(_text(times), dtype=object)
    phase = np.array(_PHASE_NAMES, dtype=object)
    return [ids[i].astype(str).tolist(), (k + k0).astype(str).tolist(), time[k].tolist(), slot.astype(str).tolist(),
            clip_name.tolist(), tau_cell.tolist(), _text(w), _text(rate[k, i]), _text(neutral[k, i]),
            phase[support[k, i].astype(np.int64)].tolist(), steps[k, i].astype(np.int64).astype(str).tolist()]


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
