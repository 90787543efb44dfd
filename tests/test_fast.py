"""The compiled CPU frame (crowdsync/_engine/fast) against the XLA engine, on random traffic.

Integers (clips, elements, phases, statuses, flags, footsteps, boundaries) must be
identical and floats agree within 1e-6 (absolute, or relative above 1), frame by frame
and in the final state, with starts, stops, resets, spawns and despawns, cyclic and
one-shot clips, the three entry rules, ``join_vote`` and a neutral clip.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import strategies
from hypothesis import example, given, settings
from hypothesis import strategies as st

import crowdsync as cs
from crowdsync._engine import fast as F
from crowdsync._engine import state as S
from crowdsync._engine.codes import Entry


@pytest.fixture(scope="module", autouse=True)
def _compiled_frame():
    """Skips where the compiled frame is not available; fails under CROWDSYNC_REQUIRE_FAST=1
    (``available()`` raises there, naming why)."""
    if not F.available():
        pytest.skip(f"the compiled CPU frame is not available: {F.reason()}")

N, FRAMES, CAPACITY, MAX_LEN = 24, 96, 16, 4
TOL = 1e-6


def clips(name: str):
    return strategies.clips(name, max_len=MAX_LEN, durations=(0.03, 0.1, 0.2, 0.45, 1.0), jitter=0,
                            tau0s=(0.0, 0.5))


@st.composite
def libraries(draw):
    k = draw(st.integers(1, CAPACITY - 2))
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    neutral = draw(st.sampled_from(["idle", None]))
    return cs.ClipLibrary([idle] + [draw(clips(f"c{i}")) for i in range(k)], capacity=CAPACITY,
                          max_length=MAX_LEN, neutral=neutral)


def random_commands(crowd: cs.Crowd, rng: np.random.Generator, frames: int, density: float,
                    population: bool) -> cs.Commands:
    """``frames`` random command batches (leading F axis): starts, stops, resets, spawns, despawns."""
    n, a = crowd.num_characters, crowd.config.slots
    lib = crowd.library
    big = cs.Crowd(lib, n * frames, slots=a, window=crowd.config.window, backend="xla")
    m = n * frames
    event = rng.random((m,)) < density
    slot = rng.integers(0, a, (m,))
    onehot = (np.arange(a) == slot[:, None]) & event[:, None]
    kind = rng.random((m, 1))
    clip = rng.integers(0, len(lib), (m, a))
    fades = np.array([0.0, 0.05, 0.2, 0.5])
    cyclic = np.array([c.cyclic for c in lib.clips])
    entry = rng.integers(0, 3, (m, a))
    entry = np.where((entry == Entry.BEST) & ~cyclic[clip], Entry.SAME, entry)  # "best" needs a cyclic clip
    spawn = despawn = None
    if population:
        spawn = event & (kind[:, 0] >= 0.9) & (kind[:, 0] < 0.95)
        despawn = event & (kind[:, 0] >= 0.95)
    cmds = big.commands(
        start=onehot & (kind < 0.6), clip=clip, priority=rng.choice([0.0, 1.0, 2.0], (m, a)),
        fade_in=rng.choice(fades, (m, a)), fade_out=rng.choice(fades, (m, a)),
        entry=entry, stop=onehot & (kind >= 0.6) & (kind < 0.85),
        stop_fade=rng.choice(np.array([np.nan, 0.0, 0.1]), (m, a)),
        reset=event & (kind[:, 0] >= 0.85) & (kind[:, 0] < 0.9), spawn=spawn, despawn=despawn)
    return jax.tree_util.tree_map(lambda x: x.reshape((frames, n) + x.shape[1:]), cmds)


def _float(x) -> bool:
    return np.issubdtype(np.asarray(x).dtype, np.floating)


def assert_same(got, want, where: str):
    """Integers identical, floats within TOL (absolute, relative above 1), naming the first mismatch."""
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape and got.dtype == want.dtype, f"{where}: {got.shape} {got.dtype} vs {want.shape} {want.dtype}"
    if _float(want):
        err = np.abs(got.astype(np.float64) - want) / np.maximum(1.0, np.abs(want))
        same = (err <= TOL) | (np.isnan(got) & np.isnan(want))
    else:
        same = got == want
    if not same.all():
        i = tuple(int(v) for v in np.argwhere(~same)[0])
        raise AssertionError(f"{where}{list(i)}: fast {got[i]!r}, XLA {want[i]!r} "
                             f"({int((~same).sum())} of {same.size} differ)")


def assert_frames_same(fast, xla, where="frame"):
    for name in cs.Frame._fields:
        a, b = getattr(fast, name), getattr(xla, name)
        if b is None:
            assert a is None, f"{where}.{name}"
            continue
        assert_same(a, b, f"{where}.{name}")


def assert_states_same(fast, xla, where="state"):
    for name in (f[0] for f in S.STORAGE):  # field by field (unpacked from the blocks)
        a, b = getattr(fast, name), getattr(xla, name)
        if b is None:
            assert a is None
            continue
        assert_same(a, b, f"{where}.{name}")


def play(lib, seed, density, join_vote, population, rates, window=5, frames=FRAMES, n=N):
    """The same random traffic on both engines: ``{"xla": (state, frames), "cpu": ...}``."""
    rng = np.random.default_rng(seed)
    delay = [None, 0, 1, 3][seed % 4]
    kw = dict(slots=4, window=window, max_start_delay=delay, join_vote=join_vote,
              tension=float(rng.choice([0.0, 0.5])))
    cmds = random_commands(cs.Crowd(lib, n, backend="xla", **kw), rng, frames, density, population)
    rate = rng.uniform(*rates, n).astype(np.float32)
    alive = rng.random(n) < 0.8 if population else True
    out = {}
    for backend in ("xla", "cpu"):
        crowd = cs.Crowd(lib, n, backend=backend, **kw)
        out[backend] = crowd.run(crowd.init(alive=alive), cmds, 1 / 60, rate)
    return out


@settings(deadline=None)
@given(lib=libraries(), seed=st.integers(0, 2**31 - 1), density=st.sampled_from([0.02, 0.1, 0.4]),
       join_vote=st.booleans(), population=st.booleans(),
       rates=st.sampled_from([(1.0, 1.0), (0.25, 4.0), (10.0, 60.0)]))
@example(lib=None, seed=1, density=0.1, join_vote=False, population=True, rates=(1.0, 1.0))
def test_fast_frame_matches_the_xla_engine_on_random_traffic(lib, seed, density, join_vote, population, rates):
    if lib is None:
        lib = cs.ClipLibrary([cs.make_clip("idle", ["DS"], [1.0], cyclic=True),
                              cs.make_clip("walk", ["RS", "DS", "LS", "DS"], [0.3, 0.1, 0.3, 0.1], cyclic=True),
                              cs.make_clip("hop", ["LS", "FL", "LS"], [0.2, 0.1, 0.2], cyclic=False),
                              cs.make_clip("run", ["RS", "FL", "LS", "FL"], [0.2, 0.1, 0.2, 0.1], cyclic=True)],
                             capacity=CAPACITY, max_length=MAX_LEN, neutral="idle")
    out = play(lib, seed, density, join_vote, population, rates)
    (s_x, f_x), (s_c, f_c) = out["xla"], out["cpu"]
    assert_frames_same(f_c, f_x)
    assert_states_same(s_c, s_x)


def test_step_runs_in_place_and_equals_the_xla_step():
    # (test_crowd.py's library shapes and crowd size: the XLA step here is the one its
    # 64-character crowd compiled)
    lib = cs.ClipLibrary([cs.make_clip("walk", ["RS", "DS", "LS", "DS"], [0.3, 0.1, 0.3, 0.1], cyclic=True),
                          cs.make_clip("wave", ["DS", "RS", "DS"], [0.4, 0.2, 0.4], cyclic=False)],
                         capacity=16, max_length=8)
    n = 64
    fast, xla = cs.Crowd(lib, n, backend="cpu"), cs.Crowd(lib, n, backend="xla")
    assert fast.fast and not xla.fast
    sf, sx = fast.init(), xla.init()
    rng = np.random.default_rng(0)
    for k in range(40):
        start = rng.random((n, 4)) < 0.05
        c = dict(start=start, clip=rng.integers(0, 2, (n, 4)), stop=~start & (rng.random((n, 4)) < 0.02))
        before = sf.hot.unsafe_buffer_pointer()
        sf, ff = fast.step(sf, fast.commands(**c), dt=1 / 30)
        sx, fx = xla.step(sx, xla.commands(**c), dt=1 / 30)
        assert sf.hot.unsafe_buffer_pointer() == before, "the state was not updated in place"
        assert_frames_same(ff, fx, f"frame {k}")
    assert_states_same(sf, sx)


def test_ctypes_entry_equals_the_custom_call():
    lib = cs.ClipLibrary([cs.make_clip("walk", ["RS", "DS", "LS", "DS"], [0.3, 0.1, 0.3, 0.1], cyclic=True)])
    crowd = cs.Crowd(lib, 8, backend="cpu")
    state = crowd.init()
    cmds = crowd.commands(start=np.eye(8, 4, dtype=bool), clip=0)
    args = (lib.arrays, crowd._params(), crowd.clip_tau0)
    s_np, f_np = F.frame_numpy(*args, state, cmds, jnp.float32(0.1), jnp.ones(8, jnp.float32))
    s_j, f_j = crowd.step(state, cmds, dt=0.1)
    for name, x in f_np.items():
        assert_same(x, getattr(f_j, name), f"frame.{name}")
    for name, _, _ in S.STORAGE:
        assert_same(getattr(s_np, name), getattr(s_j, name), f"state.{name}")


def test_backend_errors_name_the_field():
    lib = cs.ClipLibrary([cs.make_clip("walk", ["RS", "LS"], [0.3, 0.3], cyclic=True)])
    with pytest.raises(ValueError, match="backend: 'gpu'"):
        cs.Crowd(lib, 4, backend="gpu")
    crowd = cs.Crowd(lib, 4, backend="cpu")
    with pytest.raises(ValueError, match="backend: 'cpu' cannot run this state: a recording state"):
        crowd.step(crowd.init(record=True), record=True)
    assert cs.Crowd(lib, 4, backend="auto").fast == F.available()
