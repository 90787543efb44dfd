"""Rotation rigs: the readers' and the generator's rotations reproduce their positions."""

import dataclasses
import glob

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import crowdsync as cs
from crowdsync._geometry import quat as Q
from crowdsync._geometry import rig as R
from crowdsync.motion import _skeleton as SK

FK_TOL = 1e-4      # metres: the bound for rotations -> FK against the positions
F32_M = 5e-6       # metres: float32 FK of a 2 m skeleton (measured <= 1e-6)

NO_DEADLINE = settings(deadline=None)


@pytest.mark.parametrize("fps", [24, 60, 120])
def test_builtin_rotations_reproduce_positions(fps):
    for name, m in cs.motion.builtin_motions(fps).items():
        assert m.rotations.shape == m.positions.shape[:2] + (4,) and m.rotations.dtype == np.float32
        np.testing.assert_allclose(np.linalg.norm(m.rotations, axis=-1), 1.0, atol=1e-6)
        err = np.abs(R.motion_fk(m) - m.positions).max()
        assert err <= F32_M, (name, err)


def _mocap_files(mocap_dir):
    files = sorted(glob.glob(str(mocap_dir / "*" / "*.bvh")))
    assert files, "no BVH files in the shared mocap folder"
    return files


@pytest.mark.mocap
def test_bvh_rotations_reproduce_positions(mocap_dir):
    for f in _mocap_files(mocap_dir):
        m = cs.motion.read_bvh(f)
        err = np.abs(R.motion_fk(m) - m.positions).max()
        assert err <= FK_TOL, (f, err)


@pytest.mark.mocap
@pytest.mark.parametrize("asf, amc", [("01.asf", "01_01.amc"), ("11.asf", "11_01.amc")])
def test_asf_amc_rotations_reproduce_positions(mocap_dir, asf, amc):
    d = mocap_dir / "cmu_asfamc"
    m = cs.motion.read_asf_amc(d / asf, d / amc)
    assert np.abs(R.motion_fk(m) - m.positions).max() <= FK_TOL


@pytest.mark.mocap
def test_positions_to_rotations_on_captures(mocap_dir):
    """The general routine recovers a rig from a capture's positions and its offsets."""
    for f in _mocap_files(mocap_dir)[::4]:
        m = cs.motion.read_bvh(f)
        q = R.local_rotations_from_positions(m.positions, m.parents, m.offsets)
        p = R.rotations_fk(q, m.offsets, m.positions[:, 0], m.parents)
        assert np.abs(p - m.positions).max() <= FK_TOL, f


def test_bvh_with_moving_joint_channels_keeps_positions_and_warns():
    text = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.1
