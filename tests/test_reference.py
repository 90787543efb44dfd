"""Tests of the plain-Python reference (tests/reference.py): the paper's figures, hand-made
cases, and properties over random clips and schedules (SPEC §3–§5)."""

from __future__ import annotations

import math
import pathlib
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))

from reference import (  # noqa: E402
    DS,
    ERR,
    FL,
    LEAVING,
    LS,
    RS,
    RefCharacter,
    _ClipInfo,
    combine2,
    combine_many,
    effect_frame,
    hermite_segment,
    layered_weights,
    ref_synchronize,
)

from crowdsync._engine.clips import make_clip  # noqa: E402

TOL = 1e-9


def start(t, slot, clip, priority=1.0, fade_in=0.0, fade_out=0.0, entry="first"):
    return dict(t=t, kind="start", slot=slot, clip=clip, priority=priority, fade_in=fade_in,
                fade_out=fade_out, entry=entry)


def stop(t, slot, fade_out=None):
    return dict(t=t, kind="stop", slot=slot, fade_out=fade_out)


# --------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------


def test_layered_weights():
    w, rem = layered_weights([2.0, 1.0, 1.0], [0.5, 0.5, 1.0])
    assert w[0] == pytest.approx(0.5)
    # level 1 takes rem * min(1, 1.5) = 0.5, shared 1:2
    assert w[1] == pytest.approx(0.5 / 3) and w[2] == pytest.approx(1.0 / 3)
    assert rem == pytest.approx(0.0)
    w, rem = layered_weights([0.0, 0.0], [0.25, 0.25])
    assert w == pytest.approx([0.25, 0.25]) and rem == pytest.approx(0.5)
    w, rem = layered_weights([], [])
    assert w == [] and rem == 1.0


def test_hermite_exact_monotone_c1():
    knots = [(0.0, 0.0), (0.3, 0.1), (0.5, 0.6), (0.9, 0.62), (1.2, 1.0)]

    def ev(x, k, tension=0.0):
        prev = knots[k - 1] if k > 0 else None
        nxt = knots[k + 2] if k + 2 < len(knots) else None
        (t0, a), (t1, b) = knots[k], knots[k + 1]
        return hermite_segment(x, t0, a, t1, b, prev, nxt, tension)

    for tension in (0.0, 0.5):
        last = -1.0
        for k in range(len(knots) - 1):
            t0, t1 = knots[k][0], knots[k + 1][0]
            assert ev(t0, k, tension) == pytest.approx(knots[k][1], abs=1e-15)
            assert ev(t1, k, tension) == pytest.approx(knots[k + 1][1], abs=1e-15)
            for x in np.linspace(t0, t1, 50):
                y = ev(x, k, tension)
                assert y >= last - 1e-12
                last = y
        # C1 at interior knots: one-sided derivatives agree.
        h = 1e-7
        for k in range(1, len(knots) - 1):
            t = knots[k][0]
            left = (ev(t, k - 1, tension) - ev(t - h, k - 1, tension)) / h
            right = (ev(t + h, k, tension) - ev(t, k, tension)) / h
            assert left == pytest.approx(right, rel=1e-4, abs=1e-5)
    # One-sided secant where a neighbour is missing: a lone segment is linear.
    assert hermite_segment(0.25, 0.0, 0.0, 1.0, 2.0) == pytest.approx(0.5)


def test_effect_frame():
    assert effect_frame(0.0, 30) == 0
    assert effect_frame(1.0, 30) == 30
    assert effect_frame(1.0 + 1e-9, 30) == 30
    assert effect_frame(1.01, 30) == 31
    assert effect_frame(0.1, 10) == 1  # 0.1 * 10 = 1.0000000000000002 in float64


def test_bad_input():
    walk = make_clip("walk", ["DS", "RS", "DS", "LS"], [0.1] * 4, cyclic=True)
    jump = make_clip("jump", ["DS", "FL", "DS"], [0.1] * 3, cyclic=False)
    with pytest.raises(ValueError, match="window"):
        RefCharacter([walk], window=1)
    with pytest.raises(ValueError, match="tension"):
        RefCharacter([walk], tension=1.0)
    with pytest.raises(ValueError, match="max_start_delay"):
        RefCharacter([walk], max_start_delay=-1)
    ch = RefCharacter([walk, jump])
    with pytest.raises(ValueError, match="slot"):
        ch.step([dict(kind="start", slot=4, clip=0)], 0.1)
    with pytest.raises(ValueError, match="clip"):
        ch.step([dict(kind="start", slot=0, clip=2)], 0.1)
    with pytest.raises(ValueError, match="best"):
        ch.step([dict(kind="start", slot=0, clip=1, entry="best")], 0.1)
    with pytest.raises(ValueError, match="fade_in"):
        ch.step([dict(kind="start", slot=0, clip=0, fade_in=-1.0)], 0.1)
    with pytest.raises(ValueError, match="priority"):
        ch.step([dict(kind="start", slot=0, clip=0, priority=math.nan)], 0.1)
    with pytest.raises(ValueError, match="dt"):
        ch.step([], 0.0)
    with pytest.raises(ValueError, match="rate"):
        ch.step([], 0.1, rate=-1.0)


