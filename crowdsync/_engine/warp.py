"""The time warp: monotone cubic Hermite smoothing of the step knots.

For each action the knots ``(T_k, τ_k)`` (step boundaries in character time and the
action's motion time there) define a piecewise-linear warp whose speed jumps at knots.
It is smoothed by the cubic Hermite spline through the knots with cardinal tangents

    m_k = (1 - κ) (τ_{k+1} - τ_{k-1}) / (T_{k+1} - T_{k-1}),

limited to ``[0, 3 min(δ_{k-1}, δ_k)]`` (``δ`` the secant slopes of the two segments
beside the knot). That box is Fritsch and Carlson's sufficient condition for a monotone
Hermite cubic, so the warp never runs backwards whatever the knots and the tension; it is
exact at every knot (Hermite interpolation) and C1 at every knot with neighbours on both
sides. A knot with a neighbour on one side only (the first or last valid knot) takes the
one-sided secant ``δ``.

Conventions shared by every function here:

- Knots live on the last axis ``K`` with a ``valid`` mask; the valid knots form one
  contiguous run per row (a padded window). Invalid knots may hold anything, even NaN:
  they are replaced before any arithmetic, so they get exactly zero gradients.
- A zero-length segment (``T_{k+1} == T_k``) has secant 0, so the tangents beside it are
  0 as well; the warp jumps there and is right-continuous (at ``t == T_k`` it gives
  ``τ_{k+1}``). Its gradients are finite (the double-``where`` of MJX's ``math.norm``).
- Motion times must be non-decreasing along the valid run: a cyclic clip's motion time,
  kept modulo its cycle by the engine, is unwrapped around the knots by the caller.
- A row with one valid knot is the constant ``τ`` of that knot (speed 0); a row with none
  gives 0.
- Everything is branch-free, fixed-shape, dtype-preserving (float32 or float64) and
  differentiable in the knot times, motion times, evaluation times and tension.

:func:`step_warp` is the crowd engine's per-frame case (the segment of the current step
with its two neighbours, knots ``c-1 .. c+2``). :func:`refine_warp` is the
offline refinement for baking a shot: it optimizes the tangents, inside the same
monotone box, to minimize the integral of the squared warp acceleration.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import lax

__all__ = [
    "RefineResult",
    "acceleration_integral",
    "hermite_warp",
    "refine_warp",
    "smooth_warp",
    "step_warp",
    "warp_tangents",
]

# A refine_warp run stops once its objective has improved by less than `tol`
# (relative) on this many consecutive steps (a line search can return one short step).
_PATIENCE = 3
# The inverse sigmoid of the cardinal tangent is clamped this far from the box ends so the
# initial parameter is finite and has a usable gradient.
_LOGIT_EPS = 1e-2
# At most this many L-BFGS runs per row, each restarted from the best tangents so far.
_ROUNDS = 4


# ----------------------------------------------------------------------------------------
# Validation (host side; skipped for traced values, which cannot raise inside jit).


def _is_traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


# The public functions do no JAX work of their own (no eager op, so nothing to compile
# per call): they read dtypes and shapes, validate concrete values in NumPy, and pass the
# raw arguments to a jitted kernel that casts and broadcasts.


def _dtype_of(x, name: str, kind: str):
    dt = getattr(x, "dtype", None)
    dt = np.dtype(dt) if dt is not None else np.asarray(x).dtype
    if kind == "bool" and dt != np.bool_:
        raise TypeError(f"{name}: expected a bool array, got dtype {dt}")
    if kind == "real" and not (np.issubdtype(dt, np.floating) or np.issubdtype(dt, np.integer)):
        raise TypeError(f"{name}: expected a real array, got dtype {dt}")
    return dt


def _float_dtype(**named):
    """The common floating dtype of the named arrays (Python scalars are weak and do not
    count; the default float if none is floating). Raises TypeError for non-real input."""
    floats = []
    for name, x in named.items():
        dt = _dtype_of(x, name, "real")
        if hasattr(x, "dtype") and np.issubdtype(dt, np.floating):
            floats.append(dt)
    dt = functools.reduce(np.promote_types, floats) if floats else np.dtype(float)
    return np.dtype(jax.dtypes.canonicalize_dtype(dt))


def _shape(x) -> tuple:
    return tuple(jnp.shape(x))


def _lead_of(name: str, shape: tuple, lead: tuple) -> None:
    """Checks that an argument of ``shape`` broadcasts to the leading shape ``lead``."""
    try:
        ok = jnp.broadcast_shapes(shape, lead) == tuple(lead)
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"{name}: shape {shape} does not broadcast to the leading shape {lead}")


def _check_tension(tension) -> None:
    if _is_traced(tension):
        return
    k = np.asarray(tension, dtype=np.float64)
    bad = ~(np.isfinite(k) & (k >= 0.0) & (k < 1.0))
    if bad.any():
        raise ValueError(f"tension: {k[bad].ravel()[0]!r} is outside [0, 1)")


def _check_knots(times, taus, valid, t_name="times", tau_name="taus", valid_name="valid"):
    """Shape and dtype checks always; value checks (contiguous runs, order, finiteness) on
    concrete values. Returns the knots' shape ``[..., K]``."""
    _dtype_of(valid, valid_name, "bool")
    shape, tau_shape, valid_shape = _shape(times), _shape(taus), _shape(valid)
    if len(shape) < 1:
        raise ValueError(f"{t_name}: expected shape [..., K], got a scalar")
    if tau_shape != shape:
        raise ValueError(f"{tau_name}: shape {tau_shape} differs from {t_name} shape {shape}")
    if valid_shape != shape:
        raise ValueError(f"{valid_name}: shape {valid_shape} differs from {t_name} shape {shape}")
    if any(_is_traced(x) for x in (times, taus, valid)):
        return shape
    v = np.asarray(valid)
    tt = np.asarray(times, np.float64)
    yy = np.asarray(taus, np.float64)
    starts = v & ~np.concatenate([np.zeros_like(v[..., :1]), v[..., :-1]], axis=-1)
    runs = starts.sum(axis=-1)
    if (runs > 1).any():
        row = tuple(int(i) for i in np.argwhere(runs > 1)[0])
        raise ValueError(
            f"{valid_name}{list(row)}: valid knots must form one contiguous run, got {v[row].astype(int).tolist()}"
        )
    for name, x in ((t_name, tt), (tau_name, yy)):
        bad = v & ~np.isfinite(x)
        if bad.any():
            idx = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"{name}{list(idx)}: valid knot value {x[idx]!r} is not finite")
        pair = v[..., 1:] & v[..., :-1]
        dec = pair & (np.diff(x, axis=-1) < 0)
        if dec.any():
            idx = tuple(int(i) for i in np.argwhere(dec)[0])
            lo = idx[:-1] + (idx[-1],)
            hi = idx[:-1] + (idx[-1] + 1,)
            raise ValueError(
                f"{name}: must be non-decreasing along the valid knots, got {name}{list(lo)} = {x[lo]!r} "
                f"> {name}{list(hi)} = {x[hi]!r}"
            )
    return shape


