"""The JAX engine against the plain-Python float64 reference (tests/reference.py).

`synchronize` (the crowd engine's frame step for one character, float32) and
`ref_synchronize` (scalar, event-driven, float64, written separately from the spec) must
give identical element tables, supports, holds and joins on random schedules. Float32
and float64 can put an event that lands within ~1e-6 s of a step boundary on different
sides of it; such schedules are detected (the two disagree on a step duration by more
than float32 noise before any discrete difference) and counted, and must stay rare.
"""

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import crowdsync as cs

from reference import ref_synchronize
from strategies import libraries, schedules

FPS = 31.0  # not a divisor of the strategies' round durations: fewer exact frame/boundary ties
DURATION = 5.0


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


def compare(lib, sched, window, **kw):
    tl = cs.synchronize(lib, sched, duration=DURATION, fps=FPS, window=window, **kw)
    ref = ref_synchronize(list(lib.clips), _as_dicts(sched), duration=DURATION, fps=FPS, window=window, **kw)
    ra = ref.arrays()
    s_ref = ra["steps.element"].shape[0]
    s_eng = tl.num_steps
    n = min(s_ref, s_eng)
    # Step starts agree while the timelines agree (float32 noise only).
    start_ref = np.asarray([r["t_real"] for r in ref.steps])
    for s in range(n):
        if abs(start_ref[s] - tl.step_start[s]) > 1e-4:
            return f"step {s} start {tl.step_start[s]} vs {start_ref[s]}"
        el_ref = ra["steps.element"][s]
        el_eng = tl.step_element[s]
        if not np.array_equal(el_ref, el_eng):
            near = np.min(np.abs(start_ref[s] - np.arange(int(DURATION * FPS) + 1) / FPS))
            return f"step {s}: elements {el_eng} vs reference {el_ref} (nearest frame {near:.2e} s)"
        if int(ra["steps.support"][s]) != int(tl.step_support[s]):
            return f"step {s}: support differs"
        if not np.array_equal(np.asarray(ra["steps.held"][s], bool), tl.step_held[s]):
            return f"step {s}: holds differ"
        if not np.array_equal(np.asarray(ra["steps.released"][s], bool), tl.step_released[s]):
            return f"step {s}: releases differ"
    if s_ref != s_eng:
        extra = tl.step_start[n] if s_eng > s_ref else start_ref[n]
        near = np.min(np.abs(extra - np.arange(int(DURATION * FPS) + 1) / FPS))
        return f"{s_eng} steps vs reference {s_ref} (nearest frame {near:.2e} s)"
    # Frames: support, phases, clips exactly; motion times and weights to float32 noise.
    bounds = start_ref[1:]
    for name, a, b in (("support", ra["frames.support"], tl.support), ("clip", ra["frames.clip"], tl.clip)):
        bad = np.flatnonzero((a != b).reshape(a.shape[0], -1).any(1))
        if bad.size:
            f = int(bad[0])
            near = np.min(np.abs(bounds - (f + 1) / FPS), initial=np.inf)
            return f"frame {f}: {name} differs (nearest frame {near:.2e} s)"
    tau_ref = np.nan_to_num(ra["frames.tau"], nan=0.0)
    played = tl.clip >= 0
    err = np.abs(np.where(played, tl.motion_time - tau_ref, 0.0))
    for i in range(err.shape[1]):  # modulo the cycle for cyclic clips
        for f in np.flatnonzero(err[:, i] > 1e-4):
            c = lib.clips[tl.clip[f, i]]
            if c.cyclic:
                err[f, i] = abs((tl.motion_time[f, i] - tau_ref[f, i] + c.total / 2) % c.total - c.total / 2)
    if err.max(initial=0) > 2e-4:
        f, i = np.unravel_index(np.argmax(err), err.shape)
        return f"motion time differs by {err.max():.2e} at frame {f} slot {i}"
    werr = np.abs(ra["frames.weight"] - tl.weight).max(1)
    if werr.max(initial=0) > 2e-4:
        f = int(np.argmax(werr))
        near = np.min(np.abs(bounds - (f + 1) / FPS), initial=np.inf)
        return f"frame {f}: weights differ by {werr[f]:.2e} (nearest frame {near:.2e} s)"
    # Commands: joins and drops.
    ref_cmds = {r["index"]: r for r in ref.commands}
    for r in tl.commands:
        if not isinstance(r.command, cs.Start):
            continue
        rr = ref_cmds[r.index]
        if (rr["join_time"] is None) != (r.join_time is None):
            return f"command {r.index}: joined {r.join_time} vs reference {rr['join_time']}"
        if r.join_time is not None and abs(rr["join_time"] - r.join_time) > 1e-4:
            return f"command {r.index}: join time {r.join_time} vs {rr['join_time']}"
    return None


def _near_tie(msg):
    return msg is not None and "nearest frame" in msg and float(msg.split("nearest frame ")[1].split()[0]) < 1e-5


TIES = {"ties": 0, "runs": 0}


@settings(max_examples=250, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data())
def test_engine_matches_reference(data):
    lib = data.draw(libraries())
    sched = data.draw(schedules(lib))
    window = data.draw(st.sampled_from([2, 5]))
    msg = compare(lib, sched, window)
    TIES["runs"] += 1
    if _near_tie(msg):
        TIES["ties"] += 1
        return  # float32 vs float64 on a boundary tie: not a disagreement of the algorithm
    assert msg is None, f"{msg}\n{lib!r}\n{sched}"


def test_boundary_ties_are_rare():
    if TIES["runs"] == 0:
        pytest.skip("runs after test_engine_matches_reference")
    assert TIES["ties"] <= 0.05 * TIES["runs"], TIES


def test_engine_matches_reference_on_busy_walk_run_schedule():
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
    assert compare(lib, sched, 5) is None
