"""The built-in kinematic clips (crowdsync.motion._generate)."""

import numpy as np
import pytest

from crowdsync import Clip, ClipLibrary, Phase
from crowdsync.motion import Motion
from crowdsync.motion import _generate as gen
from crowdsync.motion import _skeleton as skeleton
from crowdsync.motion._contacts import phases_from_contacts
from crowdsync.motion._generate import builtin_clips, builtin_contacts, builtin_library, builtin_motions

DS, RS, LS, FL = Phase.DS, Phase.RS, Phase.LS, Phase.FL

EXPECTED = {  # name: (cyclic, phases, nominal durations in s)
    "walk": (True, [DS, RS, DS, LS], [0.11, 0.44, 0.11, 0.44]),
    "run": (True, [RS, FL, LS, FL], [0.25, 0.10, 0.25, 0.10]),
    "idle": (True, [DS], [2.0]),
    "jump": (False, [DS, FL, DS], [0.4, 0.3, 0.3]),
    "hop_left": (True, [LS, FL], [0.367, 0.233]),
    "hop_right": (True, [RS, FL], [0.367, 0.233]),
    "punch": (False, [DS], [1.2]),
    "shuffle": (True, [DS, RS, DS, LS], [0.3, 0.3, 0.3, 0.3]),
    "slow_walk": (True, [DS, RS, DS, LS], [0.2, 0.45, 0.2, 0.45]),
    "jog": (True, [RS, FL, LS, FL], [0.34, 0.06, 0.34, 0.06]),
    "sprint": (True, [RS, FL, LS, FL], [0.2, 0.1, 0.2, 0.1]),
}
FPS = (24, 30, 60, 120)


def test_names_and_skeleton():
    motions = builtin_motions()
    assert tuple(motions) == gen.NAMES == tuple(EXPECTED)
    for name, m in motions.items():
        assert isinstance(m, Motion) and m.name == name
        assert m.fps == 60.0
        assert m.positions.dtype == np.float32 and m.positions.shape[1:] == (18, 3)
        assert m.joint_names[:5] == ("Hips", "LeftUpLeg", "LeftLeg", "LeftFoot", "LeftToeBase")
        assert m.feet == gen.FEET
        assert not m.positions.flags.writeable


def test_find_feet_recognizes_the_mb2_names():
    m = builtin_motions()["walk"]
    assert skeleton.find_feet(m.joint_names, m.parents) == gen.FEET
    assert skeleton.leg_length(m) == pytest.approx(gen.LEG, abs=1e-5)


@pytest.mark.parametrize("fps", FPS)
def test_bones_keep_their_lengths(fps):
    for m in builtin_motions(fps).values():
        p = m.positions.astype(np.float64)
        child = np.flatnonzero(m.parents >= 0)
        length = np.linalg.norm(p[:, child] - p[:, m.parents[child]], axis=-1)
        np.testing.assert_allclose(length, np.broadcast_to(length[0], length.shape), atol=2e-6)


@pytest.mark.parametrize("fps", FPS)
def test_planted_feet_do_not_move_at_all(fps):
    motions, contacts = builtin_motions(fps), builtin_contacts(fps)
    for name, m in motions.items():
        c = contacts[name]
        assert c.shape == (m.num_frames, 2) and c.dtype == np.bool_
        for side, joints in enumerate(((3, 4), (7, 8))):
            for a in np.flatnonzero(c[1:, side] & c[:-1, side]):
                assert np.array_equal(m.positions[a, list(joints)], m.positions[a + 1, list(joints)]), (name, a)
            toe_y = m.positions[c[:, side], joints[1], 1]
            np.testing.assert_allclose(toe_y, gen.TOE_HEIGHT, atol=1e-6)
            airborne = m.positions[~c[:, side], joints[1], 1]
            assert np.all(airborne > gen.TOE_HEIGHT), name  # a foot off the floor is above it


