"""Host-side validation at the API boundary (SPEC §9): errors name the field and the value."""

from __future__ import annotations

import math
import numbers

import numpy as np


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
    if positive and not v > 0:
        raise ValueError(f"{name}: {value!r} must be > 0")
    if nonnegative and not v >= 0:
        raise ValueError(f"{name}: {value!r} must be >= 0")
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


def check_entry(value, cyclic: bool | None = None, clip_name: str | None = None) -> bool:
    """Returns True for ``"best"``."""
    if value not in ("first", "best"):
        raise ValueError(f"entry: {value!r} must be 'first' or 'best'")
    if value == "best" and cyclic is False:
        raise ValueError(f"entry: 'best' needs a cyclic clip, but clip {clip_name!r} is not cyclic")
    return value == "best"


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
        bad = ~np.isfinite(a.astype(np.float64))
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"{name}{list(idx)}: {a[idx]!r} must be finite")
    return a
