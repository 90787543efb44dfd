"""The support constraints after blending, on the built-in clips' blended walk -> run."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import crowdsync as cs
from crowdsync.pose import _positions as _P  # the position blend (private), the reference here
from crowdsync.pose import _constraints as C

FPS = 60.0
DT = 1.0 / FPS
HOLD = 1e-3  # m: a planted foot stays within 1 mm of its lock
EXACT = 2e-5  # relative bone lengths (float32)
SAME = 1e-5  # m: two evaluations of the same float32 computation
BATCH = 5e-4  # m: the same float32 stage vmapped over a batch of 4 or alone: XLA rounds the batch
#               differently in the last bits, and a near-straight knee's IK turns that into up to
#               0.13 mm on a few knee coordinates (4 of 12 960 on the walk->run below)


@functools.lru_cache(maxsize=None)
def walk_run():
    """World positions of a character synchronized from walk to run (built-in clips, neutral
    clip as one more slot), its support, and its skeleton's legs."""
    lib = cs.builtin_library()
    poses = _P.make_pose_library([c.poses for c in lib.clips], [c.cyclic for c in lib.clips])
    tl = cs.synchronize(lib, [cs.Start(0.0, 0, "walk", fade_in=0.0, fade_out=0.3), cs.Stop(1.5, 0),
                              cs.Start(1.5, 1, "run", fade_in=0.3, fade_out=0.3)],
                        duration=4.0, fps=FPS, max_actions=2)
    clip = np.asarray(tl.clip)
    ids = np.concatenate([np.maximum(clip, 0), np.full((clip.shape[0], 1), lib.neutral)], 1).astype(np.int32)
    taus = np.concatenate([np.where(clip >= 0, tl.motion_time, 0.0),
                           np.mod(tl.frame_time, lib.clips[lib.neutral].total)[:, None]], 1)
    w = np.concatenate([np.where(clip >= 0, tl.weight, 0.0), np.asarray(tl.neutral)[:, None]], 1)
    norm = lib.clips[0].poses
    scale = 0.9
    pos = np.asarray(_P.animate_library(poses, ids, jnp.asarray(taus, jnp.float32), jnp.asarray(w, jnp.float32),
                                        DT, scale))
    legs = cs.pose.make_leg_joints(norm.feet, norm.parents, root=0)
    return pos, np.asarray(tl.support), legs, scale


def run(params=None, contacts="none"):
    pos, sup, legs, scale = walk_run()
    out, rep = cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale, support=sup, params=params, contacts=contacts)
    return pos, np.asarray(out), jax.tree_util.tree_map(np.asarray, rep), legs


def test_legs_of_the_builtin_skeleton():
    _, _, legs, _ = walk_run()
    norm = cs.builtin_library().clips[0].poses
    f = norm.feet
    assert legs.hip == (f.left_hip, f.right_hip)
    assert legs.ankle == (f.left_ankle, f.right_ankle)
    assert legs.foot[0][:2] == (f.left_ankle, f.left_toe)
    assert legs.foot[1][:2] == (f.right_ankle, f.right_toe)


def test_planted_foot_held_within_a_millimetre():
    pos, out, rep, legs = run()
    held = rep.holding & (rep.weight >= 1.0) & (rep.miss < 1e-4)
    assert held.sum() > 100
    checked = 0
    for side in (0, 1):
        pts = np.stack([out[:, legs.ankle[side]], out[:, legs.toe[side]]], 1)  # [F, 2, 3]
        k = 1
        while k < len(out):
            # One plant at a fixed pivot: the ankle (roll 0) or the toe (roll 1).
            if held[k, side] and rep.roll[k, side] in (0.0, 1.0):
                r = rep.roll[k, side]
                j = k
                while j + 1 < len(out) and held[j + 1, side] and rep.roll[j + 1, side] == r:
                    j += 1
                p = pts[k:j + 1, int(r)][:, [0, 2]]
                assert np.max(np.linalg.norm(p - p[0], axis=-1)) < HOLD, (side, k, j)
                checked += j - k + 1
                k = j + 1
            else:
                k += 1
    assert checked > 50


def test_bone_lengths_kept():
    pos, out, rep, legs = run()
    f = cs.builtin_library().clips[0].poses.feet
    bones = [(f.left_hip, f.left_knee, 0), (f.left_knee, f.left_ankle, 0), (f.left_ankle, f.left_toe, 0),
             (f.right_hip, f.right_knee, 1), (f.right_knee, f.right_ankle, 1), (f.right_ankle, f.right_toe, 1)]
    for a, b, side in bones:
        before = np.linalg.norm(pos[:, a] - pos[:, b], axis=-1)
        after = np.linalg.norm(out[:, a] - out[:, b], axis=-1)
        ok = rep.stretch[:, side] == 1.0
        np.testing.assert_allclose(after[ok], before[ok], rtol=EXACT, atol=1e-6)
        if not ok.all():
            assert np.all(after[~ok] <= before[~ok] * (1 + cs.pose.ConstraintParams().max_stretch) + 1e-5)


