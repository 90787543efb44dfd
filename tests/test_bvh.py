"""BVH import: every shared clip, hand-computed kinematics, units, T-pose, malformed files."""

import math
import pathlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crowdsync.motion._bvh import CMU_UNIT, MotionFileError, infer_scale, parse_bvh, read_bvh

BVH_FILES = sorted(
    ["cmu_mb2/" + f for f in ("01_01", "02_01", "02_02", "02_03", "02_04", "02_05", "05_06", "06_10",
                              "06_11", "07_01", "09_01", "09_02", "09_12", "12_01", "49_03")]
    + ["cmu_max/131_01", "cmu_max/131_02", "cmu_max/131_03", "cmu_daz/135_04", "cmu_daz/135_07",
       "cmu_amc2bvh/02_01"])

JOINTS = {"cmu_mb2": 31 + 7, "cmu_max": 31 + 7, "cmu_amc2bvh": 31 + 7, "cmu_daz": 43 + 14}
TOES = {"cmu_mb2": "LeftToeBase", "cmu_amc2bvh": "LeftToeBase", "cmu_max": "LeftToe", "cmu_daz": "lFoot_end"}


def _frames_declared(path: pathlib.Path) -> int:
    with open(path, "rb") as fh:
        for raw in fh:
            if raw.strip().lower().startswith(b"frames"):
                return int(raw.split()[-1])
    raise AssertionError(path)


@pytest.mark.mocap
@pytest.mark.parametrize("clip", BVH_FILES)
def test_every_shared_clip_parses(mocap_dir, clip):
    path = mocap_dir / f"{clip}.bvh"
    m = read_bvh(path)
    folder = clip.split("/")[0]
    declared = _frames_declared(path)
    # Only the MotionBuilder-friendly release carries the artificial T-pose.
    assert m.num_frames == declared - (1 if folder == "cmu_mb2" else 0)
    assert m.positions.shape == (m.num_frames, JOINTS[folder], 3)
    assert m.positions.dtype == np.float32
    assert np.all(np.isfinite(m.positions))
    assert m.fps == 120.0
    assert m.feet is not None
    assert m.joint_names[m.feet.left_toe] == TOES[folder]
    assert m.source == str(path) and m.name == path.stem
    # Metres, Y up: an adult's leg, feet near the floor, hips about a metre up.
    from crowdsync.motion._skeleton import leg_length

    assert 0.7 < leg_length(m) < 0.95
    toes = m.positions[:, [m.feet.left_toe, m.feet.right_toe], 1]
    assert -0.1 < np.percentile(toes, 5) < 0.1
    assert 0.5 < np.median(m.positions[:, 0, 1]) < 1.1


@pytest.mark.mocap
def test_units_inferred_as_documented(mocap_dir):
    mb2 = mocap_dir / "cmu_mb2/02_01.bvh"
    a = read_bvh(mb2)
    b = read_bvh(mb2, scale=CMU_UNIT)
    np.testing.assert_array_equal(a.positions, b.positions)
    raw = read_bvh(mb2, scale=1.0)
    np.testing.assert_allclose(raw.positions * CMU_UNIT, a.positions, rtol=1e-6, atol=1e-6)
    daz = mocap_dir / "cmu_daz/135_04.bvh"
    np.testing.assert_allclose(read_bvh(daz).positions, read_bvh(daz, scale=0.01).positions, rtol=1e-6)


@pytest.mark.parametrize("leg, unit", [
    (14.6, CMU_UNIT), (82.0, 0.01), (0.85, 1.0), (850.0, 0.001), (33.0, 0.0254), (0.6, 1.0)])
def test_infer_scale_picks_the_plausible_unit(leg, unit):
    assert infer_scale(leg) == unit


def test_infer_scale_fallbacks():
    assert math.isclose(infer_scale(5000.0) * 5000.0, 0.9)  # no unit fits: leg made 0.9 m
    assert infer_scale(None, 170.0) == 0.01  # no legs: rest height 1.7 m plausible in cm
    assert infer_scale(None, None) == 1.0
    assert infer_scale(0.0, 0.0) == 1.0


