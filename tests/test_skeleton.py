"""Leg conventions, leg length, mirroring and the normalized skeleton."""

import dataclasses
import math

import jax
import numpy as np
import pytest

from crowdsync.motion import FootJoints, Motion
from crowdsync.motion._asfamc import read_asf_amc
from crowdsync.motion._bvh import CMU_UNIT, read_bvh
from crowdsync.motion._skeleton import (
    NormalizedMotion,
    find_feet,
    heading_of,
    leg_length,
    mirror_motion,
    mirror_permutation,
    normalize,
)

SMPL = ["Pelvis", "L_Hip", "R_Hip", "Spine1", "L_Knee", "R_Knee", "Spine2", "L_Ankle", "R_Ankle",
        "Spine3", "L_Foot", "R_Foot", "Neck", "L_Collar", "R_Collar", "Head", "L_Shoulder",
        "R_Shoulder", "L_Elbow", "R_Elbow", "L_Wrist", "R_Wrist", "L_Hand", "R_Hand"]
SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
SMPLX = ["pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
         "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
         "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
         "left_wrist", "right_wrist", "left_hand", "right_hand"]
MIXAMO = ["mixamorig:Hips", "mixamorig:LeftUpLeg", "mixamorig:LeftLeg", "mixamorig:LeftFoot",
          "mixamorig:LeftToeBase", "mixamorig:LeftToe_End", "mixamorig:RightUpLeg", "mixamorig:RightLeg",
          "mixamorig:RightFoot", "mixamorig:RightToeBase", "mixamorig:RightToe_End", "mixamorig:Spine"]
MIXAMO_PARENTS = [-1, 0, 1, 2, 3, 4, 0, 6, 7, 8, 9, 0]


def _roles(names, feet):
    return {f.name: (names[getattr(feet, f.name)] if getattr(feet, f.name) >= 0 else None)
            for f in dataclasses.fields(FootJoints)}


@pytest.mark.parametrize("names, parents, expect", [
    (SMPL, SMPL_PARENTS, ("L_Hip", "L_Knee", "L_Ankle", "L_Foot", "R_Hip", "R_Knee", "R_Ankle", "R_Foot")),
    (SMPLX, SMPL_PARENTS, ("left_hip", "left_knee", "left_ankle", "left_foot",
                           "right_hip", "right_knee", "right_ankle", "right_foot")),
    (MIXAMO, MIXAMO_PARENTS, tuple("mixamorig:" + n for n in (
        "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase"))),
], ids=["smpl", "smpl-x", "mixamo"])
def test_find_feet_name_lists(names, parents, expect):
    feet = find_feet(names, parents)
    assert tuple(_roles(names, feet).values()) == expect


@pytest.mark.mocap
@pytest.mark.parametrize("clip, expect", [
    ("cmu_mb2/02_01.bvh", ("LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase",
                           "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase")),
    ("cmu_max/131_01.bvh", ("LeftHip", "LeftKnee", "LeftAnkle", "LeftToe",
                            "RightHip", "RightKnee", "RightAnkle", "RightToe")),
    ("cmu_daz/135_04.bvh", ("lThigh", "lShin", "lFoot", "lFoot_end", "rThigh", "rShin", "rFoot", "rFoot_end")),
    ("cmu_asfamc/01", ("lfemur", "ltibia", "lfoot", "ltoes", "rfemur", "rtibia", "rfoot", "rtoes")),
])
def test_find_feet_shared_conventions(mocap_dir, clip, expect):
    if clip.endswith(".bvh"):
        m = read_bvh(mocap_dir / clip)
    else:
        m = read_asf_amc(mocap_dir / "cmu_asfamc/01.asf", mocap_dir / "cmu_asfamc/01_01.amc")
    feet = find_feet(m.joint_names, m.parents)
    assert feet == m.feet  # the readers set it
    assert tuple(_roles(m.joint_names, feet).values()) == expect