def test_upper_body_moves_rigidly_with_the_root():
    pos, out, rep, legs = run()
    moved = {j for s in (0, 1) for j in legs.foot[s]} | set(legs.knee)
    rest = [j for j in range(pos.shape[1]) if j not in moved]
    # Moved by the root's ground offset and down by the lowered hips.
    shift = rep.offset - rep.drop[:, None] * np.array([0.0, 1.0, 0.0], np.float32)
    np.testing.assert_allclose(out[:, rest] - pos[:, rest], np.broadcast_to(shift[:, None], out[:, rest].shape),
                               atol=SAME)
    assert np.all(rep.offset[:, 1] == 0) and rep.drop.max() > 0
    assert np.max(np.linalg.norm(rep.offset, axis=-1)) <= cs.pose.ConstraintParams().max_drift * walk_run()[3] + 1e-6


def synthetic(f=60, lift=30):
    """A standing character whose left foot is planted for ``lift`` frames, then swings
    forward and up at 1 m/s while the blended root stays (a foot the lock pinned elsewhere)."""
    base = np.array([[0, 0.9, 0], [-0.1, 0.9, 0], [-0.1, 0.5, 0.05], [-0.1, 0.08, 0], [-0.1, 0.02, 0.12],
                     [0.1, 0.9, 0], [0.1, 0.5, 0.05], [0.1, 0.08, 0], [0.1, 0.02, 0.12]], np.float32)
    pos = np.repeat(base[None], f, 0)
    t = np.maximum(np.arange(f) - lift, 0) * DT
    for j in (3, 4):
        pos[:, j, 2] += 1.0 * t
        pos[:, j, 1] += 0.5 * t
    # Before the lift the blended foot slides backwards: the lock holds it where it landed.
    pos[:lift, 3:5, 2] -= 0.3 * (lift - np.arange(lift))[:, None] * DT
    sup = np.where(np.arange(f) < lift, cs.Phase.DS, cs.Phase.RS).astype(np.int8)
    legs = cs.pose.make_leg_joints(cs.motion.FootJoints(1, 2, 3, 4, 5, 6, 7, 8))
    return pos, sup, legs


def test_no_pop_at_release_beyond_the_ease():
    pos, sup, legs = synthetic()
    # No slack (a lock that never gives way before its release): the ease alone returns the gap.
    prm = cs.pose.ConstraintParams(restore_speed_held=0.0, slack=10.0, follow_speed=0.0)
    out, rep = cs.pose.constrain_clip(pos, legs, dt=DT, scale=0.9, support=sup, params=prm)
    out, rep = np.asarray(out), jax.tree_util.tree_map(np.asarray, rep)
    k = int(np.flatnonzero(rep.released[:, 0])[0])
    gap = float(rep.release_gap[k, 0])
    assert gap > 0.05  # the lock had a real distance to give back
    foot = out[:, 3:5]
    raw = pos[:, 3:5] + rep.offset[:, None]
    # Per frame, the constrained foot moves by at most its blended motion plus the ease's
    # share of the distance left to give back: the smoothstep's steepest slope (1.5) times
    # the ease step, times that distance. A pop (the whole gap at once) would be far above.
    corr = foot - raw
    s = rep.weight[:, 0]
    left = np.where(s[:, None] > 0.05, np.linalg.norm(corr, axis=-1) / np.maximum(s, 0.05)[:, None], 0.0)
    step = np.linalg.norm(np.diff(foot, axis=0), axis=-1)[k - 1:]
    blended = np.linalg.norm(np.diff(raw, axis=0), axis=-1)[k - 1:]
    bound = blended + 1.5 * DT / prm.ease_out * left.max() + 1e-4
    assert np.all(step <= bound)
    assert step.max() < 0.5 * gap
    # ... and is gone once the ease is over.
    done = np.flatnonzero(s > 0)[-1] + 1
    assert done <= k + int(np.ceil((prm.ease_out + 0.2) * FPS))
    np.testing.assert_allclose(foot[done:], raw[done:], atol=SAME)


