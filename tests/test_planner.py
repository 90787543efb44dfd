"""The planner's stages one by one (crowdsync/_engine/planner.py, and the engine's freeze), each
against the float64 reference's stage (tests/reference.py) from identical inputs.

Plan a step (rules 1–3), try a start over the window (first, best and same-support entry), the leave
pass, and the frozen duration of the next step (shares, votes, the vote-weighted mean).
Element indices and flags are compared exactly; durations and votes to float32 noise.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import strategies
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from reference import ref_freeze_row1, ref_leave_pass, ref_plan_row, ref_try_start

import crowdsync as cs
from crowdsync._engine import boundary as B
from crowdsync._engine import planner as pl
from crowdsync._engine import state as S
from crowdsync._engine.validate import ENTRIES

# A one-element stand on one foot and a clip that ends on a foot (rule 2 can fail: rule 3
# releases), a walk and a hop (rule 2 holds; a flight can keep two feet apart).
EXTRA = [cs.make_clip("stand_r", ["RS"], [0.3], cyclic=True),
         cs.make_clip("ends_l", ["DS", "RS", "DS", "LS"], [0.1, 0.2, 0.1, 0.3], cyclic=False),
         cs.make_clip("walk", ["DS", "RS", "DS", "LS"], [0.12, 0.4, 0.11, 0.42], cyclic=True),
         cs.make_clip("hop", ["FL", "LS"], [0.2, 0.27], cyclic=True)]


@st.composite
def libraries(draw):
    """The idle stand, the clips above and up to one random clip (the shapes of every test)."""
    k = draw(st.integers(0, strategies.CAPACITY - 1 - len(EXTRA)))
    clips = [cs.make_clip("idle", ["DS"], [1.0], cyclic=True)] + EXTRA
    clips += [draw(strategies.clips(name=f"c{i}")) for i in range(k)]
    return cs.ClipLibrary(clips, capacity=strategies.CAPACITY, max_length=strategies.MAX_LEN, neutral="idle")

A = 4
PRIORITIES = (0.0, 1.0, 2.0, 1.5)  # few values: ties (the lower slot wins) happen
REL = 2e-6  # float32 noise, relative, on durations, shares and votes
SETTINGS = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def bound(c: cs.Clip, e: int) -> int:
    """The engine's bounded index of unbounded element ``e``."""
    return e % c.length if c.cyclic else min(e, c.length)


@st.composite
def slots(draw, lib, k_rows, *, hold=True):
    """Per slot: a clip (or free), and ``k_rows`` consecutive rows of unbounded elements
    that advance by 0 or 1 (holds where ``hold``), with a few released entries."""
    clip, rows_e, rows_adv = [], [], []
    for _ in range(A):
        c = draw(st.integers(-1, len(lib) - 1))
        clip.append(c)
        if c < 0:
            rows_e.append([-1] * k_rows)
            rows_adv.append([False] * k_rows)
            continue
        n, cyclic = lib.clips[c].length, lib.clips[c].cyclic
        e = draw(st.integers(0, 3 * n) if cyclic else st.sampled_from([n, n - 1]) | st.integers(0, n))
        es, adv = [e], [True]
        for _ in range(k_rows - 1):
            step = draw(st.sampled_from([0, 1, 1])) if hold else 1
            if not cyclic:
                step = min(step, max(0, n - es[-1]))
            es.append(es[-1] + step)
            adv.append(step == 1)
        rows_e.append(es)
        rows_adv.append(adv)
    return clip, rows_e, rows_adv


def phases_of(lib, clip, rows_e):
    return np.array([[int(lib.clips[c].phases[bound(lib.clips[c], e) if lib.clips[c].cyclic
                                                else min(e, lib.clips[c].length - 1)]) if c >= 0 else 0
                      for e in es] for c, es in zip(clip, rows_e)], np.int8)


def engine_rows(lib, clip, rows_e):
    safe = [max(c, 0) for c in clip]
    return np.array([[bound(lib.clips[c], e) if c >= 0 else 0 for e in es] for c, es in zip(clip, rows_e)], np.int32), safe


# --- planning one step (rules 1-3) ----------------------------------------------------

@jax.jit
def _plan(lib, clip, priority, prev_e, part):
    n, cyclic, _ = pl.clip_info(lib, clip)
    e, adv, rel, (rule, _, _) = pl.plan_row(lib, clip, priority, prev_e, part, n, cyclic)
    return e, adv, rel, rule


