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

``agent``: an id (integer or text); ``time``: seconds, every sample on one common grid of
step ``dt`` (an agent may be missing at some times: it has not entered yet, or has left);
``x``, ``y``: the ground position in metres in the simulator's frame; ``heading``
(optional column; a row may leave it empty): the facing direction in radians,
counter-clockwise from +x in the same (x, y) plane (JuPedSim's orientation vector
``(cos, sin)``). Columns may come in any order; other columns are ignored. Other
separators, column names and Parquet files: :func:`crowdsync.tracks.read_tracks`.

Facing. Offline tracks are known ahead, so :func:`plan_headings` gives each agent the
heading to face at every frame before anything plays: its direction of travel while it
walks, from its first frame the direction it will first walk in (or the file's heading
while it stands, where given), and the file's heading (else the last direction of
travel) while it stands. The controller then turns toward it no faster than its rate
limits (4 rad/s moving, 2 rad/s in place by default), so a character never snaps round.
"""

from __future__ import annotations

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
      agent: ``int64[N]`` or ``str[N]`` the agents' ids, sorted (column ``i`` is agent
        ``agent[i]``).
      time: ``float64[F]`` sample times, ``time[0] + k dt``.
      position: ``float64[F, N, 2]`` ground positions (x, z) in metres, minus ``origin``
        (held at the last known value where the agent is absent: before it enters, its
        first one).
      heading: ``float64[F, N]`` headings (0 faces +Z), NaN where not given.
      alive: ``bool[F, N]`` where the agent has a sample (one contiguous span per agent
        when read by :func:`read_tracks`).
      dt: the grid step in seconds.
      origin: ``float64[2]`` the ground point ``(x, z)`` subtracted from every position
        (add it back for world coordinates; the exports do).
      report: the :class:`TracksReport` of what reading found and did, or None.
    """

    agent: np.ndarray     # int64[N] or str[N]
    time: np.ndarray      # float64[F]
    position: np.ndarray  # float64[F, N, 2]
    heading: np.ndarray   # float64[F, N]
    alive: np.ndarray     # bool[F, N]
    dt: float
    origin: tuple | np.ndarray = (0.0, 0.0)   # float64[2]
    report: object = None

    @property
    def num_frames(self) -> int:
        return int(self.time.shape[0])

    @property
    def num_agents(self) -> int:
        return int(self.agent.shape[0])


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


