"""refine_warp on real synchronized timelines: the knots of walk→run and run→walk switches.

The built-in walk and run are synchronized by :func:`crowdsync.synchronize` (the walk
stopped when the run has joined, and the other way round, at several request times);
every action's knots come from :meth:`crowdsync.Timeline.knots` and are refined in one
batched call. benchmarks/refine.py does the same on the CMU suite.
"""

import jax
import numpy as np
import pytest
from reference import ref_optimum

import crowdsync as cs
from crowdsync._engine.warp import acceleration_integral, hermite_warp, refine_warp, warp_tangents

KNOT_TOL = 1e-6
SAMPLES = 48  # per segment, for the monotonicity check
REQUESTS = (1.3, 1.42, 1.55)  # seconds: different phases of the outgoing gait


def _secants(T, Y, V):
    """float64 secant slopes ``[B, K-1]`` of the valid segments (0 elsewhere)."""
    dt = np.diff(T, axis=1).astype(np.float64)
    seg = V[:, 1:] & V[:, :-1] & (dt > 0)
    return np.where(seg, np.diff(Y, axis=1).astype(np.float64) / np.where(seg, dt, 1.0), 0.0)


def _switch(lib, a, b, t, stop):
    return [cs.Start(0.0, 0, a, fade_in=0.0, fade_out=0.3), cs.Stop(stop, 0),
            cs.Start(t, 1, b, fade_in=0.3, fade_out=0.3)]


@pytest.fixture(scope="module")
def knots():
    """Every action's knots of 6 switches, float32 ``[B, K]`` (rows padded to the longest)."""
    lib = cs.builtin_library()
    rows = []
    joins = []
    for a, b in (("walk", "run"), ("run", "walk")):
        for t in REQUESTS:
            # Two slots and a window of 2 compile in a third of the time of the defaults.
            kw = dict(duration=3.0, max_actions=2, window=2)
            tl = cs.synchronize(lib, _switch(lib, a, b, t, t), **kw)
            join = tl.commands[2].join_time
            assert join is not None
            if join > t:  # stop the outgoing clip when the incoming one has joined (as a game does)
                tl = cs.synchronize(lib, _switch(lib, a, b, t, join), **kw)
                assert tl.commands[2].join_time == pytest.approx(join, abs=1e-9)
            joins.append(join - t)
            T, Y, V, _ = tl.knots()
            rows += [(T[i][V[i]], Y[i][V[i]]) for i in range(T.shape[0])]
    k = max(len(t) for t, _ in rows)
    T = np.zeros((len(rows), k))
    Y = np.zeros_like(T)
    V = np.zeros(T.shape, bool)
    for i, (t, y) in enumerate(rows):
        n = len(t)
        T[i, :n], Y[i, :n], V[i, :n] = t, y, True
        T[i, n:], Y[i, n:] = t[-1], y[-1]
    return T.astype(np.float32), Y.astype(np.float32), V


@pytest.fixture(scope="module")
def refined(knots):
    return jax.block_until_ready(refine_warp(*knots))


def test_the_knots_are_real_transitions(knots):
    T, Y, V = knots
    assert T.shape[0] == 12  # the outgoing and the incoming action of 6 switches
    assert V.sum(1).min() >= 3
    # The warp's speed changes across the transition in every incoming row (else nothing to refine).
    slopes = _secants(T, Y, V)
    seg = V[:, 1:] & V[:, :-1]
    spread = [np.ptp(s[m]) for s, m in zip(slopes, seg)]
    assert sum(x > 0.1 for x in spread) >= 6
    assert np.all(np.diff(T, axis=1)[seg] > 0) and np.all(np.diff(Y, axis=1)[seg] >= 0)


def test_refine_keeps_the_knots_exact(knots, refined):
    T, Y, V = knots
    at = np.asarray(hermite_warp(T, Y, V, refined.tangents, T))
    err = np.abs(at.astype(np.float64) - Y.astype(np.float64))[V]
    assert err.max() <= KNOT_TOL


def test_refine_keeps_every_warp_monotone(knots, refined):
    T, Y, V = knots
    u = np.linspace(0.0, 1.0, SAMPLES, endpoint=False, dtype=np.float32)
    t = (T[:, :-1, None] + np.diff(T, axis=1)[:, :, None] * u).reshape(T.shape[0], -1)
    seg = np.repeat(V[:, :-1] & V[:, 1:], SAMPLES, axis=1)
    y, v = hermite_warp(T, Y, V, refined.tangents, t, return_speed=True)
    y, v = np.asarray(y, np.float64), np.asarray(v, np.float64)
    both = seg[:, 1:] & seg[:, :-1]
    ulp = 8 * np.finfo(np.float32).eps * np.maximum(np.abs(y[:, 1:]), 1.0)
    assert np.all(np.diff(y, axis=1)[both] >= -ulp[both])
    assert np.all(v[seg] >= -1e-6)
    # The tangents stay in the Fritsch-Carlson box [0, 3 min(δ_{k-1}, δ_k)] (ends: the secant).
    d = _secants(T, Y, V)
    m = np.asarray(refined.tangents, np.float64)
    for r in range(T.shape[0]):
        n = int(V[r].sum())
        up = 3 * np.minimum(d[r, : n - 2], d[r, 1 : n - 1])
        assert np.all(m[r, 1 : n - 1] >= -1e-6) and np.all(m[r, 1 : n - 1] <= up * (1 + 1e-5) + 1e-6)
        np.testing.assert_allclose(m[r, [0, n - 1]], [d[r, 0], d[r, n - 2]], rtol=1e-5)


def test_refine_lowers_the_acceleration_integral(knots, refined):
    T, Y, V = knots
    obj = np.asarray(refined.objective, np.float64)
    card = np.asarray(refined.objective_cardinal, np.float64)
    # The reported objectives are the integral of the tangents they describe.
    np.testing.assert_allclose(card, np.asarray(acceleration_integral(T, Y, V, warp_tangents(T, Y, V))),
                               rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(obj, np.asarray(acceleration_integral(T, Y, V, refined.tangents)),
                               rtol=1e-5, atol=1e-9)
    assert np.all(obj <= card * (1 + 1e-6) + 1e-9)
    moving = card > 1e-3  # rows whose speed changes (not a gait alone at its own pace)
    assert moving.sum() >= 6
    assert np.all(obj[moving] < card[moving])
    assert obj.sum() < card.sum()
    assert np.all(np.asarray(refined.converged))
    # As far as it can: the exact minimum of the same problem (interior tangents in the box).
    # Two run→walk rows keep most of their integral whatever the tangents: a walk's single
    # support joined against the run's flight plays at 4.3 times its speed for 0.1 s, between
    # steps at 0.47 and 0.8; the knots themselves force that acceleration.
    exact = np.array([ref_optimum(T[r, V[r]], Y[r, V[r]], sweeps=400)[0]
                      for r in range(T.shape[0])])
    np.testing.assert_allclose(obj[moving], exact[moving], rtol=1e-4)
    assert obj.sum() <= exact.sum() * (1 + 1e-5)
