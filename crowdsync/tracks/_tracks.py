"""Agents' tracks in: a simulator's ground frame, a CSV format and JuPedSim's SQLite output.

Frames. crowdsync's world is Y up with the ground in (x, z); heading 0 faces +Z and a
character's left is +X. Pedestrian simulators put the ground in (x, y) with z up.
:func:`from_simulator` maps ``(x, y) → (x, z = -y)``: a rotation of -90° about x (the
simulator's up becomes +Y), so handedness is kept and a right foot stays a right foot.
``z = +y`` would be a mirror (every character left-right swapped).

The tracks format (CSV, UTF-8, one header line, one row per agent and sample)::

    agent,time,x,y,heading
    7,0.0,1.50,2.00,1.5708
    7,0.1,1.50,2.13,1.5708

``agent``: an integer id; ``time``: seconds, every sample on one common grid of step
``dt`` (an agent may be missing at some times: it has not entered yet, or has left);
``x``, ``y``: the ground position in metres in the simulator's frame; ``heading``
(optional column; a row may leave it empty): the facing direction in radians,
counter-clockwise from +x in the same (x, y) plane (JuPedSim's orientation vector
``(cos, sin)``). Columns may come in any order; other columns are ignored.
"""

from __future__ import annotations

import csv
import math
import pathlib
from typing import NamedTuple

import numpy as np


def from_simulator(positions, directions=None):
    """Maps a simulator's ground frame (x, y, z up) to crowdsync's ground (x, z).

    Args:
      positions: ``float[..., 2]`` simulator ground positions ``(x, y)``.
      directions: optional ``float[..., 2]`` facing directions ``(x, y)`` (any length > 0),
        e.g. JuPedSim's orientation vectors.

    Returns:
      ``(ground float64[..., 2], heading float64[...] or None)``: ``(x, -y)`` and the
      crowdsync headings (0 faces +Z) of the directions.
    """
    p = np.asarray(positions, np.float64)
    if p.shape[-1:] != (2,):
        raise ValueError(f"positions: shape {p.shape} must end in 2 (x, y)")
    ground = np.stack([p[..., 0], -p[..., 1]], axis=-1)
    if directions is None:
        return ground, None
    d = np.asarray(directions, np.float64)
    if d.shape[-1:] != (2,):
        raise ValueError(f"directions: shape {d.shape} must end in 2 (x, y)")
    return ground, np.arctan2(d[..., 0], -d[..., 1])


def to_simulator(ground, heading=None):
    """The inverse of :func:`from_simulator`: ``(x, z) → (x, y = -z)``, headings to directions.

    Returns:
      ``(positions float64[..., 2], directions float64[..., 2] or None)``.
    """
    g = np.asarray(ground, np.float64)
    if g.shape[-1:] != (2,):
        raise ValueError(f"ground: shape {g.shape} must end in 2 (x, z)")
    pos = np.stack([g[..., 0], -g[..., 1]], axis=-1)
    if heading is None:
        return pos, None
    h = np.asarray(heading, np.float64)
    return pos, np.stack([np.sin(h), -np.cos(h)], axis=-1)


class Tracks(NamedTuple):
    """Agents' tracks on a common time grid, in crowdsync's ground frame.

    Attributes:
      agent: ``int64[N]`` the agents' ids, sorted (column ``i`` is agent ``agent[i]``).
      time: ``float64[F]`` sample times, ``time[0] + k dt``.
      position: ``float64[F, N, 2]`` ground positions (x, z) in metres (held at the last
        known value where the agent is absent: before it enters, its first one).
      heading: ``float64[F, N]`` headings (0 faces +Z), NaN where not given.
      alive: ``bool[F, N]`` where the agent has a sample.
      dt: the grid step in seconds.
    """

    agent: np.ndarray
    time: np.ndarray
    position: np.ndarray
    heading: np.ndarray
    alive: np.ndarray
    dt: float

    @property
    def num_frames(self) -> int:
        return int(self.time.shape[0])

    @property
    def num_agents(self) -> int:
        return int(self.agent.shape[0])


