"""synchronize: the paper's examples and the algorithm's invariants (SPEC §4–§6)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from checks import check_timeline
from compiles import no_compiles
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from strategies import CAPACITY, MAX_LEN, libraries, schedules
from test_oracle import compare

import crowdsync as cs
from crowdsync import Phase

DS, RS, LS, FL, ERR = (int(p) for p in Phase)


def _library(clips, **kw) -> cs.ClipLibrary:
    """A library of the property tests' shapes (tests/strategies.py), so that every
    synchronize here and in test_oracle.py plays one compiled crowd scan per window (the
    capacity and max_length pad the clips; no result depends on them)."""
    return cs.ClipLibrary(clips, capacity=CAPACITY, max_length=MAX_LEN, **kw)


def _fig8_library():
    walk = cs.make_clip("walk", ["DS", "RS", "DS", "LS"], [0.25] * 4, cyclic=True)
    hop = cs.make_clip("hop", ["FL", "LS"], [0.25, 0.25], cyclic=True)
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    return _library([idle, walk, hop], neutral="idle")


@pytest.mark.parametrize("hop_wins", [True, False])
def test_paper_figures_8_and_9(hop_wins):
    """DS→RS (walk) against FL→LS (hop): the higher priority's foot is kept (Figs. 8, 9)."""
    lib = _fig8_library()
    pw, ph = (1.0, 2.0) if hop_wins else (2.0, 1.0)
    sched = [cs.Start(0.0, 0, "walk", priority=pw, fade_in=0.0),
             cs.Start(0.55, 1, "hop", priority=ph, fade_in=0.0)]
    tl = cs.synchronize(lib, sched, duration=2.0, fps=60, window=2)
    assert tl.commands[1].join_time == pytest.approx(0.55 - 0.55 % (1 / 60) + (1 / 60 if 0.55 % (1 / 60) > 1e-9 else 0), abs=1e-6)
    # The hop joined in step 2 (walk's DS); step 5 is the first frontier where walk's RS
    # meets hop's LS after walk's DS met hop's FL at step 4.
    s = 5
    assert tl.step_element[4, 0] == 4 and Phase(tl.step_phase[4, 0]) == Phase.DS
    assert Phase(tl.step_phase[4, 1]) == Phase.FL
    if hop_wins:  # Fig. 8: extending the walk's DS solves it
        assert tl.step_held[s, 0] and not tl.step_held[s, 1]
        assert Phase(tl.step_phase[s, 0]) == Phase.DS and Phase(tl.step_phase[s, 1]) == Phase.LS
        assert Phase(tl.step_support[s]) == Phase.LS
    else:  # Fig. 9: the walk's right foot is kept; the hop's flight is extended
        assert tl.step_held[s, 1] and not tl.step_held[s, 0]
        assert Phase(tl.step_phase[s, 0]) == Phase.RS and Phase(tl.step_phase[s, 1]) == Phase.FL
    check_timeline(lib, tl, sched)


def test_walk_then_run_timeline_is_sane():
    walk = cs.make_clip("walk", ["RS", "DS", "LS", "DS"], [0.4, 0.15, 0.4, 0.15], cyclic=True)
    run = cs.make_clip("run", ["LS", "FL", "RS", "FL"], [0.25, 0.1, 0.25, 0.1], cyclic=True)
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    lib = _library([idle, walk, run], neutral="idle")
    sched = [cs.Start(0.0, 0, "walk", priority=1.0, fade_in=0.3),
             cs.Start(1.0, 1, "run", priority=2.0, fade_in=0.5), cs.Stop(2.5, 0)]
    tl = cs.synchronize(lib, sched, duration=4.0, fps=60)
    check_timeline(lib, tl, sched)
    # Once the run dominates, steps last as long as the run's elements.
    late = [s for s in range(tl.num_steps) if tl.step_start[s] > 3.0 and tl.step_finished[s]]
    assert late and all(abs(tl.step_duration[s] - (0.25 if tl.step_phase[s, 1] == LS or tl.step_phase[s, 1] == RS else 0.1)) < 1e-5 for s in late)
    assert tl.commands[0].join_time == 0.0 and tl.commands[1].delay == pytest.approx(0.0, abs=1e-9)


