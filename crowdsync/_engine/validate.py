"""Host-side validation at the API boundary: errors name the field and the value."""

from __future__ import annotations

import math
import numbers

import numpy as np

from .codes import Entry

ENTRIES = tuple(e.name.lower() for e in Entry)
"""The ``entry=`` names by code: ``("first", "best", "same")``."""
_ENTRY_CODES = ", ".join(f"{int(e)} {e.name.lower()}" for e in Entry)

FLOAT32_MAX = float(np.finfo(np.float32).max)
"""Largest finite float32: host values beyond it would become infinite on the device."""


def check_int(name: str, value, *, minimum: int | None = None) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, np.integer)):
        raise TypeError(f"{name}: expected an integer, got {value!r}")
    v = int(value)
    if minimum is not None and v < minimum:
        raise ValueError(f"{name}: {v} is below the minimum {minimum}")
    return v


def check_float(name: str, value, *, positive: bool = False, nonnegative: bool = False,
                finite: bool = True) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.floating, np.integer)):
        raise TypeError(f"{name}: expected a real number, got {value!r}")
    v = float(value)
    if finite and not math.isfinite(v):
        raise ValueError(f"{name}: {value!r} must be finite")
    if finite and abs(v) > FLOAT32_MAX:
        raise ValueError(f"{name}: {value!r} is out of the float32 range the engine computes in (|x| <= 3.4e38)")
    if positive and not v > 0:
        raise ValueError(f"{name}: {value!r} must be > 0")
    if nonnegative and not v >= 0:
        raise ValueError(f"{name}: {value!r} must be >= 0")
    return v


def check_join_rate(value) -> float:
    """``join_rate``: None (no limit: ``inf``) or a finite number >= 1."""
    if value is None:
        return math.inf
    v = check_float("join_rate", value)
    if not v >= 1.0:
        raise ValueError(f"join_rate: {value!r} must be >= 1 (or None: no limit)")
    return v


def check_tension(value) -> float:
    v = check_float("tension", value)
    if not 0.0 <= v < 1.0:
        raise ValueError(f"tension: {value!r} must be in [0, 1)")
    return v


def check_max_start_delay(value) -> int:
    """``None`` (wait forever) becomes -1."""
    if value is None:
        return -1
    return check_int("max_start_delay", value, minimum=0)




def check_entry(value, cyclic: bool | None = None, clip_name: str | None = None,
                name: str = "entry") -> int:
    """The entry rule's :class:`Entry` code (0 ``"first"``, 1 ``"best"``, 2 ``"same"``).

    ``"best"`` needs a cyclic clip; ``"same"`` on a non-cyclic clip enters at its start.
    """
    if not isinstance(value, str) or value not in ENTRIES:
        raise ValueError(f"{name}: {value!r} must be " + ", ".join(repr(e) for e in ENTRIES[:-1])
                         + f" or {ENTRIES[-1]!r}")
    if value == "best" and cyclic is False:
        raise ValueError(f"{name}: 'best' needs a cyclic clip, but clip {clip_name!r} is not cyclic")
    return int(Entry[value.upper()])


def check_array(name: str, value, shape: tuple[int, ...], kind: str):
    """Converts a command field to an array of ``shape`` (scalars broadcast).

    ``kind`` is ``"bool"``, ``"int"`` or ``"float"``; floats must be finite.
    """
    a = np.asarray(value)
    if kind == "bool":
        if a.dtype != np.bool_:
            raise TypeError(f"{name}: expected a bool array, got dtype {a.dtype}")
    elif kind == "int":
        if not np.issubdtype(a.dtype, np.integer) or a.dtype == np.bool_:
            raise TypeError(f"{name}: expected an integer array, got dtype {a.dtype}")
    else:
        if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)) or a.dtype == np.bool_:
            raise TypeError(f"{name}: expected a real array, got dtype {a.dtype}")
    try:
        a = np.broadcast_to(a, shape)
    except ValueError:
        raise ValueError(f"{name}: shape {a.shape} does not broadcast to {shape}") from None
    if kind == "float":
        a64 = a.astype(np.float64)
        bad = ~np.isfinite(a64)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"{name}{list(idx)}: {a[idx].item()!r} must be finite")
        bad = np.abs(a64) > FLOAT32_MAX
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(
                f"{name}{list(idx)}: {a[idx].item()!r} is out of the float32 range the engine computes in (|x| <= 3.4e38)")
    return a