# ----------------------------------------------------------------------------------------
# Kernels (elementwise, shared by the K-knot and the 4-knot paths so they agree exactly).


def _safe_div(num, den, ok):
    """``num / den`` where ``ok`` else 0, with zero (never NaN) gradients where not ``ok``."""
    return jnp.where(ok, num / jnp.where(ok, den, 1), 0)


def _secant(t0, t1, y0, y1, present):
    """Secant slope of one segment; 0 for a missing or zero-length segment."""
    dt = t1 - t0
    return _safe_div(y1 - y0, dt, present & (dt > 0))


def _cardinal(t_prev, t_next, y_prev, y_next, d_left, d_right, tension):
    """The limited cardinal tangent at a knot with neighbours on both sides."""
    span = t_next - t_prev
    m = (1 - tension) * _safe_div(y_next - y_prev, span, span > 0)
    return jnp.clip(m, 0, 3 * jnp.minimum(d_left, d_right))


def _hermite(t, t0, t1, y0, y1, m0, m1):
    """The cubic Hermite segment through ``(t0, y0)``, ``(t1, y1)`` at ``t`` (clamped).

    Returns the value and its time derivative. Written around ``y0`` and the secant so
    that no term divides by the segment length except the (guarded) secant itself.
    """
    dt = t1 - t0
    pos = dt > 0
    # Clamp with where, not clip: at t == t0 (a step's first frame) clip's tie rule would
    # send half of the gradient to t0.
    tc = jnp.where(t < t0, t0, jnp.where(t > t1, t1, t))
    # Right-continuous at a zero-length segment: s = 1 gives y1.
    s = jnp.where(pos, (tc - t0) / jnp.where(pos, dt, 1), 1)
    r = 1 - s
    h01 = s * s * (3 - 2 * s)
    h10 = s * r * r
    h11 = -s * s * r
    y = y0 + h01 * (y1 - y0) + dt * (h10 * m0 + h11 * m1)
    delta = _safe_div(y1 - y0, dt, pos)
    v = 6 * s * r * delta + r * (1 - 3 * s) * m0 + s * (3 * s - 2) * m1
    return y, v


def _pad_left(x, fill):
    return jnp.concatenate([jnp.full_like(x[..., :1], fill), x], axis=-1)


def _pad_right(x, fill):
    return jnp.concatenate([x, jnp.full_like(x[..., :1], fill)], axis=-1)


def _neighbours(times, taus, valid):
    """Per-knot secants and neighbour flags of sanitized knots ``[..., K]``."""
    seg = valid[..., :-1] & valid[..., 1:]
    delta = _secant(times[..., :-1], times[..., 1:], taus[..., :-1], taus[..., 1:], seg)
    d_left, d_right = _pad_left(delta, 0), _pad_right(delta, 0)
    has_left, has_right = _pad_left(seg, False), _pad_right(seg, False)
    return delta, d_left, d_right, has_left, has_right


