"""Tests of the time warp (crowdsync/_engine/warp.py, SPEC §6)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from compiles import no_compiles
from hypothesis import given, settings
from hypothesis import strategies as st
from jax.test_util import check_grads
from reference import ref_optimum

from crowdsync._engine.warp import (
    acceleration_integral,
    hermite_warp,
    refine_warp,
    smooth_warp,
    step_warp,
    warp_tangents,
)

K = 12  # every hypothesis row is padded to 12 knots, so each jitted kernel compiles once
HYP = settings(deadline=None)
REL32 = 1e-6  # float32 knot exactness, relative to the row's motion-time scale


# ----------------------------------------------------------------------------------------
# A plain NumPy oracle (float64, loops), written from the spec.


def ref_tangents(T, Y, valid, tension):
    T, Y = np.asarray(T, float), np.asarray(Y, float)
    idx = np.flatnonzero(valid)
    m = np.zeros(len(T))
    if len(idx) < 2:
        return m
    sec = lambda a, b: 0.0 if T[b] == T[a] else (Y[b] - Y[a]) / (T[b] - T[a])  # noqa: E731
    for j, k in enumerate(idx):
        if j == 0:
            m[k] = sec(k, k + 1)
        elif j == len(idx) - 1:
            m[k] = sec(k - 1, k)
        else:
            card = (1 - tension) * sec(k - 1, k + 1)
            m[k] = min(max(card, 0.0), 3 * min(sec(k - 1, k), sec(k, k + 1)))
    return m


def ref_eval(T, Y, valid, m, t):
    T, Y, m = (np.asarray(x, float) for x in (T, Y, m))
    idx = np.flatnonzero(valid)
    out_y, out_v = [], []
    for x in np.atleast_1d(t):
        if len(idx) == 0:
            out_y.append(0.0), out_v.append(0.0)
            continue
        if len(idx) == 1:
            out_y.append(Y[idx[0]]), out_v.append(0.0)
            continue
        x = min(max(x, T[idx[0]]), T[idx[-1]])
        i = idx[0]
        while i < idx[-1] - 1 and T[i + 1] <= x:
            i += 1
        h = T[i + 1] - T[i]
        s = (x - T[i]) / h
        y = ((2 * s**3 - 3 * s**2 + 1) * Y[i] + (s**3 - 2 * s**2 + s) * h * m[i]
             + (-2 * s**3 + 3 * s**2) * Y[i + 1] + (s**3 - s**2) * h * m[i + 1])
        v = ((6 * s**2 - 6 * s) * Y[i] / h + (3 * s**2 - 4 * s + 1) * m[i]
             + (-6 * s**2 + 6 * s) * Y[i + 1] / h + (3 * s**2 - 2 * s) * m[i + 1])
        out_y.append(y), out_v.append(v)
    return np.array(out_y), np.array(out_v)


# ----------------------------------------------------------------------------------------
# Random knot rows: 2-12 valid knots somewhere in a row of 12, garbage elsewhere.


@st.composite
def knot_rows(draw, min_knots=2, holds=True, garbage=True):
    n = draw(st.integers(min_knots, K))
    first = draw(st.integers(0, K - n))
    dts = draw(st.lists(st.floats(0.02, 1.0), min_size=n - 1, max_size=n - 1))
    slope = st.one_of(st.just(0.0), st.floats(0.05, 3.0)) if holds else st.floats(0.05, 3.0)
    slopes = draw(st.lists(slope, min_size=n - 1, max_size=n - 1))
    # Rounded: values that are subnormal in float32 would be flushed to zero by XLA:CPU.
    t0 = round(draw(st.floats(-3.0, 3.0)), 4)
    y0 = round(draw(st.floats(0.0, 5.0)), 4)
    tension = round(draw(st.floats(0.0, 0.99)), 4)
    T = np.full(K, np.nan if garbage else 0.0)
    Y = np.full(K, np.nan if garbage else 0.0)
    if garbage:
        # Invalid slots hold anything: NaN, or stale values that break the ordering.
        T[::3], Y[::3] = -7.0, 99.0
    T[first:first + n] = t0 + np.concatenate([[0.0], np.cumsum(dts)])
    Y[first:first + n] = y0 + np.concatenate([[0.0], np.cumsum(np.multiply(dts, slopes))])
    valid = np.zeros(K, bool)
    valid[first:first + n] = True
    return dict(T=T, Y=Y, valid=valid, tension=tension, first=first, n=n)


def f32(x):
    return np.asarray(x, np.float32)


def scale_of(r):
    return 1.0 + np.abs(r["Y"][r["valid"]]).max()


# ----------------------------------------------------------------------------------------
# Values.


@HYP
@given(knot_rows())
def test_matches_numpy_oracle(r):
    T, Y, V, kappa = f32(r["T"]), f32(r["Y"]), r["valid"], r["tension"]
    sc = scale_of(r)
    m = np.asarray(warp_tangents(T, Y, V, kappa))
    m_ref = ref_tangents(T, Y, V, np.float32(kappa))
    np.testing.assert_allclose(m[V], m_ref[V], rtol=1e-5, atol=1e-5)
    assert np.all(m[~V] == 0)
    lo, hi = T[V][0], T[V][-1]
    t = np.linspace(lo - 0.3, hi + 0.3, 64, dtype=np.float32)
    y, v = smooth_warp(T, Y, V, kappa, t, return_speed=True)
    y_ref, v_ref = ref_eval(T, Y, V, m_ref, t)
    np.testing.assert_allclose(np.asarray(y), y_ref, atol=3 * REL32 * sc)
    np.testing.assert_allclose(np.asarray(v), v_ref, rtol=1e-4, atol=1e-4)


@HYP
@given(knot_rows())
def test_monotone_and_exact_at_knots(r):
    T, Y, V, kappa = f32(r["T"]), f32(r["Y"]), r["valid"], r["tension"]
    sc = scale_of(r)
    lo, hi = T[V][0], T[V][-1]
    t = np.linspace(lo - 0.5, hi + 0.5, 3001, dtype=np.float32)
    y, v = smooth_warp(T, Y, V, kappa, t, return_speed=True)
    y, v = np.asarray(y), np.asarray(v)
    assert y.dtype == np.float32
    assert np.all(np.isfinite(y)) and np.all(np.isfinite(v))
    assert np.all(np.diff(y) >= -REL32 * sc)
    assert np.all(v >= -1e-6)
    # Clamped outside the knots' range.
    assert np.all(y[t <= lo] == Y[V][0])
    np.testing.assert_allclose(y[t >= hi], Y[V][-1], atol=REL32 * sc, rtol=0)
    yk = np.asarray(smooth_warp(T, Y, V, kappa, T[V]))
    np.testing.assert_allclose(yk, Y[V], atol=REL32 * sc, rtol=0)


@HYP
@given(knot_rows(min_knots=3))
def test_speed_continuous_at_interior_knots(r):
    """Left speed (the segment ending at T_k) equals right speed (the one starting there)."""
    T, Y, V, kappa = f32(r["T"]), f32(r["Y"]), r["valid"], r["tension"]
    first, n = r["first"], r["n"]
    m = np.asarray(warp_tangents(T, Y, V, kappa))
    for k in range(first + 1, first + n - 1):
        _, right = smooth_warp(T, Y, V, kappa, T[k:k + 1], return_speed=True)
        win = [max(k - 2, first), k - 1, k, k + 1]
        _, left = step_warp(T[win], Y[win], np.bool_(k - 2 >= first), np.bool_(True), kappa, T[k])
        np.testing.assert_allclose(float(left), float(right[0]), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(float(right[0]), m[k], rtol=1e-6, atol=1e-7)


def test_speed_continuous_finite_differences():
    """The same C1 claim, measured on the values alone (float64 one-sided differences)."""
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        for _ in range(5):
            T = np.cumsum(rng.uniform(0.1, 0.8, 8))
            Y = np.cumsum(rng.uniform(0.05, 1.5, 8) * np.diff(np.r_[0.0, T]))
            V = np.ones(8, bool)
            h = 1e-6
            for k in range(1, 7):
                ys = np.asarray(smooth_warp(T, Y, V, 0.2, np.array([T[k] - h, T[k], T[k] + h])))
                left, right = (ys[1] - ys[0]) / h, (ys[2] - ys[1]) / h
                assert abs(left - right) < 1e-4 * (1 + abs(left))


@HYP
@given(knot_rows(), st.data())
def test_speed_is_the_derivative(r, data):
    T, Y, V, kappa = f32(r["T"]), f32(r["Y"]), r["valid"], r["tension"]
    lo, hi = T[V][0], T[V][-1]
    t = np.float32(data.draw(st.floats(float(lo), float(hi))))
    f = lambda x: smooth_warp(T, Y, V, kappa, x[None])[0]  # noqa: E731
    _, v = smooth_warp(T, Y, V, kappa, t[None], return_speed=True)
    np.testing.assert_allclose(float(jax.grad(f)(t)), float(v[0]), rtol=1e-5, atol=1e-5)


def four_knots(r, j):
    """The engine's window around segment j (knots j-1 .. j+2) of a row, and its flags."""
    first, last = r["first"], r["first"] + r["n"] - 1
    idx = [max(j - 1, first), j, j + 1, min(j + 2, last)]
    return idx, j - 1 >= first, j + 2 <= last