def check_rate(value, n: int) -> np.ndarray:
    """Host playback rates: ``float64[N]`` (a scalar broadcasts), each finite and ``> 0``."""
    r = check_array("rate", value, (n,), "float").astype(np.float64)
    bad = ~(r > 0)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"rate[{i}]: {r[i].item()!r} must be finite and > 0")
    return r


def check_stop_fade(value, shape: tuple[int, ...]) -> np.ndarray:
    """Stop fade-outs ``float64[shape]``: finite and ``>= 0``, or NaN for the action's own
    (returned as ``-1``); ``None`` is NaN everywhere."""
    if value is None:
        return np.full(shape, -1.0)
    a = np.asarray(value)
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)) or a.dtype == np.bool_:
        raise TypeError(f"stop_fade: expected a real array (NaN: the action's own), got dtype {a.dtype}")
    try:
        a = np.broadcast_to(a, shape).astype(np.float64)
    except ValueError:
        raise ValueError(f"stop_fade: shape {np.shape(value)} does not broadcast to {shape}") from None
    bad = np.isinf(a) | (a < 0) | (np.abs(a) > FLOAT32_MAX)
    if bad.any():
        i = tuple(int(x) for x in np.argwhere(bad)[0])
        raise ValueError(f"stop_fade{list(i)}: {a[i].item()!r} must be >= 0 and finite (NaN: the action's own)")
    return np.where(np.isnan(a), -1.0, a)


def _leading_shapes(tree, what: str):
    import jax  # noqa: PLC0415  (this module is NumPy only at import time)

    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [(f"{what}{jax.tree_util.keystr(path)}", tuple(np.shape(x))) for path, x in leaves]


def check_commands(commands, n: int, slots: int, frames: bool = False):
    """A command batch for ``n`` characters and ``slots`` slots (``frames``: with a leading
    ``F`` axis, as :meth:`crowdsync.Crowd.run` takes); returns ``F`` (or None).

    Raises:
      TypeError: not a :class:`crowdsync.Commands`.
      ValueError: a field whose shape is not ``[F,] N`` (``reset``) or ``[F,] N, A``.
    """
    from .state import Commands  # noqa: PLC0415  (import cycle)

    if not isinstance(commands, Commands):
        raise TypeError(
            f"commands: expected a crowdsync.Commands (from Crowd.commands), got {type(commands).__name__}")
    lead = ()
    n_frames = None
    if frames:
        r = np.shape(commands.reset)
        if len(r) != 2:
            raise ValueError(
                f"commands.reset: shape {r} must be (F, {n}) for Crowd.run (stack F batches of Crowd.commands)")
        n_frames = int(r[0])
        if n_frames < 1:
            raise ValueError(f"commands.reset: shape {r} has no frame (F = 0)")
        lead = (n_frames,)
    for name, shape in _leading_shapes(commands, "commands"):
        want = lead + ((n,) if name.endswith((".reset", ".spawn", ".despawn")) else (n, slots))
        if shape != want:
            raise ValueError(f"{name}: shape {shape} must be {want} (a batch for {n} characters and {slots} slots)")
    return n_frames