def test_non_cyclic_waits_for_the_boundary_and_stops_itself():
    lib = _fig8_library().add(cs.make_clip("jump", ["DS", "FL", "DS"], [0.3, 0.4, 0.3], cyclic=False))
    sched = [cs.Start(0.0, 0, "walk", priority=1.0), cs.Start(0.6, 1, "jump", priority=2.0, fade_out=0.1)]
    tl = cs.synchronize(lib, sched, duration=3.0, fps=60)
    r = tl.commands[1]
    assert not r.dropped and r.join_time >= 0.6
    # It joined exactly at a step boundary.
    assert np.min(np.abs(tl.step_start - r.join_time)) < 1e-5
    # It stopped by itself: after its end it is no longer present.
    jump_steps = np.flatnonzero(tl.step_clip[:, 1] == 3)
    assert jump_steps.size >= 3 and tl.step_clip[-1, 1] == -1
    check_timeline(lib, tl, sched)


def test_max_start_delay_drops_and_reports():
    # A one-element clip on the right foot can never join a walk on the left... while
    # the walk has LS in its window: with window 5 every window holds an LS.
    walk = cs.make_clip("walk", ["DS", "RS", "DS", "LS"], [0.25] * 4, cyclic=True)
    stand_r = cs.make_clip("stand_r", ["RS"], [1.0], cyclic=True)
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    lib = _library([idle, walk, stand_r], neutral="idle")
    for delay, want_dropped in ((0, True), (3, True), (None, False)):
        sched = [cs.Start(0.0, 0, "walk"), cs.Start(0.5, 1, "stand_r")]
        tl = cs.synchronize(lib, sched, duration=3.0, fps=60, max_start_delay=delay)
        r = tl.commands[1]
        assert r.dropped == want_dropped and r.join_time is None
        assert r.reason == ("max_start_delay" if want_dropped else "still pending")
        if want_dropped:
            # First try at 0.5 (a boundary), then `delay` retries at the next boundaries.
            assert r.drop_time == pytest.approx(0.5 + 0.25 * delay, abs=1.5 / 60)
        else:
            assert tl.flags["pending"][-1]


def test_busy_slot_start_is_dropped_and_reported():
    lib = _fig8_library()
    sched = [cs.Start(0.0, 0, "walk"), cs.Start(0.5, 0, "hop")]
    tl = cs.synchronize(lib, sched, duration=1.0, fps=30)
    assert tl.commands[1].dropped and tl.commands[1].reason == "slot busy"


def test_stop_on_free_slot_is_ignored_and_flagged():
    lib = _fig8_library()
    tl = cs.synchronize(lib, [cs.Stop(0.2, 2)], duration=1.0, fps=30)
    assert tl.commands[0].dropped and tl.commands[0].reason == "nothing to stop"
    assert tl.flags["stop_ignored"].any()


def test_idle_start_cuts_the_step_and_plays_at_its_own_pace():
    lib = _fig8_library()
    sched = [cs.Start(0.1, 0, "walk", fade_in=0.0)]
    tl = cs.synchronize(lib, sched, duration=1.5, fps=60)
    assert tl.step_cut[0] and tl.step_duration[0] == pytest.approx(0.1, abs=1e-5)
    assert tl.commands[0].join_time == pytest.approx(0.1, abs=1e-6)
    # Re-frozen with the walk's vote: the walk's steps last its own 0.25 s.
    np.testing.assert_allclose(tl.step_duration[1:5], 0.25, atol=1e-5)
    assert not tl.step_clamped.any()


def test_entry_best_shortens_the_delay():
    walk = cs.make_clip("walk", ["RS", "DS", "LS", "DS"], [0.3, 0.1, 0.3, 0.1], cyclic=True)
    hop_r = cs.make_clip("hop_r", ["RS", "FL"], [0.2, 0.2], cyclic=True)
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    lib = _library([idle, walk, hop_r], neutral="idle")
    delays = {}
    for entry in ("first", "best"):
        sched = [cs.Start(0.0, 0, "walk", priority=1.0), cs.Start(0.45, 1, "walk", priority=1.0, entry=entry)]
        tl = cs.synchronize(lib, sched, duration=3.0, fps=60)
        assert not tl.commands[1].dropped
        delays[entry] = tl.commands[1].delay
        check_timeline(lib, tl, sched)
    assert delays["best"] <= delays["first"]


