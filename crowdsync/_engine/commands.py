"""A frame's commands, at the frame's start: resets, then stops, then starts, then first tries."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from . import planner as pl
from .boundary import refreeze_rows, step_record, try_pending
from .clips import LibraryArrays
from .evaluate import effective, joined_mask, warp_now
from .state import (
    ACTIVE,
    FREE,
    LEAVING,
    PENDING,
    STOPPING,
    CharState,
    Commands,
    Params,
    StepFlags,
    init_state,
)
from .weights import layered_weights


def reset_character(s: CharState, prm: Params):
    a, k = s.elem.shape
    fresh = init_state(a, k - 1, prm, s.u.dtype, record=s.w_start is not None)
    # A reset keeps the character alive (a crowd's state carries ``alive``).
    fresh = dataclasses.replace(fresh, alive=s.alive)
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
    flags = StepFlags.zeros(a)
    # Resets (a reset ends the current step where it stands).
    reset_rec = None
    if record:
        reset_rec = step_record(s, lib, jnp.minimum(s.u, s.dur[0]), jnp.zeros((), bool))._replace(
            valid=cmd.reset, reset=cmd.reset)
    fresh, dropped_r = reset_character(s, prm)
    s = jax.tree_util.tree_map(lambda x, y: jnp.where(cmd.reset, x, y), fresh, s)
    dropped = cmd.reset & dropped_r

    # Stops.
    tau = warp_now(s, lib, prm, s.u)
    eff, _ = effective(s, lib, tau)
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
    idle = ~jnp.any(s.present[:, 0] & (s.status != LEAVING) & joined_mask(s))
    any_new = jnp.any(new)
    do_cut = any_new & idle & (s.u > 0)
    at_start = any_new & idle & (s.u <= 0)
    n, cyclic, _ = pl.clip_info(lib, s.clip)
    # Idle at u == 0: try at f = 0; busy: cyclic clips at once at f = u / D_c. (An idle
    # character at u > 0 is cut instead: the first boundary of the advance loop.)
    eligible = new & ~do_cut & (at_start | cyclic)
    dc = s.dur[0]
    f = jnp.where(at_start, 0.0, jnp.clip(s.u / jnp.where(dc > 0, dc, 1.0), 0.0, 1.0)).astype(dtype)
    # At u = 0 on a busy step that keeps its frozen duration, a joiner is held (prm.join_rate).
    hold_ok = ~at_start & (s.u <= 0) & s.voted[0] & ~prm.join_vote
    s2, joined, dropped_t = try_pending(s, lib, prm, eligible, f, jnp.where(at_start, 0.0, s.u).astype(dtype),
                                        hold_ok, row1_frozen=True)
    eff2, cap2 = effective(s2, lib, s2.tau0)
    # A join at u = 0 re-freezes the step and the next with its vote if the step had
    # none (or with ``join_vote``).
    refreeze = (at_start | ((s.u <= 0) & (~s2.voted[0] | prm.join_vote))) & jnp.any(joined)
    s3 = refreeze_rows(s2, lib, prm, (0, 1), eff2, cap2)
    s3 = dataclasses.replace(s3, rem=jnp.where(joined, 0.0, s3.rem).astype(dtype))
    s = jax.tree_util.tree_map(lambda x, y: jnp.where(refreeze, x, y), s3, s2)
    if record:
        w, _ = layered_weights(s.priority, eff2, joined_mask(s) & s.present[:, 0])
        s = dataclasses.replace(
            s, w_start=jnp.where(at_start, w, jnp.where(joined, 0.0, s.w_start)),
            a_start=jnp.where(at_start, eff2, jnp.where(joined, 0.0, s.a_start)))
    flags = flags._replace(joined=joined, dropped=dropped | dropped_t,
                           clamped=refreeze & jnp.any(s.clamped), stop_ignored=jnp.any(ignored))
    return s, flags, do_cut, reset_rec
