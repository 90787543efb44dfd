"""Quaternions: hand-computed cases, Euler orders against the matrix code, the blend against float64."""

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from crowdsync._geometry import fk as _fk
from crowdsync._geometry import quat as Q

EXACT = 1e-12      # float64 identities
F32 = 2e-6         # float32 results of O(1) size
S = math.sqrt(0.5)
NO_DEADLINE = settings(deadline=None)  # the first example of a test compiles its JAX kernels

_euler_matrix = jax.jit(_fk.euler_to_matrix)
_euler_quat = jax.jit(Q.quat_from_euler)
_rotate = jax.jit(Q.quat_rotate)
_blend = jax.jit(Q.quat_blend, static_argnames="refine")

angles = st.floats(-2 * math.pi, 2 * math.pi, allow_nan=False)
quats = hnp.arrays(np.float64, (4,), elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 0.1).map(
    lambda q: q / np.linalg.norm(q))


# --- hand-computed ------------------------------------------------------------------------

def test_quarter_turn_about_z_takes_x_to_y():
    q = np.array([0.0, 0.0, S, S])
    np.testing.assert_allclose(Q.quat_rotate(q, np.array([1.0, 0.0, 0.0])), [0.0, 1.0, 0.0], atol=EXACT)
    np.testing.assert_allclose(Q.quat_to_matrix(q), [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=EXACT)


def test_product_order_is_right_first():
    qx = np.array([S, 0.0, 0.0, S])       # +90° about x
    qy = np.array([0.0, S, 0.0, S])       # +90° about y
    # qx ⊗ qy: first y (z -> x), then x (x stays x).
    v = Q.quat_rotate(Q.quat_multiply(qx, qy), np.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(v, [1.0, 0.0, 0.0], atol=EXACT)
    # By hand: (S,0,0,S)(0,S,0,S) = (0.5, 0.5, 0.5, 0.5).
    np.testing.assert_allclose(Q.quat_multiply(qx, qy), [0.5, 0.5, 0.5, 0.5], atol=EXACT)
    np.testing.assert_allclose(Q.quat_multiply(qy, qx), [0.5, 0.5, -0.5, 0.5], atol=EXACT)


def test_conjugate_inverts():
    q = np.array([0.5, 0.5, 0.5, 0.5])
    np.testing.assert_allclose(Q.quat_conjugate(q), [-0.5, -0.5, -0.5, 0.5], atol=EXACT)
    np.testing.assert_allclose(Q.quat_multiply(q, Q.quat_conjugate(q)), [0, 0, 0, 1], atol=EXACT)


@pytest.mark.parametrize("axis", range(3))
def test_half_turns_from_matrix(axis):
    m = np.diag([-1.0, -1.0, -1.0])
    m[axis, axis] = 1.0
    want = np.zeros(4)
    want[axis] = 1.0
    np.testing.assert_allclose(Q.quat_from_matrix(m), want, atol=EXACT)


def test_euler_hand_case():
    # ZXY with (90°, 90°, 0): Rz(90) Rx(90); y -> z by Rx, z stays z by Rz.
    q = Q.quat_from_euler(np.array([math.pi / 2, math.pi / 2, 0.0]), "ZXY")
    np.testing.assert_allclose(Q.quat_rotate(q, np.array([0.0, 1.0, 0.0])), [0, 0, 1], atol=EXACT)
    np.testing.assert_allclose(Q.quat_rotate(q, np.array([1.0, 0.0, 0.0])), [0, 1, 0], atol=EXACT)


def test_euler_order_must_be_axes():
    with pytest.raises(ValueError, match="order: expected letters from 'XYZ'"):
        Q.quat_from_euler(np.zeros(3), "XYW")


def test_zero_weights_give_identity():
    q = Q.quat_normalize(np.random.default_rng(0).normal(size=(3, 4)))
    np.testing.assert_array_equal(Q.quat_blend(q, np.zeros(3)), [0, 0, 0, 1])


# --- against the matrix code and float64 references ----------------------------------------

ORDERS = ["".join(o) for o in itertools.product("XYZ", repeat=3)]


@pytest.mark.parametrize("order", ORDERS)
@NO_DEADLINE
@given(a=st.tuples(angles, angles, angles))
def test_euler_matches_fk_matrices(order, a):
    a = np.array(a)
    axes = np.array([[Q.AXES.index(c) for c in order]], np.int32)
    m = np.asarray(_euler_matrix(jnp.asarray(a[None, None], jnp.float32), jnp.asarray(axes)))[0, 0]
    q = Q.quat_from_euler(a, order)
    np.testing.assert_allclose(Q.quat_to_matrix(q), m, atol=1e-5)
    # Per-joint integer orders, traced under jit, agree with the string form.
    qj = _euler_quat(jnp.asarray(a, jnp.float32), jnp.asarray(axes[0]))
    assert Q.quat_angle(np.asarray(qj, np.float64), q) < 1e-5


@NO_DEADLINE
@given(q=quats)
def test_matrix_round_trip(q):
    back = Q.quat_from_matrix(Q.quat_to_matrix(q))
    assert abs(abs(np.dot(back, q)) - 1.0) < EXACT
    m = Q.quat_to_matrix(q)
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=EXACT)
    assert np.linalg.det(m) == pytest.approx(1.0, abs=EXACT)


@NO_DEADLINE
@given(q=quats, v=hnp.arrays(np.float64, (3,), elements=st.floats(-10, 10)))
def test_rotate_matches_matrix_and_jax(q, v):
    np.testing.assert_allclose(Q.quat_rotate(q, v), Q.quat_to_matrix(q) @ v, atol=1e-10)
    got = _rotate(jnp.asarray(q, jnp.float32), jnp.asarray(v, jnp.float32))
    np.testing.assert_allclose(np.asarray(got), Q.quat_rotate(q, v), atol=F32 * 10)


@NO_DEADLINE
@given(a=quats, b=quats, t=st.floats(0, 1))
def test_slerp_constant_speed(a, b, t):
    total = Q.quat_angle(a, b)
    s = Q.quat_slerp(a, b, t)
    assert Q.quat_angle(a, s) == pytest.approx(t * total, abs=1e-7)
    assert Q.quat_angle(s, b) == pytest.approx((1 - t) * total, abs=1e-7)
    n = Q.quat_nlerp(a, b, t)
    # nlerp lies on the same great arc (angles add up), ahead or behind in time.
    assert Q.quat_angle(a, n) + Q.quat_angle(n, b) == pytest.approx(total, abs=1e-7)


def markley(q, w):
    """The float64 eigenvector average (independent reference)."""
    m = np.einsum("k,ki,kj->ij", w, q, q)
    _, vec = np.linalg.eigh(m)
    return vec[:, -1]


BLEND_TOL = {0: 1.5e-3, 1: 1.5e-5, 2: 2.5e-7}
"""Measured maxima at spread 0.5 rad (benchmarks/quat_blend.py), rounded up."""


@st.composite
def clustered(draw, spread=0.5):
    k = draw(st.integers(2, 8))
    centre = draw(quats)
    axis = draw(hnp.arrays(np.float64, (k, 3), elements=st.floats(-1, 1)).filter(
        lambda a: np.all(np.linalg.norm(a, axis=-1) > 0.1)))
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    ang = draw(hnp.arrays(np.float64, (k,), elements=st.floats(0, spread / 2)))
    signs = draw(hnp.arrays(np.float64, (k, 1), elements=st.sampled_from([-1.0, 1.0])))
    w = draw(hnp.arrays(np.float64, (k,), elements=st.floats(0, 1)).filter(lambda w: w.sum() > 0.05))
    return Q.quat_multiply(centre, Q.quat_from_axis_angle(axis, ang)) * signs, w


@pytest.mark.parametrize("refine", [0, 1, 2])
@NO_DEADLINE
@given(data=clustered())
def test_blend_against_float64_eigenvector(refine, data):
    q, w = data
    ref = markley(q, w)
    assert Q.quat_angle(Q.quat_blend(q, w, refine=refine), ref) <= BLEND_TOL[refine]
    got = _blend(
        jnp.asarray(q, jnp.float32), jnp.asarray(w, jnp.float32), refine=refine)
    assert Q.quat_angle(np.asarray(got, np.float64), ref) <= BLEND_TOL[refine] + 1e-6


@NO_DEADLINE
@given(data=clustered())
def test_blend_ignores_signs_and_scale_of_weights(data):
    q, w = data
    a = Q.quat_blend(q, w)
    b = Q.quat_blend(-q, 3.0 * w)
    assert Q.quat_angle(a, b) < 1e-9


@NO_DEADLINE
@given(a=quats, b=quats)
def test_two_equal_weights_blend_to_the_slerp_midpoint(a, b):
    if abs(np.dot(a, b)) < 0.05:   # near-opposite rotations have no unique midpoint
        return
    mid = Q.quat_slerp(a, b, 0.5)
    for r in (0, 1):
        assert Q.quat_angle(Q.quat_blend(np.stack([a, b]), np.array([0.5, 0.5]), refine=r), mid) < 1e-7


def test_continuous_flips_signs_along_frames():
    q = Q.quat_from_axis_angle(np.array([0.0, 0.0, 1.0]), np.linspace(0, 6 * math.pi, 50))
    q[::3] *= -1
    c = Q.quat_continuous(q)
    assert np.all(np.sum(c[1:] * c[:-1], -1) >= 0)
    assert np.all(np.abs(np.abs(np.sum(c * q, -1)) - 1) < EXACT)
