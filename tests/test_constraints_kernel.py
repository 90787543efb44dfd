"""The compiled CPU constraint stage (``crowdsync/_engine/fast/constraints.cc``) against the JAX step.

Both run the per-character step of the support constraints on the same inputs: the JAX
``_step`` vmapped over the crowd (``compiled=False``, the reference) and the one custom
call (``compiled=True``). They are not bit-identical: XLA:CPU has its own exp / sqrt /
atan2 / sin / cos and may fuse or reorder a few sums, the C++ uses libm's and sums in the
source's order. So every output is held to a tolerance at its magnitude, **one step at a
time from the same state** (the JAX run's, fed to both each frame, so that rounding does
not compound):

* booleans and codes (``planted``, ``holding``, ``released``, ``support``) exact;
* metres (the pose, the state's lock places, heights, feet and offset, the report's
  target, miss, release gap and drop) to ``2e-5`` times the largest magnitude of the field
  (at least 1 m): float32 rounding of positions a few metres from the origin, through the
  turned foot and the leg IK;
* the lock weights (in [0, 1]) and stretch factors to ``1e-6``; the roll (a heel rise over
  ``heel_rise`` leg lengths, a few centimetres) to ``1e-5``; headings to ``1e-5`` rad
  (modulo 2π: a foot's yaw from a 15 cm vector).

Over many frames with the state carried (each side its own) the differences compound where
a leg is near straight (the IK's knee turns a last-bit change of the reach into a larger
one, as ``tests/test_constraints.py``'s ``BATCH`` notes for two XLA batchings): the
multi-frame runs are held to ``2e-4`` m and to the same booleans. A one-line slip in the
kernel (a sign, an index, a clamp) moves some field by far more.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import crowdsync as cs
from crowdsync._engine import fast as F
from crowdsync.pose import _constraints as C

from test_constraints import DT, synthetic, three_walkers, walk_run

TOL_M = 2e-5    # metres, times the field's largest magnitude (at least 1 m)
TOL_W = 1e-6    # lock weights, stretch factors
TOL_ROLL = 1e-5
TOL_YAW = 1e-5  # rad
MULTI_M = 2e-4  # metres, the state carried over many frames on each side

METRES_STATE = ("offset", "held", "heel_min", "low_min", "prev_feet", "drop")
METRES_REPORT = ("target", "miss", "release_gap", "offset", "drop")
EXACT_REPORT = ("planted", "holding", "released", "support")


@pytest.fixture(scope="module", autouse=True)
def _compiled_stage():
    """Skips where the compiled CPU path is not available; fails under CROWDSYNC_REQUIRE_FAST=1."""
    if not F.available():
        pytest.skip(f"the compiled CPU constraint stage is not available: {F.reason()}")


@functools.partial(jax.jit, static_argnames=("legs", "compiled"))
def one_step(state, p, support, legs, prm, dt, scale, compiled):
    """One step of the crowd (``[N, ...]``) for the given support: compiled or the JAX step."""
    f = C._step_compiled if compiled else C._crowd_step_jax
    return f(state, p, jnp.asarray(support, jnp.int8), legs, prm, dt, scale)


def _angle(a, b):
    d = np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)) % (2 * np.pi)
    return np.minimum(d, 2 * np.pi - d)


def _close(g, w, tol, what):
    g, w = np.asarray(g), np.asarray(w)
    assert g.shape == w.shape and g.dtype == w.dtype, (what, g.shape, w.shape, g.dtype, w.dtype)
    np.testing.assert_allclose(g.astype(np.float64), w.astype(np.float64), atol=tol, rtol=0, err_msg=what)


def _metres(w, tol):
    return tol * max(1.0, float(np.nanmax(np.abs(np.asarray(w, np.float64)), initial=0.0)))


def assert_same(got, want, what="", *, metres=TOL_M):
    """Every field of two ``(state, positions, report)`` triples (module docstring)."""
    (sg, og, rg), (sw, ow, rw) = got, want
    np.testing.assert_array_equal(np.asarray(sg.planted), np.asarray(sw.planted), err_msg=f"{what} state.planted")
    for name in METRES_STATE:
        w = getattr(sw, name)
        _close(getattr(sg, name), w, _metres(w, metres), f"{what} state.{name}")
    _close(sg.weight, sw.weight, TOL_W, f"{what} state.weight")
    _close(sg.roll, sw.roll, TOL_ROLL if metres == TOL_M else 1e3 * metres, f"{what} state.roll")
    assert np.asarray(sg.lock_yaw).dtype == np.float32
    yaw = _angle(sg.lock_yaw, sw.lock_yaw)
    assert yaw.max(initial=0.0) <= (TOL_YAW if metres == TOL_M else 1e2 * metres), f"{what} state.lock_yaw {yaw.max()}"
    _close(og, ow, _metres(ow, metres), f"{what} positions")
    for name in EXACT_REPORT:
        g, w = np.asarray(getattr(rg, name)), np.asarray(getattr(rw, name))
        assert g.dtype == w.dtype, (what, name, g.dtype, w.dtype)
        np.testing.assert_array_equal(g, w, err_msg=f"{what} report.{name}")
    for name in METRES_REPORT:
        w = getattr(rw, name)
        _close(getattr(rg, name), w, _metres(w, metres), f"{what} report.{name}")
    _close(rg.weight, rw.weight, TOL_W, f"{what} report.weight")
    _close(rg.stretch, rw.stretch, TOL_W, f"{what} report.stretch")
    _close(rg.roll, rw.roll, TOL_ROLL if metres == TOL_M else 1e3 * metres, f"{what} report.roll")


def _crowd(f=180):
    pos, sup, legs, scales = three_walkers(f)
    return jnp.asarray(pos), sup.astype(np.int8), legs, jnp.asarray(scales)


def step_by_step(pos, sup, legs, scales, prm, what, *, frames=None):
    """Both steps from the JAX run's state on every frame; returns what the report covered."""
    state = cs.pose.init_constraints(pos[0], legs)
    seen = dict(support=set(), released=0, landed=0, dropped=0, stretched=0, follow=0, waited=0)
    for k in range(pos.shape[0] if frames is None else frames):
        args = (state, pos[k], sup[k], legs, prm, jnp.float32(DT), scales)
        got = one_step(*args, compiled=True)
        want = one_step(*args, compiled=False)
        assert_same(got, want, f"{what}, frame {k}")
        rep = want[2]
        seen["support"] |= set(np.asarray(sup[k]).tolist())
        seen["released"] += int(np.asarray(rep.released).sum())
        seen["landed"] += int((np.asarray(rep.holding) & ~np.asarray(state.planted)).sum())
        seen["dropped"] += int((np.asarray(rep.drop) > 0).sum())
        seen["stretched"] += int((np.asarray(rep.stretch) > 1).sum())
        seen["waited"] += int((np.asarray(rep.holding) & (np.asarray(rep.weight) == 0)).sum())
        state = want[0]
    return seen