# --------------------------------------------------------------------------------------
# The paper's figures
# --------------------------------------------------------------------------------------

WALK = make_clip("A", ["DS", "RS", "DS", "LS"], [0.1] * 4, cyclic=True)


def _figure_run(b_phases, prio_a, prio_b):
    """A (cyclic DS RS DS LS) from t = 0; B (non-cyclic) requested mid-step 1 joins at the
    boundary of step 2, so that steps 4 -> 5 are A: DS -> RS against B: x -> LS."""
    b = make_clip("B", b_phases, [0.1] * len(b_phases), cyclic=False)
    tl = ref_synchronize([WALK, b], [start(0.0, 0, 0, prio_a), start(0.15, 1, 1, prio_b)],
                         duration=0.8, fps=100, window=2, check=True)
    assert tl.commands[1]["join_step"] == 2 and tl.commands[1]["delay_steps"] == 0
    return tl, tl.steps[4], tl.steps[5]


def test_figure_8_extending_the_lower_priority_double_support():
    # S1(k+1) = DS, S1(k+2) = RS (A, lower priority); S2(k+1) = FL, S2(k+2) = LS (B).
    tl, s4, s5 = _figure_run(["DS", "LS", "FL", "LS", "DS"], 1.0, 2.0)
    assert (s4["phase"][0], s4["phase"][1]) == (DS, FL)
    assert combine2(RS, LS) == ERR  # advancing both would give ERR at k+2
    assert s5["rule"] == 2
    # A's DS (element 4) is enlarged into step 5; B advances to its LS.
    assert s5["element"][:2] == [4, 3]
    assert s5["held"][:2] == [True, False]
    assert s5["phase"][:2] == [DS, LS] and s5["support"] == LS
    # The enlarged element is shared out over its two steps.
    assert s4["d"][0] + s5["d"][0] == pytest.approx(0.1, abs=TOL)
    assert s4["d"][0] == pytest.approx(0.05, abs=TOL)
    # ... and A advances again afterwards.
    assert tl.steps[6]["element"][0] == 5 and tl.steps[6]["adv"][0]


@pytest.mark.parametrize("prio_a, prio_b, kept, held_slot", [
    (1.0, 2.0, LS, 0),  # B wins: its left foot is kept, A's right-foot element waits
    (2.0, 1.0, RS, 1),  # A wins: its right foot is kept, B waits
])
def test_figure_9_priorities_decide_the_foot(prio_a, prio_b, kept, held_slot):
    tl, s4, s5 = _figure_run(["DS", "LS", "DS", "LS", "DS"], prio_a, prio_b)
    assert (s4["phase"][0], s4["phase"][1]) == (DS, DS)
    assert s5["rule"] == 2
    assert s5["support"] == kept
    assert s5["held"][held_slot] and not s5["held"][1 - held_slot]
    assert s5["phase"][held_slot] == DS
    assert s5["phase"][1 - held_slot] == kept


# --------------------------------------------------------------------------------------
# Hand-made cases
# --------------------------------------------------------------------------------------


def test_walk_from_standing_plays_at_its_own_pace():
    walk = make_clip("walk", ["DS", "RS", "DS", "LS"], [0.12, 0.38, 0.11, 0.39], cyclic=True)
    tl = ref_synchronize([walk], [start(0.0, 0, 0, fade_in=0.3)], duration=3.0, fps=60,
                         check=True)
    for s in tl.steps[:-1]:
        assert s["D"] == pytest.approx(walk.durations[s["element"][0] % 4], abs=TOL)
        assert s["knot"][0] == pytest.approx(walk.element_start(s["element"][0]), abs=TOL)
    # The warp is the identity (motion time = real time modulo the cycle).
    for f in tl.frames:
        assert f["tau"][0] == pytest.approx(f["time"] % 1.0, abs=1e-9)


