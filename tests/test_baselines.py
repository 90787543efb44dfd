"""Engine-style timing baselines (benchmarks/baselines.py) and the foot-skating benchmark."""

import importlib.util
import json
import math
import pathlib
import subprocess
import sys

import numpy as np
import pytest

import crowdsync as cs
from crowdsync.pose import _positions as _P

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("baselines", ROOT / "benchmarks" / "baselines.py")
B = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("baselines", B)  # dataclasses look their module up by name
_spec.loader.exec_module(B)
_spec = importlib.util.spec_from_file_location("foot_skating", ROOT / "benchmarks" / "foot_skating.py")
FS = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("foot_skating", FS)
_spec.loader.exec_module(FS)

FPS = 60.0
DT = 1.0 / FPS


@pytest.fixture(scope="module")
def lib():
    return cs.builtin_library()


def _walk_to_run(t=1.3, fade=0.3):
    return [cs.Start(0.0, 0, "walk", fade_in=0.0, fade_out=fade), cs.Stop(t, 0),
            cs.Start(t, 1, "run", fade_in=fade, fade_out=fade)]


@pytest.fixture(scope="module")
def walk_run(lib):
    acts = B.schedule_weights(lib, _walk_to_run(), duration=3.0, fps=FPS)
    return acts, {"naive": B.naive_timing(acts), "normalized": B.normalized_timing(acts),
                  "marker": B.marker_timing(acts, [B.foot_markers(c) for c in lib.clips])}


# --- markers ----------------------------------------------------------------------------------

def test_markers_of_builtin_clips(lib):
    L, R = B.LEFT_DOWN, B.RIGHT_DOWN
    walk = lib["walk"]  # DS RS DS LS: the right foot lands on DS after LS (the wrap), the left after RS
    m = B.foot_markers(walk)
    assert m.names.tolist() == [R, L]
    np.testing.assert_allclose(m.times, [walk.tau0, walk.tau0 + walk.durations[:2].sum()])
    run = lib["run"]  # RS FL LS FL: each foot lands as its single support starts
    m = B.foot_markers(run)
    assert m.names.tolist() == [R, L]
    np.testing.assert_allclose(m.times, [run.tau0, run.tau0 + run.durations[:2].sum()])
    jump = lib["jump"]  # DS FL DS, non-cyclic: both feet land together, left listed first
    m = B.foot_markers(jump)
    assert m.names.tolist() == [L, R] and not m.cyclic
    np.testing.assert_allclose(m.times, [jump.durations[:2].sum()] * 2)
    assert B.foot_markers(lib["hop_left"]).names.tolist() == [L]
    assert B.foot_markers(lib["idle"]).names.size == 0


def test_markers_of_a_mirrored_clip_swap_feet(lib):
    m, mm = B.foot_markers(lib["walk"]), B.foot_markers(lib["walk"].mirrored())
    assert mm.names.tolist() == (1 - m.names).tolist()
    np.testing.assert_allclose(mm.times, m.times)


# --- weights -------------------------------------------------------------------------------------

def test_weights_are_identical_across_baselines(walk_run):
    acts, pbs = walk_run
    for pb in pbs.values():
        assert np.array_equal(pb.weight, acts.weight) and np.array_equal(pb.neutral, acts.neutral)
        assert np.array_equal(pb.clip, acts.clip)
    np.testing.assert_allclose(acts.weight.sum(1) + acts.neutral, 1.0, atol=1e-6)


def test_weight_pass_follows_the_engine_rules(lib):
    # Walk at full weight; a jump (non-cyclic, 1 s) at priority 2 from t = 0.5 with fades of 0.25 s.
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0), cs.Start(0.5, 1, "jump", priority=2.0,
                                                              fade_in=0.25, fade_out=0.25)]
    acts = B.schedule_weights(lib, sched, duration=2.0, fps=FPS)
    k0 = 30  # ceil(0.5 * 60)
    t = acts.frame_time
    jump = lib["jump"]
    tau = np.clip(t - k0 / FPS, 0.0, jump.total)
    expect = np.minimum(np.clip((t - k0 / FPS) / 0.25, 0, 1), np.clip((jump.total - tau) / 0.25, 0, 1))
    playing = acts.clip[:, 1] == lib.index("jump")
    assert not playing[:k0].any() and playing[k0]
    np.testing.assert_allclose(acts.activation[playing, 1], expect[playing], atol=1e-6)
    # The jump's level takes its activation, the walk the rest, nothing is left for the stand.
    np.testing.assert_allclose(acts.weight[playing, 1], expect[playing], atol=1e-6)
    np.testing.assert_allclose(acts.weight[playing, 0], 1 - expect[playing], atol=1e-6)
    np.testing.assert_allclose(acts.neutral, 0.0, atol=1e-6)
    # The jump frees its slot when its clip ends (activation 0 at the end).
    last = np.flatnonzero(playing)[-1]
    assert acts.activation[last, 1] == 0.0 and t[last] >= k0 / FPS + jump.total - 1e-9


