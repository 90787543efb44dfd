"""From agents' speeds to locomotion commands and playback rates (a crowd simulator's driver).

A pedestrian simulator gives each agent a speed every frame; the animation needs to know
when to start and stop the stand, the walk and the run, and at which playback rate, so
that the feet carry the character exactly as fast as the agent moves.
:class:`LocomotionController` does that for ``N`` agents at once (NumPy on the host: it
runs once per frame and costs microseconds per agent):

1. **Smoothing.** Simulator speeds jitter from frame to frame (first-order models have no
   inertia; research/jupedsim.md measured |Δspeed| up to 2.4 m/s per 1/30 s frame). Each
   agent's speed first goes through a median of its last three readings (``despike``:
   a one-frame spike is dropped entirely, a step passes one frame late), then is smoothed
   exponentially with time constant ``smoothing`` (default 0.25 s):
   ``s += (1 - exp(-dt / smoothing)) (v - s)``.
2. **Hysteresis.** Two thresholds split stand / walk / run; an agent leaves a state only
   ``hysteresis`` past a threshold (default 0.1 m/s), and changes state at most once per
   ``min_dwell`` seconds (default 1 s), so an agent starts at most one clip per second.
3. **Commands.** A change stops the current locomotion clip and starts the new one in a
   free slot (fade-in/out ``fade_in``/``fade_out``). When the previous frame is passed to
   :meth:`update`, the old clip is stopped only once the new one has joined (a
   synchronized start can wait for a compatible step; stopping at once would let the
   stand fill the gap), and a dropped start is noticed and retried. Standing is the
   library's neutral clip when ``idle`` is the neutral (nothing to start: stopping the
   walk lets it take the weight), else the ``idle`` clip is started like the others.
4. **Rate.** Each clip's root speed ``V`` is measured from its poses (mean root velocity,
   in leg lengths per second, times the character's leg length in metres). The rate is
   ``s / Σ w_i V_i`` over the clips playing (their blend weights ``w_i`` from the previous
   frame when given, else 1 for the current state's clip), clamped to ``rate_range``
   (default [0.5, 2]); 1 while nothing moving plays. A character's rate scales every
   clip it plays, so the root speed matches the agent's wherever that speed lies between
   ``rate_range[0]`` times the slowest locomotion clip's speed and ``rate_range[1]`` times
   the fastest's, once a transition's fades are over.

The default thresholds come from the clips' speeds ``v_walk`` and ``v_run`` (at each
agent's size): stand↔walk at ``0.3 v_walk`` and walk↔run at ``sqrt(v_walk v_run)`` (1.97
m/s for the built-in 1.3 and 3.0 m/s), so that with the default hysteresis every speed the
rate can reach is walked or run: an agent faster than ``0.3 v_walk + hysteresis`` walks
(reachable from ``0.5 v_walk``), and walk and run overlap around the second threshold.
"""

from __future__ import annotations

import math

import numpy as np

from . import _engine as E
from . import _validate as V
from ._crowd import Crowd
from ._sequence import ClipLibrary

IDLE, WALK, RUN = 0, 1, 2
"""Locomotion states of :attr:`LocomotionController.state`."""


def clip_root_speed(clip) -> float:
    """A clip's mean horizontal root speed in leg lengths per second (from its poses).

    Raises:
      ValueError: the clip has no poses.
    """
    norm = clip.poses
    if norm is None or not hasattr(norm, "root_velocity"):
        raise ValueError(f"clip {clip.name!r}: has no poses (a NormalizedMotion) to measure its root speed")
    v = np.asarray(norm.root_velocity, np.float64)
    if v.size == 0:
        return 0.0
    return float(np.linalg.norm(v.mean(axis=0)))