# --- real motion ----------------------------------------------------------------------------

PARAMS = {
    "defaults": cs.pose.ConstraintParams(),
    "root bound inf": cs.pose.ConstraintParams(root_tolerance=float("inf")),
    "hip_drop 0": cs.pose.ConstraintParams(hip_drop=0.0),
    "knee_soft 0": cs.pose.ConstraintParams(knee_soft=0.0),
    "follow_speed 0.5, slack 0.01": cs.pose.ConstraintParams(follow_speed=0.5, slack=0.01, root_tolerance=float("inf")),
    "max_stretch 0": cs.pose.ConstraintParams(max_stretch=0.0, knee_soft=0.0, hip_drop=0.0),
    "max_stretch 0.2, fast hips": cs.pose.ConstraintParams(max_stretch=0.2, hip_speed=5.0, hip_drop=0.3),
    "instant eases, held return": cs.pose.ConstraintParams(ease_in=0.0, ease_out=0.0, restore_speed_held=0.5,
                                                            restore_time=0.0),
    # The built-in walk lands its feet 3.1-3.5 cm up: a settle height of 3 % of the leg
    # (2.7 cm) makes its locks wait; a wide straight-knee share bends more knees forwards.
    "settle 0.03, knee_straight 0.5": cs.pose.ConstraintParams(settle_height=0.03, knee_straight=0.5),
    "settle 0, knee_straight 0": cs.pose.ConstraintParams(settle_height=0.0, knee_straight=0.0),
}