def test_noncyclic_waits_cyclic_joins_mid_step():
    walk = make_clip("walk", ["DS", "RS", "DS", "LS"], [0.25] * 4, cyclic=True)
    jump = make_clip("jump", ["DS", "FL", "DS"], [0.2, 0.2, 0.2], cyclic=False)
    run = make_clip("run", ["FL", "RS", "FL", "LS"], [0.1, 0.15, 0.1, 0.15], cyclic=True)
    tl = ref_synchronize([walk, jump, run],
                         [start(0.0, 0, 0), start(0.3, 1, 1, 2.0), start(1.1, 2, 2, 0.5)],
                         duration=2.0, fps=100, window=3, check=True)
    c_jump, c_run = tl.commands[1], tl.commands[2]
    # The jump waits for the boundary at 0.5 (first try there, it joins).
    assert c_jump["join_time"] == pytest.approx(0.5) and c_jump["delay_steps"] == 0
    assert c_jump["join_progress"] == 0.0
    # The run is cyclic and joins at once, mid-step, at the step's relative progress.
    assert c_run["join_time"] == pytest.approx(1.1)
    s = tl.steps[c_run["join_step"]]
    assert c_run["join_progress"] == pytest.approx((1.1 - s["T"]) / s["D"], abs=1e-9)
    assert s["joined_mid"][2]
    assert s["knot"][2] == pytest.approx(
        run.element_start(c_run["join_element"]) + c_run["join_progress"]
        * run.durations[c_run["join_element"] % 4], abs=1e-9)
    assert s["v"][2] == 0.0 and tl.steps[s["index"] + 1]["v"][2] == 0.0


def test_idle_cut_and_max_start_delay_and_drops():
    walk = make_clip("walk", ["DS", "RS", "DS", "LS"], [0.1] * 4, cyclic=True)
    right = make_clip("right", ["RS"], [0.3], cyclic=True)
    left = make_clip("left", ["LS"], [0.3], cyclic=True)
    sched = [
        start(0.33, 0, 1),  # idle: cuts the idle step at 0.33 and joins there
        start(0.40, 1, 2),  # never compatible with "right": dropped
        start(0.40, 0, 0),  # slot busy
        start(0.50, 2, 0),  # walk: pending (its LS is in every window of 4 steps)...
        stop(0.55, 2),  # ... cancelled
        stop(0.60, 3),  # free slot: ignored
    ]
    tl = ref_synchronize([walk, right, left], sched, duration=1.5, fps=100, window=3,
                         max_start_delay=2, check=True)
    s0 = tl.steps[0]
    assert s0["D"] == pytest.approx(0.25) and not s0["cut"]
    cut = tl.steps[1]
    assert cut["cut"] and cut["D"] == pytest.approx(0.33 - 0.25, abs=1e-9)
    c = tl.commands
    assert c[0]["join_time"] == pytest.approx(0.33) and c[0]["join_step"] == 2
    assert c[1]["dropped"] and c[1]["reason"] == "max_start_delay" and c[1]["delay_steps"] == 3
    assert c[2]["dropped"] and c[2]["reason"] == "slot busy"
    assert c[3]["dropped"] and c[3]["reason"] == "stopped while pending"
    assert [s["outcome"] for s in tl.stops] == ["cancelled", "ignored"]
    assert any(f["dropped"] for f in tl.frames) and any(f["stop_ignored"] for f in tl.frames)
    # With max_start_delay=0 only the first try is made.
    tl0 = ref_synchronize([walk, right, left], sched[:2], duration=1.0, fps=100, window=3,
                          max_start_delay=0)
    assert tl0.commands[1]["dropped"] and tl0.commands[1]["delay_steps"] == 1
    assert tl0.commands[1]["drop_time"] == pytest.approx(0.40)


def test_reset_drops_everything_and_starts_idle():
    walk = make_clip("walk", ["DS", "RS", "DS", "LS"], [0.1] * 4, cyclic=True)
    right = make_clip("right", ["RS"], [0.3], cyclic=True)
    sched = [start(0.0, 0, 1), start(0.05, 1, 0), dict(t=0.5, kind="reset"),
             start(0.5, 2, 0)]
    tl = ref_synchronize([walk, right], sched, duration=1.0, fps=100, check=True)
    assert tl.commands[1]["reason"] == "reset"
    assert tl.commands[0]["removed_by_reset"] == pytest.approx(0.5)
    r = [s for s in tl.steps if s["reset"]]
    assert len(r) == 1
    after = tl.steps[r[0]["index"] + 1]
    assert after["T"] == pytest.approx(0.5)
    # The start in the reset frame joins the fresh idle step at f = 0 with its own pace.
    assert tl.commands[2]["join_step"] == after["index"]
    assert after["D"] == pytest.approx(0.1) and after["voted"]
    assert not after["present"][0] and not after["present"][1]