def test_stop_fades_from_the_current_activation(lib):
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.5), cs.Stop(0.25, 0, fade_out=0.1)]
    acts = B.schedule_weights(lib, sched, duration=1.0, fps=FPS)
    k = 15  # the stop's frame: activation 0.25/0.5 = 0.5 at its start
    np.testing.assert_allclose(acts.activation[k:k + 3, 0], [0.5 - DT / 0.1 * i for i in (1, 2, 3)], atol=1e-6)
    np.testing.assert_allclose(acts.neutral[k:k + 3], 1 - acts.activation[k:k + 3, 0], atol=1e-6)
    assert (acts.clip[k + 7:, 0] == -1).all()  # freed once the fade is over


def test_bad_schedules_are_refused(lib):
    with pytest.raises(TypeError, match=r"schedule\[1\]"):
        B.schedule_weights(lib, [cs.Start(0.0, 0, "walk"), cs.Reset(0.5)], duration=1.0)
    with pytest.raises(ValueError, match=r"schedule\[0\]\.slot"):
        B.schedule_weights(lib, [cs.Start(0.0, 4, "walk")], duration=1.0, slots=4)
    with pytest.raises(ValueError, match=r"schedule\[0\]\.t"):
        B.schedule_weights(lib, [cs.Start(1.0, 0, "walk")], duration=1.0)
    with pytest.raises(ValueError, match=r"schedule\[0\]\.fade_in"):
        B.schedule_weights(lib, [cs.Start(0.0, 0, "walk", fade_in=-1.0)], duration=1.0)
    with pytest.raises(ValueError, match="unknown clip"):
        B.schedule_weights(lib, [cs.Start(0.0, 0, "moonwalk")], duration=1.0)
    with pytest.raises(ValueError, match="methods"):
        B.play_all(lib, [cs.Start(0.0, 0, "walk")], duration=1.0, methods=("naive", "magic"))


def test_a_start_into_a_busy_slot_is_dropped(lib):
    sched = [cs.Start(0.0, 0, "walk"), cs.Start(0.5, 0, "run")]
    acts = B.schedule_weights(lib, sched, duration=1.0, fps=FPS)
    assert acts.dropped == (1,)
    assert (acts.clip[:, 0] == lib.index("walk")).all()
    assert B.naive_timing(acts).delays == (0.0, None)


# --- timing ---------------------------------------------------------------------------------------

def test_naive_keeps_each_clock(walk_run, lib):
    acts, pbs = walk_run
    pb = pbs["naive"]
    for slot, name, join in ((0, "walk", 0.0), (1, "run", 78 / FPS)):
        c = lib[name]
        on = pb.clip[:, slot] == lib.index(name)
        expect = np.mod(c.tau0 + pb.frame_time[on] - join, c.total)
        np.testing.assert_allclose(pb.motion_time[on, slot], expect, atol=1e-9)
    np.testing.assert_allclose(B.warp_speed(pb, [c.total if c.cyclic else np.inf for c in lib.clips])
                               [pb.clip >= 0], 1.0, atol=1e-9)


def test_normalized_time_shares_one_phase(walk_run, lib):
    acts, pbs = walk_run
    pb = pbs["normalized"]
    cw, cr = lib["walk"].total, lib["run"].total
    both = (pb.clip[:, 0] >= 0) & (pb.clip[:, 1] >= 0)
    assert both.sum() > 10
    np.testing.assert_allclose(pb.motion_time[both, 0] / cw, pb.motion_time[both, 1] / cr, atol=1e-9)
    # The phase advances at the weighted mean frequency.
    phase = pb.motion_time[:, 1] / cr
    k = np.flatnonzero(both[1:] & both[:-1]) + 1
    w = pb.weight[k].astype(np.float64)
    rate = (w[:, 0] / cw + w[:, 1] / cr) / (w[:, 0] + w[:, 1])
    np.testing.assert_allclose(np.mod(phase[k] - phase[k - 1], 1.0), DT * rate, atol=1e-9)
    # Alone, the walk plays at its own clock from its entry (as the naive method).
    alone = pb.clip[:, 1] < 0
    np.testing.assert_allclose(pb.motion_time[alone, 0], pbs["naive"].motion_time[alone, 0], atol=1e-9)


