"""The JAX engine against the plain-Python float64 reference (tests/reference.py).

`synchronize` (the crowd engine's frame step for one character, float32) and
`ref_synchronize` (scalar, event-driven, float64, written separately from the spec) must
give identical element tables, supports, holds, releases, step durations and joins on
random schedules, and the same frames to float32 noise. The compiled CPU frame
(``Crowd(backend="cpu")``, where it is available) plays every schedule too, and its frames
are held to the same frame checks against the reference.

One difference is allowed, and only where it can be named: float32 and float64 can put a
step boundary that lies within ``TIE`` of a frame's end on different sides of it, so that
one frame shows the step before the boundary in one and the step after it in the other.
Such a frame (a *tie frame*: a reference boundary within ``TIE`` of its end) is forgiven
alone, and every other frame is still compared. Steps that open at or after
the last frame's end (less 1e-6 s) are not compared (whether a step opens at the very end
of the run is such a tie, with no frame to show it). Everything discrete is compared exactly.
"""

import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from reference import ref_synchronize
from strategies import libraries, schedules

import crowdsync as cs
from crowdsync._engine import fast as F
from crowdsync._engine import state as S
from crowdsync._engine import timeline as T

# Frame ends k / FPS never fall on the strategies' round times: the nearest multiple of
# 0.05 s (the durations' grid, and 0.25 s idle steps) is 1.6e-4 s away within 10 s (31 fps
# put frame ends on every whole second, where 20 steps of 0.05 s end).
FPS = 30.7
DURATION = 5.0
N_FRAMES = int(np.ceil(DURATION * FPS - 1e-9))
TIE = 1e-5  # s: how near a frame's end a boundary must be for float32/float64 to straddle it
STEP_END = N_FRAMES / FPS - 1e-6  # steps opening at or after the last frame's end are not compared
TIME_TOL = 1e-4  # s: float32 noise on step starts, durations and join times
FRAME_TOL = 2e-4  # float32 noise on motion times (s) and weights


def _as_dicts(sched):
    out = []
    for c in sched:
        if isinstance(c, cs.Start):
            out.append(dict(kind="start", t=c.t, slot=c.slot, clip=c.clip, priority=c.priority,
                            fade_in=c.fade_in, fade_out=c.fade_out, entry=c.entry))
        elif isinstance(c, cs.Stop):
            out.append(dict(kind="stop", t=c.t, slot=c.slot, fade_out=c.fade_out))
        else:
            out.append(dict(kind="reset", t=c.t))
    return out


def tie_frames(boundaries, n_frames, fps=FPS):
    """Frames (reported at their end ``(f + 1) / fps``) with a boundary within ``TIE`` of their end."""
    ends = np.arange(1, n_frames + 1) / fps
    b = np.asarray(boundaries, np.float64)
    if b.size == 0:
        return set()
    near = np.abs(ends[:, None] - b[None, :]).min(1)
    return {int(f) for f in np.flatnonzero(near < TIE)}


def fast_frames(lib, sched, window, slots=4, fps=FPS, **kw):
    """The schedule's frames on the compiled CPU frame (None where it is not available):
    the command arrays ``synchronize`` builds, played by ``Crowd(backend="cpu").run``."""
    if not F.available():  # (raises BuildError under CROWDSYNC_REQUIRE_FAST=1)
        return None
    crowd = cs.Crowd(lib, 1, slots=slots, window=window, backend="cpu", **kw)
    n_frames = int(np.ceil(DURATION * fps - 1e-9))
    cmds = [T._coerce(c, i) for i, c in enumerate(sched)]
    arrays, _, _ = T._command_arrays(lib, cmds, crowd.config.slots, fps, DURATION, n_frames)
    batch = S.Commands(**{k: jnp.asarray(v[:, None]) for k, v in arrays.items()})
    _, fr = crowd.run(crowd.init(), batch, dt=1.0 / fps)
    return {k: np.asarray(getattr(fr, k))[:, 0] for k in ("support", "clip", "motion_time", "weight")}


