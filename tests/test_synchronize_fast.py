"""synchronize on the compiled CPU frame: the same timeline as the XLA engine, every field.

``synchronize(backend="auto")`` records one character's schedule on the compiled frame
(``fast.run_recorded``: the C++ frame with its recording fields and step records, frame by
frame through ctypes, nothing compiled); ``backend="xla"`` replays it through the XLA
engine's recording scan, the reference. Every field of the two timelines must be equal:
the arrays bit for bit (dtype and shape too), the flags, the command results.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from compiles import compiles
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from strategies import CAPACITY, MAX_LEN, libraries, schedules

import crowdsync as cs
from crowdsync._engine import fast as F

pytestmark = pytest.mark.skipif(not F.required() and not cs.fast_path_available(),
                                reason="the compiled CPU frame is not available")


def assert_same_timeline(a: cs.Timeline, b: cs.Timeline):
    """Every field of ``a`` equals ``b``'s (arrays bit for bit, NaN equal to NaN)."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert (x.dtype, x.shape) == (y.dtype, y.shape), f"{f.name}: {x.dtype}{x.shape} vs {y.dtype}{y.shape}"
            np.testing.assert_array_equal(x, y, err_msg=f.name, strict=True)
            if x.dtype.kind == "f":  # the bits too (-0.0 against +0.0)
                assert np.array_equal(x.view(f"u{x.itemsize}"), y.view(f"u{y.itemsize}")), f.name
        elif isinstance(x, dict):
            assert x.keys() == y.keys(), f.name
            for k in x:
                np.testing.assert_array_equal(x[k], y[k], err_msg=f"{f.name}.{k}", strict=True)
        else:
            assert x == y, f"{f.name}: {x!r} vs {y!r}"


_mk = cs.make_clip
# Clips whose cycles (4, 2, 3, 5 steps, a one-shot) meet foot against foot, so the planner
# needs rule 2 (holds); the property tests' shapes (tests/strategies.py), one compiled scan.
LIB = cs.ClipLibrary([_mk("idle", ["DS"], [1.0], cyclic=True),
                      _mk("walk", ["DS", "RS", "DS", "LS"], [0.25] * 4, cyclic=True),
                      _mk("hop", ["FL", "LS"], [0.25, 0.2], cyclic=True),
                      _mk("tri", ["RS", "FL", "LS"], [0.3, 0.1, 0.3], cyclic=True),
                      _mk("five", ["LS", "DS", "RS", "DS", "RS"], [0.3, 0.1, 0.2, 0.1, 0.2], cyclic=True),
                      _mk("leap", ["DS", "FL", "RS"], [0.2, 0.3, 0.2], cyclic=False)],
                     capacity=CAPACITY, max_length=MAX_LEN, neutral="idle")

# Schedules that reach the planner's rules 1 and 2, leaves, resets, cuts, ignored stops,
# busy slots, a one-shot ending, mid-step and step-start joins.
SCHEDULES = {
    "holds_and_reset": [cs.Start(0.0, 0, "walk", priority=1.0, fade_in=0.0),
                        cs.Start(0.55, 1, "hop", priority=2.0, fade_in=0.0), cs.Start(0.9, 2, "tri", priority=0.5),
                        cs.Start(1.0, 3, "five", priority=3.0, entry="best"), cs.Stop(1.8, 1), cs.Reset(2.4),
                        cs.Start(2.5, 0, "leap"), cs.Start(2.6, 1, "walk", entry="same"), cs.Stop(3.2, 0)],
    "busy_and_pending": [cs.Start(0.0, 0, "hop", fade_in=0.0), cs.Start(0.01, 0, "walk"),
                         cs.Start(0.3, 1, "walk", priority=2.0, fade_in=0.0), cs.Start(0.3, 2, "five", priority=1.5),
                         cs.Stop(0.35, 2), cs.Start(0.7, 3, "tri", priority=1.5, entry="first"),
                         cs.Stop(1.5, 0, fade_out=0.0), cs.Start(1.6, 0, "leap", priority=4.0), cs.Stop(2.5, 1),
                         cs.Reset(3.0), cs.Start(3.0, 2, "tri", fade_in=0.0, fade_out=0.0), cs.Stop(3.5, 2, fade_out=0.0)],
}
PARAMS = [dict(), dict(join_vote=True, min_step=0.15, rate=1.3), dict(max_start_delay=0, tension=0.5, fps=50.0),
          dict(idle_step=0.05, max_start_delay=None, rate=0.7, fps=30.0)]