@pytest.mark.parametrize("case", list(PARAMS))
def test_real_motion_step_by_step(case):
    """Three walkers (walk -> run, their synchronized support) over 180 frames, one step
    at a time from the JAX state: every field."""
    pos, sup, legs, scales = _crowd()
    seen = step_by_step(pos, sup, legs, scales, PARAMS[case], case)
    assert seen["released"] > 0 and seen["landed"] > 0
    assert {int(cs.Phase.DS), int(cs.Phase.LS), int(cs.Phase.RS)} <= seen["support"]
    if PARAMS[case].hip_drop > 0:
        assert seen["dropped"] > 0
    if case.startswith("settle 0.03"):
        assert seen["waited"] > 0


def test_every_support_code_on_real_motion():
    """Random support codes (DS, RS, LS, FL and ERR, which plants nothing) on the real
    poses: every landing, lift and release the codes make up."""
    pos, _, legs, scales = _crowd(120)
    rng = np.random.default_rng(3)
    # Runs of a few frames of each code (a foot lands, holds, lifts), per character.
    sup = np.repeat(rng.integers(0, 5, (pos.shape[0] // 6 + 1, pos.shape[1])), 6, axis=0)[:pos.shape[0]]
    seen = step_by_step(pos, sup.astype(np.int8), legs, scales, cs.pose.ConstraintParams(follow_speed=0.3), "codes")
    assert seen["support"] == {0, 1, 2, 3, 4}
    assert seen["released"] > 0 and seen["landed"] > 0


@pytest.mark.parametrize("contacts", ["none", "flight", "union"])
def test_crowd_frame_with_contacts_step_by_step(contacts):
    """The crowd frame as the stage runs it (the support chosen in JAX, then the step):
    compiled and JAX from the same state, with the detected contacts joining as ``contacts`` says."""
    pos, sup, legs, scales = _crowd(90)
    prm = cs.pose.ConstraintParams()
    state = cs.pose.init_constraints(pos[0], legs)
    for k in range(pos.shape[0]):
        args = (state, pos[k], jnp.asarray(sup[k]), legs, prm, jnp.float32(DT), scales, contacts)
        got = C._crowd_step(*args, compiled=True)
        want = C._crowd_step(*args, compiled=False)
        assert_same(got, want, f"{contacts}, frame {k}")
        state = want[0]


@pytest.mark.parametrize("contacts", ["none", "flight"])
def test_multi_frame_runs_stay_close(contacts):
    """``constrain_crowd`` over 180 frames on each backend, each carrying its own state."""
    pos, sup, legs, scales = _crowd()
    got = cs.pose.constrain_crowd(pos, legs, dt=DT, scale=scales, support=sup, contacts=contacts, backend="cpu")
    want = cs.pose.constrain_crowd(pos, legs, dt=DT, scale=scales, support=sup, contacts=contacts, backend="xla")
    _close(got[0], want[0], MULTI_M, "positions")
    for name in C.ConstraintReport._fields:
        g, w = np.asarray(getattr(got[1], name)), np.asarray(getattr(want[1], name))
        if g.dtype == np.float32:
            _close(g, w, MULTI_M * max(1.0, float(np.abs(w).max())), f"report.{name}")
        else:
            np.testing.assert_array_equal(g, w, err_msg=f"report.{name}")
    # ... and so is one character's clip (a crowd of one on the kernel).
    one = cs.pose.constrain_clip(pos[:, 1], legs, dt=DT, scale=scales[1], support=sup[:, 1], contacts=contacts,
                                 backend="cpu")
    _close(one[0], want[0][:, 1], MULTI_M, "one character")


def test_online_equals_offline_bit_for_bit():
    """Per-frame calls and the offline scan take the same kernel: the same bits."""
    pos, sup, legs, scales = _crowd(40)
    out, rep = cs.pose.constrain_crowd(pos, legs, dt=DT, scale=scales, support=sup, contacts="flight")
    state = cs.pose.init_constraints(pos[0], legs)
    single = cs.pose.init_constraints(pos[0, 2], legs)
    one, _ = cs.pose.constrain_clip(pos[:, 2], legs, dt=DT, scale=scales[2], support=sup[:, 2], contacts="flight")
    for k in range(pos.shape[0]):
        state, o, r = cs.pose.apply_support_constraints(state, pos[k], sup[k], legs, dt=DT, scale=scales,
                                                        contacts="flight")
        np.testing.assert_array_equal(np.asarray(o), np.asarray(out)[k])
        for a, b in zip(r, rep):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b)[k])
        single, o1, _ = cs.pose.apply_support_constraints(single, pos[k, 2], sup[k, 2], legs, dt=DT,
                                                          scale=scales[2], contacts="flight")
        np.testing.assert_array_equal(np.asarray(o1), np.asarray(out)[k, 2])  # a crowd of one: the same bits
        np.testing.assert_array_equal(np.asarray(one)[k], np.asarray(out)[k, 2])


def test_a_crowd_split_over_threads():
    """4 096 characters (the call splits them over XLA's threads, in chunks): each the JAX step's."""
    pos, sup, legs, scales = _crowd(40)
    n = 4096
    rng = np.random.default_rng(8)
    pick = rng.integers(0, 3, n)
    shift = np.zeros((n, 1, 3), np.float32)
    shift[:, 0, [0, 2]] = rng.uniform(-20, 20, (n, 2))
    p = np.asarray(pos)[:, pick] + shift
    s = sup[:, pick]
    sc = jnp.asarray(np.asarray(scales)[pick] * rng.uniform(0.9, 1.1, n).astype(np.float32))
    state = cs.pose.init_constraints(p[0], legs)
    prm = cs.pose.ConstraintParams()
    for k in range(p.shape[0]):
        args = (state, jnp.asarray(p[k]), s[k], legs, prm, jnp.float32(DT), sc)
        got, want = one_step(*args, compiled=True), one_step(*args, compiled=False)
        assert_same(got, want, f"4096, frame {k}")
        state = want[0]


# --- random and edge-case inputs -------------------------------------------------------------

N = 8


def random_inputs(rng, legs, base):
    """Random states over the walkers' poses: locks anywhere near the feet, every weight,
    roll and flag, a lowered pelvis, last frame's feet moved; random supports (every code) and scales."""
    f = base.shape[0]
    p = base[rng.integers(0, f, N), rng.integers(0, base.shape[1], N)].copy()
    p += rng.normal(size=(N, 1, 3)).astype(np.float32) * np.float32(2.0)
    st0 = jax.tree_util.tree_map(np.asarray, cs.pose.init_constraints(p, legs))
    feet = np.asarray(st0.prev_feet)

    def pick(*vals, size):
        v = rng.uniform(0, 1, size).astype(np.float32)
        for x, q in vals:
            v = np.where(rng.uniform(size=size) < q, np.float32(x), v)
        return v

    off = np.zeros((N, 3), np.float32)
    off[:, [0, 2]] = rng.normal(size=(N, 2)) * 0.04
    held = feet[..., [0, 2]] + rng.normal(size=(N, 2, 2, 2)).astype(np.float32) * np.float32(0.05)
    state = C.ConstraintState(
        offset=off, weight=pick((0.0, 0.2), (1.0, 0.3), size=(N, 2)), planted=rng.uniform(size=(N, 2)) < 0.6,
        held=held.astype(np.float32), lock_yaw=rng.uniform(-np.pi, np.pi, (N, 2)).astype(np.float32),
        roll=pick((0.0, 0.3), (1.0, 0.2), size=(N, 2)),
        heel_min=(feet[:, :, 0, 1] - rng.uniform(-0.01, 0.05, (N, 2))).astype(np.float32),
        low_min=(feet[..., 1].min(-1) - rng.uniform(-0.01, 0.05, (N, 2))).astype(np.float32),
        prev_feet=(feet + rng.normal(size=feet.shape) * 0.01).astype(np.float32),
        drop=np.where(rng.uniform(size=N) < 0.4, 0.0, rng.uniform(0, 0.09, N)).astype(np.float32))
    sup = rng.integers(0, 5, N).astype(np.int8)
    scale = rng.uniform(0.6, 1.2, N).astype(np.float32)
    return jax.tree_util.tree_map(jnp.asarray, state), jnp.asarray(p), sup, jnp.asarray(scale)


RANDOM_PARAMS = st.builds(
    cs.pose.ConstraintParams,
    ease_in=st.sampled_from([0.0, 0.03, 0.1]), ease_out=st.sampled_from([0.0, 0.2]),
    max_stretch=st.sampled_from([0.0, 0.03, 0.2]), heel_rise=st.sampled_from([0.0, 0.03]),
    lift_height=st.sampled_from([0.0, 0.03, 0.3]), restore_time=st.sampled_from([0.0, 0.4]),
    restore_speed_held=st.sampled_from([0.0, 0.05, 1.0]), root_tolerance=st.sampled_from([0.05, float("inf")]),
    slack=st.sampled_from([0.0, 0.05]), follow_speed=st.sampled_from([0.0, 0.5]),
    hip_drop=st.sampled_from([0.0, 0.1, 0.3]), hip_speed=st.sampled_from([0.5, 50.0]),
    knee_soft=st.sampled_from([0.0, 0.02, 0.1]), knee_straight=st.sampled_from([0.0, 0.15, 0.5]),
    settle_height=st.sampled_from([0.0, 0.02, 0.05]))


@settings(deadline=None)  # the examples and their count: tests/conftest.py's profile (ci: derandomized)
@given(seed=st.integers(0, 2**32 - 1), prm=RANDOM_PARAMS)
def test_random_states_and_params(seed, prm):
    """Random states, supports, scales and parameters on real poses: one step, every field."""
    base, _, legs, _ = three_walkers(180)
    rng = np.random.default_rng(seed)
    state, p, sup, sc = random_inputs(rng, legs, base)
    dt = jnp.float32(rng.choice([DT, 1.0 / 24.0, 0.1]))
    args = (state, p, sup, legs, prm, dt, sc)
    assert_same(one_step(*args, compiled=True), one_step(*args, compiled=False), f"seed {seed}")


def _straight_legs():
    """The synthetic character (9 joints) with both legs straight down and the knees on the
    hip-ankle line: no pole from the pose (the hint bends the knee), the left foot's toe
    right under the ankle too (no hint either: any perpendicular)."""
    pos, _, legs = synthetic()
    p = pos[0].copy()
    for hip, knee, ankle, toe in ((1, 2, 3, 4), (5, 6, 7, 8)):
        p[knee] = 0.5 * (p[hip] + p[ankle])
    p[4] = p[3] - np.array([0.0, 0.06, 0.0], np.float32)
    return p, legs


def test_edge_cases():
    """Hand-made frames: straight legs (no pole; no hint), targets out of reach (stretch,
    then the clamp and a drag), a target on the hip, zero-length feet, locks half a turn
    off the foot's heading, the pelvis lowered at its limit, every support code."""
    p, legs = _straight_legs()
    n = 10
    crowd = np.repeat(p[None], n, 0)
    crowd[:, :, 0] += np.arange(n, dtype=np.float32)[:, None]
    st0 = jax.tree_util.tree_map(np.asarray, cs.pose.init_constraints(crowd, legs))
    held = np.array(st0.held)
    held[1, 0] += 0.3                     # a lock 30 cm off: the stretch, the clamp, a drag
    held[2, 1] += 3.0                     # far out of reach
    held[3] = held[3].mean(axis=1, keepdims=True)  # the ankle's and toe's locks at one place
    yaw = np.array(st0.lock_yaw)
    yaw[4] = yaw[4] + np.pi               # half a turn (the wrap)
    yaw[5] = yaw[5] - np.pi + 1e-3
    crowd[6, 3] = crowd[6, 1]             # the left ankle on its hip (a target on the hip)
    crowd[7, 4] = crowd[7, 3]             # a foot of no length (the toe on the ankle)
    drop = np.zeros(n, np.float32)
    drop[8] = 0.09                        # at the limit (hip_drop 0.1, scale 0.9)
    state = st0._replace(held=held, lock_yaw=yaw.astype(np.float32), drop=drop,
                         weight=np.tile(np.float32([[1.0, 0.5]]), (n, 1)), planted=np.ones((n, 2), bool),
                         roll=np.tile(np.float32([[0.0, 1.0]]), (n, 1)))
    state = jax.tree_util.tree_map(jnp.asarray, state)
    sc = jnp.full((n,), 0.9, jnp.float32)
    stretched = missed = 0
    for code in range(5):
        for prm in (cs.pose.ConstraintParams(), cs.pose.ConstraintParams(follow_speed=1.0, slack=0.0, knee_soft=0.0),
                    cs.pose.ConstraintParams(max_stretch=0.0, hip_drop=0.0)):
            args = (state, jnp.asarray(crowd), np.full(n, code, np.int8), legs, prm, jnp.float32(DT), sc)
            got, want = one_step(*args, compiled=True), one_step(*args, compiled=False)
            assert_same(got, want, f"support {code}, {prm}")
            stretched += int((np.asarray(want[2].stretch) > 1).sum())
            missed += int((np.asarray(want[2].miss) > 0.01).sum())
    assert stretched > 0 and missed > 0  # the reach was stretched and clamped somewhere


@pytest.mark.parametrize("turn_deg", [150.0, 90.0, -60.0])
def test_a_straight_leg_under_a_turned_lock(turn_deg):
    """A straight, vertical blended leg (no pole: the knee bends towards the foot as the lock
    placed it) under a lock turned by ``turn_deg`` and lowered hips (the leg must bend), at
    full weight and easing in (the placed foot half turned)."""
    pos, _, legs, scale = walk_run()
    p = np.array(pos[30], np.float64)
    h, k, a = legs.hip[0], legs.knee[0], legs.ankle[0]
    l1, l2 = np.linalg.norm(p[k] - p[h]), np.linalg.norm(p[a] - p[k])
    p[list(legs.foot[0])] += p[h] - np.array([0.0, l1 + l2, 0.0]) - p[a]   # the foot under the hip
    p[k] = p[h] - np.array([0.0, l1, 0.0])                                  # the leg straight
    st0 = C.init_constraints(jnp.asarray(p, jnp.float32), legs)
    ankle, rel = p[a], p[legs.toe[0]] - p[a]
    c, s = np.cos(np.radians(turn_deg)), np.sin(np.radians(turn_deg))
    toe = ankle + np.array([rel[0] * c + rel[2] * s, rel[1], rel[2] * c - rel[0] * s])
    held = np.array(st0.held)
    held[0] = np.stack([ankle[[0, 2]], toe[[0, 2]]])
    yaw = np.array(st0.lock_yaw)
    yaw[0] = np.arctan2(toe[0] - ankle[0], toe[2] - ankle[2])
    for weight in (1.0, 0.3):
        for prm in (cs.pose.ConstraintParams(knee_soft=0.0, hip_speed=0.0), cs.pose.ConstraintParams()):
            st = st0._replace(planted=jnp.asarray([True, False]), weight=jnp.asarray([weight, 0.0], jnp.float32),
                              held=jnp.asarray(held, jnp.float32), lock_yaw=jnp.asarray(yaw, jnp.float32),
                              drop=jnp.float32(0.04))
            crowd = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), st)
            args = (crowd, jnp.asarray(np.stack([p, p]), jnp.float32), np.full(2, int(cs.Phase.LS), np.int8), legs,
                    prm, jnp.float32(DT), jnp.full((2,), scale, jnp.float32))
            got, want = one_step(*args, compiled=True), one_step(*args, compiled=False)
            assert_same(got, want, f"turn {turn_deg}, weight {weight}, {prm}")
            assert cs.pose.knee_angles(np.asarray(want[1][0], np.float64), legs)[0] < 175.0  # the leg bends


