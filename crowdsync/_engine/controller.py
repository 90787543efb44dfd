"""From agents' tracks to locomotion commands, playback rates and headings (a crowd simulator's driver).

A pedestrian simulator gives each agent a position (or a velocity) every frame; the
animation needs to know which gaits to play and blend, at which playback rate, so that
the feet carry the character exactly as fast as the agent moves, and which way the
character faces. :class:`LocomotionController` does that for ``N`` agents at once (NumPy
on the host: it runs once per frame and costs microseconds per agent).

Coordinate frames. crowdsync's world is Y up; the ground is the (x, z) plane; a character
with heading 0 faces +Z and its left is +X (the built-in skeleton's frame); a heading
``θ`` turns it about +Y, so it faces ``(sin θ, cos θ)`` in (x, z). Positions and
velocities given to the controller are ``(x, z)`` ground coordinates in metres. A
simulator's ground plane is usually (x, y) with z up: :func:`crowdsync.tracks.from_simulator`
maps it with ``(x, y) → (x, z = -y)``, a proper rotation (the x axis stays, the
simulator's up becomes +Y): a right foot stays a right foot. Mapping ``y → z`` instead
would mirror every character.

Stages of one :meth:`LocomotionController.update`:

1. **Track.** Velocities are given, or differences of successive positions (an agent's
   first position gives no velocity: it is placed and starts on its next frame). The
   speed is the velocity's norm unless speeds are given.
2. **Smoothing.** Simulator speeds jitter from frame to frame (first-order models have
   no inertia: |Δspeed| up to 2.4 m/s per 1/30 s frame). Each agent's speed first goes
   through a median of its last three readings (``despike``: a one-frame spike is dropped
   entirely, a step passes one frame late), then is smoothed exponentially with time
   constant ``smoothing`` (default 0.25 s): ``s += (1 - exp(-dt / smoothing)) (v - s)``.
   The velocity vector is smoothed the same way (without the median).
3. **Heading.** The character faces its direction of travel (the smoothed velocity's),
   or the given headings; the direction is held while the agent is slower than
   ``hold_speed`` (default 0.3 m/s: simulators' orientations flip at low speeds). The
   heading turns toward it at most ``max_turn_rate`` rad/s (default 4) while moving and
   ``turn_in_place_rate`` (default 2) below ``hold_speed``; a character that would stand
   while more than ``step_turn`` radians (default 0.6) off its direction steps in place
   with the slowest gait to turn.
4. **Gait.** The locomotion states are: standing, each gait of ``gaits`` alone (ordered
   by speed), and (``blend=True``) each pair of neighbouring gaits blended half and half
   (two slots at the same priority, synchronized by the engine). A blend's root speed is
   the stride-weighted mean ``(V_a T_a + V_b T_b) / (T_a + T_b)`` (clip speeds ``V``,
   cycle durations ``T``: the synchronized cycle lasts ``(T_a + T_b) / 2``). Thresholds
   between consecutive states sit at the geometric mean of their speeds (standing ↔
   the slowest gait at 0.8 of its speed); an agent leaves a state only ``hysteresis``
   (a fraction, default 0.05) past a threshold, and changes state at most once per
   ``min_dwell`` seconds (default 1 s) unless the rate cannot stretch the current state's
   speed to the agent's (the rate is the last resort). The state is chosen for the speed
   expected ``anticipate`` seconds ahead (default ``fade_in``: when the new clips have
   their weight), from the smoothed speed's trend (its change, smoothed the same way). A change may jump several states
   when the slots allow it (a stand to walk start is one change).
5. **Commands.** Entering a state starts its clips that are not playing, in free slots
   (fade-in/out ``fade_in``/``fade_out``, default 0.15 s), and stops the others. When the previous frame
   is passed to :meth:`update`, the old clips are stopped only once the new ones have
   joined (a synchronized start can wait for a compatible step; stopping at once would let
   the stand fill the gap), and a dropped start is noticed and retried. Standing is the
   library's neutral clip when ``idle`` is the neutral (nothing to start), else the
   ``idle`` clip is started like the others.
6. **Rate.** The rate is ``s / V_blend`` with ``V_blend = (Σ w)(Σ w_i V_i T_i) / (Σ w_i
   T_i)`` over the clips playing (blend weights ``w_i`` extrapolated from the last two
   frames when given (fades are linear ramps),
   else equal weights over the current state's clips), clamped to ``rate_range``
   (default [0.5, 2]); 1 while nothing moving plays. With the built-in ladder (0.35,
   0.7, 1.3, 2.0, 3.0 and 4.5 m/s) a settled speed from 0.28 to 5.6 m/s is played at a
   rate inside ``rate_band`` (default [0.8, 1.25]); the rate leaves the band only while
   fades catch up with a fast change of speed.

Resets and a living population. ``update(..., reset=mask)`` (or
:meth:`LocomotionController.reset`) returns the agents to standing, forgets their tracks,
and puts the crowd reset of the same characters into the returned commands: an agent
that leaves and a new one that takes its column is one reset. ``update(..., spawn=,
despawn=)`` does the same for agents entering and leaving the crowd's living population
(``N`` is then the capacity): the controller forgets their tracks and the returned
commands spawn / despawn the crowd's characters, so one call keeps both in step. A dead
agent's rows of ``positions``, ``velocities``, ``speeds`` and ``headings`` are ignored
(NaN is fine there); it gets no command and rate 1.
"""