def _sanitize(times, taus, valid):
    # Invalid knots may hold NaN: replace them before any arithmetic so that their
    # gradients are exactly zero rather than 0 * NaN.
    return jnp.where(valid, times, 0), jnp.where(valid, taus, 0)


def _tangents(times, taus, valid, tension):
    """Cardinal tangents of sanitized knots; ``tension`` broadcasts against ``[..., K]``."""
    _, d_left, d_right, has_left, has_right = _neighbours(times, taus, valid)
    t_prev = jnp.concatenate([times[..., :1], times[..., :-1]], axis=-1)
    t_next = jnp.concatenate([times[..., 1:], times[..., -1:]], axis=-1)
    y_prev = jnp.concatenate([taus[..., :1], taus[..., :-1]], axis=-1)
    y_next = jnp.concatenate([taus[..., 1:], taus[..., -1:]], axis=-1)
    card = _cardinal(t_prev, t_next, y_prev, y_next, d_left, d_right, tension)
    one_sided = jnp.where(has_left, d_left, jnp.where(has_right, d_right, 0))
    return jnp.where(has_left & has_right, card, one_sided)


def _evaluate(times, taus, valid, tangents, t):
    """Hermite warp of sanitized knots ``[..., K]`` at ``t`` ``[..., M]`` (same leading shape)."""
    k = valid.shape[-1]
    n = jnp.sum(valid, axis=-1, dtype=jnp.int32)[..., None]
    first = jnp.argmax(valid, axis=-1).astype(jnp.int32)[..., None]
    # Comparing t against every knot keeps shapes fixed (no searchsorted, no loop).
    below = valid[..., None, :] & (times[..., None, :] <= t[..., :, None])
    count = jnp.sum(below, axis=-1, dtype=jnp.int32)
    last_seg = first + jnp.maximum(n - 2, 0)
    i0 = jnp.clip(first + count - 1, first, last_seg)
    # With fewer than two knots both ends are the same knot: a zero-length segment.
    i1 = jnp.where(n >= 2, i0 + 1, i0)
    i1 = jnp.minimum(i1, k - 1)

    def take(x, i):
        return jnp.take_along_axis(x, i, axis=-1, mode="clip")

    return _hermite(t, take(times, i0), take(times, i1), take(taus, i0), take(taus, i1),
                    take(tangents, i0), take(tangents, i1))


def _acceleration(times, taus, valid, tangents):
    """Closed-form ∫ τ''(t)² dt of sanitized knots, summed over the segments."""
    seg = valid[..., :-1] & valid[..., 1:]
    dt = times[..., 1:] - times[..., :-1]
    ok = seg & (dt > 0)
    delta = _secant(times[..., :-1], times[..., 1:], taus[..., :-1], taus[..., 1:], seg)
    m = jnp.where(valid, tangents, 0)
    a = m[..., :-1] - delta
    b = m[..., 1:] - delta
    # τ'' = ((6s - 4) a + (6s - 2) b) / Δt on a segment, whose square integrates to
    # 4 (a² + ab + b²) / Δt.
    per_segment = _safe_div(4 * (a * a + a * b + b * b), dt, ok)
    return jnp.sum(per_segment, axis=-1)


# ----------------------------------------------------------------------------------------
# Public API.


def _cast(x, dtype, shape=None):
    x = jnp.asarray(x).astype(dtype)
    return x if shape is None else jnp.broadcast_to(x, shape)


def _check_tension_shape(tension, lead) -> None:
    _dtype_of(tension, "tension", "real")
    _lead_of("tension", _shape(tension), lead)
    _check_tension(tension)


@functools.partial(jax.jit, static_argnames=("dtype",))
def _warp_tangents(times, taus, valid, tension, dtype):
    times, taus = _cast(times, dtype), _cast(taus, dtype)
    tension = _cast(tension, dtype, times.shape[:-1])[..., None]
    times, taus = _sanitize(times, taus, valid)
    return jnp.where(valid, _tangents(times, taus, valid, tension), 0)


def warp_tangents(times, taus, valid, tension=0.0):
    """The limited cardinal tangents of the warp at its knots.

    Args:
      times: ``float[..., K]`` knot times (character time), non-decreasing along the
        valid knots.
      taus: ``float[..., K]`` motion times at the knots, non-decreasing along the valid knots.
      valid: ``bool[..., K]`` which knots exist; one contiguous run per row.
      tension: ``float[...]`` or a scalar in ``[0, 1)``: 0 is Catmull-Rom, towards 1
        the tangents shrink to zero.

    Returns:
      ``float[..., K]`` tangents ``dτ/dt`` at the knots: the cardinal tangent limited to
      ``[0, 3 min(δ_{k-1}, δ_k)]`` at interior knots, the one-sided secant at the ends of
      the run, 0 at an isolated or invalid knot. Dtype of ``times``/``taus``.

    Raises:
      ValueError: mismatched shapes, a tension outside ``[0, 1)``, or (for concrete
        arrays) valid knots that are not one contiguous run, not finite or decreasing.
      TypeError: non-real knots or a non-bool mask.
    """
    dtype = _float_dtype(times=times, taus=taus)
    shape = _check_knots(times, taus, valid)
    _check_tension_shape(tension, shape[:-1])
    return _warp_tangents(times, taus, valid, tension, dtype)