@HYP
@given(knot_rows(), st.data())
def test_step_warp_equals_smooth_warp(r, data):
    T, Y, V, kappa = f32(r["T"]), f32(r["Y"]), r["valid"], r["tension"]
    sc = scale_of(r)
    j = data.draw(st.integers(r["first"], r["first"] + r["n"] - 2))
    idx, has_prev, has_next = four_knots(r, j)
    u = np.linspace(T[j], T[j + 1], 9, dtype=np.float32)
    kt, ky = np.broadcast_to(T[idx], (9, 4)), np.broadcast_to(Y[idx], (9, 4))
    tau, speed = step_warp(kt, ky, np.bool_(has_prev), np.bool_(has_next), kappa, u)
    # ... against the full row, and against the 4-knot window with the same flags.
    y_full, v_full = smooth_warp(T, Y, V, kappa, u, return_speed=True)
    v4 = np.array([has_prev, True, True, has_next])
    garbage4 = np.where(v4, T[idx], np.nan).astype(np.float32)
    y4, sp4 = smooth_warp(garbage4, np.where(v4, Y[idx], np.nan).astype(np.float32), v4, kappa, u,
                          return_speed=True)
    for y, v in ((y_full, v_full), (y4, sp4)):
        np.testing.assert_allclose(np.asarray(tau), np.asarray(y), atol=2 * REL32 * sc, rtol=0)
        np.testing.assert_allclose(np.asarray(speed), np.asarray(v), rtol=1e-5, atol=1e-5)
    # u is clamped to the step.
    tau_c, _ = step_warp(kt[:2], ky[:2], np.bool_(has_prev), np.bool_(has_next), kappa,
                         np.array([T[j] - 1.0, T[j + 1] + 1.0], np.float32))
    np.testing.assert_allclose(np.asarray(tau_c), [Y[j], Y[j + 1]], atol=2 * REL32 * sc, rtol=0)