def tracks_from_samples(agent, time, x, y, heading=None, *, where: str = "tracks", lines=None,
                        dt: float | None = None) -> Tracks:
    """Builds :class:`Tracks` from one sample per row (simulator frame: ground (x, y), heading
    counter-clockwise from +x).

    Args:
      agent: ``int[R]`` ids; time: ``float[R]`` seconds; x, y: ``float[R]`` metres;
        heading: ``float[R]`` radians or NaN (optional).
      where: the source's name for error messages; lines: ``int[R]`` its line numbers.
      dt: the grid step; default the smallest step between distinct times.

    Raises:
      ValueError: naming the row (line) and field of a duplicate or off-grid sample.
    """
    agent = np.asarray(agent, np.int64)
    time = np.asarray(time, np.float64)
    rows = agent.shape[0]
    lines = np.arange(rows) if lines is None else np.asarray(lines)
    if rows == 0:
        raise ValueError(f"{where}: no samples")
    uniq = np.unique(time)
    if dt is None:
        steps = np.diff(uniq)
        dt = float(steps.min()) if steps.size else 1.0
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"{where}: dt: {dt!r} must be finite and > 0")
    t0 = float(uniq[0])
    k = (time - t0) / dt
    ki = np.rint(k).astype(np.int64)
    off = np.abs(k - ki) > 1e-3
    if off.any():
        r = int(np.argmax(off))
        raise ValueError(f"{where}:{lines[r]}: time: {float(time[r])!r} is not on the grid "
                         f"{t0!r} + k × {float(dt)!r} s")
    ids, col = np.unique(agent, return_inverse=True)
    f, n = int(ki.max()) + 1, ids.size
    key = ki * n + col
    order = np.argsort(key, kind="stable")
    dup = np.flatnonzero(np.diff(key[order]) == 0)
    if dup.size:
        r = int(order[dup[0] + 1])
        first = int(order[dup[0]])
        raise ValueError(f"{where}:{lines[r]}: time: agent {int(agent[r])} already has a sample at "
                         f"{float(time[r])!r} s (line {lines[first]})")
    ground, head = from_simulator(np.stack([np.asarray(x, np.float64), np.asarray(y, np.float64)], -1))
    position = np.full((f, n, 2), np.nan)
    position[ki, col] = ground
    alive = np.zeros((f, n), bool)
    alive[ki, col] = True
    out_h = np.full((f, n), np.nan)
    if heading is not None:
        hs = np.asarray(heading, np.float64)
        given = np.isfinite(hs)
        # Counter-clockwise from +x in (x, y) → crowdsync's heading of that direction.
        _, hh = from_simulator(np.zeros((rows, 2)), np.stack([np.cos(hs), np.sin(hs)], -1))
        out_h[ki[given], col[given]] = hh[given]
    # Hold positions where absent (the first known before entering, the last after leaving).
    for j in range(n):
        known = np.flatnonzero(alive[:, j])
        idx = np.clip(np.searchsorted(known, np.arange(f), side="right") - 1, 0, None)
        idx = np.where(np.arange(f) < known[0], known[0], known[idx])
        position[:, j] = position[idx, j]
    return Tracks(ids, t0 + np.arange(f) * dt, position, out_h, alive, float(dt))


_COLUMNS = ("agent", "time", "x", "y")