def _crossed(markers, a, b):
    """Marker names crossed going from motion time ``a`` to ``b`` (forward, cyclic)."""
    t = markers.times
    if b >= a:
        hit = (t > a) & (t <= b)
    else:
        hit = (t > a) | (t <= b)
    return sorted(markers.names[hit].tolist())


def test_marker_sync_aligns_the_followers_foot_downs(walk_run, lib):
    acts, pbs = walk_run
    pb = pbs["marker"]
    mw, mr = B.foot_markers(lib["walk"]), B.foot_markers(lib["run"])
    both = (pb.clip[:, 0] >= 0) & (pb.clip[:, 1] >= 0)
    lead = pb.leader
    # The leader is the highest-weight clip, ties to the lower slot.
    assert (lead[both] == np.where(pb.weight[both, 1] > pb.weight[both, 0], 1, 0)).all()
    assert {0, 1} <= set(lead[both].tolist())  # leadership passes from the walk to the run
    crossings = 0
    for k in np.flatnonzero(both[1:] & both[:-1]) + 1:
        lm, fm = (mw, mr) if lead[k] == 0 else (mr, mw)
        f = 1 - lead[k]
        # Same fraction of the way between the two markers they share.
        jl, a, b = B._segment(lm, pb.motion_time[k, lead[k]])
        jf, c, d = B._segment(fm, pb.motion_time[k, f])
        assert lm.names[jl] == fm.names[jf]
        assert (pb.motion_time[k, lead[k]] - a) / (b - a) == pytest.approx((pb.motion_time[k, f] - c) / (d - c), abs=1e-9)
        # Foot-down markers are crossed in the same frames by both.
        got = _crossed(fm, pb.motion_time[k - 1, f], pb.motion_time[k, f])
        want = _crossed(lm, pb.motion_time[k - 1, lead[k]], pb.motion_time[k, lead[k]])
        if lead[k] == lead[k - 1]:
            assert got == want
            crossings += len(want)
    assert crossings >= 1
    # The leader plays at its own clock.
    speed = B.warp_speed(pb, [c.total if c.cyclic else np.inf for c in lib.clips])
    rows = np.flatnonzero(both[1:] & both[:-1] & (lead[1:] == lead[:-1])) + 1
    np.testing.assert_allclose(speed[rows, lead[rows]], 1.0, atol=1e-6)


def test_marker_follower_without_the_leaders_pair_keeps_its_clock(lib):
    # hop_left has only left-foot-down markers: it lacks the walk's (R, L) and (L, R) pairs.
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0), cs.Start(0.5, 1, "hop_left", fade_in=1.0)]
    acts = B.schedule_weights(lib, sched, duration=1.2, fps=FPS)
    pb = B.marker_timing(acts, [B.foot_markers(c) for c in lib.clips])
    naive = B.naive_timing(acts)
    on = pb.clip[:, 1] >= 0
    assert (pb.leader[on] == 0).all()
    np.testing.assert_allclose(pb.motion_time[on, 1], naive.motion_time[on, 1], atol=1e-9)
    assert B.marker_position(B.foot_markers(lib["walk"]), 0.3, B.foot_markers(lib["hop_left"]), 0.0) is None
    assert B.marker_position(B.foot_markers(lib["idle"]), 0.3, B.foot_markers(lib["walk"]), 0.0) is None


def test_marker_sync_puts_a_mirrored_walk_on_the_same_foot(lib):
    mirror = lib["walk"].mirrored(name="walk_m")
    lib2 = lib.add(mirror)
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0), cs.Start(0.4, 1, "walk_m", fade_in=0.5)]
    acts = B.schedule_weights(lib2, sched, duration=1.0, fps=FPS)
    pb = B.marker_timing(acts, [B.foot_markers(c) for c in lib2.clips])
    on = np.flatnonzero(pb.clip[:, 1] >= 0)
    # The mirror's phases are the walk's with the feet swapped: in step, it is half a cycle away.
    half = 0.5 * mirror.total
    e = np.mod(pb.motion_time[on, 1] - pb.motion_time[on, 0] - half, mirror.total)
    np.testing.assert_allclose(np.minimum(e, mirror.total - e), 0.0, atol=1e-6)


# --- crowdsync and posing ------------------------------------------------------------------------------

