"""Sparse commands in, sparse outputs out: a frame's requests as a fixed-capacity event list.

A dense :class:`crowdsync.Commands` batch holds every field for every character and slot
(about 93 bytes per character at ``A = 4``), although in a crowd only a few characters
get a command in a given frame. An :class:`Events` list holds one row per request
(a start, a stop, a reset, a spawn, a despawn), padded to a power-of-two capacity so that
varying request counts compile a handful of shapes; :func:`to_commands` scatters it into
the dense batch inside jit, so the frame step is the same one.

Stages:

1. **Build (host).** :func:`make_events` (behind :meth:`crowdsync.Crowd.events`) validates
   the requests as :meth:`crowdsync.Crowd.commands` does, lists them (spawns, despawns,
   resets, stops, starts) and pads the list to its capacity.
2. **Scatter (jit).** :func:`to_commands` (in a small jit of its own before the frame
   step, so a new capacity compiles the scatter, not the frame step): each ``(char, slot)`` keeps the last start and
   the last stop listed for it (the highest row: a deterministic ``scatter-max`` of row
   numbers, then gathers), per-character kinds are or-ed; everything else takes
   :meth:`Crowd.commands`' defaults.
3. **Report (jit).** :func:`frame_events` lists the characters whose frame has a
   footstep or an anomaly bit, with a count and an overflow flag.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import validate as V
from .codes import Entry, anomaly_flags
from .state import Commands, Frame

MIN_CAPACITY = 64
"""Smallest capacity :meth:`crowdsync.Crowd.events` pads a list to (then powers of two)."""

# What a dense batch from Crowd.commands holds where nothing is requested.
_DEFAULTS = dict(clip=0, priority=1.0, fade_in=0.2, fade_out=0.2, entry=int(Entry.SAME), stop_fade=-1.0)


class EventKind(enum.IntEnum):
    """What an event row requests (``Events.kind``, ``int8[E]``)."""

    NONE = 0  # padding: does nothing
    START = 1  # start ``clip`` in ``slot`` (with ``priority``, ``fade_in``, ``fade_out``, ``entry``)
    STOP = 2  # stop the action in ``slot`` (``stop_fade``: its fade-out, < 0 for the action's own)
    RESET = 3  # return the character to idle
    SPAWN = 4  # the character enters (starts fresh) at the frame's start
    DESPAWN = 5  # the character leaves (cleared, dead) at the frame's start


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Events:
    """One frame's requests as ``E`` event rows (a leading ``F`` axis for :meth:`Crowd.run`).

    Rows with ``kind == EventKind.NONE``, or a ``char`` outside ``[0, N)``, are padding
    and do nothing; so are a start's or stop's rows with ``slot`` outside ``[0, A)``.
    Fields a kind does not use are ignored (a start reads ``clip`` .. ``entry``, a stop
    ``stop_fade``). Of several starts (or several stops) listed for one ``(char, slot)``
    the last row wins; :meth:`Crowd.events` never builds such duplicates (it raises).
    """

    char: jax.Array  # int32[E] the character (N or beyond: padding)
    kind: jax.Array  # int8[E] EventKind
    slot: jax.Array  # int32[E] the action slot (starts and stops)
    clip: jax.Array  # int32[E] the started clip
    priority: jax.Array  # float32[E] the start's priority
    fade_in: jax.Array  # float32[E] seconds
    fade_out: jax.Array  # float32[E] seconds
    stop_fade: jax.Array  # float32[E] the stop's fade-out, < 0 for the action's own
    entry: jax.Array  # int8[E] the entry rule (0 first, 1 best, 2 same)

    @property
    def capacity(self) -> int:
        """``E``, the number of rows (padding included)."""
        return int(np.shape(self.char)[-1])


class FrameEvents(NamedTuple):
    """The characters of a frame with a footstep or an anomaly (:func:`frame_events`).

    Rows ``0 .. min(count, C) - 1`` are the characters in increasing order; the others
    are padding (``char`` = N, bits 0). ``overflow`` is True when ``count > C``: the
    characters after the first ``C`` are not listed.
    """

    char: jax.Array  # int32[C] character id (N: padding)
    footsteps: jax.Array  # int8[C] Footstep bit set
    anomaly: jax.Array  # uint8[C] Anomaly bit set (crowdsync.anomaly_flags)
    count: jax.Array  # int32[] characters with a bit set (may exceed C)
    overflow: jax.Array  # bool[] count > C


# --- jit side --------------------------------------------------------------------------

def to_commands(events: Events, n: int, slots: int, dtype=jnp.float32) -> Commands:
    """Scatters an event list into the dense batch (jit-traceable; ``n``, ``slots`` static).

    The result equals :meth:`crowdsync.Crowd.commands` for the same requests wherever a
    field is read (a start's values at its slot, a stop's fade at its slot, the masks);
    elsewhere it holds that method's defaults. Of duplicate starts (or stops) for one
    ``(char, slot)`` the last row wins; resets, spawns and despawns are or-ed (a character
    both spawned and despawned is spawned, as in the dense batch).

    Args:
      events: an :class:`Events` with ``E`` rows.
      n: characters ``N``.
      slots: action slots ``A``.
      dtype: the float type of the batch.

    Returns:
      :class:`crowdsync.Commands` with ``reset``, ``spawn``, ``despawn`` ``bool[N]`` and
      the slot fields ``[N, A]``.
    """
    e = events.char.shape[0]
    char = events.char.astype(jnp.int32)
    kind = events.kind.astype(jnp.int32)
    valid = (kind != EventKind.NONE) & (char >= 0) & (char < n)

    def flag(k):
        hit = jnp.where(valid & (kind == k), char, n)
        return jnp.zeros((n,), bool).at[hit].set(True, mode="drop")

    slot = events.slot.astype(jnp.int32)
    in_slot = valid & (slot >= 0) & (slot < slots)
    cell = char * slots + slot
    row = jnp.arange(e, dtype=jnp.int32)

    def winner(k):
        """``int32[N, A]`` the last row of kind ``k`` for each cell, -1 where none."""
        at = jnp.where(in_slot & (kind == k), cell, n * slots)
        return jnp.full((n * slots,), -1, jnp.int32).at[at].max(row, mode="drop").reshape(n, slots)

    def pick(w, x, default, out_dtype):
        return jnp.where(w >= 0, jnp.take(x, jnp.maximum(w, 0), mode="clip"),
                         jnp.asarray(default, x.dtype)).astype(out_dtype)

    ws, wt = winner(EventKind.START), winner(EventKind.STOP)
    d = _DEFAULTS
    return Commands(
        reset=flag(EventKind.RESET), stop=wt >= 0, stop_fade=pick(wt, events.stop_fade, d["stop_fade"], dtype),
        start=ws >= 0, clip=pick(ws, events.clip, d["clip"], jnp.int32),
        priority=pick(ws, events.priority, d["priority"], dtype),
        fade_in=pick(ws, events.fade_in, d["fade_in"], dtype),
        fade_out=pick(ws, events.fade_out, d["fade_out"], dtype),
        entry=pick(ws, events.entry, d["entry"], jnp.int8),
        spawn=flag(EventKind.SPAWN), despawn=flag(EventKind.DESPAWN))


@functools.partial(jax.jit, static_argnums=(1, 2))
def scatter_events(events: Events, n: int, slots: int) -> Commands:
    """:func:`to_commands` in float32 for one frame (``[E]``) or a stack of frames (``[F, E]``)."""
    one = functools.partial(to_commands, n=n, slots=slots)
    for _ in range(events.char.ndim - 1):
        one = jax.vmap(one)
    return one(events)


@functools.partial(jax.jit, static_argnames=("capacity",))
def _frame_events(footsteps, anomaly, capacity):
    n = footsteps.shape[-1]

    def one(fs, an):
        hit = (fs != 0) | (an != 0)
        count = jnp.sum(hit.astype(jnp.int32))
        idx = jnp.nonzero(hit, size=capacity, fill_value=n)[0].astype(jnp.int32)
        return FrameEvents(char=idx, footsteps=jnp.take(fs, idx, mode="fill", fill_value=0),
                           anomaly=jnp.take(an, idx, mode="fill", fill_value=0),
                           count=count, overflow=count > capacity)

    for _ in range(footsteps.ndim - 1):
        one = jax.vmap(one)
    return one(footsteps, anomaly)


def frame_events(frame: Frame, capacity: int = 1024) -> FrameEvents:
    """The characters whose frame has a footstep or an anomaly, as a compact list (jitted).

    Args:
      frame: a :class:`crowdsync.Frame` from :meth:`crowdsync.Crowd.step` (``[N]``) or
        :meth:`crowdsync.Crowd.run` (``[F, N]``: one list per frame).
      capacity: rows of the list ``C`` (static: each value compiles once).

    Returns:
      :class:`FrameEvents` (with the frame's leading ``F`` axis, if any): character ids,
      their ``footsteps`` (:class:`crowdsync.Footstep`) and ``anomaly``
      (:class:`crowdsync.Anomaly`, as :func:`crowdsync.anomaly_flags`) bits, the
      ``count`` of such characters and ``overflow`` (``count > capacity``: nothing is lost
      silently).

    Raises:
      TypeError, ValueError: ``frame`` is not a Frame, ``capacity`` not an integer >= 1.
    """
    if not isinstance(frame, Frame):
        raise TypeError(f"frame: expected a crowdsync.Frame (from Crowd.step), got {type(frame).__name__}")
    capacity = V.check_int("capacity", capacity, minimum=1)
    return _frame_events(jnp.asarray(frame.footsteps), anomaly_flags(frame), capacity)


# --- host side -------------------------------------------------------------------------

def padded_capacity(count: int) -> int:
    """The capacity a list of ``count`` events is padded to: a power of two, at least 64."""
    return max(MIN_CAPACITY, 1 << max(0, int(count) - 1).bit_length())


def _cells(name: str, value, n: int, a: int):
    """``(chars, slots, from_mask)`` of a start or stop request: a ``bool[N, A]`` mask (cells
    in row-major order) or ``int[k, 2]`` ``(char, slot)`` pairs (each at most once)."""
    x = np.asarray(value)
    if x.size == 0 and x.dtype != np.bool_:  # no pairs (``[]``)
        x = x.astype(np.int64).reshape(0, 2)
    if x.dtype == np.bool_:
        m = V.check_array(name, x, (n, a), "bool")
        c, s = np.nonzero(m)
        return c, s, True
    if not np.issubdtype(x.dtype, np.integer):
        raise TypeError(f"{name}: expected a bool[{n}, {a}] mask or int[k, 2] (char, slot) pairs, got dtype {x.dtype}")
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"{name}: (char, slot) pairs of shape {x.shape} must be (k, 2)")
    c, s = x[:, 0].astype(np.int64), x[:, 1].astype(np.int64)
    for what, v, top in (("char", c, n), ("slot", s, a)):
        bad = (v < 0) | (v >= top)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{name}[{i}]: {what} {int(v[i])} is out of range [0, {top})")
    key = c * a + s
    order = np.argsort(key, kind="stable")
    dup = np.flatnonzero(key[order][1:] == key[order][:-1])
    if dup.size:
        i, j = sorted((int(order[dup[0]]), int(order[dup[0] + 1])))
        raise ValueError(f"{name}[{j}]: (char {int(c[j])}, slot {int(s[j])}) is also {name}[{i}]: "
                         "one per slot and frame")
    return c, s, False


def _values(name: str, value, kind: str, cells, n: int, a: int) -> np.ndarray:
    """A per-request field at the requests' cells: a scalar, or (mask requests) an array
    broadcasting to ``[N, A]``, or (pairs) one value per pair ``[k]``."""
    c, s, from_mask = cells
    x = np.asarray(value)
    if x.ndim == 0:
        return np.broadcast_to(V.check_array(name, x, (), kind), c.shape)
    if from_mask:
        return V.check_array(name, x, (n, a), kind)[c, s]
    return V.check_array(name, x, c.shape, kind)


def _where_named(name: str, bad: np.ndarray, cells) -> str:
    """``name[char, slot]`` (mask requests, as Crowd.commands names them) or ``name[i]``."""
    c, s, from_mask = cells
    i = int(np.argmax(bad))
    return f"{name}[{int(c[i])}, {int(s[i])}]" if from_mask else f"{name}[{i}]"


def _agents(name: str, value, n: int) -> np.ndarray:
    """Sorted unique ids from ids or a ``bool[N]`` mask (``None``: none)."""
    if value is None:
        return np.zeros((0,), np.int64)
    x = np.asarray(value)
    if x.dtype == np.bool_:
        if x.shape != (n,):
            raise ValueError(f"{name}: a mask of shape {x.shape} must be ({n},) (or give agent ids)")
        return np.flatnonzero(x)
    if not np.issubdtype(x.dtype, np.integer):
        raise TypeError(f"{name}: expected agent ids (integers) or a bool[{n}] mask, got dtype {x.dtype}")
    if x.ndim > 1:
        raise ValueError(f"{name}: agent ids of shape {x.shape} must be a scalar or 1-D")
    x = x.reshape(-1).astype(np.int64)
    bad = (x < 0) | (x >= n)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{name}[{i}]: agent id {int(x[i])} is out of range [0, {n}) (the crowd's capacity)")
    return np.unique(x)


def make_events(lib, n: int, a: int, *, start=None, clip=None, priority=1.0, fade_in=0.2, fade_out=0.2,
                entry="same", stop=None, stop_fade=None, reset=None, spawn=None, despawn=None,
                capacity=None) -> Events:
    """The host builder behind :meth:`crowdsync.Crowd.events` (its docstring)."""
    none = (np.zeros((0,), np.int64),) * 2 + (True,)  # no requests: fields as for a mask
    st = none if start is None else _cells("start", start, n, a)
    k = st[0].size
    clip, priority, fade_in, fade_out, code = V.check_start_fields(
        lib, np.ones((k,), bool), clip, priority, fade_in, fade_out, entry,
        values=lambda name, x, kind: _values(name, x, kind, st, n, a),
        where=lambda name, bad: _where_named(name, bad, st))
    fades = {"fade_in": fade_in, "fade_out": fade_out}
    sp = none if stop is None else _cells("stop", stop, n, a)
    if stop_fade is None or np.ndim(stop_fade) == 0:
        sf = np.broadcast_to(V.check_stop_fade(stop_fade, ()), sp[0].shape)
    elif sp[2]:  # a mask (or no stop)
        sf = V.check_stop_fade(stop_fade, (n, a))[sp[0], sp[1]]
    else:
        sf = V.check_stop_fade(stop_fade, sp[0].shape)
    if reset is not None and np.asarray(reset).dtype == np.bool_:
        V.check_array("reset", reset, (n,), "bool")
    rs = _agents("reset", reset, n)
    sw, dw = _agents("spawn", spawn, n), _agents("despawn", despawn, n)
    both = np.intersect1d(sw, dw)
    if both.size:
        raise ValueError(f"despawn[{int(both[0])}]: agent {int(both[0])} is also spawned in this frame")

    groups = ((EventKind.SPAWN, sw), (EventKind.DESPAWN, dw), (EventKind.RESET, rs),
              (EventKind.STOP, sp[0]), (EventKind.START, st[0]))
    total = sum(g.size for _, g in groups)
    if capacity is None:
        cap = padded_capacity(total)
    else:
        cap = V.check_int("capacity", capacity, minimum=1)
        if cap < total:
            raise ValueError(f"capacity: {cap} is below the {total} events of this frame")
    char = np.full((cap,), n, np.int32)
    kind = np.zeros((cap,), np.int8)
    char[:total] = np.concatenate([g for _, g in groups])
    kind[:total] = np.concatenate([np.full(g.size, int(kd), np.int8) for kd, g in groups])
    slot, clip_r = np.zeros((cap,), np.int32), np.zeros((cap,), np.int32)
    f32 = {name: np.zeros((cap,), np.float32) for name in ("priority", "fade_in", "fade_out")}
    stop_r = np.full((cap,), -1.0, np.float32)
    entry_r = np.zeros((cap,), np.int8)
    i0 = total - k  # the starts come last, the stops just before them
    j0 = i0 - sp[0].size
    slot[j0:i0], stop_r[j0:i0] = sp[1], sf
    slot[i0:total], clip_r[i0:total], entry_r[i0:total] = st[1], clip, code
    f32["priority"][i0:total] = priority
    for name, v in fades.items():
        f32[name][i0:total] = v
    host = Events(char=char, kind=kind, slot=slot, clip=clip_r, stop_fade=stop_r, entry=entry_r, **f32)
    return jax.device_put(host)


def stack_events(frames) -> Events:
    """Stacks per-frame :class:`Events` into one with a leading ``F`` axis (for
    :meth:`crowdsync.Crowd.run`), padding every frame to the largest capacity."""
    frames = list(frames)
    if not frames:
        raise ValueError("frames: no Events to stack")
    for i, e in enumerate(frames):
        if not isinstance(e, Events) or np.ndim(e.char) != 1:
            raise TypeError(f"frames[{i}]: expected a one-frame crowdsync.Events, got {type(e).__name__}")
    cap = max(e.capacity for e in frames)

    def pad(x, name):
        fill = {"char": np.iinfo(np.int32).max, "stop_fade": -1.0}.get(name, 0)
        x = np.asarray(x)
        return np.concatenate([x, np.full((cap - x.shape[0],), fill, x.dtype)])

    names = [f.name for f in dataclasses.fields(Events)]
    return jax.device_put(Events(**{nm: np.stack([pad(getattr(e, nm), nm) for e in frames]) for nm in names}))


def check_events(events, n: int, slots: int, frames: bool = False):
    """An event list (``frames``: with a leading ``F`` axis); returns ``F`` (or None).

    Raises:
      TypeError: not an :class:`Events`, or a field of the wrong dtype kind.
      ValueError: fields of different shapes, or not ``[E]`` (``[F, E]``).
    """
    if not isinstance(events, Events):
        raise TypeError(f"commands: expected a crowdsync.Commands or Events, got {type(events).__name__}")
    shape = tuple(np.shape(events.char))
    want = 2 if frames else 1
    if len(shape) != want or shape[-1] < 1 or (frames and shape[0] < 1):
        lead = "(F, E)" if frames else "(E,)"
        raise ValueError(f"events.char: shape {shape} must be {lead} with E >= 1"
                         + (" (stack_events for Crowd.run)" if frames else ""))
    for f in dataclasses.fields(Events):
        x = getattr(events, f.name)
        if tuple(np.shape(x)) != shape:
            raise ValueError(f"events.{f.name}: shape {tuple(np.shape(x))} must be {shape} (as events.char)")
        if getattr(x, "is_deleted", lambda: False)():
            raise ValueError(f"events.{f.name}: its buffer was deleted")
        isint = np.issubdtype(np.dtype(x.dtype), np.integer)
        if (f.name in ("priority", "fade_in", "fade_out", "stop_fade")) == isint:
            raise TypeError(f"events.{f.name}: dtype {x.dtype} is not {'a float' if isint else 'an integer'} type")
    return shape[0] if frames else None


def check_out(out, n: int, slots: int, record: bool):
    """A frame to donate to :meth:`crowdsync.Crowd.step` (``out=``): of this crowd, alive."""
    if not isinstance(out, Frame):
        raise TypeError(f"out: expected a crowdsync.Frame (a previous step's), got {type(out).__name__}")
    shape = tuple(np.shape(out.clip))
    if shape != (n, slots):
        raise ValueError(f"out.clip: shape {shape} must be ({n}, {slots}): a frame of another crowd?")
    if (out.records is None) == bool(record):
        raise ValueError(f"out.records: a frame {'without' if record else 'with'} records for record={record}")
    if any(getattr(x, "is_deleted", lambda: False)() for x in jax.tree_util.tree_leaves(out)):
        raise ValueError("out: its buffers were already donated to an earlier step; pass the frame that step returned")