def test_blocked_leaver_holds_rs_and_ls_apart_then_leaves():
    air = make_clip("air", ["FL"], [0.2], cyclic=True)
    right = make_clip("right", ["RS"], [0.2], cyclic=True)
    left = make_clip("left", ["LS"], [0.2], cyclic=True)
    sched = [start(0.0, 0, 0, 3.0), start(0.0, 1, 1, 2.0), start(0.0, 2, 2, 1.0),
             stop(0.5, 0, fade_out=0.0)]
    tl = ref_synchronize([air, right, left], sched, duration=2.0, fps=50, window=3,
                         check=True)
    assert all(c["join_step"] == 0 for c in tl.commands)
    # Stopped at 0.5 (step 2): leaving from the boundary at 0.6, blocked for two steps
    # (the flight keeps RS and LS apart in the frozen steps), then free.
    st3, st4, st5 = tl.steps[3], tl.steps[4], tl.steps[5]
    assert st3["status"][0] == LEAVING and st3["present"][0] and st3["support"] == FL
    assert st4["present"][0] and st4["support"] == FL
    assert not st5["present"][0]
    # Without the flight, RS and LS cannot both constrain: the lower priority is released.
    assert st5["released"][2] and not st5["released"][1] and st5["support"] == RS
    assert any(f["released"] for f in tl.frames)
    assert all(f["support"] != ERR for f in tl.frames)


def test_entry_best_shortens_the_delay():
    walk = make_clip("walk", ["DS", "RS", "DS", "LS"], [0.2] * 4, cyclic=True)
    mirror = walk.mirrored("mirror")
    lib = [walk, mirror]
    res = {}
    for entry in ("first", "best"):
        tl = ref_synchronize(lib, [start(0.0, 0, 0, 2.0), start(0.05, 1, 1, entry=entry)],
                             duration=2.0, fps=100, window=3, check=True)
        res[entry] = tl
    first, best = res["first"].commands[1], res["best"].commands[1]
    assert best["delay_steps"] == 0 and first["delay_steps"] > 0
    assert best["delay"] < first["delay"]
    # "best" is the smallest entry element that joins.
    s = res["best"].steps[best["join_step"]]
    ea = s["element"][0]
    info = _ClipInfo(mirror)
    ok = [all(combine2(walk.phases[(ea + r) % 4], info.phase(e0 + r)) != ERR for r in range(4))
          for e0 in range(4)]
    assert best["join_element"] == ok.index(True)


def test_overflow_is_flagged_and_time_is_carried():
    stand = make_clip("stand", ["DS"], [0.02], cyclic=True)
    tl = ref_synchronize([stand], [start(0.0, 0, 0)], duration=1.0, fps=10, rate=2.0,
                         check=True)
    assert any(f["overflow"] for f in tl.frames)
    assert max(f["boundaries"] for f in tl.frames) == 8
    # Character time is never dropped: rate * t at every frame.
    for f in tl.frames:
        assert f["char_time"] == pytest.approx(2.0 * f["time"], abs=1e-9)


def test_noncyclic_stops_itself_at_its_end():
    jump = make_clip("jump", ["DS", "FL", "DS"], [0.2, 0.3, 0.2], cyclic=False)
    tl = ref_synchronize([jump], [start(0.0, 0, 0, fade_in=0.1, fade_out=0.1)],
                         duration=1.5, fps=100, check=True)
    by_t = {round(f["time"], 2): f for f in tl.frames}
    # Capped in motion time: (τ_end - τ) / fade_out, τ the warped time (which eases into
    # the flat past-the-end segment, so it runs ahead of real time here).
    f = by_t[0.65]
    assert f["tau"][0] > 0.65
    assert f["act"][0] == pytest.approx((0.7 - f["tau"][0]) / 0.1, abs=1e-12)
    assert by_t[0.40]["act"][0] == 1.0
    assert by_t[0.69]["clip"][0] == 0 and 0.0 < by_t[0.69]["act"][0] < 0.1
    # Past its end at the boundary at 0.7 (crossed while advancing frame 0.69): activation
    # 0, so it leaves there, and the neutral clip takes everything.
    assert by_t[0.70]["clip"][0] == -1 and by_t[0.70]["neutral"] == 1.0
    assert tl.steps[3]["T"] == pytest.approx(0.7) and not any(tl.steps[3]["present"])


