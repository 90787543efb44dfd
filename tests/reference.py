"""Plain-Python reference of one character's support-phase synchronization (test oracle).

This is an independent, scalar, event-driven float64 transcription of SPEC §3–§5 and §8:
one character, no JAX, no vectorization. It is the
oracle the JAX crowd engine is tested against, and the "straightforward per-character
Python implementation" baseline of the benchmarks.

It imports nothing from crowdsync but the phase algebra and :class:`Clip`. Element
indices are unbounded (the entry element ``e0``, then ``e0 + 1``, ...), and time is kept as
the current step's start ``T`` (character time) plus ``u``, the character time since it.

Places where the spec leaves room for more than one reading are marked ``# READING:``;
the tests check that the engine reads them the same way.

Public names:
  * :class:`RefCharacter`: ``step(commands, dt, rate=1.0) -> dict`` runs one frame.
  * :func:`ref_synchronize`: a whole schedule for one character, as ``synchronize`` does.
  * :class:`RefTimeline`: its result (``steps``, ``commands``, ``stops``, ``frames`` and
    :meth:`RefTimeline.arrays`).
  * :func:`hermite_segment`, :func:`layered_weights`: the scalar warp and blend weights.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from crowdsync._engine.algebra import COMBINE_TABLE, Phase
from crowdsync._engine.clips import Clip

DS, RS, LS, FL, ERR = (int(p) for p in Phase)

# Slot status codes.
FREE, PENDING, ACTIVE, STOPPING, LEAVING = range(5)
STATUS_NAMES = ("free", "pending", "active", "stopping", "leaving")

MAX_BOUNDARIES_PER_FRAME = 8

# READING: a step boundary is crossed when the character time left in the step is within
# this many seconds of the frame's remaining time, and the new step then starts at u = 0
# exactly. It makes a frame that lands on a boundary in exact arithmetic see the new
# step at u = 0 (float64 accumulation of u += dt would otherwise put it 1e-17 before or
# after). The engine in float32 cannot match ties of that kind anyway.
BOUNDARY_EPS = 1e-9

DROP_REASONS = ("slot busy", "max_start_delay", "stopped while pending", "reset")  # reason values


# ------------------------------------------------------------------------------------
# Scalar building blocks
# ------------------------------------------------------------------------------------


def combine2(a: int, b: int) -> int:
    """``a ⊕ b`` for two phase codes."""
    return int(COMBINE_TABLE[a, b])


def combine_many(phases) -> int:
    """The ⊕-reduction of an iterable of phase codes (``DS`` when empty)."""
    out = DS
    for p in phases:
        out = int(COMBINE_TABLE[out, p])
    return out


def layered_weights(priorities: Sequence[float], activations: Sequence[float]):
    """Layered blend weights (SPEC §5).

    From the highest priority level down, with ``rem = 1``: a level (equal priority) whose
    activations sum to ``s > 0`` takes ``rem * min(1, s)``, shared in proportion to the
    activations, and ``rem`` shrinks by that.

    Args:
      priorities: one float per action.
      activations: one float in ``[0, 1]`` per action.

    Returns:
      ``(weights, rem)``: a list of floats, one per action, and what is left (the
      neutral clip's weight).
    """
    n = len(priorities)
    w = [0.0] * n
    rem = 1.0
    for level in sorted(set(priorities), reverse=True):
        idx = [i for i in range(n) if priorities[i] == level]
        s = sum(activations[i] for i in idx)
        if s <= 0.0:
            continue
        take = rem * min(1.0, s)
        for i in idx:
            w[i] = take * activations[i] / s
        rem -= take
    return w, rem


def hermite_segment(x, t0, tau0, t1, tau1, prev=None, nxt=None, tension=0.0):
    """The cardinal Hermite warp (SPEC §6) on one segment ``[t0, t1]`` between two knots.

    Tangent at a knot with neighbours on both sides:
    ``m = (1 - κ) (τ_{k+1} - τ_{k-1}) / (T_{k+1} - T_{k-1})`` limited to
    ``[0, 3 min(δ_{k-1}, δ_k)]``; where a neighbour is missing, the one-sided secant.

    Args:
      x: where to evaluate; clamped to ``[t0, t1]``.
      t0, tau0, t1, tau1: the segment's knots.
      prev: ``(t, tau)`` of the knot before ``t0``, or None.
      nxt: ``(t, tau)`` of the knot after ``t1``, or None.
      tension: ``κ`` in ``[0, 1)``.

    Returns:
      The warped motion time, float.
    """
    h = t1 - t0
    if not h > 0.0:
        return tau0
    delta = (tau1 - tau0) / h
    # READING: the one-sided tangent at a knot missing a neighbour is the secant itself,
    # without the (1 - κ) factor ("a one-sided (secant) tangent").
    m0 = delta
    if prev is not None and t0 - prev[0] > 0.0:
        dm = (tau0 - prev[1]) / (t0 - prev[0])
        m0 = (1.0 - tension) * (tau1 - prev[1]) / (t1 - prev[0])
        m0 = min(max(m0, 0.0), 3.0 * min(dm, delta))
    m1 = delta
    if nxt is not None and nxt[0] - t1 > 0.0:
        dp = (nxt[1] - tau1) / (nxt[0] - t1)
        m1 = (1.0 - tension) * (nxt[1] - tau0) / (nxt[0] - t0)
        m1 = min(max(m1, 0.0), 3.0 * min(dp, delta))
    s = min(max((x - t0) / h, 0.0), 1.0)
    s2 = s * s
    s3 = s2 * s
    h00 = 2.0 * s3 - 3.0 * s2 + 1.0
    h10 = s3 - 2.0 * s2 + s
    h01 = -2.0 * s3 + 3.0 * s2
    h11 = s3 - s2
    return h00 * tau0 + h10 * h * m0 + h01 * tau1 + h11 * h * m1


def ref_optimum(T, Y, sweeps: int = 2000):
    """The exact minimum of the warp's acceleration integral over one row of knots.

    ``min ∫ τ''(t)² dt`` of the cubic Hermite through every knot ``(T[k], Y[k])`` (all
    valid, ``T`` increasing), over the interior tangents in the monotone box
    ``[0, 3 min(δ_{k-1}, δ_k)]``, the two ends keeping their secants: a convex tridiagonal
    quadratic, solved by projected Gauss-Seidel in float64 from the limited cardinal
    tangents. The oracle of ``refine_warp`` (tests and benchmarks/warp.py).

    Returns:
      ``(value, tangents)``: the minimum and the tangents ``float64[K]`` that reach it.
    """
    T, Y = np.asarray(T, np.float64), np.asarray(Y, np.float64)
    h = np.diff(T)
    d = np.diff(Y) / h
    up = 3 * np.minimum(d[:-1], d[1:])
    card = (Y[2:] - Y[:-2]) / (T[2:] - T[:-2])
    m = np.r_[d[0], np.clip(card, 0.0, up), d[-1]]
    for _ in range(sweeps):
        for k in range(1, len(T) - 1):
            # d/dm_k of 4(a² + ab + b²)/h over the two segments beside knot k, set to 0.
            c2 = 8 / h[k - 1] + 8 / h[k]
            c1 = 4 * (m[k - 1] - 3 * d[k - 1]) / h[k - 1] + 4 * (m[k + 1] - 3 * d[k]) / h[k]
            m[k] = np.clip(-c1 / c2, 0.0, up[k - 1])
    a, b = m[:-1] - d, m[1:] - d
    return float(np.sum(4 * (a * a + a * b + b * b) / h)), m


class _ClipInfo:
    """Extended indexing of one clip's sequence (SPEC §3), unbounded element indices."""

    def __init__(self, clip: Clip):
        self.name = clip.name
        self.phases = [int(p) for p in clip.phases]
        self.durations = [float(d) for d in clip.durations]
        self.n = len(self.phases)
        self.cyclic = bool(clip.cyclic)
        starts = [0.0]
        for d in self.durations:
            starts.append(starts[-1] + d)
        self.starts = starts
        self.total = starts[-1]

    def phase(self, e: int) -> int:
        if self.cyclic:
            return self.phases[e % self.n]
        return self.phases[min(e, self.n - 1)]

    def length(self, e: int) -> float:
        """Duration of element ``e`` (0 past the end of a non-cyclic clip)."""
        if self.cyclic:
            return self.durations[e % self.n]
        return self.durations[e] if e < self.n else 0.0

    def start(self, e: int) -> float:
        """Sequence time at which element ``e`` starts (modulo the cycle)."""
        if self.cyclic:
            return self.starts[e % self.n]
        return self.starts[min(e, self.n)]

    def past_end(self, e: int) -> bool:
        return (not self.cyclic) and e >= self.n

    def wrap(self, tau: float) -> float:
        """Sequence time reduced modulo the cycle (cyclic clips only)."""
        if not self.cyclic:
            return tau
        r = tau % self.total
        return 0.0 if r >= self.total else r


# ------------------------------------------------------------------------------------
# State
# ------------------------------------------------------------------------------------


@dataclasses.dataclass
class _Request:
    """A start request (pending, then the action it becomes)."""

    rid: int  # index into the command records
    slot: int
    clip: int
    priority: float
    fade_in: float
    fade_out: float
    entry: str
    frame: int  # effect frame (queue key)
    fails: int = 0  # failed tries so far


class _Slot:
    """One action slot: status, the action's parameters, activation ramp, knot state."""

    def __init__(self):
        self.clear()

    def clear(self):
        self.status = FREE
        self.req: _Request | None = None
        self.action = -1  # serial id of the joined action
        # Activation ramp in real time: clip(a0 + slope * (t - t0), 0, 1).
        self.t0 = 0.0
        self.a0 = 0.0
        self.slope = 0.0
        # Knot state of the current step (sequence time, unwrapped locally):
        # segment (seg_u0, seg_tau0) -> (D_c, seg_tau0 + seg_len).
        self.seg_u0 = 0.0
        self.seg_tau0 = 0.0
        self.seg_len = 0.0
        self.joined_mid = False  # joined during this step (no previous knot)
        self.has_prev = False
        self.prev_span_t = 0.0  # previous segment's span in character time
        self.prev_span_tau = 0.0  # and in motion time
        self.rem = 0.0  # motion of row 1's element not yet allotted


class _Row:
    """One window row (a step ``c + r``), per slot values."""

    def __init__(self, a: int):
        self.present = [False] * a
        self.e = [-1] * a
        self.adv = [False] * a
        self.released = [False] * a
        self.planned = [False] * a
        # Planning snapshot per slot: (action, prev element, element, released, clip,
        # priority), kept even if the slot later leaves (for the rule checks).
        self.plan: list[tuple | None] = [None] * a
        self.rule = 0  # which planning rule produced the row (0: not planned)
        # Frozen values (rows 0 and 1 only).
        self.D = 0.0
        self.d = [0.0] * a
        self.v = [0.0] * a
        self.voted = False
        self.clamped = False
        # The shares and votes as frozen (kept if a voter leaves the step afterwards).
        self.vote_d = [0.0] * a
        self.vote_v = [0.0] * a

    def remove(self, i: int):
        self.present[i] = False
        self.e[i] = -1
        self.adv[i] = False
        self.released[i] = False
        self.planned[i] = False
        self.d[i] = 0.0
        self.v[i] = 0.0


# ------------------------------------------------------------------------------------
# The character
# ------------------------------------------------------------------------------------


def _check_nonneg_finite(x, field: str) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise TypeError(f"{field}: expected a number, got {x!r}")
    x = float(x)
    if not (math.isfinite(x) and x >= 0.0):
        raise ValueError(f"{field}: {x!r} must be finite and >= 0")
    return x


class RefCharacter:
    """One character's synchronization, frame by frame, in plain float64 Python.

    Args:
      clips: the clips (a clip id is an index into this sequence).
      window: ``nk``, the number of planned steps after the current one (>= 2).
      slots: ``A``, the number of action slots.
      idle_step: duration of a step nobody votes on, seconds.
      min_step: the least step duration, seconds.
      max_start_delay: retries after the first try (``None``: forever).
      tension: ``κ`` of the cardinal warp, in ``[0, 1)``.
      virtual_join_knot: the knot before ``T_{c+1}`` of an action that joined during step
        ``c``. False (default, SPEC §6: "a first knot at its join"): its join knot
        ``(t_join, τ_join)``. True (another reading): the virtual
        knot ``(T_c, τ(T_{c+1}) - d(c))``, collinear with it but not the same tangent.
      check: assert the window invariants after every change (slow; for tests).
      join_vote: an action that joins at a step's start votes on that step (re-frozen);
        False (the paper's): only a step without a vote, or whose voters all leave, is.
      join_rate: beyond the paper: a join at a step's start whose frozen duration ``D_c``
        stays (no re-freeze) shows its entry element in ``m`` rows, ``m`` one plus the
        number of ``k`` in ``1 .. window`` with ``L[e0] > k · join_rate · D_c`` (held
        ``m - 1`` times; each row plays ``L[e0] / m``); None: never (``m = 1``). A held
        element (rules 2-3 holds too) casts no vote on its step while an advancing action
        votes.

    Commands (``step``'s ``commands``) are dicts ``{"kind": "start" | "stop" | "reset",
    "slot": int, "clip": int, "priority": float, "fade_in": float, "fade_out": float,
    "entry": "first" | "best" | "same"}`` (a stop may carry ``fade_out`` or None; an optional
    ``"t"`` gives the request time reported; ``"index"`` is copied into the record).
    """

    def __init__(self, clips: Sequence[Clip], *, window: int = 5, slots: int = 4,
                 idle_step: float = 0.25, min_step: float = 0.02,
                 max_start_delay: int | None = 16, tension: float = 0.0,
                 virtual_join_knot: bool = False, check: bool = False, join_vote: bool = False,
                 join_rate: float | None = 1.5):
        clips = list(clips)
        if not clips:
            raise ValueError("clips: at least one clip is needed")
        for k, c in enumerate(clips):
            if not isinstance(c, Clip):
                raise TypeError(f"clips[{k}]: expected a crowdsync.Clip, got {type(c).__name__}")
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 2:
            raise ValueError(f"window: {window!r} must be an integer >= 2")
        if isinstance(slots, bool) or not isinstance(slots, (int, np.integer)) or slots < 1:
            raise ValueError(f"slots: {slots!r} must be an integer >= 1")
        for name, x in (("idle_step", idle_step), ("min_step", min_step)):
            if not (isinstance(x, (int, float)) and math.isfinite(x) and x > 0):
                raise ValueError(f"{name}: {x!r} must be finite and > 0")
        if max_start_delay is not None and (
                isinstance(max_start_delay, bool)
                or not isinstance(max_start_delay, (int, np.integer)) or max_start_delay < 0):
            raise ValueError(
                f"max_start_delay: {max_start_delay!r} must be None or an integer >= 0")
        if not (isinstance(tension, (int, float)) and 0.0 <= tension < 1.0):
            raise ValueError(f"tension: {tension!r} must be in [0, 1)")
        self.clips = [_ClipInfo(c) for c in clips]
        self.nk = int(window)
        self.A = int(slots)
        self.idle_step = float(idle_step)
        self.min_step = float(min_step)
        self.max_start_delay = None if max_start_delay is None else int(max_start_delay)
        self.tension = float(tension)
        self.virtual_join_knot = bool(virtual_join_knot)
        self.check = bool(check)
        self.join_vote = bool(join_vote)
        self.join_rate = math.inf if join_rate is None else float(join_rate)

        self.t = 0.0  # real time of the next frame
        self.frame = 0  # index of the next frame
        self.T = 0.0  # character time at the current step's start
        self.t_real_start = 0.0  # real time at the current step's start
        self.u = 0.0  # character time since T
        self.step_index = 0
        self.slots = [_Slot() for _ in range(self.A)]
        self.rows: list[_Row] = []
        self._new_idle_window()
        self.steps: list[dict] = []  # finished steps
        self.commands: list[dict] = []  # one per start command
        self.stops: list[dict] = []  # one per stop command
        self.frames: list[dict] = []
        self._next_action = 0
        self._ev = self._fresh_events()
        self._snapshot_start(0.0)

    # --- small helpers ---------------------------------------------------------------
    def _fresh_events(self) -> dict:
        return dict(overflow=False, dropped=False, release_planned=False,
                    clamp_frozen=False, stop_ignored=False, cut=False, reset=False,
                    boundaries=0)

    def _new_idle_window(self):
        self.rows = [_Row(self.A) for _ in range(self.nk + 1)]
        for r in (0, 1):
            # READING: idle_step is clamped to min_step like every other duration.
            self.rows[r].D = max(self.idle_step, self.min_step)
            self.rows[r].clamped = self.idle_step < self.min_step
            self.rows[r].voted = False

    def _clip(self, i: int) -> _ClipInfo:
        return self.clips[self.slots[i].req.clip]

    def _joined(self, i: int) -> bool:
        return self.slots[i].status in (ACTIVE, STOPPING, LEAVING)

    def _row_support(self, row: _Row, exclude=()) -> int:
        out = DS
        for i in range(self.A):
            if row.present[i] and i not in exclude and not row.released[i]:
                out = combine2(out, self._clip(i).phase(row.e[i]))
        return out

    def _idle(self) -> bool:
        row = self.rows[0]
        return all(self.slots[i].status == LEAVING for i in range(self.A) if row.present[i])

    def _queue(self) -> list[_Request]:
        reqs = [s.req for s in self.slots if s.status == PENDING]
        return sorted(reqs, key=lambda r: (r.frame, r.slot))

    # --- activation and warp -----------------------------------------------------------
    def _tau_local(self, i: int, u: float) -> float:
        """Warped motion time (sequence time, unwrapped) of slot ``i`` at ``u``."""
        s = self.slots[i]
        r0, r1 = self.rows[0], self.rows[1]
        t0, tau0 = s.seg_u0, s.seg_tau0
        t1, tau1 = r0.D, s.seg_tau0 + s.seg_len
        prev = None
        if s.has_prev and s.prev_span_t > 0.0:
            prev = (t0 - s.prev_span_t, tau0 - s.prev_span_tau)
        nxt = None
        # A next step that plays nothing of the slot (past the end of a non-cyclic clip)
        # is no neighbour: the one-sided secant at the last knot.
        if r1.present[i] and r1.d[i] > 0.0:
            nxt = (t1 + r1.D, tau1 + r1.d[i])
        return hermite_segment(u, t0, tau0, t1, tau1, prev, nxt, self.tension)

    def _tau(self, i: int, u: float) -> float:
        return self._clip(i).wrap(self._tau_local(i, u))

    def _cap(self, i: int) -> float:
        """Automatic stop of a non-cyclic clip in motion time (1 for a cyclic clip)."""
        clip = self._clip(i)
        if clip.cyclic:
            return 1.0
        tau = self._tau_local(i, self.u)
        # READING: the cap uses the fade-out the action was started with, not a stop's.
        fo = self.slots[i].req.fade_out
        if fo == 0.0:
            return 1.0 if tau < clip.total else 0.0
        return min(max((clip.total - tau) / fo, 0.0), 1.0)

    def _ramp(self, i: int, t: float) -> float:
        s = self.slots[i]
        if s.slope == 0.0:
            return min(max(s.a0, 0.0), 1.0)
        return min(max(s.a0 + s.slope * (t - s.t0), 0.0), 1.0)

    def _act(self, i: int, t: float) -> float:
        """Effective activation ``min(ramp, cap)`` at real time ``t`` (current ``u``)."""
        st = self.slots[i].status
        if st in (FREE, PENDING):
            return 0.0
        if st == LEAVING:
            # READING: a leaving action's activation is 0 (it was 0 when it began leaving,
            # and nothing brings it back).
            return 0.0
        return min(self._ramp(i, t), self._cap(i))

    def _vote_act(self, i: int, t: float) -> float:
        """The activation a voter is heading for: 1 if active (uncapped), else current."""
        if self.slots[i].status == ACTIVE:
            # READING: an ACTIVE action heads for 1 (even while fading in); one capped by
            # its clip's end heads for min(1, cap). Another reading, "the current
            # effective activation" for capped ones, is the same once faded in, but 0 for a
            # capped action at its join (a short non-cyclic clip with a fade-in), which
            # would make a step that has a voter have no vote at all.
            return min(1.0, self._cap(i))
        return self._act(i, t)

    def _weights(self, t: float):
        pri, act, idx = [], [], []
        for i in range(self.A):
            if self._joined(i):
                idx.append(i)
                pri.append(self.slots[i].req.priority)
                act.append(self._act(i, t))
        w, rem = layered_weights(pri, act)
        out_w = [0.0] * self.A
        out_a = [0.0] * self.A
        for k, i in enumerate(idx):
            out_w[i] = w[k]
            out_a[i] = act[k]
        return out_a, out_w, rem

    def _snapshot_start(self, t: float):
        # READING: a step's "activation and blend weight at the step start" are taken
        # after the boundary work (and again after joins at u = 0); an action that joins
        # later in the step shows 0 there.
        a, w, n = self._weights(t)
        self._start = dict(act=a, weight=w, neutral=n)

    # --- planning ----------------------------------------------------------------------
    def _plan(self, j: int):
        """Plans row ``j`` from row ``j - 1`` with rules 1–3 (SPEC §4)."""
        prev = self.rows[j - 1]
        row = _Row(self.A)
        part = [i for i in range(self.A) if prev.present[i] and self.slots[i].status != LEAVING]
        cand = {i: prev.e[i] + 1 for i in part}
        prio = {i: self.slots[i].req.priority for i in part}

        def ph(i, e):
            return self._clip(i).phase(e)

        hold: set[int] = set()
        released: set[int] = set()
        if combine_many(ph(i, cand[i]) for i in part) != ERR:
            rule = 1
        else:
            feet = [i for i in part if ph(i, cand[i]) in (RS, LS)]
            top = min(feet, key=lambda i: (-prio[i], i))
            x = ph(top, cand[top])
            opposite = LS if x == RS else RS
            hold = {i for i in part if ph(i, cand[i]) == opposite}
            if combine_many(ph(i, prev.e[i] if i in hold else cand[i]) for i in part) != ERR:
                rule = 2
            else:
                rule = 3
                hold = set()
                run = DS
                for i in sorted(part, key=lambda i: (-prio[i], i)):
                    a = combine2(run, ph(i, cand[i]))
                    if a != ERR:
                        run = a
                        continue
                    h = combine2(run, ph(i, prev.e[i]))
                    if h != ERR:
                        run = h
                        hold.add(i)
                    else:
                        released.add(i)  # advances and adds DS
        for i in part:
            row.present[i] = True
            row.e[i] = prev.e[i] if i in hold else cand[i]
            row.adv[i] = i not in hold
            row.released[i] = i in released
            row.planned[i] = True
            row.plan[i] = (self.slots[i].action, prev.e[i], row.e[i], i in released,
                           self.slots[i].req.clip, prio[i])
        row.rule = rule
        if released:
            self._ev["release_planned"] = True
        self.rows[j] = row

    # --- freezing ----------------------------------------------------------------------
    def _votes(self, j: int, t: float):
        """Votes and duration of row ``j`` from its (already set) shares."""
        row = self.rows[j]
        # A held element (adv False) casts no vote while an advancing action votes.
        voters = [i for i in range(self.A)
                  if row.present[i] and self.slots[i].status != LEAVING
                  and not self._clip(i).past_end(row.e[i])]
        if any(row.adv[i] for i in voters):
            voters = [i for i in voters if row.adv[i]]
        row.v = [0.0] * self.A
        if voters:
            w, _ = layered_weights([self.slots[i].req.priority for i in voters],
                                   [self._vote_act(i, t) for i in voters])
            for k, i in enumerate(voters):
                row.v[i] = w[k]
        sv = sum(row.v[i] for i in voters)
        # READING: a step "had a vote" when the votes sum to more than 0 (with the
        # vote activations above this cannot be 0 while anyone votes).
        row.voted = sv > 0.0
        if row.voted:
            dur = sum(row.v[i] * row.d[i] for i in voters) / sv
        else:
            dur = self.idle_step
        row.clamped = dur < self.min_step
        if row.clamped:
            dur = self.min_step
            self._ev["clamp_frozen"] = True
        row.D = dur
        row.vote_d = list(row.d)
        row.vote_v = list(row.v)

    def _freeze_row1(self, t: float):
        """Freezes ``D_{c+1}``, the shares ``d_i(c+1)`` and the votes (SPEC §5)."""
        row = self.rows[1]
        for i in range(self.A):
            if not row.present[i]:
                row.d[i] = 0.0
                continue
            s = self.slots[i]
            clip = self._clip(i)
            m = clip.length(row.e[i]) if row.adv[i] else s.rem
            # READING: the share divides by the *consecutive* rows showing the element
            # (SPEC: "consecutive planned steps"); another reading, "number of rows j+1..nk
            # where present with adv False" would also count holds of a later element.
            count = 1
            for r in range(2, self.nk + 1):
                rr = self.rows[r]
                if rr.present[i] and not rr.adv[i]:
                    count += 1
                else:
                    break
            row.d[i] = m / count
            s.rem = m - row.d[i]
        self._votes(1, t)

    # --- requests ----------------------------------------------------------------------
    def _drop(self, req: _Request, reason: str, t: float):
        rec = self.commands[req.rid]
        rec.update(dropped=True, reason=reason, status="dropped", drop_time=t,
                   delay_steps=req.fails)
        self._ev["dropped"] = True

    def _holds(self, clip: _ClipInfo, e0: int, hold_ok: bool) -> int:
        """Rows the entry element ``e0`` is shown in (``join_rate``, see the class)."""
        if not hold_ok:
            return 1
        lim = self.join_rate * self.rows[0].D
        return 1 + sum(1 for k in range(1, self.nk + 1) if clip.length(e0) > k * lim)

    @staticmethod
    def _entry_e(e0: int, r: int, m: int) -> int:
        return e0 + max(0, r - (m - 1))

    def _try(self, req: _Request, f: float, t: float, boundary: bool, hold_ok: bool = False) -> bool:
        """One try of a pending request on row 0 at progress ``f``; joins if it can.

        ``hold_ok``: the try is at the step's start and ``D_c`` stays frozen (no re-freeze
        follows), so a long entry element is held (``join_rate``)."""
        clip = self.clips[req.clip]
        search = req.entry in ("best", "same") and clip.cyclic
        entries = range(clip.n) if search else (0,)
        support = [self._row_support(self.rows[r]) for r in range(self.nk + 1)]
        holds = {e0: self._holds(clip, e0, hold_ok) for e0 in entries}
        ok = [e0 for e0 in entries
              if all(combine2(support[r], clip.phase(self._entry_e(e0, r, holds[e0]))) != ERR
                     for r in range(self.nk + 1))]
        if ok:
            e0 = ok[0]
            if req.entry == "same" and search:
                # The same-support entry: the joinable e0 whose phases equal the rows'
                # single supports (RS, LS) most often; ties to the smallest.
                def score(e):
                    return sum(1 for r in range(self.nk + 1)
                               if support[r] in (RS, LS)
                               and clip.phase(self._entry_e(e, r, holds[e])) == support[r])
                e0 = max(ok, key=lambda e: (score(e), -e))
            self._join(req, e0, f, t, boundary, holds[e0])
            return True
        # READING: every failed try counts, the first included (`delay_steps` is the
        # number of failed tries before joining); the request is dropped when the count
        # exceeds max_start_delay, so 0 drops it at its first failure and 16 allows the
        # first try plus 16 retries.
        req.fails += 1
        if self.max_start_delay is not None and req.fails > self.max_start_delay:
            self.slots[req.slot].clear()
            self._drop(req, "max_start_delay", t)
        return False

    def _join(self, req: _Request, e0: int, f: float, t: float, boundary: bool, m: int = 1):
        i = req.slot
        s = self.slots[i]
        clip = self.clips[req.clip]
        s.status = ACTIVE
        s.action = self._next_action
        self._next_action += 1
        s.t0 = t
        if req.fade_in == 0.0:
            s.a0, s.slope = 1.0, 0.0
        else:
            s.a0, s.slope = 0.0, 1.0 / req.fade_in
        for r in range(self.nk + 1):
            row = self.rows[r]
            row.present[i] = True
            row.e[i] = self._entry_e(e0, r, m)
            row.adv[i] = r == 0 or r >= m
            row.released[i] = False
            row.planned[i] = False
        tau_join = clip.start(e0) + f * clip.length(e0)
        s.seg_u0 = self.u
        s.seg_tau0 = tau_join
        s.seg_len = (1.0 - f) * clip.length(e0)
        s.joined_mid = not boundary
        s.has_prev = False
        s.prev_span_t = s.prev_span_tau = 0.0
        self.rows[0].d[i] = clip.length(e0)
        self.rows[0].v[i] = 0.0
        if m > 1:
            # Held: every row showing e0 plays an equal part; row 1's share is frozen
            # here (a first try) or by the boundary's freeze from what is left.
            self.rows[0].d[i] = clip.length(e0) / m
            rest = clip.length(e0) - self.rows[0].d[i]
            s.seg_len = self.rows[0].d[i]
            s.rem = rest
            if not boundary:
                self.rows[1].d[i] = rest / (m - 1)
                self.rows[1].v[i] = 0.0
                s.rem = rest - self.rows[1].d[i]
        elif not boundary:
            # Row 1 is frozen already: its share is its whole next element, no vote.
            self.rows[1].d[i] = clip.length(e0 + 1)
            self.rows[1].v[i] = 0.0
            s.rem = 0.0
        rec = self.commands[req.rid]
        rec.update(status="joined", join_time=t, join_char_time=self.T + self.u,
                   join_step=self.step_index, join_element=e0, join_progress=f,
                   delay_steps=req.fails, delay=t - rec["request_time"])

    # --- boundaries ------------------------------------------------------------------
    def _record_step(self, d_actual: float, *, finished: bool, cut: bool = False,
                     reset: bool = False) -> dict:
        """The record of the current step (row 0) as it ends (or stands, if unfinished)."""
        a = self.A
        row = self.rows[0]
        prev_rec = self.steps[-1] if self.steps else None
        rec: dict[str, Any] = dict(
            index=self.step_index, T=self.T, t_real=self.t_real_start, D=d_actual,
            D_frozen=row.D, finished=finished, cut=cut, reset=reset,
            clamped=row.clamped and not cut, voted=row.voted, rule=row.rule,
            support=self._row_support(row), neutral=self._start["neutral"])
        per = {k: [] for k in (
            "present", "action", "clip", "priority", "status", "element", "phase", "adv",
            "held", "released", "planned", "joined_mid", "join_u", "knot", "d", "v", "act",
            "weight", "vote_d", "vote_v", "plan_action", "plan_prev", "plan_element",
            "plan_released", "plan_clip", "plan_priority")}
        for i in range(a):
            s = self.slots[i]
            present = row.present[i]
            per["present"].append(present)
            per["action"].append(s.action if present else -1)
            per["clip"].append(s.req.clip if present else -1)
            per["priority"].append(s.req.priority if present else 0.0)
            per["status"].append(s.status)
            per["element"].append(row.e[i] if present else -1)
            per["phase"].append(self._clip(i).phase(row.e[i]) if present else DS)
            per["adv"].append(row.adv[i] if present else False)
            was = (prev_rec is not None and prev_rec["present"][i]
                   and prev_rec["action"][i] == s.action)
            per["held"].append(present and not row.adv[i] and was)
            per["released"].append(row.released[i] if present else False)
            pl = row.plan[i]
            # READING: `planned` is masked by `present` (a slot that left the step since
            # is not shown); the plan_* fields keep the planning snapshot unmasked.
            per["planned"].append(bool(present and pl is not None and pl[0] == s.action))
            per["joined_mid"].append(present and s.joined_mid)
            per["join_u"].append(s.seg_u0 if present and s.joined_mid else math.nan)
            per["knot"].append(self._clip(i).wrap(s.seg_tau0) if present else math.nan)
            per["d"].append(row.d[i] if present else 0.0)
            per["v"].append(row.v[i] if present else 0.0)
            per["vote_d"].append(row.vote_d[i])
            per["vote_v"].append(row.vote_v[i])
            per["act"].append(self._start["act"][i])
            per["weight"].append(self._start["weight"][i])
            per["plan_action"].append(pl[0] if pl else -1)
            per["plan_prev"].append(pl[1] if pl else -1)
            per["plan_element"].append(pl[2] if pl else -1)
            per["plan_released"].append(pl[3] if pl else False)
            per["plan_clip"].append(pl[4] if pl else -1)
            per["plan_priority"].append(pl[5] if pl else 0.0)
        rec.update(per)
        return rec

    def _boundary(self, tb: float, d_actual: float, cut: bool = False):
        """Ends the current step after ``d_actual`` and runs the boundary work at ``tb``."""
        self._ev["boundaries"] += 1
        self.steps.append(self._record_step(d_actual, finished=True, cut=cut))
        old0 = self.rows[0]
        ends = {}
        for i in range(self.A):
            if old0.present[i]:
                s = self.slots[i]
                ends[i] = s.seg_tau0 + s.seg_len
                # READING: the knot before T_{c+1} of an action that joined during step c
                # is its join knot (SPEC §6: "a first knot at its join"), which keeps the
                # warp C1 at T_{c+1}; another reading's formula (T_c - D_prev, tau0 - d_prev)
                # is a virtual knot on the same line but gives another tangent there.
                if self.virtual_join_knot:
                    s.prev_span_t, s.prev_span_tau = d_actual, old0.d[i]
                else:
                    s.prev_span_t = d_actual - s.seg_u0
                    s.prev_span_tau = s.seg_len
        # a. shift
        self.rows.pop(0)
        self.rows.append(_Row(self.A))
        self.T += d_actual
        self.t_real_start = tb
        self.u = 0.0
        self.step_index += 1
        row0 = self.rows[0]
        for i in range(self.A):
            s = self.slots[i]
            if not row0.present[i]:
                s.has_prev = False
                continue
            clip = self._clip(i)
            tau0 = clip.start(row0.e[i]) if row0.adv[i] else clip.wrap(ends[i])
            s.seg_u0, s.seg_tau0, s.seg_len = 0.0, tau0, row0.d[i]
            s.has_prev = i in ends
            s.joined_mid = False
        # b. actions whose activation is 0 begin leaving
        changed = False
        for i in range(self.A):
            s = self.slots[i]
            # READING: an ACTIVE action's activation is zero only through its cap (its
            # ramp is 0 only at the instant it joins, which a boundary reaches only when
            # an overflow carry puts two boundaries at the same real time).
            if s.status not in (ACTIVE, STOPPING):
                continue
            if (self._cap(i) if s.status == ACTIVE else self._act(i, tb)) <= 0.0:
                s.status = LEAVING
                for r in range(2, self.nk + 1):
                    self.rows[r].remove(i)
                changed = True
        # c. leave pass, slot order, seeing the removals made before
        removed: set[int] = set()
        for i in range(self.A):
            if self.slots[i].status != LEAVING:
                continue
            ex = removed | {i}
            if all(self._row_support(self.rows[r], ex) != ERR for r in (0, 1)):
                for r in range(self.nk + 1):
                    self.rows[r].remove(i)
                self.slots[i].clear()
                removed.add(i)
                changed = True
        # d. re-plan after a change, then the new frontier
        if changed:
            for j in range(2, self.nk):
                self._plan(j)
        self._plan(self.nk)
        # e. pending starts in queue order
        joined = False
        idle_before = self._idle()
        hold_ok = self.rows[0].voted and not idle_before and not self.join_vote
        for req in self._queue():
            if self._try(req, 0.0, tb, boundary=True, hold_ok=hold_ok):
                joined = True
        # f. freeze (re-freeze row 0 if it had no vote, or every action in it is leaving,
        # and someone joined at f = 0: beyond SPEC, whose rule names only the first case;
        # the leavers' votes would otherwise squeeze the joiner into their pace; with
        # join_vote, whenever someone joined: the joiner votes on the step it joins)
        if joined and (not self.rows[0].voted or idle_before or self.join_vote):
            # READING: re-freezing row 0 recomputes its votes and duration only; the
            # shares already frozen there (leavers') are kept (their remainder was
            # allotted already), the joiners' shares are their entry elements.
            self._votes(0, tb)
        self._freeze_row1(tb)
        self._snapshot_start(tb)
        if self.check:
            self.check_invariants()

    def _cut(self, tk: float):
        self._ev["cut"] = True
        self._boundary(tk, self.u, cut=True)

    def _reset(self, tk: float):
        # READING: a reset ends the current step at the reset frame; it is recorded with
        # its actual duration u (0 if the frame was on a boundary), flagged `reset`.
        # Joined actions it removes are reported in their command's `removed_by_reset`.
        self._ev["reset"] = True
        self.steps.append(self._record_step(self.u, finished=True, reset=True))
        for s in self.slots:
            if s.status == PENDING:
                self._drop(s.req, "reset", tk)
            elif s.status in (ACTIVE, STOPPING, LEAVING):
                self.commands[s.req.rid]["removed_by_reset"] = tk
            s.clear()
        self.T += self.u
        self.u = 0.0
        self.t_real_start = tk
        self.step_index += 1
        self._new_idle_window()
        self._snapshot_start(tk)

    # --- commands ----------------------------------------------------------------------
    def _stop(self, c: dict, tk: float):
        i = c["slot"]
        s = self.slots[i]
        rec = dict(time=c.get("t", tk), frame=self.frame, slot=i, index=c.get("index"))
        if s.status == PENDING:
            self._drop(s.req, "stopped while pending", tk)
            s.clear()
            rec["outcome"] = "cancelled"
        elif s.status == ACTIVE:
            # READING: a non-cyclic ACTIVE action whose cap is below 1 "counts as
            # stopping" for its vote only; a stop still applies to it (its ramp restarts
            # from the current effective activation, which may end it sooner).
            a = self._act(i, tk)
            fo = c.get("fade_out")
            fo = s.req.fade_out if fo is None else fo
            s.status = STOPPING
            s.t0 = tk
            if fo == 0.0:
                s.a0, s.slope = 0.0, 0.0
            else:
                s.a0, s.slope = a, -1.0 / fo
            rec["outcome"] = "stopped"
        else:
            self._ev["stop_ignored"] = True
            rec["outcome"] = "ignored"
        self.stops.append(rec)

    def _request(self, c: dict, tk: float) -> _Request | None:
        rid = len(self.commands)
        rec = dict(index=c.get("index"), slot=c["slot"], clip=c["clip"],
                   request_time=c.get("t", tk), effect_frame=self.frame, effect_time=tk,
                   join_time=None, join_char_time=None, join_step=None, join_element=None,
                   join_progress=None, delay_steps=0, delay=None, dropped=False,
                   reason=None, drop_time=None, status="pending", removed_by_reset=None)
        self.commands.append(rec)
        s = self.slots[c["slot"]]
        if s.status != FREE:
            rec.update(dropped=True, reason="slot busy", status="dropped", drop_time=tk)
            self._ev["dropped"] = True
            return None
        req = _Request(rid=rid, slot=c["slot"], clip=c["clip"], priority=c["priority"],
                       fade_in=c["fade_in"], fade_out=c["fade_out"], entry=c["entry"],
                       frame=self.frame)
        s.clear()
        s.status = PENDING
        s.req = req
        return req

    def _validate(self, c: dict, k: int) -> dict:
        if not isinstance(c, dict):
            raise TypeError(f"commands[{k}]: expected a dict, got {type(c).__name__}")
        kind = c.get("kind")
        if kind not in ("start", "stop", "reset"):
            raise ValueError(f"commands[{k}].kind: {kind!r} is not 'start', 'stop' or 'reset'")
        c = dict(c)
        if kind == "reset":
            return c
        slot = c.get("slot")
        if (isinstance(slot, bool) or not isinstance(slot, (int, np.integer))
                or not 0 <= slot < self.A):
            raise ValueError(f"commands[{k}].slot: {slot!r} is outside [0, {self.A})")
        c["slot"] = int(slot)
        if kind == "stop":
            if c.get("fade_out") is not None:
                c["fade_out"] = _check_nonneg_finite(c["fade_out"], f"commands[{k}].fade_out")
            return c
        clip = c.get("clip")
        if (isinstance(clip, bool) or not isinstance(clip, (int, np.integer))
                or not 0 <= clip < len(self.clips)):
            raise ValueError(f"commands[{k}].clip: unknown clip id {clip!r}")
        c["clip"] = int(clip)
        pr = c.get("priority", 0.0)
        if not (isinstance(pr, (int, float, np.integer, np.floating)) and math.isfinite(pr)):
            raise ValueError(f"commands[{k}].priority: {pr!r} must be finite")
        c["priority"] = float(pr)
        c["fade_in"] = _check_nonneg_finite(c.get("fade_in", 0.0), f"commands[{k}].fade_in")
        c["fade_out"] = _check_nonneg_finite(c.get("fade_out", 0.0), f"commands[{k}].fade_out")
        entry = c.get("entry", "first")
        if entry not in ("first", "best", "same"):
            raise ValueError(f"commands[{k}].entry: {entry!r} is not 'first', 'best' or 'same'")
        if entry == "best" and not self.clips[c["clip"]].cyclic:
            raise ValueError(f"commands[{k}].entry: 'best' needs a cyclic clip, "
                             f"clip {c['clip']} ({self.clips[c['clip']].name!r}) is not")
        c["entry"] = entry
        return c

    def _apply_commands(self, commands, tk: float):
        cmds = [self._validate(c, k) for k, c in enumerate(commands)]
        # Resets, then stops, then starts, each in slot order.
        # READING: several resets in one frame act as one; commands of one kind on the
        # same slot keep their list (schedule) order, so a second start is "slot busy".
        if any(c["kind"] == "reset" for c in cmds):
            self._reset(tk)
        for c in sorted((c for c in cmds if c["kind"] == "stop"), key=lambda c: c["slot"]):
            self._stop(c, tk)
        new = []
        for c in sorted((c for c in cmds if c["kind"] == "start"), key=lambda c: c["slot"]):
            r = self._request(c, tk)
            if r is not None:
                new.append(r)
        if not new:
            return
        new.sort(key=lambda r: (r.frame, r.slot))
        if self._idle():
            if self.u > 0.0:
                self._cut(tk)  # every pending request is tried inside, in queue order
                return
            joined = False
            for r in new:
                if self._try(r, 0.0, tk, boundary=False):
                    joined = True
            if joined:
                # READING: joining at f = 0 on an idle step at u = 0 (outside boundary
                # work) re-freezes that step and the next with the joiners' votes, as
                # SPEC §4 says; the shares already frozen (leavers') are kept, only the
                # votes and the durations are recomputed.
                self._votes(0, tk)
                self._votes(1, tk)
            if joined:
                self._snapshot_start(tk)  # u == 0: this is still the step's start
        else:
            d0 = self.rows[0].D
            # READING: f is clamped to [0, 1] (u can exceed D_c after an overflow).
            f = min(max(self.u / d0, 0.0), 1.0)
            joined = False
            hold_ok = self.u <= 0.0 and self.rows[0].voted and not self.join_vote
            for r in new:
                if self.clips[r.clip].cyclic:
                    if self._try(r, f, tk, boundary=False, hold_ok=hold_ok):
                        joined = True
            if joined and self.u == 0.0:
                if not self.rows[0].voted or self.join_vote:
                    # READING: SPEC's rule ("actions that join at f = 0 on a step whose
                    # frozen duration had no vote re-freeze that step and the next") also
                    # applies to a mid-step try that lands at u = 0 (another reading names
                    # it only for boundary work); with join_vote, always.
                    self._votes(0, tk)
                    self._votes(1, tk)
                self._snapshot_start(tk)
        if self.check:
            self.check_invariants()

    # --- the frame -------------------------------------------------------------------
    def _evaluate(self, tk: float) -> dict:
        a, w, neutral = self._weights(tk)
        row = self.rows[0]
        out = dict(index=self.frame, time=tk, char_time=self.T + self.u, step=self.step_index,
                   neutral=neutral, support=self._row_support(row))
        per = {k: [] for k in ("status", "clip", "action", "tau", "act", "weight", "phase",
                               "present", "slot_released", "element")}
        for i in range(self.A):
            s = self.slots[i]
            # READING: a frame's per-slot clip is -1 (and motion time NaN) unless the slot
            # is joined (active, stopping or leaving); a pending request shows -1.
            j = self._joined(i)
            per["status"].append(s.status)
            per["clip"].append(s.req.clip if j else -1)
            per["action"].append(s.action if j else -1)
            per["tau"].append(self._tau(i, self.u) if j else math.nan)
            per["act"].append(a[i])
            per["weight"].append(w[i])
            per["present"].append(row.present[i])
            per["phase"].append(self._clip(i).phase(row.e[i]) if row.present[i] else DS)
            per["slot_released"].append(row.released[i] if row.present[i] else False)
            per["element"].append(row.e[i] if row.present[i] else -1)
        out.update(per)
        out["released_shown"] = any(per["slot_released"])
        out["clamped_shown"] = row.clamped
        out["pending"] = any(s.status == PENDING for s in self.slots)
        return out

    def _advance(self, dt: float, rate: float, tk: float):
        rest = rate * dt
        t = tk
        n = 0
        while True:
            need = self.rows[0].D - self.u
            if need > rest + BOUNDARY_EPS:
                self.u += rest
                return
            if n == MAX_BOUNDARIES_PER_FRAME:
                self._ev["overflow"] = True
                self.u += rest  # carried: u may exceed D_c
                return
            step = min(max(need, 0.0), rest)
            # READING: after an overflow the carried time puts u past D_c; that boundary
            # is crossed at once, at the current real time (not earlier), and the excess
            # is carried into the new step.
            carry = max(self.u - self.rows[0].D, 0.0)
            t += step / rate
            rest = max(rest - step, 0.0)
            self._boundary(t, self.rows[0].D)
            self.u = carry
            n += 1

    def step(self, commands=(), dt: float = 1.0 / 60.0, rate: float = 1.0,
             time: float | None = None) -> dict:
        """Runs one frame: commands at its start, the advance, then outputs at its end.

        Args:
          commands: this frame's command dicts (see the class docstring).
          dt: real time to the next frame, seconds (> 0).
          rate: character time per real time (> 0).
          time: the frame's real time (default: the previous frame's plus its dt).

        Returns:
          The frame record: ``time``, ``char_time``, ``step``; per slot (lists of ``A``)
          ``status``, ``clip`` (-1 unless joined), ``action``, ``tau`` (warped sequence
          time, NaN unless joined), ``act`` (effective activation), ``weight``,
          ``phase``, ``present``, ``slot_released``, ``element``; ``neutral`` (the neutral
          clip's weight), ``support``, ``rate``; flags ``overflow`` (a 9th boundary was
          needed), ``dropped`` (a start was dropped), ``released`` (``released_shown``:
          the shown step has a released slot, or ``release_planned``: rule 3 released a
          slot in this frame), ``clamped`` (``clamped_shown`` or ``clamp_frozen``),
          ``stop_ignored``, ``pending`` (after the advance; ``pending_at_output``: after
          the commands), ``cut``, ``reset``, and ``boundaries`` (how many were crossed).
        """
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: {dt!r} must be finite and > 0")
        if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
            raise ValueError(f"rate: {rate!r} must be finite and > 0")
        tk = self.t if time is None else float(time)
        self._ev = self._fresh_events()
        self._apply_commands(list(commands), tk)
        pending_after_commands = any(s.status == PENDING for s in self.slots)
        self._advance(float(dt), float(rate), tk)
        # Outputs at the frame's end (t + dt), as the engine reports them.
        out = self._evaluate(tk + dt)
        ev = self._ev
        out.update(ev)
        # READING: "released" and "clamped" flag the step shown at the frame's time, or a
        # release / clamp planned or frozen during the frame; "pending" is taken after
        # the advance (pending_at_output: after the commands).
        out["released"] = out["released_shown"] or ev["release_planned"]
        out["clamped"] = out["clamped_shown"] or ev["clamp_frozen"]
        out["pending_at_output"] = pending_after_commands
        out["pending"] = any(s.status == PENDING for s in self.slots)
        out["rate"] = float(rate)
        self.frames.append(out)
        self.t = tk + dt
        self.frame += 1
        return out

    def current_step(self) -> dict:
        """The record of the step being played (``finished=False``)."""
        return self._record_step(self.rows[0].D, finished=False)

    # --- invariants ------------------------------------------------------------------
    def check_invariants(self):
        """Asserts the window invariants (SPEC §4); used by the tests."""
        nk, a = self.nk, self.A
        for r in range(nk + 1):
            assert self._row_support(self.rows[r]) != ERR, f"row {r} combines to ERR"
        for i in range(a):
            st = self.slots[i].status
            pres = [self.rows[r].present[i] for r in range(nk + 1)]
            if st in (FREE, PENDING):
                assert not any(pres), f"slot {i} ({STATUS_NAMES[st]}) has rows"
                continue
            if st in (ACTIVE, STOPPING):
                assert all(pres), f"slot {i} ({STATUS_NAMES[st]}) misses rows: {pres}"
            else:
                assert not any(pres[2:]), f"leaving slot {i} has rows past c+1"
            for r in range(1, nk + 1):
                if pres[r]:
                    assert pres[r - 1], f"slot {i}: row {r} without row {r - 1}"
                    de = self.rows[r].e[i] - self.rows[r - 1].e[i]
                    assert de in (0, 1), f"slot {i}: element jumps by {de} at row {r}"
                    assert self.rows[r].adv[i] == (de == 1), f"slot {i}: adv wrong at row {r}"


# ------------------------------------------------------------------------------------
# A whole timeline
# ------------------------------------------------------------------------------------


@dataclasses.dataclass
class RefTimeline:
    """The result of :func:`ref_synchronize`.

    Attributes:
      steps: one dict per step that ended, then the current one (``finished=False``).
        Scalars: ``index``, ``T`` (character time), ``t_real``, ``D`` (actual duration;
        the frozen one for the unfinished step), ``D_frozen``, ``finished``, ``cut``,
        ``reset``, ``clamped``, ``voted``, ``rule`` (planning rule of the row, 0 if not
        planned), ``support``, ``neutral``. Per slot (lists of ``A``): ``present``,
        ``action`` (serial id), ``clip``, ``priority``, ``status`` (at the step's end),
        ``element`` (unbounded), ``phase``, ``adv``, ``held``, ``released``, ``planned``,
        ``joined_mid``, ``join_u``, ``knot`` (sequence time at the first knot of the step:
        ``T`` or the join), ``d``, ``v``, ``act`` and ``weight`` at the step start, ``vote_d`` and
        ``vote_v`` (shares and votes as frozen, kept for a voter that left since), and
        the planning snapshot ``plan_action``, ``plan_prev``, ``plan_element``,
        ``plan_released``, ``plan_clip``, ``plan_priority`` (kept if the slot later left).
      commands: one dict per start command, in schedule order: ``index``, ``slot``,
        ``clip``, ``request_time``, ``effect_frame``, ``effect_time``, ``join_time``,
        ``join_char_time``, ``join_step``, ``join_element``, ``join_progress``,
        ``delay_steps`` (failed tries before joining), ``delay`` (join - request, s),
        ``dropped``, ``reason`` (one of "slot busy", "max_start_delay",
        "stopped while pending", "reset"), ``drop_time``, ``status`` ("joined",
        "dropped", "pending" at the end, or "not_reached" past the last frame),
        ``removed_by_reset``.
      stops: one dict per stop command: ``time``, ``frame``, ``slot``, ``outcome``
        ("stopped", "cancelled" or "ignored").
      frames: the frame dicts of :meth:`RefCharacter.step`.
    """

    steps: list
    commands: list
    stops: list
    frames: list
    slots: int
    window: int

    def arrays(self) -> dict:
        """Every numeric field stacked: ``steps.X`` ``[S]``/``[S, A]``, ``frames.X`` likewise."""
        out = {}
        for prefix, recs in (("steps", self.steps), ("frames", self.frames)):
            if not recs:
                continue
            for k, v in recs[0].items():
                if isinstance(v, (list, bool, int, float, np.integer, np.floating)):
                    try:
                        out[f"{prefix}.{k}"] = np.asarray([r[k] for r in recs])
                    except (ValueError, TypeError):
                        pass
        return out


def effect_frame(t: float, fps: float) -> int:
    """The frame at which a command at time ``t`` takes effect: ``ceil(t·fps - 1e-6)``."""
    return int(math.ceil(float(t) * float(fps) - 1e-6))


def ref_synchronize(clips: Sequence[Clip], schedule: Sequence[dict], *, duration: float,
                    fps: float, window: int = 5, slots: int = 4, idle_step: float = 0.25,
                    min_step: float = 0.02, max_start_delay: int | None = 16,
                    tension: float = 0.0, rate: float = 1.0, virtual_join_knot: bool = False,
                    check: bool = False, join_vote: bool = False,
                    join_rate: float | None = 1.5) -> RefTimeline:
    """One character's schedule in, its whole timeline out (the oracle of ``synchronize``).

    Frames are at ``t_k = k / fps`` for ``k = 0 .. ceil(duration·fps) - 1``, each run by
    :meth:`RefCharacter.step` with ``dt = 1/fps``; a command at time ``t`` takes effect at
    frame ``ceil(t·fps - 1e-6)``.

    Args:
      clips: the clips; a command's ``clip`` indexes them.
      schedule: command dicts (see :class:`RefCharacter`), each with a time ``"t"`` >= 0.
      duration: seconds of real time (> 0).
      fps: frames per second (> 0).
      window, slots, idle_step, min_step, max_start_delay, tension, virtual_join_knot,
        check, join_vote, join_rate: as :class:`RefCharacter`.
      rate: the character's constant playback rate.

    Returns:
      A :class:`RefTimeline`.

    Raises:
      ValueError: on a bad duration, fps or command.
    """
    if not (isinstance(duration, (int, float)) and math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration: {duration!r} must be finite and > 0")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: {fps!r} must be finite and > 0")
    ch = RefCharacter(clips, window=window, slots=slots, idle_step=idle_step,
                      min_step=min_step, max_start_delay=max_start_delay, tension=tension,
                      virtual_join_knot=virtual_join_knot, check=check, join_vote=join_vote,
                      join_rate=join_rate)
    nframes = int(math.ceil(float(duration) * float(fps)))
    by_frame: dict[int, list] = {}
    for n, c in enumerate(schedule):
        if not isinstance(c, dict) or "t" not in c:
            raise ValueError(f"schedule[{n}]: expected a command dict with a time 't', got {c!r}")
        t = c["t"]
        if not (isinstance(t, (int, float, np.integer, np.floating))
                and math.isfinite(t) and t >= 0):
            raise ValueError(f"schedule[{n}].t: {t!r} must be finite and >= 0")
        c = dict(c, index=n)
        by_frame.setdefault(effect_frame(t, fps), []).append(c)
    # Stable by schedule order within a frame (the character then orders by kind and slot).
    dt = 1.0 / float(fps)
    for k in range(nframes):
        ch.step(by_frame.get(k, []), dt, rate, time=k / float(fps))
    steps = ch.steps + [ch.current_step()]
    by_index = {rec["index"]: rec for rec in ch.commands}
    commands = []
    for n, c in enumerate(schedule):
        if c.get("kind") != "start":
            continue
        rec = by_index.get(n)
        if rec is None:
            # READING: a start whose effect frame is past the last frame never takes
            # effect; it is reported with status "not_reached" (neither joined nor dropped).
            k = effect_frame(c["t"], fps)
            rec = dict(index=n, slot=c.get("slot"), clip=c.get("clip"), request_time=c["t"],
                       effect_frame=k, effect_time=k / float(fps), join_time=None,
                       join_char_time=None, join_step=None, join_element=None,
                       join_progress=None, delay_steps=0, delay=None, dropped=False,
                       reason=None, drop_time=None, status="not_reached",
                       removed_by_reset=None)
        commands.append(rec)
    return RefTimeline(steps=steps, commands=commands, stops=ch.stops, frames=ch.frames,
                       slots=ch.A, window=ch.nk)


# ------------------------------------------------------------------------------------
# Pure stage functions: one stage of the character above from explicit inputs (for the
# planner's unit tests). Each builds a RefCharacter in the given situation and runs the
# method that does the work, so the stage is exactly the one ``ref_synchronize`` runs.
# ------------------------------------------------------------------------------------


def _stage(clips, clip, priority, status, rows, window: int, *, idle_step: float = 0.25,
           min_step: float = 0.02, rem=None) -> RefCharacter:
    """A character whose slot ``i`` plays ``clip[i]`` (-1: free) with ``priority[i]`` and
    ``status[i]``, and whose window rows are ``rows`` (dicts of per-slot lists
    ``present``, ``e`` (unbounded), ``adv``, ``released``; missing rows stay empty)."""
    a = len(clip)
    ch = RefCharacter(clips, window=window, slots=a, idle_step=idle_step, min_step=min_step,
                      max_start_delay=None)
    for i, c in enumerate(clip):
        if c >= 0:
            ch.slots[i].status = int(status[i])
            ch.slots[i].req = _Request(rid=-1, slot=i, clip=int(c), priority=float(priority[i]),
                                       fade_in=0.0, fade_out=0.0, entry="first", frame=0)
            ch.slots[i].rem = 0.0 if rem is None else float(rem[i])
    for r, row in enumerate(rows):
        for key in ("present", "e", "adv", "released"):
            if key in row:
                setattr(ch.rows[r], key, [type(getattr(ch.rows[r], key)[0])(x) for x in row[key]])
    return ch


def ref_plan_row(clips, clip, priority, prev_e, participants, window: int = 2) -> dict:
    """Plans one step from the step before it (rules 1–3), for the ``participants``.

    Returns:
      ``dict(e, adv, released, rule)``: per-slot unbounded elements of the new step (-1 for
      non-participants), whether each advanced, whether it was released, the rule used.
    """
    a = len(clip)
    status = [ACTIVE if p else LEAVING for p in participants]
    prev = dict(present=[bool(c >= 0) for c in clip], e=[int(x) for x in prev_e])
    ch = _stage(clips, clip, priority, status, [{}, prev], window)
    ch._plan(2)
    row = ch.rows[2]
    return dict(e=[row.e[i] if row.present[i] else -1 for i in range(a)], adv=list(row.adv),
                released=list(row.released), rule=row.rule)


def ref_try_start(clips, clip, rows, new_clip: int, entry: str, window: int) -> int | None:
    """The entry element at which a start of ``new_clip`` joins the window, or None.

    ``rows``: the window's ``window + 1`` rows (``present``, ``e``, ``released``) of the
    slots already playing ``clip``; the start goes into a free extra slot.
    """
    a = len(clip) + 1
    full = [dict(present=list(r["present"]) + [False], e=list(r["e"]) + [-1],
                 released=list(r["released"]) + [False]) for r in rows]
    ch = _stage(clips, list(clip) + [-1], [0.0] * a, [ACTIVE] * a, full, window)
    got = []
    ch._join = lambda req, e0, f, t, boundary, m=1: got.append(e0)  # the join itself is not this stage
    req = _Request(rid=-1, slot=a - 1, clip=int(new_clip), priority=0.0, fade_in=0.0, fade_out=0.0,
                   entry=entry, frame=0)
    ch.commands = {-1: {}}
    ch._try(req, 0.0, 0.0, boundary=True)
    return got[0] if got else None


def ref_leave_pass(clips, clip, rows, leaving) -> list[bool]:
    """Which leavers leave the two frozen steps (one pass in slot order, each seeing the
    removals before it), as the boundary does; ``rows``: rows 0 and 1."""
    a = len(clip)
    ch = _stage(clips, clip, [0.0] * a, [LEAVING if lv else ACTIVE for lv in leaving], rows, 2)
    removed: set[int] = set()
    for i in range(a):
        if leaving[i] and all(ch._row_support(ch.rows[r], removed | {i}) != ERR for r in (0, 1)):
            removed.add(i)
    return [i in removed for i in range(a)]


def ref_freeze_row1(clips, clip, priority, status, rows, rem, vote_act, window: int, *,
                    idle_step: float = 0.25, min_step: float = 0.02) -> dict:
    """Freezes step ``c + 1``: shares, votes and duration (the vote-weighted mean).

    ``rows``: the window rows 0 .. window (``present``, ``e``, ``adv``); ``rem``: each
    slot's motion time of its row-1 element not yet allotted; ``vote_act``: the activation
    each voter is heading for.

    Returns:
      ``dict(d, v, D, voted, clamped, rem)``.
    """
    ch = _stage(clips, clip, priority, status, rows, window, idle_step=idle_step,
                min_step=min_step, rem=rem)
    ch._vote_act = lambda i, t: float(vote_act[i])
    ch._freeze_row1(0.0)
    row = ch.rows[1]
    return dict(d=list(row.d), v=list(row.v), D=row.D, voted=row.voted, clamped=row.clamped,
                rem=[s.rem if s.req is not None else 0.0 for s in ch.slots])
