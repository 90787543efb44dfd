"""The compiled CPU frame (crowdsync/_engine/fast/engine.cc) is the XLA engine bit for bit.

tests/test_fast.py holds the two paths to 1e-6; these hold them to the bit (every float
identical), which is what engine.cc is written for: it copies XLA:CPU's own rounding,
including the place where XLA does not compute the JAX expressions as written (the
algebraic simplifier's division by a broadcast scalar as a multiplication by its
reciprocal), and neither side fuses a product into an add (crowdsync caps XLA:CPU at AVX on
x86-64). The last two tests check those XLA behaviours themselves, so a jaxlib that changes
them fails here, naming what engine.cc has to follow, rather than as a drift of ulps
elsewhere. A crowd large enough to be split over threads is its columns played in crowds
too small to be split, bit for bit.
"""

from __future__ import annotations

import pathlib
import platform

import jax
import numpy as np
import pytest
from test_fast import CAPACITY, MAX_LEN, play, random_commands

import crowdsync as cs
from crowdsync._engine import fast as F
from crowdsync._engine import state as S


@pytest.fixture(scope="module", autouse=True)
def _compiled_frame():
    """Skips where the compiled frame is not available; fails under CROWDSYNC_REQUIRE_FAST=1
    (``available()`` raises there, naming why)."""
    if not F.available():
        pytest.skip(f"the compiled CPU frame is not available: {F.reason()}")


def _library():
    # test_fast.py's library shapes (and crowd and frame counts): the 24-character runs here
    # play the Crowd.run scans that test_fast.py compiled.
    return cs.ClipLibrary([cs.make_clip("idle", ["DS"], [1.0], cyclic=True),
                           cs.make_clip("walk", ["RS", "DS", "LS", "DS"], [0.3, 0.1, 0.3, 0.1], cyclic=True),
                           cs.make_clip("hop", ["LS", "FL", "LS"], [0.2, 0.1, 0.2], cyclic=False),
                           cs.make_clip("run", ["RS", "FL", "LS", "FL"], [0.2, 0.1, 0.2, 0.1], cyclic=True),
                           cs.make_clip("wave", ["DS", "RS"], [0.4, 0.03], cyclic=False)],
                          capacity=CAPACITY, max_length=MAX_LEN, neutral="idle")


def _identical(got, want, where: str):
    got, want = np.asarray(got), np.asarray(want)
    assert got.dtype == want.dtype and got.shape == want.shape, where
    same = (got == want) | (np.isnan(got) & np.isnan(want)) if np.issubdtype(want.dtype, np.floating) else got == want
    if not same.all():
        i = tuple(int(v) for v in np.argwhere(~same)[0])
        raise AssertionError(f"{where}{list(i)}: fast {got[i]!r}, XLA {want[i]!r} ({int((~same).sum())} differ)")


@pytest.mark.parametrize("n, frames, density, rates, population, join_vote, seed", [
    (24, 96, 0.4, (0.25, 4.0), True, False, 0),      # busy: every command kind, cut joins, refreezes
    (24, 96, 0.1, (10.0, 60.0), False, True, 1),     # many boundaries a frame, overflow
    (700, 16, 0.05, (0.5, 2.0), True, False, 2),     # several quiet chunks and busy rounds
])
def test_fast_frame_is_bit_identical_to_the_xla_engine(n, frames, density, rates, population, join_vote, seed):
    _bit_identical(play(_library(), seed, density, join_vote, population, rates, frames=frames, n=n))


def test_a_window_of_two_bytes_of_bits_is_bit_identical():
    # window 9: K = 10 rows, each slot's present/adv/released flags take two bytes.
    out = play(_library(), 4, 0.3, False, True, (0.25, 4.0), window=9, frames=64, n=24)
    assert np.asarray(out["xla"][0].present)[:, :, 8:].any(), "no slot planned past row 7: the second byte untested"
    _bit_identical(out)


def test_a_frame_split_over_threads_is_its_columns_played_alone():
    """12 365 characters (split over the intra-op threads in chunks taken in turn: at least
    8 192 for two threads) against the same columns as four crowds of at most 4 096 (one call
    each), on random traffic with a population whose live columns come first: every field of
    the state and the frame, every bit. (The C++ alone: no XLA engine compiles here.)"""
    lib = _library()
    n, cut, frames = 3 * 4096 + 77, [0, 4096, 8192, 12288, 3 * 4096 + 77], 12
    rng = np.random.default_rng(7)
    big = cs.Crowd(lib, n, backend="cpu")
    cmds = random_commands(big, rng, frames, 0.1, population=True)
    rate = rng.uniform(0.25, 4.0, n).astype(np.float32)
    alive = np.arange(n) < n // 4 + 1000                       # the live columns first, as a pool fills
    alive[rng.choice(n, 500, replace=False)] ^= True           # and some holes and strays
    whole = big.run(big.init(alive=alive), cmds, 1 / 60, rate)
    parts = []
    for a, b in zip(cut[:-1], cut[1:]):
        crowd = cs.Crowd(lib, b - a, backend="cpu")
        part = jax.tree_util.tree_map(lambda x: x[:, a:b], cmds)
        parts.append(crowd.run(crowd.init(alive=alive[a:b]), part, 1 / 60, rate[a:b]))
    (s_w, f_w) = whole
    for name in cs.Frame._fields:
        if getattr(f_w, name) is not None:
            joined = np.concatenate([np.asarray(getattr(f, name)) for _, f in parts], axis=1)
            _identical(getattr(f_w, name), joined, f"frame.{name}")
    for block in S.BLOCKS:
        joined = np.concatenate([np.asarray(getattr(s, block)) for s, _ in parts], axis=0)
        _identical(getattr(s_w, block), joined, f"state.{block}")
    _identical(s_w.alive, np.concatenate([np.asarray(s.alive) for s, _ in parts]), "state.alive")
    assert np.asarray(f_w.boundaries).sum() > 1000 and np.asarray(f_w.joined).any()


