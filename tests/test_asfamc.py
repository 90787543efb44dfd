"""ASF/AMC import: the CMU pairs, agreement with the BVH conversion, kinematics, bad files."""

import re

import numpy as np
import pytest

from crowdsync.motion._asfamc import read_asf_amc
from crowdsync.motion._bvh import CMU_UNIT, MotionFileError, read_bvh
from crowdsync.motion._skeleton import leg_length

ASF = """# a test skeleton
:version 1.10
:name TEST
:units
  mass 1.0
  length 1.0
  angle deg
:documentation
  free text: with a colon
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name up
     direction 0 1 0
     length 2
     axis 0 0 0 XYZ
    dof rx ry rz
    limits (-180.0 180.0)
           (-180.0 180.0)
           (-180.0 180.0)
  end
  begin
     id 2
     name arm
     direction 1 0 0
     length 3
     axis 0 0 90 XYZ
    dof rx
    limits (-180 180)
  end
:hierarchy
  begin
    root up
    up arm
  end
"""

AMC = """# comment
:FULLY-SPECIFIED
:DEGREES
1
root 1 2 3 0 0 0
up 0 0 0
arm 0
2
root 0 0 0 0 90 0
up 90 0 0
arm 90
"""


def _write(tmp_path, asf=ASF, amc=AMC, crlf=False):
    a, m = tmp_path / "t.asf", tmp_path / "t_01.amc"
    nl = "\r\n" if crlf else "\n"
    a.write_bytes(asf.replace("\n", nl).encode())
    m.write_bytes(amc.replace("\n", nl).encode())
    return a, m


def test_kinematics_by_hand(tmp_path):
    a, m = _write(tmp_path, crlf=True)
    mo = read_asf_amc(a, m, scale=1.0, fps=60.0)
    assert mo.joint_names == ("root", "up", "arm", "arm_end")
    assert list(mo.parents) == [-1, 0, 1, 2]
    assert mo.fps == 60.0 and mo.name == "t_01" and mo.num_frames == 2
    p = mo.positions
    # Frame 1: the rest pose, each joint at its bone's start, the End Site at the tip.
    np.testing.assert_allclose(p[0], [[1, 2, 3], [1, 2, 3], [1, 4, 3], [4, 4, 3]], atol=1e-6)
    # Frame 2: root Ry(90); up Rx(90) turns the bone (0,2,0) to (0,0,2), then Ry(90) to
    # (2,0,0). The arm's frame is C = Rz(90), so its rx turns it about the up bone's Y:
    # C Rx(90) Cᵀ (3,0,0) = (0,0,-3), then Ry90 Rx90 gives (0,3,0).
    np.testing.assert_allclose(p[1], [[0, 0, 0], [0, 0, 0], [2, 0, 0], [2, 3, 0]], atol=1e-5)
    # Default scale from ":units length 1.0": inches.
    np.testing.assert_allclose(read_asf_amc(a, m).positions, p * 0.0254, rtol=1e-6, atol=1e-7)


def test_radians_and_root_order(tmp_path):
    asf = ASF.replace("angle deg", "angle rad").replace("axis 0 0 90 XYZ", f"axis 0 0 {np.pi / 2!r} XYZ")
    asf = asf.replace("order TX TY TZ RX RY RZ", "order RX RY RZ TX TY TZ")
    amc = AMC.replace(":DEGREES\n", "").replace("root 1 2 3 0 0 0", "root 0 0 0 1 2 3")
    amc = amc.replace("root 0 0 0 0 90 0", f"root 0 {np.pi / 2!r} 0 0 0 0").replace("up 90 0 0", f"up {np.pi / 2!r} 0 0")
    amc = amc.replace("arm 90", f"arm {np.pi / 2!r}")
    a, m = _write(tmp_path, asf, amc)
    (tmp_path / "ref").mkdir()
    ref = read_asf_amc(*_write(tmp_path / "ref", ASF, AMC), scale=1.0)
    np.testing.assert_allclose(read_asf_amc(a, m, scale=1.0).positions, ref.positions, atol=1e-5)


@pytest.mark.mocap
@pytest.mark.parametrize("subject, trial, frames", [("01", "01_01", 2751), ("11", "11_01", 597)])
def test_cmu_pairs_parse(mocap_dir, subject, trial, frames):
    d = mocap_dir / "cmu_asfamc"
    m = read_asf_amc(d / f"{subject}.asf", d / f"{trial}.amc")
    assert m.positions.shape == (frames, 38, 3)
    assert np.all(np.isfinite(m.positions))
    assert m.fps == 120.0 and m.name == trial
    f = m.feet
    assert [m.joint_names[i] for i in (f.left_hip, f.left_knee, f.left_ankle, f.left_toe)] == [
        "lfemur", "ltibia", "lfoot", "ltoes"]
    assert 0.7 < leg_length(m) < 0.95
    toes = m.positions[:, [f.left_toe, f.right_toe], 1]
    assert -0.1 < np.percentile(toes, 5) < 0.1