def _eval_shapes(times, taus, valid, t):
    shape = _check_knots(times, taus, valid)
    t_shape = _shape(t)
    if len(t_shape) < 1:
        raise ValueError("t: expected shape [..., M], got a scalar (use t[..., None])")
    try:
        lead = jnp.broadcast_shapes(shape[:-1], t_shape[:-1])
    except ValueError:
        raise ValueError(f"t: leading shape {t_shape[:-1]} does not broadcast against the knots' {shape[:-1]}")
    return tuple(lead), shape[-1], t_shape[-1]


@functools.partial(jax.jit, static_argnames=("dtype", "lead", "return_speed"))
def _hermite_warp(times, taus, valid, tangents, t, dtype, lead, return_speed):
    k, m = jnp.shape(times)[-1], jnp.shape(t)[-1]
    times, taus = _cast(times, dtype, (*lead, k)), _cast(taus, dtype, (*lead, k))
    valid = jnp.broadcast_to(valid, (*lead, k))
    tangents, t = _cast(tangents, dtype, (*lead, k)), _cast(t, dtype, (*lead, m))
    times, taus = _sanitize(times, taus, valid)
    tangents = jnp.where(valid, tangents, 0)
    y, v = _evaluate(times, taus, valid, tangents, t)
    return (y, v) if return_speed else y


@functools.partial(jax.jit, static_argnames=("dtype", "lead", "return_speed"))
def _smooth_warp(times, taus, valid, tension, t, dtype, lead, return_speed):
    k, m = jnp.shape(times)[-1], jnp.shape(t)[-1]
    times, taus = _cast(times, dtype, (*lead, k)), _cast(taus, dtype, (*lead, k))
    valid = jnp.broadcast_to(valid, (*lead, k))
    tension, t = _cast(tension, dtype, lead)[..., None], _cast(t, dtype, (*lead, m))
    times, taus = _sanitize(times, taus, valid)
    tangents = _tangents(times, taus, valid, tension)
    y, v = _evaluate(times, taus, valid, tangents, t)
    return (y, v) if return_speed else y


def smooth_warp(times, taus, valid, tension, t, *, return_speed=False):
    """Evaluates the smoothed (cardinal Hermite) warp at times ``t``.

    Args:
      times: ``float[..., K]`` knot times, non-decreasing along the valid knots.
      taus: ``float[..., K]`` motion times at the knots, non-decreasing along the valid knots.
      valid: ``bool[..., K]`` which knots exist; one contiguous run per row.
      tension: ``float[...]`` or a scalar in ``[0, 1)``.
      t: ``float[..., M]`` evaluation times; clamped to the valid knots' range. Its
        leading shape broadcasts against the knots'.
      return_speed: also return ``dτ/dt``.

    Returns:
      ``float[..., M]`` motion times ``τ(t)``, and with ``return_speed`` a tuple
      ``(tau, speed)`` of two such arrays. Both are evaluated at ``t`` clamped to the
      knots' range, so before the first knot the speed is the first tangent (the
      warp's continuation speed, not the zero slope of the clamped value).

    Raises:
      ValueError, TypeError: as :func:`warp_tangents`, and for a ``t`` whose shape does
        not fit.
    """
    dtype = _float_dtype(times=times, taus=taus, t=t)
    lead, _, _ = _eval_shapes(times, taus, valid, t)
    _check_tension_shape(tension, lead)
    return _smooth_warp(times, taus, valid, tension, t, dtype, lead, bool(return_speed))


def hermite_warp(times, taus, valid, tangents, t, *, return_speed=False):
    """Evaluates the Hermite warp with given knot tangents (e.g. from :func:`refine_warp`).

    Args:
      times: ``float[..., K]`` knot times, non-decreasing along the valid knots.
      taus: ``float[..., K]`` motion times, non-decreasing along the valid knots.
      valid: ``bool[..., K]`` which knots exist; one contiguous run per row.
      tangents: ``float[..., K]`` ``dτ/dt`` at the knots (monotone if each lies in
        ``[0, 3 min(δ_{k-1}, δ_k)]``; not checked).
      t: ``float[..., M]`` evaluation times, clamped to the valid knots' range.
      return_speed: also return ``dτ/dt``.

    Returns:
      ``float[..., M]`` ``τ(t)``, or ``(tau, speed)`` with ``return_speed``.

    Raises:
      ValueError, TypeError: as :func:`smooth_warp`.
    """
    dtype = _float_dtype(times=times, taus=taus, t=t, tangents=tangents)
    lead, _, _ = _eval_shapes(times, taus, valid, t)
    if _shape(tangents) != _shape(times):
        raise ValueError(f"tangents: shape {_shape(tangents)} differs from times shape {_shape(times)}")
    return _hermite_warp(times, taus, valid, tangents, t, dtype, lead, bool(return_speed))


