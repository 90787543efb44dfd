"""What a character's state shows at a time: warp, activations, weights, the frame's outputs.

:func:`evaluate` reads the state at the current step-relative time ``u`` and never
changes it; :func:`_finish` packs its outputs (with the frame's flags) into a
:class:`Frame`. Commands and the boundary use the same warp and activations.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from . import planner as pl
from . import warp as _warp
from .algebra import Phase
from .clips import LibraryArrays
from .codes import Footstep
from .state import ACTIVE, LEAVING, PENDING, STOPPING, CharState, Frame, Params
from .weights import activation_cap, layered_weights

# --- what each slot plays ----------------------------------------------------------------

def joined_mask(s: CharState):
    return (s.status == ACTIVE) | (s.status == STOPPING) | (s.status == LEAVING)


def slot_phases(s: CharState, lib: LibraryArrays):
    return pl.phase_at(lib, s.clip[:, None], s.elem.astype(jnp.int32))


def warp_now(s: CharState, lib: LibraryArrays, prm: Params, u):
    """Warped sequence time of every slot at step-relative time ``u`` (``float[A]``)."""
    n, cyclic, total = pl.clip_info(lib, s.clip)
    dc = s.dur[0]
    played = played_tau(s)
    has_prev = s.has_prev & (s.seg0 <= 0)
    # A next step that plays nothing of the slot (past the end of a non-cyclic clip) is
    # no neighbour: the last knot takes the one-sided secant, so a one-shot plays to its
    # end at its own pace instead of slowing to a stop while it fades out.
    has_next = s.present[:, 1] & (s.share[:, 1] > 0)
    bc = lambda x: jnp.broadcast_to(x, s.seg0.shape)  # noqa: E731
    # The 4-knot Hermite segment of _warp, elementwise (no stacked [A, 4] knot arrays).
    rel, _ = _warp.step_kernel(
        s.t_prev, s.seg0, bc(dc), bc(dc + s.dur[1]), -s.share_prev, jnp.zeros_like(played), played,
        played + s.share[:, 1], has_prev, has_next, jnp.asarray(prm.tension, s.u.dtype),
        bc(u))
    return wrap_step(s.tau0 + rel, cyclic, total)


def wrap_step(tau, cyclic, total):
    """A knot's motion time plus at most one step of play, in its clip.

    Modulo the cycle for a cyclic clip, else held at the end. ``tau`` is a knot time in
    ``[0, total]`` plus a monotone warp of at most one element's share (``<= total``), so
    it lies in ``[-e, 2 total]`` (``-e``: the Hermite's rounding just after a knot). On that
    range the conditional steps below give the bits of ``jnp.mod``: ``tau - total`` is
    exact for ``total <= tau <= 2 total`` (Sterbenz), as ``fmod`` is, and a negative
    ``tau`` gets ``tau + total`` as ``jnp.mod`` adds. They vectorize, where XLA:CPU calls
    the scalar ``fmodf`` for ``jnp.mod``. (``_advance_neutral`` keeps ``jnp.mod``: its
    step, ``rate * dt``, has no bound.)
    """
    safe = jnp.where(total > 0, total, 1.0)
    neg = tau < 0
    t = jnp.where(neg, tau + safe, jnp.where(tau >= safe, tau - safe, tau))
    t = jnp.where(~neg & (t >= safe), t - safe, t)
    return jnp.where(cyclic, t, jnp.minimum(tau, total))


def played_tau(s: CharState):
    """Motion time each slot plays in step c (a mid-step joiner only after its join)."""
    dc = s.dur[0]
    safe = jnp.where(dc > 0, dc, 1.0)
    return s.share[:, 0] * jnp.clip(1.0 - s.seg0 / safe, 0.0, 1.0)


def effective(s: CharState, lib: LibraryArrays, tau):
    """Effective activation ``min(ramp, cap)`` and the cap (1 for cyclic clips)."""
    n, cyclic, total = pl.clip_info(lib, s.clip)
    cap = activation_cap(tau, total, s.fade_out, cyclic)
    joined = joined_mask(s)
    eff = jnp.where(joined & (s.status != LEAVING), jnp.minimum(s.ramp, cap), 0.0)
    return eff, cap


# --- the frame's outputs ---------------------------------------------------------------

def evaluate(s: CharState, lib: LibraryArrays, prm: Params, clip_tau0, support=None):
    """Per-slot outputs at the current time (``clip_tau0``: ``float[C]`` the clips' tau0).

    ``support``: the support when it is known (a quiet frame keeps the last one), else
    combined from row 0.
    """
    tau = warp_now(s, lib, prm, jnp.minimum(s.u, s.dur[0]))
    eff, _ = effective(s, lib, tau)
    plays = joined_mask(s) & s.present[:, 0]
    w, neutral = layered_weights(s.priority, eff, plays)
    phases = jnp.where(s.present[:, 0], pl.phase_at(lib, s.clip, s.elem[:, 0].astype(jnp.int32)), pl.DS)
    if support is None:
        support = pl.combine_slots(phases, s.present[:, 0] & ~s.released[:, 0])
    motion = tau + jnp.take(clip_tau0, jnp.clip(s.clip, 0, clip_tau0.shape[0] - 1), mode="clip")
    return dict(clip=jnp.where(plays, s.clip, -1), motion_time=jnp.where(plays, motion, 0.0),
                weight=w, activation=jnp.where(plays, eff, 0.0), phase=phases, neutral=neutral,
                support=support)


def footstep_codes(prev, now):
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


def finish_frame(s, lib, prm, clip_tau0, rate, rate_bad, flags, count, overflow, records, quiet=False):
    if quiet:
        # Row 0 is unchanged since the last frame, whose support is support_prev: the
        # same support, no footstep, nothing to write back.
        out = evaluate(s, lib, prm, clip_tau0, support=s.support_prev)
        footsteps = jnp.zeros((), jnp.int8)
    else:
        out = evaluate(s, lib, prm, clip_tau0)
        footsteps = footstep_codes(s.support_prev, out["support"])
        s = dataclasses.replace(s, support_prev=out["support"])
    nid = jnp.clip(lib.neutral, 0, clip_tau0.shape[0] - 1)
    neutral_time = jnp.where(lib.neutral >= 0, s.neutral_tau + jnp.take(clip_tau0, nid, mode="clip"), 0.0)
    frame = Frame(
        clip=out["clip"], motion_time=out["motion_time"], weight=out["weight"],
        activation=out["activation"], phase=out["phase"], status=s.status,
        joined=flags.joined, dropped=flags.dropped, neutral=out["neutral"],
        neutral_time=neutral_time.astype(s.u.dtype), support=out["support"], rate=rate, footsteps=footsteps,
        pending=pl.unrolled_reduce(jnp.logical_or, s.status == PENDING, 0), released=flags.released,
        clamped=flags.clamped, overflow=overflow, cut=flags.cut, stop_ignored=flags.stop_ignored,
        rate_clamped=rate_bad, boundaries=count + flags.cut.astype(jnp.int32), records=records,
        join_offset=s.join_offset, join_failed=s.join_failed)
    return s, frame