def test_blend_layers_share_by_priority():
    w, neutral = cs.layered_weights(np.array([2.0, 1.0, 1.0, 0.0], np.float32),
                                    np.array([0.5, 0.5, 1.0, 1.0], np.float32),
                                    np.array([True, True, True, False]))
    w = np.asarray(w)
    assert w[0] == pytest.approx(0.5)
    # the level below takes rem * min(1, 1.5) = 0.5, shared 1:2
    assert w[1] == pytest.approx(0.5 / 3) and w[2] == pytest.approx(1.0 / 3)
    assert w[3] == 0.0 and float(neutral) == pytest.approx(0.0, abs=1e-7)


@settings(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data())
def test_random_schedules_keep_the_invariants(data):
    lib = data.draw(libraries())
    sched = data.draw(schedules(lib))
    window = data.draw(st.sampled_from([2, 5]))
    tl = cs.synchronize(lib, sched, duration=5.0, fps=30, window=window)
    check_timeline(lib, tl, sched)
    for r in tl.commands:
        if isinstance(r.command, cs.Start) and r.join_time is not None:
            assert r.join_time >= r.command.t - 1e-9 and r.delay_steps >= 0 and not r.dropped


def test_rule_record_survives_a_join_into_a_slot_that_left():
    """A step planned by rule 3 with an action that then left, and whose slot a new action
    joined, still records that action as planned (its candidate explains the rule).

    Found by hypothesis: slot 2's non-cyclic clip ends on LS while slot 0 advances to RS,
    so step 20 is planned by rule 3 (slot 2 released); slot 2 leaves at step 19, and a
    new non-cyclic clip joins slot 2 at step 20. The join used to clear the planned flag.
    """
    clips = [cs.make_clip("idle", ["DS"], [1.0], cyclic=True),
             cs.make_clip("c0", ["DS"], [0.05], cyclic=False),
             cs.make_clip("c1", "LS DS RS DS RS DS RS DS RS".split(),
                          [0.05781, 0.05781, 0.1578, 0.2078, 0.2078, 0.2, 0.3, 0.3, 0.2004], cyclic=True),
             cs.make_clip("c2", "DS LS DS RS DS RS DS RS DS RS LS".split(),
                          [0.05, 0.05, 0.05, 0.05, 0.15, 0.2, 0.2, 0.2, 0.2, 0.3, 0.3], cyclic=False),
             cs.make_clip("c3", ["DS"], [0.05], cyclic=False)]
    lib = _library(clips, neutral="idle")

    def start(t, slot, clip):
        return cs.Start(t=t, slot=slot, clip=clip, priority=0.0, fade_in=0.0, fade_out=0.0, entry="first")

    sched = [cs.Stop(t=0.0, slot=0, fade_out=None), cs.Stop(t=0.0, slot=0, fade_out=None),
             start(0.0, 0, 2), start(1.0, 0, 1), start(1.0, 2, 3), start(1.0, 0, 1), start(3.4375, 2, 1)]
    tl = cs.synchronize(lib, sched, duration=5.0, fps=30, window=2)
    check_timeline(lib, tl, sched)
    s = 20
    assert int(tl.step_rule[s]) == 3 and tl.step_fresh[s, 2] and tl.step_clip[s, 2] == 1
    assert tl.step_planned[s].tolist() == [True, False, True, False]
    assert tl.step_candidate[s].tolist() == [RS, DS, LS, DS]


