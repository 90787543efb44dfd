"""LocomotionController: jittery speeds in, few starts, bounded rates, matched root speed."""

import numpy as np
import pytest

import crowdsync as cs
from crowdsync._controller import IDLE, RUN, WALK, LocomotionController, clip_root_speed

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
    rec = {k: np.zeros((n, f, ctl.slots)) for k in ("weight", "clip", "start")}
    rec["rate"] = np.zeros((n, f))
    rec["rate_out"] = np.zeros((n, f))
    rec["state"] = np.zeros((n, f), int)
    for k in range(f):
        cmds, rate = ctl.update(noisy[:, k], DT, frame)
        state, frame = crowd.step(state, cmds, DT, rate)
        rec["start"][:, k] = np.asarray(cmds.start)
        rec["rate_out"][:, k] = rate
        rec["weight"][:, k] = np.asarray(frame.weight)
        rec["clip"][:, k] = np.asarray(frame.clip)
        rec["rate"][:, k] = np.asarray(frame.rate)
        rec["state"][:, k] = ctl.state
    return ctl, clean, rec


def test_root_speeds_are_measured_from_the_poses(library):
    ctl = LocomotionController(library, 3, scale=[0.86, 0.43, 1.72])
    walk = library["walk"]
    v = np.linalg.norm(np.asarray(walk.poses.root_velocity).mean(0)) * np.array([0.86, 0.43, 1.72])
    np.testing.assert_allclose(ctl.root_speeds["walk"], v, rtol=1e-6)
    np.testing.assert_allclose(ctl.root_speeds["walk"][0], 1.3, rtol=1e-3)   # the built-in walk
    np.testing.assert_allclose(ctl.root_speeds["run"][0], 3.0, rtol=1e-3)
    # Default thresholds scale with the character: 0.3 v_walk and sqrt(v_walk v_run).
    np.testing.assert_allclose(ctl.thresholds[0], 0.3 * ctl.root_speeds["walk"])
    np.testing.assert_allclose(ctl.thresholds[1], np.sqrt(ctl.root_speeds["walk"] * ctl.root_speeds["run"]))


def test_at_most_one_start_per_second(recorded):
    ctl, clean, rec = recorded
    t = np.arange(clean.shape[1]) * DT
    for i in range(clean.shape[0]):
        starts = t[rec["start"][i].any(axis=1)]
        assert rec["start"][i].sum() == starts.size            # one start per frame at most
        assert starts.size >= 5                                 # it does follow the profile
        assert np.diff(starts).min() >= 1.0 - 1e-9
    assert np.array_equal(ctl.starts, rec["start"].sum(axis=(1, 2)))


def test_rate_stays_in_range(recorded):
    _, _, rec = recorded
    for r in (rec["rate"], rec["rate_out"]):
        assert r.min() >= 0.5 - 1e-6 and r.max() <= 2.0 + 1e-6
    assert rec["rate"].min() < 0.6 and rec["rate"].max() > 1.9       # both ends are used
    np.testing.assert_allclose(rec["rate"], rec["rate_out"], rtol=1e-6)


def test_root_speed_matches_where_reachable(recorded, library):
    ctl, clean, rec = recorded
    speeds = np.array([clip_root_speed(c) for c in library.clips] + [0.0] * (library.capacity - len(library)))
    clip = rec["clip"].astype(int)
    w = np.where(clip >= 0, rec["weight"], 0.0)
    root = rec["rate"] * (w * speeds[np.clip(clip, 0, None)]).sum(-1) * ctl.scale[:, None]
    t = np.arange(clean.shape[1]) * DT
    settled = (t % PLATEAU >= SETTLE) & (t % PLATEAU < PLATEAU - RAMP)
    v_walk, v_run = ctl.root_speeds["walk"][0], ctl.root_speeds["run"][0]
    reach = (clean >= 0.5 * v_walk) & (clean <= 2.0 * v_run)
    ok = settled[None, :] & reach
    assert ok.sum() > 500
    err = np.abs(root[ok] - clean[ok]) / clean[ok]
    assert err.max() < 0.10, err.max()
    # Standing when the agent stands; running when only running reaches the speed.
    assert np.all(rec["state"][settled[None, :] & (clean == 0.0)] == IDLE)
    assert np.all(rec["state"][settled[None, :] & (clean > 2.0 * v_walk)] == RUN)
    assert np.all(rec["state"][settled[None, :] & (clean > 0.5) & (clean < 1.5)] == WALK)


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
    assert starts[0].sum() == 2 and not starts[1:].any()         # walk and run start at once
    assert list(ctl.state) == [IDLE, WALK, RUN, IDLE]
    clip = np.asarray(frame.clip)
    assert library.index("walk") in clip[1] and library.index("run") in clip[2]
    np.testing.assert_allclose(rate[1:3], [1.0, 3.5 / 3.0], rtol=1e-3)


def test_walk_only_and_explicit_idle():
    idle = cs.builtin_library()["idle"]
    walk = cs.builtin_library()["walk"]
    stand = cs.make_clip("stand", ["DS"], [1.0], cyclic=True)
    lib = cs.ClipLibrary([stand, walk, idle], neutral="stand")
    ctl = LocomotionController(lib, 2, run=None, min_dwell=0.0)
    assert not ctl.idle_is_neutral
    cmds, _ = ctl.update(np.array([0.0, 6.0]), DT)
    start, clip = np.asarray(cmds.start), np.asarray(cmds.clip)
    # The idle clip is an action here: standing starts it; without a run, 6 m/s walks.
    assert clip[0][start[0]].tolist() == [lib.index("idle")]
    assert clip[1][start[1]].tolist() == [lib.index("walk")]
    assert ctl.state.tolist() == [IDLE, WALK]
    del idle


def test_reset_returns_agents_to_standing(library):
    ctl = LocomotionController(library, 2, min_dwell=0.0)
    ctl.update(np.array([1.3, 1.3]), DT)
    assert ctl.state.tolist() == [WALK, WALK]
    ctl.reset(np.array([True, False]))
    assert ctl.state.tolist() == [IDLE, WALK] and ctl.slot[0] == -1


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