def test_step_warp_knot_axis_and_absent_knots():
    rng = np.random.default_rng(0)
    T = np.cumsum(rng.uniform(0.1, 0.5, (3, 5, 4)), axis=-1).astype(np.float32)
    Y = np.cumsum(rng.uniform(0.0, 0.5, (3, 5, 4)), axis=-1).astype(np.float32)
    hp, hn = rng.random((3, 5)) < 0.5, rng.random((3, 5)) < 0.5
    u = (T[..., 1] + 0.4 * (T[..., 2] - T[..., 1])).astype(np.float32)
    a = step_warp(T, Y, hp, hn, 0.3, u)
    b = step_warp(np.moveaxis(T, -1, 0), np.moveaxis(Y, -1, 0), hp, hn, 0.3, u, knot_axis=0)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # Absent knots may hold NaN; the result does not change.
    Tn = np.where(hp[..., None] & (np.arange(4) == 0), T, np.where(np.arange(4) == 0, np.nan, T))
    Tn = np.where(~hn[..., None] & (np.arange(4) == 3), np.nan, Tn).astype(np.float32)
    c = step_warp(Tn, Y, hp, hn, 0.3, u)
    for x, y in zip(a, c):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_degenerate_rows():
    T = np.array([0.0, 1.0, 2.0, 3.0], np.float32)
    Y = np.array([0.0, 1.0, 2.0, 3.0], np.float32)
    t = np.array([-1.0, 0.5, 1.5, 9.0], np.float32)
    y, v = smooth_warp(T, Y, np.array([0, 1, 0, 0], bool), 0.0, t, return_speed=True)
    np.testing.assert_array_equal(np.asarray(y), np.ones(4))
    np.testing.assert_array_equal(np.asarray(v), 0)
    y, v = smooth_warp(T, Y, np.zeros(4, bool), 0.0, t, return_speed=True)
    np.testing.assert_array_equal(np.asarray(y), 0)
    np.testing.assert_array_equal(np.asarray(v), 0)
    # A zero-length segment is a jump, right-continuous, with zero tangents beside it.
    Tz = np.array([0.0, 1.0, 1.0, 2.0], np.float32)
    Yz = np.array([0.0, 1.0, 1.5, 2.5], np.float32)
    V = np.ones(4, bool)
    m = np.asarray(warp_tangents(Tz, Yz, V))
    np.testing.assert_array_equal(m[1:3], 0)
    y = np.asarray(smooth_warp(Tz, Yz, V, 0.0, np.array([1.0 - 1e-6, 1.0], np.float32)))
    np.testing.assert_allclose(y, [1.0, 1.5], atol=1e-5)


