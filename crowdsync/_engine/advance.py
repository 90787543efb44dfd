"""Time: the frame's advance of the step clock, the ramps and the neutral clip, crossing boundaries."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from . import planner as pl
from .boundary import boundary, empty_record
from .clips import LibraryArrays
from .state import AGE_MAX, MAX_CROSSINGS, CharState, Params, StepFlags
from .weights import ramp_advance


def advance_neutral(s: CharState, lib: LibraryArrays, h_char):
    """The neutral clip's sequence time ``h_char`` of character time later (wrapped)."""
    _, cyclic, total = pl.clip_info(lib, lib.neutral)
    t = s.neutral_tau + h_char
    safe = jnp.where(total > 0, total, 1.0)
    t = jnp.where(cyclic, jnp.mod(t, safe), jnp.minimum(t, total))
    return dataclasses.replace(s, neutral_tau=jnp.where(lib.neutral >= 0, t, 0.0).astype(s.neutral_tau.dtype))


def advance_time(s: CharState, h_char, h_real):
    # Compensated (TwoSum) accumulation: the low bits that u + h loses to rounding are
    # carried in u_err and added back next time, so the step clock does not drift.
    y = h_char + s.u_err
    t = s.u + y
    bp = t - s.u
    err = (s.u - (t - bp)) + (y - bp)
    return dataclasses.replace(s, u=t, u_err=err, ramp=ramp_advance(s.ramp, s.slope, h_real))


def advance(s: CharState, lib: LibraryArrays, prm: Params, dt, rate, cut, record: bool, first=0,
            pending: bool = True):
    """Advances one frame: real time ``dt``, character time ``rate * dt``.

    One loop handles every boundary of the frame: first the idle cut (at zero time) if
    ``cut``, then up to ``MAX_CROSSINGS`` step ends; time left over after that is carried
    in ``u`` (flagged as overflow). ``pending`` (static): False when no slot is pending
    (the boundaries skip the joins, see :func:`crowdsync._engine.boundary.boundary`).

    Returns:
      ``(state, flags, crossings int32[], overflow bool[], records)``; the records of
      the boundaries start at row ``first``.
    """
    a = s.elem.shape[0]
    dtype = s.u.dtype
    left = (rate * dt).astype(dtype)
    s = advance_neutral(s, lib, left)
    recs0 = None
    if record:
        proto = empty_record(s, lib)
        recs0 = jax.tree_util.tree_map(lambda x: jnp.zeros((MAX_CROSSINGS + 1,) + x.shape, x.dtype), proto)

    def cond(c):
        s, left, count, _, _, _, cut = c
        return cut | ((count < MAX_CROSSINGS) & (s.dur[0] - s.u <= left))

    def body(c):
        s, left, count, flags, recs, elapsed, cut = c
        h = jnp.where(cut, 0.0, jnp.maximum(s.dur[0] - s.u, 0.0)).astype(dtype)
        s = advance_time(s, h, h / rate)
        elapsed = elapsed + h / rate
        idx = first + count + (~cut & flags.cut).astype(jnp.int32)
        s, fl, rec = boundary(s, lib, prm, cut, record, pending)
        if record:
            s = dataclasses.replace(s, join_offset=jnp.where(fl.joined, elapsed, s.join_offset).astype(dtype))
            rec = rec._replace(offset=elapsed.astype(dtype))
            recs = jax.tree_util.tree_map(lambda buf, x: buf.at[idx].set(x), recs, rec)
        return (s, left - h, count + (~cut).astype(jnp.int32), flags.merge(fl), recs, elapsed,
                jnp.zeros((), bool))

    init = (s, left, jnp.zeros((), jnp.int32), StepFlags.zeros(a), recs0, jnp.zeros((), dtype),
            jnp.asarray(cut, bool))
    s, left, count, flags, recs, _, _ = jax.lax.while_loop(cond, body, init)
    overflow = s.dur[0] - s.u <= left  # would need another crossing: carried in u
    s = advance_time(s, left, left / rate)
    s = dataclasses.replace(s, age=jnp.minimum(s.age + 1, AGE_MAX))
    return s, flags, count, overflow, recs


def sanitize_rate(rate, dtype):
    """Clamps a rate that is not finite and positive inside jit (flagged, never raised)."""
    rate = jnp.asarray(rate, dtype)
    bad = ~(jnp.isfinite(rate) & (rate > 0))
    fixed = jnp.where(jnp.isnan(rate), 1.0, jnp.clip(rate, 1e-3, 1e3))
    return jnp.where(bad, fixed, rate).astype(dtype), bad