def test_crowdsync_weights_equal_the_baselines_when_every_start_joins_at_once(lib):
    # From idle, a start joins at once (an idle cut); stops never wait.
    sched = [cs.Start(0.3, 0, "walk", fade_in=0.3, fade_out=0.4), cs.Stop(1.2, 0),
             cs.Start(2.3, 1, "run", fade_in=0.2)]
    # Two slots and a window of 2 compile in a third of the time; weights do not depend on them.
    pbs = B.play_all(lib, sched, duration=3.0, fps=FPS, slots=2, window=2)
    assert pbs["crowdsync"].delays[0] == pytest.approx(0.0, abs=1e-6)
    assert pbs["crowdsync"].delays[1] == pytest.approx(0.0, abs=1e-6)
    for m in ("naive", "normalized", "marker"):
        np.testing.assert_allclose(pbs[m].weight, pbs["crowdsync"].weight, atol=2e-5)
        np.testing.assert_allclose(pbs[m].neutral, pbs["crowdsync"].neutral, atol=2e-5)
    # And a clip alone plays the same motion times in every method (same entry, own pace).
    alone = (pbs["naive"].clip[:, 0] >= 0) & (pbs["naive"].frame_time < 1.6)
    assert alone.sum() > 60
    for m in ("normalized", "marker", "crowdsync"):
        np.testing.assert_allclose(pbs[m].motion_time[alone, 0], pbs["naive"].motion_time[alone, 0], atol=1e-4)


