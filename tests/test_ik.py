"""The two-bone leg IK: hand-computed cases and properties over random reachable targets."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import crowdsync as cs
from crowdsync.pose._ik import turn_foot, yaw_rotate

EXACT = 1e-6  # float32 arithmetic on unit-sized legs
LENGTH = 2e-5  # relative bone length after IK (float32 square roots)


def f32(*x):
    return jnp.asarray(x, jnp.float32)


# A leg of unit bones bent forwards (+Z): hip at the origin.
HIP, KNEE, ANKLE = f32(0, 0, 0), f32(0, -0.6, 0.8), f32(0, -1.2, 0)


def test_reachable_hand_computed():
    # d = 1.6: the knee sits 0.8 along the axis and 0.6 off it, towards the blended knee.
    sol = cs.pose.two_bone_ik(HIP, KNEE, ANKLE, f32(0, -1.6, 0))
    np.testing.assert_allclose(sol.ankle, [0, -1.6, 0], atol=EXACT)
    np.testing.assert_allclose(sol.knee, [0, -0.8, 0.6], atol=EXACT)
    assert float(sol.stretch) == 1.0
    assert float(sol.miss) < EXACT
    np.testing.assert_allclose(float(sol.reach), 1.6, atol=EXACT)


def test_reachable_sideways_target_keeps_the_knee_plane():
    # Target at 45 degrees in the sagittal plane, d = sqrt(2): x = d/2, h = sqrt(1 - 1/2).
    sol = cs.pose.two_bone_ik(HIP, KNEE, ANKLE, f32(0, -1, 1))
    np.testing.assert_allclose(sol.ankle, [0, -1, 1], atol=EXACT)
    # The knee is the point at distance 1 from hip and target, on the blended knee's side:
    # (0, -1, 1)/2 + (sqrt(2)/2) * (0, 1, 1)/sqrt(2) = (0, 0, 1).
    np.testing.assert_allclose(sol.knee, [0, 0, 1], atol=2 * EXACT)


def test_unreachable_clamps_the_reach_with_the_stretch():
    sol = cs.pose.two_bone_ik(HIP, KNEE, ANKLE, f32(0, -3, 0), max_stretch=0.03)
    np.testing.assert_allclose(sol.ankle, [0, -2.06, 0], atol=EXACT)
    np.testing.assert_allclose(sol.knee, [0, -1.03, 0], atol=EXACT)
    np.testing.assert_allclose(float(sol.stretch), 1.03, atol=EXACT)
    np.testing.assert_allclose(float(sol.miss), 0.94, atol=2 * EXACT)


def test_within_the_stretch_the_target_is_reached_straight():
    sol = cs.pose.two_bone_ik(HIP, KNEE, ANKLE, f32(0, -2.04, 0), max_stretch=0.03)
    np.testing.assert_allclose(sol.ankle, [0, -2.04, 0], atol=EXACT)
    np.testing.assert_allclose(sol.knee, [0, -1.02, 0], atol=EXACT)
    np.testing.assert_allclose(float(sol.stretch), 1.02, atol=EXACT)
    assert float(sol.miss) < EXACT


def test_straight_blended_leg_bends_towards_the_hint():
    sol = cs.pose.two_bone_ik(HIP, f32(0, -1, 0), f32(0, -2, 0), f32(0, -1.6, 0), hint=f32(0, 0, 1))
    np.testing.assert_allclose(sol.knee, [0, -0.8, 0.6], atol=EXACT)
    np.testing.assert_allclose(sol.ankle, [0, -1.6, 0], atol=EXACT)
    # Without a hint: some perpendicular, still exact bones and reach.
    sol = cs.pose.two_bone_ik(HIP, f32(0, -1, 0), f32(0, -2, 0), f32(0, -1.6, 0))
    np.testing.assert_allclose(float(jnp.linalg.norm(sol.knee)), 1.0, atol=EXACT)
    np.testing.assert_allclose(float(jnp.linalg.norm(sol.ankle - sol.knee)), 1.0, atol=EXACT)
    np.testing.assert_allclose(float(jnp.linalg.norm(sol.knee[jnp.asarray([0, 2])])), 0.6, atol=EXACT)


def test_nearly_straight_knee_bends_forwards_not_backwards():
    # Bones of length sqrt(1.0001) (the blended knee 1 cm behind the hip-ankle line, against
    # the hint +Z); the target at 1.6 folds the leg: x = 0.8, h = sqrt(1.0001 - 0.64).
    knee, ankle, target, hint = f32(0, -1, -0.01), f32(0, -2, 0), f32(0, -1.6, 0), f32(0, 0, 1)
    h = float(np.sqrt(1.0001 - 0.64))
    sol = cs.pose.two_bone_ik(HIP, knee, ankle, target, hint=hint)
    np.testing.assert_allclose(sol.knee, [0, -0.8, -h], atol=EXACT)         # off: folds backwards
    sol = cs.pose.two_bone_ik(HIP, knee, ankle, target, hint=hint, straight=0.15)
    np.testing.assert_allclose(sol.knee, [0, -0.8, h], atol=EXACT)          # forwards, towards the hint
    np.testing.assert_allclose(sol.ankle, target, atol=EXACT)
    # A bent knee keeps its own direction, even against the hint (beyond twice the share).
    sol = cs.pose.two_bone_ik(HIP, f32(0, -0.8, -0.6), f32(0, -1.6, 0), target, hint=hint, straight=0.15)
    np.testing.assert_allclose(sol.knee, [0, -0.8, -0.6], atol=EXACT)
    # Between the share and twice it the correction fades: a knee offset (0.1, 0, -0.2) from
    # the axis (|off| = 0.2236, thigh sqrt(1.05), so 1.455 shares) keeps 1 - 0.545 of its
    # backward part: the pole turns from (0.447, 0, -0.894) to (0.740, 0, -0.673); the leg
    # reaches its own ankle, so x = 1 and h = sqrt(0.05).
    sol = cs.pose.two_bone_ik(HIP, f32(0.1, -1, -0.2), f32(0, -2, 0), f32(0, -2, 0), hint=hint, straight=0.15)
    np.testing.assert_allclose(sol.knee, [0.16542, -1.0, -0.15046], atol=1e-5)
    sol = cs.pose.two_bone_ik(HIP, f32(0.1, -1, -0.2), f32(0, -2, 0), f32(0, -2, 0), hint=hint)
    np.testing.assert_allclose(sol.knee, [0.1, -1.0, -0.2], atol=EXACT)      # off: the blended knee


def test_too_close_folds_the_leg():
    # l1 = 1, l2 = 0.5: nothing closer than 0.5 is reachable; the leg folds along the axis.
    sol = cs.pose.two_bone_ik(HIP, f32(0, -1, 0), f32(0, -1, 0.5), f32(0, -0.2, 0))
    np.testing.assert_allclose(sol.ankle, [0, -0.5, 0], atol=EXACT)
    np.testing.assert_allclose(sol.knee, [0, -1, 0], atol=EXACT)
    np.testing.assert_allclose(float(sol.miss), 0.3, atol=EXACT)


def test_batched_equals_single_and_jit_equals_eager():
    targets = jnp.stack([f32(0, -1.6, 0), f32(0, -1, 1), f32(0, -3, 0)])
    batch = jax.jit(cs.pose.two_bone_ik)(jnp.broadcast_to(HIP, (3, 3)), jnp.broadcast_to(KNEE, (3, 3)),
                                    jnp.broadcast_to(ANKLE, (3, 3)), targets)
    for i in range(3):
        one = cs.pose.two_bone_ik(HIP, KNEE, ANKLE, targets[i])
        for a, b in zip(batch, one):
            np.testing.assert_allclose(np.asarray(a)[i], np.asarray(b), atol=EXACT)


unit = st.floats(-1.0, 1.0, allow_nan=False)
ik = jax.jit(cs.pose.two_bone_ik)


@settings(deadline=None)  # the first example compiles
@given(st.tuples(unit, unit, unit), st.tuples(unit, unit, unit), st.tuples(unit, unit, unit),
       st.floats(0.2, 1.0), st.floats(0.2, 1.0), st.floats(0.02, 0.98))
def test_random_reachable_targets(d_knee, d_ankle, d_target, l1, l2, frac):
    hip = np.array([0.1, 0.9, -0.2])
    dk, da, dt_ = (np.asarray(v, np.float64) for v in (d_knee, d_ankle, d_target))
    if min(np.linalg.norm(dk), np.linalg.norm(da), np.linalg.norm(dt_)) < 0.1:
        return  # no direction to build the case from
    knee = hip + l1 * dk / np.linalg.norm(dk)
    ankle = knee + l2 * da / np.linalg.norm(da)
    lo, hi = abs(l1 - l2), l1 + l2
    d = lo + 0.02 + frac * (hi - lo - 0.04)
    target = hip + d * dt_ / np.linalg.norm(dt_)
    sol = ik(*(jnp.asarray(x, jnp.float32) for x in (hip, knee, ankle, target)))
    k, a = np.asarray(sol.knee, np.float64), np.asarray(sol.ankle, np.float64)
    np.testing.assert_allclose(a, target, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(k - hip), l1, rtol=LENGTH, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(a - k), l2, rtol=LENGTH, atol=1e-6)
    assert float(sol.stretch) == 1.0
    # The knee bends towards the blended knee's side of the hip-target axis.
    u = (target - hip) / d
    pole = (knee - hip) - np.dot(knee - hip, u) * u
    if np.linalg.norm(pole) > 1e-3:
        assert np.dot(k - hip, pole) >= -1e-5


def test_turn_foot_is_rigid():
    pts = jnp.asarray([[0.0, 0.1, 0.0], [0.0, 0.02, 0.15], [0.05, 0.0, 0.1]], jnp.float32)
    out = turn_foot(pts, pts[0], f32(1.0, 0.1, 2.0), jnp.float32(0.7))
    d0 = np.linalg.norm(np.asarray(pts)[:, None] - np.asarray(pts)[None], axis=-1)
    d1 = np.linalg.norm(np.asarray(out)[:, None] - np.asarray(out)[None], axis=-1)
    np.testing.assert_allclose(d1, d0, atol=EXACT)
    np.testing.assert_allclose(out[0], [1.0, 0.1, 2.0], atol=EXACT)
    # +Z turns towards +X for a positive angle.
    np.testing.assert_allclose(yaw_rotate(f32(0, 0, 1), jnp.float32(np.pi / 2)), [1, 0, 0], atol=EXACT)


@pytest.mark.parametrize("stretch", [0.0, 0.05])
def test_max_stretch_is_traced(stretch):
    sol = jax.jit(cs.pose.two_bone_ik)(HIP, KNEE, ANKLE, f32(0, -2.5, 0), max_stretch=jnp.float32(stretch))
    np.testing.assert_allclose(float(sol.stretch), 1 + stretch, atol=EXACT)