def frame_problems(lib, ra, fr, ties):
    """``(problems, forgiven)`` of frames ``fr`` (support, clip, motion_time, weight) against
    the reference's: support and clips exactly, motion times and weights to float32 noise;
    a tie frame is forgiven alone."""
    problems, forgiven = [], set()
    tau_ref = np.nan_to_num(ra["frames.tau"], nan=0.0)
    err = np.abs(np.where(fr["clip"] >= 0, fr["motion_time"] - tau_ref, 0.0))
    for f, i in zip(*np.nonzero(err > FRAME_TOL)):  # modulo the cycle for cyclic clips
        c = lib.clips[fr["clip"][f, i]]
        if c.cyclic:
            err[f, i] = abs((fr["motion_time"][f, i] - tau_ref[f, i] + c.total / 2) % c.total - c.total / 2)
    frame_bad = {
        "support": ra["frames.support"] != fr["support"],
        "clip": (ra["frames.clip"] != fr["clip"]).any(1),
        "motion time": (err > FRAME_TOL).any(1),
        "weights": (np.abs(ra["frames.weight"] - fr["weight"]) > FRAME_TOL).any(1),
    }
    for f in range(fr["support"].shape[0]):
        bad = [name for name, m in frame_bad.items() if m[f]]
        if not bad:
            continue
        if f in ties:
            forgiven.add(f)
        else:
            problems.append(f"frame {f}: {', '.join(bad)} differ")
    return problems, forgiven


def compare(lib, sched, window, **kw):
    """``(problems, forgiven)``: every mismatch that is not a tie, and the tie frames forgiven."""
    tl = cs.synchronize(lib, sched, duration=DURATION, fps=FPS, window=window, **kw)
    ref = ref_synchronize(list(lib.clips), _as_dicts(sched), duration=DURATION, fps=FPS, window=window, **kw)
    ra = ref.arrays()
    problems = []
    start_ref = np.asarray([r["t_real"] for r in ref.steps])
    dur_ref = np.asarray([r["D"] for r in ref.steps])
    fin_ref = np.asarray([r["finished"] for r in ref.steps])
    s_ref = int((start_ref < STEP_END).sum())
    s_eng = int((tl.step_start < STEP_END).sum())
    if s_ref != s_eng:
        problems.append(f"{s_eng} steps open before {STEP_END} vs reference {s_ref}")
    for s in range(min(s_ref, s_eng)):
        checks = (
            ("start", abs(start_ref[s] - tl.step_start[s]) <= TIME_TOL),
            ("elements", np.array_equal(ra["steps.element"][s], tl.step_element[s])),
            ("clips", np.array_equal(ra["steps.clip"][s], tl.step_clip[s])),
            ("support", int(ra["steps.support"][s]) == int(tl.step_support[s])),
            ("holds", np.array_equal(np.asarray(ra["steps.held"][s], bool), tl.step_held[s])),
            ("releases", np.array_equal(np.asarray(ra["steps.released"][s], bool), tl.step_released[s])),
            # (whether the last step compared ended before the run's end is the end's tie)
            ("finished", bool(fin_ref[s]) == bool(tl.step_finished[s]) or s == min(s_ref, s_eng) - 1),
            ("duration", not (fin_ref[s] and tl.step_finished[s])
             or abs(dur_ref[s] - tl.step_duration[s]) <= TIME_TOL))
        bad = [name for name, ok in checks if not ok]
        if bad:  # discrete from here on: the rest of the timeline follows from this step
            problems.append(f"step {s}: {', '.join(bad)} differ: elements {tl.step_element[s]} vs "
                            f"reference {ra['steps.element'][s]}, start {tl.step_start[s]:.7f} vs {start_ref[s]:.7f}")
            break
    # Frames: support and clips exactly, motion times and weights to float32 noise; a tie
    # frame is forgiven alone. The compiled CPU frame plays the same schedule (without step
    # records: its frames only) and is held to the same checks.
    n_frames = tl.support.shape[0]
    ties = tie_frames(start_ref[1:], n_frames)
    eng = {"support": tl.support, "clip": tl.clip, "motion_time": tl.motion_time, "weight": tl.weight}
    bad, forgiven = frame_problems(lib, ra, eng, ties)
    problems += bad
    fast = fast_frames(lib, sched, window, **kw)
    if fast is not None:
        bad, forgiven_fast = frame_problems(lib, ra, fast, ties)
        problems += [f"fast path: {b}" for b in bad]
        forgiven |= forgiven_fast
    # Commands: joins and drops.
    ref_cmds = {r["index"]: r for r in ref.commands}
    for r in tl.commands:
        if not isinstance(r.command, cs.Start):
            continue
        rr = ref_cmds[r.index]
        if (rr["join_time"] is None) != (r.join_time is None):
            problems.append(f"command {r.index}: joined {r.join_time} vs reference {rr['join_time']}")
        elif r.join_time is not None and abs(rr["join_time"] - r.join_time) > TIME_TOL:
            problems.append(f"command {r.index}: join time {r.join_time} vs {rr['join_time']}")
        if bool(rr["dropped"]) != bool(r.dropped):
            problems.append(f"command {r.index}: dropped {r.dropped} vs reference {rr['dropped']}")
    return problems, sorted(forgiven)