0 0 0 0 0 0 0 0 0 0 0 0
0 0 0 0 0 0 0 1 0 0 0 0
"""
    with pytest.warns(UserWarning, match="'Chest' has moving position channels"):
        m = cs.motion.parse_bvh(text, scale=0.01)
    assert m.rotations is None and m.offsets is None
    np.testing.assert_allclose(m.positions[1, 1], [0.0, 0.11, 0.0], atol=1e-7)


def test_motion_refuses_rotations_of_another_length():
    m = cs.motion.builtin_motions(60)["walk"]
    with pytest.raises(ValueError, match=r"rotations: expected shape \(10, 18, 4\)"):
        dataclasses.replace(m, positions=m.positions[:10])
    with pytest.raises(ValueError, match="rotations and offsets come together"):
        dataclasses.replace(m, offsets=None)


def test_mirrored_motion_rotations_reproduce_the_mirror():
    for name in ("walk", "punch"):
        mm = SK.mirror_motion(cs.motion.builtin_motions(60)[name])
        assert np.abs(R.motion_fk(mm) - mm.positions).max() <= F32_M


@st.composite
def rigs(draw):
    """A random tree with random offsets and rotations (so every joint's children are rigid)."""
    j = draw(st.integers(2, 9))
    parents = [-1] + [draw(st.integers(0, k - 1)) for k in range(1, j)]
    off = draw(hnp.arrays(np.float64, (j, 3), elements=st.floats(-1, 1)))
    raw = draw(hnp.arrays(np.float64, (3, j, 4), elements=st.floats(-1, 1)).filter(
        lambda q: np.all(np.linalg.norm(q, axis=-1) > 0.2)))
    root = draw(hnp.arrays(np.float64, (3, 3), elements=st.floats(-5, 5)))
    return parents, off, Q.quat_normalize(raw), root


# Found by the explore profile: a 3.4 mm child beside a 1 m one (the prior drowned the
# short child's hold on the twist when it was relative to the children's total weight).
_SHORT_BESIDE_LONG = ([-1, 0, 0], np.array([[2 ** -9] * 3, [1.0, 2 ** -9, 2 ** -9], [2 ** -9] * 3]),
                      np.full((3, 3, 4), 0.5), np.zeros((3, 3)))
# Likewise two children 1 degree apart (the twist about them is weakly held).
_TINY_BESIDE_LONG = ([-1, 0, 0], np.array([[2 ** -14] * 3, [1.0, 2 ** -14, 2 ** -14], [2 ** -14] * 3]),
                     np.full((3, 3, 4), 0.5), np.zeros((3, 3)))
_NEARLY_PARALLEL = ([-1, 0, 0], np.array([[0.9375] * 3, [0.921875, 0.9375, 0.9375], [0.9375] * 3]),
                    np.full((3, 3, 4), 0.5), np.zeros((3, 3)))


@NO_DEADLINE
@given(rig=rigs())
@example(rig=_SHORT_BESIDE_LONG)
@example(rig=_NEARLY_PARALLEL)
@example(rig=_TINY_BESIDE_LONG)
def test_positions_to_rotations_round_trip(rig):
    parents, off, q, root = rig
    p = R.rotations_fk(q, off, root, parents)
    q2 = R.local_rotations_from_positions(p, parents, off)
    p2 = R.rotations_fk(q2, off, root, parents)
    np.testing.assert_allclose(p2, p, atol=2e-5)


def test_single_child_is_the_shortest_arc():
    # A chain root -> a -> b: a's child direction turns by 90° about z; no twist about it.
    parents = [-1, 0, 1]
    off = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    p = np.array([[[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 1.0, 0.0]]])
    q = R.local_rotations_from_positions(p, parents, off)
    want = np.array([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)])      # +90° about z
    assert Q.quat_angle(q[0, 1].astype(np.float64), want) < 1e-6
    np.testing.assert_allclose(q[0, 0], [0, 0, 0, 1], atol=1e-6)  # root: child unmoved
    np.testing.assert_allclose(q[0, 2], [0, 0, 0, 1], atol=1e-6)  # leaf


@pytest.mark.parametrize("name", ["walk", "run", "jump", "hop_left"])
def test_normalized_rig_rebuilds_the_clip(name):
    """Root at (x, h·leg, z), orientation yaw(θ) ⊗ q_root, offsets × leg: the clip again."""
    m = cs.motion.builtin_motions(60)[name]
    n = cs.motion.normalize(m)
    theta = SK.heading_of(m)
    q = np.array(n.rotations, np.float64)
    q[:, n.root] = Q.quat_multiply(R.yaw_quat(theta), q[:, n.root])
    root = m.positions[:, n.root]
    p = R.rotations_fk(q, np.asarray(n.offsets) * n.leg_length, root, m.parents)
    assert np.abs(p - m.positions).max() <= F32_M
    np.testing.assert_allclose(n.local[:, n.root, 1] * n.leg_length, root[:, 1], atol=1e-6)
    # The mirrored normalized clip holds the mirrored rotations.
    mm = n.mirrored()
    np.testing.assert_allclose(mm.offsets[m.feet.left_hip], n.offsets[m.feet.right_hip] * [-1, 1, 1], atol=1e-7)