def test_dtypes_preserved():
    T = np.array([0.0, 0.5, 1.2, 2.0])
    Y = np.array([0.0, 0.4, 1.3, 1.9])
    V = np.ones(4, bool)
    t = np.array([0.3, 1.0])
    y = smooth_warp(T.astype(np.float32), Y.astype(np.float32), V, 0.1, t.astype(np.float32))
    assert y.dtype == jnp.float32
    tau, sp = step_warp(T.astype(np.float32), Y.astype(np.float32), True, True, 0.1, np.float32(0.8))
    assert tau.dtype == sp.dtype == jnp.float32
    with jax.enable_x64(True):
        y64 = smooth_warp(T, Y, V, 0.1, t)
        tau64, sp64 = step_warp(T, Y, True, True, 0.1, 0.8)
        a64 = acceleration_integral(T, Y, V, warp_tangents(T, Y, V, 0.1))
        assert y64.dtype == tau64.dtype == sp64.dtype == a64.dtype == jnp.float64
        np.testing.assert_allclose(np.asarray(y), np.asarray(y64), rtol=1e-6)


def test_vmap_equals_batch_and_loop():
    rng = np.random.default_rng(1)
    N = 6
    T = np.cumsum(rng.uniform(0.1, 0.6, (N, 7)), axis=1).astype(np.float32)
    Y = np.cumsum(rng.uniform(0.0, 0.6, (N, 7)), axis=1).astype(np.float32)
    V = np.arange(7) < rng.integers(2, 8, (N, 1))
    kappa = rng.uniform(0, 0.9, N).astype(np.float32)
    t = (T[:, :1] + rng.uniform(-0.2, 3.0, (N, 5))).astype(np.float32)
    batched = smooth_warp(T, Y, V, kappa, t, return_speed=True)
    vm = jax.vmap(lambda *a: smooth_warp(*a, return_speed=True))(T, Y, V, kappa, t)
    for i in range(N):
        one = smooth_warp(T[i], Y[i], V[i], kappa[i], t[i], return_speed=True)
        for b, o in zip(batched, one):
            np.testing.assert_allclose(np.asarray(b[i]), np.asarray(o), rtol=1e-6, atol=1e-6)
    for b, v in zip(batched, vm):
        np.testing.assert_allclose(np.asarray(b), np.asarray(v), rtol=1e-6, atol=1e-6)


def test_jit_equals_eager():
    """Called from Python, inside the caller's jit (traced arguments), and op by op."""
    rng = np.random.default_rng(2)
    T = np.cumsum(rng.uniform(0.1, 0.6, (4, 6)), axis=1).astype(np.float32)
    Y = np.cumsum(rng.uniform(0.0, 0.6, (4, 6)), axis=1).astype(np.float32)
    V = np.ones((4, 6), bool)
    t = (T[:, :1] + rng.uniform(0.0, 2.0, (4, 3))).astype(np.float32)
    hp, hn = np.array([True, False, True, False]), np.array([True, True, False, False])
    u = (T[:, 1] + 0.3 * (T[:, 2] - T[:, 1])).astype(np.float32)
    kappa = np.float32(0.2)
    fns = [
        (lambda T, Y, V, k: smooth_warp(T, Y, V, k, t, return_speed=True), False),
        (lambda T, Y, V, k: step_warp(T[:, :4], Y[:, :4], hp, hn, k, u), True),
        (lambda T, Y, V, k: acceleration_integral(T, Y, V, warp_tangents(T, Y, V, k)), False),
        (lambda T, Y, V, k: hermite_warp(T, Y, V, warp_tangents(T, Y, V, k), t), False),
    ]
    for fn, op_by_op in fns:
        direct = fn(T, Y, V, kappa)
        jitted = jax.jit(fn)(T, Y, V, kappa)
        outs = [jitted]
        if op_by_op:  # (each op compiles on its own: seconds per function)
            with jax.disable_jit():
                outs.append(fn(T, Y, V, kappa))
        for out in outs:
            for a, b in zip(jax.tree.leaves(direct), jax.tree.leaves(out)):
                np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-6, atol=2e-6)


# ----------------------------------------------------------------------------------------
# Gradients (float64, under the x64 context so it does not leak into other test files).


def _smooth_case(seed, n=7):
    """Knots with every kink (limiter, ties, clamps) at least 1e-2 away."""
    rng = np.random.default_rng(seed)
    while True:
        h = rng.uniform(0.2, 0.8, n - 1)
        d = rng.uniform(0.1, 2.0, n - 1)
        T = np.r_[0.0, np.cumsum(h)] + rng.uniform(-1, 1)
        Y = np.r_[0.0, np.cumsum(h * d)] + rng.uniform(0, 2)
        kappa = rng.uniform(0.05, 0.6)
        card = (1 - kappa) * (Y[2:] - Y[:-2]) / (T[2:] - T[:-2])
        up = 3 * np.minimum(d[:-1], d[1:])
        if np.all(np.abs(card - up) > 1e-2) and np.all(np.abs(d[:-1] - d[1:]) > 1e-2):
            t = T[0] + (T[-1] - T[0]) * rng.uniform(0, 1, 5)
            if np.all(np.abs(t[:, None] - T[None, :]) > 1e-2):
                return T, Y, kappa, t


GRAD_TOL = dict(atol=1e-5, rtol=1e-5, eps=1e-5)  # central differences in float64