def test_new_values_compile_nothing():
    lib = _fig8_library()
    sched = [cs.Start(0.0, 0, "walk"), cs.Start(0.5, 1, "hop", priority=3.0)]
    cs.synchronize(lib, sched, duration=1.0, fps=60)
    sched2 = [cs.Start(0.1, 1, "walk", priority=7.0, fade_in=0.5), cs.Start(0.3, 0, "hop", entry="best")]
    bigger = lib.add(cs.make_clip("x", ["RS", "LS"], [0.2, 0.2], cyclic=True))
    with no_compiles():
        cs.synchronize(lib, sched2, duration=3.0, fps=60, tension=0.4, idle_step=0.3, min_step=0.05,
                       max_start_delay=None)
        cs.synchronize(bigger, [cs.Start(0.0, 2, "x")], duration=0.5, fps=60)


def test_library_add_keeps_shapes():
    lib = cs.ClipLibrary([cs.make_clip("idle", ["DS"], [1.0], cyclic=True)], capacity=4, max_length=6)
    lib2 = lib.add(cs.make_clip("walk", ["RS", "DS", "LS", "DS"], [0.3, 0.1, 0.3, 0.1], cyclic=True))
    a, b = lib.arrays, lib2.arrays
    assert jax.tree_util.tree_map(lambda x: x.shape, a) == jax.tree_util.tree_map(lambda x: x.shape, b)
    with pytest.raises(ValueError, match="max_length"):
        lib2.add(cs.make_clip("long", ["RS", "LS"] * 4, [0.1] * 8, cyclic=True))


NEUTRAL_TOL = 1e-5  # float32 accumulation of 1/fps over a few seconds


@pytest.mark.parametrize("rate", [1.0, 1.5])
def test_neutral_time_follows_the_character_clock_and_restarts_at_a_reset(rate):
    """``neutral_time``: the neutral clip's motion time, ``rate * dt`` per frame from 0,
    wrapped to its cycle, its tau0 included, from 0 again after a reset."""
    walk = cs.make_clip("walk", ["DS", "RS", "DS", "LS"], [0.25] * 4, cyclic=True)
    stand = cs.make_clip("stand", ["DS"], [0.8], cyclic=True, tau0=0.5)
    lib = _library([walk, stand], neutral="stand")
    fps, reset_frame = 50, 60
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.2), cs.Reset(reset_frame / fps)]
    tl = cs.synchronize(lib, sched, duration=2.0, fps=fps, rate=rate)
    k = np.arange(tl.frame_time.shape[0])
    since = np.where(k < reset_frame, k + 1, k - reset_frame + 1) * rate / fps
    want = 0.5 + np.mod(since, 0.8)
    err = np.abs(tl.neutral_time - want)
    err = np.minimum(err, 0.8 - err)  # the wrap may land on either side of 0.8
    assert err.max() < NEUTRAL_TOL
    no_neutral = _library([walk, stand])
    tl2 = cs.synchronize(no_neutral, sched, duration=2.0, fps=fps)
    assert np.all(tl2.neutral_time == 0.0)


def _walk_run_library():
    walk = cs.make_clip("walk", ["DS", "RS", "DS", "LS"], [0.25] * 4, cyclic=True)
    run = cs.make_clip("run", ["LS", "FL", "RS", "FL"], [0.2, 0.1, 0.2, 0.1], cyclic=True)
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    return _library([idle, walk, run], neutral="idle")


@pytest.mark.parametrize("entry, e0", [("first", None), ("best", 1), ("same", 2)])
def test_same_support_entry_starts_a_run_on_the_walks_foot(entry, e0):
    """The run is requested at 0.3 s, while the walk shows its RS (element 1, 0.25-0.5 s).

    Window rows (window 5): the walk's RS DS LS DS RS DS. The run entering at 0 puts its
    LS on the walk's RS (cannot join now); at 1 (``best``: the first that joins) its FL,
    RS, FL, LS, FL, RS matches no single support; at 2 (``same``) its RS, FL, LS, FL, RS, FL
    matches rows 0, 2 and 4; at 3 none again."""
    lib = _walk_run_library()
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0), cs.Start(0.3, 1, "run", fade_in=0.3, entry=entry)]
    tl = cs.synchronize(lib, sched, duration=2.0, fps=60)
    res = tl.commands[1]
    if e0 is None:  # "first" waits for a boundary where element 0 fits
        assert res.join_time is None or res.join_time > 0.3 + 1e-6
        return
    assert res.join_time == pytest.approx(math.ceil(0.3 * 60 - 1e-6) / 60, abs=1e-6)
    s = int(np.searchsorted(tl.step_start, res.join_time + 1e-9) - 1)
    assert tl.step_element[s, 1] == e0 and tl.step_element[s, 0] == 1
    if entry == "same":
        assert tl.step_phase[s, 1] == tl.step_phase[s, 0] == RS
    check_timeline(lib, tl, sched)