def step_kernel(t0, t1, t2, t3, y0, y1, y2, y3, has_prev, has_next, tension, u):
    """Elementwise: segment ``[t1, t2]`` of the warp with optional neighbours 0 and 3."""
    # Absent knots are moved onto their neighbour (finite, and any NaN they held is gone).
    t0 = jnp.where(has_prev, t0, t1)
    y0 = jnp.where(has_prev, y0, y1)
    t3 = jnp.where(has_next, t3, t2)
    y3 = jnp.where(has_next, y3, y2)
    true = jnp.ones_like(has_prev)
    d0 = _secant(t0, t1, y0, y1, has_prev)
    d1 = _secant(t1, t2, y1, y2, true)
    d2 = _secant(t2, t3, y2, y3, has_next)
    m1 = jnp.where(has_prev, _cardinal(t0, t2, y0, y2, d0, d1, tension), d1)
    m2 = jnp.where(has_next, _cardinal(t1, t3, y1, y3, d1, d2, tension), d1)
    return _hermite(u, t1, t2, y1, y2, m1, m2)


@functools.partial(jax.jit, static_argnames=("knot_axis", "dtype", "lead"))
def _step_warp(knot_t, knot_tau, has_prev, has_next, tension, u, knot_axis, dtype, lead):
    knot_t, knot_tau = _cast(knot_t, dtype), _cast(knot_tau, dtype)
    ts = [lax.index_in_dim(knot_t, i, knot_axis, keepdims=False) for i in range(4)]
    ys = [lax.index_in_dim(knot_tau, i, knot_axis, keepdims=False) for i in range(4)]
    has_prev, has_next = jnp.broadcast_to(has_prev, lead), jnp.broadcast_to(has_next, lead)
    tension, u = _cast(tension, dtype, lead), _cast(u, dtype, lead)
    return step_kernel(*ts, *ys, has_prev, has_next, tension, u)


def step_warp(knot_t, knot_tau, has_prev, has_next, tension, u, *, knot_axis=-1):
    """The warp on one step from its four surrounding knots (the crowd engine's case).

    Evaluates the segment between knots 1 and 2 of the spline through knots 0..3, where
    knot 0 (the previous step boundary) exists iff ``has_prev`` and knot 3 (the next)
    iff ``has_next``; without a neighbour the tangent at knot 1 (or 2) is the one-sided
    secant. Equals :func:`smooth_warp` on the same knots with
    ``valid = [has_prev, True, True, has_next]``. Elementwise and cheap: about 60 flops
    per evaluation, no gathers. Unlike :func:`smooth_warp` it does not check knot order
    (it runs every frame inside the engine's jit, where nothing can raise). For float32
    precision over long runs, pass knot times relative to the current step's start and
    motion times relative to ``knot_tau[1]`` (the warp commutes with both shifts).

    Measured on the 2-core EPYC (benchmarks/warp.py, 10⁴ characters × 4 slots): forward
    0.33 ms in the ``[N, A, 4]`` layout, 0.20 ms in ``[4, N, A]`` (``knot_axis=0``),
    against 0.16 ms for a piecewise-linear warp; forward+backward about 2 ms.

    Args:
      knot_t: ``float[..., 4]`` knot times (character time), non-decreasing where present.
      knot_tau: ``float[..., 4]`` motion times at the knots, non-decreasing where present.
      has_prev: ``bool[...]`` whether knot 0 exists.
      has_next: ``bool[...]`` whether knot 3 exists.
      tension: ``float[...]`` or a scalar in ``[0, 1)``.
      u: ``float[...]`` evaluation time, clamped to ``[knot_t[1], knot_t[2]]``.
      knot_axis: the axis of ``knot_t``/``knot_tau`` that holds the 4 knots (-1 by
        default; e.g. 0 for a characters-minor layout ``[4, N, A]``). The leading shape
        ``[...]`` is the shape with that axis removed.

    Returns:
      ``(tau, speed)``: ``float[...]`` motion time and ``dτ/dt`` at ``u`` clamped to the
      step (so a ``u`` that rounding puts just past the step's end still gets the
      speed at its end, not 0). On a zero-length step (``knot_t[2] == knot_t[1]``)
      ``tau = knot_tau[2]`` and the speed is 0, with finite gradients.

    Raises:
      ValueError: shapes that do not fit, a concrete tension outside ``[0, 1)``.
      TypeError: non-real knots or non-bool flags.
    """
    dtype = _float_dtype(knot_t=knot_t, knot_tau=knot_tau, u=u)
    shape = _shape(knot_t)
    if len(shape) < 1:
        raise ValueError("knot_t: expected shape [..., 4], got a scalar")
    if isinstance(knot_axis, bool) or not isinstance(knot_axis, (int, np.integer)) \
            or not -len(shape) <= knot_axis < len(shape):
        raise ValueError(f"knot_axis: {knot_axis!r} is not an axis of knot_t (shape {shape})")
    axis = int(knot_axis) % len(shape)
    if shape[axis] != 4:
        raise ValueError(f"knot_t: expected 4 knots on axis {axis}, got shape {shape}")
    if _shape(knot_tau) != shape:
        raise ValueError(f"knot_tau: shape {_shape(knot_tau)} differs from knot_t shape {shape}")
    lead = shape[:axis] + shape[axis + 1:]
    for name, x in (("has_prev", has_prev), ("has_next", has_next)):
        _dtype_of(x, name, "bool")
        _lead_of(name, _shape(x), lead)
    _lead_of("u", _shape(u), lead)
    _check_tension_shape(tension, lead)
    return _step_warp(knot_t, knot_tau, has_prev, has_next, tension, u, axis, dtype, lead)