TIES = {"examples": 0, "forgiven_examples": 0, "forgiven_frames": 0, "frames": 0}


@settings(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data())
def test_engine_matches_reference(data):
    lib = data.draw(libraries())
    sched = data.draw(schedules(lib))
    window = data.draw(st.sampled_from([2, 5]))
    problems, forgiven = compare(lib, sched, window)
    assert not problems, f"{problems}\n{lib!r}\n{sched}\nwindow={window}"
    TIES["examples"] += 1
    TIES["frames"] += N_FRAMES
    TIES["forgiven_frames"] += len(forgiven)
    TIES["forgiven_examples"] += bool(forgiven)


def test_boundary_ties_are_rare():
    """At most 5 % of the examples have a forgiven tie frame (runs the sample if not run yet)."""
    if TIES["examples"] == 0:
        test_engine_matches_reference()
    assert TIES["examples"] > 0
    print(f"boundary ties: {TIES}")  # (shown with -rA or -s)
    assert TIES["forgiven_examples"] <= 0.05 * TIES["examples"], TIES


def test_engine_matches_reference_on_busy_walk_run_schedule():
    lib, sched = _busy_walk_run()
    assert compare(lib, sched, 5) == ([], [])


# The compiled CPU frame alone against the reference, over the parameters the test above
# holds at their defaults: slots 1-16, window 2-9, the frame rate (dt), idle_step,
# min_step, tension, max_start_delay, join_vote and join_rate. The C++ compiles nothing per shape (a
# new slot count or window only re-traces the small scan around the custom call), so this
# sweeps shapes the XLA comparisons cannot afford. Frame rates avoid the schedules' round
# times as FPS does (30.7, 61.3 and 13.3 fps: frame ends at least 1e-4 s from the 0.05 s grid).
PARAMETERS = dict(
    slots=st.sampled_from([1, 2, 3, 4, 16]), window=st.integers(2, 9), fps=st.sampled_from([FPS, 61.3, 13.3]),
    idle_step=st.sampled_from([0.25, 0.1, 0.6]), min_step=st.sampled_from([0.02, 0.001, 0.12, 0.35]),
    tension=st.sampled_from([0.0, 0.5, 0.9]), max_start_delay=st.sampled_from([16, None, 0, 1, 3]),
    join_vote=st.booleans(), join_rate=st.sampled_from([1.5, None, 1.0, 2.0]))


@settings(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data(), **PARAMETERS)
@example(data=None, slots=4, window=5, fps=FPS, idle_step=0.25, min_step=0.35, tension=0.0, max_start_delay=16,
         join_vote=False, join_rate=1.5)
def test_fast_path_matches_reference_over_parameters(data, slots, window, fps, idle_step, min_step, tension,
                                                     max_start_delay, join_vote, join_rate):
    if not F.available():  # (raises BuildError under CROWDSYNC_REQUIRE_FAST=1)
        pytest.skip(f"the compiled CPU frame is not available: {F.reason()}")
    if data is None:  # min_step above every element: each step is clamped (the walk/run schedule)
        lib, sched = _busy_walk_run()
    else:
        lib = data.draw(libraries())
        sched = data.draw(schedules(lib, slots=slots))
    kw = dict(idle_step=idle_step, min_step=min_step, tension=tension, max_start_delay=max_start_delay,
              join_vote=join_vote, join_rate=join_rate)
    ref = ref_synchronize(list(lib.clips), _as_dicts(sched), duration=DURATION, fps=fps, window=window,
                          slots=slots, **kw)
    fast = fast_frames(lib, sched, window, slots=slots, fps=fps, **kw)
    starts = np.asarray([r["t_real"] for r in ref.steps])
    ties = tie_frames(starts[1:], fast["support"].shape[0], fps)
    problems, _ = frame_problems(lib, ref.arrays(), fast, ties)
    assert not problems, f"{problems[:3]}\n{lib!r}\n{sched}\nslots={slots} window={window} fps={fps} {kw}"