def test_held_foot_follows_past_the_slack_no_faster_than_follow_speed():
    pos, sup, legs = synthetic()
    scale, v = 0.9, 0.5
    slack = cs.pose.ConstraintParams().slack * scale
    runs = {}
    for speed in (0.0, v):
        prm = cs.pose.ConstraintParams(restore_speed_held=0.0, follow_speed=speed, root_tolerance=np.inf)
        out, rep = cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale, support=sup, params=prm)
        runs[speed] = np.asarray(out), jax.tree_util.tree_map(np.asarray, rep)
    (out0, rep0), (out1, rep1) = runs[0.0], runs[v]
    toe0, toe1 = out0[:, 4][:, [0, 2]], out1[:, 4][:, [0, 2]]
    gap0 = np.linalg.norm(toe0 - (pos[:, 4] + rep0.offset)[:, [0, 2]], axis=-1)
    # Within the slack nothing follows: the output is the lock without following, exactly.
    inside = int(np.flatnonzero(gap0 > slack)[0])
    assert inside > 5
    np.testing.assert_allclose(out1[:inside], out0[:inside], atol=SAME)
    # Past it, in the double support (the right foot anchored), the held left foot follows
    # its blend by the excess, at most follow_speed leg lengths per second...
    ds = np.arange(inside, 30)
    moved = np.linalg.norm(np.diff(toe1, axis=0), axis=-1)[ds - 1]
    assert np.all(moved <= v * scale * DT + 1e-5)
    assert moved.sum() > 0.01
    # ... so its gap stays near the slack, where the lock that does not follow lets it grow.
    gap1 = np.linalg.norm(toe1 - (pos[:, 4] + rep1.offset)[:, [0, 2]], axis=-1)
    assert gap1[29] < slack + 0.005 < gap0[29]
    # The release gives back less, never more.
    g0 = float(rep0.release_gap[rep0.released[:, 0], 0][0])
    g1 = float(rep1.release_gap[rep1.released[:, 0], 0][0])
    assert 0.0 < g1 < g0


def test_held_return_stops_at_the_slack():
    # The right foot alone is planted while its blend slides back 0.3 m/s: the root follows
    # the support (the offset grows forward) and its held return pulls the body back off
    # the planted foot. Without a slack the foot's gap grows with the return; with it, the
    # return fades out as the gap nears the slack.
    pos, _, legs = synthetic()
    pos = pos.copy()
    f = pos.shape[0]
    pos[:, 7:9, 2] -= 0.3 * np.arange(f)[:, None] * DT
    sup = np.full((f,), cs.Phase.RS, np.int8)
    scale = 0.9
    gaps, drift = {}, {}
    for slack in (10.0, 0.05):
        prm = cs.pose.ConstraintParams(restore_speed_held=0.5, slack=slack, root_tolerance=np.inf)
        out, rep = cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale, support=sup, params=prm)
        out, rep = np.asarray(out), jax.tree_util.tree_map(np.asarray, rep)
        assert rep.holding[:, 1].all() and not rep.released.any()
        raw = pos[:, 7:9] + rep.offset[:, None]
        gaps[slack] = np.linalg.norm((out[:, 7:9] - raw)[..., [0, 2]], axis=-1).max(axis=-1)
        drift[slack] = np.linalg.norm(rep.offset, axis=-1)
    limit = 0.05 * scale
    step = 0.5 * scale * DT  # one frame of the return at full speed
    assert gaps[10.0].max() > 2 * limit
    assert gaps[0.05].max() <= limit + step + 1e-5
    # The price: the root stays further from its trajectory.
    assert drift[0.05][-1] > drift[10.0][-1]


def test_stand_contacts_do_not_replant_a_foot_easing_out():
    # Union frames (the stand blended in) add contacts detected on the pose; the left foot
    # the support lifts at frame 30 is still within the contact rule's height band while
    # the lock eases out, but only the support may plant it again.
    pos, sup, legs = synthetic()
    pos = pos.copy()
    scale = 0.9
    # After the lift: 8 frames fast forward and up (no contact), then slow and low (a contact).
    n = np.arange(1, 31)
    fast = np.minimum(n, 8)
    pos[30:, 3:5, 2] = pos[29, 3:5, 2] + (1.5 * fast + 0.1 * (n - fast))[:, None] * DT
    pos[30:, 3:5, 1] = pos[29, 3:5, 1] + (0.5 * fast)[:, None] * DT
    prm = cs.pose.ConstraintParams(restore_speed_held=0.0)
    union = np.ones(len(sup), bool)
    _, rep = cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale, support=sup, contacts="none", union=union,
                               params=prm)
    rep = jax.tree_util.tree_map(np.asarray, rep)
    k = int(np.flatnonzero(rep.released[:, 0])[0])
    easing = np.arange(k, min(k + int(prm.ease_out * FPS), len(sup)))
    assert np.all(rep.weight[easing, 0] > 0)
    # The contact rule detects the foot on some of those frames (low and slow)...
    h = pos[:, 3:5, 1].min(axis=1)
    v = np.r_[np.inf, np.linalg.norm(np.diff(pos[:, 4], axis=0), axis=-1) / DT]
    detected = (h < prm.contact_height * scale) & (v < prm.contact_speed * scale)
    assert detected[easing].any()
    # ... but the foot is not planted again.
    assert not rep.holding[easing, 0].any()
    # The per-frame calls do the same.
    state = cs.pose.init_constraints(pos[0], legs)
    held = []
    for f in range(len(sup)):
        state, _, r = cs.pose.apply_support_constraints(state, pos[f], sup[f], legs, dt=DT, scale=scale, params=prm,
                                                   contacts="union")
        held.append(bool(np.asarray(r.holding)[0]))
    np.testing.assert_array_equal(np.array(held), rep.holding[:, 0])