@pytest.mark.parametrize("fps", FPS)
def test_clips_carry_the_exact_phases(fps):
    motions, contacts = builtin_motions(fps), builtin_contacts(fps)
    clips = builtin_clips(fps)
    assert [c.name for c in clips] == list(EXPECTED)
    for clip in clips:
        cyclic, phases, nominal = EXPECTED[clip.name]
        m = motions[clip.name]
        assert isinstance(clip, Clip) and clip.cyclic == cyclic
        assert clip.phases.tolist() == [int(p) for p in phases]
        # Durations are the nominal ones rounded to whole frames.
        np.testing.assert_allclose(clip.durations, nominal, atol=1.0 / fps)
        frames = clip.durations * fps
        if cyclic:
            np.testing.assert_allclose(frames, np.round(frames), atol=1e-9)
            assert clip.total == pytest.approx(m.num_frames / fps)
            assert clip.tau0 == pytest.approx(0.0 if clip.length == 1 else 0.5 / fps)
        else:
            assert clip.total == pytest.approx(m.duration)
            assert clip.tau0 == 0.0
        assert clip.fps == fps
        # The per-frame ground truth and the sequence tell the same story.
        p, d, t0 = phases_from_contacts(contacts[clip.name], fps, min_duration=0.0, cyclic=cyclic)
        assert p.tolist() == clip.phases.tolist()
        np.testing.assert_allclose(d, clip.durations, atol=1e-9)
        assert t0 == pytest.approx(clip.tau0)


def test_realistic_speeds_and_cycles():
    m = builtin_motions(60)
    for name, cycle, speed in (("walk", 1.1, 1.3), ("run", 0.7, 3.0), ("hop_left", 0.6, 0.5),
                               ("shuffle", 1.2, 0.35), ("slow_walk", 1.3, 0.7), ("jog", 0.8, 2.0),
                               ("sprint", 0.6, 4.5)):
        root = m[name].positions[:, 0].astype(np.float64)
        assert m[name].num_frames / 60 == pytest.approx(cycle, abs=1 / 60)
        v = (root[-1, 2] - root[0, 2]) / m[name].duration
        assert v == pytest.approx(speed, rel=0.02), name
    jump = m["jump"]
    assert jump.duration == pytest.approx(1.0)
    assert jump.positions[:, 0, 1].max() - jump.positions[0, 0, 1] > 0.05  # it leaves the floor
    # The punch extends the right wrist forward, far from the body.
    punch = m["punch"].positions
    reach = punch[:, 17, 2] - punch[:, 0, 2]
    assert reach.max() > 0.55 and reach.max() - reach[0] > 0.25 and reach[-1] == pytest.approx(reach[0], abs=0.02)


def test_cyclic_motions_have_no_seam():
    """Root-relative poses at the wrap move no more than between ordinary frames."""
    for name, m in builtin_motions(60).items():
        if not EXPECTED[name][0]:
            continue
        p = m.positions.astype(np.float64)
        rel = p - p[:, :1] * np.array([1.0, 0.0, 1.0])
        steps = np.linalg.norm(np.diff(rel, axis=0), axis=-1).max()
        seam = np.linalg.norm(rel[0] - rel[-1], axis=-1).max()
        assert seam <= 1.5 * steps + 1e-6, name


def test_hops_mirror_each_other():
    m = builtin_motions(60)
    left, right = m["hop_left"].positions, m["hop_right"].positions
    perm = [0, 5, 6, 7, 8, 1, 2, 3, 4, 9, 10, 11, 15, 16, 17, 12, 13, 14]
    np.testing.assert_allclose(right[:, perm] * np.array([-1, 1, 1], np.float32), left, atol=1e-6)
    c = builtin_contacts(60)
    assert np.array_equal(c["hop_right"], c["hop_left"][:, ::-1])
    assert not c["hop_left"][:, 1].any()  # the free foot never touches


def test_deterministic():
    a = builtin_motions(60)["run"].positions
    gen._generate_all.cache_clear()
    b = builtin_motions(60)["run"].positions
    assert a is not b and np.array_equal(a, b)


def test_poses_are_normalized_motions():
    for clip in builtin_clips(30):
        assert isinstance(clip.poses, skeleton.NormalizedMotion)
        assert clip.poses.num_frames == builtin_motions(30)[clip.name].num_frames


def test_library():
    lib = builtin_library()
    assert isinstance(lib, ClipLibrary)
    assert lib.capacity == 16 and len(lib) == len(gen.NAMES) == 11
    assert lib.neutral == lib.index("idle")
    assert lib.arrays.phases.shape == (16, 4)
    bigger = lib.add(builtin_clips(60)[0].mirrored())
    assert len(bigger) == 12 and bigger.arrays.phases.shape == (16, 4)
    with pytest.raises(ValueError, match="capacity"):
        builtin_library(capacity=10)


@pytest.mark.parametrize("fps", [0, -60, float("nan"), 5, 5000])
def test_bad_fps(fps):
    with pytest.raises(ValueError, match="fps"):
        builtin_motions(fps)


def test_fps_type():
    with pytest.raises(TypeError, match="fps"):
        builtin_clips("60")