@pytest.mark.parametrize("params", PARAMS, ids=["defaults", "join_vote", "delay0_tension", "idle"])
@pytest.mark.parametrize("name", sorted(SCHEDULES))
def test_the_compiled_timeline_is_the_xla_engines(name, params):
    kw = dict(duration=4.5, **params)
    fast = cs.synchronize(LIB, SCHEDULES[name], backend="cpu", **kw)
    xla = cs.synchronize(LIB, SCHEDULES[name], backend="xla", **kw)
    assert fast.num_steps > 8
    assert_same_timeline(fast, xla)
    auto = cs.synchronize(LIB, SCHEDULES[name], **kw)
    assert_same_timeline(auto, xla)


def test_the_schedules_reach_the_planners_rules():
    """The schedules above are not trivial: rules 1 and 2, cuts, resets, busy slots occur."""
    tls = [cs.synchronize(LIB, s, duration=4.5) for s in SCHEDULES.values()]
    rules = set().union(*(set(np.unique(t.step_rule).tolist()) for t in tls))
    assert {1, 2} <= rules, rules
    assert any(t.step_cut.any() for t in tls) and any(t.step_reset.any() for t in tls)
    reasons = {r.reason for t in tls for r in t.commands}
    assert {"slot busy", "nothing to stop"} <= reasons, reasons


def test_two_slots_window_two_over_a_long_run():
    """Other shapes (2 slots, window 2) and more frames than one XLA chunk (240)."""
    sched = [cs.Start(0.0, 0, "walk"), cs.Start(1.0, 1, "hop", priority=2.0), cs.Stop(2.0, 1),
             cs.Start(3.0, 1, "tri"), cs.Reset(4.5), cs.Start(4.6, 0, "leap"), cs.Start(4.7, 1, "five")]
    kw = dict(duration=6.0, max_actions=2, window=2)
    assert_same_timeline(cs.synchronize(LIB, sched, backend="cpu", **kw), cs.synchronize(LIB, sched, backend="xla", **kw))


@settings(deadline=None, max_examples=20, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data())
def test_random_libraries_and_schedules_give_the_same_timeline(data):
    """tests/strategies.py's libraries and schedules (the property tests' shapes)."""
    lib = data.draw(libraries())
    sched = data.draw(schedules(lib))
    kw = dict(duration=4.0, join_vote=data.draw(st.booleans()), min_step=data.draw(st.sampled_from([0.02, 0.1])),
              tension=data.draw(st.sampled_from([0.0, 0.4])))
    assert_same_timeline(cs.synchronize(lib, sched, backend="cpu", **kw),
                         cs.synchronize(lib, sched, backend="xla", **kw))


def test_the_compiled_timeline_compiles_no_frame():
    """The compiled path steps the frames through ctypes: no XLA frame step or scan is built,
    only ``Crowd.init``'s idle state (a few array ops and its packing), for a new shape."""
    sched = SCHEDULES["holds_and_reset"]
    with compiles() as built:
        cs.synchronize(LIB, sched, duration=4.0, max_actions=5, window=3)  # a shape nothing else uses
    init = {"broadcast_in_dim", "convert_element_type", "copy", "stack", "stage", "pack_state"}
    names = {b.removesuffix(" (backend)").removeprefix("jit(").removesuffix(")") for b in built}
    assert names <= init, sorted(names - init)


def test_backend_is_checked():
    with pytest.raises(ValueError, match="backend: 'gpu' is not one of"):
        cs.synchronize(LIB, [cs.Start(0.0, 0, "walk")], duration=1.0, backend="gpu")