@functools.partial(jax.jit, static_argnames=("dtype",))
def _acceleration_integral(times, taus, valid, tangents, dtype):
    times, taus, tangents = _cast(times, dtype), _cast(taus, dtype), _cast(tangents, dtype)
    times, taus = _sanitize(times, taus, valid)
    return _acceleration(times, taus, valid, tangents)


def acceleration_integral(times, taus, valid, tangents):
    """The integral of the squared warp acceleration, ``∫ (d²τ/dt²)² dt``.

    Closed form per cubic segment: ``4 (a² + ab + b²) / Δt`` with ``a = m_k - δ_k`` and
    ``b = m_{k+1} - δ_k``; zero-length segments contribute 0.

    Args:
      times: ``float[..., K]`` knot times, non-decreasing along the valid knots.
      taus: ``float[..., K]`` motion times, non-decreasing along the valid knots.
      valid: ``bool[..., K]`` which knots exist; one contiguous run per row.
      tangents: ``float[..., K]`` the tangents at the knots (e.g. :func:`warp_tangents`).

    Returns:
      ``float[...]`` the integral over all valid segments, in units of τ²/t³ (1/s for
      seconds of motion and character time).

    Raises:
      ValueError, TypeError: as :func:`warp_tangents`, or tangents of another shape.
    """
    dtype = _float_dtype(times=times, taus=taus, tangents=tangents)
    shape = _check_knots(times, taus, valid)
    if _shape(tangents) != shape:
        raise ValueError(f"tangents: shape {_shape(tangents)} differs from times shape {shape}")
    return _acceleration_integral(times, taus, valid, tangents, dtype)


class RefineResult(NamedTuple):
    """What :func:`refine_warp` returns (a pytree; every leaf has the knots' leading shape).

    Attributes:
      tangents: ``float[..., K]`` the refined tangents (0 at invalid knots); feed them to
        :func:`hermite_warp`.
      objective: ``float[...]`` ``∫ τ''² dt`` with the refined tangents (the best iterate,
        never above ``objective_cardinal``).
      objective_cardinal: ``float[...]`` the same integral with the cardinal tangents.
      iterations: ``int32[...]`` optimizer steps taken by each row (all runs).
      converged: ``bool[...]`` whether the row's last run stopped on the ``tol`` rule
        (not on the ``steps`` budget).
    """

    tangents: jax.Array
    objective: jax.Array
    objective_cardinal: jax.Array
    iterations: jax.Array
    converged: jax.Array


class _RefineState(NamedTuple):
    i: jax.Array  # int32[]: steps taken
    theta: jax.Array  # float[K]: unconstrained parameters
    opt_state: optax.OptState
    obj: jax.Array  # float[]: objective at theta
    best_obj: jax.Array  # float[]: the best objective seen
    best_theta: jax.Array  # float[K]: its parameters
    stall: jax.Array  # int32[]: consecutive steps with a relative improvement below tol


class _RoundState(NamedTuple):
    r: jax.Array  # int32[]: rounds run
    best_m: jax.Array  # float[K]: the best tangents so far
    best_obj: jax.Array  # float[]: their objective
    iterations: jax.Array  # int32[]: optimizer steps over all rounds
    converged: jax.Array  # bool[]: the last round stopped on its own
    gain: jax.Array  # float[]: relative improvement made by the last round