def test_jit_equals_eager():
    pos, sup, legs, scale = walk_run()
    f = 12
    fast = cs.pose.constrain_clip(pos[:f], legs, dt=DT, scale=scale, support=sup[:f], contacts="flight")
    with jax.disable_jit():
        slow = cs.pose.constrain_clip(pos[:f], legs, dt=DT, scale=scale, support=sup[:f], contacts="flight")
    for a, b in zip(jax.tree_util.tree_leaves(fast), jax.tree_util.tree_leaves(slow)):
        np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), atol=SAME)


def test_per_frame_calls_equal_the_clip_version():
    pos, sup, legs, scale = walk_run()
    f = 30
    out, rep = cs.pose.constrain_clip(pos[:f], legs, dt=DT, scale=scale, support=sup[:f])
    state = cs.pose.init_constraints(pos[0], legs)
    for k in range(f):
        state, o, r = cs.pose.apply_support_constraints(state, pos[k], sup[k], legs, dt=DT, scale=scale)
        np.testing.assert_allclose(np.asarray(o), np.asarray(out)[k], atol=SAME)


def three_walkers(f: int = 24):
    """:func:`walk_run` as a crowd of three: ``f`` frames from three offsets into the clip,
    each character shifted and scaled (``[F, 3, J, 3]`` positions, ``[F, 3]`` support, the
    legs, ``[3]`` scales)."""
    pos, sup, legs, scale = walk_run()
    shift = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, -2.0], [-3.0, 0.0, 0.5]], np.float32)
    crowd_pos = np.stack([pos[k:k + f] + shift[i] for i, k in enumerate((0, 20, 45))], 1)
    crowd_sup = np.stack([sup[k:k + f] for k in (0, 20, 45)], 1)
    return crowd_pos, crowd_sup, legs, np.array([scale, scale * 1.1, scale * 0.9], np.float32)


@pytest.mark.parametrize("contacts", ["none", "flight"])
def test_crowd_equals_single_characters(contacts):
    crowd_pos, crowd_sup, legs, scales = three_walkers()
    f, n = crowd_pos.shape[:2]
    state = cs.pose.init_constraints(crowd_pos[0], legs)
    singles = [cs.pose.init_constraints(crowd_pos[0, i], legs) for i in range(n)]
    for k in range(f):
        state, out, rep = cs.pose.apply_support_constraints(state, crowd_pos[k], crowd_sup[k], legs, dt=DT,
                                                       scale=scales, contacts=contacts)
        for i in range(n):
            singles[i], o, r = cs.pose.apply_support_constraints(singles[i], crowd_pos[k, i], crowd_sup[k, i], legs,
                                                            dt=DT, scale=scales[i], contacts=contacts)
            np.testing.assert_allclose(np.asarray(out)[i], np.asarray(o), atol=SAME)
            np.testing.assert_array_equal(np.asarray(rep.holding)[i], np.asarray(r.holding))


def test_union_frames_equal_per_frame_union_calls():
    pos, sup, legs, scale = walk_run()
    f = 90
    pos, sup = pos[:f], sup[:f]
    union = (np.arange(f) >= 30) & (np.arange(f) < 70)
    out, rep = cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale, support=sup, contacts="flight", union=union)
    state = cs.pose.init_constraints(pos[0], legs)
    for k in range(f):
        state, o, r = cs.pose.apply_support_constraints(state, pos[k], sup[k], legs, dt=DT, scale=scale,
                                                   contacts="union" if union[k] else "flight")
        np.testing.assert_allclose(np.asarray(out)[k], np.asarray(o), atol=SAME)
        assert int(np.asarray(rep.support)[k]) == int(r.support)
    plain = cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale, support=sup, contacts="flight")[1]
    np.testing.assert_array_equal(np.asarray(plain.support)[:30], np.asarray(rep.support)[:30])


def test_new_params_compile_nothing():
    pos, sup, legs, scale = walk_run()
    state = cs.pose.init_constraints(pos[0], legs)
    cs.pose.apply_support_constraints(state, pos[1], sup[1], legs, dt=DT, scale=scale)
    before = C._step_jit._cache_size()
    cs.pose.apply_support_constraints(state, pos[1], sup[1], legs, dt=DT, scale=scale * 1.2,
                                 params=cs.pose.ConstraintParams(ease_out=0.35, max_stretch=0.01, restore_time=1.0))
    assert C._step_jit._cache_size() == before


