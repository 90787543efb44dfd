"""One sample per row to :class:`Tracks`: what the numbers mean, each finding treated and counted.

The checks and their treatments, each counted in :class:`TracksReport`:

* times are snapped to one grid ``t0 + k dt`` within ``time_tolerance`` steps (a time
  further off is refused); dt is the given one, else inferred from the median step
  between distinct times (``1 / round(1 / step)`` where that fits, so a 30 Hz file
  written with 4 decimals reads as 1/30 s);
* a row with a non-finite time or position is dropped (the agent misses that sample);
* a repeated (agent, time) row with the same values is dropped, one with other values is
  refused;
* a spike, one sample farther from both its neighbours than ``max_speed`` allows while they
  are within reach of each other, is dropped (and its gap filled);
* a jump faster than ``max_speed`` (default 12 m/s, beyond any sprinter) splits the agent
  in two: a new agent from the jump on;
* a gap inside a track up to ``fill_gap`` seconds is filled by linear interpolation; a
  longer one splits the agent (each part is its own agent, absent over the gap);
* a part with a single sample is dropped (nothing to animate);
* a dt under which an agent's samples all fall ``m > 1`` steps apart (it would be absent
  on every other frame) is refused;
* coordinates stay float64 and are re-centred on an origin (the bounding box's centre
  rounded to whole metres) when any lies farther than 1 km from 0, so that casting to
  float32 later keeps millimetres; the origin is in :attr:`Tracks.origin`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ._tracks import Tracks, from_simulator

RECENTRE_BEYOND = 1000.0
"""Metres: coordinates farther than this from 0 are re-centred (float32 keeps ~0.1 mm there)."""


@dataclasses.dataclass(frozen=True)
class TracksReport:
    """What reading a tracks file found and did (nothing is treated silently).

    Attributes:
      rows: data rows read.
      agents_in: distinct agent ids in the file.
      agents: agents in the tracks (after splits and drops).
      frames: frames of the time grid.
      dt: the grid step, seconds.
      dt_from: how dt was set: ``"given"``, ``"1/round(1/median step)"`` or ``"median step"``.
      time_snap_max: the largest distance of a time from the grid, in steps (snapped).
      origin: ``(x, z)`` metres in crowdsync's ground frame, subtracted from every position.
      nonfinite_dropped: rows dropped for a non-finite time or position.
      duplicates_dropped: repeated (agent, time) rows dropped (same values).
      spikes_dropped: single samples off the track faster than ``max_speed`` and back, dropped.
      teleports_split: jumps faster than ``max_speed`` (each starts a new agent).
      gaps_filled: gaps inside a track filled by interpolation.
      gaps_split: longer gaps (each starts a new agent).
      one_sample_dropped: agents (or parts of split ones) with one sample, dropped.
      columns: ``(role, column name)`` pairs read.
      messages: one line per treatment applied (empty when the file was clean).
    """

    rows: int
    agents_in: int
    agents: int
    frames: int
    dt: float
    dt_from: str
    time_snap_max: float
    origin: tuple
    nonfinite_dropped: int = 0
    duplicates_dropped: int = 0
    spikes_dropped: int = 0
    teleports_split: int = 0
    gaps_filled: int = 0
    gaps_split: int = 0
    one_sample_dropped: int = 0
    columns: tuple = ()
    messages: tuple = ()

    def as_dict(self) -> dict:
        """The report as plain JSON types (for ``metrics.json``)."""
        d = dataclasses.asdict(self)
        d["origin"] = [float(v) for v in self.origin]
        d["columns"] = {role: name for role, name in self.columns}
        d["messages"] = list(self.messages)
        return d


# --- the checks and treatments -----------------------------------------------------------------

def _infer_dt(times, given, tol):
    """``(dt, how)``: the given dt, or the median step (as 1/round(1/step) where that fits)."""
    uniq = np.unique(times)

    def fits(dt):
        k = (uniq - uniq[0]) / dt
        return bool(np.all(np.abs(k - np.rint(k)) <= tol))

    if given is not None:
        # A rate written short (0.0333 for 1/30 s) drifts off the grid over a long file.
        exact = 1.0 / round(1.0 / given) if 1.0 / given >= 0.5 else given
        if not fits(given) and abs(exact - given) <= 0.005 * given and fits(exact):
            return exact, "given, as 1/round(1/dt)"
        return float(given), "given"
    steps = np.diff(uniq)
    steps = steps[steps > 1e-9]
    if steps.size == 0:
        return 1.0, "median step"
    med = float(np.median(steps))
    # Each step in whole medians, so the span gives dt to the file's full precision (a 60 Hz
    # file written with 3 decimals has steps of 0.016 and 0.017 s: the median alone is 2 % off).
    fit = float((uniq[-1] - uniq[0]) / np.rint(steps / med).sum())
    cands = []
    if 1.0 / fit >= 0.5:
        cands.append((1.0 / round(1.0 / fit), "1/round(1/median step)"))
    cands += [(fit, "median step"), (med, "median step")]
    for dt, how in cands:
        if abs(dt - med) > 0.05 * med:     # a grid far from most steps fits only by chance
            continue
        if fits(dt):
            return dt, how
    return cands[-1]


def tracks_from_samples(agent, time, x, y, heading=None, *, where: str = "tracks", lines=None,
                        dt: float | None = None, time_tolerance: float = 0.25, max_speed: float = 12.0,
                        fill_gap: float = 0.25, origin=None, columns=()) -> Tracks:
    """Builds :class:`Tracks` from one sample per row, checking what the numbers mean.

    The checks and their treatments are in this module's docstring; each applied
    treatment is counted and described in the returned tracks' ``report``.

    Args:
      agent: ``int[R]`` or ``str[R]`` ids; time: ``float[R]`` seconds; x, y: ``float[R]``
        metres in the simulator's ground frame; heading: ``float[R]`` radians
        counter-clockwise from +x, or NaN (optional).
      where: the source's name for messages; lines: ``int[R]`` its line numbers.
      dt: the grid step in seconds (default inferred: the median step between distinct
        times, as ``1 / round(1 / step)`` where every time fits that grid).
      time_tolerance: how far from the grid a time may be, as a fraction of dt (snapped).
      max_speed: m/s: a jump faster than this between two samples splits the agent.
      fill_gap: seconds: missing samples inside a track over at most this long are
        interpolated; a longer gap splits the agent.
      origin: ``(x, y)`` in the simulator's frame to subtract from every position, or
        ``"centre"`` (the bounding box's centre rounded to metres), or None (that centre
        when a coordinate lies beyond 1 km of 0, else no shift).
      columns: ``(role, column name)`` pairs for the report.

    Returns:
      :class:`Tracks` with its :class:`TracksReport` in ``report``.

    Raises:
      ValueError: naming the row (line) and field: a time off the grid, conflicting
        duplicate rows, a dt that leaves agents absent every other frame, no agent with two
        samples, bad parameters.
    """
    for name, v in (("time_tolerance", time_tolerance), ("max_speed", max_speed), ("fill_gap", fill_gap)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"{name}: {v!r} must be a finite number >= 0")
    if not time_tolerance < 0.5:
        raise ValueError(f"time_tolerance: {time_tolerance!r} must be < 0.5 (a fraction of a step)")
    agent = np.asarray(agent)
    if agent.dtype.kind not in "iu":
        agent = agent.astype(str)
    time = np.asarray(time, np.float64)
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    rows = int(agent.shape[0])
    if not (time.shape == x.shape == y.shape == (rows,)):
        raise ValueError(f"{where}: agent, time, x, y: shapes {agent.shape}, {time.shape}, {x.shape}, "
                         f"{y.shape} must be one equal length")
    lines = np.arange(rows) if lines is None else np.asarray(lines)
    hs = np.full(rows, np.nan) if heading is None else np.asarray(heading, np.float64)
    if rows == 0:
        raise ValueError(f"{where}: no samples")
    messages = []

    bad = ~(np.isfinite(time) & np.isfinite(x) & np.isfinite(y))
    nonfinite = int(bad.sum())
    if nonfinite:
        r = int(np.argmax(bad))
        messages.append(f"{where}:{lines[r]}: {nonfinite} row(s) with a non-finite time or position dropped "
                        f"(first: agent {agent[r]}, time {float(time[r])!r}, x {float(x[r])!r}, y {float(y[r])!r})")
        keep = ~bad
        agent, time, x, y, hs, lines = agent[keep], time[keep], x[keep], y[keep], hs[keep], lines[keep]
        if agent.size == 0:
            raise ValueError(f"{where}: no row has a finite time and position")

    if dt is not None and not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
        raise ValueError(f"{where}: dt: {dt!r} must be finite and > 0")
    given = dt
    dt, dt_from = _infer_dt(time, dt, time_tolerance)
    if dt_from != "given" and given is not None:
        messages.append(f"{where}: dt: {given!r} s taken as 1/{round(1 / dt)} s: the value given drifts off the "
                        "samples' grid over the file")
    t0 = float(time.min())
    k = (time - t0) / dt
    ki = np.rint(k).astype(np.int64)
    snap = np.abs(k - ki)
    off = snap > time_tolerance
    if off.any():
        r = int(np.argmax(off))
        raise ValueError(f"{where}:{lines[r]}: time: {float(time[r])!r} is {snap[r]:.2f} steps off the grid "
                         f"{t0!r} + k × {dt:.6g} s (tolerance {time_tolerance:g} steps; dt {dt_from})")

    ids, col = np.unique(agent, return_inverse=True)
    col = col.reshape(-1)
    order = np.lexsort((ki, col))
    col, ki, agent_s = col[order], ki[order], agent[order]
    x, y, hs, lines = x[order], y[order], hs[order], lines[order]
    same = (np.diff(col) == 0) & (np.diff(ki) == 0)
    duplicates = 0
    if same.any():
        a, b = np.flatnonzero(same), np.flatnonzero(same) + 1
        differ = (x[a] != x[b]) | (y[a] != y[b]) | ~((hs[a] == hs[b]) | (np.isnan(hs[a]) & np.isnan(hs[b])))
        if differ.any():
            i = int(np.argmax(differ))
            raise ValueError(f"{where}:{lines[b[i]]}: time: agent {agent_s[b[i]]} already has a different sample "
                             f"at {float(t0 + ki[b[i]] * dt)!r} s (line {lines[a[i]]})")
        duplicates = int(same.sum())
        messages.append(f"{where}:{lines[b[0]]}: {duplicates} repeated (agent, time) row(s) with the same values "
                        f"dropped (first: agent {agent_s[b[0]]} at {float(t0 + ki[b[0]] * dt)!r} s)")
        keep = np.concatenate([[True], ~same])
        col, ki, agent_s, x, y, hs, lines = (v[keep] for v in (col, ki, agent_s, x, y, hs, lines))

    # A spike: one sample farther from both neighbours than a person could go, while they
    # are within reach of each other (a simulator's glitch, not a jump): dropped, the gap filled.
    spikes = 0
    if col.size >= 3:
        mid = (col[1:-1] == col[:-2]) & (col[1:-1] == col[2:])

        def fast(a, b):
            return np.hypot(x[b] - x[a], y[b] - y[a]) > max_speed * (ki[b] - ki[a]) * dt

        i = np.arange(1, col.size - 1)
        spike = mid & fast(i - 1, i) & fast(i, i + 1) & ~fast(i - 1, i + 1)
        spikes = int(spike.sum())
        if spikes:
            r = int(np.argmax(spike)) + 1
            messages.append(f"{where}:{lines[r]}: {spikes} spike(s) (one sample off the track faster than "
                            f"{max_speed:g} m/s and back) dropped (first: agent {agent_s[r]} at "
                            f"{t0 + ki[r] * dt:.6g} s)")
            keep = np.concatenate([[True], ~spike, [True]])
            col, ki, agent_s, x, y, hs, lines = (v[keep] for v in (col, ki, agent_s, x, y, hs, lines))

    # An agent whose samples all lie m > 1 steps apart would be absent every m-th frame.
    first_of = np.concatenate([[True], np.diff(col) != 0])
    dk = np.diff(ki)
    inner = ~first_of[1:]                                  # consecutive samples of one agent
    if inner.any():
        g = np.zeros(ids.size, np.int64)
        nd = np.zeros(ids.size, np.int64)
        np.gcd.at(g, col[1:][inner], dk[inner])
        np.add.at(nd, col[1:][inner], 1)
        sparse = (g > 1) & (nd >= 3)
        if sparse.any():
            j = int(np.argmax(sparse))
            m = int(g[j])
            raise ValueError(f"{where}: dt: {dt:.6g} s ({dt_from}) leaves {int(sparse.sum())} agent(s) absent on "
                             f"{m - 1} of every {m} frames (agent {ids[j]}'s samples come every {m * dt:.6g} s); "
                             f"give dt {m * dt:.6g} or leave it out")

    # Jumps beyond a person's speed and long gaps split the agent; short gaps are filled.
    dist = np.hypot(np.diff(x), np.diff(y))
    speed = np.where(inner, dist / (np.maximum(dk, 1) * dt), 0.0)
    teleport = inner & (speed > max_speed)
    gap = inner & (dk > 1) & ~teleport
    long_gap = gap & ((dk - 1) * dt > fill_gap + 1e-9)
    short_gap = gap & ~long_gap
    for mask, what in ((teleport, ("jump(s) faster than {max_speed:g} m/s split their agent (a new agent from "
                                   "the jump on)")),
                       (long_gap, "gap(s) longer than {fill_gap:g} s split their agent (absent over the gap)"),
                       (short_gap, "gap(s) of up to {fill_gap:g} s filled by linear interpolation")):
        if mask.any():
            i = int(np.argmax(mask))
            messages.append(f"{where}:{lines[i + 1]}: {int(mask.sum())} " + what.format(max_speed=max_speed,
                            fill_gap=fill_gap) + f" (first: agent {agent_s[i]} at {t0 + ki[i + 1] * dt:.6g} s, "
                            f"{dist[i]:.3g} m in {dk[i] * dt:.3g} s)")
    piece_start = first_of.copy()
    piece_start[1:] |= teleport | long_gap
    piece = np.cumsum(piece_start) - 1                      # one new column per piece
    sizes = np.bincount(piece)
    single = sizes == 1
    if single.any():
        p = int(np.argmax(single))
        r = int(np.flatnonzero(piece == p)[0])
        messages.append(f"{where}:{lines[r]}: {int(single.sum())} agent(s) or split part(s) with one sample "
                        f"dropped (first: agent {agent_s[r]} at {t0 + ki[r] * dt:.6g} s)")
    keep = ~single[piece]
    if not keep.any():
        raise ValueError(f"{where}: no agent has two samples (nothing to animate)")
    col, ki, agent_s, x, y, hs, piece, lines = (v[keep] for v in (col, ki, agent_s, x, y, hs, piece, lines))
    kept_pieces, piece = np.unique(piece, return_inverse=True)
    piece = piece.reshape(-1)
    n = kept_pieces.size
    # Piece ids: a file agent's first part keeps its id; later parts get new ones (integers
    # after the largest id, or "<id>~2", "<id>~3" for text ids).
    p_first = np.flatnonzero(np.concatenate([[True], np.diff(piece) != 0]))
    p_col = col[p_first]
    new_agent = np.concatenate([[True], np.diff(p_col) != 0])
    run_start = np.maximum.accumulate(np.where(new_agent, np.arange(n), 0))
    p_rank = np.arange(n) - run_start
    if ids.dtype.kind in "iu":
        extra = np.cumsum(p_rank > 0)
        out_ids = np.where(p_rank > 0, int(ids.max()) + extra, ids[p_col]).astype(np.int64)
    else:
        out_ids = np.array([str(ids[c]) if r == 0 else f"{ids[c]}~{r + 1}" for c, r in zip(p_col, p_rank)])
    sort = np.argsort(out_ids, kind="stable")
    rank = np.empty(n, np.int64)
    rank[sort] = np.arange(n)
    out_ids = out_ids[sort]
    colj = rank[piece]

    k0 = int(ki.min())
    ki = ki - k0
    f = int(ki.max()) + 1
    ground, _ = from_simulator(np.stack([x, y], -1))
    if isinstance(origin, str):
        if origin != "centre":
            raise ValueError(f"origin: {origin!r} must be 'centre', (x, y) or None")
        far = True
    else:
        far = origin is None and float(np.abs(ground).max()) > RECENTRE_BEYOND
    if origin is None and not far:
        o = np.zeros(2)
    elif origin is None or isinstance(origin, str):
        o = np.round((ground.min(0) + ground.max(0)) / 2)
    else:
        oxy = np.asarray(origin, np.float64)
        if oxy.shape != (2,) or not np.isfinite(oxy).all():
            raise ValueError(f"origin: {origin!r} must be (x, y): two finite numbers")
        o, _ = from_simulator(oxy)
    position = np.full((f, n, 2), np.nan)
    position[ki, colj] = ground - o
    alive = np.zeros((f, n), bool)
    alive[ki, colj] = True
    out_h = np.full((f, n), np.nan)
    given = np.isfinite(hs)
    if given.any():
        _, hh = from_simulator(np.zeros((hs.size, 2)), np.stack([np.cos(hs), np.sin(hs)], -1))
        out_h[ki[given], colj[given]] = hh[given]
    frames = np.arange(f)
    for j in range(n):                       # interpolate the filled gaps, hold outside the span
        known = np.flatnonzero(alive[:, j])
        lo, hi = known[0], known[-1]
        for c in range(2):
            position[:, j, c] = np.interp(frames, known, position[known, j, c])
        alive[lo:hi + 1, j] = True
    report = TracksReport(
        rows=rows, agents_in=int(ids.size), agents=int(n), frames=f, dt=float(dt), dt_from=dt_from,
        time_snap_max=float(snap.max()), origin=(float(o[0]), float(o[1])), nonfinite_dropped=nonfinite,
        duplicates_dropped=duplicates, spikes_dropped=spikes, teleports_split=int(teleport.sum()), gaps_filled=int(short_gap.sum()),
        gaps_split=int(long_gap.sum()), one_sample_dropped=int(single.sum()), columns=tuple(columns),
        messages=tuple(messages))
    return Tracks(out_ids, t0 + (k0 + frames) * dt, position, out_h, alive, float(dt), o, report)
