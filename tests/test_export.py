"""BVH export: written poses read back with the project's reader give the same joints."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import crowdsync as cs
from crowdsync._geometry import quat as Q
from crowdsync.export import _bvh as X

READ_BACK = 1e-3   # metres: the issue's bound for exported poses read back
EXACT = 1e-12
FPS = 60.0

angles = st.floats(-math.pi, math.pi, allow_nan=False)


@pytest.mark.parametrize("order", X.TAIT_BRYAN)
@settings(deadline=None)
@given(a=angles, b=angles, c=angles)
def test_euler_round_trip(order, a, b, c):
    q = Q.quat_from_euler(np.array([a, b, c]), order)
    e = X.quat_to_euler(q, order)
    assert -math.pi / 2 - EXACT <= e[1] <= math.pi / 2 + EXACT
    assert Q.quat_angle(Q.quat_from_euler(e, order), q) < 1e-7


@pytest.mark.parametrize("order", X.TAIT_BRYAN)
@pytest.mark.parametrize("b", [math.pi / 2, -math.pi / 2])
def test_euler_at_gimbal_lock(order, b):
    q = Q.quat_from_euler(np.array([0.3, b, -0.4]), order)
    e = X.quat_to_euler(q, order)
    assert e[2] == 0.0 and abs(abs(e[1]) - math.pi / 2) < 1e-6
    assert Q.quat_angle(Q.quat_from_euler(e, order), q) < 1e-6


def test_euler_order_checked():
    with pytest.raises(ValueError, match="order: expected one of XYZ"):
        X.quat_to_euler(np.array([0.0, 0.0, 0.0, 1.0]), "ZXZ")


@pytest.fixture(scope="module")
def walk_run():
    lib = cs.builtin_library()
    rig = cs.pose.make_rig_library(lib)
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0, fade_out=0.3), cs.Stop(2.0, 0),
             cs.Start(2.0, 1, "run", fade_in=0.3, fade_out=0.3)]
    tl = cs.synchronize(lib, sched, duration=3.5, fps=FPS, max_actions=2)
    return rig, tl


def read_back(path, rig, unit=0.01):
    m = cs.motion.read_bvh(path, scale=unit, drop_tpose=False)
    return m, np.asarray(m.positions)[:, [m.joint_names.index(n) for n in rig.joint_names]]


@pytest.mark.parametrize("order, unit", [("ZXY", 0.01), ("XYZ", 1.0), ("YZX", 0.0254)])
def test_blended_walk_to_run_reads_back(tmp_path, walk_run, order, unit):
    rig, tl = walk_run
    _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(2), tl, 1.0 / FPS)
    path = cs.export.write_bvh(tmp_path / "walk_run.bvh", rig, pose, FPS, order=order, unit=unit)
    m, got = read_back(path, rig, unit)
    assert m.fps == FPS and m.num_frames == tl.clip.shape[0]
    assert np.abs(got - np.asarray(pose.positions)).max() <= READ_BACK


def test_one_character_of_a_crowd(tmp_path, walk_run):
    rig, tl = walk_run
    stack = lambda f: np.stack([getattr(tl, f)] * 2, axis=1)  # noqa: E731
    fr = type("F", (), {f: stack(f) for f in ("clip", "motion_time", "weight", "neutral", "neutral_time")})()
    _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(2, 2, root_xz=[[0, 0], [5, 1]], heading=[0.0, 2.0]), fr,
                             1.0 / FPS, scale=np.array([0.86, 0.7], np.float32))
    path = cs.export.write_bvh(tmp_path / "c1.bvh", rig, pose, FPS, character=1, scale=0.7)
    _, got = read_back(path, rig)
    assert np.abs(got - np.asarray(pose.positions[:, 1])).max() <= READ_BACK
    with pytest.raises(ValueError, match="character: expected an index in"):
        cs.export.write_bvh(tmp_path / "c9.bvh", rig, pose, FPS, character=9)
    with pytest.raises(ValueError, match="pass character="):
        cs.export.write_bvh(tmp_path / "cx.bvh", rig, pose, FPS)


@pytest.mark.mocap
def test_capture_skeleton_reads_back_with_its_end_sites(tmp_path, mocap_dir):
    walk = cs.motion.read_bvh(mocap_dir / "cmu_mb2" / "02_01.bvh")
    clip = cs.motion.detect_phases(walk, cyclic=False, name="walk")
    rig = cs.pose.make_rig_library(cs.ClipLibrary([clip]))
    n = 120
    fr = type("F", (), dict(clip=np.zeros((n, 1), np.int32), motion_time=(np.arange(n) / walk.fps)[:, None],
                            weight=np.ones((n, 1)), neutral=np.zeros(n), neutral_time=np.zeros(n)))()
    _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(1), fr, 1.0 / walk.fps)
    path = cs.export.write_bvh(tmp_path / "walk.bvh", rig, pose, walk.fps)
    m, got = read_back(path, rig)
    assert m.joint_names == rig.joint_names  # End Sites written back as End Sites
    assert np.abs(got - np.asarray(pose.positions)).max() <= READ_BACK


def _two_characters(tl):
    """The walk→run timeline as a crowd of two characters (the second 0.4 s later)."""
    f = tl.clip.shape[0]
    shift = lambda x: np.stack([np.asarray(x), np.roll(np.asarray(x), 24, axis=0)], axis=1)  # noqa: E731
    return type("Frames", (), {name: shift(getattr(tl, name)) for name in
                               ("clip", "motion_time", "weight", "neutral", "neutral_time", "support")})(), f


def test_export_characters_writes_the_poses(tmp_path, walk_run):
    rig, tl = walk_run
    frames, f = _two_characters(tl)
    scale = np.array([0.8, 1.0], np.float32)
    root = np.cumsum(np.full((f, 2, 2), 0.02, np.float32), axis=0)
    heading = np.full((f, 2), 0.5, np.float32)
    written = cs.export.export_characters(rig, frames, 1.0 / FPS, tmp_path, names=["a", "b"], scale=scale,
                                   root_xz=root, heading=heading, spans=[(0, f), (10, 40)],
                                   formats=("bvh",), constraints=False)
    assert [p.name for p in written] == ["a.bvh", "b.bvh"]
    _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(2, 2), frames, 1.0 / FPS, scale=scale,
                             root_xz=root, heading=heading)
    for k, (lo, hi) in enumerate([(0, f), (10, 40)]):
        m, got = read_back(written[k], rig)
        assert m.num_frames == hi - lo
        assert np.abs(got - np.asarray(pose.positions)[lo:hi, k]).max() <= READ_BACK


def test_export_characters_writes_a_glb_per_character_with_its_own_frames(tmp_path, walk_run):
    # formats glb: <name>.glb per character, like its BVH (its span's frames, frame 0 its
    # first), so a crowd too large for one glTF file imports agent by agent; the two files
    # of a character read back to the same joints, and the index names both.
    pytest.importorskip("pygltflib", reason='pygltflib missing: pip install -e ".[dev]"')
    from exports import world_joints

    rig, tl = walk_run
    frames, f = _two_characters(tl)
    spans = [(0, f), (10, 40)]
    written = cs.export.export_characters(rig, frames, 1.0 / FPS, tmp_path, names=["a", "b"], spans=spans,
                                          formats=("glb", "bvh"), index=True, origin=(1000.0, -20.0))
    assert [p.name for p in written] == ["a.glb", "b.glb", "a.bvh", "b.bvh", "agents.csv"]
    for k, (name, (lo, hi)) in enumerate(zip("ab", spans)):
        g, _, got = world_joints(tmp_path / f"{name}.glb")
        assert list(got) == [name] and len(g.skins) == 1
        joints = got[name] - np.array([1000.0, 0.0, -20.0])   # the origin is the node's translation
        bvh = read_back(tmp_path / f"{name}.bvh", rig)[1] - np.array([1000.0, 0.0, -20.0])
        assert joints.shape == (hi - lo, rig.num_joints, 3)
        assert np.abs(joints - bvh).max() <= 2 * READ_BACK
    rows = (tmp_path / "agents.csv").read_text().splitlines()
    assert rows[2].split(",")[:5] == ["b", "b", "b.glb b.bvh", "10", "39"]


def test_export_characters_holds_the_root_within_its_tolerance(tmp_path, walk_run):
    rig, tl = walk_run
    frames, f = _two_characters(tl)
    _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(2, 2), frames, 1.0 / FPS)
    track = np.asarray(pose.root_xz)   # the blend's own trajectory, as a simulator would give it
    hd = np.asarray(pose.heading)
    worst = {}
    for tol in (None, 0.01):
        written = cs.export.export_characters(rig, frames, 1.0 / FPS, tmp_path / str(tol), root_xz=track,
                                       heading=hd, formats=("bvh",), root_tolerance=tol)
        worst[tol] = max(np.linalg.norm(read_back(p, rig)[1][:, 0, [0, 2]] - track[:, k], axis=-1).max()
                         for k, p in enumerate(written))
    # The support-anchored root leaves the trajectory by more than 1 cm on its own; the
    # tolerance holds it within 1 cm.
    assert worst[None] > 0.01 and worst[0.01] <= 0.01 + 1e-4, worst


@pytest.mark.parametrize("kw, match", [
    (dict(formats=("fbx",)), "formats: expected bvh, gltf, usd or glb, got 'fbx'"),
    (dict(formats=()), "formats: expected at least one"),
    (dict(names=["only"]), "names: expected 2 names"),
    (dict(root_xz=np.zeros((3, 2, 2))), "root_xz, heading: give both"),
    (dict(root_xz=np.zeros((3, 2, 2)), heading=np.zeros((3, 2))), r"root_xz: expected shape \(\d+, 2, 2\)"),
    (dict(spans=[(0, 5), (5, 5)]), r"spans\[1\]: expected 0 <= first < stop"),
    (dict(root_tolerance=-1.0), "root_tolerance: expected metres >= 0, got -1.0"),
])
def test_export_characters_errors(tmp_path, walk_run, kw, match):
    rig, tl = walk_run
    frames, _ = _two_characters(tl)
    with pytest.raises(ValueError, match=match):
        cs.export.export_characters(rig, frames, 1.0 / FPS, tmp_path, **{"formats": ("bvh",), **kw})


def test_export_characters_in_chunks_refits_the_rotations_to_the_constrained_joints(tmp_path, walk_run):
    # The export runs the constraint stage over each chunk of characters at once
    # (constrain_crowd), then refits the local rotations: the BVH files read back give the
    # constrained joints (to the IK's stretch of at most 3 % of the leg bones, which rest-
    # length bones cannot show) and do not depend on the chunk size.
    rig, tl = walk_run
    frames, f = _two_characters(tl)
    scale = np.array([0.8, 1.0], np.float32)
    seen = []
    paths = {}
    for chunk in (1, 2):
        paths[chunk] = cs.export.export_characters(
            rig, frames, 1.0 / FPS, tmp_path / str(chunk), scale=scale, formats=("bvh",), chunk=chunk,
            progress=lambda *a: seen.append((chunk,) + a))
    assert seen[:6] == [(1, "pose", 1, 2), (1, "lock", 1, 2), (1, "write", 1, 2),
                        (1, "pose", 2, 2), (1, "lock", 2, 2), (1, "write", 2, 2)]
    assert seen[6:] == [(2, s, 2, 2) for s in cs.export.STAGES]
    _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(2, 2), frames, 1.0 / FPS, scale=scale)
    legs = cs.pose.make_leg_joints(rig.feet, rig.parents)
    want, rep = cs.pose.constrain_crowd(pose.positions, legs, dt=1.0 / FPS, scale=scale, support=frames.support,
                                        contacts="flight", union=np.asarray(frames.neutral) > 0)
    want, stretch = np.asarray(want), np.asarray(rep.stretch)
    for k in range(2):
        one = read_back(paths[1][k], rig)[1]
        two = read_back(paths[2][k], rig)[1]
        assert np.abs(one - two).max() <= READ_BACK
        err = np.linalg.norm(two - want[:, k], axis=-1)   # [F, J]
        unstretched = (stretch[:, k] <= 1.0 + 1e-6).all(-1)
        assert unstretched.sum() > f // 2
        assert err[unstretched].max() <= READ_BACK, err[unstretched].max()
        leg = 0.03 * float(scale[k]) * 1.1   # a stretched leg's ankle: at most its stretch short
        assert err.max() <= leg, err.max()
    with pytest.raises(ValueError, match="chunk: expected a number of characters >= 1, got 0"):
        cs.export.export_characters(rig, frames, 1.0 / FPS, tmp_path, formats=("bvh",), chunk=0)
