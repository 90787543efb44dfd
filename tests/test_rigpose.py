"""The rotation pose stage: crowd frames to poses with exact bone lengths."""

import dataclasses
import types

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import crowdsync as cs
from crowdsync.pose import _positions as _P  # the position blend (private), the reference here
from crowdsync.motion import _skeleton as SK

FK_TOL = 1e-4      # metres: a clip played alone reproduces its positions
BONE_TOL = 1e-5    # metres: bone lengths after blending (float32 FK at up to ~20 m from the origin)
F32 = 2e-5         # metres: two float32 evaluations of the same pose

NO_DEADLINE = settings(deadline=None)
FPS = 60.0


def frames(clip, tau, weight, neutral=None, neutral_time=None, rate=None):
    clip = np.asarray(clip, np.int32)
    lead = clip.shape[:-1]
    return types.SimpleNamespace(
        clip=clip, motion_time=np.asarray(tau, np.float32), weight=np.asarray(weight, np.float32),
        neutral=np.zeros(lead, np.float32) if neutral is None else np.asarray(neutral, np.float32),
        neutral_time=np.zeros(lead, np.float32) if neutral_time is None else np.asarray(neutral_time, np.float32),
        rate=np.ones(lead, np.float32) if rate is None else np.asarray(rate, np.float32))


def solo(lib, name, n_frames, slots=2, slot=0):
    """One clip playing alone at weight 1 from motion time 0."""
    clip = np.full((n_frames, slots), -1)
    clip[:, slot] = lib.index(name)
    tau = np.zeros((n_frames, slots))
    tau[:, slot] = np.arange(n_frames) / FPS
    w = np.zeros((n_frames, slots))
    w[:, slot] = 1.0
    return frames(clip, tau, w, neutral_time=np.arange(n_frames) / FPS)


def bone_errors(rig, positions, scale):
    par = np.asarray(rig.parents)
    kids = np.flatnonzero(par >= 0)
    got = np.linalg.norm(positions[..., kids, :] - positions[..., par[kids], :], axis=-1)
    want = np.linalg.norm(np.asarray(rig.offsets)[kids], axis=-1) * scale
    return np.abs(got - want)


@pytest.mark.parametrize("name", ["walk", "run", "idle", "jump", "hop_left", "punch"])
def test_a_clip_alone_reproduces_its_positions(lib, rig, name):
    m = cs.motion.builtin_motions(FPS)[name]
    st0 = cs.pose.init_pose_state(2, root_xz=m.positions[0, 0, [0, 2]], heading=SK.heading_of(m)[0])
    _, pose = cs.pose.pose_frames(rig, st0, solo(lib, name, m.num_frames), 1.0 / FPS)
    assert pose.positions.shape == (m.num_frames, 18, 3) and pose.positions.dtype == np.float32
    assert np.abs(np.asarray(pose.positions) - m.positions).max() <= FK_TOL


@pytest.mark.mocap
def test_a_capture_alone_reproduces_its_positions(mocap_dir):
    m = cs.motion.read_bvh(mocap_dir / "cmu_mb2" / "02_01.bvh")
    clip = cs.motion.detect_phases(m, cyclic=False, name="walk")
    library = cs.ClipLibrary([clip])
    rig = cs.pose.make_rig_library(library)
    st0 = cs.pose.init_pose_state(1, root_xz=m.positions[0, 0, [0, 2]], heading=SK.heading_of(m)[0])
    n = m.num_frames
    fr = frames(np.zeros((n, 1)), (np.arange(n) / m.fps)[:, None], np.ones((n, 1)))
    _, pose = cs.pose.pose_frames(rig, st0, fr, 1.0 / m.fps)
    assert np.abs(np.asarray(pose.positions) - m.positions).max() <= FK_TOL


def walk_to_run(lib, t=2.0, duration=4.0):
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0, fade_out=0.3), cs.Stop(t, 0),
             cs.Start(t, 1, "run", fade_in=0.3, fade_out=0.3)]
    return cs.synchronize(lib, sched, duration=duration, fps=FPS, max_actions=2)


