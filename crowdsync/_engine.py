"""The per-character frame step: state, commands, boundaries, outputs.

One character's state is a pytree of fixed-shape arrays (``A`` slots, ``K = nk + 1``
window rows). :func:`frame_step` applies one frame's commands, evaluates the frame's
outputs and advances time, crossing step boundaries. The crowd engine (``_crowd.py``)
batches it over characters; :func:`crowdsync.synchronize` runs it for one character, so
the two cannot disagree.

Time is kept relative to the current step (``u``), and the motion time of a cyclic clip
modulo its cycle, so precision does not degrade over long runs.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import _planner as pl
from ._algebra import Phase
from ._sequence import ELEMENT_DTYPE, LibraryArrays
from . import _warp
from ._weights import activation_cap, layered_weights, ramp_advance, weighted_duration

from ._codes import Footstep, SlotStatus

FREE, PENDING, ACTIVE, STOPPING, LEAVING = (int(x) for x in SlotStatus)
MAX_CROSSINGS = 8  # step boundaries crossed in one frame at most
_ELEM = ELEMENT_DTYPE  # bounded element indices (<= the library's max_length, checked there)
_AGE_MAX = 2**30


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Params:
    """Traced engine parameters (a sweep of these compiles nothing new).

    Attributes:
      idle_step: ``float[]`` duration of a step nobody votes on (s).
      min_step: ``float[]`` shortest step duration (s).
      max_start_delay: ``int32[]`` retries of a pending start; ``-1`` waits forever.
      tension: ``float[]`` cardinal spline tension in ``[0, 1)``.
      join_vote: ``bool[]`` an action that joins at a step's start (a boundary, or
        ``u = 0``) votes on that step, re-frozen with its vote (so a one-shot plays its
        own element durations); False (the paper's): the step keeps the duration frozen
        before the join (unless it had no vote or all its voters are leaving), and the
        joiner's vote first counts in the next one.
    """

    idle_step: jax.Array
    min_step: jax.Array
    max_start_delay: jax.Array
    tension: jax.Array
    join_vote: jax.Array


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class CharState:
    """One character (a leading ``N`` axis on every leaf in a crowd).

    Per slot (``[A]``): ``status`` int8 (FREE, PENDING, ACTIVE, STOPPING, LEAVING),
    ``clip`` int32, ``priority``/``fade_in``/``fade_out`` float, ``entry`` int8 (the entry
    rule's code, ``_planner.ENTRY_*``),
    ``ramp``/``slope`` float (activation ramp and its slope per real second),
    ``tried`` bool and ``retries`` int32 (pending tries), ``age`` int32 (frames since the
    request took effect, for queue order), ``t_prev``/``share_prev`` float and
    ``has_prev`` bool (the previous knot, step-relative, and the motion time since it),
    ``rem`` float, ``tau0`` float (knot sequence time at the start of the slot's segment
    in this step), ``seg0`` float (step-relative start of that segment).

    Per slot and row (``[A, K]``): ``elem`` int16 (bounded element index), ``present``,
    ``adv``, ``released`` bool.

    Frozen durations: ``dur`` float[2] (D_c, D_{c+1}), ``voted`` bool[2], ``clamped``
    bool[2], ``share`` float[A, 2].

    Time: ``u`` float[] character time since the start of step c. ``neutral_tau``
    float[] the neutral clip's sequence time (character time since the character was
    created or reset, wrapped to the neutral's cycle; 0 without a neutral clip).
    ``support_prev`` int8[] the last frame's support (footstep events). Only when recording (else None):
    ``planned`` bool[A, K] (slots that took part in planning each row), ``vote``
    float[A, 2] (the frozen votes),
    ``w_start``/``a_start`` float[A] blend weights and activations at the step start,
    ``fresh`` bool[A] the slot joined during this step, ``join_offset`` float[A] real time
    into the frame of the last join, ``join_failed`` int32[A] failed tries before it;
    ``plan_cand`` int8[A, K] the candidate phases when each row was planned (DS for
    non-participants), ``plan_rule`` int8[K] the rule used (0: not planned), ``plan_x``
    int8[K] rule 2's constraint phase. ``alive`` bool[] only in a crowd's state (the
    characters of its living population, ``crowdsync._population``; None for one
    character: the per-character step never sees it).
    """

    status: jax.Array
    clip: jax.Array
    priority: jax.Array
    fade_in: jax.Array
    fade_out: jax.Array
    entry: jax.Array
    ramp: jax.Array
    slope: jax.Array
    tried: jax.Array
    retries: jax.Array
    age: jax.Array
    elem: jax.Array
    present: jax.Array
    adv: jax.Array
    released: jax.Array
    dur: jax.Array
    voted: jax.Array
    clamped: jax.Array
    share: jax.Array
    t_prev: jax.Array
    share_prev: jax.Array
    has_prev: jax.Array
    rem: jax.Array
    tau0: jax.Array
    seg0: jax.Array
    u: jax.Array
    u_err: jax.Array
    neutral_tau: jax.Array
    support_prev: jax.Array
    planned: jax.Array | None = None
    vote: jax.Array | None = None
    w_start: jax.Array | None = None
    a_start: jax.Array | None = None
    fresh: jax.Array | None = None
    join_offset: jax.Array | None = None
    join_failed: jax.Array | None = None
    plan_cand: jax.Array | None = None
    plan_rule: jax.Array | None = None
    plan_x: jax.Array | None = None
    alive: jax.Array | None = None  # bool[] in a crowd's state (its living population); None per character


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Commands:
    """One frame's commands for one character (leading ``N`` in a crowd).

    Attributes:
      reset: ``bool[]``.
      stop: ``bool[A]``; ``stop_fade`` ``float[A]`` the stop's fade-out, ``< 0`` for the
        action's own.
      start: ``bool[A]`` with ``clip`` int32[A], ``priority``, ``fade_in``, ``fade_out``
        float[A] and ``entry`` int8[A] (the entry rule: 0 ``"first"``, 1 ``"best"``,
        2 ``"same"``).
      spawn, despawn: ``bool[]`` or None, read by the crowd only (its living
        population): a character enters (starts fresh) or leaves (cleared, dead).
    """

    reset: jax.Array
    stop: jax.Array
    stop_fade: jax.Array
    start: jax.Array
    clip: jax.Array
    priority: jax.Array
    fade_in: jax.Array
    fade_out: jax.Array
    entry: jax.Array
    spawn: jax.Array | None = None
    despawn: jax.Array | None = None


class StepRecord(NamedTuple):
    """The step that just ended (only produced when recording, for timelines).

    ``valid`` bool[]; ``offset`` float[] real time from the frame's start to the
    boundary; ``duration`` float[] (actual, character time); ``cut``/``reset`` (the step
    was cut short by an idle join / ended by a reset), ``clamped``/``voted`` bool[]; ``support`` int8[]; per slot ``present``, ``adv``, ``released``, ``planned``
    bool[A], ``clip``/``elem`` int32[A], ``phase`` int8[A], ``tau0``, ``seg0``, ``share``,
    ``vote``, ``weight``, ``activation`` float[A]; ``fresh`` bool[A] (joined in this step);
    ``priority`` float[A]; ``rule``/``constraint`` int8[] and ``candidate`` int8[A]: how the
    step was planned (rule 0: never planned, e.g. the first step).
    """

    valid: jax.Array
    offset: jax.Array
    duration: jax.Array
    cut: jax.Array
    reset: jax.Array
    clamped: jax.Array
    voted: jax.Array
    support: jax.Array
    present: jax.Array
    adv: jax.Array
    released: jax.Array
    planned: jax.Array
    clip: jax.Array
    elem: jax.Array
    phase: jax.Array
    tau0: jax.Array
    seg0: jax.Array
    share: jax.Array
    vote: jax.Array
    weight: jax.Array
    activation: jax.Array
    fresh: jax.Array
    priority: jax.Array
    rule: jax.Array
    constraint: jax.Array
    candidate: jax.Array


class Frame(NamedTuple):
    """One frame's outputs for one character (leading ``N`` in a crowd).

    Per slot (``[A]``): ``clip`` int32 (-1 where nothing plays), ``motion_time`` float
    (warped, seconds of clip time including the clip's tau0), ``weight`` float,
    ``activation`` float, ``phase`` int8 (DS where nothing plays), ``status`` int8
    (:class:`crowdsync.SlotStatus`),
    ``joined`` bool (joined this frame), ``dropped`` bool (a start dropped this frame).
    Per character: ``neutral`` float (the neutral clip's weight), ``neutral_time``
    float (the neutral clip's motion time in seconds of clip time, including its tau0:
    it advances with the character's clock, ``rate * dt`` per frame, from 0 when the
    character is created or reset, wrapped to the neutral's cycle (held at its end if
    it is not cyclic); 0 when the library has no neutral clip), ``support`` int8
    (released slots as DS), ``rate`` float (in use), ``footsteps`` int8 bit set
    (:class:`crowdsync.Footstep`: 1 left landed, 2 left lifted, 4 right landed, 8 right
    lifted), ``pending`` bool,
    ``released``/``clamped``/``overflow``/``cut``/``stop_ignored``/``rate_clamped`` bool
    (:func:`crowdsync.anomaly_flags` packs them, with ``dropped``, into :class:`crowdsync.Anomaly`),
    ``boundaries`` int32 (steps entered this frame). ``records`` holds the steps that
    ended this frame when recording (``MAX_CROSSINGS + 1`` rows), else None.
    """

    clip: jax.Array
    motion_time: jax.Array
    weight: jax.Array
    activation: jax.Array
    phase: jax.Array
    status: jax.Array
    joined: jax.Array
    dropped: jax.Array
    neutral: jax.Array
    neutral_time: jax.Array
    support: jax.Array
    rate: jax.Array
    footsteps: jax.Array
    pending: jax.Array
    released: jax.Array
    clamped: jax.Array
    overflow: jax.Array
    cut: jax.Array
    stop_ignored: jax.Array
    rate_clamped: jax.Array
    boundaries: jax.Array
    records: StepRecord | None = None
    join_offset: jax.Array | None = None
    join_failed: jax.Array | None = None


class _Flags(NamedTuple):
    joined: jax.Array  # bool[A]
    dropped: jax.Array  # bool[A]
    released: jax.Array
    clamped: jax.Array
    stop_ignored: jax.Array
    cut: jax.Array

    @staticmethod
    def zeros(a: int) -> "_Flags":
        f = jnp.zeros((), bool)
        return _Flags(jnp.zeros((a,), bool), jnp.zeros((a,), bool), f, f, f, f)

    def merge(self, other: "_Flags") -> "_Flags":
        return _Flags(*(x | y for x, y in zip(self, other)))


# --- construction ------------------------------------------------------------------------

def init_state(slots: int, window: int, params: Params, dtype=jnp.float32,
               record: bool = False) -> CharState:
    """A new idle character: ``T_0 = 0``, ``D_0 = D_1 = idle_step``, nothing playing."""
    a, k = slots, window + 1
    z = lambda *s: jnp.zeros(s, dtype)  # noqa: E731
    b = lambda *s: jnp.zeros(s, bool)  # noqa: E731
    idle = jnp.asarray(params.idle_step, dtype)
    return CharState(
        status=jnp.zeros((a,), jnp.int8), clip=jnp.zeros((a,), jnp.int32),
        priority=z(a), fade_in=z(a), fade_out=z(a), entry=jnp.zeros((a,), jnp.int8), ramp=z(a), slope=z(a),
        tried=b(a), retries=jnp.zeros((a,), jnp.int32), age=jnp.zeros((a,), jnp.int32),
        elem=jnp.zeros((a, k), _ELEM), present=b(a, k), adv=b(a, k), released=b(a, k),
        dur=jnp.stack([idle, idle]), voted=b(2), clamped=b(2),
        share=z(a, 2), t_prev=z(a), share_prev=z(a), has_prev=b(a),
        planned=b(a, k) if record else None, vote=z(a, 2) if record else None,
        rem=z(a), tau0=z(a), seg0=z(a), u=z(), u_err=z(), neutral_tau=z(), support_prev=jnp.zeros((), jnp.int8),
        w_start=z(a) if record else None, a_start=z(a) if record else None,
        fresh=b(a) if record else None, join_offset=z(a) if record else None,
        join_failed=jnp.zeros((a,), jnp.int32) if record else None,
        plan_cand=jnp.zeros((a, k), jnp.int8) if record else None,
        plan_rule=jnp.zeros((k,), jnp.int8) if record else None,
        plan_x=jnp.zeros((k,), jnp.int8) if record else None)


def no_commands(slots: int, dtype=jnp.float32) -> Commands:
    a = slots
    return Commands(reset=jnp.zeros((), bool), stop=jnp.zeros((a,), bool),
                    stop_fade=-jnp.ones((a,), dtype), start=jnp.zeros((a,), bool),
                    clip=jnp.zeros((a,), jnp.int32), priority=jnp.zeros((a,), dtype),
                    fade_in=jnp.zeros((a,), dtype), fade_out=jnp.zeros((a,), dtype),
                    entry=jnp.zeros((a,), jnp.int8))


# --- derived quantities ------------------------------------------------------------------

def _joined(s: CharState):
    return (s.status == ACTIVE) | (s.status == STOPPING) | (s.status == LEAVING)


def _phases(s: CharState, lib: LibraryArrays):
    return pl.phase_at(lib, s.clip[:, None], s.elem.astype(jnp.int32))


def _warp_now(s: CharState, lib: LibraryArrays, prm: Params, u):
    """Warped sequence time of every slot at step-relative time ``u`` (``float[A]``)."""
    n, cyclic, total = pl.clip_info(lib, s.clip)
    dc = s.dur[0]
    played = _played(s)
    has_prev = s.has_prev & (s.seg0 <= 0)
    # A next step that plays nothing of the slot (past the end of a non-cyclic clip) is
    # no neighbour: the last knot takes the one-sided secant, so a one-shot plays to its
    # end at its own pace instead of slowing to a stop while it fades out.
    has_next = s.present[:, 1] & (s.share[:, 1] > 0)
    bc = lambda x: jnp.broadcast_to(x, s.seg0.shape)  # noqa: E731
    # The 4-knot Hermite segment of _warp, elementwise (no stacked [A, 4] knot arrays).
    rel, _ = _warp._step_kernel(
        s.t_prev, s.seg0, bc(dc), bc(dc + s.dur[1]), -s.share_prev, jnp.zeros_like(played), played,
        played + s.share[:, 1], has_prev, has_next, jnp.asarray(prm.tension, s.u.dtype),
        bc(u))
    tau = s.tau0 + rel
    safe_total = jnp.where(total > 0, total, 1.0)
    tau = jnp.where(cyclic, jnp.mod(tau, safe_total), jnp.minimum(tau, total))
    return tau


def _played(s: CharState):
    """Motion time each slot plays in step c (a mid-step joiner only after its join)."""
    dc = s.dur[0]
    safe = jnp.where(dc > 0, dc, 1.0)
    return s.share[:, 0] * jnp.clip(1.0 - s.seg0 / safe, 0.0, 1.0)


def _effective(s: CharState, lib: LibraryArrays, tau):
    """Effective activation ``min(ramp, cap)`` and the cap (1 for cyclic clips)."""
    n, cyclic, total = pl.clip_info(lib, s.clip)
    cap = activation_cap(tau, total, s.fade_out, cyclic)
    joined = _joined(s)
    eff = jnp.where(joined & (s.status != LEAVING), jnp.minimum(s.ramp, cap), 0.0)
    return eff, cap


def _vote_activation(s: CharState, eff, cap):
    """Activations the voters are heading for.

    An active action heads for 1 (even while fading in), or for its cap if a non-cyclic
    clip is ending; a stopping one votes with its current value.
    """
    return jnp.where(s.status == STOPPING, eff, jnp.minimum(1.0, cap))


def _freeze_row(s: CharState, lib: LibraryArrays, prm: Params, j: int, eff, cap,
                rem_in, recompute_shares: bool = True):
    """Shares, votes and duration of window row ``j``."""
    n, cyclic, _ = pl.clip_info(lib, s.clip)
    e = s.elem[:, j].astype(jnp.int32)
    present = s.present[:, j]
    if recompute_shares:
        full = pl.duration_at(lib, s.clip, e, n, cyclic)
        m = jnp.where(s.adv[:, j], full, rem_in)
        cont = s.present[:, j + 1:] & ~s.adv[:, j + 1:]
        run = jnp.cumprod(cont.astype(jnp.int32), axis=1)
        count = 1 + jnp.sum(run, axis=1)
        d = jnp.where(present, m / count.astype(m.dtype), 0.0)
        rem_out = jnp.where(present, m - d, 0.0)
    else:
        d = s.share[:, j]
        rem_out = s.rem
    voters = present & (s.status != LEAVING) & _joined(s) & ~pl.past_end(e, n, cyclic)
    v, _ = layered_weights(s.priority, _vote_activation(s, eff, cap), voters)
    dur, voted = weighted_duration(v, d, prm.idle_step)
    clamped = dur < prm.min_step
    dur = jnp.maximum(dur, prm.min_step).astype(d.dtype)
    return d, v, dur, voted, clamped, rem_out


def _set_col(x, j, col):
    return x.at[:, j].set(col)


# --- joins -------------------------------------------------------------------------------

def _try_pending(s: CharState, lib: LibraryArrays, prm: Params, eligible, f, uj):
    """Tries the eligible pending requests in queue order, each seeing the previous joins.

    Args:
      eligible: ``bool[A]`` requests to try now.
      f: ``float[]`` progress in step c at which they would join.
      uj: ``float[]`` step-relative join time.

    Returns:
      ``(state, joined bool[A], dropped bool[A])``.
    """
    a, k = s.elem.shape
    order = jnp.lexsort((jnp.arange(a), -s.age)).astype(jnp.int32)

    def one(q, c):
        s, joined, dropped = c
        i = order[q]
        go = eligible[i] & (s.status[i] == PENDING)
        comb = pl.row_combination(_phases(s, lib), s.present, s.released)
        e0, ok = pl.choose_entry(lib, s.clip[i], s.entry[i], comb)
        join = go & ok
        fail = go & ~ok
        rd = jnp.where(s.tried[i], s.retries[i] + 1, 0)
        drop = fail & (prm.max_start_delay >= 0) & (rd >= prm.max_start_delay)
        s = _join(s, lib, i, e0, f, uj, join)
        if s.fresh is not None:
            failed = jnp.where(s.tried[i], s.retries[i] + 1, 0)
            s = dataclasses.replace(
                s, fresh=s.fresh.at[i].set(s.fresh[i] | join),
                join_failed=s.join_failed.at[i].set(jnp.where(join, failed, s.join_failed[i])))
        s = dataclasses.replace(
            s,
            tried=s.tried.at[i].set(s.tried[i] | go),
            retries=s.retries.at[i].set(jnp.where(fail, rd, s.retries[i])),
            status=s.status.at[i].set(jnp.where(drop, jnp.int8(FREE), s.status[i])))
        return s, joined.at[i].set(join), dropped.at[i].set(drop)

    z = jnp.zeros((a,), bool)
    return jax.lax.fori_loop(0, a, one, (s, z, z))


def _join(s: CharState, lib: LibraryArrays, i, e0, f, uj, do):
    """Slot ``i`` joins at element ``e0`` and progress ``f`` (no-op where not ``do``)."""
    k = s.elem.shape[1]
    clip = s.clip[i]
    n, cyclic, _ = pl.clip_info(lib, clip)
    rows = pl.entry_rows(lib, clip, e0, k)
    l0 = pl.duration_at(lib, clip, rows[0], n, cyclic)
    l1 = pl.duration_at(lib, clip, rows[1], n, cyclic)
    tau = pl.start_at(lib, clip, e0) + f * l0
    fi = s.fade_in[i]
    instant = fi <= 0
    safe_fi = jnp.where(instant, 1.0, fi)
    upd = lambda x, v: x.at[i].set(jnp.where(do, v, x[i]))  # noqa: E731
    ones = jnp.ones((k,), bool)
    return dataclasses.replace(
        s,
        status=upd(s.status, jnp.int8(ACTIVE)),
        elem=upd(s.elem, rows.astype(_ELEM)), present=upd(s.present, ones), adv=upd(s.adv, ones),
        released=upd(s.released, ~ones),
        # (``planned`` is kept: it records which slots took part in planning each row,
        # and the candidates, rule and constraint recorded with it describe that planning.)
        ramp=upd(s.ramp, jnp.where(instant, 1.0, 0.0).astype(s.ramp.dtype)),
        slope=upd(s.slope, jnp.where(instant, 0.0, 1.0 / safe_fi).astype(s.slope.dtype)),
        tau0=upd(s.tau0, tau.astype(s.tau0.dtype)), seg0=upd(s.seg0, uj.astype(s.seg0.dtype)),
        has_prev=upd(s.has_prev, jnp.zeros((), bool)),
        share=upd(s.share, jnp.stack([l0, l1]).astype(s.share.dtype)),
        vote=None if s.vote is None else upd(s.vote, jnp.zeros((2,), s.vote.dtype)),
        rem=upd(s.rem, jnp.zeros((), s.rem.dtype)),
        share_prev=upd(s.share_prev, jnp.zeros((), s.share_prev.dtype)))


def _refreeze(s: CharState, lib: LibraryArrays, prm: Params, rows: tuple[int, ...], eff, cap):
    """Re-freezes durations of steps that had no vote, now that someone joined at f = 0."""
    for j in rows:
        _, v, dur, voted, clamped, _ = _freeze_row(s, lib, prm, j, eff, cap, s.rem,
                                                    recompute_shares=False)
        s = dataclasses.replace(s, vote=None if s.vote is None else _set_col(s.vote, j, v),
                                dur=s.dur.at[j].set(dur),
                                voted=s.voted.at[j].set(voted),
                                clamped=s.clamped.at[j].set(clamped))
    return s


# --- the boundary ----------------------------------------------------------------------

def step_record(s: CharState, lib: LibraryArrays, duration, cut) -> StepRecord:
    """A record of the current step (row 0) as it stands (recording states only)."""
    phases0 = _phases(s, lib)[:, 0]
    return StepRecord(
        valid=jnp.ones((), bool), offset=jnp.zeros((), s.u.dtype), duration=duration, cut=cut,
        reset=jnp.zeros((), bool), clamped=s.clamped[0], voted=s.voted[0],
        support=pl.combine_slots(phases0, s.present[:, 0] & ~s.released[:, 0]),
        present=s.present[:, 0], adv=s.adv[:, 0], released=s.released[:, 0],
        planned=s.planned[:, 0], clip=s.clip, elem=s.elem[:, 0].astype(jnp.int32), phase=phases0,
        tau0=s.tau0, seg0=s.seg0, share=s.share[:, 0], vote=s.vote[:, 0],
        weight=s.w_start, activation=s.a_start, fresh=s.fresh, priority=s.priority,
        rule=s.plan_rule[0], constraint=s.plan_x[0], candidate=s.plan_cand[:, 0])


def boundary(s: CharState, lib: LibraryArrays, prm: Params, cut, record: bool):
    """Ends step c (at ``u = D_c``, or at ``u`` when ``cut``) and enters step c+1.

    Returns:
      ``(state, flags, record)``: ``record`` describes the step that ended (None unless
      ``record``).
    """
    a, k = s.elem.shape
    n, cyclic, total = pl.clip_info(lib, s.clip)
    dtype = s.u.dtype
    joined0 = _joined(s)
    dc = s.dur[0]
    d_actual = jnp.where(cut, jnp.minimum(s.u, dc), dc)
    # Motion time reached at the boundary (a cut ends the linear segment early).
    seg_len = jnp.where(dc - s.seg0 > 0, dc - s.seg0, 1.0)
    frac = jnp.where(cut, jnp.clip((d_actual - s.seg0) / seg_len, 0.0, 1.0), 1.0)
    played = _played(s) * frac
    rec = step_record(s, lib, d_actual, cut) if record else None

    shift = lambda x, fill: jnp.concatenate([x[:, 1:], jnp.full_like(x[:, :1], fill)], 1)  # noqa: E731
    elem = shift(s.elem, 0)
    present = shift(s.present, False)
    adv = shift(s.adv, False)
    released = shift(s.released, False)
    planned = None if s.planned is None else shift(s.planned, False)
    start_e = pl.start_at(lib, s.clip, elem[:, 0].astype(jnp.int32))
    tau_lin = s.tau0 + played
    safe_total = jnp.where(total > 0, total, 1.0)
    tau_lin = jnp.where(cyclic, jnp.mod(tau_lin, safe_total), jnp.minimum(tau_lin, total))
    tau0 = jnp.where(present[:, 0] & adv[:, 0], start_e, tau_lin).astype(dtype)
    s = dataclasses.replace(
        s, elem=elem, present=present, adv=adv, released=released, planned=planned,
        tau0=tau0, seg0=jnp.zeros_like(s.seg0),
        has_prev=s.present[:, 0] & present[:, 0] & (d_actual - s.seg0 > 0),
        t_prev=(s.seg0 - d_actual).astype(dtype), share_prev=played.astype(dtype),
        dur=jnp.stack([s.dur[1], s.dur[1]]), voted=jnp.stack([s.voted[1], jnp.zeros((), bool)]),
        clamped=jnp.stack([s.clamped[1], jnp.zeros((), bool)]),
        share=jnp.stack([s.share[:, 1], jnp.zeros_like(s.share[:, 1])], 1),
        vote=None if s.vote is None else jnp.stack([s.vote[:, 1], jnp.zeros_like(s.vote[:, 1])], 1),
        u=jnp.where(cut, jnp.zeros_like(s.u), jnp.maximum(s.u - dc, 0.0)),
        u_err=jnp.where(cut, jnp.zeros_like(s.u), s.u_err + jnp.minimum(s.u - dc, 0.0)),
        fresh=None if s.fresh is None else jnp.zeros_like(s.fresh),
        plan_cand=None if s.plan_cand is None else shift(s.plan_cand, 0),
        plan_rule=None if s.plan_rule is None else shift(s.plan_rule[None], 0)[0],
        plan_x=None if s.plan_x is None else shift(s.plan_x[None], 0)[0])

    # Activations at the boundary's own time; zero activation -> leaving.
    eff, cap = _effective(s, lib, s.tau0)
    # A stopping action leaves when its activation is 0; an active one only when its
    # clip's end caps it to 0 (not while it fades in from 0).
    newly = ((s.status == STOPPING) & (eff <= 0)) | ((s.status == ACTIVE) & (cap <= 0))
    status = jnp.where(newly, jnp.int8(LEAVING), s.status)
    keep_rows = jnp.arange(k) < 2
    present = s.present & (~newly[:, None] | keep_rows[None, :])
    s = dataclasses.replace(s, status=status, present=present)
    leaving = s.status == LEAVING
    left = pl.leave_pass(_phases(s, lib), s.present, s.released, leaving)
    clear = left[:, None]
    s = dataclasses.replace(
        s, status=jnp.where(left, jnp.int8(FREE), s.status),
        present=s.present & ~clear, adv=s.adv & ~clear, released=s.released & ~clear)
    # (``planned`` is kept: a timeline reports which slots took part in planning a step,
    # including a leaver that has left it since.)
    replan = jnp.any(newly) | jnp.any(left)
    leaving = s.status == LEAVING

    def plan(j, c):
        s, any_released = c
        do = replan | (j == k - 1)
        col = lambda x: jax.lax.dynamic_index_in_dim(x, j - 1, 1, keepdims=False)  # noqa: E731
        part = col(s.present) & ~leaving
        e, advj, rel, (rule, x, cand) = pl.plan_row(lib, s.clip, s.priority, col(s.elem).astype(jnp.int32), part, n, cyclic)
        put = lambda x, v: jax.lax.dynamic_update_index_in_dim(  # noqa: E731
            x, jnp.where(do, v, jax.lax.dynamic_index_in_dim(x, j, 1, keepdims=False)), j, 1)
        s = dataclasses.replace(
            s, elem=put(s.elem, jnp.where(part, e, 0).astype(_ELEM)), present=put(s.present, part),
            adv=put(s.adv, advj), released=put(s.released, rel),
            planned=None if s.planned is None else put(s.planned, part))
        if s.plan_cand is not None:
            put0 = lambda x, v: x.at[j].set(jnp.where(do, v, x[j]))  # noqa: E731
            s = dataclasses.replace(s, plan_cand=put(s.plan_cand, cand),
                                    plan_rule=put0(s.plan_rule, rule.astype(jnp.int8)),
                                    plan_x=put0(s.plan_x, x))
        return s, any_released | (do & jnp.any(rel))

    s, any_released = jax.lax.fori_loop(2, k, plan, (s, jnp.zeros((), bool)))

    # Pending starts, queue order, at f = 0.
    pending = s.status == PENDING
    idle = ~jnp.any(s.present[:, 0] & (s.status != LEAVING) & _joined(s))
    s, joined, dropped = _try_pending(s, lib, prm, pending, jnp.zeros((), dtype), jnp.zeros((), dtype))
    eff, cap = _effective(s, lib, s.tau0)
    # Beyond the paper (which names only a step without votes): a step whose voters are all
    # leaving is re-frozen too, so a joiner is not squeezed into their pace; with
    # ``join_vote`` every step an action joins at its start is (nothing of it has been
    # played yet), so a one-shot is not squeezed into the others' element durations.
    redo = (~s.voted[0] | idle | prm.join_vote) & jnp.any(joined)
    s = jax.tree_util.tree_map(lambda new, old: jnp.where(redo, new, old),
                               _refreeze(s, lib, prm, (0,), eff, cap), s)
    d, v, dur, voted, clamped, rem = _freeze_row(s, lib, prm, 1, eff, cap, s.rem)
    clamped_now = clamped | (s.clamped[0] & redo)
    s = dataclasses.replace(
        s, share=_set_col(s.share, 1, d), vote=None if s.vote is None else _set_col(s.vote, 1, v), rem=rem,
        dur=s.dur.at[1].set(dur), voted=s.voted.at[1].set(voted),
        clamped=s.clamped.at[1].set(clamped))
    if record:
        w, _ = layered_weights(s.priority, eff, _joined(s) & s.present[:, 0])
        s = dataclasses.replace(s, w_start=w, a_start=eff)
    flags = _Flags(joined=joined, dropped=dropped, released=any_released,
                   clamped=clamped_now, stop_ignored=jnp.zeros((), bool), cut=cut)
    return s, flags, rec


# --- commands ------------------------------------------------------------------------------

def _reset(s: CharState, prm: Params):
    a, k = s.elem.shape
    fresh = init_state(a, k - 1, prm, s.u.dtype, record=s.w_start is not None)
    dropped = s.status == PENDING
    return fresh, dropped


def apply_commands(s: CharState, cmd: Commands, lib: LibraryArrays, prm: Params, record: bool):
    """Resets, then stops, then starts (slot order), then first tries.

    Returns:
      ``(state, flags, cut, reset_record)``: ``cut`` is True when an idle character must
      end its step now (the advance loop's first boundary); ``reset_record`` (recording
      only) is the step a reset ended.
    """
    a, k = s.elem.shape
    dtype = s.u.dtype
    flags = _Flags.zeros(a)
    # Resets (a reset ends the current step where it stands).
    reset_rec = None
    if record:
        reset_rec = step_record(s, lib, jnp.minimum(s.u, s.dur[0]), jnp.zeros((), bool))._replace(
            valid=cmd.reset, reset=cmd.reset)
    fresh, dropped_r = _reset(s, prm)
    s = jax.tree_util.tree_map(lambda x, y: jnp.where(cmd.reset, x, y), fresh, s)
    dropped = cmd.reset & dropped_r

    # Stops.
    tau = _warp_now(s, lib, prm, s.u)
    eff, _ = _effective(s, lib, tau)
    st = cmd.stop
    cancel = st & (s.status == PENDING)
    ignored = st & ((s.status == FREE) | (s.status == STOPPING) | (s.status == LEAVING))
    begin = st & (s.status == ACTIVE)
    fo = jnp.where(cmd.stop_fade >= 0, cmd.stop_fade, s.fade_out)
    instant = fo <= 0
    safe_fo = jnp.where(instant, 1.0, fo)
    s = dataclasses.replace(
        s,
        status=jnp.where(cancel, jnp.int8(FREE), jnp.where(begin, jnp.int8(STOPPING), s.status)),
        ramp=jnp.where(begin, jnp.where(instant, 0.0, eff), s.ramp).astype(dtype),
        slope=jnp.where(begin, jnp.where(instant, 0.0, -1.0 / safe_fo), s.slope).astype(dtype))
    dropped = dropped | cancel

    # Starts.
    new = cmd.start & (s.status == FREE)
    busy = cmd.start & (s.status != FREE)
    upd = lambda x, v: jnp.where(new, v, x)  # noqa: E731
    s = dataclasses.replace(
        s, status=upd(s.status, jnp.int8(PENDING)), clip=upd(s.clip, cmd.clip),
        priority=upd(s.priority, cmd.priority), fade_in=upd(s.fade_in, cmd.fade_in),
        fade_out=upd(s.fade_out, cmd.fade_out), entry=upd(s.entry, cmd.entry),
        tried=upd(s.tried, False), retries=upd(s.retries, 0), age=upd(s.age, 0))
    dropped = dropped | busy

    # First tries.
    idle = ~jnp.any(s.present[:, 0] & (s.status != LEAVING) & _joined(s))
    any_new = jnp.any(new)
    do_cut = any_new & idle & (s.u > 0)
    at_start = any_new & idle & (s.u <= 0)
    n, cyclic, _ = pl.clip_info(lib, s.clip)
    # Idle at u == 0: try at f = 0; busy: cyclic clips at once at f = u / D_c. (An idle
    # character at u > 0 is cut instead: the first boundary of the advance loop.)
    eligible = new & ~do_cut & (at_start | cyclic)
    dc = s.dur[0]
    f = jnp.where(at_start, 0.0, jnp.clip(s.u / jnp.where(dc > 0, dc, 1.0), 0.0, 1.0)).astype(dtype)
    s2, joined, dropped_t = _try_pending(s, lib, prm, eligible, f, jnp.where(at_start, 0.0, s.u).astype(dtype))
    eff2, cap2 = _effective(s2, lib, s2.tau0)
    # A join at u = 0 re-freezes the step and the next with its vote if the step had
    # none (or with ``join_vote``).
    refreeze = (at_start | ((s.u <= 0) & (~s2.voted[0] | prm.join_vote))) & jnp.any(joined)
    s3 = _refreeze(s2, lib, prm, (0, 1), eff2, cap2)
    s3 = dataclasses.replace(s3, rem=jnp.where(joined, 0.0, s3.rem).astype(dtype))
    s = jax.tree_util.tree_map(lambda x, y: jnp.where(refreeze, x, y), s3, s2)
    if record:
        w, _ = layered_weights(s.priority, eff2, _joined(s) & s.present[:, 0])
        s = dataclasses.replace(
            s, w_start=jnp.where(at_start, w, jnp.where(joined, 0.0, s.w_start)),
            a_start=jnp.where(at_start, eff2, jnp.where(joined, 0.0, s.a_start)))
    flags = flags._replace(joined=joined, dropped=dropped | dropped_t,
                           clamped=refreeze & jnp.any(s.clamped), stop_ignored=jnp.any(ignored))
    return s, flags, do_cut, reset_rec


def _empty_record(s: CharState, lib: LibraryArrays) -> StepRecord:
    a = s.elem.shape[0]
    dtype = s.u.dtype
    zf = jnp.zeros((a,), dtype)
    zb = jnp.zeros((a,), bool)
    f0 = jnp.zeros((), bool)
    return StepRecord(valid=f0, offset=jnp.zeros((), dtype), duration=jnp.zeros((), dtype),
                      cut=f0, reset=f0, clamped=f0, voted=f0, support=jnp.zeros((), jnp.int8),
                      present=zb, adv=zb, released=zb, planned=zb, clip=s.clip,
                      elem=jnp.zeros((a,), jnp.int32), phase=jnp.zeros((a,), jnp.int8),
                      tau0=zf, seg0=zf, share=zf, vote=zf, weight=zf, activation=zf, fresh=zb,
                      priority=zf, rule=jnp.zeros((), jnp.int8), constraint=jnp.zeros((), jnp.int8),
                      candidate=jnp.zeros((a,), jnp.int8))


# --- evaluation and advance -----------------------------------------------------------------

def evaluate(s: CharState, lib: LibraryArrays, prm: Params, clip_tau0):
    """Per-slot outputs at the current time (``clip_tau0``: ``float[C]`` the clips' tau0)."""
    tau = _warp_now(s, lib, prm, jnp.minimum(s.u, s.dur[0]))
    eff, _ = _effective(s, lib, tau)
    plays = _joined(s) & s.present[:, 0]
    w, neutral = layered_weights(s.priority, eff, plays)
    phases = jnp.where(s.present[:, 0], pl.phase_at(lib, s.clip, s.elem[:, 0].astype(jnp.int32)), pl.DS)
    support = pl.combine_slots(phases, s.present[:, 0] & ~s.released[:, 0])
    motion = tau + jnp.take(clip_tau0, jnp.clip(s.clip, 0, clip_tau0.shape[0] - 1), mode="clip")
    return dict(clip=jnp.where(plays, s.clip, -1), motion_time=jnp.where(plays, motion, 0.0),
                weight=w, activation=jnp.where(plays, eff, 0.0), phase=phases, neutral=neutral,
                support=support)


def _advance_neutral(s: CharState, lib: LibraryArrays, h_char):
    """The neutral clip's sequence time ``h_char`` of character time later (wrapped)."""
    _, cyclic, total = pl.clip_info(lib, lib.neutral)
    t = s.neutral_tau + h_char
    safe = jnp.where(total > 0, total, 1.0)
    t = jnp.where(cyclic, jnp.mod(t, safe), jnp.minimum(t, total))
    return dataclasses.replace(s, neutral_tau=jnp.where(lib.neutral >= 0, t, 0.0).astype(s.neutral_tau.dtype))


def _advance_time(s: CharState, h_char, h_real):
    # Compensated (TwoSum) accumulation: the low bits that u + h loses to rounding are
    # carried in u_err and added back next time, so the step clock does not drift.
    y = h_char + s.u_err
    t = s.u + y
    bp = t - s.u
    err = (s.u - (t - bp)) + (y - bp)
    return dataclasses.replace(s, u=t, u_err=err, ramp=ramp_advance(s.ramp, s.slope, h_real))


def advance(s: CharState, lib: LibraryArrays, prm: Params, dt, rate, cut, record: bool, first=0):
    """Advances one frame: real time ``dt``, character time ``rate * dt``.

    One loop handles every boundary of the frame: first the idle cut (at zero time) if
    ``cut``, then up to ``MAX_CROSSINGS`` step ends; time left over after that is carried
    in ``u`` (flagged as overflow).

    Returns:
      ``(state, flags, crossings int32[], overflow bool[], records)``; the records of
      the boundaries start at row ``first``.
    """
    a = s.elem.shape[0]
    dtype = s.u.dtype
    left = (rate * dt).astype(dtype)
    s = _advance_neutral(s, lib, left)
    recs0 = None
    if record:
        proto = _empty_record(s, lib)
        recs0 = jax.tree_util.tree_map(lambda x: jnp.zeros((MAX_CROSSINGS + 1,) + x.shape, x.dtype), proto)

    def cond(c):
        s, left, count, _, _, _, cut = c
        return cut | ((count < MAX_CROSSINGS) & (s.dur[0] - s.u <= left))

    def body(c):
        s, left, count, flags, recs, elapsed, cut = c
        h = jnp.where(cut, 0.0, jnp.maximum(s.dur[0] - s.u, 0.0)).astype(dtype)
        s = _advance_time(s, h, h / rate)
        elapsed = elapsed + h / rate
        idx = first + count + (~cut & flags.cut).astype(jnp.int32)
        s, fl, rec = boundary(s, lib, prm, cut, record)
        if record:
            s = dataclasses.replace(s, join_offset=jnp.where(fl.joined, elapsed, s.join_offset).astype(dtype))
            rec = rec._replace(offset=elapsed.astype(dtype))
            recs = jax.tree_util.tree_map(lambda buf, x: buf.at[idx].set(x), recs, rec)
        return (s, left - h, count + (~cut).astype(jnp.int32), flags.merge(fl), recs, elapsed,
                jnp.zeros((), bool))

    init = (s, left, jnp.zeros((), jnp.int32), _Flags.zeros(a), recs0, jnp.zeros((), dtype),
            jnp.asarray(cut, bool))
    s, left, count, flags, recs, _, _ = jax.lax.while_loop(cond, body, init)
    overflow = s.dur[0] - s.u <= left  # would need another crossing: carried in u
    s = _advance_time(s, left, left / rate)
    s = dataclasses.replace(s, age=jnp.minimum(s.age + 1, _AGE_MAX))
    return s, flags, count, overflow, recs


def sanitize_rate(rate, dtype):
    """Clamps a rate that is not finite and positive inside jit (flagged, never raised)."""
    rate = jnp.asarray(rate, dtype)
    bad = ~(jnp.isfinite(rate) & (rate > 0))
    fixed = jnp.where(jnp.isnan(rate), 1.0, jnp.clip(rate, 1e-3, 1e3))
    return jnp.where(bad, fixed, rate).astype(dtype), bad


def _footsteps(prev, now):
    def on(s):
        ds, ls, rs = (jnp.int8(p) for p in (Phase.DS, Phase.LS, Phase.RS))
        left = (s == ds) | (s == ls)
        right = (s == ds) | (s == rs)
        return left, right
    pl_, pr = on(prev)
    nl, nr = on(now)
    bit = lambda x, f: x.astype(jnp.int8) * jnp.int8(f)  # noqa: E731
    bits = (bit(nl & ~pl_, Footstep.LEFT_LANDED) + bit(pl_ & ~nl, Footstep.LEFT_LIFTED)
            + bit(nr & ~pr, Footstep.RIGHT_LANDED) + bit(pr & ~nr, Footstep.RIGHT_LIFTED))
    return bits.astype(jnp.int8)


def frame_step(s: CharState, cmd: Commands, lib: LibraryArrays, prm: Params, clip_tau0,
               dt, rate, record: bool = False):
    """One frame for one character: commands at the frame's start, advance, outputs.

    Commands take effect at the frame's start time ``t``; the outputs are evaluated at
    the frame's end, ``t + dt``.

    Args:
      s: the character's state.
      cmd: this frame's commands.
      lib: the clip library arrays (shared).
      prm: engine parameters.
      clip_tau0: ``float[C]`` each clip's tau0 (added to reported motion times).
      dt: ``float[]`` real seconds to advance after this frame's outputs.
      rate: ``float[]`` playback rate (character time per real time).
      record: also return the steps that ended (static).

    Returns:
      ``(state, Frame)``.
    """
    dtype = s.u.dtype
    rate, rate_bad = sanitize_rate(rate, dtype)
    s, cflags, cut, reset_rec = apply_commands(s, cmd, lib, prm, record)
    if record:
        s = dataclasses.replace(s, join_offset=jnp.zeros_like(s.join_offset))
    s, aflags, count, overflow, recs = advance(s, lib, prm, jnp.asarray(dt, dtype), rate, cut, record,
                                               first=cmd.reset.astype(jnp.int32))
    flags = cflags.merge(aflags)
    records = None
    if record:
        # Row 0 holds the step a reset ended (a reset leaves u = 0: no cut that frame).
        recs = jax.tree_util.tree_map(lambda buf, r: jnp.where(cmd.reset, buf.at[0].set(r), buf),
                                      recs, reset_rec)
        n_rec = count + flags.cut.astype(jnp.int32) + cmd.reset.astype(jnp.int32)
        records = recs._replace(valid=jnp.arange(MAX_CROSSINGS + 1) < n_rec)
    return _finish(s, lib, prm, clip_tau0, rate, rate_bad, flags, count, overflow, records)


def quiet_step(s: CharState, lib: LibraryArrays, prm: Params, clip_tau0, dt, rate):
    """:func:`frame_step` for a frame with no command and no step boundary.

    The crowd engine runs this cheap path for every character, and the full frame step
    only for the characters that have commands or cross a boundary; for the others both
    compute the same operations, so the results are identical.
    """
    dtype = s.u.dtype
    rate, rate_bad = sanitize_rate(rate, dtype)
    left = (rate * jnp.asarray(dt, dtype)).astype(dtype)
    s = _advance_neutral(s, lib, left)
    s = _advance_time(s, left, left / rate)
    s = dataclasses.replace(s, age=jnp.minimum(s.age + 1, _AGE_MAX))
    a = s.elem.shape[0]
    return _finish(s, lib, prm, clip_tau0, rate, rate_bad, _Flags.zeros(a), jnp.zeros((), jnp.int32),
                   jnp.zeros((), bool), None)


def needs_full_step(s: CharState, cmd: Commands, dt, rate):
    """Whether a frame has commands or crosses a step boundary (else :func:`quiet_step`)."""
    dtype = s.u.dtype
    rate, _ = sanitize_rate(rate, dtype)
    left = (rate * jnp.asarray(dt, dtype)).astype(dtype)
    has_cmd = cmd.reset | jnp.any(cmd.stop) | jnp.any(cmd.start)
    return has_cmd | (s.dur[0] - s.u <= left)


def _finish(s, lib, prm, clip_tau0, rate, rate_bad, flags, count, overflow, records):
    out = evaluate(s, lib, prm, clip_tau0)
    footsteps = _footsteps(s.support_prev, out["support"])
    s = dataclasses.replace(s, support_prev=out["support"])
    nid = jnp.clip(lib.neutral, 0, clip_tau0.shape[0] - 1)
    neutral_time = jnp.where(lib.neutral >= 0, s.neutral_tau + jnp.take(clip_tau0, nid, mode="clip"), 0.0)
    frame = Frame(
        clip=out["clip"], motion_time=out["motion_time"], weight=out["weight"],
        activation=out["activation"], phase=out["phase"], status=s.status,
        joined=flags.joined, dropped=flags.dropped, neutral=out["neutral"],
        neutral_time=neutral_time.astype(s.u.dtype), support=out["support"], rate=rate, footsteps=footsteps,
        pending=pl._unrolled(jnp.logical_or, s.status == PENDING, 0), released=flags.released,
        clamped=flags.clamped, overflow=overflow, cut=flags.cut, stop_ignored=flags.stop_ignored,
        rate_clamped=rate_bad, boundaries=count + flags.cut.astype(jnp.int32), records=records,
        join_offset=s.join_offset, join_failed=s.join_failed)
    return s, frame