def test_find_feet_override_and_errors():
    feet = find_feet(SMPL, SMPL_PARENTS, override={"left_toe": -1, "right_toe": "R_Ankle"})
    assert feet.left_toe == -1 and feet.right_toe == SMPL.index("R_Ankle")
    legs = ["root", "a", "b", "c", "d", "e", "f"]
    parents = [-1, 0, 1, 2, 0, 4, 5]
    with pytest.raises(ValueError, match=r"left_hip.*right_ankle.*override"):
        find_feet(legs, parents)
    named = find_feet(legs, parents, override=dict(left_hip="a", left_knee="b", left_ankle="c",
                                                   right_hip=4, right_knee=5, right_ankle=6))
    assert (named.left_ankle, named.right_hip, named.left_toe) == (3, 4, -1)
    with pytest.raises(ValueError, match="unknown role 'left_heel'"):
        find_feet(SMPL, SMPL_PARENTS, override={"left_heel": 1})
    with pytest.raises(ValueError, match=r"override\['left_toe'\]: unknown joint 'L_Toe'"):
        find_feet(SMPL, SMPL_PARENTS, override={"left_toe": "L_Toe"})
    with pytest.raises(ValueError, match="not in"):
        find_feet(SMPL, SMPL_PARENTS, override={"left_toe": 99})
    # The names alone are not enough: the knee must hang below the hip.
    flat = [-1] + [0] * (len(SMPL) - 1)
    with pytest.raises(ValueError, match="chain"):
        find_feet(SMPL, flat)


@pytest.mark.mocap
def test_leg_length_matches_the_asf_bones(mocap_dir):
    m = read_asf_amc(mocap_dir / "cmu_asfamc/01.asf", mocap_dir / "cmu_asfamc/01_01.amc")
    expected = ((7.1578 + 7.49137) + (7.43386 + 7.50908)) / 2 * CMU_UNIT
    assert leg_length(m) == pytest.approx(expected, rel=1e-5)
    scaled = dataclasses.replace(m, positions=m.positions * np.float32(1.7))
    assert leg_length(scaled) == pytest.approx(1.7 * expected, rel=1e-5)


# --- mirroring ---------------------------------------------------------------------------

def test_mirror_permutation_by_names():
    perm = mirror_permutation(SMPL, SMPL_PARENTS)
    for a, b in (("L_Hip", "R_Hip"), ("L_Collar", "R_Collar"), ("L_Hand", "R_Hand")):
        assert perm[SMPL.index(a)] == SMPL.index(b)
    assert perm[SMPL.index("Spine2")] == SMPL.index("Spine2")
    mp = mirror_permutation(MIXAMO, MIXAMO_PARENTS)
    assert mp[MIXAMO.index("mixamorig:LeftToe_End")] == MIXAMO.index("mixamorig:RightToe_End")
    with pytest.raises(ValueError, match="parents"):
        mirror_permutation(["root", "Left", "Right", "x"], [-1, 0, 0, 1])


@pytest.fixture(scope="module")
def walk(mocap_dir):
    return read_bvh(mocap_dir / "cmu_mb2/02_01.bvh")


@pytest.fixture(scope="module")
def daz(mocap_dir):
    return read_bvh(mocap_dir / "cmu_daz/135_04.bvh")


@pytest.mark.mocap
def test_mirror_pairs_on_real_skeletons(walk, daz):
    p = mirror_permutation(walk.joint_names, walk.parents, walk.feet)
    n = walk.joint_names
    for a, b in (("LHipJoint", "RHipJoint"), ("LeftHandIndex1_end", "RightHandIndex1_end"), ("LThumb", "RThumb")):
        assert p[n.index(a)] == n.index(b)
    assert p[n.index("Head")] == n.index("Head")
    p = mirror_permutation(daz.joint_names, daz.parents, daz.feet)
    n = daz.joint_names
    for a, b in (("lFoot_end", "rFoot_end"), ("leftEye", "rightEye"), ("lPinky2", "rPinky2"), ("lButtock", "rButtock")):
        assert p[n.index(a)] == n.index(b)


@pytest.mark.mocap
def test_mirroring_twice_is_identity(walk, daz):
    for m in (walk, daz):
        twice = mirror_motion(mirror_motion(m))
        np.testing.assert_array_equal(twice.positions, m.positions)
        norm = normalize(m)
        back = norm.mirrored().mirrored()
        for f in ("local", "root_velocity", "heading_rate"):
            np.testing.assert_array_equal(getattr(back, f), getattr(norm, f))


@pytest.mark.mocap
def test_mirrored_normalized_equals_normalized_mirror(mocap_dir):
    m = read_bvh(mocap_dir / "cmu_mb2/06_10.bvh")  # left turns
    a = normalize(mirror_motion(m))
    b = normalize(m).mirrored()
    np.testing.assert_allclose(a.local, b.local, atol=1e-5)
    np.testing.assert_allclose(a.root_velocity, b.root_velocity, atol=1e-4)
    np.testing.assert_allclose(a.heading_rate, b.heading_rate, atol=1e-4)
    # The left foot of the mirror moves as the right foot of the original, x negated.
    f = m.feet
    np.testing.assert_allclose(b.local[:, f.left_ankle], a.local[:, f.left_ankle], atol=1e-5)
    np.testing.assert_allclose(b.local[:, f.left_ankle] * [-1, 1, 1], normalize(m).local[:, f.right_ankle],
                               atol=1e-6)