def _busy_walk_run():
    walk = cs.make_clip("walk", ["RS", "DS", "LS", "DS"], [0.41, 0.13, 0.43, 0.12], cyclic=True)
    run = cs.make_clip("run", ["LS", "FL", "RS", "FL"], [0.26, 0.09, 0.24, 0.11], cyclic=True)
    jump = cs.make_clip("jump", ["DS", "FL", "DS"], [0.31, 0.37, 0.29], cyclic=False)
    hop = cs.make_clip("hop", ["FL", "LS"], [0.2, 0.27], cyclic=True)
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    lib = cs.ClipLibrary([idle, walk, run, jump, hop], capacity=6, max_length=12, neutral="idle")
    sched = [cs.Start(0.0, 0, 1, priority=1.0, fade_in=0.3), cs.Start(0.7, 1, 2, priority=2.0, fade_in=0.4),
             cs.Start(1.3, 2, 4, priority=3.0, fade_in=0.1, fade_out=0.2), cs.Stop(1.9, 2),
             cs.Start(2.2, 3, 3, priority=4.0, fade_out=0.1), cs.Stop(3.0, 1, fade_out=0.5),
             cs.Start(3.3, 2, 2, priority=1.5, entry="best"), cs.Stop(4.2, 0)]
    return lib, sched


def _fast_against_reference(lib, sched, window=5, **kw):
    """The compiled CPU frame's frames against the reference's (support, clips, times, weights)."""
    if not F.available():  # (raises BuildError under CROWDSYNC_REQUIRE_FAST=1)
        pytest.skip(f"the compiled CPU frame is not available: {F.reason()}")
    ref = ref_synchronize(list(lib.clips), _as_dicts(sched), duration=DURATION, fps=FPS, window=window, **kw)
    fast = fast_frames(lib, sched, window, **kw)
    ties = tie_frames(np.asarray([r["t_real"] for r in ref.steps])[1:], fast["support"].shape[0])
    return frame_problems(lib, ref.arrays(), fast, ties)[0], ref


def test_rule_2_ties_go_to_the_lower_slot():
    # Two walks of equal priority, cycles of 4 and 3 elements: their feet drift apart and
    # rule 1 fails again and again; rule 2's constraint is the first slot's foot (the
    # first maximum), so the second slot holds.
    walk4 = cs.make_clip("walk4", ["RS", "DS", "LS", "DS"], [0.3, 0.1, 0.3, 0.1], cyclic=True)
    walk3 = cs.make_clip("walk3", ["LS", "DS", "RS"], [0.25, 0.1, 0.25], cyclic=True)
    lib = cs.ClipLibrary([cs.make_clip("idle", ["DS"], [1.0], cyclic=True), walk4, walk3],
                         capacity=6, max_length=12, neutral="idle")
    sched = [cs.Start(0.0, 0, 1, priority=1.0, fade_in=0.0), cs.Start(0.2, 1, 2, priority=1.0, fade_in=0.0)]
    problems, ref = _fast_against_reference(lib, sched)
    assert not problems, problems[:3]
    held = np.asarray(ref.arrays()["steps.held"], bool)
    assert held[:, 1].any(), "rule 2 never held the second slot"
    assert compare(lib, sched, 5)[0] == []


def test_a_leaver_stays_while_its_flight_keeps_row_1_compatible():
    # A flight (FL absorbs RS + LS) holds two walks in opposite phase together: every
    # other row is RS + LS. Stopped, the flight becomes leaving; it leaves rows 0 and 1
    # only once both stay compatible without it (row 0 alone is not enough), while the
    # rows planned after it resynchronize the walks (rule 2 holds one).
    fly = cs.make_clip("fly", ["FL"], [0.5], cyclic=True)
    walk = cs.make_clip("walk", ["RS", "DS", "LS", "DS"], [0.3, 0.1, 0.3, 0.1], cyclic=True)
    klaw = cs.make_clip("klaw", ["LS", "DS", "RS", "DS"], [0.3, 0.1, 0.3, 0.1], cyclic=True)
    lib = cs.ClipLibrary([cs.make_clip("idle", ["DS"], [1.0], cyclic=True), fly, walk, klaw],
                         capacity=6, max_length=12, neutral="idle")
    for stop in (1.5, 1.7, 2.0, 2.3):
        sched = [cs.Start(0.0, 0, 1, priority=3.0, fade_in=0.0),
                 cs.Start(0.1, 1, 2, priority=1.0, fade_in=0.0, entry="first"),
                 cs.Start(0.1, 2, 3, priority=2.0, fade_in=0.0, entry="first"), cs.Stop(stop, 0, fade_out=0.0)]
        problems, ref = _fast_against_reference(lib, sched)
        assert not problems, (stop, problems[:3])
        support = np.asarray(ref.arrays()["frames.support"])
        assert (support[:40] == int(cs.Phase.FL)).all() and (support[-20:] != int(cs.Phase.FL)).any()
        assert not (support == int(cs.Phase.ERR)).any()