def test_bone_lengths_exact_through_a_walk_to_run(lib, rig):
    tl = walk_to_run(lib)
    _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(2), tl, 1.0 / FPS)
    w_all = np.concatenate([np.where(tl.clip >= 0, tl.weight, 0), tl.neutral[:, None]], 1)
    both = (w_all > 0.05).sum(axis=1) >= 2
    assert both.sum() >= 10  # the blend is in there (walk, run and the neutral)
    assert bone_errors(rig, np.asarray(pose.positions), rig.leg_length).max() <= BONE_TOL
    # The position blend of the same frames shortens bones by centimetres.
    poses = _P.make_pose_library([c.poses for c in lib.clips], [c.cyclic for c in lib.clips])
    ids = np.concatenate([np.maximum(tl.clip, 0), np.full((tl.clip.shape[0], 1), lib.neutral)], 1)
    taus = np.concatenate([tl.motion_time, tl.neutral_time[:, None]], 1).astype(np.float32)
    w = np.concatenate([np.where(tl.clip >= 0, tl.weight, 0), tl.neutral[:, None]], 1).astype(np.float32)
    pos = np.asarray(_P.animate_library(poses, ids.astype(np.int32), taus, w, 1.0 / FPS, rig.leg_length))
    assert bone_errors(rig, pos[both], rig.leg_length).max() > 0.01


@NO_DEADLINE
@given(w=st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3), tau=st.lists(st.floats(0.0, 3.0), min_size=3,
                                                                             max_size=3),
       neutral=st.floats(0.0, 1.0), scale=st.floats(0.5, 1.2))
def test_any_blend_keeps_bone_lengths(rig, lib, w, tau, neutral, scale):
    ids = [lib.index("walk"), lib.index("run"), lib.index("punch")]
    fr = frames(np.array([ids]), np.array([tau]), np.array([w]), neutral=[neutral], neutral_time=[tau[0]])
    _, pose = cs.pose.pose_frame(rig, cs.pose.init_pose_state(3, 1), fr, 1.0 / FPS, scale=scale)
    assert bone_errors(rig, np.asarray(pose.positions), scale).max() <= BONE_TOL
    norms = np.linalg.norm(np.asarray(pose.rotations), axis=-1)
    assert np.abs(norms - 1.0).max() <= 1e-5


@NO_DEADLINE
@given(w=st.floats(0.01, 1.0), k=st.floats(0.1, 10.0))
def test_weights_are_normalized_and_a_lone_weight_is_the_clip(rig, lib, w, k):
    run = lib.index("run")
    a = frames([[run, -1]], [[0.21, 0.0]], [[w, 0.0]])
    b = frames([[run, lib.index("walk")]], [[0.21, 0.4]], [[k * w, 0.0]])
    _, pa = cs.pose.pose_frame(rig, cs.pose.init_pose_state(2, 1), a, 1.0 / FPS)
    _, pb = cs.pose.pose_frame(rig, cs.pose.init_pose_state(2, 1), b, 1.0 / FPS)
    np.testing.assert_allclose(np.asarray(pa.positions), np.asarray(pb.positions), atol=F32)


def test_zero_weights_play_the_neutral(rig, lib):
    idle = lib.index("idle")
    a = frames([[-1, -1]], [[0.0, 0.0]], [[0.0, 0.0]], neutral=[0.0], neutral_time=[0.5])
    b = frames([[idle, -1]], [[0.5, 0.0]], [[1.0, 0.0]])
    _, pa = cs.pose.pose_frame(rig, cs.pose.init_pose_state(2, 1), a, 1.0 / FPS)
    _, pb = cs.pose.pose_frame(rig, cs.pose.init_pose_state(2, 1), b, 1.0 / FPS)
    np.testing.assert_allclose(np.asarray(pa.positions), np.asarray(pb.positions), atol=F32)


def crowd_timelines(lib):
    return [walk_to_run(lib, t) for t in (2.0, 2.27, 2.5)]