def test_same_support_entry_without_a_single_support_is_best():
    """From standing (every row DS) nothing is matched: ``same`` takes the smallest e0 that
    joins, 0, as ``first`` and ``best`` do; a non-cyclic clip enters at 0."""
    lib = _walk_run_library()
    jump = cs.make_clip("jump", ["DS", "FL", "DS"], [0.2, 0.3, 0.2], cyclic=False)
    lib = _library(list(lib.clips) + [jump], neutral="idle")
    for clip in ("run", "jump"):
        tl = cs.synchronize(lib, [cs.Start(0.0, 0, clip, entry="same")], duration=1.0, fps=60)
        assert tl.step_element[0, 0] == 0


def test_choose_entry_jit_matches_eager():
    from crowdsync._engine import planner as pl
    lib = _walk_run_library().arrays
    rng = np.random.default_rng(3)
    f = jax.jit(pl.choose_entry)
    for _ in range(20):
        comb = jnp.asarray(rng.choice([DS, RS, LS, FL], size=6), jnp.int8)
        for clip in (1, 2):
            for entry in (0, 1, 2):
                got = f(lib, np.int32(clip), np.int8(entry), comb)
                with jax.disable_jit():
                    want = pl.choose_entry(lib, np.int32(clip), np.int8(entry), comb)
                assert int(got[0]) == int(want[0]) and bool(got[1]) == bool(want[1])


DUR_TOL = 1e-5  # float32 step durations


def _walk_punch_library():
    walk = cs.make_clip("walk", ["DS", "RS", "DS", "LS"], [0.1, 0.4, 0.1, 0.4], cyclic=True)
    punch = cs.make_clip("punch", ["DS", "RS", "DS"], [0.9, 0.2, 0.5], cyclic=False)
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    return _library([idle, walk, punch], neutral="idle")


@pytest.mark.parametrize("join_vote", [False, True])
def test_one_shot_joining_at_a_boundary_plays_its_own_durations_with_join_vote(join_vote):
    """With no rate limit (``join_rate=None``): a punch (priority 2 over the walk, whose
    vote it outweighs) requested at 0.3 s waits for a boundary (non-cyclic). At 0.5 s (walk
    DS LS DS RS .. ahead) its RS would meet the walk's LS; at 0.6 s (walk LS DS RS DS ..) it
    joins, in the walk's LS (0.4 s). With ``join_vote`` that step is re-frozen with the
    punch's vote: it lasts the punch's own 0.9 s and the punch plays at rate 1; without it
    the step keeps the walk's 0.4 s and the punch's 0.9 s element is squeezed 2.25x into it
    (the paper's frozen durations). Either way the next steps follow the punch: 0.2 s, 0.5 s."""
    lib = _walk_punch_library()
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0), cs.Start(0.3, 1, "punch", priority=2.0, fade_in=0.2)]
    tl = cs.synchronize(lib, sched, duration=3.0, fps=50, join_vote=join_vote, join_rate=None)
    assert tl.commands[1].join_time == pytest.approx(0.6, abs=1e-6)
    s = int(np.searchsorted(tl.step_start, 0.6 + 1e-6) - 1)
    assert tl.step_element[s, 1] == 0 and tl.step_element[s, 0] == 3
    want = 0.9 if join_vote else 0.4
    assert tl.step_duration[s] == pytest.approx(want, abs=DUR_TOL)
    assert tl.step_duration[s + 1] == pytest.approx(0.2, abs=DUR_TOL)
    assert tl.step_duration[s + 2] == pytest.approx(0.5, abs=DUR_TOL)
    # The punch's motion time over its first step: its own pace with join_vote.
    k = (tl.frame_time > 0.6 + 1e-6) & (tl.frame_time < 0.6 + want - 1e-6)
    rate = np.diff(tl.motion_time[k, 1]) * 50
    if join_vote:
        assert np.all(np.abs(rate - 1.0) < 0.35) and abs(rate.mean() - 1.0) < 0.1
    check_timeline(lib, tl, sched)