def read_tracks(path, *, dt: float | None = None) -> Tracks:
    """Reads a tracks CSV (the format in this module's docstring) into :class:`Tracks`.

    Args:
      path: the CSV file.
      dt: the time grid step in seconds (default: the smallest step between sample times).

    Returns:
      :class:`Tracks` in crowdsync's ground frame (x, z = -y).

    Raises:
      ValueError: naming the file, line and field of what is wrong (a missing column, a
        value that is not a number, a duplicate or off-grid sample).
      OSError: the file cannot be read.
    """
    path = pathlib.Path(path)
    agent, time, xs, ys, hs, lines = [], [], [], [], [], []
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise ValueError(f"{path}:1: empty file (expected the header agent,time,x,y[,heading])") from None
        names = [h.strip().lower() for h in header]
        missing = [c for c in _COLUMNS if c not in names]
        if missing:
            raise ValueError(f"{path}:1: header: missing column(s) {', '.join(missing)} "
                             f"(got {', '.join(names) or 'nothing'}; expected agent,time,x,y[,heading])")
        pos = {c: names.index(c) for c in _COLUMNS}
        h_at = names.index("heading") if "heading" in names else None
        for row in reader:
            line = reader.line_num
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) < len(header):
                raise ValueError(f"{path}:{line}: expected {len(header)} fields, got {len(row)}")

            def num(field, allow_empty=False):
                text = row[pos[field] if field in pos else h_at].strip()
                if allow_empty and text == "":
                    return math.nan
                try:
                    v = float(text)
                except ValueError:
                    raise ValueError(f"{path}:{line}: {field}: {text!r} is not a number") from None
                if not math.isfinite(v):
                    raise ValueError(f"{path}:{line}: {field}: {text!r} must be finite")
                return v

            a = num("agent")
            if a != int(a):
                raise ValueError(f"{path}:{line}: agent: {row[pos['agent']].strip()!r} is not an integer id")
            agent.append(int(a))
            time.append(num("time"))
            xs.append(num("x"))
            ys.append(num("y"))
            hs.append(num("heading", True) if h_at is not None else math.nan)
            lines.append(line)
    if not agent:
        raise ValueError(f"{path}:2: no samples after the header")
    return tracks_from_samples(agent, time, xs, ys, hs if h_at is not None else None,
                               where=str(path), lines=lines, dt=dt)


def write_tracks(path, tracks: Tracks) -> None:
    """Writes :class:`Tracks` as a tracks CSV (the simulator frame: x, y = -z), alive samples only."""
    path = pathlib.Path(path)
    pos, direction = to_simulator(tracks.position, np.nan_to_num(tracks.heading))
    ang = np.arctan2(direction[..., 1], direction[..., 0])
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["agent", "time", "x", "y", "heading"])
        for k, i in zip(*np.nonzero(tracks.alive)):
            h = "" if not np.isfinite(tracks.heading[k, i]) else repr(float(ang[k, i]))
            w.writerow([int(tracks.agent[i]), repr(float(tracks.time[k])), repr(float(pos[k, i, 0])),
                        repr(float(pos[k, i, 1])), h])