def test_check_grads_smooth_warp():
    """Order 1, forward and reverse, w.r.t. knot times, motion times, tension and t, on a
    batch of padded rows (invalid slots at both ends of each)."""
    cases = [_smooth_case(s) for s in range(3)]
    pad = lambda x: np.r_[0.0, x, 0.0]  # noqa: E731
    with jax.enable_x64(True):
        T = np.stack([pad(c[0]) for c in cases])
        Y = np.stack([pad(c[1]) for c in cases])
        kappa = np.array([c[2] for c in cases])
        t = np.stack([c[3] for c in cases])
        V = np.ones_like(T, bool)
        V[:, [0, -1]] = False

        def f(T_, Y_, k_, t_):
            y, v = smooth_warp(T_, Y_, V, k_, t_, return_speed=True)
            return y + 0.3 * v

        check_grads(f, (T, Y, kappa, t), order=1, modes=("fwd", "rev"), **GRAD_TOL)


def _step_batch():
    """Three knot sets × the four (has_prev, has_next) combinations, as one batch."""
    cases = [_smooth_case(s, n=4) for s in range(3)]
    T = np.stack([c[0] for c in cases for _ in range(4)])
    Y = np.stack([c[1] for c in cases for _ in range(4)])
    kappa = np.array([c[2] for c in cases for _ in range(4)])
    u = T[:, 1] + 0.37 * (T[:, 2] - T[:, 1])
    hp = np.array([True, False, True, False] * 3)
    hn = np.array([True, True, False, False] * 3)
    return T, Y, kappa, u, hp, hn


@pytest.mark.parametrize("order,modes", [(1, ("fwd", "rev")), (2, ("fwd",))])
def test_check_grads_step_warp(order, modes):
    """Order 1 both ways; order 2 forward-over-forward (reverse order 2 costs 3x the compiles)."""
    T, Y, kappa, u, hp, hn = _step_batch()
    with jax.enable_x64(True):
        def f(kt, ky, k_, u_):
            tau, speed = step_warp(kt, ky, hp, hn, k_, u_)
            return tau + 0.3 * speed

        check_grads(f, (T, Y, kappa, u), order=order, modes=modes, **GRAD_TOL)


def test_check_grads_through_rate_over_a_crowd():
    """A per-character rate scales character time; the warp is differentiable in it, vmapped."""
    cases = [_smooth_case(s) for s in range(4)]
    with jax.enable_x64(True):
        T = np.stack([c[0] for c in cases])
        Y = np.stack([c[1] for c in cases])
        V = np.ones_like(T, bool)
        t_real = np.stack([(c[3] - c[0][0]) / 1.3 for c in cases])
        start = T[:, :1]

        def f(rate, kappa):
            def one(T_, Y_, V_, k_, s_, tr_, r_):
                return smooth_warp(T_, Y_, V_, k_, s_ + r_ * tr_)

            return jax.vmap(one)(T, Y, V, kappa, start, t_real, rate)

        rate = np.array([1.3, 1.25, 1.35, 1.3])
        kappa = np.array([c[2] for c in cases])
        check_grads(f, (rate, kappa), order=1, modes=("fwd", "rev"), **GRAD_TOL)


def test_check_grads_acceleration_integral():
    T, Y, kappa, _ = _smooth_case(4)
    with jax.enable_x64(True):
        V = np.ones(len(T), bool)
        f = lambda T_, Y_, k_: acceleration_integral(T_, Y_, V, warp_tangents(T_, Y_, V, k_))  # noqa: E731
        check_grads(f, (T, Y, kappa), order=1, modes=("fwd", "rev"), **GRAD_TOL)


def test_acceleration_integral_matches_quadrature():
    T, Y, kappa, _ = _smooth_case(5)
    with jax.enable_x64(True):
        V = np.ones(len(T), bool)
        m = warp_tangents(T, Y, V, kappa)
        closed = float(acceleration_integral(T, Y, V, m))
        # Midpoint rule on τ''(t) from autodiff of the evaluator, segment by segment.
        acc = jax.jit(jax.vmap(jax.grad(jax.grad(lambda x: hermite_warp(T, Y, V, m, x[None])[0]))))
        n = 400
        x = T[:-1, None] + (np.arange(n) + 0.5) / n * np.diff(T)[:, None]
        total = float(jnp.sum(acc(x.ravel()).reshape(x.shape) ** 2 * (np.diff(T)[:, None] / n)))
        assert abs(closed - total) < 1e-4 * closed