@SETTINGS
@given(data=st.data())
def test_plan_row_matches_the_reference(data):
    lib = data.draw(libraries())
    clip, rows_e, _ = data.draw(slots(lib, 1))
    present = [c >= 0 for c in clip]
    part = [p and data.draw(st.booleans() | st.just(True)) for p in present]
    priority = [data.draw(st.sampled_from(PRIORITIES)) for _ in range(A)]
    prev = [es[0] for es in rows_e]
    want = ref_plan_row(list(lib.clips), clip, priority, prev, part)
    prev_b, safe = engine_rows(lib, clip, rows_e)
    e, adv, rel, rule = _plan(lib.arrays, jnp.asarray(safe, jnp.int32), jnp.asarray(priority, jnp.float32),
                              jnp.asarray(prev_b[:, 0]), jnp.asarray(part))
    if not any(part):
        assert not np.asarray(adv).any() and not np.asarray(rel).any()
        return
    assert int(rule) == want["rule"]
    event(f"rule {want['rule']}")
    for i in range(A):
        if part[i]:
            c = lib.clips[clip[i]]
            assert int(e[i]) == bound(c, want["e"][i]), (i, int(e[i]), want)
            assert bool(adv[i]) == want["adv"][i] and bool(rel[i]) == want["released"][i], (i, want)
        else:
            assert not bool(adv[i]) and not bool(rel[i])


# --- trying a start over the window ------------------------------------------------------

@jax.jit
def _entry(lib, clip, phases, present, released, new_clip, entry):
    comb = pl.row_combination(phases, present, released)
    return pl.choose_entry(lib, new_clip, entry, comb)


@SETTINGS
@given(data=st.data(), window=st.sampled_from([2, 5]))
def test_try_start_matches_the_reference(data, window):
    lib = data.draw(libraries())
    k = window + 1
    clip, rows_e, _ = data.draw(slots(lib, k))
    clip[A - 1], rows_e[A - 1] = -1, [-1] * k  # the start's slot is free
    released = [[c >= 0 and data.draw(st.sampled_from([False] * 5 + [True])) for _ in range(k)] for c in clip]
    new_clip = data.draw(st.integers(0, len(lib) - 1))
    entry = data.draw(st.sampled_from(ENTRIES if lib.clips[new_clip].cyclic else ("first", "same")))
    rows = [dict(present=[c >= 0 for c in clip[:-1]], e=[rows_e[i][r] for i in range(A - 1)],
                 released=[released[i][r] for i in range(A - 1)]) for r in range(k)]
    want = ref_try_start(list(lib.clips), clip[:-1], rows, new_clip, entry, window)
    ph = phases_of(lib, clip, rows_e)
    present = np.array([[c >= 0] * k for c in clip])
    e0, ok = _entry(lib.arrays, jnp.asarray([max(c, 0) for c in clip], jnp.int32), jnp.asarray(ph),
                    jnp.asarray(present), jnp.asarray(np.array(released)), jnp.int32(new_clip), jnp.int8(ENTRIES.index(entry)))
    assert bool(ok) == (want is not None), want
    event(f"{entry} {'joins' if want is not None else 'waits'}")
    if want is not None:
        assert int(e0) == want


# --- the leave pass ---------------------------------------------------------------------

@jax.jit
def _leave(phases, present, released, leaving):
    return pl.leave_pass(phases, present, released, leaving)


@SETTINGS
@given(data=st.data())
def test_leave_pass_matches_the_reference(data):
    lib = data.draw(libraries())
    clip, rows_e, _ = data.draw(slots(lib, 2))
    released = [[c >= 0 and data.draw(st.sampled_from([False] * 4 + [True])) for _ in range(2)] for c in clip]
    leaving = [c >= 0 and data.draw(st.booleans()) for c in clip]
    rows = [dict(present=[c >= 0 for c in clip], e=[es[r] for es in rows_e],
                 released=[released[i][r] for i in range(A)]) for r in range(2)]
    want = ref_leave_pass(list(lib.clips), clip, rows, leaving)
    ph = phases_of(lib, clip, rows_e)
    present = np.array([[c >= 0] * 2 for c in clip])
    got = _leave(jnp.asarray(ph), jnp.asarray(present), jnp.asarray(np.array(released)), jnp.asarray(leaving))
    assert [bool(x) for x in got] == want
    event(f"{sum(want)} of {sum(leaving)} leavers leave")


# --- freezing the next step's duration -------------------------------------------------------

@jax.jit
def _freeze(lib, prm, s, eff, cap, rem):
    return B.freeze_row(s, lib, prm, 1, eff, cap, rem)