def read_jupedsim(path) -> Tracks:
    """Reads a JuPedSim SQLite trajectory file (``SqliteTrajectoryWriter``, version 1 or 2).

    Its ``trajectory_data(frame, id, pos_x, pos_y, ori_x, ori_y)`` rows become samples at
    ``frame / fps`` seconds (``fps`` from its ``metadata`` table), headings from the
    orientation vectors.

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
    return tracks_from_samples(rows[:, 1].astype(np.int64), frame / fps,
                               rows[:, 2], rows[:, 3], heading, where=f"{path}: trajectory_data row",
                               dt=1.0 / fps)


class TrackPlay(NamedTuple):
    """The crowd's animation of :class:`Tracks` (:func:`play_tracks`).

    Attributes:
      frames: the :class:`crowdsync.Frame` of every frame, NumPy arrays stacked ``[F, N, ...]``.
      heading: ``float64[F, N]`` the headings the characters face.
      speed: ``float64[F, N]`` the controller's smoothed speeds.
      state: ``int8[F, N]`` the controller's states (names: ``controller.state_names``).
      controller: the :class:`crowdsync.LocomotionController` after the last frame (its
        arrays are per crowd column, not per agent).
      scale: ``float64[N]`` each agent's leg length in metres (as the controller used it).
    """

    frames: object
    heading: np.ndarray
    speed: np.ndarray
    state: np.ndarray
    controller: object
    scale: np.ndarray


def play_tracks(tracks: Tracks, library=None, *, use_headings: bool = False, progress=None,
                capacity: int | None = None, **controller) -> TrackPlay:
    """Drives a :class:`crowdsync.LocomotionController` and a :class:`crowdsync.Crowd` with tracks.

    The crowd is a living population: ``capacity`` columns (default the most agents alive
    at once), an entering agent spawned into a free column and a leaving one despawned
    (:class:`crowdsync.ColumnPool`), so recycled ids and late entries need nothing else and
    no column is stepped for an agent that is not there. The outputs are per agent.

    Args:
      tracks: from :func:`read_tracks`, :func:`read_jupedsim` or :func:`tracks_from_samples`.
      library: the clip library (default :func:`crowdsync.builtin_library`).
      use_headings: face the tracks' headings where given instead of the direction of
        travel (simulators' orientations often flip at low speed: off by default).
      progress: called with ``(frame, frames)`` after each frame, or None.
      capacity: the crowd's columns (at least the most agents alive at once).
      **controller: keyword arguments of :class:`crowdsync.LocomotionController` (per-agent
        arrays are per column: give scalars).

    Returns:
      :class:`TrackPlay` (every array per agent; an absent agent's frame reports nothing:
      ``clip`` -1, the rest 0).
    """
    import jax

    from .._engine.controller import LocomotionController
    from .._engine.crowd import Crowd
    from .._engine.population import ColumnPool
    from .._engine.state import Frame
    from ..motion import builtin_library

    if not isinstance(tracks, Tracks):
        raise TypeError(f"tracks: expected crowdsync.tracks.Tracks, got {type(tracks).__name__}")
    lib = builtin_library() if library is None else library
    f, n = tracks.num_frames, tracks.num_agents
    alive = tracks.alive
    peak = max(1, int(alive.sum(axis=1).max()))
    cap = peak if capacity is None else int(capacity)
    if cap < peak:
        raise ValueError(f"capacity: {cap} columns, but {peak} agents are alive at once in the tracks")
    ctl = LocomotionController(lib, cap, alive=False, **controller)
    crowd = Crowd(lib, cap, slots=ctl.slots)
    pool = ColumnPool(cap, n)
    state, fr = crowd.init(alive=False), None
    fields = [name for name in Frame._fields if name != "records"]
    out = {}
    heading = np.zeros((f, n))
    speed = np.zeros((f, n))
    states = np.zeros((f, n), np.int8)
    scale = np.full(n, float(np.asarray(ctl.scale)[0]))
    for k in range(f):
        spawn, despawn = pool.update(alive[k], where=f"tracks.alive[{k}]")
        live = pool.column >= 0
        col = pool.column[live]
        pos = np.full((cap, 2), np.nan)
        pos[col] = tracks.position[k, live]
        head = None
        if use_headings:
            given = np.isfinite(tracks.heading[k, live])
            if given.all():
                head = np.zeros(cap)
                head[col] = tracks.heading[k, live]
        cmds, rate = ctl.update(None, tracks.dt, fr, positions=pos, headings=head, spawn=spawn, despawn=despawn)
        state, fr = crowd.step(state, cmds, tracks.dt, rate)
        host = jax.device_get({name: getattr(fr, name) for name in fields if getattr(fr, name) is not None})
        for name, x in host.items():
            if name not in out:
                out[name] = np.zeros((f, n) + x.shape[1:], x.dtype)
                if name == "clip":
                    out[name][:] = -1
            out[name][k, live] = x[col]
        heading[k, live], speed[k, live], states[k, live] = ctl.heading[col], ctl.smoothed[col], ctl.state[col]
        scale[live] = ctl.scale[col]
        if progress is not None:
            progress(k + 1, f)
    stacked = Frame(**{name: out.get(name) for name in fields})
    return TrackPlay(stacked, heading, speed, states, ctl, scale)