def test_crowd_equals_single_characters_and_scan_equals_loop(rig, lib):
    tls = crowd_timelines(lib)
    stack = lambda f: np.stack([getattr(t, f) for t in tls], axis=1)  # noqa: E731  [F, N, ...]
    fr = frames(stack("clip"), stack("motion_time"), stack("weight"), stack("neutral"), stack("neutral_time"))
    scale = np.array([0.8, 0.86, 1.0], np.float32)
    st0 = cs.pose.init_pose_state(2, 3, root_xz=[[0, 0], [1, 0], [0, 2]], heading=[0.0, 0.5, -1.0])
    _, crowd = cs.pose.pose_frames(rig, st0, fr, 1.0 / FPS, scale=scale)
    for i, tl in enumerate(tls):
        st_i = jax.tree_util.tree_map(lambda x: x[i], st0)
        _, one = cs.pose.pose_frames(rig, st_i, tl, 1.0 / FPS, scale=scale[i])
        np.testing.assert_allclose(np.asarray(crowd.positions[:, i]), np.asarray(one.positions), atol=F32)
    # Frame by frame (the online call) equals the scan.
    st = st0
    got = []
    for k in range(fr.clip.shape[0]):
        fk = frames(*(getattr(fr, f)[k] for f in ("clip", "motion_time", "weight", "neutral", "neutral_time")))
        st, pose = cs.pose.pose_frame(rig, st, fk, 1.0 / FPS, scale=scale)
        got.append(np.asarray(pose.positions))
    np.testing.assert_allclose(np.stack(got), np.asarray(crowd.positions), atol=F32)


def test_jit_equals_eager(rig, lib):
    tl = walk_to_run(lib)
    k = int(2.15 * FPS)
    fr = frames(tl.clip[k][None], tl.motion_time[k][None], tl.weight[k][None], tl.neutral[k][None],
                tl.neutral_time[k][None])
    st0 = cs.pose.init_pose_state(2, 1)
    _, jitted = cs.pose.pose_frame(rig, st0, fr, 1.0 / FPS)
    with jax.disable_jit():
        _, eager = cs.pose.pose_frame(rig, st0, fr, 1.0 / FPS)
    for a, b in zip(jitted, eager):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=F32)


def test_given_roots_are_followed(rig, lib):
    n = 40
    fr = solo(lib, "walk", n)
    t = np.arange(n) / FPS
    track = np.stack([np.cos(t), np.sin(t)], -1) * 3.0
    head = t * 0.7
    _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(2), fr, 1.0 / FPS, root_xz=track, heading=head)
    root = rig.root
    np.testing.assert_allclose(np.asarray(pose.positions[:, root][:, [0, 2]]), track, atol=1e-6)
    np.testing.assert_allclose(np.asarray(pose.heading), head, atol=1e-6)
    # The hips face the heading: +Z turned by θ is forward, the left hip on the left.
    f = cs.motion.builtin_motions(FPS)["walk"].feet
    a = np.asarray(pose.positions[:, f.left_hip] - pose.positions[:, f.right_hip])
    fwd = np.stack([-a[:, 2], a[:, 0]], -1)
    ang = np.arctan2(fwd[:, 0], fwd[:, 1])
    assert np.abs(np.angle(np.exp(1j * (ang - head)))).max() < 0.15  # the pelvis sway of the clip
    assert bone_errors(rig, np.asarray(pose.positions), rig.leg_length).max() <= BONE_TOL


def test_integrated_root_matches_the_position_stage(rig, lib):
    tl = walk_to_run(lib)
    _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(2), tl, 1.0 / FPS)
    poses = _P.make_pose_library([c.poses for c in lib.clips], [c.cyclic for c in lib.clips])
    ids = np.concatenate([np.maximum(tl.clip, 0), np.full((tl.clip.shape[0], 1), lib.neutral)], 1).astype(np.int32)
    taus = np.concatenate([tl.motion_time, tl.neutral_time[:, None]], 1).astype(np.float32)
    w = np.concatenate([np.where(tl.clip >= 0, tl.weight, 0), tl.neutral[:, None]], 1).astype(np.float32)
    pos = np.asarray(_P.animate_library(poses, ids, taus, w, 1.0 / FPS, rig.leg_length))
    # Same root velocities, same integration; the speeds differ only on a slot's first frame.
    drift = np.abs(np.asarray(pose.positions[:, 0, [0, 2]]) - pos[:, 0, [0, 2]]).max()
    assert drift < 0.02


