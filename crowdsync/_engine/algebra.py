"""The support-phase algebra: phase codes and their combination table.

The combination ``a ⊕ b`` tells which support constraint two blended motions impose
together. It is commutative and associative, ``DS`` is neutral (so free slots, which hold
``DS``, need no mask), ``FL`` absorbs everything, ``ERR`` absorbs the ground phases and
``RS ⊕ LS = ERR``.
"""

from __future__ import annotations

import enum

import jax
import jax.numpy as jnp
import numpy as np


class Phase(enum.IntEnum):
    """Support phase codes (``int8``); zero is the neutral double support."""

    DS = 0  # double support: both feet on the ground
    RS = 1  # right foot only
    LS = 2  # left foot only
    FL = 3  # flight: no foot on the ground (the paper's ∅)
    ERR = 4  # incompatible combination; never in a clip


NUM_PHASES = 5


def _make_table() -> np.ndarray:
    ds, rs, ls, fl, err = (int(p) for p in Phase)
    t = np.empty((NUM_PHASES, NUM_PHASES), np.int8)
    for a in Phase:
        for b in Phase:
            if a == fl or b == fl:
                r = fl
            elif a == err or b == err:
                r = err
            elif a == ds:
                r = b
            elif b == ds:
                r = a
            elif a == b:
                r = a
            else:  # RS ⊕ LS
                r = err
            t[a, b] = r
    t.setflags(write=False)
    return t


COMBINE_TABLE: np.ndarray = _make_table()
"""``int8[5, 5]``: ``COMBINE_TABLE[a, b]`` is ``a ⊕ b``. Read-only."""


def _is_jax(x) -> bool:
    return isinstance(x, jax.Array) or isinstance(x, jax.core.Tracer)


def combine(a, b):
    """Combines two phase arrays elementwise with the algebra's table.

    Works on NumPy arrays (returns NumPy) and on JAX arrays or tracers (returns JAX),
    with broadcasting. Values must be valid phase codes in ``[0, 5)``; inside jit they are
    not checked (the gather clips).

    Args:
      a: ``int[...]`` phase codes.
      b: ``int[...]`` phase codes, broadcastable against ``a``.

    Returns:
      ``int8[...]`` the combined phases.
    """
    if _is_jax(a) or _is_jax(b):
        return combine_jnp(jnp.asarray(a), jnp.asarray(b))
    a = np.asarray(a)
    b = np.asarray(b)
    _check_codes(a, "a")
    _check_codes(b, "b")
    return COMBINE_TABLE[a.astype(np.intp), b.astype(np.intp)]


def _check_codes(x: np.ndarray, field: str) -> None:
    if not np.issubdtype(x.dtype, np.integer):
        raise TypeError(f"{field}: phase codes must be integers, got dtype {x.dtype}")
    if x.size and (x.min() < 0 or x.max() >= NUM_PHASES):
        bad = x[(x < 0) | (x >= NUM_PHASES)].ravel()[0]
        raise ValueError(f"{field}: phase code {int(bad)} out of range [0, 5)")


def combine_jnp(a: jax.Array, b: jax.Array) -> jax.Array:
    # A gather-free formulation (gathers get duplicated into
    # every consumer fusion; arithmetic does not). With codes DS=0 RS=1 LS=2 FL=3 ERR=4:
    # FL if either is FL; else ERR if either is ERR or {a, b} = {RS, LS}; else max(a, b)
    # (DS is 0, and RS ⊕ RS = RS, LS ⊕ LS = LS).
    a = a.astype(jnp.int8)
    b = b.astype(jnp.int8)
    fl = jnp.int8(Phase.FL)
    err = jnp.int8(Phase.ERR)
    m = jnp.maximum(a, b)
    clash = (a * b) == 2  # exactly RS·LS
    out = jnp.where(clash, err, m)
    return jnp.where((a == fl) | (b == fl), fl, out)


def combine_all(phases, axis: int = -1):
    """Reduces phases along ``axis`` with ``⊕`` (empty reductions give ``DS``).

    Args:
      phases: ``int[..., A, ...]`` phase codes, NumPy or JAX.
      axis: the axis to reduce.

    Returns:
      ``int8[...]`` the combination, with ``axis`` removed.
    """
    if _is_jax(phases):
        p = jnp.asarray(phases).astype(jnp.int8)
        return _combine_all_jnp(p, axis)
    p = np.asarray(phases)
    _check_codes(p, "phases")
    p = np.moveaxis(p.astype(np.int8), axis, 0)
    out = np.zeros(p.shape[1:], np.int8)
    for row in p:
        out = COMBINE_TABLE[out.astype(np.intp), row.astype(np.intp)]
    return out


def _combine_all_jnp(p: jax.Array, axis: int) -> jax.Array:
    # Closed form of the fold (commutative and associative), written as elementwise
    # max/any so XLA never routes it through a small-axis reduction fusion:
    # FL if any FL; else ERR if any ERR or both RS and LS present; else the max.
    fl = jnp.int8(Phase.FL)
    err = jnp.int8(Phase.ERR)
    any_fl = jnp.any(p == fl, axis=axis)
    any_err = jnp.any(p == err, axis=axis)
    any_rs = jnp.any(p == jnp.int8(Phase.RS), axis=axis)
    any_ls = jnp.any(p == jnp.int8(Phase.LS), axis=axis)
    m = jnp.max(p, axis=axis, initial=jnp.int8(0))
    out = jnp.where(any_err | (any_rs & any_ls), err, m)
    return jnp.where(any_fl, fl, out)


def compatible(phases, axis: int = -1):
    """True where the combination of ``phases`` along ``axis`` is not ``ERR``."""
    r = combine_all(phases, axis)
    return r != Phase.ERR