def test_contact_support_hand_made_frame():
    pos, _, legs = synthetic()
    p = pos[0].copy()
    p[[7, 8], 1] += 0.4  # the right foot held up
    state = cs.pose.init_constraints(p, legs)
    assert int(cs.pose.contact_support(state, p, legs, dt=DT, scale=0.9)) == cs.Phase.LS
    moved = p.copy()
    moved[[3, 4], 2] += 0.05  # the left foot moved 5 cm in one frame: 3 m/s, not in contact
    assert int(cs.pose.contact_support(state, moved, legs, dt=DT, scale=0.9)) == cs.Phase.FL


def test_contact_lock_holds_detected_plants():
    pos, _, legs, scale = walk_run()
    out, rep = cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale)  # no support: detected contacts
    rep = jax.tree_util.tree_map(np.asarray, rep)
    assert rep.holding.sum() > 100
    m = cs.pose.constraint_metrics(pos, np.asarray(out), rep, FPS, legs)
    assert m["slide_cm_s"] < m["slide_raw_cm_s"]


def test_metrics_count_pops_and_misses():
    pos, sup, legs = synthetic()
    out, rep = cs.pose.constrain_clip(pos, legs, dt=DT, scale=0.9, support=sup)
    m = cs.pose.constraint_metrics(pos, np.asarray(out), rep, FPS, legs)
    assert len(m["gaps_m"]) == 1 and m["pops"] == int(m["gaps_m"][0] > C.POP_LIMIT)
    assert m["locked"] > 0 and 0 <= m["misses"] <= m["locked"]


def test_bad_inputs_name_the_field():
    pos, sup, legs, scale = walk_run()
    with pytest.raises(ValueError, match="positions"):
        cs.pose.constrain_clip(pos[0], legs, dt=DT, scale=scale)
    with pytest.raises(ValueError, match="support"):
        cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale, support=sup[:-1])
    with pytest.raises(ValueError, match="union"):
        cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale, support=sup, union=np.ones(len(pos) - 1, bool))
    with pytest.raises(ValueError, match="support: phase code 7"):
        cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale, support=np.full(len(pos), 7, np.int8))
    with pytest.raises(ValueError, match="contacts"):
        cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale, support=sup, contacts="always")
    with pytest.raises(TypeError, match="legs"):
        cs.pose.constrain_clip(pos, "legs", dt=DT, scale=scale)
    with pytest.raises(ValueError, match="feet.left_knee"):
        cs.pose.make_leg_joints(cs.motion.FootJoints(1, -1, 3, 4, 5, 6, 7, 8))


def test_compare_locks_on_a_small_crowd():
    pos, sup, legs, scale = walk_run()
    feet = cs.builtin_library().clips[0].poses.feet
    crowd = np.stack([pos, pos + np.float32(1.0)])
    naive = crowd[:, ::-1].copy()  # any other crowd of the same shape
    res = cs.pose.compare_locks(crowd, np.stack([sup, sup]), naive, legs, dt=DT, scale=[scale, scale], feet=feet)
    assert set(res) == {"synchronized", "naive"}
    assert res["synchronized"]["lock"]["positions"].shape == crowd.shape
    assert res["synchronized"]["lock"]["locked"] > 0
    assert res["synchronized"]["lock"]["slide_cm_s"] >= 0.0
    # The crowd goes through the stage in one vmapped call: the same as each character alone.
    for i in range(2):
        one, _ = cs.pose.constrain_clip(crowd[i], legs, dt=DT, scale=scale, support=sup, contacts="flight")
        np.testing.assert_allclose(res["synchronized"]["lock"]["positions"][i], np.asarray(one), atol=BATCH)
        alone, _ = cs.pose.constrain_clip(naive[i], legs, dt=DT, scale=scale)
        np.testing.assert_allclose(res["naive"]["lock"]["positions"][i], np.asarray(alone), atol=BATCH)
    raw = res["synchronized"]["lock"]["slide_raw_cm_s"]
    assert raw > res["synchronized"]["lock"]["slide_cm_s"]   # the lock slows the planted feet
    with pytest.raises(ValueError, match="synchronized, naive, support"):
        cs.pose.compare_locks(crowd, sup, naive, legs, dt=DT, scale=scale, feet=feet)