def test_pose_root_follows_the_warp_speed(lib):
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0)]
    acts = B.schedule_weights(lib, sched, duration=2.0, fps=FPS)
    pb = B.naive_timing(acts)
    rig = B.make_rig(lib)
    full = B.pose(pb, rig, lib, scale=0.9)
    np.testing.assert_allclose(full, B.pose(pb, rig, lib, scale=0.9, warp_root=False), atol=1e-4)
    tau0 = lib["walk"].tau0
    slow = B.Playback(**{**pb.__dict__, "motion_time": tau0 + 0.5 * (pb.motion_time - tau0)})
    half = B.pose(slow, rig, lib, scale=0.9)
    raw = B.pose(slow, rig, lib, scale=0.9, warp_root=False)
    travel = lambda p, k: float(np.linalg.norm(p[k, 0, [0, 2]] - p[0, 0, [0, 2]]))  # noqa: E731
    k = 60  # one second: the slowed walk covers half a second of its own motion
    assert travel(half, k) == pytest.approx(travel(full, k // 2), rel=0.03)
    assert travel(raw, k) == pytest.approx(travel(full, k), rel=0.03)
    # Slowed down with its root, the walk's planted feet stay planted (one 20 fps interval of
    # 39 at the edge of the thresholds: the rotation stage interpolates between the clip's
    # frames in rotations); at the clip's own root speed they slide.
    assert B.measure(half, FPS)["ratio"] < 0.03
    assert B.measure(raw, FPS)["ratio"] > 0.2


def test_pose_is_the_rotation_stage(lib):
    # B.pose is crowdsync.pose.pose_frames on the playback's frames, the neutral clip a slot.
    acts = B.schedule_weights(lib, _walk_to_run(), duration=3.0, fps=FPS)
    pb = B.normalized_timing(acts)
    rig = B.make_rig(lib)
    fr = B.frames_of(pb, lib)
    _, ref = cs.pose.pose_frames(rig, cs.pose.init_pose_state(pb.clip.shape[1]), fr, DT, scale=0.9)
    np.testing.assert_array_equal(B.pose(pb, rig, lib, scale=0.9), np.asarray(ref.positions))
    np.testing.assert_allclose(fr.neutral_time, np.mod(pb.frame_time, lib.clips[lib.neutral].total), atol=1e-6)


def _common(lib):
    """The built-in clips reduced to the common joint set (their rotations dropped)."""
    import dataclasses
    return cs.ClipLibrary([dataclasses.replace(c, poses=_P.common_joints(c.poses)) for c in lib.clips],
                          neutral=lib.clips[lib.neutral].name)


def test_make_rig_fits_common_joint_clips_on_one_skeleton(lib):
    common = _common(lib)
    assert all(c.poses.rotations is None for c in common.clips)
    legs = cs.pose.make_leg_joints(B.COMMON_FEET, B.COMMON_PARENTS)
    acts = B.schedule_weights(common, [cs.Start(0.0, 0, "walk", fade_in=0.0)], duration=2.0, fps=FPS)
    pb = B.naive_timing(acts)
    walk = common["walk"].poses
    # On its own skeleton a clip alone is reproduced: the position blend (an independent
    # sampler) of the same playback, up to how the two interpolate between frames (< 1 mm).
    rig = B.make_rig(common, skeleton="walk")
    got = B.pose(pb, rig, common, scale=walk.leg_length)
    plib = _P.make_pose_library([c.poses for c in common.clips], [c.cyclic for c in common.clips])
    ids = np.concatenate([np.maximum(pb.clip, 0), np.full((pb.clip.shape[0], 1), common.neutral)], 1)
    taus = np.concatenate([np.where(pb.clip >= 0, pb.motion_time, 0.0),
                           np.mod(pb.frame_time, common.clips[common.neutral].total)[:, None]], 1)
    w = np.concatenate([np.where(pb.clip >= 0, pb.weight, 0.0), pb.neutral[:, None]], 1)
    want = np.asarray(_P.animate_library(plib, ids.astype(np.int32), taus.astype(np.float32),
                                         w.astype(np.float32), DT, walk.leg_length))
    np.testing.assert_allclose(got, want, atol=1e-3)
    # Every bone keeps the skeleton's length, on any other clip's skeleton too.
    for name in ("walk", "run", "idle"):
        r = B.make_rig(common, skeleton=name)
        p = B.pose(pb, r, common, scale=1.0)
        kids = [j for j, q in enumerate(B.COMMON_PARENTS) if q >= 0]
        bones = np.linalg.norm(p[:, kids] - p[:, [B.COMMON_PARENTS[j] for j in kids]], axis=-1)
        np.testing.assert_allclose(bones, np.broadcast_to(np.linalg.norm(np.asarray(r.offsets)[kids], axis=-1),
                                                          bones.shape), atol=1e-4)
    assert legs.knee == (2, 6)
    # A clip with rotations among clips without: all are played on the common joint set.
    mixed = B.make_rig(cs.ClipLibrary([common.clips[0], lib.clips[1]]))
    assert mixed.parents == B.COMMON_PARENTS
    with pytest.raises(ValueError, match="NormalizedMotion"):
        import dataclasses
        B.make_rig(cs.ClipLibrary([dataclasses.replace(common.clips[0], poses=None)]))


def _foot_track(heights, xs):
    """A one-character ``[F, 9, 3]`` track on the common joints: both feet's ankle and toe at
    ``(x, height)`` (the left foot), the right foot high in the air."""
    f = len(heights)
    p = np.zeros((f, 9, 3))
    p[:, 0, 1] = 1.0
    for j in (3, 4):  # left ankle, toe
        p[:, j, 0] = xs
        p[:, j, 1] = heights
    p[:, [7, 8], 1] = 0.5
    return p


def test_engine_contacts_land_slow_and_lift_with_hysteresis():
    legs = cs.pose.make_leg_joints(B.COMMON_FEET, B.COMMON_PARENTS)
    f = 12
    h = np.full(f, 0.02)
    v = np.array([0.0, 0.0, 0.2, 0.2, 0.2, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0])  # m/s, frame by frame
    x = np.cumsum(v / FPS)
    sup = B.engine_contacts(_foot_track(h, x), FPS, legs=legs)
    left = np.isin(sup, [int(cs.Phase.LS), int(cs.Phase.DS)])
    assert not np.isin(sup, [int(cs.Phase.RS), int(cs.Phase.DS)]).any()   # the right foot is in the air
    # Down at rest; 20 cm/s keeps it down (below the 30 cm/s release), 50 cm/s lifts it; at rest it lands again.
    assert left.tolist() == [True] * 5 + [False] * 2 + [True] * 5
    # Rising at 24 cm/s (4 mm a frame) from 2 cm: down until it passes 6 cm (the release height) ...
    rise = 0.02 + 0.004 * np.arange(f)
    up = B.engine_contacts(_foot_track(rise, np.zeros(f)), FPS, legs=legs)
    assert (up == int(cs.Phase.LS)).tolist() == [True] * 10 + [False] * 2
    # ... while a foot that was never down does not land at that speed (above the 15 cm/s landing speed).
    drop = np.where(np.arange(f) == 0, 0.1, 0.02)
    x2 = np.cumsum(np.full(f, 0.2) / FPS)
    assert not (B.engine_contacts(_foot_track(drop, x2), FPS, legs=legs) == int(cs.Phase.LS)).any()
    # A foot resting at 5 cm never lands (above the 4 cm landing height, below the release height).
    assert not (B.engine_contacts(_foot_track(np.full(f, 0.05), np.zeros(f)), FPS, legs=legs) == int(cs.Phase.LS)).any()
    with pytest.raises(ValueError, match="release_height"):
        B.engine_contacts(_foot_track(h, x), FPS, legs=legs, release_height=0.01)
    with pytest.raises(ValueError, match="positions"):
        B.engine_contacts(np.zeros((3, 9)), FPS, legs=legs)


def test_knee_counts_by_hand():
    f = 3
    p = np.zeros((f, 9, 3))
    for side, x in ((0, 0.1), (1, -0.1)):
        hip, knee, ankle, toe = (1, 2, 3, 4) if side == 0 else (5, 6, 7, 8)
        p[:, hip] = [x, 0.9, 0.0]
        p[:, ankle] = [x, 0.1, 0.0]
        p[:, toe] = [x, 0.05, 0.15]            # the foot points +z: forward
    p[:, 2] = [0.1, 0.5, 0.0]                  # left knee on the hip-ankle line: straight
    p[0, 6] = [-0.1, 0.5, 0.05]                # right knee bent forward: neither
    p[1, 6] = [-0.1, 0.5, -0.01]               # 1 cm behind the line: hyperextended (and 177 deg: bent)
    p[2, 6] = [-0.1, 0.5, -0.004]              # 4 mm behind: straight (178.9 deg), not hyperextended
    c = FS.knee_counts(p, slice(None))
    assert c == dict(straight=3 + 1, hyper=1, hyper_bent=0, leg_frames=6)


# --- the suite's schedule modes (builtin clips; two slots and a window of 2, as above) -------------------

SYNC = dict(window=2)  # the executable compiled by the test above (same library shapes, two slots)


def _stops(sched):
    return [c.t for c in sched if isinstance(c, cs.Stop)]


def test_stop_on_join_moves_the_outgoing_stop_to_the_join(lib):
    # A punch (non-cyclic) waits for the next step boundary: its join comes after the request.
    tr = FS.Transition("walk>punch", "", "switch", "walk", "punch")
    t = 1.3
    pb, sched, info = FS.crowdsync_playback(lib, tr, t, "first", "stop_on_join", **SYNC)
    join = FS.incoming(pb.timeline, sched).join_time
    assert join > t + 1e-3 and info["consistent"] and info["fallback"] is None
    assert _stops(sched) == [join] and info["stop_s"] == join == info["probe_join_s"]
    k = int(math.ceil(join * FPS - 1e-6))
    # The walk plays at full weight until the punch joins, then fades out over its 0.3 s.
    assert np.all(pb.activation[:k, 0] == 1.0) and pb.activation[k, 0] < 1.0
    np.testing.assert_allclose(pb.activation[k + 2, 0], 1 - 3 * DT / FS.FADE, atol=1e-5)
    # Stopped at the request instead, the same join finds the walk already fading.
    pr, sr, ir = FS.crowdsync_playback(lib, tr, t, "first", "stop_at_request", **SYNC)
    assert _stops(sr) == [t] and ir["stop_s"] == t
    assert FS.incoming(pr.timeline, sr).join_time == pytest.approx(join, abs=1e-9)
    assert pr.activation[k - 1, 0] < 1.0


def test_stop_on_join_falls_back_to_the_request_when_the_start_never_joins(lib):
    # A one-element left-foot stand never fits a window of a trot (RS, LS, RS, ...).
    lib2 = lib.add(cs.make_clip("trot", ["RS", "LS"], [0.3, 0.3], cyclic=True))
    lib2 = lib2.add(cs.make_clip("lean_left", ["LS"], [1.0], cyclic=False))
    tr = FS.Transition("trot>lean", "", "switch", "trot", "lean_left")
    pb, sched, info = FS.crowdsync_playback(lib2, tr, 1.3, "first", "stop_on_join", **SYNC)
    assert "never joins" in info["fallback"] and info["stop_s"] == 1.3 and _stops(sched) == [1.3]
    # Stopped at the request, the trot leaves and the lean joins once it has.
    join = FS.incoming(pb.timeline, sched).join_time
    assert join is not None and join > 1.3 + FS.FADE - 1e-9


def test_rotated_clip_is_the_same_motion_from_another_element(lib):
    walk = lib["walk"]
    r = FS.rotated(walk, 3)
    assert r.name == "walk@3" and r.total == pytest.approx(walk.total)
    assert r.phases.tolist() == np.roll(walk.phases, -3).tolist()
    assert r.tau0 == pytest.approx(walk.tau0 + walk.durations[:3].sum())
    assert r.poses is walk.poses


def _single_against_double(tl):
    """Steps where one slot shows a single support and the other a double support."""
    both = (tl.step_clip >= 0).all(1)
    single = np.isin(tl.step_phase, (int(cs.Phase.RS), int(cs.Phase.LS)))
    ds = tl.step_phase == int(cs.Phase.DS)
    return int((both & ((single[:, 0] & ds[:, 1]) | (ds[:, 0] & single[:, 1]))).sum())


def test_same_support_entry_never_puts_a_single_support_on_a_double_support(lib):
    lib2 = lib
    for k in range(1, 4):
        lib2 = lib2.add(FS.rotated(lib["walk"], k).mirrored(name=f"walk_m@{k}"))
    lib2 = lib2.add(lib["walk"].mirrored(name="walk_m"))
    tr = FS.Transition("walk>walk_m", "", "switch", "walk", "walk_m")
    shifted = 0
    for t in (1.3, 1.45, 1.6):
        pb, sched, info = FS.crowdsync_playback(lib2, tr, t, "first", FS.SAME, **SYNC)
        assert _single_against_double(pb.timeline) == 0
        assert FS.incoming(pb.timeline, sched).delay <= DT + 1e-9  # joins at once (the request's frame)
        first, _, _ = FS.crowdsync_playback(lib2, tr, t, "first", "stop_on_join", **SYNC)
        shifted += _single_against_double(first.timeline)
    assert shifted > 0  # entry="first" does pair them (the paper's algebra: DS is neutral)


# --- the benchmark on real clips ------------------------------------------------------------------------

@pytest.mark.mocap
def test_foot_skating_quick_writes_finite_figures(mocap_dir, tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "foot_skating.py"), "--quick", "--mocap", str(mocap_dir),
         "--out", str(tmp_path)], capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    doc = json.loads((tmp_path / "foot_skating.json").read_text())
    assert (tmp_path / "foot_skating.png").stat().st_size > 0
    assert doc["config"]["timeline_fps"] == 60.0 and doc["config"]["metric_fps"] == 20.0
    assert "y = 0" in doc["config"]["height_datum"]
    assert [t["name"] for t in doc["transitions"]] == ["walk>run", "run>walk", "walk>stand"]
    for tr in doc["transitions"] + [dict(pooled=doc["overall"], runs=[])]:
        for m in B.METHODS:
            assert 0.0 <= tr["pooled"][m]["ratio"] <= 1.0
            assert math.isfinite(tr["pooled"][m]["speed"])
        for run in tr["runs"]:
            assert run["window_s"][1] > run["window_s"][0] and not run["clipped"]
            assert all(d is not None and d >= 0 for d in run["crowdsync"]["delays"])
    # A stop is only timing-independent blending: all four methods agree on it.
    stand = doc["transitions"][2]["pooled"]
    assert len({round(stand[m]["ratio"], 12) for m in B.METHODS}) == 1
    assert "overall" in proc.stdout and "crowdsync" in proc.stdout
    # Both stop modes (and the counterfactual) are reported; stop on join is the default.
    assert doc["mode"] == "stop_on_join" and set(doc["overall_modes"]) == set(FS.VARIANTS)
    assert doc["overall"]["crowdsync"] == doc["overall_modes"]["stop_on_join"]
    assert all(label in proc.stdout for label in ("cs:join", "cs:request", "cs:same"))
    for tr in doc["transitions"]:
        for run in tr["runs"]:
            modes = run["crowdsync_modes"]
            assert all(modes[v]["consistent"] for v in FS.VARIANTS)
            if tr["kind"] == "switch":
                assert modes["stop_at_request"]["stop_s"] == run["t"]
                join = run["t"] + modes["stop_on_join"]["delays"][0]
                assert modes["stop_on_join"]["stop_s"] == pytest.approx(join, abs=1e-6)
            for m in list(FS.BASELINES) + [modes[v] for v in FS.VARIANTS]:
                cell = run[m] if isinstance(m, str) else m
                cats = cell["by_frame"]
                assert sum(c[1] for c in cats.values()) == cell["intervals"]
                assert sum(c[0] for c in cats.values()) == cell["skating"]
    # The constraint stage: every method raw and locked, per group; the lock's bookkeeping adds up.
    stage = doc["constraint_stage"]
    assert set(stage) == {"naive", "normalized", "marker", "crowdsync", "crowdsync_union", "cs_same"}
    assert doc["config"]["pose"] == "rotations"
    assert doc["config"]["contact_rules"]["engine"]["speed"] == B.ENGINE_CONTACT["speed"]
    for m, cells in stage.items():
        # The baselines are locked by both contact rules, crowdsync by its support.
        assert set(cells) == ({"raw", "lock", "lock_engine"} if m in FS.BASELINES else
                              {"lock"} if m == "crowdsync_union" else {"raw", "lock"})
        for kind, groups in cells.items():
            assert set(groups) == {"gait switches", "stand transitions", "overall"}
            for c in groups.values():
                assert 0.0 <= c["y0"] <= 1.0 and 0.0 <= c["window"] <= 1.0
                assert 0.0 <= c["straight_knee_share"] <= 1.0 and 0.0 <= c["hyperextension_share"] <= 1.0
                assert 0.0 <= c["hyperextension_bent_share"] <= 1.0
                if kind != "raw":
                    assert 0 <= c["pops"] <= c["releases"] and 0.0 <= c["miss_share"] <= 1.0
                    assert 0.0 <= c["ease_lag_mean_cm"] <= c["ease_lag_p95_cm"] or c["ease_lag_p95_cm"] == 0.0
                    assert 0.0 <= c["drift_mean_cm"] <= c["drift_max_cm"]
                else:
                    assert c["drift_max_cm"] == 0.0
    # The targets take the better baseline figure of the two rules in every cell.
    best = doc["constraint_targets"]["best_baseline_lock"]
    for g, cell in best.items():
        for d in ("y0", "window"):
            assert cell[d] == min(stage[m][k][g][d] for m in FS.BASELINES for k in ("lock", "lock_engine"))
    # Rates: per method and group, the share within [0.67, 1.5] and the extremes; naive time never warps.
    rates = doc["rates"]
    assert set(rates) == set(FS.BASELINES) | {"crowdsync"}
    for m, groups in rates.items():
        assert set(groups) == {"gait switches", "stand transitions", "overall"}
        for c in groups.values():
            assert 0.0 <= c["in_range_share"] <= 1.0 and c["min"] <= c["max"] and c["held"] >= 0
    assert rates["naive"]["overall"]["min"] == pytest.approx(1.0, abs=1e-4) == rates["naive"]["overall"]["max"]
    assert rates["naive"]["overall"]["slot_frames"] == sum(
        run["naive"]["rate"]["slot_frames"] for tr in doc["transitions"] for run in tr["runs"])
    for tr in doc["transitions"]:
        for run in tr["runs"]:
            assert run["naive"]["lock"]["driver"] == "contacts" and run["crowdsync"]["lock"]["driver"] == "support"
            lk = run["crowdsync"]["lock"]
            assert lk["pops"] == sum(g > 0.05 for g in lk["gaps_m"]) and lk["misses"] <= lk["locked"]
    assert set(doc["constraint_targets"]["targets"]) >= {"pops above 5 cm <= 15", "root drift max <= 5.5 cm",
                                                         "raw crowdsync y0 <= best raw baseline"}
    assert "constraint stage" in proc.stdout


def test_slot_rates_of_a_baseline_and_of_crowdsync(lib, walk_run):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import warp_rates as WR

    _, pbs = walk_run
    periods = [c.total if c.cyclic else np.inf for c in lib.clips]
    pb = pbs["normalized"]
    frames = WR.blend_frames(pb, 78)
    r = WR.slot_rates(pb, periods, frames)
    speed = B.warp_speed(pb, periods)[frames]
    w = pb.weight[frames] > WR.EPS_W
    np.testing.assert_array_equal(r["rate"], speed[w])    # every weighted slot-frame, in order
    assert not r["forced"].any() and r["rate"].size == w.sum()
    assert B.blending_frames(pb)[frames].all() and not B.blending_frames(pb)[frames[-1] + 1:].any()
    cs_pb = B.crowdsync_timing(lib, _walk_to_run(), duration=3.0, fps=FPS, slots=2, **SYNC)
    rc = WR.slot_rates(cs_pb, periods, WR.blend_frames(cs_pb, 78))
    assert rc["forced"].dtype == bool and rc["rate"].size == rc["forced"].size


def test_knee_counts_tell_folded_legs_from_knees_bent_backwards():
    """foot_skating.knee_counts on hand-made legs (the common joints; thigh and shin 0.45 m,
    hips at 0.9 m, +Z forwards): the left knee 1 cm behind a straight leg with the foot
    forwards is hyperextended and not bent; the right leg folded to about 37 degrees with
    its foot pointing back (a tuck) is counted as hyperextended too, and as bent below
    BENT_DEG."""
    p = np.zeros((1, 9, 3))
    p[0, 0] = [0.0, 0.9, 0.0]
    p[0, 1:5] = [[0.1, 0.9, 0.0], [0.1, 0.45, -0.01], [0.1, 0.0, 0.0], [0.1, 0.0, 0.15]]
    # Right: knee forwards and up, the ankle just below the hip, the toe behind the ankle.
    knee = np.array([-0.1, 0.9 - 0.45 * np.cos(1.25), 0.45 * np.sin(1.25)])
    ankle = np.array([-0.1, 0.9 - 0.12, 0.0])
    ankle = knee + 0.45 * (ankle - knee) / np.linalg.norm(ankle - knee)
    p[0, 5:9] = [[-0.1, 0.9, 0.0], knee, ankle, ankle + [0.0, 0.0, -0.15]]
    angle = cs.pose.knee_angles(p, FS.LEGS)[0]
    assert abs(angle[0] - 177.5) < 0.5 and angle[1] < 60.0, angle
    got = FS.knee_counts(p, slice(None))
    assert got == dict(straight=0, hyper=2, hyper_bent=1, leg_frames=2), got