@pytest.mark.mocap
def test_tpose_auto_drop(mocap_dir):
    path = mocap_dir / "cmu_mb2/02_01.bvh"
    kept = read_bvh(path, drop_tpose=False)
    auto = read_bvh(path)
    assert kept.num_frames == auto.num_frames + 1
    np.testing.assert_array_equal(kept.positions[1:], auto.positions)
    # The dropped frame is the converter's T-pose: arms far from their pose in frame 2.
    hand = kept.joint_names.index("LeftHand")
    assert np.linalg.norm(kept.positions[0, hand] - kept.positions[1, hand]) > 0.2
    mx = mocap_dir / "cmu_max/131_01.bvh"
    assert read_bvh(mx).num_frames == read_bvh(mx, drop_tpose=False).num_frames
    assert read_bvh(mx, drop_tpose=True).num_frames == read_bvh(mx).num_frames - 1
    with pytest.raises(ValueError, match="drop_tpose"):
        read_bvh(mx, drop_tpose="yes")


# --- hand-computed kinematics ------------------------------------------------------------

SYNTH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
  JOINT Up
  {
    OFFSET 0 1 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    JOINT Arm
    {
      OFFSET 1 0 0
      CHANNELS 3 Zrotation Yrotation Xrotation
      End Site
      {
        OFFSET 0 0 2
      }
    }
  }
}
MOTION
Frames: 4
Frame Time: .0333333
1 2 3 0 0 0 0 0 0 0 0 0
0 0 0 90 0 0 90 0 0 90 0 0
0 0 0 90 90 0 0 0 0 0 0 0
0.5 -0.25 2 17 -33 51 -12 71 8 25 -40 13
"""


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_fk_matches_hand_computed_offsets():
    m = parse_bvh(SYNTH, scale=1.0)
    assert m.joint_names == ("Hips", "Up", "Arm", "Arm_end")
    assert list(m.parents) == [-1, 0, 1, 2]
    assert m.fps == 30.0
    p = m.positions
    # Frame 0: no rotation, root at (1, 2, 3): the offsets add up.
    np.testing.assert_allclose(p[0], [[1, 2, 3], [1, 3, 3], [2, 3, 3], [2, 3, 5]], atol=1e-6)
    # Frame 1: root Ry(90), Up Rx(90), Arm Rz(90).
    # Up = Ry90 (0,1,0) = (0,1,0); Arm = Up + Ry90 Rx90 (1,0,0) = (0,1,0) + (0,0,-1);
    # End = Arm + Ry90 Rx90 Rz90 (0,0,2) = Arm + (0,-2,0).
    np.testing.assert_allclose(p[1], [[0, 0, 0], [0, 1, 0], [0, 1, -1], [0, -1, -1]], atol=1e-6)
    # Frame 2: the root's declared order Y X Z is R = Ry90 @ Rx90: Up = R (0,1,0) = (1,0,0).
    # (Applied the other way round, Rx90 @ Ry90 would give (0,0,1).)
    np.testing.assert_allclose(p[2, 1], [1, 0, 0], atol=1e-6)
    # Frame 3: general angles against an independent composition.
    d = np.deg2rad
    r0 = _ry(d(17)) @ _rx(d(-33)) @ _rz(d(51))
    r1 = r0 @ _rx(d(-12)) @ _ry(d(71)) @ _rz(d(8))
    r2 = r1 @ _rz(d(25)) @ _ry(d(-40)) @ _rx(d(13))
    root = np.array([0.5, -0.25, 2])
    up = root + r0 @ [0, 1, 0]
    arm = up + r1 @ [1, 0, 0]
    end = arm + r2 @ [0, 0, 2]
    np.testing.assert_allclose(p[3], [root, up, arm, end], atol=1e-5)


def test_line_endings_and_frame_time_spellings():
    ref = parse_bvh(SYNTH, scale=1.0)
    crlf = SYNTH.replace("\n", "\r\n")
    lines = SYNTH.split("\n")
    mixed = "".join(ln + ("\r\n" if i % 2 else "\n") for i, ln in enumerate(lines))
    cr = SYNTH.replace("\n", "\r")
    for text in (crlf, mixed, cr):
        np.testing.assert_array_equal(parse_bvh(text, scale=1.0).positions, ref.positions)
    for spelling, fps in ((".0083333", 120.0), ("0.00833333", 120.0), ("0.008333", 120.0),
                          ("8.3333333e-3", 120.0), ("0.04", 25.0), ("0.0333667", 1 / 0.0333667)):
        t = SYNTH.replace("Frame Time: .0333333", f"Frame Time:\t{spelling}")
        assert parse_bvh(t, scale=1.0).fps == pytest.approx(fps, rel=1e-9)


def test_read_bvh_file_and_scale(tmp_path):
    path = tmp_path / "synth.bvh"
    path.write_bytes(SYNTH.replace("\n", "\r\n").encode())
    m = read_bvh(path, scale=0.01, name="x")
    assert m.name == "x" and m.source == str(path)
    np.testing.assert_allclose(m.positions, parse_bvh(SYNTH, scale=1.0).positions * 0.01, rtol=1e-6)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="scale"):
            read_bvh(path, scale=bad)


def test_tpose_detected_in_synthetic_clip():
    rows = ["3 4 5 0 0 0 0 0 0 -21 0 0", "3 4 5 1.5 2.25 0 0.5 0 0 -20.5 0 0",
            "3 4 5.1 1.5 2.25 0 0.5 0 0 -20.5 0 0"]
    text = SYNTH.split("MOTION")[0] + "MOTION\nFrames: 3\nFrame Time: 0.01\n" + "\n".join(rows) + "\n"
    assert parse_bvh(text, scale=1.0).num_frames == 2
    assert parse_bvh(text, scale=1.0, drop_tpose=False).num_frames == 3
    # A clip whose second frame is also whole degrees (a synthetic pose) is real motion.
    rows[1] = "3 4 5 1 2 0 0 0 0 -20 0 0"
    text = SYNTH.split("MOTION")[0] + "MOTION\nFrames: 3\nFrame Time: 0.01\n" + "\n".join(rows) + "\n"
    assert parse_bvh(text, scale=1.0).num_frames == 3


# --- malformed files ---------------------------------------------------------------------

def _line_of(text, needle):
    return next(i for i, ln in enumerate(text.split("\n"), 1) if needle in ln)


LAST_ROW = "0.5 -0.25 2 17 -33 51 -12 71 8 25 -40 13"
MALFORMED = [
    # (name, mutate(text), line of the error: the first line containing a string, a line
    # number of SYNTH as mutated, or None for the last line; words in the message)
    ("truncated motion", lambda t: t.replace(LAST_ROW + "\n", ""), "0 0 0 90 90 0", "truncated"),
    ("truncated row", lambda t: t.replace(LAST_ROW + "\n", "0.5 -0.25 2 17 -33"), "0.5 -0.25 2 17 -33",
     "5 values, expected 12"),
    ("wrong channel count in a row", lambda t: t.replace("0 0 0 90 90 0 0 0 0 0 0 0", "0 0 0 90 90 0 0 0 0 0 0"),
     "0 0 0 90 90 0 0 0 0 0 0", "11 values, expected 12"),
    ("extra rows", lambda t: t + "1 2 3 4 5 6 7 8 9 10 11 12\n", "1 2 3 4 5 6 7 8 9 10 11 12", "more frame rows"),
    ("bad number", lambda t: t.replace("-12 71 8", "-12 7x1 8"), "7x1", "'7x1' is not a number"),
    ("NaN value", lambda t: t.replace("-12 71 8", "-12 nan 8"), "-12 nan 8", "not finite"),
    ("inf value", lambda t: t.replace("-12 71 8", "-12 -inf 8"), "-12 -inf 8", "not finite"),
    ("huge value", lambda t: t.replace("-12 71 8", "-12 1e300 8"), "1e300", "out of range"),
    ("bad offset", lambda t: t.replace("OFFSET 1 0 0", "OFFSET 1 zero 0"), "OFFSET 1 zero 0", "not a number"),
    ("NaN offset", lambda t: t.replace("OFFSET 1 0 0", "OFFSET 1 NaN 0"), "OFFSET 1 NaN 0", "not finite"),
    ("short offset", lambda t: t.replace("OFFSET 1 0 0", "OFFSET 1 0"), "OFFSET 1 0", "needs 3 numbers"),
    ("unknown keyword", lambda t: t.replace("    OFFSET 1 0 0", "    OFFSETT 1 0 0"), "OFFSETT", "unknown keyword"),
    ("unknown channel", lambda t: t.replace("Zrotation Yrotation Xrotation", "Zrotation Wrotation Xrotation"),
     "Wrotation", "unknown channel 'Wrotation'"),
    ("channel count mismatch", lambda t: t.replace("CHANNELS 3 Xrotation Yrotation Zrotation",
                                                   "CHANNELS 4 Xrotation Yrotation Zrotation"),
     "CHANNELS 4", "declares 4 channels but lists 3"),
    ("missing closing brace", lambda t: t.replace("      }\n    }\n  }\n}\n", "      }\n    }\n  }\n"),
     "MOTION", "missing '}'"),
    ("missing opening brace", lambda t: t.replace("  JOINT Up\n  {\n", "  JOINT Up\n"), "OFFSET 0 1 0",
     "expected '{'"),
    ("extra closing brace", lambda t: t.replace("}\nMOTION", "}\n}\nMOTION"), 21, "extra"),
    ("bad frame count", lambda t: t.replace("Frames: 4", "Frames: four"), "Frames: four", "whole number"),
    ("missing Frames", lambda t: t.replace("Frames: 4\n", ""), "Frame Time", "Frames: N"),
    ("zero frame time", lambda t: t.replace("Frame Time: .0333333", "Frame Time: 0"), "Frame Time: 0", "> 0"),
    ("no MOTION", lambda t: t.split("MOTION")[0], None, "before the MOTION section"),
    ("no HIERARCHY", lambda t: t.replace("HIERARCHY\n", ""), "ROOT Hips", "expected HIERARCHY"),
    ("duplicate joint", lambda t: t.replace("JOINT Arm", "JOINT Up"), 10, "duplicate joint name"),
]


@pytest.mark.parametrize("case", MALFORMED, ids=[c[0] for c in MALFORMED])
def test_malformed_files_name_file_and_line(tmp_path, case):
    _, mutate, needle, words = case
    text = mutate(SYNTH)
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    with pytest.raises(MotionFileError) as info:
        read_bvh(path, scale=1.0)
    err = info.value
    assert isinstance(err, ValueError)
    assert str(path) in str(err)
    assert words in str(err)
    if needle is None:
        expected = len(text.split("\n"))
    elif isinstance(needle, int):
        expected = needle
    else:
        expected = _line_of(text, needle)
    assert err.line == expected, str(err)
    assert f"line {expected}" in str(err)


@pytest.mark.mocap
def test_truncated_real_file(tmp_path, mocap_dir):
    text = (mocap_dir / "cmu_mb2/02_03.bvh").read_bytes()
    path = tmp_path / "02_03_cut.bvh"
    path.write_bytes(text[: len(text) * 2 // 3])
    with pytest.raises(MotionFileError, match=r"02_03_cut\.bvh, line \d+: .*(truncated|values, expected 96)"):
        read_bvh(path)


_VOCAB = ["{", "}", "OFFSET", "CHANNELS", "JOINT", "End", "Site", "ROOT", "MOTION", "Frames:", "Frame",
          "Time:", "Xrotation", "Yposition", "nan", "inf", "-", ".", "1e9", "3", "6", "0", "\n", " ", "\t",
          "\r", "x", "12", "-1.5e-3", "HIERARCHY"]


@st.composite
def _mutated(draw):
    text = SYNTH
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["delete", "insert", "replace_token", "drop_line", "dup_line"]))
        if op == "delete":
            i = draw(st.integers(0, len(text) - 1))
            n = draw(st.integers(1, 8))
            text = text[:i] + text[i + n:]
        elif op == "insert":
            i = draw(st.integers(0, len(text)))
            s = draw(st.one_of(st.sampled_from(_VOCAB), st.text(min_size=1, max_size=4)))
            text = text[:i] + s + text[i:]
        elif op == "replace_token":
            toks = text.split(" ")
            i = draw(st.integers(0, len(toks) - 1))
            toks[i] = draw(st.sampled_from(_VOCAB))
            text = " ".join(toks)
        else:
            lines = text.split("\n")
            i = draw(st.integers(0, len(lines) - 1))
            if op == "drop_line":
                del lines[i]
            else:
                lines.insert(i, lines[i])
            text = "\n".join(lines)
    return text


@settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_mutated())
def test_fuzz_only_motion_file_errors(text):
    try:
        m = parse_bvh(text, filename="fuzz.bvh")
    except MotionFileError as e:
        assert "fuzz.bvh" in str(e)
    else:
        assert np.all(np.isfinite(m.positions))
        assert m.positions.shape[1] == len(m.joint_names) == len(m.parents)
        assert m.fps > 0


def test_motion_lines_are_savetxts_text():
    """The BVH writer's frame lines are ``np.savetxt(fmt="%.6f")``'s, byte for byte (signs of
    zero, rounding at the sixth decimal, large and tiny values)."""
    import io

    from crowdsync.export._bvh import _motion_lines

    rng = np.random.default_rng(0)
    rows = rng.standard_normal((300, 57)) * 10.0 ** rng.integers(-9, 6, (300, 57))
    rows[0, :4] = [-0.0, 0.0, -1e-9, 0.0000005]
    buf = io.StringIO()
    np.savetxt(buf, rows, fmt="%.6f")
    assert _motion_lines(rows) == buf.getvalue()
    assert _motion_lines(np.zeros((0, 6))) == ""