def test_errors_name_the_field(rig, lib):
    bad = cs.ClipLibrary([dataclasses.replace(c, poses=_P.common_joints(c.poses)) for c in lib.clips])
    with pytest.raises(ValueError, match="library clip 'walk': poses.rotations"):
        cs.pose.make_rig_library(bad)
    with pytest.raises(TypeError, match="library: expected a crowdsync.ClipLibrary"):
        cs.pose.make_rig_library(list(lib.clips))
    fr = frames([[0, -1]], [[0.0, 0.0]], [[1.0, 0.0]])
    with pytest.raises(ValueError, match=r"state.clip: expected shape \(1, 2\)"):
        cs.pose.pose_frame(rig, cs.pose.init_pose_state(3, 1), fr, 1.0 / FPS)
    with pytest.raises(ValueError, match="root_xz, heading: give both"):
        cs.pose.pose_frame(rig, cs.pose.init_pose_state(2, 1), fr, 1.0 / FPS, root_xz=np.zeros((1, 2)))
    with pytest.raises(TypeError, match="missing 'neutral_time'"):
        cs.pose.pose_frame(rig, cs.pose.init_pose_state(2, 1), types.SimpleNamespace(
            clip=fr.clip, motion_time=fr.motion_time, weight=fr.weight, neutral=fr.neutral), 1.0 / FPS)


def test_crowd_frame_from_the_engine(rig, lib):
    """Real crowd Frames (the neutral clip's time included) pose without glue, bones exact."""
    crowd = cs.Crowd(lib, 3, slots=2)
    state = crowd.init()
    start = np.zeros((3, 2), bool)
    start[:, 0] = True
    cmds = crowd.commands(start=start, clip=np.array([[0, 0], [1, 1], [2, 2]]), fade_in=0.3)
    ps = cs.pose.init_pose_state(2, 3)
    seen_neutral = False
    for k in range(40):
        state, fr = crowd.step(state, cmds if k == 0 else None, dt=1.0 / FPS)
        seen_neutral |= bool(np.any((np.asarray(fr.neutral) > 0) & (np.asarray(fr.neutral) < 1)))
        ps, pose = cs.pose.pose_frame(rig, ps, fr, 1.0 / FPS)
        assert pose.positions.shape == (3, 18, 3)
        assert bone_errors(rig, np.asarray(pose.positions), rig.leg_length).max() <= BONE_TOL
    assert seen_neutral  # the fade-in blended the neutral clip in


@pytest.mark.parametrize("given, slerp, refine", [(False, False, 1), (True, True, 0)])
def test_batch_kernel_equals_the_vmapped_one(rig, lib, given, slerp, refine):
    """The batch-first crowd kernel (components apart, depth-ordered table, quaternion FK)
    gives what the per-character vmap of the quaternion blend and matrix FK gives."""
    from crowdsync.pose import _rigpose as RP

    rng = np.random.default_rng(3)
    n, a = 64, 4
    clip = rng.integers(0, len(lib), (n, a)).astype(np.int32)
    clip[rng.uniform(size=(n, a)) < 0.3] = -1
    tau = rng.uniform(0, 3, (n, a)).astype(np.float32)
    arrs = [jax.numpy.asarray(x) for x in (
        clip, tau, rng.uniform(0, 1, (n, a)).astype(np.float32), rng.uniform(0, 0.3, n).astype(np.float32),
        rng.uniform(0, 3, n).astype(np.float32), rng.uniform(0.5, 1.5, n).astype(np.float32))]
    arrs[2] = arrs[2].at[:3].set(0.0)  # all-zero weights: the neutral clip
    st = cs.pose.init_pose_state(a, n, root_xz=rng.normal(size=(n, 2)), heading=rng.uniform(-3, 3, n))
    st = st._replace(started=jax.numpy.asarray(rng.uniform(size=n) < 0.8), clip=arrs[0],
                     motion_time=arrs[1] - 0.02)
    sc = jax.numpy.asarray(rng.uniform(0.7, 1.1, n), np.float32)
    gx = jax.numpy.asarray(rng.normal(size=(n, 2)) * 5, np.float32)
    gh = jax.numpy.asarray(rng.uniform(-3, 3, n), np.float32)
    kw = dict(given=given, slerp=slerp, refine=refine)
    new_a, pose_a = RP._pose_crowd(rig, st, *arrs, np.float32(1 / FPS), sc, gx, gh, **kw)
    new_b, pose_b = RP._pose_crowd_vmapped(rig, st, *arrs, np.float32(1 / FPS), sc, gx, gh, **kw)
    for x, y in zip(new_a, new_b):
        np.testing.assert_allclose(np.asarray(x, np.float64), np.asarray(y, np.float64), atol=1e-6)
    np.testing.assert_allclose(np.asarray(pose_a.positions), np.asarray(pose_b.positions), atol=F32)
    np.testing.assert_allclose(np.asarray(pose_a.orientations), np.asarray(pose_b.orientations), atol=1e-5)
    # Quaternions up to sign (both kernels normalize the same sums; only rounding differs).
    dots = np.abs(np.sum(np.asarray(pose_a.rotations) * np.asarray(pose_b.rotations), -1))
    assert np.all(dots > 1 - 1e-6)
    assert bone_errors(rig, np.asarray(pose_a.positions), np.asarray(sc)[:, None]).max() <= BONE_TOL