# --- normalized skeleton ----------------------------------------------------------------

def _transform(m: Motion, yaw: float, shift, scale: float = 1.0) -> Motion:
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    p = (m.positions.astype(np.float64) @ rot.T) * scale + np.array([shift[0], 0.0, shift[1]])
    return dataclasses.replace(m, positions=p.astype(np.float32))


@pytest.mark.mocap
@pytest.mark.parametrize("yaw, shift, scale", [(0.7, (3.0, -2.0), 1.0), (-2.9, (-40.0, 15.0), 1.0),
                                               (0.0, (0.0, 0.0), 0.55), (1.3, (5.0, 5.0), 1.8)])
def test_normalization_invariance(mocap_dir, yaw, shift, scale):
    m = read_bvh(mocap_dir / "cmu_mb2/06_11.bvh")  # right turns: every heading is visited
    ref = normalize(m)
    out = normalize(_transform(m, yaw, shift, scale))
    np.testing.assert_allclose(out.local, ref.local, atol=2e-5)
    np.testing.assert_allclose(out.root_velocity, ref.root_velocity, atol=2e-3)
    np.testing.assert_allclose(out.heading_rate, ref.heading_rate, atol=2e-3)
    assert out.leg_length == pytest.approx(ref.leg_length * scale, rel=1e-5)


@pytest.mark.mocap
def test_normalized_layout(walk):
    n = normalize(walk)
    assert isinstance(n, NormalizedMotion)
    assert n.local.shape == walk.positions.shape and n.local.dtype == np.float32
    assert n.root_velocity.shape == (walk.num_frames, 2) and n.heading_rate.shape == (walk.num_frames,)
    assert n.fps == 120.0 and n.feet == walk.feet and n.parents == tuple(walk.parents)
    # Root-relative horizontally, heights kept: y is the world height in leg lengths.
    np.testing.assert_allclose(n.local[:, n.root, [0, 2]], 0.0, atol=1e-6)
    np.testing.assert_allclose(n.local[..., 1] * n.leg_length, walk.positions[..., 1], rtol=1e-5, atol=1e-6)
    # The left hip is on +x and the toes point forward (+z) in the heading frame.
    assert np.all(n.local[:, walk.feet.left_hip, 0] > 0)
    assert np.all(n.local[:, walk.feet.right_hip, 0] < 0)
    # A straight walk: forward speed ≈ the clip's, little sideways drift.
    speed = np.linalg.norm(np.diff(walk.positions[:, 0, [0, 2]], axis=0), axis=-1).sum() / walk.duration
    assert n.root_velocity[:, 1].mean() * n.leg_length == pytest.approx(speed, rel=0.03)
    assert abs(n.root_velocity[:, 0].mean()) < 0.1 * n.root_velocity[:, 1].mean()
    # A registered pytree: five array leaves (with rotations and offsets), the rest static.
    leaves = jax.tree_util.tree_leaves(n)
    assert len(leaves) == 5
    total = jax.jit(lambda x: x.local.sum() + x.heading_rate.sum())(n)
    assert np.isfinite(total)


@pytest.mark.mocap
def test_heading_turns_sign(mocap_dir):
    left = normalize(read_bvh(mocap_dir / "cmu_mb2/06_10.bvh"))   # "90-degree left turns"
    right = normalize(read_bvh(mocap_dir / "cmu_mb2/06_11.bvh"))  # "90-degree right turns"
    assert np.degrees(left.heading_rate[:-1].sum() / left.fps) > 300
    assert np.degrees(right.heading_rate[:-1].sum() / right.fps) < -300


@pytest.mark.mocap
def test_heading_smoothing(walk):
    raw = heading_of(walk, heading_smoothing=0.0)
    smooth = heading_of(walk)
    # The pelvis swings with every stride; smoothing removes most of that wobble.
    assert np.std(np.diff(smooth)) < 0.5 * np.std(np.diff(raw))
    with pytest.raises(ValueError, match="heading_smoothing"):
        heading_of(walk, heading_smoothing=-1.0)