@pytest.mark.parametrize("contacts", ["none", "flight"])
def test_offline_crowd_equals_the_online_stage_frame_by_frame(contacts):
    # constrain_crowd scans the crowd stage over frames: the same results as stepping the
    # per-frame crowd call (apply_support_constraints on [N, J, 3]) frame after frame,
    # including the frames where the detected contacts join the support (union).
    crowd_pos, crowd_sup, legs, scales = three_walkers()
    f, n = crowd_pos.shape[:2]
    union = np.zeros((f, n), bool)
    union[10:18] = True
    out, rep = cs.pose.constrain_crowd(crowd_pos, legs, dt=DT, scale=scales, support=crowd_sup,
                                       contacts=contacts, union=union)
    assert np.asarray(out).shape == crowd_pos.shape and np.asarray(rep.holding).shape == (f, n, 2)
    state = cs.pose.init_constraints(crowd_pos[0], legs)
    for k in range(f):
        state, o, r = cs.pose.apply_support_constraints(state, crowd_pos[k], crowd_sup[k], legs, dt=DT,
                                                        scale=scales, contacts="union" if union[k, 0] else contacts)
        np.testing.assert_allclose(np.asarray(out)[k], np.asarray(o), atol=SAME)
        np.testing.assert_array_equal(np.asarray(rep.holding)[k], np.asarray(r.holding))
        np.testing.assert_array_equal(np.asarray(rep.support)[k], np.asarray(r.support))
    # One character's clip is the crowd of one.
    one, _ = cs.pose.constrain_clip(crowd_pos[:, 1], legs, dt=DT, scale=scales[1], support=crowd_sup[:, 1],
                                    contacts=contacts, union=union[:, 1])
    np.testing.assert_allclose(np.asarray(one), np.asarray(out)[:, 1], atol=BATCH)
    with pytest.raises(ValueError, match=r"support: expected shape \(24, 3\)"):
        cs.pose.constrain_crowd(crowd_pos, legs, dt=DT, scale=scales, support=crowd_sup[:, :2])
    with pytest.raises(ValueError, match=r"positions: expected shape \[F, N, J, 3\]"):
        cs.pose.constrain_crowd(crowd_pos[:, 0], legs, dt=DT, scale=scales)


def test_the_root_stays_within_5_cm_of_its_trajectory_by_default():
    # The right foot alone is planted while its blend slides back 0.3 m/s: the support-
    # anchored root follows the slide, away from its trajectory.
    pos, _, legs = synthetic()
    pos = pos.copy()
    f = pos.shape[0]
    pos[:, 7:9, 2] -= 0.3 * np.arange(f)[:, None] * DT
    sup = np.full((f,), cs.Phase.RS, np.int8)
    assert cs.pose.ConstraintParams().root_tolerance == 0.05
    drift = {}
    for tol in (None, 0.02, float("inf")):
        prm = None if tol is None else cs.pose.ConstraintParams(root_tolerance=tol)
        out, rep = cs.pose.constrain_clip(pos, legs, dt=DT, scale=0.9, support=sup, params=prm)
        drift[tol] = np.linalg.norm(np.asarray(rep.offset), axis=-1)
        # The report's offset is the root's: the output root is the blended one moved by it
        # (and lowered by the hips' drop).
        down = np.asarray(rep.drop)[:, None] * np.array([0.0, 1.0, 0.0], np.float32)
        np.testing.assert_allclose(np.asarray(out)[:, 0] - pos[:, 0], np.asarray(rep.offset) - down, atol=SAME)
    # Free, the root leaves its trajectory by more than the bound; by default it stays
    # within 5 cm of it (the legs' IK takes up the rest), with a tighter bound within that.
    assert drift[float("inf")].max() > 0.1, drift[float("inf")].max()
    assert 0.05 - 1e-3 < drift[None].max() <= 0.05 + 1e-6
    assert 0.02 - 1e-3 < drift[0.02].max() <= 0.02 + 1e-6


def test_adjust_hips_lowers_the_body_so_locked_legs_do_not_overstretch():
    pos, sup, legs, scale = walk_run()
    runs = {}
    for drop in (0.0, 0.1):
        prm = cs.pose.ConstraintParams(hip_drop=drop, knee_soft=0.0)
        out, rep = cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale, support=sup, contacts="flight", params=prm)
        runs[drop] = np.asarray(out), jax.tree_util.tree_map(np.asarray, rep)
    (out0, rep0), (out1, rep1) = runs[0.0], runs[0.1]
    assert (rep0.drop == 0).all()
    d = rep1.drop
    assert d.max() > 0.005                                         # the walk's locked legs ask for it
    assert d.max() <= 0.1 * scale + 1e-6 and d.min() >= 0.0        # at most hip_drop leg lengths
    assert np.abs(np.diff(d)).max() <= 0.5 * scale * DT + 1e-6     # at most hip_speed
    # The whole body but the locked feet goes down by the drop; the root's ground offset is
    # the same bound as without.
    np.testing.assert_allclose(out1[:, 0, 1], pos[:, 0, 1] - d, atol=SAME)
    assert np.linalg.norm(rep1.offset, axis=-1).max() <= 0.05 + 1e-6
    # Fewer straight knees and fewer misses; bone lengths still kept where nothing stretched.
    straight = {k: (cs.pose.knee_angles(o, legs) > cs.pose.STRAIGHT_KNEE_DEG).mean() for k, (o, _) in runs.items()}
    assert straight[0.1] < straight[0.0], straight
    assert (rep1.miss > cs.pose.MISS_LIMIT).sum() <= (rep0.miss > cs.pose.MISS_LIMIT).sum()
    ok = (rep1.stretch == 1.0).all(-1)
    for a, b in ((legs.hip[0], legs.knee[0]), (legs.knee[0], legs.ankle[0])):
        np.testing.assert_allclose(np.linalg.norm(out1[ok, a] - out1[ok, b], axis=-1),
                                   np.linalg.norm(pos[ok, a] - pos[ok, b], axis=-1), rtol=EXACT, atol=1e-6)


