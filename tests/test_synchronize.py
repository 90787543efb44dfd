"""synchronize: the paper's examples and the algorithm's invariants (SPEC §4–§6)."""

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import crowdsync as cs
from crowdsync import Phase

from checks import check_timeline
from compiles import no_compiles
from strategies import libraries, schedules

DS, RS, LS, FL, ERR = (int(p) for p in Phase)


def _fig8_library():
    walk = cs.make_clip("walk", ["DS", "RS", "DS", "LS"], [0.25] * 4, cyclic=True)
    hop = cs.make_clip("hop", ["FL", "LS"], [0.25, 0.25], cyclic=True)
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    return cs.ClipLibrary([idle, walk, hop], neutral="idle", capacity=6, max_length=6)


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
    lib = cs.ClipLibrary([idle, walk, run], neutral="idle")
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
    lib = cs.ClipLibrary([idle, walk, stand_r], neutral="idle")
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
    lib = cs.ClipLibrary([idle, walk, hop_r], neutral="idle")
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
    lib = cs.ClipLibrary(clips, capacity=6, max_length=12, neutral="idle")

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