def test_masked_slots_and_zero_length_segments_have_zero_finite_gradients():
    with jax.enable_x64(True):
        T = np.array([np.nan, 0.0, 0.5, 1.1, np.nan, np.inf])
        Y = np.array([np.nan, 0.0, 0.6, 1.0, -np.inf, 3.0])
        V = np.array([False, True, True, True, False, False])
        t = np.array([0.2, 0.8, 2.0])

        def f(T_, Y_, k_, t_):
            y, v = smooth_warp(T_, Y_, V, k_, t_, return_speed=True)
            a = acceleration_integral(T_, Y_, V, warp_tangents(T_, Y_, V, k_))
            return jnp.sum(y) + jnp.sum(v) + a

        # (each gradient is jitted whole: one compile instead of one per inner op)
        g = jax.jit(jax.grad(f, argnums=(0, 1, 2, 3)))(T, Y, 0.2, t)
        for x in g:
            assert np.all(np.isfinite(np.asarray(x)))
        assert np.all(np.asarray(g[0])[~V] == 0) and np.all(np.asarray(g[1])[~V] == 0)
        # A row with no valid knot at all: zero output, zero gradients.
        V0 = np.zeros(6, bool)
        g_empty = jax.jit(jax.grad(lambda T_, Y_: jnp.sum(smooth_warp(T_, Y_, V0, 0.2, t)), argnums=(0, 1)))(T, Y)
        for x in g_empty:
            np.testing.assert_array_equal(np.asarray(x), 0)

        # The engine's free slots and empty steps (knot_t[1] == knot_t[2]), every flag combination.
        kts = [np.zeros(4), np.array([0.0, 1.0, 1.0, 2.0]), np.array([0.0, 1.0, 1.0, 1.0])]
        kys = [np.zeros(4), np.array([0.0, 1.0, 1.5, 2.0]), np.array([0.0, 1.0, 1.0, 1.0])]
        kt = np.repeat(np.stack(kts), 4, axis=0)
        ky = np.repeat(np.stack(kys), 4, axis=0)
        hp = np.tile([False, False, True, True], 3)
        hn = np.tile([False, True, False, True], 3)

        def h(kt_, ky_, k_, u_):
            tau, speed = step_warp(kt_, ky_, hp, hn, k_, u_)
            return jnp.sum(tau + speed)

        gt, gy, gk, gu = jax.jit(jax.grad(h, argnums=(0, 1, 2, 3)))(kt, ky, np.full(12, 0.3), np.ones(12))
        for x in (gt, gy, gk, gu):
            assert np.all(np.isfinite(np.asarray(x)))
        # Knot 2's motion time is the (jump) value; nothing else moves it.
        np.testing.assert_array_equal(np.asarray(gt), 0)
        np.testing.assert_array_equal(np.asarray(gy), np.tile([0.0, 0.0, 1.0, 0.0], (12, 1)))
        np.testing.assert_array_equal(np.asarray(gk), 0)
        np.testing.assert_array_equal(np.asarray(gu), 0)
        # Absent neighbours holding NaN get exactly zero gradients.
        kt = np.array([np.nan, 0.0, 0.5, np.nan])
        ky = np.array([np.nan, 0.0, 0.6, np.nan])
        gt, gy = jax.jit(jax.grad(lambda a, b: jnp.sum(jnp.stack(step_warp(a, b, False, False, 0.3, 0.2))),
                                  argnums=(0, 1)))(kt, ky)
        assert np.all(np.isfinite(np.asarray(gt))) and np.all(np.isfinite(np.asarray(gy)))
        assert gt[0] == gt[3] == gy[0] == gy[3] == 0


# ----------------------------------------------------------------------------------------
# Refinement.


def walk_to_run(n=K, start=3, ramp=4, seed=0):
    """The walk action's knots while the blend shifts its step durations to a run's."""
    rng = np.random.default_rng(seed)
    walk = np.tile([0.12, 0.42], n)[: n - 1] * rng.uniform(0.95, 1.05, n - 1)
    run = np.tile([0.06, 0.30], n)[: n - 1]
    w = np.clip((np.arange(n - 1) - start) / ramp, 0, 1)
    D = (1 - w) * walk + w * run  # step durations (character time)
    T = np.r_[0.0, np.cumsum(D)]
    Y = np.r_[0.0, np.cumsum(walk)]  # the walk plays its own elements
    return T.astype(np.float32), Y.astype(np.float32)


def _assert_valid_warp(T, Y, V, m, sc):
    lo, hi = T[V][0], T[V][-1]
    t = np.linspace(lo, hi, 2001, dtype=np.float32)
    y = np.asarray(hermite_warp(T, Y, V, m, t))
    assert np.all(np.diff(y) >= -REL32 * sc)
    np.testing.assert_allclose(np.asarray(hermite_warp(T, Y, V, m, T[V])), Y[V], atol=REL32 * sc, rtol=0)


def refine_rows(rows, **kw):
    """refine_warp on a batch of 3 rows of 12 knots (every test uses this shape, so the
    L-BFGS program, slow to compile, compiles once per ``optimize_ends``)."""
    assert len(rows) == 3
    T, Y, V = (np.stack([r[i] for r in rows]) for i in range(3))
    return T, Y, V, refine_warp(T, Y, V, **kw)