def test_knee_damping_keeps_knees_off_straight_and_reports_the_shortfall():
    pos, sup, legs, scale = walk_run()
    prm = cs.pose.ConstraintParams(knee_soft=0.05, max_stretch=0.0, hip_drop=0.0)
    out, rep = cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale, support=sup, contacts="flight", params=prm)
    out, rep = np.asarray(out), jax.tree_util.tree_map(np.asarray, rep)
    hard, hrep = cs.pose.constrain_clip(pos, legs, dt=DT, scale=scale, support=sup, contacts="flight",
                                        params=cs.pose.ConstraintParams(max_stretch=0.0, hip_drop=0.0, knee_soft=0.0))
    ang = cs.pose.knee_angles(out, legs)
    active = rep.weight > 0
    assert (cs.pose.knee_angles(np.asarray(hard), legs)[active] > 179.9).any()   # without: locked legs snap straight
    assert ang[active].max() < 179.9
    # The ankle stops short of its target by what the damping takes (reported as the miss).
    got = out[:, list(legs.ankle)]
    np.testing.assert_allclose(np.linalg.norm(got - rep.target, axis=-1)[active], rep.miss[active], atol=1e-5)
    assert rep.miss.max() <= 0.05 * 2 * scale


def test_lock_costs_on_hand_made_legs():
    # One frame, three characters' left legs: straight, bent forwards, bent backwards 1 cm.
    _, _, legs = synthetic()
    hip, knee, ankle, toe = legs.hip[0], legs.knee[0], legs.ankle[0], legs.toe[0]
    j = 1 + max(max(legs.foot[0]), max(legs.foot[1]), legs.hip[1], legs.knee[1])
    p = np.zeros((1, 3, j, 3))
    p[:, :, hip] = [0.0, 1.0, 0.0]
    p[:, :, ankle] = [0.0, 0.1, 0.0]
    p[:, :, toe] = [0.0, 0.0, 0.15]            # the foot points +Z: forwards
    p[0, 0, knee] = [0.0, 0.55, 0.0]
    p[0, 1, knee] = [0.0, 0.55, 0.1]
    p[0, 2, knee] = [0.0, 0.55, -0.01]
    ang = cs.pose.knee_angles(p, legs)[0, :, 0]
    assert ang[0] == pytest.approx(180.0) and ang[1] < 170.0 and 177.0 < ang[2] < 178.0
    behind = cs.pose.knee_behind(p, legs)[0, :, 0]
    np.testing.assert_allclose(behind, [0.0, -0.1, 0.01], atol=1e-9)


