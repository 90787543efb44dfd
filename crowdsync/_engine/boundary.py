"""The step boundary: shift the window, leave, plan the new row, join pending starts, freeze.

:func:`boundary` ends the current step and enters the next. The joins
(:func:`_try_pending`) and the freezing of a row's shares, votes and duration
(:func:`_freeze_row`) are also used by the commands (a first try joins at once).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from . import planner as pl
from .clips import LibraryArrays
from .evaluate import effective, joined_mask, played_tau, slot_phases, wrap_step
from .state import ACTIVE, ELEM, FREE, LEAVING, PENDING, STOPPING, CharState, Params, StepFlags, StepRecord
from .weights import layered_weights, weighted_duration

# --- freezing ----------------------------------------------------------------------------

def _vote_activation(s: CharState, eff, cap):
    """Activations the voters are heading for.

    An active action heads for 1 (even while fading in), or for its cap if a non-cyclic
    clip is ending; a stopping one votes with its current value.
    """
    return jnp.where(s.status == STOPPING, eff, jnp.minimum(1.0, cap))


def freeze_row(s: CharState, lib: LibraryArrays, prm: Params, j: int, eff, cap,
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
    # A held element (rules 2-3, a join's hold) casts no vote while an advancing action
    # votes: it plays its share in the step the advancing elements set.
    can = present & (s.status != LEAVING) & joined_mask(s) & ~pl.past_end(e, n, cyclic)
    advancing = can & s.adv[:, j]
    voters = jnp.where(jnp.any(advancing), advancing, can)
    v, _ = layered_weights(s.priority, _vote_activation(s, eff, cap), voters)
    dur, voted = weighted_duration(v, d, prm.idle_step)
    clamped = dur < prm.min_step
    dur = jnp.maximum(dur, prm.min_step).astype(d.dtype)
    return d, v, dur, voted, clamped, rem_out


def _set_col(x, j, col):
    return x.at[:, j].set(col)


# --- joins -------------------------------------------------------------------------------

def try_pending(s: CharState, lib: LibraryArrays, prm: Params, eligible, f, uj, hold_ok,
                row1_frozen: bool):
    """Tries the eligible pending requests in queue order, each seeing the previous joins.

    Args:
      eligible: ``bool[A]`` requests to try now.
      f: ``float[]`` progress in step c at which they would join.
      uj: ``float[]`` step-relative join time.
      hold_ok: ``bool[]`` the joins are at the step's start and its frozen duration stays:
        a joiner's entry element longer than ``prm.join_rate`` times it is held
        (:func:`crowdsync._engine.planner.hold_count`).
      row1_frozen (static): row 1's shares are frozen already (a first try), else they
        are frozen after the tries (boundary work).

    Returns:
      ``(state, joined bool[A], dropped bool[A])``.
    """
    a, k = s.elem.shape
    order = pl.stable_order(-s.age)  # the oldest request first, ties to the lower slot

    def one(q, c):
        s, joined, dropped = c
        i = order[q]
        go = eligible[i] & (s.status[i] == PENDING)
        comb = pl.row_combination(slot_phases(s, lib), s.present, s.released)
        dc = s.dur[0]
        e0, ok = pl.choose_entry(lib, s.clip[i], s.entry[i], comb, dc, prm.join_rate, hold_ok)
        m = pl.hold_count(lib, s.clip[i], e0, dc, prm.join_rate, hold_ok, k)
        join = go & ok
        fail = go & ~ok
        rd = jnp.where(s.tried[i], s.retries[i] + 1, 0)
        drop = fail & (prm.max_start_delay >= 0) & (rd >= prm.max_start_delay)
        s = join_slot(s, lib, i, e0, f, uj, join, m, row1_frozen)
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


def join_slot(s: CharState, lib: LibraryArrays, i, e0, f, uj, do, m=1, row1_frozen: bool = True):
    """Slot ``i`` joins at element ``e0`` and progress ``f`` (no-op where not ``do``).

    ``m``: the rows its entry element is shown in (``m - 1`` holds, a join at ``f = 0``):
    each of them plays ``L[e0] / m`` (row 0 exactly, the next as the share rule divides what
    is left); ``row1_frozen`` (static): row 1's share is set here (else boundary work
    freezes it from ``rem``).
    """
    k = s.elem.shape[1]
    clip = s.clip[i]
    n, cyclic, _ = pl.clip_info(lib, clip)
    m = jnp.asarray(m, jnp.int32)
    rows = pl.entry_rows(lib, clip, e0, k, m)
    adv = (jnp.arange(k) == 0) | (jnp.arange(k) >= m)
    full0 = pl.duration_at(lib, clip, rows[0], n, cyclic)
    held = m > 1
    l0 = jnp.where(held, full0 / m.astype(full0.dtype), full0)
    rest = full0 - l0
    l1 = jnp.where(held, rest / jnp.maximum(m - 1, 1).astype(full0.dtype),
                   pl.duration_at(lib, clip, rows[1], n, cyclic))
    rem = jnp.where(held, rest - l1 if row1_frozen else rest, 0.0)
    tau = pl.start_at(lib, clip, e0) + f * full0
    fi = s.fade_in[i]
    instant = fi <= 0
    safe_fi = jnp.where(instant, 1.0, fi)
    upd = lambda x, v: x.at[i].set(jnp.where(do, v, x[i]))  # noqa: E731
    ones = jnp.ones((k,), bool)
    return dataclasses.replace(
        s,
        status=upd(s.status, jnp.int8(ACTIVE)),
        elem=upd(s.elem, rows.astype(ELEM)), present=upd(s.present, ones), adv=upd(s.adv, adv),
        released=upd(s.released, ~ones),
        # (``planned`` is kept: it records which slots took part in planning each row,
        # and the candidates, rule and constraint recorded with it describe that planning.)
        ramp=upd(s.ramp, jnp.where(instant, 1.0, 0.0).astype(s.ramp.dtype)),
        slope=upd(s.slope, jnp.where(instant, 0.0, 1.0 / safe_fi).astype(s.slope.dtype)),
        tau0=upd(s.tau0, tau.astype(s.tau0.dtype)), seg0=upd(s.seg0, uj.astype(s.seg0.dtype)),
        has_prev=upd(s.has_prev, jnp.zeros((), bool)),
        share=upd(s.share, jnp.stack([l0, l1]).astype(s.share.dtype)),
        vote=None if s.vote is None else upd(s.vote, jnp.zeros((2,), s.vote.dtype)),
        rem=upd(s.rem, rem.astype(s.rem.dtype)),
        share_prev=upd(s.share_prev, jnp.zeros((), s.share_prev.dtype)))


def refreeze_rows(s: CharState, lib: LibraryArrays, prm: Params, rows: tuple[int, ...], eff, cap):
    """Re-freezes durations of steps that had no vote, now that someone joined at f = 0."""
    for j in rows:
        _, v, dur, voted, clamped, _ = freeze_row(s, lib, prm, j, eff, cap, s.rem,
                                                    recompute_shares=False)
        s = dataclasses.replace(s, vote=None if s.vote is None else _set_col(s.vote, j, v),
                                dur=s.dur.at[j].set(dur),
                                voted=s.voted.at[j].set(voted),
                                clamped=s.clamped.at[j].set(clamped))
    return s


# --- records -------------------------------------------------------------------------------

def step_record(s: CharState, lib: LibraryArrays, duration, cut) -> StepRecord:
    """A record of the current step (row 0) as it stands (recording states only)."""
    phases0 = slot_phases(s, lib)[:, 0]
    return StepRecord(
        valid=jnp.ones((), bool), offset=jnp.zeros((), s.u.dtype), duration=duration, cut=cut,
        reset=jnp.zeros((), bool), clamped=s.clamped[0], voted=s.voted[0],
        support=pl.combine_slots(phases0, s.present[:, 0] & ~s.released[:, 0]),
        present=s.present[:, 0], adv=s.adv[:, 0], released=s.released[:, 0],
        planned=s.planned[:, 0], clip=s.clip, elem=s.elem[:, 0].astype(jnp.int32), phase=phases0,
        tau0=s.tau0, seg0=s.seg0, share=s.share[:, 0], vote=s.vote[:, 0],
        weight=s.w_start, activation=s.a_start, fresh=s.fresh, priority=s.priority,
        rule=s.plan_rule[0], constraint=s.plan_x[0], candidate=s.plan_cand[:, 0])


def empty_record(s: CharState, lib: LibraryArrays) -> StepRecord:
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


# --- the boundary ----------------------------------------------------------------------

def boundary(s: CharState, lib: LibraryArrays, prm: Params, cut, record: bool, pending: bool = True):
    """Ends step c (at ``u = D_c``, or at ``u`` when ``cut``) and enters step c+1.

    ``pending`` (static): False when no slot is pending, as for a character with no
    command this frame and no start waiting: the joins and the re-freeze they cause are
    left out (they would change nothing), the rest is the same operations.

    Returns:
      ``(state, flags, record)``: ``record`` describes the step that ended (None unless
      ``record``).
    """
    a, k = s.elem.shape
    n, cyclic, total = pl.clip_info(lib, s.clip)
    dtype = s.u.dtype
    joined0 = joined_mask(s)
    dc = s.dur[0]
    d_actual = jnp.where(cut, jnp.minimum(s.u, dc), dc)
    # Motion time reached at the boundary (a cut ends the linear segment early).
    seg_len = jnp.where(dc - s.seg0 > 0, dc - s.seg0, 1.0)
    frac = jnp.where(cut, jnp.clip((d_actual - s.seg0) / seg_len, 0.0, 1.0), 1.0)
    played = played_tau(s) * frac
    rec = step_record(s, lib, d_actual, cut) if record else None

    shift = lambda x, fill: jnp.concatenate([x[:, 1:], jnp.full_like(x[:, :1], fill)], 1)  # noqa: E731
    elem = shift(s.elem, 0)
    present = shift(s.present, False)
    adv = shift(s.adv, False)
    released = shift(s.released, False)
    planned = None if s.planned is None else shift(s.planned, False)
    start_e = pl.start_at(lib, s.clip, elem[:, 0].astype(jnp.int32))
    tau_lin = wrap_step(s.tau0 + played, cyclic, total)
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
    eff, cap = effective(s, lib, s.tau0)
    # A stopping action leaves when its activation is 0; an active one only when its
    # clip's end caps it to 0 (not while it fades in from 0).
    newly = ((s.status == STOPPING) & (eff <= 0)) | ((s.status == ACTIVE) & (cap <= 0))
    status = jnp.where(newly, jnp.int8(LEAVING), s.status)
    keep_rows = jnp.arange(k) < 2
    present = s.present & (~newly[:, None] | keep_rows[None, :])
    s = dataclasses.replace(s, status=status, present=present)
    leaving = s.status == LEAVING
    left = pl.leave_pass(slot_phases(s, lib), s.present, s.released, leaving)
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
            s, elem=put(s.elem, jnp.where(part, e, 0).astype(ELEM)), present=put(s.present, part),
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
    if pending:
        idle = ~jnp.any(s.present[:, 0] & (s.status != LEAVING) & joined_mask(s))
        # A joiner is held (prm.join_rate) where the step keeps its frozen duration.
        hold_ok = s.voted[0] & ~idle & ~prm.join_vote
        s, joined, dropped = try_pending(s, lib, prm, s.status == PENDING, jnp.zeros((), dtype),
                                          jnp.zeros((), dtype), hold_ok, row1_frozen=False)
    else:
        joined = dropped = jnp.zeros((a,), bool)
    eff, cap = effective(s, lib, s.tau0)
    if pending:
        # Beyond the paper (which names only a step without votes): a step whose voters are
        # all leaving is re-frozen too, so a joiner is not squeezed into their pace; with
        # ``join_vote`` every step an action joins at its start is (nothing of it has been
        # played yet), so a one-shot is not squeezed into the others' element durations.
        redo = (~s.voted[0] | idle | prm.join_vote) & jnp.any(joined)
        s = jax.tree_util.tree_map(lambda new, old: jnp.where(redo, new, old),
                                   refreeze_rows(s, lib, prm, (0,), eff, cap), s)
    d, v, dur, voted, clamped, rem = freeze_row(s, lib, prm, 1, eff, cap, s.rem)
    clamped_now = (clamped | (s.clamped[0] & redo)) if pending else clamped
    s = dataclasses.replace(
        s, share=_set_col(s.share, 1, d), vote=None if s.vote is None else _set_col(s.vote, 1, v), rem=rem,
        dur=s.dur.at[1].set(dur), voted=s.voted.at[1].set(voted),
        clamped=s.clamped.at[1].set(clamped))
    if record:
        w, _ = layered_weights(s.priority, eff, joined_mask(s) & s.present[:, 0])
        s = dataclasses.replace(s, w_start=w, a_start=eff)
    flags = StepFlags(joined=joined, dropped=dropped, released=any_released,
                   clamped=clamped_now, stop_ignored=jnp.zeros((), bool), cut=cut)
    return s, flags, rec
