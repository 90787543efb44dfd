"""Reading simulators' tracks as they come: columns, separators, times, ids, and what the numbers mean.

A tracks table has one row per agent and sample. What is read:

* **Separators**: ``,``, ``;`` (with decimal commas allowed), tab, or runs of spaces,
  sniffed from the header line. Lines starting with ``#`` are comments, except that a
  numeric file's last comment line is its header (JuPedSim's plain ``#ID FR X Y ...``
  output), and a ``#framerate: 16`` comment gives the frame rate of a frame column.
* **Columns** by name, case-insensitive, a ``-PID<n>`` suffix dropped (Vadere's
  processor ids), or as mapped by ``columns`` (``{"agent": "pedestrianId", ...}`` or
  ``"agent=pedestrianId,time=simTime"``). Roles: ``agent``, ``time`` (seconds) or
  ``frame`` (a step number: seconds = frame × dt), ``x``, ``y`` (metres, the simulator's
  ground, z up), and an optional ``heading`` (radians, counter-clockwise from +x) or a
  heading vector ``heading_x``, ``heading_y``.
* **Parquet** files (``.parquet``, with pyarrow: ``pip install "crowdsync[parquet]"``).
* **Ids**: integers, or any text (``ped_4``).

What the numbers mean is checked (:func:`tracks_from_samples`), each finding treated as
stated and counted in :class:`TracksReport`:

* times are snapped to one grid ``t0 + k dt`` within ``time_tolerance`` steps (a time
  further off is refused); dt is the given one, else inferred from the median step
  between distinct times (``1 / round(1 / step)`` where that fits, so a 30 Hz file
  written with 4 decimals reads as 1/30 s);
* a row with a non-finite time or position is dropped (the agent misses that sample);
* a repeated (agent, time) row with the same values is dropped, one with other values is
  refused;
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

import csv
import dataclasses
import io
import math
import pathlib
import re

import numpy as np

from ._tracks import Tracks, from_simulator, to_simulator

ROLES = ("agent", "time", "frame", "x", "y", "heading", "heading_x", "heading_y")

# Column names the common simulators write, by role (lower case, "-PID<n>" suffixes dropped).
# Relied on: JuPedSim's SqliteTrajectoryWriter table trajectory_data(frame, id, pos_x, pos_y,
# ori_x, ori_y) and jpscore's plain text "#ID FR X Y Z A B ANGLE COLOR" with "#framerate:"
# (its ANGLE is the ellipse's orientation in degrees, so it is not taken as a heading);
# PedPy's (id, frame, x, y); Vadere's output files "pedestrianId simTime startX-PID1
# startY-PID1 ..." (event output; x, y the step's start), "timeStep pedestrianId x y" and
# "pedestrianId,simTime,x,y"; Menge trajectories converted from its SCB files (agent,
# frame, x, y, orientation in radians); PySocialForce-style dumps of get_states()
# (ped/agent_id, frame/step, x, y, vx, vy: vx, vy are not a heading and are ignored).
KNOWN = {
    "agent": ("agent", "id", "agent_id", "agentid", "ped", "ped_id", "pedid", "pedestrian",
              "pedestrianid", "pedestrian_id", "person", "person_id", "track", "track_id", "trackid"),
    "time": ("time", "t", "simtime", "sim_time", "time_s", "seconds", "timestamp"),
    "frame": ("frame", "fr", "frame_id", "timestep", "time_step", "step"),
    "x": ("x", "pos_x", "posx", "position_x", "startx", "x_m", "px"),
    "y": ("y", "pos_y", "posy", "position_y", "starty", "y_m", "py"),
    "heading": ("heading", "orientation", "orient", "yaw", "theta"),
    "heading_x": ("ori_x", "orientation_x", "orient_x", "dir_x", "heading_x"),
    "heading_y": ("ori_y", "orientation_y", "orient_y", "dir_y", "heading_y"),
}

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
    if given is not None:
        return float(given), "given"
    uniq = np.unique(times)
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
        k = (uniq - uniq[0]) / dt
        if np.all(np.abs(k - np.rint(k)) <= tol):
            return dt, how
    return cands[-1]


def _label(ids, i):
    return str(ids[i])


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
    dt, dt_from = _infer_dt(time, dt, time_tolerance)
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

    # An agent whose samples all lie m > 1 steps apart would be absent every m-th frame.
    first_of = np.concatenate([[True], np.diff(col) != 0])
    dk = np.diff(ki)
    inner = ~first_of[1:]                                  # consecutive samples of one agent
    if inner.any():
        starts = np.flatnonzero(first_of)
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
        del starts

    # Jumps beyond a person's speed and long gaps split the agent; short gaps are filled.
    dist = np.hypot(np.diff(x), np.diff(y))
    speed = np.where(inner, dist / (np.maximum(dk, 1) * dt), 0.0)
    teleport = inner & (speed > max_speed)
    gap = inner & (dk > 1) & ~teleport
    long_gap = gap & ((dk - 1) * dt > fill_gap + 1e-9)
    short_gap = gap & ~long_gap
    for mask, what in ((teleport, "jump(s) faster than {max_speed:g} m/s split their agent (a new agent from "
                                  "the jump on)"),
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
    p_rank = np.zeros(n, np.int64)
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
        duplicates_dropped=duplicates, teleports_split=int(teleport.sum()), gaps_filled=int(short_gap.sum()),
        gaps_split=int(long_gap.sum()), one_sample_dropped=int(single.sum()), columns=tuple(columns),
        messages=tuple(messages))
    return Tracks(out_ids, t0 + (k0 + frames) * dt, position, out_h, alive, float(dt), o, report)


# --- files -----------------------------------------------------------------------------------

def _parse_columns(columns):
    if columns is None:
        return {}
    if isinstance(columns, str):
        pairs = {}
        for part in columns.split(","):
            if not part.strip():
                continue
            role, eq, name = part.partition("=")
            if not eq or not name.strip():
                raise ValueError(f"columns: {part.strip()!r} must be role=column (e.g. agent=pedestrianId)")
            pairs[role.strip()] = name.strip()
        columns = pairs
    out = {}
    for role, name in dict(columns).items():
        if role not in ROLES:
            raise ValueError(f"columns: {role!r} is not a role (expected one of {', '.join(ROLES)})")
        out[role] = str(name)
    return out


def _norm(name):
    return re.sub(r"-pid\d+$", "", name.strip().lstrip("#").strip().lower())


def _pick(where, header, columns):
    """``{role: column index}`` from the header, the mapping first, then the known names."""
    norm = [_norm(h) for h in header]
    raw = [h.strip().lstrip("#").strip() for h in header]
    got = {}
    for role, name in columns.items():
        for i, (r, nm) in enumerate(zip(raw, norm)):
            if name == r or _norm(name) == nm:
                got[role] = i
                break
        else:
            raise ValueError(f"{where}: columns: {role}={name!r}: no such column (the header has "
                             f"{', '.join(raw)})")
    for role, names in KNOWN.items():
        if role in got or (role == "frame" and "time" in got):
            continue
        for nm in names:
            if nm in norm and norm.index(nm) not in got.values():
                got[role] = norm.index(nm)
                break
    missing = [r for r in ("agent", "x", "y") if r not in got]
    if "time" not in got and "frame" not in got:
        missing.insert(1, "time (or frame)")
    if missing:
        raise ValueError(f"{where}:1: header: missing column(s) {', '.join(missing)} (got {', '.join(raw) or 'nothing'}; "
                         "expected agent,time,x,y[,heading], a simulator's names, or columns=role=name,...)")
    if ("heading_x" in got) != ("heading_y" in got):
        got.pop("heading_x", None)
        got.pop("heading_y", None)
    return got, raw


def _numeric(text):
    try:
        float(text.replace(",", "."))
        return True
    except ValueError:
        return False


def _split_text(path):
    """``(header fields, rows of fields, line numbers, delimiter, frame rate or None)``."""
    with open(path, encoding="utf-8-sig", newline="") as fh:
        text = fh.read()
    if "\x00" in text[:4096]:
        raise ValueError(f"{path}: a binary file, not a text table (Parquet files need the .parquet suffix)")
    lines = text.splitlines()
    fps = None
    comments = []
    first = None
    for i, line in enumerate(lines):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            comments.append((i, s))
            m = re.match(r"#\s*(framerate|fps|frame rate)\s*[:=]\s*([0-9.eE+-]+)", s, re.I)
            if m:
                fps = float(m.group(2))
            continue
        first = i
        break
    if first is None:
        raise ValueError(f"{path}:1: empty file (expected a header such as agent,time,x,y[,heading])")

    def delimiter(s):
        for d in ("\t", ";", ","):
            if d in s:
                return d
        return None                                          # runs of spaces

    def fields(s, d):
        return s.split() if d is None else next(csv.reader([s], delimiter=d))

    head_line = lines[first].strip()
    d = delimiter(head_line)
    head = fields(head_line, d)
    if all(_numeric(h) for h in head if h.strip()):        # no header line: the last comment is it
        if not comments:
            raise ValueError(f"{path}:{first + 1}: no header line (expected agent,time,x,y[,heading])")
        ci, cs_ = comments[-1]
        head = fields(cs_.lstrip("#").strip(), d)
        body = first
        head_no = ci + 1
    else:
        body = first + 1
        head_no = first + 1
    data, nums = [], []
    if d is None:
        for i in range(body, len(lines)):
            s = lines[i]
            if s.strip() and not s.lstrip().startswith("#"):
                data.append(s.split())
                nums.append(i + 1)
    else:
        keep = [i for i in range(body, len(lines)) if lines[i].strip() and not lines[i].lstrip().startswith("#")]
        data = list(csv.reader(io.StringIO("\n".join(lines[i] for i in keep)), delimiter=d))
        nums = [i + 1 for i in keep]
    return head, data, nums, d, fps, head_no


def _floats(where, texts, lines, field, *, decimal_comma, allow_empty=False):
    a = np.asarray(texts, dtype=object)
    if allow_empty:
        a = np.where(np.char.str_len(a.astype(str)) == 0, "nan", a)
    if decimal_comma:
        a = np.char.replace(a.astype(str), ",", ".")
    try:
        return np.asarray(a, dtype=np.float64) if a.size else np.zeros(0)
    except ValueError:
        for i, t in enumerate(a):
            try:
                float(t)
            except ValueError:
                raise ValueError(f"{where}:{lines[i]}: {field}: {str(texts[i]).strip()!r} is not a number") from None
        raise


def _ids(where, texts, lines):
    """int64 ids where every id is an integer, else the texts (a number with a fraction is refused)."""
    s = np.char.strip(np.asarray(texts, dtype=str))
    try:
        return s.astype(np.int64)
    except ValueError:
        pass
    try:
        v = s.astype(np.float64)
    except ValueError:
        return s                                              # text ids (ped_4)
    frac = v != np.round(v)
    if frac.any() or not np.isfinite(v).all():
        i = int(np.argmax(frac | ~np.isfinite(v)))
        raise ValueError(f"{where}:{lines[i]}: agent: {str(s[i])!r} is not an integer id (numeric ids must be whole)")
    return v.astype(np.int64)


def _parquet(path):
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise ImportError(f'{path}: reading Parquet needs pyarrow: pip install "crowdsync[parquet]" '
                          "(or pip install pyarrow)") from None
    table = pq.read_table(path)
    return table.column_names, {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}


def read_tracks(path, *, dt: float | None = None, columns=None, time_tolerance: float = 0.25,
                max_speed: float = 12.0, fill_gap: float = 0.25, origin=None) -> Tracks:
    """Reads a tracks table (CSV, TSV, ``;`` or space separated, or Parquet) into :class:`Tracks`.

    What is read and how the samples are checked: this module's docstring.

    Args:
      path: the file (``.parquet`` needs pyarrow; any other suffix is read as text).
      dt: the time grid step in seconds (default inferred from the median step); with a
        frame column and no time column, the seconds per frame (default from a
        ``#framerate:`` comment).
      columns: a mapping of roles to column names, ``{"agent": "pedestrianId", ...}`` or
        ``"agent=pedestrianId,time=simTime"``; unmapped roles use the known names.
      time_tolerance, max_speed, fill_gap, origin: see :func:`tracks_from_samples`.

    Returns:
      :class:`Tracks` in crowdsync's ground frame (x, z = -y) minus its ``origin``, with a
      :class:`TracksReport` in ``report``.

    Raises:
      ValueError: naming the file, line and field of what is wrong.
      ImportError: a Parquet file without pyarrow.
      OSError: the file cannot be read.
    """
    path = pathlib.Path(path)
    cols = _parse_columns(columns)
    fps = None
    if path.suffix.lower() in (".parquet", ".pq"):
        header, table = _parquet(path)
        got, raw = _pick(str(path), header, cols)
        n = len(table[header[0]]) if header else 0
        lines = np.arange(2, n + 2)
        where = f"{path}: row"

        def column(role):
            return table[header[got[role]]]

        def floats(role, allow_empty=False):
            v = column(role)
            try:
                return np.asarray(v, np.float64)
            except (TypeError, ValueError):
                return _floats(where, [("" if t is None else str(t)) for t in v], lines, role,
                               decimal_comma=False, allow_empty=allow_empty)

        raw_ids = column("agent")
        agent = raw_ids.astype(np.int64) if raw_ids.dtype.kind in "iu" else _ids(where, raw_ids.astype(str), lines)
    else:
        header, data, lines, delim, fps, head_no = _split_text(path)
        got, raw = _pick(f"{path}", header, cols)
        width = len(header)
        short = [i for i, r in enumerate(data) if len(r) < width]
        if short:
            i = short[0]
            raise ValueError(f"{path}:{lines[i]}: expected {width} fields, got {len(data[i])}")
        where = str(path)
        comma = delim == ";"
        if not data:
            raise ValueError(f"{path}:{head_no + 1}: no samples after the header")

        def floats(role, allow_empty=False):
            j = got[role]
            return _floats(where, [r[j].strip() for r in data], lines, role, decimal_comma=comma,
                           allow_empty=allow_empty)

        agent = _ids(where, [r[got["agent"]] for r in data], lines)
    if len(agent) == 0:
        raise ValueError(f"{path}:2: no samples after the header")
    if "time" in got:
        time = floats("time")
    else:
        step = dt if dt is not None else (1.0 / fps if fps else None)
        if step is None:
            raise ValueError(f"{path}: {raw[got['frame']]}: a frame column and no time column: give dt (--dt), "
                             "the seconds per frame")
        time = floats("frame") * step
        dt = step
    if "heading" in got:
        heading = floats("heading", True)
    elif "heading_x" in got:
        hx, hy = floats("heading_x", True), floats("heading_y", True)
        heading = np.where(np.hypot(hx, hy) > 0, np.arctan2(hy, hx), np.nan)
    else:
        heading = None
    used = tuple((role, raw[i]) for role, i in sorted(got.items(), key=lambda kv: ROLES.index(kv[0])))
    return tracks_from_samples(agent, time, floats("x"), floats("y"), heading, where=where, lines=lines, dt=dt,
                               time_tolerance=time_tolerance, max_speed=max_speed, fill_gap=fill_gap,
                               origin=origin, columns=used)


def write_tracks(path, tracks: Tracks) -> None:
    """Writes :class:`Tracks` as a tracks CSV (the simulator frame: x, y = -z, the origin added back),
    alive samples only."""
    path = pathlib.Path(path)
    o = np.asarray(tracks.origin, np.float64)
    pos, direction = to_simulator(tracks.position + o, np.nan_to_num(tracks.heading))
    ang = np.arctan2(direction[..., 1], direction[..., 0])
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["agent", "time", "x", "y", "heading"])
        for k, i in zip(*np.nonzero(tracks.alive)):
            h = "" if not np.isfinite(tracks.heading[k, i]) else repr(float(ang[k, i]))
            w.writerow([tracks.agent[i].item(), repr(float(tracks.time[k])), repr(float(pos[k, i, 0])),
                        repr(float(pos[k, i, 1])), h])


def read_jupedsim(path, **checks) -> Tracks:
    """Reads a JuPedSim SQLite trajectory file (``SqliteTrajectoryWriter``, version 1 or 2).

    Its ``trajectory_data(frame, id, pos_x, pos_y, ori_x, ori_y)`` rows become samples at
    ``frame / fps`` seconds (``fps`` from its ``metadata`` table), headings from the
    orientation vectors.

    Args:
      path: the ``.sqlite`` file.
      **checks: ``time_tolerance``, ``max_speed``, ``fill_gap``, ``origin`` of
        :func:`tracks_from_samples`.

    Raises:
      ValueError: not such a file (naming the missing table or key).
    """
    import sqlite3

    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        try:
            meta = dict(con.execute("SELECT key, value FROM metadata").fetchall())
        except sqlite3.DatabaseError as e:
            raise ValueError(f"{path}: not a JuPedSim trajectory database (metadata: {e})") from None
        if "fps" not in meta:
            raise ValueError(f"{path}: metadata: no 'fps' key (got {', '.join(map(str, meta)) or 'nothing'})")
        fps = float(meta["fps"])
        if not (math.isfinite(fps) and fps > 0):
            raise ValueError(f"{path}: metadata: fps: {meta['fps']!r} must be finite and > 0")
        try:
            rows = np.array(con.execute(
                "SELECT frame, id, pos_x, pos_y, ori_x, ori_y FROM trajectory_data ORDER BY frame, id").fetchall(),
                np.float64).reshape(-1, 6)
        except sqlite3.DatabaseError as e:
            raise ValueError(f"{path}: trajectory_data: {e}") from None
    finally:
        con.close()
    if rows.shape[0] == 0:
        raise ValueError(f"{path}: trajectory_data: no rows")
    frame = rows[:, 0]
    heading = np.arctan2(rows[:, 5], rows[:, 4])
    heading = np.where(np.hypot(rows[:, 4], rows[:, 5]) > 0, heading, np.nan)
    cols = (("agent", "id"), ("frame", "frame"), ("x", "pos_x"), ("y", "pos_y"), ("heading_x", "ori_x"),
            ("heading_y", "ori_y"))
    return tracks_from_samples(rows[:, 1].astype(np.int64), frame / fps, rows[:, 2], rows[:, 3], heading,
                               where=f"{path}: trajectory_data row", dt=1.0 / fps, columns=cols, **checks)