# Joints matched by bone: the cgspeed mb2 names of the ASF bones (same order).
BVH_OF_BONE = dict(zip(
    ["root", "lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes", "ltoes_end", "rhipjoint", "rfemur",
     "rtibia", "rfoot", "rtoes", "rtoes_end", "lowerback", "upperback", "thorax", "lowerneck",
     "upperneck", "head", "head_end", "lclavicle", "lhumerus", "lradius", "lwrist", "lhand",
     "lfingers", "lfingers_end", "lthumb", "lthumb_end", "rclavicle", "rhumerus", "rradius",
     "rwrist", "rhand", "rfingers", "rfingers_end", "rthumb", "rthumb_end"],
    ["Hips", "LHipJoint", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase", "LeftToeBase_end",
     "RHipJoint", "RightUpLeg", "RightLeg", "RightFoot", "RightToeBase", "RightToeBase_end",
     "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "Head_end", "LeftShoulder", "LeftArm",
     "LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandIndex1", "LeftHandIndex1_end", "LThumb",
     "LThumb_end", "RightShoulder", "RightArm", "RightForeArm", "RightHand", "RightFingerBase",
     "RightHandIndex1", "RightHandIndex1_end", "RThumb", "RThumb_end"]))
LOWER_BODY = ["root", "lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes", "ltoes_end", "rhipjoint",
              "rfemur", "rtibia", "rfoot", "rtoes", "rtoes_end", "lowerback", "upperback", "thorax"]


def _matched(amc_motion, bvh_motion):
    ia = [amc_motion.joint_names.index(b) for b in BVH_OF_BONE]
    ib = [bvh_motion.joint_names.index(BVH_OF_BONE[b]) for b in BVH_OF_BONE]
    return amc_motion.positions[:, ia], bvh_motion.positions[:, ib]


@pytest.mark.mocap
def test_bvh_and_amc_of_trial_01_01_agree(mocap_dir, tmp_path):
    d = mocap_dir / "cmu_asfamc"
    amc = read_asf_amc(d / "01.asf", d / "01_01.amc")
    bvh = read_bvh(mocap_dir / "cmu_mb2/01_01.bvh")  # T-pose frame dropped
    assert amc.num_frames == bvh.num_frames == 2751
    a, b = _matched(amc, bvh)
    err = np.linalg.norm(a - b, axis=-1)  # [F, 38] metres
    names = list(BVH_OF_BONE)
    lower = [names.index(n) for n in LOWER_BODY]
    # Legs, pelvis and spine up to the thorax: the same to well under 1 mm (measured 0.005 mm).
    assert err[:, lower].max() < 1e-3
    # Above the thorax the cgspeed conversion drops two bones: the neck and the clavicles
    # hang from the thorax's start (BVH offset 0 0 0) instead of its end, and the hand
    # joints sit at the wrist's start. So the neck is off by exactly the thorax's length...
    thorax_len = 2.06488 * CMU_UNIT
    neck = names.index("lowerneck")
    np.testing.assert_allclose(err[:, neck], thorax_len, atol=1e-3)
    # ...and with those two bone lengths set to zero in the ASF, every joint agrees.
    text = (d / "01.asf").read_text()
    for bone in ("thorax", "lwrist", "rwrist"):
        text, n = re.subn(rf"(name {bone}\s*\n\s*direction[^\n]*\n\s*length\s+)\S+", r"\g<1>0", text)
        assert n == 1
    (tmp_path / "01_collapsed.asf").write_text(text)
    collapsed = read_asf_amc(tmp_path / "01_collapsed.asf", d / "01_01.amc")
    a, b = _matched(collapsed, bvh)
    assert np.linalg.norm(a - b, axis=-1).max() < 1e-3


# --- malformed files ---------------------------------------------------------------------