def _hold_count(length, dc, join_rate, window):
    """The rows a joiner's entry element takes (written out: ceil(L / (rate D)) in 1 .. K)."""
    return int(min(window + 1, max(1, math.ceil(length / (join_rate * dc) - 1e-9))))


def test_one_shot_joining_a_short_frozen_step_is_held_with_the_defaults():
    """The defaults (``join_rate=1.5``): the punch of the test above now joins at the first
    boundary, 0.5 s, in the walk's 0.1 s DS (its 0.9 s DS fits every row once held). The
    step keeps its frozen 0.1 s, so the punch's element is shown in ceil(0.9 / 0.15) = 6
    steps (the whole window), 0.15 s in each: 1.5x in the join step, where it was squeezed
    9x before, then held 5 times. A held element casts no vote: the held steps last the
    walk's own elements (0.4, 0.1, 0.4, 0.1, 0.4), and the punch's RS meets the walk's DS
    at 2.0 s."""
    lib = _walk_punch_library()
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0), cs.Start(0.3, 1, "punch", priority=2.0, fade_in=0.2)]
    tl = cs.synchronize(lib, sched, duration=3.0, fps=50)
    assert tl.commands[1].join_time == pytest.approx(0.5, abs=1e-6)
    s = int(np.searchsorted(tl.step_start, 0.5 + 1e-6) - 1)
    m = _hold_count(0.9, 0.1, 1.5, 5)
    assert m == 6
    shown = slice(s, s + m)
    np.testing.assert_array_equal(tl.step_element[shown, 1], 0)
    np.testing.assert_array_equal(tl.step_held[shown, 1], [False] + [True] * (m - 1))
    assert tl.step_fresh[s, 1] and not tl.step_held[:, 1][tl.step_element[:, 1] != 0].any()
    np.testing.assert_allclose(tl.step_share[shown, 1], 0.9 / m, atol=DUR_TOL)
    np.testing.assert_allclose(tl.step_duration[shown], [0.1, 0.4, 0.1, 0.4, 0.1, 0.4], atol=DUR_TOL)
    np.testing.assert_allclose(tl.step_vote[shown, 1], 0.0)  # held: no vote
    assert tl.step_share[s, 1] / tl.step_duration[s] <= 1.5 + 1e-4
    assert tl.step_element[s + m, 1] == 1 and tl.step_phase[s + m, 1] == RS
    assert tl.step_start[s + m] == pytest.approx(2.0, abs=1e-5)
    assert int(np.asarray(tl.step_held).sum()) == m - 1  # the only holds of the run
    check_timeline(lib, tl, sched)


@settings(deadline=None, max_examples=40, suppress_health_check=[HealthCheck.too_slow])
@given(walk=st.lists(st.floats(0.1, 0.5), min_size=4, max_size=4),
       shot=st.lists(st.floats(0.1, 0.9), min_size=3, max_size=3), t=st.floats(0.0, 1.5),
       join_rate=st.sampled_from([1.5, 2.0]))
