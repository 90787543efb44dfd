"""The compiled CPU frame against the XLA engine, bit for bit, over the engine's parameters.

tests/test_fast.py and tests/test_fast_engine.py hold slots 4, window 5 (and 9), dt 1/60
and idle_step / min_step at their defaults; here every example draws them: dt, idle_step,
min_step, tension, max_start_delay, join_vote, join_rate, a living population (alive masks, spawns,
despawns), rates (bad ones too: zero, negative, infinite, NaN), in a few fixed shape
buckets (slots, window) so that the XLA engine compiles once per bucket (the parameters
are traced; the C++ compiles nothing per shape). A coverage check at the end asserts the
examples reached every planner row state and every flag.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from test_fast import CAPACITY, MAX_LEN, clips, random_commands
from test_fast_engine import _bit_identical

import crowdsync as cs
from crowdsync._engine import crowd as C
from crowdsync._engine import fast as F
from crowdsync._engine.codes import SlotStatus

N, FRAMES = 16, 48
# (slots, window): one XLA compile each. The widest is 16 slots (the most there are) with the
# shortest window: the XLA engine compiles for about 2.8 min of CPU there (4 min at window 9;
# 34 s at 4 slots, window 5); two bytes of window bits are tests/test_fast_engine.py's.
BUCKETS = [(1, 2), (3, 4), (16, 2)]
BAD_RATES = np.array([0.0, -1.0, np.inf, np.nan, 1e4, 1e-5], np.float32)
REACHED: dict[str, int] = {}


@pytest.fixture(scope="module", autouse=True)
def _compiled_frame():
    """Skips where the compiled frame is not available; fails under CROWDSYNC_REQUIRE_FAST=1."""
    if not F.available():
        pytest.skip(f"the compiled CPU frame is not available: {F.reason()}")


@st.composite
def libraries(draw):
    k = draw(st.integers(1, CAPACITY - 3))  # + idle and up to two fixed clips: at most CAPACITY
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    fixed = [cs.make_clip("walk", ["RS", "DS", "LS", "DS"], [0.3, 0.1, 0.3, 0.1], cyclic=True),
             cs.make_clip("hop", ["LS", "FL", "LS"], [0.2, 0.1, 0.2], cyclic=False)]
    drawn = [draw(clips(f"c{i}")) for i in range(k)]
    return cs.ClipLibrary([idle] + fixed[:draw(st.integers(0, 2))] + drawn, capacity=CAPACITY, max_length=MAX_LEN,
                          neutral=draw(st.sampled_from(["idle", None])))


PARAMETERS = dict(
    dt=st.sampled_from([1 / 60, 1 / 24, 1 / 144, 0.1]), idle_step=st.sampled_from([0.25, 0.1, 0.6]),
    min_step=st.sampled_from([0.02, 0.001, 0.1, 0.3]),  # 0.1: steps of exactly min_step (not clamped)
    tension=st.sampled_from([0.0, 0.5, 0.9]),
    max_start_delay=st.sampled_from([16, None, 0, 1, 3]), join_vote=st.booleans(),
    join_rate=st.sampled_from([1.5, None, 1.0, 2.0]))


def play(lib, slots, window, seed, density, alive, rates, dt, **kw):
    rng = np.random.default_rng(seed)
    kw = dict(slots=slots, window=window, **kw)
    cmds = random_commands(cs.Crowd(lib, N, backend="xla", **kw), rng, FRAMES, density, population=alive < 1)
    rate = rng.uniform(*rates, N).astype(np.float32)
    mask = rng.random(N) < alive
    out = {}
    for backend in ("xla", "cpu"):
        crowd = cs.Crowd(lib, N, backend=backend, **kw)
        assert crowd.fast == (backend == "cpu")
        out[backend] = crowd.run(crowd.init(alive=mask), cmds, dt, rate)
    return out


def _reached(out):
    s, f = out["xla"]
    present, adv, released = (np.asarray(x) for x in (s.present, s.adv, s.released))
    status = np.asarray(f.status)
    seen = {
        "rule 3 release": bool(np.asarray(f.released).any()), "held row": bool((present & ~adv & ~released).any()),
        "clamped": bool(np.asarray(f.clamped).any()), "overflow": bool(np.asarray(f.overflow).any()),
        "cut": bool(np.asarray(f.cut).any()), "stop ignored": bool(np.asarray(f.stop_ignored).any()),
        "dropped": bool(np.asarray(f.dropped).any()),
        "pending": bool((status == SlotStatus.PENDING).any()), "stopping": bool((status == SlotStatus.STOPPING).any()),
        "dead": bool((np.asarray(f.clip) == -1).all(-1).any()),
    }
    # (A slot is LEAVING at a frame's end only while a leave waits, which these examples never
    # show: tests/test_oracle.py's test_a_leaver_stays_while_its_flight_keeps_row_1_compatible
    # holds that state.)
    for name, hit in seen.items():
        REACHED[name] = REACHED.get(name, 0) + hit


DRAWS = dict(lib=st.none() | libraries(), seed=st.integers(0, 2**31 - 1), density=st.sampled_from([0.05, 0.2, 0.5]),
             alive=st.sampled_from([1.0, 0.5, 0.25]),
             rates=st.sampled_from([(1.0, 1.0), (0.25, 4.0), (10.0, 60.0), (1e-3, 1e-2)]), **PARAMETERS)
# The default library, seed 0: a rule 3 release and a held row in every bucket of slots
# (the drawn examples are few, and the coverage check below must not hang on their luck).
REACHES = dict(lib=None, seed=0, density=0.5, alive=1.0, rates=(0.25, 4.0), dt=1 / 60, idle_step=0.25,
               min_step=0.02, tension=0.0, max_start_delay=16, join_vote=False, join_rate=1.5)


def over_parameters(slots, window, lib, seed, density, alive, rates, dt, idle_step, min_step, tension,
                    max_start_delay, join_vote, join_rate):
    if lib is None:
        lib = cs.ClipLibrary([cs.make_clip("idle", ["DS"], [1.0], cyclic=True),
                              cs.make_clip("walk", ["RS", "DS", "LS", "DS"], [0.3, 0.1, 0.3, 0.1], cyclic=True),
                              cs.make_clip("run", ["LS", "FL", "RS", "FL"], [0.2, 0.1, 0.2, 0.1], cyclic=True),
                              cs.make_clip("hop", ["LS", "FL", "LS"], [0.2, 0.1, 0.2], cyclic=False),
                              cs.make_clip("wave", ["DS", "RS"], [0.4, 0.03], cyclic=False)],
                             capacity=CAPACITY, max_length=MAX_LEN, neutral="idle")
    out = play(lib, slots, window, seed, density, alive, rates, dt, idle_step=idle_step, min_step=min_step,
               tension=tension, max_start_delay=max_start_delay, join_vote=join_vote, join_rate=join_rate)
    _reached(out)
    _bit_identical(out)


# The first example of a bucket compiles its XLA engine; the next ones reuse it (about 10 s
# an example at 16 slots), so the widest bucket draws a third as many (the explore profile
# draws more of each).
@pytest.mark.parametrize("slots, window", BUCKETS[:2], ids=[f"A{a}-w{w}" for a, w in BUCKETS[:2]])
@settings(deadline=None, max_examples=max(6, settings.default.max_examples // 10))
@given(**DRAWS)
@example(**REACHES)
def test_fast_frame_is_the_xla_engine_over_parameters(slots, window, lib, seed, density, alive, rates, dt,
                                                      idle_step, min_step, tension, max_start_delay, join_vote,
                                                      join_rate):
    over_parameters(slots, window, lib, seed, density, alive, rates, dt, idle_step, min_step, tension,
                    max_start_delay, join_vote, join_rate)


@settings(deadline=None, max_examples=max(3, settings.default.max_examples // 30))
@given(**DRAWS)
@example(**REACHES)
def test_fast_frame_is_the_xla_engine_over_parameters_at_16_slots(lib, seed, density, alive, rates, dt, idle_step,
                                                                  min_step, tension, max_start_delay, join_vote,
                                                                  join_rate):
    over_parameters(*BUCKETS[2], lib, seed, density, alive, rates, dt, idle_step, min_step, tension,
                    max_start_delay, join_vote, join_rate)


def test_the_examples_reach_every_row_state_and_flag():
    """Over the examples above (run here if not yet): every planner row state and flag."""
    if not REACHED:
        for slots, window in BUCKETS[:2]:
            test_fast_frame_is_the_xla_engine_over_parameters(slots, window)
        test_fast_frame_is_the_xla_engine_over_parameters_at_16_slots()
    print(f"reached: {REACHED}")
    missing = [name for name, hits in REACHED.items() if hits == 0]
    assert not missing, f"no example reached {missing}: {REACHED}"


def test_bad_rates_inside_jit_are_clamped_alike():
    # Crowd.step refuses a bad rate on the host; inside jit (a rate computed on the device)
    # both engines clamp it (NaN -> 1, else into [1e-3, 1e3]) and flag rate_clamped.
    lib = cs.ClipLibrary([cs.make_clip("idle", ["DS"], [1.0], cyclic=True),
                          cs.make_clip("walk", ["RS", "DS", "LS", "DS"], [0.3, 0.1, 0.3, 0.1], cyclic=True)],
                         capacity=CAPACITY, max_length=MAX_LEN, neutral="idle")
    n = len(BAD_RATES) + 2
    rate = np.concatenate([BAD_RATES, [1.0, 2.0]]).astype(np.float32)
    out = {}
    for backend in ("xla", "cpu"):
        crowd = cs.Crowd(lib, n, backend=backend)
        state = crowd.init()
        frames = []
        for k in range(12):
            cmds = crowd.commands(start=np.eye(n, 4, dtype=bool) if k == 0 else False, clip="walk")
            state, fr = C._crowd_step(lib.arrays, crowd._params(), crowd.clip_tau0, state, cmds, np.float32(0.05),
                                      jax.device_put(rate), buffer=crowd.buffer, chunk=crowd.chunk,
                                      fast=crowd.fast)
            frames.append(fr)
        out[backend] = (state, jax.tree_util.tree_map(lambda *x: np.stack(x), *frames))
    f_c = out["cpu"][1]
    assert np.asarray(f_c.rate_clamped)[:, :len(BAD_RATES) - 2].all()  # 0, -1, inf, NaN (1e4, 1e-5 are fine)
    assert not np.asarray(f_c.rate_clamped)[:, len(BAD_RATES) - 2:].any()
    assert np.asarray(f_c.rate)[0, 2] == np.float32(1e3)  # inf clamped to the top
    _bit_identical(out)
