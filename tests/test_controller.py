"""LocomotionController: jittery speeds in, few changes, bounded rates, matched root speed, headings."""

import math

import numpy as np
import pytest

import crowdsync as cs
from crowdsync._engine.controller import IDLE, LocomotionController, blend_speed, clip_root_speed

FPS = 20.0
DT = 1.0 / FPS
PLATEAU, RAMP, SETTLE = 4.0, 0.5, 2.5
# Speeds (m/s) the agents hold for PLATEAU seconds each: standing, walking, the walk/run
# overlap, running, and speeds too slow to walk at half rate (0.5) or to stand (0.3).
LEVELS = [0.0, 1.0, 1.4, 2.6, 4.0, 0.9, 0.0, 5.5, 0.5, 1.3, 2.0, 3.2, 0.3]


def _profile(order):
    t = np.arange(int(len(LEVELS) * PLATEAU * FPS)) * DT
    j = np.minimum((t // PLATEAU).astype(int), len(LEVELS) - 1)
    u = t - j * PLATEAU
    a = np.array([LEVELS[order[i]] for i in j])
    b = np.array([LEVELS[order[min(i + 1, len(order) - 1)]] for i in j])
    ramp = np.clip((u - (PLATEAU - RAMP)) / RAMP, 0.0, 1.0)
    return a + (b - a) * ramp


@pytest.fixture(scope="module")
def library():
    return cs.builtin_library()


@pytest.fixture(scope="module")
def recorded(library):
    """Four agents, each through the levels in another order, with noise and spikes."""
    n = 4
    rng = np.random.default_rng(7)
    clean = np.stack([_profile(np.roll(np.arange(len(LEVELS)), 3 * i)) for i in range(n)])
    # Gaussian jitter and one-frame spikes of up to about 1.5 m/s on 3 % of the frames.
    noise = rng.normal(0.0, 0.06, clean.shape) + (rng.random(clean.shape) < 0.03) * rng.normal(0.0, 0.5, clean.shape)
    noisy = np.maximum(clean + noise, 0.0)
    ctl = LocomotionController(library, n)
    crowd = cs.Crowd(library, n, slots=ctl.slots)
    state, frame = crowd.init(), None
    f = clean.shape[1]
    rec = {k: np.zeros((n, f, ctl.slots)) for k in ("weight", "clip", "start", "stop", "motion_time")}
    rec["rate"] = np.zeros((n, f))
    rec["rate_out"] = np.zeros((n, f))
    rec["state"] = np.zeros((n, f), int)
    rec["smoothed"] = np.zeros((n, f))
    for k in range(f):
        cmds, rate = ctl.update(noisy[:, k], DT, frame)
        state, frame = crowd.step(state, cmds, DT, rate)
        rec["start"][:, k] = np.asarray(cmds.start)
        rec["stop"][:, k] = np.asarray(cmds.stop)
        rec["motion_time"][:, k] = np.asarray(frame.motion_time)
        rec["rate_out"][:, k] = rate
        rec["weight"][:, k] = np.asarray(frame.weight)
        rec["clip"][:, k] = np.asarray(frame.clip)
        rec["rate"][:, k] = np.asarray(frame.rate)
        rec["state"][:, k] = ctl.state
        rec["smoothed"][:, k] = ctl.smoothed
    return ctl, clean, rec


def test_root_speeds_are_measured_from_the_poses(library):
    ctl = LocomotionController(library, 3, scale=[0.86, 0.43, 1.72])
    walk = library["walk"]
    v = np.linalg.norm(np.asarray(walk.poses.root_velocity).mean(0)) * np.array([0.86, 0.43, 1.72])
    np.testing.assert_allclose(ctl.root_speeds["walk"], v, rtol=1e-6)
    for name, speed in (("shuffle", 0.35), ("slow_walk", 0.7), ("walk", 1.3), ("jog", 2.0), ("run", 3.0),
                        ("sprint", 4.5)):
        np.testing.assert_allclose(ctl.root_speeds[name][0], speed, rtol=2e-3)   # the built-in ladder
    assert ctl.gaits == ("shuffle", "slow_walk", "walk", "jog", "run", "sprint")
    assert ctl.state_names == ("stand", "shuffle", "shuffle+slow_walk", "slow_walk", "slow_walk+walk", "walk",
                               "walk+jog", "jog", "jog+run", "run", "run+sprint", "sprint")
    # A half-and-half blend: the stride-weighted speed, (V_a T_a + V_b T_b) / (T_a + T_b).
    u = ctl.state_speeds
    va, vb = ctl.root_speeds["walk"], ctl.root_speeds["jog"]
    ta, tb = library["walk"].total, library["jog"].total
    np.testing.assert_allclose(u[:, 6], (va * ta + vb * tb) / (ta + tb), rtol=1e-9)
    # Default thresholds scale with the character: 0.8 of the slowest gait, then geometric means.
    np.testing.assert_allclose(ctl.thresholds[:, 0], 0.8 * ctl.root_speeds["shuffle"])
    np.testing.assert_allclose(ctl.thresholds[:, 1:], np.sqrt(u[:, 1:-1] * u[:, 2:]))


def test_blend_speed_by_hand():
    # 0.5/0.5 of (1 m/s, 1 s) and (3 m/s, 0.5 s): cycle 0.75 s, strides 1 m and 1.5 m → 5/3 m/s.
    assert blend_speed([0.5, 0.5], [1.0, 3.0], [1.0, 0.5]) == pytest.approx(5 / 3)
    # Weights summing to 0.6 (the neutral takes the rest): scaled by 0.6; none: 0.
    assert blend_speed([0.6, 0.0], [2.0, 9.0], [1.0, 1.0]) == pytest.approx(1.2)
    assert blend_speed([0.0, 0.0], [2.0, 9.0], [1.0, 1.0]) == 0.0


def test_changes_are_min_dwell_apart_unless_the_rate_cannot_match(recorded):
    ctl, clean, rec = recorded
    t = np.arange(clean.shape[1]) * DT
    u = ctl.state_speeds
    lo, hi = ctl.rate_band
    early_total = 0
    for i in range(clean.shape[0]):
        changes = np.flatnonzero(np.diff(rec["state"][i]) != 0) + 1
        assert changes.size >= 8                                # it does follow the profile
        assert changes.size / (t[-1] - t[0]) < 1.0              # fewer than one a second
        gaps = np.diff(t[changes])
        for k in changes[1:][gaps < ctl.min_dwell - 1e-9]:
            # An early change: the state it left could not reach the speed within the band.
            prev = rec["state"][i, k - 1]
            s = rec["smoothed"][i, k]
            assert prev != IDLE and not (lo * u[i, prev] <= s <= hi * u[i, prev]), (i, k, s)
            early_total += 1
        assert rec["start"][i].sum(axis=1).max() <= 2           # a jump starts a blend's two clips
    assert early_total > 0                                      # the ramps between plateaus need them
    assert np.array_equal(ctl.starts, rec["start"].sum(axis=(1, 2)))


def test_rate_stays_inside_the_range(recorded):
    ctl, clean, rec = recorded
    assert ctl.rate_range == (0.5, 2.0)
    for r in (rec["rate"], rec["rate_out"]):
        assert r.min() >= 0.5 - 1e-6 and r.max() <= 2.0 + 1e-6
    lo, hi = ctl.rate_band
    assert (lo, hi) == (0.8, 1.25)
    np.testing.assert_allclose(rec["rate"], rec["rate_out"], rtol=1e-6)
    # Settled on a plateau well inside the ladder (0.4 to 5.6 m/s), the rate is off its limits.
    t = np.arange(clean.shape[1]) * DT
    settled = (t % PLATEAU >= SETTLE) & (t % PLATEAU < PLATEAU - RAMP)
    inside = settled[None, :] & (clean >= 0.4) & (clean <= 5.6)
    assert inside.sum() > 600
    r = rec["rate"][inside]
    assert np.all((r > lo + 1e-3) & (r < hi - 1e-3)), (r.min(), r.max())


def _motion_speed(ctl, rec):
    """Root speed the clips' synchronized clocks play (Σ w V Δτ / Δt), m/s, ``[N, F - 1]``."""
    clip, tau, w = rec["clip"].astype(int), rec["motion_time"], rec["weight"]
    same = (clip[:, 1:] == clip[:, :-1]) & (clip[:, 1:] >= 0)
    cid = np.maximum(clip[:, 1:], 0)
    d = np.mod(tau[:, 1:] - tau[:, :-1], ctl.clip_cycle[cid])
    return (np.where(same, w[:, 1:], 0.0) * ctl.clip_speed[cid] * d / DT).sum(-1) * ctl.scale[:, None]


def test_root_speed_matches_where_reachable(recorded, library):
    ctl, clean, rec = recorded
    speeds = np.array([clip_root_speed(c) for c in library.clips] + [0.0] * (library.capacity - len(library)))
    cycles = np.array([c.total for c in library.clips] + [1.0] * (library.capacity - len(library)))
    clip = rec["clip"].astype(int)
    w = np.where(clip >= 0, rec["weight"], 0.0)
    cid = np.clip(clip, 0, None)
    root = rec["rate"] * blend_speed(w, speeds[cid], cycles[cid]) * ctl.scale[:, None]
    t = np.arange(clean.shape[1]) * DT
    settled = (t % PLATEAU >= SETTLE) & (t % PLATEAU < PLATEAU - RAMP)
    ok = settled[None, :] & (clean >= 0.4) & (clean <= 5.6)
    # The rate matches the speed the controller smoothed (weights extrapolated from the
    # previous frames: exact but where a transition starts) ...
    err = np.abs(root[ok] - rec["smoothed"][ok]) / rec["smoothed"][ok]
    assert np.mean(err < 0.02) > 0.98, np.mean(err < 0.02)
    # ... which follows the clean profile through the noise.
    err = np.abs(root[ok] - clean[ok]) / clean[ok]
    assert np.mean(err < 0.10) > 0.95, np.mean(err < 0.10)
    # The clocks the engine played agree over a plateau's settled second (a stride or more):
    # the warp speeds a clip up and down within a step, not on average.
    played = _motion_speed(ctl, rec)
    for i in range(clean.shape[0]):
        for j in range(len(LEVELS)):
            win = np.flatnonzero(settled[1:] & (t[1:] // PLATEAU == j))
            v = clean[i, win + 1].mean()
            if 0.4 <= v <= 5.6 and win.size:
                assert played[i, win].mean() == pytest.approx(v, rel=0.1), (i, j, v)
    # Standing when the agent stands; the gait or blend nearest the speed otherwise.
    names = np.array(ctl.state_names)
    assert np.all(rec["state"][settled[None, :] & (clean == 0.0)] == IDLE)
    assert set(names[rec["state"][settled[None, :] & (clean == 5.5)]]) == {"sprint"}
    assert set(names[rec["state"][settled[None, :] & (clean == 1.3)]]) <= {"walk", "slow_walk+walk", "walk+jog"}


def test_without_frames_it_keeps_its_own_books(library):
    n = 4  # the recorded crowd's size: its compiled step is reused
    ctl = LocomotionController(library, n, min_dwell=0.5)
    crowd = cs.Crowd(library, n)
    state = crowd.init()
    speeds = np.array([0.0, 1.3, 3.5, 0.0])
    starts = []
    for k in range(60):
        cmds, rate = ctl.update(speeds, DT)
        starts.append(np.asarray(cmds.start))
        state, frame = crowd.step(state, cmds, DT, rate)
    starts = np.array(starts)
    assert starts[0].sum(axis=1).tolist() == [0, 1, 2, 0] and not starts[1:].any()
    assert [ctl.state_names[s] for s in ctl.state] == ["stand", "walk", "run+sprint", "stand"]
    clip = np.asarray(frame.clip)
    assert library.index("walk") in clip[1]
    assert library.index("run") in clip[2] and library.index("sprint") in clip[2]
    u = ctl.state_speeds[0]
    np.testing.assert_allclose(rate[1:3], [1.0, 3.5 / u[ctl.state_names.index("run+sprint")]], rtol=1e-3)


def test_walk_only_and_explicit_idle():
    idle = cs.builtin_library()["idle"]
    walk = cs.builtin_library()["walk"]
    stand = cs.make_clip("stand", ["DS"], [1.0], cyclic=True)
    lib = cs.ClipLibrary([stand, walk, idle], neutral="stand")
    ctl = LocomotionController(lib, 2, run=None, min_dwell=0.0)
    assert not ctl.idle_is_neutral and ctl.gaits == ("walk",)
    cmds, _ = ctl.update(np.array([0.0, 6.0]), DT)
    start, clip = np.asarray(cmds.start), np.asarray(cmds.clip)
    # The idle clip is an action here: standing starts it; without a run, 6 m/s walks.
    assert clip[0][start[0]].tolist() == [lib.index("idle")]
    assert clip[1][start[1]].tolist() == [lib.index("walk")]
    assert ctl.state.tolist() == [IDLE, ctl.state_names.index("walk")]
    del idle


def test_legacy_three_states(library):
    ctl = LocomotionController(library, 1, gaits=("run", "walk"), blend=False, thresholds=(0.4, 2.0),
                               min_dwell=0.0)
    assert ctl.gaits == ("walk", "run") and ctl.state_names == ("stand", "walk", "run")
    got = []
    for v in (0.0, 0.5, 1.0, 2.2, 3.0, 1.0, 0.3):
        for _ in range(30):
            ctl.update(np.array([v]), DT)
        got.append(ctl.state_names[ctl.state[0]])
    assert got == ["stand", "walk", "walk", "run", "run", "walk", "stand"]


def test_reset_is_one_api(library):
    ctl = LocomotionController(library, 2, min_dwell=0.0)
    ctl.update(np.array([1.3, 1.3]), DT)
    walk = ctl.state_names.index("walk")
    assert ctl.state.tolist() == [walk, walk]
    cmds = ctl.reset(np.array([True, False]))
    assert np.asarray(cmds.reset).tolist() == [True, False] and not np.asarray(cmds.start).any()
    assert ctl.state.tolist() == [IDLE, walk] and (ctl.slot_clip[0] == -1).all()
    # The same through update: the reset agent starts again from its new track.
    cmds, _ = ctl.update(np.array([1.3, 1.3]), DT, reset=np.array([False, True]))
    assert np.asarray(cmds.reset).tolist() == [False, True]
    assert ctl.state.tolist() == [walk, walk]


def _drive(ctl, positions, dt, **kw):
    out = []
    for p in positions:
        ctl.update(None, dt, positions=p, **kw)
        out.append(ctl.heading.copy())
    return np.array(out)


def test_heading_faces_the_direction_of_travel(library):
    n, f = 3, 120
    t = np.arange(f)[:, None] * DT
    # Along +x (heading π/2), along -z (heading ±π), and along +z (0).
    vel = np.array([[1.2, 0.0], [0.0, -1.2], [0.0, 1.2]])
    pos = t[..., None] * vel[None]
    head = _drive(LocomotionController(library, n), pos, DT)
    np.testing.assert_allclose(np.sin(head[-1]), [1.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(np.cos(head[-1]), [0.0, -1.0, 1.0], atol=1e-6)


def test_heading_turn_rate_limit_and_hold(library):
    f = 200
    ctl = LocomotionController(library, 1, max_turn_rate=2.0, hold_speed=0.3)
    v = np.zeros((f, 2))
    v[:60] = (0.0, 1.3)          # +z
    v[60:120] = (0.0, -1.3)      # about turn
    # Then nearly still, the simulator's direction flipping every frame: held.
    v[120:] = np.where((np.arange(80) % 2 == 0)[:, None], (0.05, 0.0), (-0.05, 0.0))
    head = []
    for k in range(f):
        ctl.update(None, DT, velocities=v[k:k + 1])
        head.append(ctl.heading[0])
    head = np.unwrap(np.array(head))
    turn = np.abs(np.diff(head))
    assert turn.max() <= 2.0 * DT + 1e-9                     # the limit
    assert abs(abs(head[119] - head[0]) - math.pi) < 1e-6     # and it got round
    assert np.ptp(head[140:]) < 1e-9                          # held while slow


def test_turn_in_place_steps(library):
    ctl = LocomotionController(library, 1, min_dwell=0.0, step_turn=0.6, turn_in_place_rate=1.0)
    ctl.update(np.zeros(1), DT, headings=np.zeros(1))
    names = []
    for _ in range(60):
        ctl.update(np.zeros(1), DT, headings=np.array([math.pi / 2]))
        names.append(ctl.state_names[ctl.state[0]])
    # It steps with the slowest gait while more than 0.6 rad off, then stands.
    k = names.index("stand")
    assert set(names[:k]) == {"shuffle"} and set(names[k:]) == {"stand"}
    assert abs(ctl.heading[0] - math.pi / 2) < 1e-9
    assert (k - 2) * DT * 1.0 <= math.pi / 2 - 0.6 <= (k + 1) * DT * 1.0


@pytest.mark.parametrize("kw, match", [
    (dict(walk="crawl"), "walk: unknown clip name 'crawl'"),
    (dict(run="jump"), "run: clip 'jump' must be cyclic"),
    (dict(thresholds=(2.0, 1.0)), "thresholds"),
    (dict(thresholds=(0.5, 0.6), hysteresis=0.1), "thresholds"),
    (dict(hysteresis=-0.1), "hysteresis"),
    (dict(smoothing=float("nan")), "smoothing"),
    (dict(rate_range=(2.0, 1.0)), "rate_range"),
    (dict(scale=[1.0, 2.0, 3.0]), "scale"),
    (dict(scale=0.0), r"scale\[0\]"),
    (dict(locomotion_slots=(0,)), "locomotion_slots"),
    (dict(locomotion_slots=(0, 4)), "locomotion_slots"),
    (dict(entry="last"), "entry"),
    (dict(despike=1), "despike"),
    (dict(hysteresis=0.5), "hysteresis"),
    (dict(gaits=["walk", "jump"]), "clip 'jump' must be cyclic"),
    (dict(gaits=["walk", "walk"]), "twice"),
    (dict(gaits=[]), "gaits"),
    (dict(gaits="walk"), "gaits"),
    (dict(gaits=["walk", "idle"]), "does not move its root"),
    (dict(max_turn_rate=0.0), "max_turn_rate"),
    (dict(blend=1), "blend"),
])
def test_bad_arguments(library, kw, match):
    with pytest.raises((ValueError, TypeError), match=match):
        LocomotionController(library, 2, **kw)


def test_bad_updates(library):
    ctl = LocomotionController(library, 2)
    for speeds, match in (([1.0], "speeds"), ([1.0, -0.5], r"speeds\[1\]"), ([1.0, np.nan], "speeds"),
                          (["a", "b"], "speeds")):
        with pytest.raises((ValueError, TypeError), match=match):
            ctl.update(np.array(speeds), DT)
    with pytest.raises(ValueError, match="dt"):
        ctl.update(np.zeros(2), 0.0)
    for kw, match in ((dict(positions=np.zeros((3, 2))), "positions"),
                      (dict(velocities=np.full((2, 2), np.inf)), r"velocities\[0, 0\]"),
                      (dict(headings=np.zeros(3)), "headings"),
                      (dict(reset=np.zeros(2)), "reset")):
        with pytest.raises((ValueError, TypeError), match=match):
            ctl.update(np.zeros(2), DT, **kw)
    with pytest.raises(ValueError, match="give speeds, velocities or positions"):
        ctl.update(None, DT)