STATUS = (S.ACTIVE, S.STOPPING, S.LEAVING)


@SETTINGS
@given(data=st.data(), window=st.sampled_from([2, 5]),
       steps=st.sampled_from([(0.25, 0.02), (0.25, 0.12), (0.4, 0.02)]))
def test_freeze_next_step_matches_the_reference(data, window, steps):
    idle_step, min_step = steps
    lib = data.draw(libraries())
    k = window + 1
    clip, rows_e, rows_adv = data.draw(slots(lib, k))
    status = [data.draw(st.sampled_from(STATUS)) if c >= 0 else S.FREE for c in clip]
    priority = [data.draw(st.sampled_from(PRIORITIES)) for _ in range(A)]
    rem = [data.draw(st.sampled_from([0.0, 0.03, 0.2, 0.45])) for _ in range(A)]
    eff = [data.draw(st.sampled_from([0.0, 0.25, 0.5, 1.0])) for _ in range(A)]
    cap = [data.draw(st.sampled_from([0.0, 0.4, 1.0, 2.0])) for _ in range(A)]
    vote_act = [e if st_ == S.STOPPING else min(1.0, c) for e, c, st_ in zip(eff, cap, status)]
    rows = [dict(present=[c >= 0 for c in clip], e=[es[r] for es in rows_e], adv=[ad[r] for ad in rows_adv])
            for r in range(k)]
    want = ref_freeze_row1(list(lib.clips), clip, priority, status, rows, rem, vote_act, window,
                           idle_step=idle_step, min_step=min_step)

    crowd_cfg = cs.CrowdConfig(slots=A, window=window, idle_step=idle_step, min_step=min_step)
    prm = crowd_cfg.params()
    s0 = S.init_state(A, window, prm)
    elem, safe = engine_rows(lib, clip, rows_e)
    s0 = dataclasses.replace(
        s0, clip=jnp.asarray(safe, s0.clip.dtype), status=jnp.asarray(status, s0.status.dtype),
        priority=jnp.asarray(priority, s0.priority.dtype), elem=jnp.asarray(elem, s0.elem.dtype),
        present=jnp.asarray(np.array([[c >= 0] * k for c in clip])),
        adv=jnp.asarray(np.array(rows_adv) & np.array([[c >= 0] * k for c in clip])))
    d, v, dur, voted, clamped, rem_out = _freeze(lib.arrays, prm, s0, jnp.asarray(eff, jnp.float32),
                                                 jnp.asarray(cap, jnp.float32), jnp.asarray(rem, jnp.float32))
    assert bool(voted) == want["voted"] and bool(clamped) == want["clamped"]
    event("voted" if want["voted"] else "no vote")
    event("clamped" if want["clamped"] else "not clamped")
    event("a hold shares an element" if any(rows[r]["present"][i] and not rows[r]["adv"][i]
                                            for r in range(2, k) for i in range(A)) else "no hold")
    np.testing.assert_allclose(float(dur), want["D"], rtol=REL, atol=1e-7)
    np.testing.assert_allclose(np.asarray(d, np.float64), want["d"], rtol=REL, atol=1e-7)
    np.testing.assert_allclose(np.asarray(v, np.float64), want["v"], rtol=REL, atol=1e-7)
    here = [c >= 0 for c in clip]
    np.testing.assert_allclose(np.asarray(rem_out, np.float64)[here], np.array(want["rem"])[here], rtol=REL, atol=1e-7)


@settings(deadline=None)
@given(keys=st.lists(st.sampled_from([0.0, -0.0, 1.0, -1.0, 2.5, float("nan"), float("inf"), -float("inf")]),
                     min_size=1, max_size=9),
       ints=st.lists(st.integers(-3, 3), min_size=1, max_size=9))
def test_stable_order_is_a_stable_argsort_without_a_sort(keys, ints):
    # The engine orders slots (priority, request age) by comparisons, not a sort op; it must
    # be jnp.argsort(stable=True)'s order, ties, signed zeros and NaN included.
    stable_order = pl.stable_order
    for key in (jnp.asarray(keys, jnp.float32), jnp.asarray(ints, jnp.int32)):
        want = np.asarray(jnp.argsort(key, stable=True))
        got = np.asarray(jax.jit(stable_order)(key))
        np.testing.assert_array_equal(got, want, err_msg=str(np.asarray(key)))
    hlo = jax.jit(stable_order).lower(jnp.asarray(keys, jnp.float32)).as_text()
    assert "sort" not in hlo