ASF_BAD = [
    ("unknown bone keyword", lambda t: t.replace("     id 2", "     colour red"), "colour red", "unknown bone keyword"),
    ("bad number", lambda t: t.replace("direction 1 0 0", "direction 1 O 0"), "direction 1 O 0", "'O' is not a number"),
    ("nan", lambda t: t.replace("length 3", "length nan"), "length nan", "not finite"),
    ("unknown section", lambda t: t.replace(":documentation", ":dokumentation"), ":dokumentation", "unknown section"),
    ("truncated", lambda t: t.split(":hierarchy")[0], None, "no :hierarchy section"),
    ("unknown parent", lambda t: t.replace("    up arm", "    upp arm"), "upp arm", "unknown parent 'upp'"),
    ("translation dof", lambda t: t.replace("dof rx\n", "dof tx\n"), "dof tx", "not supported"),
    ("limits count", lambda t: t.replace("    limits (-180 180)\n", "    limits (-180 180) (0 1)\n"),
     "limits (-180 180) (0 1)", "limits"),
    ("missing end", lambda t: t.replace("    limits (-180 180)\n  end\n", "    limits (-180 180)\n"), ":hierarchy",
     "missing 'end'"),
    ("unattached bone", lambda t: t.replace("    up arm\n", ""), "name arm", "not attached"),
]


@pytest.mark.parametrize("case", ASF_BAD, ids=[c[0] for c in ASF_BAD])
def test_malformed_asf(tmp_path, case):
    _, mutate, needle, words = case
    text = mutate(ASF)
    a, m = _write(tmp_path, text, AMC)
    with pytest.raises(MotionFileError) as info:
        read_asf_amc(a, m, scale=1.0)
    lines = text.split("\n")
    if needle is None:
        expected = len(lines)
    elif needle == "name arm":  # the bone's 'begin' line
        expected = next(i for i, ln in enumerate(lines, 1) if "name arm" in ln) - 2
    else:
        expected = next(i for i, ln in enumerate(lines, 1) if needle in ln)
    assert f"{a}, line {expected}: " in str(info.value)
    assert words in str(info.value)


AMC_BAD = [
    ("value count", lambda t: t.replace("arm 90", "arm 90 0"), "arm 90 0", "2 values, expected 1"),
    ("bad number", lambda t: t.replace("up 90 0 0", "up 9o 0 0"), "up 9o", "'9o' is not a number"),
    ("inf", lambda t: t.replace("up 90 0 0", "up inf 0 0"), "up inf", "not finite"),
    ("missing bone", lambda t: t.replace("up 90 0 0\n", ""), "2", "does not give bone 'up'"),
    ("unknown bone", lambda t: t.replace("arm 90", "leg 90"), "leg 90", "unknown bone 'leg'"),
    ("frame numbers", lambda t: t.replace("\n2\n", "\n3\n"), "3", "frame number 3 follows 1"),
    ("unknown keyword", lambda t: t.replace(":DEGREES", ":GRADIANS"), ":GRADIANS", "unknown keyword"),
    ("data before frames", lambda t: t.replace("1\nroot 1 2 3", "root 1 2 3"), "root 1 2 3", "before the first frame"),
    ("empty", lambda t: "# nothing\n:FULLY-SPECIFIED\n", None, "no frames"),
    ("repeated bone", lambda t: t.replace("arm 90", "arm 90\narm 91"), "arm 91", "given twice"),
]


@pytest.mark.parametrize("case", AMC_BAD, ids=[c[0] for c in AMC_BAD])
def test_malformed_amc(tmp_path, case):
    _, mutate, needle, words = case
    text = mutate(AMC)
    a, m = _write(tmp_path, ASF, text)
    with pytest.raises(MotionFileError) as info:
        read_asf_amc(a, m, scale=1.0)
    lines = text.split("\n")
    if needle is None:
        expected = len(lines)
    else:
        expected = next(i for i, ln in enumerate(lines, 1) if ln.startswith(needle))
    assert f"{m}, line {expected}: " in str(info.value)
    assert words in str(info.value)


@pytest.mark.mocap
def test_truncated_real_amc(mocap_dir, tmp_path):
    raw = (mocap_dir / "cmu_asfamc/11_01.amc").read_bytes()
    cut = raw[: raw.index(b"\n", len(raw) // 2) + 1]  # ends mid-frame, after a whole line
    path = tmp_path / "11_01_cut.amc"
    path.write_bytes(cut)
    with pytest.raises(MotionFileError, match=r"11_01_cut\.amc, line \d+: frame \d+ does not give bone"):
        read_asf_amc(mocap_dir / "cmu_asfamc/11.asf", path)


def test_bad_arguments(tmp_path):
    a, m = _write(tmp_path)
    for fps in (0, -1.0, float("nan"), True):
        with pytest.raises(ValueError, match="fps"):
            read_asf_amc(a, m, fps=fps)
    with pytest.raises(ValueError, match="scale"):
        read_asf_amc(a, m, scale=-2.0)