# --- the choice of the stage, its layout, its gradient ----------------------------------------

def test_auto_chooses_the_compiled_stage_on_the_cpu(monkeypatch):
    pos, sup, legs, scales = _crowd(4)
    state = cs.pose.init_constraints(pos[0], legs)

    def text(fn, **kw):
        return str(jax.make_jaxpr(lambda s: fn(s, **kw))(state))

    crowd = functools.partial(lambda s, **kw: cs.pose.apply_support_constraints(
        s, pos[1], sup[1], legs, dt=DT, scale=scales, **kw))
    assert F.CONSTRAINTS_TARGET in text(crowd)
    assert F.CONSTRAINTS_TARGET in text(crowd, backend="cpu")
    assert F.CONSTRAINTS_TARGET in text(crowd, contacts="union")
    assert F.CONSTRAINTS_TARGET not in text(crowd, backend="xla")
    one = cs.pose.init_constraints(pos[0, 0], legs)
    assert F.CONSTRAINTS_TARGET in str(jax.make_jaxpr(lambda s: cs.pose.apply_support_constraints(
        s, pos[1, 0], sup[1, 0], legs, dt=DT, scale=0.9))(one))
    monkeypatch.setenv("CROWDSYNC_FAST", "0")
    assert F.CONSTRAINTS_TARGET not in text(crowd)