def test_a_straight_leg_bends_its_knee_towards_the_locked_foot():
    """A straight blended leg gives the IK no pole, so the knee bends towards the foot's
    direction: that of the foot as the lock placed it (turned by the lock's heading), not of
    the blended one. Hand-made frame: the left leg straight and vertical, its foot locked
    where it is but turned by 150 degrees, the hips lowered 4 cm so the leg must bend; the
    knee ends in front of the hip-ankle line of the foot it stands on (behind it, the knee
    would be hyperextended)."""
    pos, _, legs, scale = walk_run()
    p = np.array(pos[30], np.float64)
    h, k, a = legs.hip[0], legs.knee[0], legs.ankle[0]
    l1, l2 = np.linalg.norm(p[k] - p[h]), np.linalg.norm(p[a] - p[k])
    move = p[h] - np.array([0.0, l1 + l2, 0.0]) - p[a]
    p[list(legs.foot[0])] += move                                        # the foot under the hip
    p[k] = p[h] - np.array([0.0, l1, 0.0])                               # the leg straight
    st = C.init_constraints(jnp.asarray(p, jnp.float32), legs)
    turn = np.radians(150.0)
    ankle, toe = p[a], p[legs.toe[0]]
    rel = toe - ankle
    c, s = np.cos(turn), np.sin(turn)
    toe = ankle + np.array([rel[0] * c + rel[2] * s, rel[1], rel[2] * c - rel[0] * s])
    held = np.array(st.held)
    held[0] = np.stack([ankle[[0, 2]], toe[[0, 2]]])
    yaw = np.array(st.lock_yaw)
    yaw[0] = np.arctan2(toe[0] - ankle[0], toe[2] - ankle[2])
    st = st._replace(planted=jnp.asarray([True, False]), weight=jnp.asarray([1.0, 0.0], jnp.float32),
                     held=jnp.asarray(held, jnp.float32), lock_yaw=jnp.asarray(yaw, jnp.float32),
                     drop=jnp.float32(0.04))
    prm = cs.pose.ConstraintParams(knee_soft=0.0, hip_speed=0.0)
    _, out, rep = cs.pose.apply_support_constraints(st, jnp.asarray(p, jnp.float32), int(cs.Phase.LS), legs,
                                                    dt=DT, scale=scale, params=prm)
    out = np.asarray(out, np.float64)
    assert abs(float(rep.drop) - 0.04) < 1e-6
    np.testing.assert_allclose(out[a][[0, 2]], ankle[[0, 2]], atol=HOLD)         # the lock holds the ankle
    np.testing.assert_allclose(out[legs.toe[0]][[0, 2]], toe[[0, 2]], atol=HOLD)  # turned as locked
    assert cs.pose.knee_angles(out, legs)[0] < 170.0                             # the leg really bends
    behind = cs.pose.knee_behind(out, legs)[0]
    assert behind < -0.05 * l1, behind                                           # forwards, not backwards


def test_a_lock_waits_for_the_foot_to_come_down():
    """A support plants a foot before its heel strikes (a capture's contacts are detected
    with a margin). With ``settle_height`` (default 0.05 leg lengths) the lock does not take a
    foot still above that height over the floor: it shows the blended foot (at the moved
    root) and anchors nothing, then locks where the foot comes down; off (0), it locks the
    foot in the air where the support first planted it. Hand-made frames: the left foot,
    planted all along, comes down from 8 cm above its rest over 7 frames while it moves
    1 cm a frame forwards, then slides on at 2 mm a frame (a blend's inconsistency)."""
    pos, _, legs, scale = walk_run()
    rest = np.minimum(pos[:, legs.ankle[0], 1], pos[:, legs.toe[0], 1])
    base = np.array(pos[int(np.argmin(rest))], np.float64)                 # the left foot at rest
    frames = 20
    p = np.repeat(base[None], frames, 0)
    k = np.arange(frames)
    dy = np.maximum(0.08 - 0.012 * k, 0.0)
    dz = np.where(k <= 6, 0.01 * k, 0.06 + 0.002 * (k - 6))
    foot = list(legs.foot[0])
    p[:, foot, 1] += dy[:, None]
    p[:, foot, 2] += dz[:, None]
    sup = np.full(frames, int(cs.Phase.LS), np.int8)
    low = np.minimum(p[:, legs.ankle[0], 1], p[:, legs.toe[0], 1])
    wait = low > 0.05 * scale
    assert wait[:3].all() and not wait[-10:].any()
    last = int(np.flatnonzero(wait)[-1])                                    # the last frame in the air
    prm = dict(hip_drop=0.0, knee_soft=0.0)
    a = legs.ankle[0]
    out, rep = cs.pose.constrain_clip(jnp.asarray(p, jnp.float32), legs, dt=DT, scale=scale, support=sup,
                                      params=cs.pose.ConstraintParams(**prm))
    out, rep = np.asarray(out, np.float64), jax.tree_util.tree_map(np.asarray, rep)
    assert (rep.weight[wait, 0] == 0).all() and (rep.weight[~wait, 0] > 0).all()
    np.testing.assert_allclose(out[wait][:, foot], p[wait][:, foot] + rep.offset[wait][:, None], atol=SAME)
    np.testing.assert_allclose(rep.offset[wait], 0.0, atol=SAME)            # nothing anchored the root
    # Locked where it came down: the ankle stays at its blended place of the last frame in the air.
    np.testing.assert_allclose(out[last + 3:, a][:, [0, 2]], np.broadcast_to(p[last, a, [0, 2]], (frames - last - 3, 2)),
                               atol=HOLD)
    # Off, the lock holds it where the support first planted it, in the air.
    off, rep0 = cs.pose.constrain_clip(jnp.asarray(p, jnp.float32), legs, dt=DT, scale=scale, support=sup,
                                       params=cs.pose.ConstraintParams(settle_height=0.0, **prm))
    assert (np.asarray(rep0.weight)[1:, 0] > 0).all()
    np.testing.assert_allclose(np.asarray(off)[3:, a][:, [0, 2]], np.broadcast_to(p[0, a, [0, 2]], (frames - 3, 2)),
                               atol=HOLD)