from __future__ import annotations

import math

import numpy as np

from . import population as P
from . import validate as V
from .clips import ClipLibrary
from .codes import SlotStatus
from .crowd import Crowd

IDLE = 0
"""The standing state of :attr:`LocomotionController.state` (other states: :attr:`state_names`)."""

LADDER: tuple[str, ...] = ("shuffle", "slow_walk", "walk", "jog", "run", "sprint")
"""The built-in gaits, slowest first: the default ``gaits`` are those of them in the library."""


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


def blend_speed(weight, speed, cycle):
    """Root speed of synchronized blends: ``(Σ w)(Σ w V T) / (Σ w T)`` over the last axis.

    Synchronized clips share step durations voted by their weights, so the blended cycle
    lasts ``Σ w T / Σ w`` and each clip covers its own stride ``V T`` in it.

    Args:
      weight: ``float[..., A]`` blend weights (0 where nothing plays).
      speed: ``float[..., A]`` the clips' root speeds at their own clock.
      cycle: ``float[..., A]`` the clips' cycle durations (s, > 0 where weighted).

    Returns:
      ``float[...]``.
    """
    w = np.asarray(weight, np.float64)
    wt = w * np.asarray(cycle, np.float64)
    den = wt.sum(-1)
    num = (wt * np.asarray(speed, np.float64)).sum(-1)
    return np.where(den > 0, w.sum(-1) * num / np.where(den > 0, den, 1.0), 0.0)


def _wrap(a):
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