def _refine_row(times, taus, valid, tension, steps, learning_rate, tol, optimize_ends):
    """One row ``[K]`` of :func:`refine_warp` (vmapped over the batch)."""
    times, taus = _sanitize(times, taus, valid)
    _, d_left, d_right, has_left, has_right = _neighbours(times, taus, valid)
    card = jnp.where(valid, _tangents(times, taus, valid, tension), 0)
    interior = has_left & has_right
    end = has_left ^ has_right
    # The Fritsch-Carlson box [0, 3 min(δ_{k-1}, δ_k)]: any tangents inside it keep every
    # cubic monotone. At an end only one secant exists (the missing side reads 0).
    upper = jnp.where(interior, 3 * jnp.minimum(d_left, d_right), 3 * (d_left + d_right))
    free = (interior | (end & optimize_ends)) & (upper > 0)

    def tangents_of(theta):
        return jnp.where(free, upper * jax.nn.sigmoid(theta), card)

    def objective(theta):
        return _acceleration(times, taus, valid, tangents_of(theta))

    def theta_of(m):
        # A tangent on a box end would start where the sigmoid is flat: 0.01 away from
        # the ends its slope is ~0.01, which L-BFGS's scaling absorbs (1e-3 left random
        # rows 7% above the optimum).
        ratio = jnp.clip(_safe_div(m, upper, free), _LOGIT_EPS, 1 - _LOGIT_EPS)
        return jnp.where(free, jnp.log(ratio) - jnp.log1p(-ratio), 0)

    obj_card = _acceleration(times, taus, valid, card)
    opt = optax.lbfgs(learning_rate=learning_rate)
    value_and_grad = optax.value_and_grad_from_state(objective)
    tiny = jnp.finfo(times.dtype).tiny

    def one_round(rs):
        """L-BFGS from the best tangents so far until it stalls or the budget is spent."""

        def cond(s):
            return (rs.iterations + s.i < steps) & (s.stall < _PATIENCE)

        def body(s):
            value, grad = value_and_grad(s.theta, state=s.opt_state)
            updates, opt_state = opt.update(grad, s.opt_state, s.theta, value=value, grad=grad, value_fn=objective)
            theta = optax.apply_updates(s.theta, updates)
            # A degenerate row (nothing free, zero objective) can make L-BFGS divide 0
            # by 0: keep the old parameters rather than carry NaN.
            theta = jnp.where(jnp.isfinite(theta), theta, s.theta)
            obj = objective(theta)
            better = obj < s.best_obj  # False for NaN
            best_obj = jnp.where(better, obj, s.best_obj)
            best_theta = jnp.where(better, theta, s.best_theta)
            # Progress of the iterates (monotone under the line search), not of the
            # best: the clamped start can lie above the best, and climbing back below
            # it is progress.
            rel = (s.obj - obj) / jnp.maximum(s.obj, tiny)
            stall = jnp.where(rel < tol, s.stall + 1, 0)
            return _RefineState(s.i + 1, theta, opt_state, obj, best_obj, best_theta, stall)

        theta0 = theta_of(rs.best_m)
        init = _RefineState(jnp.int32(0), theta0, opt.init(theta0), objective(theta0), rs.best_obj, theta0,
                            jnp.int32(0))
        s = lax.while_loop(cond, body, init)
        improved = s.best_obj < rs.best_obj
        best_m = jnp.where(improved, tangents_of(s.best_theta), rs.best_m)
        best_obj = jnp.where(improved, s.best_obj, rs.best_obj)
        gain = (rs.best_obj - best_obj) / jnp.maximum(rs.best_obj, tiny)
        return _RoundState(rs.r + 1, best_m, best_obj, rs.iterations + s.i, s.stall >= _PATIENCE, gain)

    def more_rounds(rs):
        # A round restarts L-BFGS from the best tangents, re-clamped 0.01 inside the box:
        # a tangent that a long step pushed against a box end, where the sigmoid's
        # gradient vanishes, is free to come back (without restarts 1 row in 100 of
        # extreme random transitions stayed 0.3-1.5% above the optimum).
        return (rs.r < _ROUNDS) & (rs.iterations < steps) & ((rs.r == 0) | (rs.gain >= tol))

    rs = _RoundState(jnp.int32(0), card, obj_card, jnp.int32(0), jnp.bool_(False), jnp.zeros_like(obj_card))
    rs = lax.while_loop(more_rounds, one_round, rs)
    return RefineResult(rs.best_m, rs.best_obj, obj_card, rs.iterations, rs.converged)


@functools.partial(jax.jit, static_argnames=("optimize_ends", "use_lr", "dtype"))
def _refine_warp(times, taus, valid, tension, steps, learning_rate, tol, optimize_ends, use_lr, dtype):
    times, taus = _cast(times, dtype), _cast(taus, dtype)
    lead, k = times.shape[:-1], times.shape[-1]
    tension = _cast(tension, dtype, lead)
    steps, learning_rate, tol = _cast(steps, jnp.int32), _cast(learning_rate, dtype), _cast(tol, dtype)
    flat = lambda x, *tail: x.reshape((-1, *tail))  # noqa: E731
    row = functools.partial(_refine_row, steps=steps, learning_rate=learning_rate if use_lr else None, tol=tol,
                            optimize_ends=optimize_ends)
    # optax mixes Python floats with int32 step counts, which the strict dtype promotion
    # of crowdsync's tests rejects; every dtype here is explicit, so nothing else changes.
    with jax.numpy_dtype_promotion("standard"):
        out = jax.vmap(row)(flat(times, k), flat(taus, k), flat(valid, k), flat(tension))
    return RefineResult(out.tangents.reshape(*lead, k), *(x.reshape(lead) for x in out[1:]))