def _wrap(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


def plan_headings(tracks: Tracks, *, hold_speed: float = 0.3, window: float = 0.25,
                  use_headings: bool = False) -> np.ndarray:
    """The heading each agent should face at every frame, planned from its whole track.

    Args:
      tracks: the :class:`Tracks`.
      hold_speed: m/s: below this (over ``window``) an agent stands.
      window: seconds: the travel direction is the displacement over this window centred
        on the frame (cut to the agent's span).
      use_headings: face the file's headings while moving too, where given.

    Returns:
      ``float64[F, N]`` headings (radians, 0 faces +Z): moving, the direction of travel
      (or the file's with ``use_headings``); standing, the file's heading where given, else
      the last direction of travel; before the first move, the first direction of travel
      (or the file's heading where given); 0 for an agent that never moves nor has one.
    """
    f, n = tracks.num_frames, tracks.num_agents
    if f == 0 or n == 0:
        return np.zeros((f, n))
    alive = np.asarray(tracks.alive, bool)
    pos = np.asarray(tracks.position, np.float64)
    k = np.arange(f)[:, None]
    any_alive = alive.any(0)
    lo = np.where(any_alive, np.argmax(alive, 0), 0)[None, :]
    hi = np.where(any_alive, f - 1 - np.argmax(alive[::-1], 0), 0)[None, :]
    w = max(1, round(window / tracks.dt / 2))
    kp, km = np.clip(k + w, lo, hi), np.clip(k - w, lo, hi)
    cols = np.arange(n)[None, :]
    disp = pos[kp, cols] - pos[km, cols]
    span = np.maximum(kp - km, 1) * tracks.dt
    speed = np.hypot(disp[..., 0], disp[..., 1]) / span
    moving = alive & (speed >= hold_speed)
    travel = np.arctan2(disp[..., 0], disp[..., 1])
    file_h = np.asarray(tracks.heading, np.float64)
    given = alive & np.isfinite(file_h)
    # The last moving frame's direction, held; before the first move, the first one's.
    last = np.maximum.accumulate(np.where(moving, k, -1), axis=0)
    first = np.where(moving.any(0), np.argmax(moving, 0), 0)[None, :]
    held = np.where(last >= 0, travel[np.maximum(last, 0), cols], travel[first, cols])
    held = np.where(moving.any(0)[None, :], held, 0.0)
    target = np.where(moving, travel, np.where(given, file_h, held))
    if use_headings:
        target = np.where(given, file_h, target)
    return _wrap(target)


def play_tracks(tracks: Tracks, library=None, *, use_headings: bool = False, progress=None,
                capacity: int | None = None, plan_facing: bool = True, pace: bool = True,
                catch_up: float = 1.0, **controller) -> TrackPlay:
    """Drives a :class:`crowdsync.LocomotionController` and a :class:`crowdsync.Crowd` with tracks.

    The crowd is a living population: ``capacity`` columns (default the most agents alive
    at once), an entering agent spawned into a free column and a leaving one despawned
    (:class:`crowdsync.ColumnPool`), so recycled ids and late entries need nothing else and
    no column is stepped for an agent that is not there. The outputs are per agent.

    Args:
      tracks: from :func:`read_tracks`, :func:`read_jupedsim` or :func:`tracks_from_samples`.
      library: the clip library (default :func:`crowdsync.builtin_library`).
      use_headings: face the tracks' headings where given, moving too, instead of the
        direction of travel (simulators' orientations often flip at low speed: off by default).
      plan_facing: face the headings of :func:`plan_headings` (each agent's facing known
        ahead from its whole track); False: the controller's own, from the travel so far
        (a character faces +Z until it first moves, then snaps to its direction).
      pace: keep the strides in pace with the tracks (:mod:`crowdsync.tracks` ``stride_share``
        measures it): the controller is given each agent's speed from its whole track,
        smoothed without lag (:func:`pace_speeds`; its own smoothing and despiking are then
        off), plus the distance the strides have fallen behind the track (or run ahead)
        over ``catch_up`` seconds while the agent moves (at most half its speed either
        way; standing forgets it). False: the controller's own speeds from the positions
        so far (smoothed, a quarter second behind).
      catch_up: seconds over which ``pace`` makes up the strides' distance to the track.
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
    if not (np.isfinite(catch_up) and catch_up > 0):
        raise ValueError(f"catch_up: expected seconds > 0, got {catch_up!r}")
    if pace:
        controller = {"smoothing": 0.0, "despike": False, **controller}
    ctl = LocomotionController(lib, cap, alive=False, **controller)
    if pace:
        from ._pace import pace_speeds, stride_advance, track_path

        want = pace_speeds(tracks)
        target = track_path(tracks)
        played = np.zeros(n)
    if plan_facing:
        planned = plan_headings(tracks, hold_speed=ctl.hold_speed, use_headings=use_headings)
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
        if plan_facing:
            head = np.zeros(cap)
            head[col] = planned[k, live]
        elif use_headings:
            given = np.isfinite(tracks.heading[k, live])
            if given.all():
                head = np.zeros(cap)
                head[col] = tracks.heading[k, live]
        speeds = None
        if pace:
            entering = live & ~(alive[k - 1] if k > 0 else np.zeros(n, bool))
            played[entering] = target[k, entering]
            v = want[k, live]
            go = v >= ctl.hold_speed
            gap = np.where(go, (target[k, live] - played[live]) / catch_up, 0.0)
            speeds = np.zeros(cap)
            speeds[col] = np.maximum(v + np.clip(gap, -0.5 * v, 0.5 * v), 0.0)
            played[live] = np.where(go, played[live], target[k, live])
        cmds, rate = ctl.update(speeds, tracks.dt, fr, positions=pos, headings=head, spawn=spawn, despawn=despawn)
        state, fr = crowd.step(state, cmds, tracks.dt, rate)
        host = jax.device_get({name: getattr(fr, name) for name in fields if getattr(fr, name) is not None})
        for name, x in host.items():
            if name not in out:
                out[name] = np.zeros((f, n) + x.shape[1:], x.dtype)
                if name == "clip":
                    out[name][:] = -1
            out[name][k, live] = x[col]
        if pace and k > 0:
            played[live] += stride_advance(type("F", (), {name: out[name][k - 1:k + 1, live] for name in
                                                          ("clip", "motion_time", "weight")})(),
                                           ctl.clip_speed, ctl.clip_cycle, ctl.scale[col])[1]
        heading[k, live], speed[k, live], states[k, live] = ctl.heading[col], ctl.smoothed[col], ctl.state[col]
        scale[live] = ctl.scale[col]
        if progress is not None:
            progress(k + 1, f)
    stacked = Frame(**{name: out.get(name) for name in fields})
    return TrackPlay(stacked, heading, speed, states, ctl, scale)