def test_backend_errors_name_the_value():
    pos, sup, legs, scales = _crowd(4)
    state = cs.pose.init_constraints(pos[0], legs)
    with pytest.raises(ValueError, match="backend: 'gpu' is not one of"):
        cs.pose.apply_support_constraints(state, pos[1], sup[1], legs, dt=DT, scale=scales, backend="gpu")
    short = dataclasses.replace(legs, foot=((legs.ankle[0],), (legs.ankle[1],)))
    assert "at least 2" in F.constraints_supports(short, 18)
    with pytest.raises(ValueError, match="backend: 'cpu' cannot constrain these legs: feet of 1 / 1 joints"):
        cs.pose.constrain_crowd(pos, short, dt=DT, scale=scales, support=sup, backend="cpu")
    assert "joint 8 outside the skeleton's 8 joints" in F.constraints_supports(legs, 8)
    assert F.constraints_supports(legs, 18) is None
    assert "at most" in F.constraints_supports(dataclasses.replace(legs, foot=((3,) * 300, (7,) * 300)), 18)


def test_layout_is_the_python_side_s():
    """One list of fields: the C++ layout is ConstraintState's, ConstraintParams' and the call's."""
    assert F.CONSTRAINTS_STATE == C.ConstraintState._fields
    assert F.CONSTRAINTS_PARAMS == tuple(f.name for f in dataclasses.fields(C.ConstraintParams))
    lay = F._load().constraints_layout
    assert tuple(n for n, _ in lay["state"]) == F.CONSTRAINTS_STATE
    assert dict(lay["state"])["planted"] == np.bool_ and dict(lay["inputs"])["support"] == np.int8
    with pytest.raises(F.BuildError, match="cs_constraints_layout: params"):
        F._parse_constraints(F._load().dll.cs_constraints_layout().decode().replace("floor,", ""))