def test_a_fragmented_population_is_its_live_columns_played_alone():
    """1 500 characters, a quarter alive at random columns, one stretch of 256 all alive and
    one all dead (the compiled frame visits a block's live columns from a list and writes
    its dead frames field by field), on random traffic for every column (the dead ones'
    commands are ignored): the live columns are a crowd of only them, every field of the
    state and the frame, every bit; the dead columns' frames are the dead frame (clip -1,
    every other field 0) and their state does not change. (The C++ alone.)"""
    lib = _library()
    n, frames = 1500, 12
    rng = np.random.default_rng(11)
    alive = rng.random(n) < 0.25
    alive[512:768] = True
    alive[1024:1280] = False
    live = np.flatnonzero(alive)
    big = cs.Crowd(lib, n, backend="cpu")
    cmds = random_commands(big, rng, frames, 0.1, population=False)
    rate = rng.uniform(0.25, 4.0, n).astype(np.float32)
    start = big.init(alive=alive)
    start_blocks = {b: np.array(getattr(start, b)) for b in S.BLOCKS}
    s_w, f_w = big.run(start, cmds, 1 / 60, rate)
    alone = cs.Crowd(lib, len(live), backend="cpu")
    s_a, f_a = alone.run(alone.init(alive=True), jax.tree_util.tree_map(lambda x: x[:, live], cmds), 1 / 60,
                         rate[live])
    dead = np.flatnonzero(~alive)
    for name in cs.Frame._fields:
        if getattr(f_w, name) is not None:
            got = np.asarray(getattr(f_w, name))
            _identical(got[:, live], getattr(f_a, name), f"frame.{name} (live)")
            _identical(got[:, dead], np.full_like(got[:, dead], -1 if name == "clip" else 0), f"frame.{name} (dead)")
    for block in S.BLOCKS:
        got = np.asarray(getattr(s_w, block))
        _identical(got[live], getattr(s_a, block), f"state.{block} (live)")
        _identical(got[dead], start_blocks[block][dead], f"state.{block} (dead)")
    _identical(s_w.alive, alive, "state.alive")
    assert np.asarray(f_a.boundaries).sum() > 100 and np.asarray(f_a.joined).any()


def _bit_identical(out):
    (s_x, f_x), (s_c, f_c) = out["xla"], out["cpu"]
    for name in cs.Frame._fields:
        if getattr(f_x, name) is not None:
            _identical(getattr(f_c, name), getattr(f_x, name), f"frame.{name}")
    for name, _, _ in S.STORAGE:  # field by field (unpacked from the blocks)
        _identical(getattr(s_c, name), getattr(s_x, name), f"state.{name}")
    for block in S.BLOCKS:
        _identical(getattr(s_c, block), getattr(s_x, block), f"state.{block}")


@pytest.mark.skipif(jax.default_backend() != "cpu" or platform.machine().lower() not in ("x86_64", "amd64"),
                    reason="XLA:CPU on x86-64 (crowdsync caps it at AVX there)")
def test_xla_cpu_rounds_a_product_and_its_add_apart():
    # engine.cc writes a * b + c as two roundings: XLA:CPU must not contract it into an FMA,
    # which crowdsync's --xla_cpu_max_isa=AVX prevents (crowdsync/_xla.py). Inputs in
    # [0.5, 1) keep a * b + c exact in float64, so its rounding to float32 is the FMA's.
    import os

    assert "--xla_cpu_max_isa=AVX" in os.environ.get("XLA_FLAGS", ""), os.environ.get("XLA_FLAGS")
    rng = np.random.default_rng(0)
    a, b, c = (rng.uniform(0.5, 1.0, 4096).astype(np.float32) for _ in range(3))
    got = np.asarray(jax.jit(lambda a, b, c: a * b + c)(a, b, c))
    fused = (a.astype(np.float64) * b + c).astype(np.float32)
    assert np.array_equal(got, a * b + c), "XLA:CPU rounds a * b + c once: it fused an FMA despite the AVX cap"
    assert not np.array_equal(fused, a * b + c)  # the test can tell the two apart


@pytest.mark.skipif(jax.default_backend() != "cpu", reason="XLA:CPU")
def test_xla_divides_by_a_broadcast_scalar_through_its_reciprocal():
    # engine.cc's _played(): seg0 / D_c (D_c one per character, broadcast over the slots)
    # is computed by XLA as seg0 * (1 / D_c).
    rng = np.random.default_rng(1)
    x = rng.uniform(0.0, 1.0, (4096, 4)).astype(np.float32)
    y = rng.uniform(0.1, 1.0, 4096).astype(np.float32)
    got = np.asarray(jax.jit(lambda x, y: x / y[:, None])(x, y))
    assert np.array_equal(got, x * (np.float32(1) / y)[:, None]), \
        "XLA no longer divides by a broadcast through its reciprocal: engine.cc's _played() must follow"
    assert not np.array_equal(got, x / y[:, None])