class _SlopeProbe(RefCharacter):
    """Records the warp's one-sided slopes at every knot that has neighbours on both sides."""

    def __init__(self, *args, **kw):
        super().__init__(*args, **kw)
        self.jumps = []  # (|left - right|, step entered, slot, joined during the step before)

    def _boundary(self, tb, d_actual, cut=False):
        h = 1e-7
        left = {}
        d0 = self.rows[0].D
        for i in range(self.A):
            if self.rows[0].present[i] and self.rows[1].present[i]:
                slope = (self._tau_local(i, d0) - self._tau_local(i, d0 - h)) / h
                left[i] = (self.slots[i].action, slope, self.slots[i].joined_mid)
        super()._boundary(tb, d_actual, cut)
        for i, (action, slope, joined) in left.items():
            if not cut and self.slots[i].action == action and self.rows[0].present[i]:
                right = (self._tau_local(i, h) - self._tau_local(i, 0.0)) / h
                self.jumps.append((abs(slope - right), self.step_index, i, joined))


@pytest.mark.parametrize("tension", [0.0, 0.4])
def test_warp_is_c1_at_knots_with_neighbours_including_after_a_mid_step_join(tension):
    walk = make_clip("walk", ["DS", "RS", "DS", "LS"], [0.12, 0.38, 0.11, 0.39], cyclic=True)
    run = make_clip("run", ["FL", "RS", "FL", "LS"], [0.1, 0.2, 0.1, 0.2], cyclic=True)
    cmds = {0: [dict(kind="start", slot=0, clip=0, priority=1.0)],
            77: [dict(kind="start", slot=1, clip=1, priority=2.0, fade_in=0.3, fade_out=0.3)],
            160: [dict(kind="stop", slot=1)]}
    jumps = {}
    for virtual in (False, True):
        ch = _SlopeProbe([walk, run], window=3, tension=tension, virtual_join_knot=virtual,
                         check=True)
        for k in range(250):
            ch.step(cmds.get(k, []), 0.01, time=k / 100)
        jumps[virtual] = ch.jumps
    assert any(j[3] for j in jumps[False])  # the run joined mid-step and was probed
    assert max(j[0] for j in jumps[False]) < 1e-4
    # The other reading (a virtual previous knot at T_c for a mid-step
    # joiner) breaks C1 at the joiner's first interior knot.
    assert max(j[0] for j in jumps[True] if j[3]) > 1e-2


# --------------------------------------------------------------------------------------
# Properties over random clips and schedules
# --------------------------------------------------------------------------------------

_DURS = st.one_of(st.sampled_from([0.005, 0.05, 0.1, 0.2, 0.25]), st.floats(0.03, 0.6))


_TEMPLATES = [
    ([DS, RS, DS, LS], True), ([DS, LS, DS, RS], True), ([FL, RS, FL, LS], True),
    ([RS, LS], True), ([DS], True), ([RS], True), ([DS, FL, DS], False),
    ([DS, RS, DS, LS, DS], False), ([FL, LS, FL, RS, DS, LS], False),
]


@st.composite
def a_clip(draw, name):
    """A valid clip: a locomotion-like template or random phases (1–12 elements)."""
    if draw(st.booleans()):
        phases, cyclic = draw(st.sampled_from(_TEMPLATES))
        phases = list(phases)
    else:
        cyclic = draw(st.booleans())
        n = draw(st.integers(1, 12))
        phases = []
        for k in range(n):
            options = [p for p in (DS, RS, LS, FL) if not phases or p != phases[-1]]
            if cyclic and n >= 2 and k == n - 1:
                options = [p for p in options if p != phases[0]]
            phases.append(draw(st.sampled_from(options)))
    n = len(phases)
    durs = draw(st.lists(_DURS, min_size=n, max_size=n))
    return make_clip(name, np.array(phases), durs, cyclic=cyclic)


@st.composite
def clip_sets(draw):
    return [draw(a_clip(f"c{c}")) for c in range(draw(st.integers(1, 4)))]