def test_gradients_are_the_jax_step_s():
    """The compiled stage differentiates through the JAX step's JVP: the same gradient (to the
    rounding of the outputs the loss reads), from a state 30 frames in (locks held, the root
    moved) and from the first frame's (where the JAX step's own gradient has NaNs, from norms
    of zero vectors: the same ones)."""
    pos, sup, legs, scales = _crowd(40)
    prm = cs.pose.ConstraintParams()
    first = state = cs.pose.init_constraints(pos[0], legs)
    for k in range(30):
        state = one_step(state, pos[k], sup[k], legs, prm, jnp.float32(DT), scales, compiled=False)[0]
    for k, st0 in ((30, state), (5, first)):
        def loss(p, scale, compiled):
            new, out, rep = one_step(st0, p, sup[k], legs, prm, jnp.float32(DT), scale, compiled=compiled)
            return jnp.sum(out ** 2) + jnp.sum(new.offset) + jnp.sum(rep.miss)

        ga = jax.grad(loss, argnums=(0, 1))(pos[k], scales, True)
        gb = jax.grad(loss, argnums=(0, 1))(pos[k], scales, False)
        assert np.nanmax(np.abs(np.asarray(gb[0]))) > 0
        for a, b in zip(ga, gb):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-5, err_msg=f"frame {k}")
