"""The per-character frame step, top-down: ``apply_commands → advance (boundary inside) → evaluate``.

One character's state is a pytree of fixed-shape arrays (``A`` slots, ``K = nk + 1``
window rows; the types are in ``state.py``). :func:`frame_step` applies one frame's
commands (``commands.py``), advances time, crossing step boundaries (``advance.py``,
``boundary.py``), and evaluates the frame's outputs (``evaluate.py``). The crowd engine
(``crowd.py``) batches it over characters, with :func:`quiet_step` for the characters
:func:`needs_full_step` leaves out and :func:`boundary_step` for the busy ones that
:func:`needs_commands` leaves out; :func:`crowdsync.synchronize` runs it for one
character, so the two cannot disagree.

Time is kept relative to the current step (``u``), and the motion time of a cyclic clip
modulo its cycle, so precision does not degrade over long runs.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

# The stages.
from .advance import advance, advance_neutral, advance_time, sanitize_rate
from .clips import LibraryArrays
from .commands import apply_commands
from .evaluate import finish_frame
from .state import (
    AGE_MAX,
    MAX_CROSSINGS,
    PENDING,
    CharState,
    Commands,
    Params,
    StepFlags,
)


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
    return finish_frame(s, lib, prm, clip_tau0, rate, rate_bad, flags, count, overflow, records)


def quiet_step(s: CharState, lib: LibraryArrays, prm: Params, clip_tau0, dt, rate):
    """:func:`frame_step` for a frame with no command and no step boundary.

    The crowd engine runs this cheap path for every character, and the full frame step
    only for the characters that have commands or cross a boundary; for the others both
    compute the same operations, except that the support is last frame's
    (``support_prev``: row 0 has not changed since) instead of being combined again, and
    no footstep is possible. The results agree to the bit (``tests/test_engine_paths.py``)
    where XLA:CPU makes no fused multiply-adds (crowdsync caps it at AVX on x86-64); where
    it does, the step clock can differ in its last bit, because XLA fuses this step's
    ``rate * dt + u_err`` into one FMA where the full step rounds the product first.
    """
    dtype = s.u.dtype
    rate, rate_bad = sanitize_rate(rate, dtype)
    left = (rate * jnp.asarray(dt, dtype)).astype(dtype)
    s = advance_neutral(s, lib, left)
    s = advance_time(s, left, left / rate)
    s = dataclasses.replace(s, age=jnp.minimum(s.age + 1, AGE_MAX))
    a = s.elem.shape[0]
    return finish_frame(s, lib, prm, clip_tau0, rate, rate_bad, StepFlags.zeros(a), jnp.zeros((), jnp.int32),
                   jnp.zeros((), bool), None, quiet=True)


def boundary_step(s: CharState, lib: LibraryArrays, prm: Params, clip_tau0, dt, rate):
    """:func:`frame_step` for a frame with no command and no pending start.

    Most of a frame's busy characters only cross a step boundary; the crowd engine runs
    them through this step, which leaves out the commands stage and the boundaries' joins
    (for such a character they change nothing). The results are :func:`frame_step`'s, bit
    for bit (``tests/test_engine_paths.py``).
    """
    dtype = s.u.dtype
    rate, rate_bad = sanitize_rate(rate, dtype)
    s, flags, count, overflow, _ = advance(s, lib, prm, jnp.asarray(dt, dtype), rate, jnp.zeros((), bool),
                                           False, pending=False)
    return finish_frame(s, lib, prm, clip_tau0, rate, rate_bad, flags, count, overflow, None)


def _has_commands(cmd: Commands):
    """Whether one character's frame carries a reset, a stop or a start."""
    return cmd.reset | jnp.any(cmd.stop) | jnp.any(cmd.start)


def needs_commands(s: CharState, cmd: Commands):
    """Whether a frame has commands or a start pending (else :func:`boundary_step` may serve)."""
    return _has_commands(cmd) | jnp.any(s.status == PENDING)


def needs_full_step(s: CharState, cmd: Commands, dt, rate):
    """Whether a frame has commands or crosses a step boundary (else :func:`quiet_step`)."""
    dtype = s.u.dtype
    rate, _ = sanitize_rate(rate, dtype)
    left = (rate * jnp.asarray(dt, dtype)).astype(dtype)
    return _has_commands(cmd) | (s.dur[0] - s.u <= left)