@st.composite
def scenarios(draw):
    clips = draw(clip_sets())
    slots = draw(st.sampled_from([1, 2, 3, 3, 4, 4]))
    window = draw(st.sampled_from([2, 2, 2, 3, 4, 5]))  # conflicts beyond small windows
    duration = draw(st.sampled_from([1.5, 2.5, 3.0]))
    fps = draw(st.sampled_from([24, 30, 60]))
    times = st.one_of(st.floats(0.0, duration), st.floats(0.0, duration / 3),
                      st.integers(0, int(duration * 20)).map(lambda k: k / 20))
    sched = []
    for _ in range(draw(st.integers(0, 12))):
        kind = draw(st.sampled_from(["start"] * 7 + ["stop"] * 3 + ["reset"]))
        t = draw(times)
        if kind == "reset":
            sched.append(dict(t=t, kind="reset"))
            continue
        slot = draw(st.integers(0, slots - 1))
        if kind == "stop":
            sched.append(stop(t, slot, draw(st.sampled_from([None, 0.0, 0.1, 0.4]))))
            continue
        clip = draw(st.integers(0, len(clips) - 1))
        entry = draw(st.sampled_from(["first", "best", "same"])) if clips[clip].cyclic else "first"
        sched.append(start(t, slot, clip, draw(st.sampled_from([0.0, 1.0, 1.0, 2.0, 2.5])),
                           draw(st.sampled_from([0.0, 0.1, 0.3])),
                           draw(st.sampled_from([0.0, 0.05, 0.3])), entry))
    params = dict(window=window, slots=slots,
                  idle_step=draw(st.sampled_from([0.25, 0.1])),
                  min_step=draw(st.sampled_from([0.02, 0.06])),
                  max_start_delay=draw(st.sampled_from([16, 0, 2, None])),
                  tension=draw(st.sampled_from([0.0, 0.3])),
                  rate=draw(st.sampled_from([1.0, 1.0, 0.6, 1.7, 4.0])))
    return clips, sched, duration, fps, params


@st.composite
def conflict_scenarios(draw):
    """Clips of different periods started together in distinct slots with a small window,
    so that conflicts appear at the frontier (holds, releases, blocked leavers)."""
    # Periods 2, 3 and 4 side by side drift into conflicts.
    pool = _TEMPLATES + [([FL], True), ([LS], True)] + 2 * [([DS, RS, LS], True),
                                                           ([RS, LS], True),
                                                           ([DS, RS, DS, LS], True)]
    clips = []
    for c in range(draw(st.integers(2, 4))):
        phases, cyclic = draw(st.sampled_from(pool))
        durs = draw(st.lists(_DURS, min_size=len(phases), max_size=len(phases)))
        clips.append(make_clip(f"c{c}", np.array(phases), durs, cyclic=cyclic))
    slots = draw(st.integers(2, 4))
    window = draw(st.sampled_from([2, 2, 3]))
    sched = []
    for slot in range(slots):
        clip = draw(st.integers(0, len(clips) - 1))
        sched.append(start(draw(st.floats(0.0, 0.6)), slot, clip,
                           draw(st.sampled_from([0.0, 1.0, 2.0, 3.0])),
                           draw(st.sampled_from([0.0, 0.2])), draw(st.sampled_from([0.0, 0.2])),
                           draw(st.sampled_from(["first", "best", "same"])) if clips[clip].cyclic
                           else "first"))
    for _ in range(draw(st.integers(0, 3))):
        sched.append(stop(draw(st.floats(0.3, 2.0)), draw(st.integers(0, slots - 1)),
                          draw(st.sampled_from([None, 0.0, 0.3]))))
    params = dict(window=window, slots=slots, idle_step=0.25, min_step=0.02,
                  max_start_delay=draw(st.sampled_from([16, None])), tension=0.0, rate=1.0)
    return clips, sched, 2.5, 30, params


def _rules(part, prev, cand, phase, prio):
    """SPEC §4 rules 1–3, written again from the text: (held set, released set)."""
    if combine_many(phase(i, cand[i]) for i in part) != ERR:
        return set(), set()
    feet = [i for i in part if phase(i, cand[i]) in (RS, LS)]
    top = min(feet, key=lambda i: (-prio[i], i))
    opp = LS if phase(top, cand[top]) == RS else RS
    hold = {i for i in part if phase(i, cand[i]) == opp}
    if combine_many(phase(i, prev[i] if i in hold else cand[i]) for i in part) != ERR:
        return hold, set()
    hold, rel, run = set(), set(), DS
    for i in sorted(part, key=lambda i: (-prio[i], i)):
        if combine2(run, phase(i, cand[i])) != ERR:
            run = combine2(run, phase(i, cand[i]))
        elif combine2(run, phase(i, prev[i])) != ERR:
            run = combine2(run, phase(i, prev[i]))
            hold.add(i)
        else:
            rel.add(i)
    return hold, rel


def _circ(a, b, period):
    d = (a - b) % period
    return min(d, period - d)