def walk_rows(seeds=(0, 1, 2)):
    return [(*walk_to_run(seed=s, start=2 + s), np.ones(K, bool)) for s in seeds]


@HYP
@given(knot_rows())
def test_refine_keeps_knots_and_monotonicity(r):
    T, Y, V, kappa = f32(r["T"]), f32(r["Y"]), r["valid"], r["tension"]
    _, _, _, res = refine_rows([(T, Y, V)] + walk_rows((0, 1)), tension=kappa, steps=100)
    m = np.asarray(res.tangents[0])
    assert np.all(np.isfinite(m)) and np.all(m[~V] == 0)
    card = np.asarray(warp_tangents(T, Y, V, kappa))
    # Inside the monotone box at every knot.
    Ts, Ys = np.where(V, T, 0), np.where(V, Y, 0)
    seg = V[1:] & V[:-1]
    d = np.diff(Ys) / np.where(seg, np.diff(Ts), 1)
    dl, dr = np.r_[np.inf, np.where(seg, d, np.inf)], np.r_[np.where(seg, d, np.inf), np.inf]
    assert np.all(m >= 0) and np.all(m <= 3 * np.minimum(dl, dr) * (1 + 1e-6) + 1e-7)
    # The ends keep their one-sided secants.
    first, last = r["first"], r["first"] + r["n"] - 1
    np.testing.assert_array_equal(m[[first, last]], card[[first, last]])
    _assert_valid_warp(T, Y, V, m, scale_of(r))
    obj, obj_c = float(res.objective[0]), float(res.objective_cardinal[0])
    assert obj <= obj_c
    np.testing.assert_allclose(obj_c, float(acceleration_integral(T, Y, V, card)), rtol=1e-6)
    np.testing.assert_allclose(obj, float(acceleration_integral(T, Y, V, m)), rtol=1e-5, atol=1e-6)


def test_refine_lowers_walk_to_run_transitions_to_their_optimum():
    T, Y, V, res = refine_rows(walk_rows())
    for i in range(3):
        obj, obj_c = float(res.objective[i]), float(res.objective_cardinal[i])
        opt, _ = ref_optimum(T[i], Y[i])
        assert obj < 0.9 * obj_c  # a real reduction ...
        assert obj <= opt * (1 + 1e-4)  # ... down to the exact constrained minimum
        assert bool(res.converged[i]) and int(res.iterations[i]) < 500
        _assert_valid_warp(T[i], Y[i], V[i], np.asarray(res.tangents[i]), 1 + Y[i].max())
    # Optimizing the end tangents too (within [0, 3δ]) can only lower it further.
    _, _, _, res_e = refine_rows(walk_rows(), optimize_ends=True)
    assert np.all(np.asarray(res_e.objective) <= np.asarray(res.objective) * (1 + 1e-6))
    _assert_valid_warp(T[0], Y[0], V[0], np.asarray(res_e.tangents[0]), 1 + Y[0].max())


def test_refine_rows_are_independent():
    rows = walk_rows()
    rows[1] = (rows[1][0], rows[1][1], np.arange(K) >= 2)  # a padded row
    _, _, _, res = refine_rows(rows, tension=0.1)
    for i in range(3):
        other = [walk_rows((7,))[0], walk_rows((8,))[0]]
        other.insert(i, rows[i])
        _, _, _, alone = refine_rows(other, tension=0.1)
        np.testing.assert_array_equal(np.asarray(res.tangents[i]), np.asarray(alone.tangents[i]))
        assert int(res.iterations[i]) == int(alone.iterations[i])
    # Any leading axes (characters and slots); traced only, not compiled.
    T, Y, V = (np.stack([r[j] for r in rows]) for j in range(3))
    out = jax.eval_shape(lambda T, Y, V: refine_warp(T, Y, V), T.reshape(3, 1, K), Y.reshape(3, 1, K),
                         V.reshape(3, 1, K))
    assert out.tangents.shape == (3, 1, K) and out.iterations.shape == (3, 1) and out.converged.shape == (3, 1)


# ----------------------------------------------------------------------------------------
# Compilation.


