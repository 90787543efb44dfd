"""The compiled CPU frame (crowdsync/_engine/fast/engine.cc) is the XLA engine bit for bit.

tests/test_fast.py holds the two paths to 1e-6; these hold them to the bit (every float
identical), which is what engine.cc is written for: it copies XLA:CPU's own rounding,
including the two places where XLA does not compute the JAX expressions as written
(LLVM's FMA contraction of a product feeding an add, and the algebraic simplifier's
division by a broadcast scalar as a multiplication by its reciprocal). The last two tests
check those XLA behaviours themselves, so a jaxlib that changes them fails here, naming
what engine.cc has to follow, rather than as a drift of ulps elsewhere.
"""

from __future__ import annotations

import pathlib
import platform

import jax
import numpy as np
import pytest
from test_fast import CAPACITY, MAX_LEN, play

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