def test_a_one_shot_never_joins_faster_than_join_rate(walk, shot, t, join_rate):
    """Any walk and any one-shot requested at any time, with the library's rules: the step a
    one-shot joins at a boundary of the walk's frozen steps plays at most ``join_rate`` times
    its pace (a secant: share / duration), its entry element shown in as many steps as the
    formula says (each an equal share), and those are the one-shot's only held steps (its
    priority sets rule 2's constraint, so rule 2 holds the walk, never the one-shot)."""
    w = cs.make_clip("walk", ["DS", "RS", "DS", "LS"], walk, cyclic=True)
    p = cs.make_clip("punch", ["DS", "RS", "DS"], shot, cyclic=False)
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    lib = _library([idle, w, p], neutral="idle")
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0), cs.Start(0.01 + t, 1, "punch", priority=2.0, fade_in=0.2)]
    tl = cs.synchronize(lib, sched, duration=3.0, fps=50, join_rate=join_rate)
    jt = tl.commands[1].join_time
    if jt is None or jt > 2.5:
        return
    s = int(np.searchsorted(tl.step_start, jt + 1e-6) - 1)
    dc = float(tl.step_duration[s])
    m = _hold_count(float(p.durations[0]), dc, join_rate, 5)
    if abs(float(p.durations[0]) / (join_rate * dc) - round(float(p.durations[0]) / (join_rate * dc))) < 1e-4:
        return  # a float32 tie at an integer: either count is right
    n_shown = int(np.sum((tl.step_element[s:, 1] == 0) & (tl.step_clip[s:, 1] >= 0)))
    assert n_shown == min(m, tl.num_steps - s)
    np.testing.assert_allclose(tl.step_share[s:s + n_shown, 1], float(p.durations[0]) / m, rtol=1e-4)
    if m < 6:
        assert tl.step_share[s, 1] / dc <= join_rate * (1 + 1e-4)
    assert int(np.asarray(tl.step_held[:, 1]).sum()) == n_shown - 1  # (the one-shot is never held by rule 2)


def test_one_shot_plays_to_its_end_at_its_own_pace():
    """The last knot of a non-cyclic clip (nothing of it in the next step) takes the
    one-sided secant: alone, a one-shot plays at rate 1 to its end (the spline no longer
    slows it to a stop while it fades out)."""
    lib = _walk_punch_library()
    tl = cs.synchronize(lib, [cs.Start(0.0, 0, "punch", fade_in=0.0, fade_out=0.3)], duration=2.0, fps=50)
    k = (tl.clip[:, 0] >= 0) & (tl.frame_time <= 1.6 + 1e-6)
    rate = np.diff(tl.motion_time[k, 0]) * 50
    np.testing.assert_allclose(rate, 1.0, atol=1e-3)


def test_join_vote_jit_matches_eager():
    """The frame step with ``join_vote`` (boundary re-freeze, last-knot secant) gives the
    same state and outputs under jit as eagerly, frame by frame."""
    from crowdsync._engine import crowd as _crowd
    from crowdsync._engine import state as S
    from crowdsync._engine import step as E
    lib = _walk_punch_library()
    crowd = _crowd.Crowd(lib, 1, slots=2, join_vote=True)
    prm = crowd.config.params()
    arrays = lib.arrays
    tau0 = crowd.clip_tau0
    st = jax.tree_util.tree_map(lambda x: x[0], crowd.init().unpack())
    none = S.no_commands(2)
    start_walk = none.__class__(**{**vars(none), "start": jnp.array([True, False]), "clip": jnp.array([1, 2], jnp.int32),
                                   "priority": jnp.array([1.0, 2.0]), "fade_in": jnp.zeros(2), "fade_out": jnp.full(2, 0.3)})
    start_punch = none.__class__(**{**vars(start_walk), "start": jnp.array([False, True])})
    step = jax.jit(E.frame_step)
    st_e = st
    for k in range(40):
        cmd = start_walk if k == 0 else start_punch if k == 15 else none
        st, fr = step(st, cmd, arrays, prm, tau0, jnp.float32(0.02), jnp.float32(1.0))
        with jax.disable_jit(), jax.numpy_dtype_promotion("standard"):  # eager ops on Python IntEnums
            st_e, fr_e = E.frame_step(st_e, cmd, arrays, prm, tau0, jnp.float32(0.02), jnp.float32(1.0))
        for a, b in zip(jax.tree_util.tree_leaves((st, fr)), jax.tree_util.tree_leaves((st_e, fr_e))):
            np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), atol=1e-6)


@settings(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data())
def test_engine_matches_reference_with_join_vote(data):
    """``join_vote=True``: the engine and the float64 reference agree (as test_oracle checks
    for the default); only frames with a float32/float64 boundary tie are forgiven."""
    lib = data.draw(libraries())
    sched = data.draw(schedules(lib))
    problems, _ = compare(lib, sched, data.draw(st.sampled_from([2, 5])), join_vote=True)
    assert not problems, f"{problems}\n{lib!r}\n{sched}"