class LocomotionController:
    """Turns ``N`` agents' tracks into gait commands, playback rates and headings.

    Args:
      library: the crowd's :class:`crowdsync.ClipLibrary` (clips with poses).
      num_agents: ``N``.
      gaits: names of the cyclic locomotion clips, any order (sorted by their root
        speed). Default: those of :data:`LADDER` in the library, with ``walk`` and ``run``
        standing for ``"walk"`` and ``"run"`` (``run=None``: nothing faster than walk).
      walk, run, idle: clip names (``idle`` may be the library's neutral clip: then
        standing starts nothing).
      blend: also hold half-and-half blends of neighbouring gaits (default True).
      thresholds: speeds (m/s) between consecutive states (``len(state_names) - 1`` of
        them, floats or ``float[N]``); default from the clips' speeds (module docstring).
      hysteresis: fraction of a threshold an agent must pass before the state changes
        (in [0, 0.5), default 0.05).
      smoothing: time constant of the exponential speed smoothing in seconds (>= 0; 0
        is none; default 0.25).
      despike: take the median of each agent's last three speeds before smoothing
        (default True).
      min_dwell: shortest time between two state changes of an agent, seconds (>= 0,
        default 1), unless the rate cannot match the agent's speed in the current state.
      hold_speed: below it (m/s) the travel direction is held (default 0.3).
      max_turn_rate, turn_in_place_rate: heading rate limits in rad/s, moving and below
        ``hold_speed`` (> 0, defaults 4 and 2).
      step_turn: heading error (rad) above which a standing character steps in place
        with the slowest gait to turn (default 0.6; ``inf``: never).
      anticipate: the state is chosen for the speed expected this many seconds ahead
        (the smoothed speed's trend; default ``fade_in``, when a new clip has its weight).
      fade_in, fade_out: the locomotion clips' fades in seconds (default 0.15).
      priority: their priority (default 1).
      entry: ``"same"`` (default: enter the cycle at the element matching the current
        support), ``"best"`` or ``"first"`` (the paper's).
      scale: the characters' leg lengths in metres (float or ``float[N]``; default the
        walk clip's own, i.e. the captured size).
      slots: the crowd's action slots ``A`` (default 4, as :class:`crowdsync.Crowd`).
      locomotion_slots: the slots the controller may use (default all but the last, left
        for the user's one-shots; at least two, for crossfades).
      rate_band: ``(lowest, highest)`` rates the gait choice keeps to (default (0.8,
        1.25)): a state whose speed needs a rate outside changes without waiting
        ``min_dwell``.
      rate_range: ``(lowest, highest)`` playback rate, the hard clamp (default (0.5, 2)):
        only transitions (fades lag a fast change of speed) and speeds beyond the gaits
        use the rates between the band and the range.
      alive: the agents alive at first, as the crowd's ``Crowd.init(alive=)``: True
        (default), False, agent ids or a ``bool[N]`` mask.

    Attributes:
      state: ``int8[N]`` each agent's state, an index into :attr:`state_names`.
      heading: ``float64[N]`` the heading each character faces (radians, module docstring).
      smoothed: ``float64[N]`` smoothed speeds; ``velocity``: ``float64[N, 2]`` smoothed
        ground velocities (x, z).
      starts: ``int64[N]`` clips started so far per agent.
      alive: ``bool[N]`` the agents alive (``update(spawn=, despawn=)`` changes it).

    Raises:
      ValueError, TypeError: naming the argument and the value.
    """

    def __init__(self, library: ClipLibrary, num_agents: int, *, gaits=None, walk: str = "walk",
                 run: str | None = "run", idle: str = "idle", blend: bool = True, thresholds=None,
                 hysteresis: float = 0.05, smoothing: float = 0.25, despike: bool = True,
                 min_dwell: float = 1.0, hold_speed: float = 0.3, max_turn_rate: float = 4.0,
                 turn_in_place_rate: float = 2.0, step_turn: float = 0.6,
                 anticipate: float | None = None,
                 fade_in: float = 0.15, fade_out: float = 0.15, priority: float = 1.0,
                 entry: str = "same", scale=None, slots: int = 4, locomotion_slots=None,
                 rate_band=(0.8, 1.25), rate_range=(0.5, 2.0), alive=True):
        if not isinstance(library, ClipLibrary):
            raise TypeError(f"library: expected a crowdsync.ClipLibrary, got {type(library).__name__}")
        n = V.check_int("num_agents", num_agents, minimum=1)
        self.library = library
        self.num_agents = n

        def clip_id(role, name):
            if not isinstance(name, str):
                raise TypeError(f"{role}: expected a clip name, got {name!r}")
            try:
                return library.index(name)
            except ValueError:
                raise ValueError(f"{role}: unknown clip name {name!r} (known: {', '.join(library.names)})") from None

        walk_id = clip_id("walk", walk)
        idle_id = clip_id("idle", idle)
        if gaits is None:
            roles = {"walk": walk, "run": run}
            ladder = LADDER if run is not None else LADDER[:LADDER.index("walk") + 1]
            gaits = [roles.get(g, g) for g in ladder]
            gaits = [g for g in gaits if g in library.names or g in (walk, run)]
            role = {g: r for r, g in roles.items() if g is not None}
        else:
            if isinstance(gaits, str):
                raise TypeError(f"gaits: expected a sequence of clip names, got {gaits!r}")
            gaits = list(gaits)
            if not gaits:
                raise ValueError("gaits: expected at least one clip name")
            role = {}
        ids = [clip_id(role.get(g, f"gaits[{i}]"), g) for i, g in enumerate(gaits)]
        if len(set(ids)) != len(ids):
            raise ValueError(f"gaits: {gaits!r} names a clip twice")
        for g, i in zip(gaits, ids):
            if not library.clips[i].cyclic:
                raise ValueError(f"{role.get(g, 'gaits')}: clip {g!r} must be cyclic (a loop)")
        if not isinstance(blend, (bool, np.bool_)):
            raise TypeError(f"blend: expected a bool, got {blend!r}")
        self.blend = bool(blend)
        self.idle_is_neutral = idle_id == library.neutral
        self.hysteresis = V.check_float("hysteresis", hysteresis, nonnegative=True)
        if self.hysteresis >= 0.5:
            raise ValueError(f"hysteresis: {hysteresis!r} must be below 0.5 (a fraction of a threshold)")
        self.smoothing = V.check_float("smoothing", smoothing, nonnegative=True)
        if not isinstance(despike, (bool, np.bool_)):
            raise TypeError(f"despike: expected a bool, got {despike!r}")
        self.despike = bool(despike)
        self.min_dwell = V.check_float("min_dwell", min_dwell, nonnegative=True)
        self.hold_speed = V.check_float("hold_speed", hold_speed, nonnegative=True)
        self.max_turn_rate = V.check_float("max_turn_rate", max_turn_rate, positive=True)
        self.turn_in_place_rate = V.check_float("turn_in_place_rate", turn_in_place_rate, positive=True)
        self.step_turn = V.check_float("step_turn", step_turn, positive=True, finite=False)
        self.fade_in = V.check_float("fade_in", fade_in, nonnegative=True)
        self.fade_out = V.check_float("fade_out", fade_out, nonnegative=True)
        self.anticipate = (self.fade_in if anticipate is None
                           else V.check_float("anticipate", anticipate, nonnegative=True))
        self.priority = V.check_float("priority", priority)
        V.check_entry(entry)
        self.entry = entry
        for name, value in (("rate_band", rate_band), ("rate_range", rate_range)):
            try:
                lo, hi = (float(x) for x in value)
            except (TypeError, ValueError):
                raise TypeError(f"{name}: expected (lowest, highest), got {value!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise ValueError(f"{name}: {value!r} must be finite with 0 < lowest <= highest")
            setattr(self, name, (lo, hi))
        if not (self.rate_range[0] <= self.rate_band[0] and self.rate_band[1] <= self.rate_range[1]):
            raise ValueError(f"rate_band: {rate_band!r} must lie inside rate_range {rate_range!r}")
        self.slots = V.check_int("slots", slots, minimum=2)
        if locomotion_slots is None:
            locomotion_slots = tuple(range(max(self.slots - 1, 2)))
        loco = tuple(int(V.check_int("locomotion_slots", s, minimum=0)) for s in locomotion_slots)
        if len(set(loco)) != len(loco) or len(loco) < 2 or max(loco) >= self.slots:
            raise ValueError(f"locomotion_slots: {locomotion_slots!r} must be at least two distinct "
                             f"slots in [0, {self.slots})")
        self.locomotion_slots = loco
        walk_norm = library.clips[walk_id].poses
        if scale is None:
            if walk_norm is None or not hasattr(walk_norm, "leg_length"):
                raise ValueError(f"scale: the walk clip {walk!r} has no poses; give the leg lengths")
            scale = walk_norm.leg_length
        self.scale = self._per_agent("scale", scale, positive=True)
        # Root speed (leg lengths per second) and cycle duration of every clip.
        self.clip_speed = np.zeros(library.capacity)
        self.clip_cycle = np.ones(library.capacity)
        for i, c in enumerate(library.clips):
            self.clip_cycle[i] = float(c.total) if c.total > 0 else 1.0
            try:
                self.clip_speed[i] = clip_root_speed(c)
            except ValueError:
                if i in ids:
                    raise
        for g, i in zip(gaits, ids):
            if not self.clip_speed[i] > 1e-3:
                raise ValueError(f"{role.get(g, 'gaits')}: clip {g!r} does not move its root; it cannot match a speed")
        order = np.argsort(self.clip_speed[ids], kind="stable")
        self.gaits = tuple(gaits[k] for k in order)
        gids = [ids[k] for k in order]
        self.clip_ids = {"idle": idle_id, **{g: i for g, i in zip(self.gaits, gids)}}
        # States: stand, then each gait and (blend) each neighbouring pair, by speed.
        sets, names = [[idle_id] if not self.idle_is_neutral else []], ["stand"]
        for k, (g, i) in enumerate(zip(self.gaits, gids)):
            if k > 0 and self.blend:
                sets.append([gids[k - 1], i])
                names.append(f"{self.gaits[k - 1]}+{g}")
            sets.append([i])
            names.append(g)
        self.state_names = tuple(names)
        self.state_clips = np.full((len(sets), 2), -1, np.int64)
        for s, c in enumerate(sets):
            self.state_clips[s, :len(c)] = c
        m = self.state_clips >= 0
        cid = np.maximum(self.state_clips, 0)
        share = m / np.maximum(m.sum(axis=1, keepdims=True), 1)
        self.state_speed_ll = blend_speed(share, self.clip_speed[cid], self.clip_cycle[cid])
        u = self.state_speeds
        ns = len(names)
        if thresholds is None:
            t = np.empty((n, ns - 1))
            t[:, 0] = 0.8 * u[:, 1]
            t[:, 1:] = np.sqrt(u[:, 1:-1] * u[:, 2:])
        else:
            if np.ndim(thresholds) == 0 or len(thresholds) != ns - 1:
                raise ValueError(f"thresholds: expected {ns - 1} speeds (between the states "
                                 f"{', '.join(names)}), got {thresholds!r}")
            t = np.stack([self._per_agent(f"thresholds[{k}]", x, positive=True)
                          for k, x in enumerate(thresholds)], axis=1)
        h = self.hysteresis
        bad = t[:, :-1] * (1 + h) >= t[:, 1:] * (1 - h)
        if bad.any():
            i, k = (int(x) for x in np.argwhere(bad)[0])
            raise ValueError(f"thresholds: {names[k]}↔{names[k + 1]} {t[i, k]:.3f} and {names[k + 1]}↔"
                             f"{names[k + 2]} {t[i, k + 1]:.3f} m/s must increase by more than the "
                             f"hysteresis ({h})")
        self.thresholds = t
        self._builder = Crowd(library, n, slots=self.slots)
        self.alive = P.alive_mask(alive, n)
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

    @property
    def state_speeds(self) -> np.ndarray:
        """``float64[N, S]`` each state's root speed at rate 1 and each agent's size, m/s."""
        return self.state_speed_ll[None, :] * self.scale[:, None]

    @property
    def root_speeds(self) -> dict[str, np.ndarray]:
        """Each gait's (and the idle clip's) root speed at every agent's size, m/s (``float[N]``)."""
        return {name: self.clip_speed[i] * self.scale for name, i in self.clip_ids.items()}

    # --- state ---------------------------------------------------------------------------
    def reset(self, agents=None):
        """Returns all agents (or a ``bool[N]`` mask of them) to standing, forgetting their tracks.

        Returns:
          the :class:`crowdsync.Commands` that reset the same characters in the crowd
          (give them to :meth:`Crowd.step`; :meth:`update` with ``reset=`` does both).
        """
        n = self.num_agents
        mask = np.ones(n, bool) if agents is None else V.check_array("agents", agents, (n,), "bool").copy()
        if agents is None:
            self.state = np.zeros(n, np.int8)
            self.old_state = np.zeros(n, np.int8)
            self.smoothed = np.zeros(n)
            self.trend = np.zeros(n)
            self.velocity = np.zeros((n, 2))
            self.heading = np.zeros(n)
            self.since_change = np.full(n, np.inf)
            self.slot_clip = np.full((n, self.slots), -1, np.int64)
            self.stopping = np.zeros((n, self.slots), bool)
            self.busy_until = np.zeros((n, self.slots))
            self.starts = np.zeros(n, np.int64)
            self.time = 0.0
            self._fresh = np.ones(n, bool)
            self._history = np.zeros((2, n))
            self._position = np.zeros((n, 2))
            self._placed = np.zeros(n, bool)
            self._facing = np.zeros(n, bool)
            self._last_clip = np.full((n, self.slots), -1)
            self._last_weight = np.zeros((n, self.slots))
        else:
            self.state[mask] = IDLE
            self.old_state[mask] = IDLE
            self.smoothed[mask] = 0.0
            self.trend[mask] = 0.0
            self.velocity[mask] = 0.0
            self.heading[mask] = 0.0
            self.since_change[mask] = np.inf
            self.slot_clip[mask] = -1
            self.stopping[mask] = False
            self.busy_until[mask] = 0.0
            self._fresh[mask] = True
            self._placed[mask] = False
            self._facing[mask] = False
            self._last_clip[mask] = -1
            self._last_weight[mask] = 0.0
        return self._builder.commands(reset=mask)

    # --- one frame -------------------------------------------------------------------------
    def _track(self, speeds, positions, velocities, dt):
        """Stage 1: this frame's velocities, speeds and which agents have them."""
        n = self.num_agents
        known = np.ones(n, bool)
        vel = None
        if velocities is not None:
            vel = V.check_array("velocities", velocities, (n, 2), "float").astype(np.float64)
        elif positions is not None:
            pos = V.check_array("positions", positions, (n, 2), "float").astype(np.float64)
            vel = np.where(self._placed[:, None], (pos - self._position) / dt, 0.0)
            known = self._placed.copy()
            self._position = pos.copy()
            self._placed[:] = True
        if speeds is not None:
            if np.shape(speeds) != (n,):
                raise ValueError(f"speeds: shape {np.shape(speeds)} must be ({n},)")
            v = V.check_array("speeds", speeds, (n,), "float").astype(np.float64)
            if (v < 0).any():
                i = int(np.argmax(v < 0))
                raise ValueError(f"speeds[{i}]: {v[i]!r} must be >= 0")
            known[:] = True
        elif vel is not None:
            v = np.linalg.norm(vel, axis=1)
        else:
            raise ValueError("speeds: give speeds, velocities or positions")
        if vel is None:
            vel = np.zeros((n, 2))
        return v, vel, known

    def _smooth(self, v, vel, known, dt):
        """Stage 2: despiked, exponentially smoothed speeds and velocities."""
        alpha = 1.0 if self.smoothing == 0 else 1.0 - math.exp(-dt / self.smoothing)
        fresh = self._fresh & known
        self._history[:, fresh] = v[fresh]
        raw = v
        if self.despike:
            v = np.median(np.stack([self._history[0], self._history[1], raw]), axis=0)
        self._history = np.where(known, np.stack([self._history[1], raw]), self._history)
        s = np.where(fresh, v, self.smoothed + alpha * (v - self.smoothed))
        trend = np.where(known & ~fresh, (s - self.smoothed) / dt, 0.0)
        self.trend = np.where(known & ~fresh, self.trend + alpha * (trend - self.trend), 0.0)
        self.smoothed = np.where(known, s, self.smoothed)
        vs = np.where(fresh[:, None], vel, self.velocity + alpha * (vel - self.velocity))
        self.velocity = np.where(known[:, None], vs, self.velocity)
        self._fresh &= ~known

    def _turn(self, headings, dt):
        """Stage 3: the heading, turned toward the travel direction; True where far off it."""
        n = self.num_agents
        if headings is not None:
            target = V.check_array("headings", headings, (n,), "float").astype(np.float64)
            have = np.ones(n, bool)
        else:
            target = np.arctan2(self.velocity[:, 0], self.velocity[:, 1])
            have = np.linalg.norm(self.velocity, axis=1) >= max(self.hold_speed, 1e-9)
        snap = have & ~self._facing
        self.heading[snap] = _wrap(target[snap])
        self._facing |= have
        err = np.where(have, _wrap(target - self.heading), 0.0)
        limit = np.where(self.smoothed >= self.hold_speed, self.max_turn_rate, self.turn_in_place_rate) * dt
        self.heading = _wrap(self.heading + np.clip(err, -limit, limit))
        return np.abs(err) > self.step_turn

    def update(self, speeds=None, dt: float | None = None, frame=None, *, positions=None,
               velocities=None, headings=None, reset=None, spawn=None, despawn=None):
        """Advances the controller by one frame.

        Args:
          speeds: ``float[N]`` the agents' speeds this frame, m/s (>= 0, finite); optional
            when ``positions`` or ``velocities`` are given (their norm).
          dt: seconds since the previous update (> 0).
          frame: the :class:`crowdsync.Frame` the crowd returned for the previous frame
            (optional but recommended: it gives the blend weights for the rate, the slots'
            status, and the joins that let an old clip be stopped at the right time).
          positions: ``float[N, 2]`` ground positions (x, z) in metres (see the module
            docstring for the frame; :func:`crowdsync.tracks.from_simulator` maps a simulator's).
          velocities: ``float[N, 2]`` ground velocities (x, z), m/s (instead of positions).
          headings: ``float[N]`` headings to face (radians, 0 faces +Z), instead of the
            direction of travel; the turn-rate limits still apply.
          reset: ``bool[N]`` agents to reset first (new agents in recycled columns): their
            controller state and tracks are forgotten and the returned commands reset the
            crowd's characters too.
          spawn, despawn: agents entering / leaving the living population at this frame
            (agent ids or ``bool[N]`` masks, as ``Crowd.commands``): forgotten like a
            reset, and the returned commands spawn / despawn the crowd's characters. A
            spawned agent's first position places it (it starts moving on its next frame).

        Returns:
          ``(commands, rate)``: the :class:`crowdsync.Commands` for this frame's
          :meth:`Crowd.step` and ``float32[N]`` playback rates for it. The heading to
          place the characters with is :attr:`heading`.

        Raises:
          ValueError, TypeError: bad speeds, positions, velocities, headings, reset or ``dt``.
        """
        n, A = self.num_agents, self.slots
        if dt is None:
            raise TypeError("dt: expected a real number, got None")
        dt = V.check_float("dt", dt, positive=True)
        if reset is not None:
            reset = V.check_array("reset", reset, (n,), "bool").copy()
            if reset.any():
                self.reset(reset)
        else:
            reset = np.zeros(n, bool)
        spawn = np.zeros(n, bool) if spawn is None else P.agent_mask("spawn", spawn, n)
        despawn = np.zeros(n, bool) if despawn is None else P.agent_mask("despawn", despawn, n)
        if (spawn & despawn).any():
            i = int(np.argmax(spawn & despawn))
            raise ValueError(f"despawn[{i}]: agent {i} is also spawned in this frame")
        if (spawn | despawn).any():
            self.reset(spawn | despawn)
            self.alive = (self.alive | spawn) & ~despawn
        dead = ~self.alive
        if dead.any():  # a dead agent's rows are ignored (NaN is fine there)
            clean = lambda x: None if x is None else np.where(  # noqa: E731
                dead.reshape((n,) + (1,) * (np.ndim(x) - 1)), 0, x) if np.shape(x)[:1] == (n,) else x
            speeds, positions, velocities, headings = (clean(x) for x in (speeds, positions, velocities, headings))
        v, vel, known = self._track(speeds, positions, velocities, dt)
        known &= self.alive
        self._placed &= self.alive
        self._smooth(v, vel, known, dt)
        off_course = self._turn(headings, dt)
        self.time += dt
        self.since_change += dt
        rows = np.arange(n)
        start = np.zeros((n, A), bool)
        stop = np.zeros((n, A), bool)
        clip = np.zeros((n, A), np.int64)
        book = self.slot_clip

        # Stage 5a: the slots' fate since the last frame.
        if frame is not None:
            status = np.asarray(frame.status)
            if status.shape != (n, A):
                raise ValueError(f"frame: status shape {status.shape} must be ({n}, {A})")
            status = np.where(reset[:, None], SlotStatus.FREE, status)
            gone = (book >= 0) & (status == SlotStatus.FREE)
            pending = (book >= 0) & (status == SlotStatus.PENDING)
            free_now = status == SlotStatus.FREE
        else:
            gone = (book >= 0) & self.stopping & (self.busy_until <= self.time)
            pending = np.zeros((n, A), bool)
            free_now = self.busy_until <= self.time
        lost = (gone & ~self.stopping).any(axis=1)
        book[gone] = -1
        self.stopping[gone] = False
        held = (book >= 0) & ~self.stopping
        in_set = lambda st: (book[:, :, None] == self.state_clips[st][:, None, :]).any(-1) & (book >= 0)  # noqa: E731
        # A start that was dropped while old clips wait: back to the old state.
        waiting = held & ~in_set(self.state)
        back = lost & waiting.any(axis=1)
        self.state[back] = self.old_state[back]
        # 5b: deferred stops, once the current state's clips have all joined.
        cur = in_set(self.state)
        extra = held & ~cur
        missing = ((self.state_clips[self.state] >= 0)
                   & ~(self.state_clips[self.state][:, :, None] == np.where(held, book, -2)[:, None, :]).any(-1))
        ready = ~(cur & pending).any(axis=1) & ~missing.any(axis=1)
        now = extra & ready[:, None]
        stop |= now
        self.stopping |= now
        held &= ~now
        unresolved = (held & ~cur).any(axis=1)

        # Stage 4: the state the speed asks for (hysteresis, turning in place).
        h = self.hysteresis
        # The speed expected once a change's fades are over (the trend of the smoothed speed).
        s = np.maximum(self.smoothed + self.anticipate * self.trend, 0.0)[:, None]
        up = (s > self.thresholds * (1 + h)).sum(axis=1)
        down = (s > self.thresholds * (1 - h)).sum(axis=1)
        st = self.state.astype(np.int64)
        target = np.where(up > st, up, np.where(down < st, down, st))
        target = np.where((target == IDLE) & off_course & np.isfinite(self.step_turn), 1, target)
        # The rate is the last resort: a state whose speed the rate cannot stretch to the
        # agent's (or a stand while the slowest gait would be too slow) changes at once.
        lo, hi = self.rate_band
        u = self.state_speeds[rows, st]
        sv = self.smoothed
        urgent = np.where(st > IDLE, (sv < lo * u) | (sv > hi * u), sv > self.state_speeds[:, min(1, len(self.state_names) - 1)])
        want = (((target != st) | missing.any(axis=1)) & ((self.since_change >= self.min_dwell) | urgent)
                & ~unresolved)
        # The nearest feasible state on the way to the target (enough free slots).
        loco = np.zeros(A, bool)
        loco[list(self.locomotion_slots)] = True
        free = free_now & loco[None, :] & (book < 0)
        n_free = free.sum(axis=1)
        ns = len(self.state_names)
        cand = np.arange(ns)
        hv = np.where(held, book, -2)
        need = ((self.state_clips[None, :, :, None] == hv[:, None, None, :]).any(-1)
                | (self.state_clips[None, :, :] < 0))
        need = (~need).sum(-1)                                            # [N, S] starts needed
        lo_c, hi_c = np.minimum(st, target), np.maximum(st, target)
        ok = (need <= n_free[:, None]) & (cand >= lo_c[:, None]) & (cand <= hi_c[:, None])
        dist = np.where(ok, np.abs(cand[None, :] - target[:, None]), ns + 1)
        choice = np.argmin(dist, axis=1)
        go = want & (dist[rows, choice] <= ns) & ((choice != st) | (need[rows, choice] > 0)) & self.alive
        # 5c: start the chosen state's missing clips, stop (or defer) the others.
        for r in np.flatnonzero(go):
            c = int(choice[r])
            slots_free = list(np.flatnonzero(free[r]))
            started = False
            for cid in self.state_clips[c]:
                if cid < 0 or (held[r] & (book[r] == cid)).any():
                    continue
                a = slots_free.pop(0)
                start[r, a] = True
                clip[r, a] = cid
                book[r, a] = cid
                self.stopping[r, a] = False
                started = True
            drop = held[r] & ~np.isin(book[r], self.state_clips[c][self.state_clips[c] >= 0])
            if not (started and frame is not None):
                stop[r] |= drop
                self.stopping[r] |= drop
            if c != st[r]:
                self.old_state[r] = st[r]
                self.state[r] = c
            self.since_change[r] = 0.0
        self.starts += start.sum(axis=1)
        self.busy_until[start] = np.inf
        self.busy_until[stop] = self.time + self.fade_out + 1.0

        # Stage 6: the rate, the agent's smoothed speed over the blended clips' speed.
        if frame is not None:
            ids = np.asarray(frame.clip)
            w = np.where((ids >= 0) & ~reset[:, None], np.asarray(frame.weight, np.float64), 0.0)
            # This frame's weights, extrapolated from the last two (fades are linear ramps).
            same = (ids == self._last_clip) & (ids >= 0)
            w_next = np.where(same, np.clip(2 * w - self._last_weight, 0.0, 1.0), w)
            self._last_clip, self._last_weight = ids.copy(), w
            w = w_next
            cid = np.clip(ids, 0, self.clip_speed.size - 1)
        else:
            cid = np.maximum(self.state_clips[self.state], 0)
            w = (self.state_clips[self.state] >= 0).astype(np.float64)
            w /= np.maximum(w.sum(axis=1, keepdims=True), 1.0)
        speed = blend_speed(w, self.clip_speed[cid], self.clip_cycle[cid]) * self.scale
        lo, hi = self.rate_range
        moving = speed > 1e-3 * self.scale
        rate = np.where(moving, self.smoothed / np.where(moving, speed, 1.0), 1.0)
        rate = np.where(self.alive, np.clip(rate, lo, hi), 1.0).astype(np.float32)
        stop &= self.alive[:, None]
        cmds = self._builder.commands(start=start, clip=clip, priority=self.priority,
                                      fade_in=self.fade_in, fade_out=self.fade_out,
                                      entry=self.entry, stop=stop, reset=reset & self.alive,
                                      spawn=spawn, despawn=despawn)
        return cmds, rate