def refine_warp(times, taus, valid, *, tension=0.0, steps=500, learning_rate=None, tol=1e-6,
                optimize_ends=False) -> RefineResult:
    """Optimizes the knot tangents to minimize ``∫ τ''² dt`` (offline, for baking a shot).

    The warp stays the Hermite spline through the knots, so every knot stays exact by
    construction; each optimized tangent is ``m_k = 3 min(δ_{k-1}, δ_k) · sigmoid(θ_k)``,
    which cannot leave the monotone box, so the warp stays monotone at every iterate.
    ``θ`` starts at the cardinal tangents (inverse sigmoid, clamped 0.01 inside the box)
    and is optimized by optax's L-BFGS with its zoom line search, each row on its own
    (vmapped ``lax.while_loop``, so rows stop independently). A run stops when the
    objective improved by less than ``tol`` (relative) on 3 consecutive steps; then
    L-BFGS restarts from the best tangents, re-clamped inside the box (a tangent pushed
    onto a box end sits where the sigmoid's gradient vanishes, a false stationary point),
    up to 4 runs or until a run gains less than ``tol``, within ``steps`` steps in all.
    The best iterate per row is kept, so the result is never worse than the cardinal
    spline. The objective is a convex quadratic in the tangents over a box; measured on
    300 random 12-knot timelines in float32, the result is within 2e-7 of its exact
    minimum (median 16 steps, worst row 6e-5), where Adam (lr 0.05) took up to 500 steps
    and stayed up to 4% above it.

    Endpoint tangents (first and last valid knot) keep the one-sided secant by default,
    as the real-time warp does (the first knot of a joining action has a secant
    tangent), so a baked shot differs from the real-time one only at interior knots.
    With ``optimize_ends=True`` they are optimized too, within ``[0, 3δ]``. Tangents
    whose box is empty (a neighbouring segment with zero slope) stay 0.

    Reverse-mode differentiation through the optimizer is not supported
    (``lax.while_loop``): treat the refined tangents as data, then :func:`hermite_warp`
    with them is differentiable as usual. The compiled function depends only on shapes, dtypes, ``optimize_ends`` and
    whether ``learning_rate`` is None: new knots, tension, ``steps``, ``learning_rate``
    or ``tol`` values do not recompile.

    Args:
      times: ``float[..., K]`` knot times, non-decreasing along the valid knots.
      taus: ``float[..., K]`` motion times, non-decreasing along the valid knots.
      valid: ``bool[..., K]`` which knots exist; one contiguous run per row.
      tension: ``float[...]`` or a scalar in ``[0, 1)``: the cardinal spline to start from
        (and to compare with).
      steps: maximum number of optimizer steps per row over all runs, an integer >= 0.
      learning_rate: None (the default) lets the line search choose each step; a float
        > 0 scales the L-BFGS direction before the line search.
      tol: relative improvement below which a step counts as flat, >= 0.
      optimize_ends: also optimize the endpoint tangents.

    Returns:
      A :class:`RefineResult`.

    Raises:
      ValueError: as :func:`warp_tangents`, or a bad ``steps``, ``learning_rate``, ``tol``.
      TypeError: ``optimize_ends`` not a bool.
    """
    dtype = _float_dtype(times=times, taus=taus)
    shape = _check_knots(times, taus, valid)
    _check_tension_shape(tension, shape[:-1])
    if not _is_traced(steps):
        st = np.asarray(steps)
        if isinstance(steps, bool) or st.ndim or not np.issubdtype(st.dtype, np.integer) or st < 0:
            raise ValueError(f"steps: {steps!r} must be an integer >= 0")
    if learning_rate is not None and not _is_traced(learning_rate):
        if not (np.ndim(learning_rate) == 0 and np.isfinite(learning_rate) and learning_rate > 0):
            raise ValueError(f"learning_rate: {learning_rate!r} must be None or finite and > 0")
    if not _is_traced(tol) and not (np.ndim(tol) == 0 and np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tol: {tol!r} must be finite and >= 0")
    if not isinstance(optimize_ends, bool):
        raise TypeError(f"optimize_ends: expected a bool, got {optimize_ends!r}")
    use_lr = learning_rate is not None
    return _refine_warp(times, taus, valid, tension, steps, learning_rate if use_lr else 1.0, tol, optimize_ends,
                        use_lr, dtype)