def check_timeline(tl, clips, params):
    info = [_ClipInfo(c) for c in clips]
    steps, frames, a = tl.steps, tl.frames, tl.slots
    min_step, idle = params["min_step"], params["idle_step"]
    assert [s["index"] for s in steps] == list(range(len(steps)))
    assert not steps[-1]["finished"] and all(s["finished"] for s in steps[:-1])

    for k, s in enumerate(steps):
        # Support: never ERR, and the combination of the shown phases (released as DS).
        assert s["support"] != ERR
        assert s["support"] == combine_many(
            s["phase"][i] for i in range(a) if s["present"][i] and not s["released"][i])
        assert sum(s["weight"]) + s["neutral"] == pytest.approx(1.0, abs=TOL)
        prev = steps[k - 1] if k else None
        same = [prev is not None and prev["present"][i] and s["present"][i]
                and prev["action"][i] == s["action"][i] for i in range(a)]
        for i in range(a):
            if not s["present"][i]:
                continue
            ci = info[s["clip"][i]]
            # Element indices move by 0 or 1; a slot's first row is an advance.
            if same[i]:
                de = s["element"][i] - prev["element"][i]
                assert de in (0, 1)
                assert s["adv"][i] == (de == 1) and s["held"][i] == (de == 0)
            else:
                assert s["adv"][i] and not s["held"][i]
            # Knots: an advance starts exactly at its element's start.
            if s["adv"][i] and not s["joined_mid"][i]:
                assert s["knot"][i] == pytest.approx(ci.start(s["element"][i]), abs=TOL)
            elif same[i] and s["held"][i]:
                want = ci.wrap(prev["knot"][i] + prev["d"][i])
                if ci.cyclic:
                    assert _circ(s["knot"][i], want, ci.total) < TOL
                else:
                    assert s["knot"][i] == pytest.approx(want, abs=TOL)
        # Holds and releases follow rules 1–3 over the slots that took part in planning.
        part = [i for i in range(a) if s["plan_action"][i] >= 0]
        if part and prev is not None:
            pe = {i: s["plan_prev"][i] for i in part}
            for i in part:
                if prev["present"][i] and prev["action"][i] == s["plan_action"][i]:
                    assert prev["element"][i] == pe[i]
                if s["planned"][i]:
                    assert s["element"][i] == s["plan_element"][i]
                    assert s["released"][i] == s["plan_released"][i]
            cand = {i: pe[i] + 1 for i in part}
            prio = {i: s["plan_priority"][i] for i in part}

            def phase(i, e):
                return info[s["plan_clip"][i]].phase(e)

            held = {i for i in part if s["plan_element"][i] == pe[i]}
            rel = {i for i in part if s["plan_released"][i]}
            assert all(s["plan_element"][i] - pe[i] in (0, 1) for i in part)
            rule1 = combine_many(phase(i, cand[i]) for i in part) != ERR
            if rule1:
                assert not held and not rel  # holds only when advancing all gives ERR
                assert s["rule"] == 1
            want_h, want_r = _rules(part, pe, cand, phase, prio)
            assert (held, rel) == (want_h, want_r)
            if s["rule"] == 2:
                assert not rel  # rule 2 sufficed: exactly the opposite-foot slots hold
        # Durations: the vote-weighted mean of the shares (or min_step, flagged).
        if not (s["cut"] or s["reset"]):
            dur = s["D"] if s["finished"] else s["D_frozen"]
            assert dur == s["D_frozen"]
            vd, vv = s["vote_d"], s["vote_v"]
            vs = [i for i in range(a) if vv[i] > 0.0]
            for i in range(a):
                if s["present"][i] and s["v"][i] > 0.0:
                    assert (vd[i], vv[i]) == (s["d"][i], s["v"][i])
            if s["voted"]:
                assert vs
                mean = sum(vv[i] * vd[i] for i in vs) / sum(vv[i] for i in vs)
            else:
                assert not vs
                mean = idle
            if s["clamped"]:
                assert mean < min_step and dur == min_step
            else:
                assert mean >= min_step and dur == pytest.approx(mean, rel=1e-12, abs=1e-15)
        elif s["cut"]:
            assert 0.0 < s["D"] <= s["D_frozen"] + 1e-9

    # Shares over an element's (complete) run sum to the element's duration.
    runs: dict = {}
    for s in steps:
        for i in range(a):
            if s["present"][i]:
                runs.setdefault(s["action"][i], []).append(
                    (s["index"], s["element"][i], s["d"][i], s["clip"][i]))
    for seq in runs.values():
        for n in range(len(seq)):
            k, e, _, clip = seq[n]
            if n and seq[n - 1][1] == e:
                continue  # not the run's first step
            total, m = 0.0, n
            while m < len(seq) and seq[m][1] == e and seq[m][0] == k + (m - n):
                total += seq[m][2]
                m += 1
            if m < len(seq) and seq[m][1] == e + 1 and seq[m][0] == k + (m - n):
                assert total == pytest.approx(info[clip].length(e), abs=TOL)

    # Frames: weights sum to 1, support never ERR, knots exact at step starts.
    for f in frames:
        assert f["support"] != ERR
        assert all(w >= -1e-15 for w in f["weight"])
        assert sum(f["weight"]) + f["neutral"] == pytest.approx(1.0, abs=TOL)
        s = steps[f["step"]]
        if f["char_time"] == s["T"]:
            for i in range(a):
                if f["clip"][i] >= 0 and not s["joined_mid"][i]:
                    ci = info[f["clip"][i]]
                    d = _circ(f["tau"][i], s["knot"][i], ci.total) if ci.cyclic else abs(
                        f["tau"][i] - s["knot"][i])
                    assert d < 1e-9
    # Non-cyclic motion time never goes back.
    for f0, f1 in zip(frames, frames[1:]):
        for i in range(a):
            if (f0["action"][i] >= 0 and f0["action"][i] == f1["action"][i]
                    and not info[f0["clip"][i]].cyclic):
                assert f1["tau"][i] >= f0["tau"][i] - 1e-12

    # Commands.
    msd = params["max_start_delay"]
    for c in tl.commands:
        if c["status"] == "joined":
            assert c["delay"] >= -1e-6 and c["join_time"] >= c["effect_time"] - 1e-12
            if msd is not None:
                assert c["delay_steps"] <= msd
            s = steps[c["join_step"]]
            assert s["element"][c["slot"]] == c["join_element"] or s["action"][c["slot"]] == -1 \
                or s["reset"]
        elif c["reason"] == "max_start_delay":
            assert c["delay_steps"] == msd + 1


@settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(scenarios(), conflict_scenarios(), conflict_scenarios()))
def test_properties_random_schedules(scenario):
    clips, sched, duration, fps, params = scenario
    tl = ref_synchronize(clips, sched, duration=duration, fps=fps, check=True, **params)
    check_timeline(tl, clips, params)


def test_properties_hold_on_a_busy_fixed_schedule():
    """A dense schedule with holds, a pending start that is cancelled, leaving and
    re-planning, and an entry="best" restart."""
    walk = make_clip("walk", ["DS", "RS", "DS", "LS"], [0.12, 0.38, 0.11, 0.39], cyclic=True)
    skip = make_clip("skip", ["RS", "LS"], [0.2, 0.2], cyclic=True)
    hop = make_clip("hop", ["RS"], [0.3], cyclic=True)
    jump = make_clip("jump", ["DS", "FL", "DS", "LS", "DS"], [0.2, 0.3, 0.2, 0.1, 0.2],
                     cyclic=False)
    clips = [walk, skip, hop, jump]
    sched = [start(0.0, 0, 0, 1.0, 0.2, 0.2), start(0.4, 1, 1, 2.0, 0.3, 0.3),
             start(0.9, 2, 3, 3.0, 0.1, 0.1), start(1.3, 3, 2, 0.5), stop(1.8, 1),
             stop(2.5, 3, 0.0), start(2.6, 1, 1, 2.0, 0.1, 0.1, "best"), stop(3.5, 0)]
    params = dict(window=2, slots=4, idle_step=0.25, min_step=0.02, max_start_delay=16,
                  tension=0.0, rate=1.0)
    # The paper's squeeze (join_rate=None): the schedule this test was written for.
    tl = ref_synchronize(clips, sched, duration=4.5, fps=60, check=True, join_rate=None, **params)
    check_timeline(tl, clips, params)
    held = [(s["index"], i) for s in tl.steps for i in range(4) if s["held"][i]]
    assert len(held) >= 3 and {i for _, i in held} == {0, 1}
    # With the default join_rate the jump (slot 2), joining at step 5's start, has its 0.2 s
    # entry element held over two steps (at most 1.5 x the frozen step each); the steps
    # after it move, so the skip waits three boundaries and the hop joins before its stop.
    held_tl = ref_synchronize(clips, sched, duration=4.5, fps=60, check=True, **params)
    check_timeline(held_tl, clips, params)
    assert [(s["index"], i) for s in held_tl.steps for i in range(4) if s["held"][i] and i == 2] == [(5, 2)]
    assert [(c["status"], c["delay_steps"]) for c in held_tl.commands] == [
        ("joined", 0), ("joined", 3), ("joined", 0), ("joined", 0), ("joined", 1)]
    assert [c["status"] for c in tl.commands] == ["joined"] * 3 + ["dropped", "joined"]
    assert tl.commands[3]["reason"] == "stopped while pending"
    assert tl.commands[1]["delay_steps"] == 1  # the skip waited one boundary