def test_new_values_compile_nothing():
    rng = np.random.default_rng(7)

    def data():
        T = np.cumsum(rng.uniform(0.1, 0.6, (5, K)), axis=1).astype(np.float32)
        Y = np.cumsum(rng.uniform(0.0, 0.6, (5, K)), axis=1).astype(np.float32)
        V = np.arange(K) < rng.integers(2, K + 1, (5, 1))
        t = (T[:, :1] + rng.uniform(0.0, 3.0, (5, 9))).astype(np.float32)
        kappa = rng.uniform(0, 0.9, 5).astype(np.float32)
        hp, hn = rng.random(5) < 0.5, rng.random(5) < 0.5
        u = (T[:, 1] + rng.uniform(0, 1, 5) * (T[:, 2] - T[:, 1])).astype(np.float32)
        return T, Y, V, t, kappa, hp, hn, u

    def run(T, Y, V, t, kappa, hp, hn, u, steps, tol):
        out = [smooth_warp(T, Y, V, kappa, t, return_speed=True),
               step_warp(T[:, :4], Y[:, :4], hp, hn, kappa, u),
               warp_tangents(T, Y, V, kappa),
               hermite_warp(T, Y, V, warp_tangents(T, Y, V, kappa), t),
               acceleration_integral(T, Y, V, warp_tangents(T, Y, V, kappa)),
               # (a scalar tension, as in the refinement tests, whose compile this reuses)
               refine_warp(T[:3], Y[:3], V[:3], tension=float(kappa[0]), steps=steps, tol=tol)]
        jax.block_until_ready(out)

    run(*data(), 30, 1e-6)
    with no_compiles():
        run(*data(), 40, 1e-5)
        run(*data(), 10, 0.0)

    # The engine's case: step_warp inside the caller's jit with traced flags and tension.
    engine = jax.jit(jax.vmap(lambda *a: step_warp(*a)))
    T, Y, V, t, kappa, hp, hn, u = data()
    jax.block_until_ready(engine(T[:, :4], Y[:, :4], hp, hn, kappa, u))
    with no_compiles():
        T, Y, V, t, kappa, hp, hn, u = data()
        jax.block_until_ready(engine(T[:, :4], Y[:, :4], hp, hn, kappa, u))


def test_compile_counter_sees_compiles():
    """The guard above would notice a recompilation (a new shape compiles)."""
    with pytest.raises(AssertionError, match="compilation"), no_compiles():
        smooth_warp(np.arange(13, dtype=np.float32), np.arange(13, dtype=np.float32), np.ones(13, bool), 0.0,
                    np.zeros(3, np.float32))


# ----------------------------------------------------------------------------------------
# Bad input.


def test_bad_input():
    T = np.array([0.0, 1.0, 2.0], np.float32)
    Y = np.array([0.0, 1.0, 2.0], np.float32)
    V = np.ones(3, bool)
    t = np.zeros(2, np.float32)
    for kappa in (1.0, -0.1, np.nan, np.array([0.2, 1.5])):
        with pytest.raises(ValueError, match="tension"):
            smooth_warp(T, Y, V, kappa, t)
    with pytest.raises(ValueError, match="tension"):
        step_warp(np.zeros(4), np.zeros(4), True, True, 1.0, 0.0)
    with pytest.raises(ValueError, match="contiguous"):
        warp_tangents(T, Y, np.array([True, False, True]))
    with pytest.raises(ValueError, match=r"times.*non-decreasing"):
        warp_tangents(np.array([0.0, 2.0, 1.0]), Y, V)
    with pytest.raises(ValueError, match=r"taus.*non-decreasing"):
        warp_tangents(T, np.array([0.0, 2.0, 1.0]), V)
    with pytest.raises(ValueError, match="not finite"):
        warp_tangents(T, np.array([0.0, np.nan, 1.0]), V)
    with pytest.raises(ValueError, match="taus"):
        warp_tangents(T, Y[:2], V)
    with pytest.raises(TypeError, match="valid"):
        warp_tangents(T, Y, np.ones(3))
    with pytest.raises(ValueError, match="knot_t"):
        step_warp(np.zeros(3), np.zeros(3), True, True, 0.0, 0.0)
    with pytest.raises(ValueError, match="u"):
        step_warp(np.zeros((2, 4)), np.zeros((2, 4)), True, True, 0.0, np.zeros(3))
    with pytest.raises(ValueError, match="steps"):
        refine_warp(T, Y, V, steps=-1)
    with pytest.raises(ValueError, match="learning_rate"):
        refine_warp(T, Y, V, learning_rate=0.0)
    with pytest.raises(ValueError, match="tol"):
        refine_warp(T, Y, V, tol=-1.0)
    # Inside jit nothing raises: traced values skip the value checks.
    jax.jit(lambda k: smooth_warp(T, Y, V, k, t))(0.5)


def test_step_warp_commutes_with_shifts():
    """The engine may pass knots relative to the current step (float32 precision)."""
    T, Y, kappa, u, hp, hn = _step_batch()
    with jax.enable_x64(True):
        tau, speed = step_warp(T, Y, hp, hn, kappa, u)
        tau_s, speed_s = step_warp(T + 1234.5, Y - 77.25, hp, hn, kappa, u + 1234.5)
        np.testing.assert_allclose(np.asarray(tau_s), np.asarray(tau) - 77.25, rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(speed_s), np.asarray(speed), rtol=1e-9, atol=1e-9)