def check_start_fields(lib, starts: np.ndarray, clip, priority, fade_in, fade_out, entry, values, where):
    """The start fields of a batch (``Crowd.commands``' dense cells or ``Crowd.events``'
    requested ones), checked: ``(clip, priority, fade_in, fade_out, entry code)``, each
    one value per cell.

    Args:
      lib: the crowd's :class:`crowdsync.ClipLibrary`.
      starts: ``bool`` over the cells, the ones that start an action (clip ids and
        "best" are checked there; priorities, fades and entry codes on every cell).
      values: ``values(name, x, kind)`` -> field ``x`` over the cells (checked as
        :func:`check_array`).
      where: ``where(name, bad)`` -> the first bad cell's name, e.g. ``"clip[2, 1]"``.
    """
    first = lambda bad: np.unravel_index(int(np.argmax(bad)), bad.shape)  # noqa: E731
    if isinstance(clip, str):
        clip = lib.index(clip)
    if clip is None:
        if starts.any():
            raise ValueError("clip: starts were requested but clip is None")
        clip = 0
    clip = values("clip", clip, "int").astype(np.int64)
    bad = starts & ((clip < 0) | (clip >= len(lib)))
    if bad.any():
        raise ValueError(f"{where('clip', bad)}: unknown clip id {int(clip[first(bad)])} "
                         f"(library has {len(lib)} clips)")
    priority = values("priority", priority, "float")
    fades = []
    for name, x in (("fade_in", fade_in), ("fade_out", fade_out)):
        v = values(name, x, "float")
        if (v < 0).any():
            raise ValueError(f"{where(name, v < 0)}: {v[first(v < 0)].item()!r} must be >= 0")
        fades.append(v)
    if isinstance(entry, str):
        code = np.full(starts.shape, check_entry(entry), np.int8)
    elif np.asarray(entry).dtype == np.bool_:
        code = np.where(values("entry", entry, "bool"), Entry.BEST, Entry.FIRST).astype(np.int8)
    else:
        code = values("entry", entry, "int")
        bad = (code < 0) | (code >= len(Entry))
        if bad.any():
            raise ValueError(f"{where('entry', bad)}: {int(code[first(bad)])} is not an entry code "
                             f"({_ENTRY_CODES})")
        code = code.astype(np.int8)
    cyclic = np.array([c.cyclic for c in lib.clips] + [True] * (lib.capacity - len(lib)), bool)
    bad = starts & (code == Entry.BEST) & ~cyclic[np.clip(clip, 0, lib.capacity - 1)]
    if bad.any():
        raise ValueError(f"{where('entry', bad)}: 'best' needs a cyclic clip, but clip "
                         f"{lib.clips[int(clip[first(bad)])].name!r} is not cyclic")
    return clip, priority, fades[0], fades[1], code


def check_state(state, n: int, slots: int, record: bool = False):
    """A crowd state for ``n`` characters and ``slots`` slots (from that crowd's init);
    ``record``: one that keeps what step records need."""
    from .state import CharState, CrowdState  # noqa: PLC0415  (import cycle)

    if record and getattr(state, "w_start", None) is None:
        raise ValueError(f"state: record=True needs a recording state, from crowd.init(record=True) "
                         f"(got a {type(state).__name__} without the recording fields)")

    if isinstance(state, CrowdState):  # (checked on the blocks: a field read would unpack them)
        ints, alive = np.shape(state.ints), np.shape(state.alive)
        if len(ints) != 2 or alive != ints[:1] or ints[1] % 3:
            raise ValueError(f"state: blocks of shapes ints {ints}, alive {alive} are not a crowd state's "
                             "(from Crowd.init)")
        if (ints[0], ints[1] // 3) != (n, slots):
            raise ValueError(f"state: (characters, slots) = {(ints[0], ints[1] // 3)}, this crowd's are "
                             f"{(n, slots)}: a state of another crowd?")
        first, last = state.hot, state.codes
    elif isinstance(state, CharState):
        for name in ("status", "elem"):
            shape = tuple(np.shape(getattr(state, name)))
            if shape[:2] != (n, slots):
                raise ValueError(
                    f"state.{name}: shape {shape} does not start with ({n}, {slots}): a state of another crowd?")
        first, last = state.u, state.status
    else:
        raise TypeError(f"state: expected a crowdsync.CrowdState (from Crowd.init), got {type(state).__name__}")
    # (A step donates every leaf at once: one leaf tells.)
    if getattr(first, "is_deleted", lambda: False)() or getattr(last, "is_deleted", lambda: False)():
        raise ValueError("state: its buffers were donated to an earlier step; pass the state that step returned")


def jax_leaves(tree):
    import jax  # noqa: PLC0415

    return jax.tree_util.tree_leaves(tree)