class LocomotionController:
    """Turns ``N`` agents' speeds into stand/walk/run commands and playback rates.

    Args:
      library: the crowd's :class:`crowdsync.ClipLibrary` (clips with poses).
      num_agents: ``N``.
      walk, run, idle: names of the clips (``run=None``: walk only). ``idle`` may be the
        library's neutral clip (then standing starts nothing).
      thresholds: ``(stand↔walk, walk↔run)`` speeds in m/s (floats or ``float[N]``);
        default from the clips' speeds (module docstring).
      hysteresis: m/s past a threshold before the state changes (>= 0, default 0.1).
      smoothing: time constant of the exponential speed smoothing in seconds (>= 0; 0
        is none; default 0.25).
      despike: take the median of each agent's last three speeds before smoothing
        (default True).
      min_dwell: shortest time between two state changes of an agent, seconds (>= 0,
        default 1).
      fade_in, fade_out: the locomotion clips' fades in seconds (default 0.3).
      priority: their priority (default 1).
      entry: ``"first"`` or ``"best"`` (cyclic clips only).
      scale: the characters' leg lengths in metres (float or ``float[N]``; default the
        walk clip's own, i.e. the captured size).
      slots: the crowd's action slots ``A`` (default 4, as :class:`crowdsync.Crowd`).
      locomotion_slots: the slots the controller may use (default all but the last, left
        for the user's one-shots; at least two, for crossfades).
      rate_range: ``(lowest, highest)`` playback rate (default (0.5, 2)).

    Raises:
      ValueError, TypeError: naming the argument and the value.
    """

    def __init__(self, library: ClipLibrary, num_agents: int, *, walk: str = "walk",
                 run: str | None = "run", idle: str = "idle", thresholds=None,
                 hysteresis: float = 0.1, smoothing: float = 0.25, despike: bool = True,
                 min_dwell: float = 1.0,
                 fade_in: float = 0.3, fade_out: float = 0.3, priority: float = 1.0,
                 entry: str = "first", scale=None, slots: int = 4, locomotion_slots=None,
                 rate_range=(0.5, 2.0)):
        if not isinstance(library, ClipLibrary):
            raise TypeError(f"library: expected a crowdsync.ClipLibrary, got {type(library).__name__}")
        n = V.check_int("num_agents", num_agents, minimum=1)
        self.library = library
        self.num_agents = n
        names = {"walk": walk, "idle": idle}
        if run is not None:
            names["run"] = run
        self.clip_ids = {}
        for role, name in names.items():
            if not isinstance(name, str):
                raise TypeError(f"{role}: expected a clip name, got {name!r}")
            try:
                self.clip_ids[role] = library.index(name)
            except ValueError:
                raise ValueError(f"{role}: unknown clip name {name!r} (known: {', '.join(library.names)})") from None
        for role in ("walk", "run"):
            if role in self.clip_ids and not library.clips[self.clip_ids[role]].cyclic:
                raise ValueError(f"{role}: clip {names[role]!r} must be cyclic (a loop)")
        self.idle_is_neutral = self.clip_ids["idle"] == library.neutral
        self.hysteresis = V.check_float("hysteresis", hysteresis, nonnegative=True)
        self.smoothing = V.check_float("smoothing", smoothing, nonnegative=True)
        if not isinstance(despike, (bool, np.bool_)):
            raise TypeError(f"despike: expected a bool, got {despike!r}")
        self.despike = bool(despike)
        self.min_dwell = V.check_float("min_dwell", min_dwell, nonnegative=True)
        self.fade_in = V.check_float("fade_in", fade_in, nonnegative=True)
        self.fade_out = V.check_float("fade_out", fade_out, nonnegative=True)
        self.priority = V.check_float("priority", priority)
        V.check_entry(entry)
        self.entry = entry
        try:
            lo, hi = (float(x) for x in rate_range)
        except (TypeError, ValueError):
            raise TypeError(f"rate_range: expected (lowest, highest), got {rate_range!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise ValueError(f"rate_range: {rate_range!r} must be finite with 0 < lowest <= highest")
        self.rate_range = (lo, hi)
        self.slots = V.check_int("slots", slots, minimum=2)
        if locomotion_slots is None:
            locomotion_slots = tuple(range(max(self.slots - 1, 2)))
        loco = tuple(int(V.check_int("locomotion_slots", s, minimum=0)) for s in locomotion_slots)
        if len(set(loco)) != len(loco) or len(loco) < 2 or max(loco) >= self.slots:
            raise ValueError(f"locomotion_slots: {locomotion_slots!r} must be at least two distinct "
                             f"slots in [0, {self.slots})")
        self.locomotion_slots = loco
        walk_norm = library.clips[self.clip_ids["walk"]].poses
        if scale is None:
            if walk_norm is None or not hasattr(walk_norm, "leg_length"):
                raise ValueError(f"scale: the walk clip {walk!r} has no poses; give the leg lengths")
            scale = walk_norm.leg_length
        self.scale = self._per_agent("scale", scale, positive=True)
        # Root speed of every clip in leg lengths per second (0 where it has no poses).
        self.clip_speed = np.zeros(library.capacity)
        for i, c in enumerate(library.clips):
            try:
                self.clip_speed[i] = clip_root_speed(c)
            except ValueError:
                if i in self.clip_ids.values() and i != library.neutral:
                    raise
        v_walk = self.clip_speed[self.clip_ids["walk"]] * self.scale
        if not np.all(v_walk > 0):
            raise ValueError(f"walk: clip {walk!r} does not move its root; it cannot match a speed")
        if thresholds is None:
            t1 = 0.3 * v_walk
            if "run" in self.clip_ids:
                t2 = np.sqrt(v_walk * self.clip_speed[self.clip_ids["run"]] * self.scale)
            else:
                t2 = np.full(n, np.inf)
        else:
            try:
                a, b = thresholds
            except (TypeError, ValueError):
                raise TypeError(f"thresholds: expected (stand_walk, walk_run), got {thresholds!r}") from None
            t1 = self._per_agent("thresholds[0]", a, positive=True)
            t2 = self._per_agent("thresholds[1]", b, positive=True, finite="run" in self.clip_ids)
        if np.any(t1 + self.hysteresis >= t2 - self.hysteresis):
            i = int(np.argmax(t1 + self.hysteresis >= t2 - self.hysteresis))
            raise ValueError(f"thresholds: stand↔walk {t1[i]:.3f} and walk↔run {t2[i]:.3f} m/s must be more "
                             f"than 2 × hysteresis ({self.hysteresis}) apart")
        self.thresholds = (t1, t2)
        self._builder = Crowd(library, n, slots=self.slots)
        self._state_clip = np.array([-1 if (self.idle_is_neutral) else self.clip_ids["idle"],
                                     self.clip_ids["walk"], self.clip_ids.get("run", -1)])
        self.reset()

    def _per_agent(self, name, value, *, positive=False, finite=True):
        a = np.asarray(value, np.float64)
        try:
            a = np.broadcast_to(a, (self.num_agents,)).copy()
        except ValueError:
            raise ValueError(f"{name}: shape {a.shape} must be () or ({self.num_agents},)") from None
        bad = (~np.isfinite(a) if finite else np.isnan(a)) | ((a <= 0) if positive else False)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{name}[{i}]: {a[i]!r} must be finite and > 0")
        return a

    # --- state ---------------------------------------------------------------------------
    def reset(self, agents=None) -> None:
        """Returns all agents (or a ``bool[N]`` mask of them) to standing, unsmoothed.

        Pair it with a crowd reset of the same characters (``Crowd.commands(reset=...)``).
        """
        n = self.num_agents
        mask = np.ones(n, bool) if agents is None else V.check_array("agents", agents, (n,), "bool")
        if agents is None:
            self.state = np.zeros(n, np.int8)
            self.smoothed = np.zeros(n)
            self.since_change = np.full(n, np.inf)
            self.slot = np.full(n, -1)
            self.old_slot = np.full(n, -1)
            self.old_state = np.zeros(n, np.int8)
            self.busy_until = np.zeros((n, self.slots))
            self.starts = np.zeros(n, np.int64)
            self.time = 0.0
            self._fresh = np.ones(n, bool)
            self._history = np.zeros((2, n))
            return
        self.state[mask] = IDLE
        self.smoothed[mask] = 0.0
        self.since_change[mask] = np.inf
        self.slot[mask] = -1
        self.old_slot[mask] = -1
        self.old_state[mask] = IDLE
        self.busy_until[mask] = 0.0
        self._fresh[mask] = True

    @property
    def root_speeds(self) -> dict[str, np.ndarray]:
        """Each locomotion clip's root speed at every agent's size, m/s (``float[N]``)."""
        return {role: self.clip_speed[i] * self.scale for role, i in self.clip_ids.items()}

    # --- one frame -------------------------------------------------------------------------
    def update(self, speeds, dt: float, frame=None):
        """Advances the controller by one frame.

        Args:
          speeds: ``float[N]`` the agents' speeds this frame, m/s (>= 0, finite).
          dt: seconds since the previous update (> 0).
          frame: the :class:`crowdsync.Frame` the crowd returned for the previous frame
            (optional but recommended: it gives the blend weights for the rate, the slots'
            status, and the joins that let an old clip be stopped at the right time).

        Returns:
          ``(commands, rate)``: the :class:`crowdsync.Commands` for this frame's
          :meth:`Crowd.step` and ``float32[N]`` playback rates for it.

        Raises:
          ValueError, TypeError: bad speeds or ``dt``.
        """
        n, A = self.num_agents, self.slots
        if np.shape(speeds) != (n,):
            raise ValueError(f"speeds: shape {np.shape(speeds)} must be ({n},)")
        v = V.check_array("speeds", speeds, (n,), "float").astype(np.float64)
        if (v < 0).any():
            i = int(np.argmax(v < 0))
            raise ValueError(f"speeds[{i}]: {v[i]!r} must be >= 0")
        dt = V.check_float("dt", dt, positive=True)
        rows = np.arange(n)
        alpha = 1.0 if self.smoothing == 0 else 1.0 - math.exp(-dt / self.smoothing)
        self._history[:, self._fresh] = v[self._fresh]
        raw = v
        if self.despike:
            v = np.median(np.stack([self._history[0], self._history[1], raw]), axis=0)
        self._history = np.stack([self._history[1], raw])
        self.smoothed = np.where(self._fresh, v, self.smoothed + alpha * (v - self.smoothed))
        self._fresh[:] = False
        self.time += dt
        self.since_change += dt
        start = np.zeros((n, A), bool)
        stop = np.zeros((n, A), bool)
        clip = np.zeros((n, A), np.int64)

        status = None
        if frame is not None:
            status = np.asarray(frame.status)
            if status.shape != (n, A):
                raise ValueError(f"frame: status shape {status.shape} must be ({n}, {A})")
            cur = np.maximum(self.slot, 0)
            # A switch resolves once the new clip is no longer pending.
            waiting = self.old_slot >= 0
            joined = waiting & (self.slot >= 0) & (status[rows, cur] != E.PENDING) & (status[rows, cur] != E.FREE)
            stop[rows[joined], self.old_slot[joined]] = True
            self.old_slot[joined] = -1
            # A start that was dropped: back to the old clip if it still plays, else stand.
            lost = (self.slot >= 0) & (status[rows, cur] == E.FREE)
            back = lost & (self.old_slot >= 0)
            self.slot[lost] = np.where(back[lost], self.old_slot[lost], -1)
            self.state[lost] = np.where(back[lost], self.old_state[lost], IDLE)
            self.old_slot[lost] = -1
            free = status == E.FREE
        else:
            free = self.busy_until <= self.time
        loco = np.zeros(A, bool)
        loco[list(self.locomotion_slots)] = True
        free = free & loco[None, :]
        free[rows[self.slot >= 0], self.slot[self.slot >= 0]] = False
        free[rows[self.old_slot >= 0], self.old_slot[self.old_slot >= 0]] = False

        # Hysteresis on the smoothed speed.
        t1, t2 = self.thresholds
        h = self.hysteresis
        s = self.smoothed
        up = np.where(s > t2 + h, RUN, np.where(s > t1 + h, WALK, IDLE))
        down = np.where(s < t1 - h, IDLE, np.where(s < t2 - h, WALK, RUN))
        target = np.where(up > self.state, up, np.where(down < self.state, down, self.state)).astype(np.int8)
        if "run" not in self.clip_ids:
            target = np.minimum(target, WALK).astype(np.int8)
        new_clip = self._state_clip[target]
        missing = (self.slot < 0) & (new_clip >= 0)      # an idle clip to start, or a lost one
        want = (((target != self.state) | missing) & (self.since_change >= self.min_dwell)
                & (self.old_slot < 0))
        needs_slot = new_clip >= 0
        has_free = free.any(axis=1)
        first_free = np.argmax(free, axis=1)
        change = want & (~needs_slot | has_free)
        # Stop the current clip: at once without a frame or when going to stand, else when
        # the new clip has joined.
        defer = change & needs_slot & (self.slot >= 0) & (frame is not None)
        now = change & (self.slot >= 0) & ~defer
        stop[rows[now], self.slot[now]] = True
        go = change & needs_slot
        start[rows[go], first_free[go]] = True
        clip[rows[go], first_free[go]] = new_clip[go]
        self.old_slot[defer] = self.slot[defer]
        self.old_state[defer] = self.state[defer]
        self.slot[change] = np.where(needs_slot[change], first_free[change], -1)
        self.state[change] = target[change]
        self.since_change[change] = 0.0
        self.starts += start.sum(axis=1)
        self.busy_until[start] = np.inf
        self.busy_until[stop] = self.time + self.fade_out + 1.0

        # Rate: the agent's smoothed speed over the blended clip speed.
        if frame is not None:
            ids = np.asarray(frame.clip)
            w = np.where(ids >= 0, np.asarray(frame.weight, np.float64), 0.0)
            speed = (w * self.clip_speed[np.clip(ids, 0, self.clip_speed.size - 1)]).sum(axis=1) * self.scale
        else:
            cid = self._state_clip[self.state]
            speed = np.where(cid >= 0, self.clip_speed[np.maximum(cid, 0)], 0.0) * self.scale
        lo, hi = self.rate_range
        moving = speed > 1e-3 * self.scale
        rate = np.where(moving, s / np.where(moving, speed, 1.0), 1.0)
        rate = np.clip(rate, lo, hi).astype(np.float32)
        cmds = self._builder.commands(start=start, clip=clip, priority=self.priority,
                                      fade_in=self.fade_in, fade_out=self.fade_out,
                                      entry=self.entry, stop=stop)
        return cmds, rate