def test_common_rig_plays_any_skeletons_on_the_leg_joints(lib):
    # The built-in clips (rotations, 18 joints) and the same clips reduced to the common joints
    # (no rotations): with common=True both give one rig on the 9 leg joints, the same one.
    reduced = cs.ClipLibrary([dataclasses.replace(c, poses=_P.common_joints(c.poses)) for c in lib.clips],
                             capacity=lib.capacity, neutral=lib.clips[lib.neutral].name)
    full, small = cs.pose.make_rig_library(lib, common=True), cs.pose.make_rig_library(reduced, common=True)
    assert full.parents == small.parents == cs.pose.COMMON_PARENTS
    assert full.joint_names == cs.pose.COMMON_JOINTS and full.feet == cs.pose.COMMON_FEET
    np.testing.assert_allclose(np.asarray(full.rotations), np.asarray(small.rotations), atol=1e-6)
    # The rest offsets are the skeleton clip's bones at its first frame; FK of a clip's fitted
    # rotations on them gives back that clip's leg joints.
    walk = reduced["walk"].poses
    rig = cs.pose.make_rig_library(reduced, skeleton="walk", common=True)
    loc = np.asarray(walk.local, np.float64)
    par = np.asarray(cs.pose.COMMON_PARENTS)
    np.testing.assert_allclose(np.asarray(rig.offsets)[1:], loc[0, 1:] - loc[0, par[1:]], atol=1e-6)
    i = reduced.index("walk")
    fk = cs.pose.rotations_fk(np.asarray(rig.rotations[i, :walk.num_frames]), np.asarray(rig.offsets),
                              loc[:, 0], cs.pose.COMMON_PARENTS)
    np.testing.assert_allclose(fk, loc, atol=1e-5)
    with pytest.raises(ValueError, match="poses: expected a NormalizedMotion"):
        cs.pose.make_rig_library(cs.ClipLibrary([dataclasses.replace(lib.clips[0], poses=None)]), common=True)


def test_the_demo_poses_in_rotations(lib):
    # The demo's sampled characters (synchronized and naive) go through the rotation stage: every
    # bone keeps the rig's length times the character's scale, and the root it reports is the
    # posed root joint's ground position.
    from crowdsync._cli.demo.clips import builtin_demo_clips
    from crowdsync._cli.demo.posing import pose_characters

    clips = builtin_demo_clips()
    tl = walk_to_run(lib)
    f = tl.clip.shape[0]
    ids, taus = np.stack([tl.clip, tl.clip]), np.stack([tl.motion_time, tl.motion_time])
    w, neutral = np.stack([tl.weight, tl.weight]), np.stack([tl.neutral, tl.neutral])
    scale = np.array([0.8, 1.1], np.float32)
    for naive in (False, True):
        pos, root, heading = pose_characters(clips, ids, taus, w, neutral, 1.0 / FPS, scale, naive=naive)
        assert pos.shape == (2, f, clips.rig.num_joints, 3) and heading.shape == (2, f)
        for k in range(2):
            assert bone_errors(clips.rig, pos[k], float(scale[k])).max() <= BONE_TOL
        np.testing.assert_allclose(root, pos[:, :, clips.rig.root][..., [0, 2]], atol=1e-5)
