"""The compiled frame's quiet characters in SIMD lanes (engine.cc ``quiet_lanes``) are
``quiet_step`` bit for bit, and the XLA engine.

The frame takes the characters that only advance their clocks and evaluate their warps
(no command, no step boundary: about 95 % of a frame's) eight at a time in vector lanes;
``CROWDSYNC_FAST_LANES=0`` takes every one through the scalar ``quiet_step`` instead (read
at every frame). These hold the two to the bit on crowds whose size is no multiple of the
lane width (a last, partial chunk), with dead, busy and quiet characters side by side, at
every slot count 1..16 (window 9 at some: two bytes of window bits per slot), with rates
that are not finite and positive (NaN, infinities, zero, negative, subnormal, outside the
clamp), and on states whose quiet fields hold the values the selects must get right
(NaN and signed-zero priorities, levels of equal priority, NaN ramps and fades, cut
segments); and hold the lanes to the XLA engine on such rates.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_fast import random_commands
from test_fast_engine import _bit_identical, _compiled_frame, _identical, _library  # noqa: F401 (the fixture)

import crowdsync as cs
from crowdsync._engine import crowd as C
from crowdsync._engine import fast as F
from crowdsync._engine import state as S

LANES = "CROWDSYNC_FAST_LANES"
W = 8  # engine.cc's lane width

# Rates the lanes must sanitize as quiet_step does (each taken by some characters).
ODD_RATES = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, -1.0, 1e-30, 1e-45, 5e-4, 1e-3, 1e3, 2e3, 1e30,
                      0.25, 4.0], np.float32)


def _rates(rng, n):
    rate = rng.uniform(0.25, 4.0, n).astype(np.float32)
    odd = rng.random(n) < 0.3
    rate[odd] = rng.choice(ODD_RATES, int(odd.sum()))
    return rate


def _run(crowd, state, cmds, rate, dt=1 / 60):
    """``crowd``'s frames over ``cmds`` (a leading frame axis) at ``rate``, passed inside jit
    (Crowd.step refuses a rate that is not finite and positive on the host; a rate computed
    on the device is clamped and flagged): (final state, stacked frames) as NumPy."""
    frames = []
    rate = jax.device_put(np.asarray(rate, np.float32))
    for f in range(np.asarray(cmds.start).shape[0]):
        cmd = jax.tree_util.tree_map(lambda x: x[f], cmds)
        state, fr = C._crowd_step(crowd.library.arrays, crowd._params(), crowd.clip_tau0, state, cmd, np.float32(dt),
                                  rate, buffer=crowd.buffer, chunk=crowd.chunk, fast=crowd.fast)
        frames.append(jax.tree_util.tree_map(np.asarray, fr))
    return jax.tree_util.tree_map(np.asarray, state), jax.tree_util.tree_map(lambda *x: np.stack(x), *frames)


def _bits(got, want, where: str):
    """Bit for bit: floats by their bits (-0 is not +0), any NaN the same as any NaN."""
    got, want = np.asarray(got), np.asarray(want)
    if not np.issubdtype(want.dtype, np.floating):
        return _identical(got, want, where)
    assert got.dtype == want.dtype and got.shape == want.shape, where
    same = (got.view(np.uint32) == want.view(np.uint32)) | (np.isnan(got) & np.isnan(want))
    if not same.all():
        i = tuple(int(v) for v in np.argwhere(~same)[0])
        raise AssertionError(f"{where}{list(i)}: lanes {got[i]!r}, quiet_step {want[i]!r} ({int((~same).sum())} differ)")


def _same(a, b, where):
    for name in cs.Frame._fields:
        if getattr(a[1], name) is not None:
            _bits(getattr(a[1], name), getattr(b[1], name), f"{where} frame.{name}")
    for block in S.BLOCKS:
        _bits(getattr(a[0], block), getattr(b[0], block), f"{where} state.{block}")
    _bits(a[0].alive, b[0].alive, f"{where} state.alive")


def _both(monkeypatch, play):
    """``play()`` through the lanes and through quiet_step: (lanes, scalar)."""
    monkeypatch.setenv(LANES, "0")
    scalar = play()
    monkeypatch.delenv(LANES)
    lanes = play()
    return lanes, scalar


@pytest.mark.parametrize("slots", range(1, 17))
def test_the_lanes_are_quiet_step_at_every_slot_count(slots, monkeypatch):
    lib = _library()
    n = 3 * W + 1 + slots % (W - 1)  # never a multiple of the lane width
    window = 9 if slots % 3 == 0 else 5
    rng = np.random.default_rng(100 + slots)
    crowd = cs.Crowd(lib, n, slots=slots, window=window, backend="cpu", tension=0.5)
    frames = 40
    cmds = random_commands(crowd, rng, frames, 0.08, population=True)
    rate = _rates(rng, n)
    alive = rng.random(n) < 0.8

    def play():
        return _run(crowd, crowd.init(alive=alive), cmds, rate)

    lanes, scalar = _both(monkeypatch, play)
    _same(lanes, scalar, f"slots {slots}:")
    # the lanes had work, and chunks mixed quiet characters with busy and dead ones
    fr = lanes[1]
    has_cmd = np.asarray(cmds.start).any(-1) | np.asarray(cmds.stop).any(-1) | np.asarray(cmds.reset)
    live = fr.rate > 0  # a dead frame's rate is 0
    quiet = live & (fr.boundaries == 0) & ~has_cmd
    assert quiet.sum() > frames * W, "too few quiet characters for the lanes"
    assert ((quiet.sum(-1) % W) != 0).mean() > 0.5, "the last chunk was rarely partial"
    assert (~live).any() and (live & ~quiet).any(), "no dead or busy characters beside the quiet ones"


def _odd_state(crowd, state, rng):
    """``state`` with the quiet step's fields set, here and there, to the values its selects
    and NaN rules decide: NaN, infinite and signed-zero priorities and levels of equal
    priority, NaN / out-of-range ramps, slopes and fades, cut and empty segments, rows 0
    and 1 present or not (a next segment with a share but no row), a saturating age, NaN
    and zero durations."""
    s = jax.tree_util.tree_map(np.asarray, state.unpack())
    n, a = s.priority.shape

    def some(x, values, p=0.25):
        x = np.array(x)
        m = rng.random(x.shape) < p
        x[m] = rng.choice(np.asarray(values, x.dtype), int(m.sum()))
        return x

    nan, inf = np.nan, np.inf
    age_max = int(F.constants()["AGE_MAX"])
    fields = dict(
        priority=some(s.priority, [nan, inf, -inf, 0.0, -0.0, 1.0, 1.0, 2.0], 0.5),
        ramp=some(s.ramp, [nan, 0.0, -0.0, 0.5, 1.0, 1.5, -0.5]),
        slope=some(s.slope, [nan, inf, -inf, 0.0, -0.0, -1e-45, 3.0, -3.0]),
        fade_out=some(s.fade_out, [nan, 0.0, -0.0, -1.0, 0.05, 0.5]),
        share=some(s.share, [nan, 0.0, -0.0, 0.1, 0.5, -0.1]),
        share_prev=some(s.share_prev, [nan, 0.0, 0.2]),
        t_prev=some(s.t_prev, [nan, 0.0, -0.2, 0.3]),
        tau0=some(s.tau0, [nan, -0.0, -1.0, 0.2, 5.0, 1e9]),
        seg0=some(s.seg0, [nan, -0.0, 0.0, 0.1, -0.1, 1.0]),
        u_err=some(s.u_err, [nan, -0.0, 1e-9]),
        neutral_tau=some(s.neutral_tau, [nan, -1.0, 0.99, 3.5, 1e9]),
        age=some(s.age, [age_max - 1, age_max]),
        has_prev=some(s.has_prev, [True, False]),
        present=np.concatenate([some(s.present[..., :2], [True, False]), s.present[..., 2:]], axis=-1),
        dur=some(s.dur, [nan, 0.0, -0.0, 1e9]),
    )
    return state.replace(**fields)


@pytest.mark.parametrize("slots, seed", [(1, 0), (2, 1), (4, 2), (5, 3), (8, 4), (16, 5)])
def test_the_lanes_are_quiet_step_on_odd_states(slots, seed, monkeypatch):
    lib = _library()
    n = 5 * W + 3
    rng = np.random.default_rng(seed)
    crowd = cs.Crowd(lib, n, slots=slots, window=5, backend="cpu")
    frames = 24
    cmds = random_commands(crowd, rng, frames, 0.4, population=False)
    rate = rng.uniform(0.5, 2.0, n).astype(np.float32)
    state, _ = crowd.run(crowd.init(), cmds, 1 / 60, rate)  # a crowd in play: several slots each
    odd = jax.tree_util.tree_map(np.asarray, _odd_state(crowd, state, rng))
    few = random_commands(crowd, rng, 6, 0.05, population=False)  # mostly quiet frames
    rate = _rates(rng, n)

    def play():
        return _run(crowd, jax.tree_util.tree_map(jnp.asarray, odd), few, rate)

    lanes, scalar = _both(monkeypatch, play)
    _same(lanes, scalar, f"slots {slots}:")
    fr = lanes[1]
    assert (fr.boundaries[0] == 0).sum() > W, "too few quiet characters for the lanes"
    assert any(np.isnan(getattr(fr, f)).any() for f in ("weight", "motion_time", "activation", "neutral_time")), \
        "no NaN reached the frame"


@pytest.mark.parametrize("seed", [0, 1])
def test_the_lanes_with_odd_rates_are_the_xla_engine(seed):
    """37 characters (four chunks and a partial one), a population, rates of every kind: the
    compiled frame (lanes) against the XLA engine, every field, every bit."""
    lib = _library()
    n = 4 * W + 5
    rng = np.random.default_rng(seed)
    kw = dict(slots=4, window=5, join_vote=bool(seed), tension=0.5)
    cmds = random_commands(cs.Crowd(lib, n, backend="xla", **kw), rng, 48, 0.05, True)
    rate = _rates(rng, n)
    alive = rng.random(n) < 0.8
    out = {}
    for backend in ("xla", "cpu"):
        crowd = cs.Crowd(lib, n, backend=backend, **kw)
        out[backend] = _run(crowd, crowd.init(alive=alive), cmds, rate)
    assert out["cpu"][1].rate_clamped.any() and (out["cpu"][1].boundaries == 0).sum() > 48 * W
    _bit_identical(out)


@settings(deadline=None, max_examples=max(10, settings.default.max_examples // 4))
@given(slots=st.sampled_from([1, 2, 3, 4, 7, 16]), n=st.sampled_from([1, 7, 9, 29]),
       window=st.sampled_from([2, 5, 9]), seed=st.integers(0, 2**31 - 1),
       busy=st.sampled_from([0.0, 0.02, 0.2]), alive=st.sampled_from([0.3, 0.9, 1.0]),
       odd_rates=st.booleans(), dt=st.sampled_from([1 / 60, 1 / 24, 0.2]))
def test_the_lanes_are_quiet_step_on_random_crowds(slots, n, window, seed, busy, alive, odd_rates, dt):
    """Random crowds (few shapes, so the draws share compiles): the lanes and quiet_step give
    the same bits, whatever the mix of quiet, busy and dead characters in a chunk."""
    import os
    lib = _library()
    rng = np.random.default_rng(seed)
    crowd = cs.Crowd(lib, n, slots=slots, window=window, backend="cpu")
    cmds = random_commands(crowd, rng, 12, busy, population=True)
    rate = _rates(rng, n) if odd_rates else rng.uniform(0.5, 2.0, n).astype(np.float32)
    mask = rng.random(n) < alive

    def play():
        return _run(crowd, crowd.init(alive=mask), cmds, rate, dt)

    old = os.environ.get(LANES)
    try:
        os.environ[LANES] = "0"
        scalar = play()
        os.environ.pop(LANES)
        lanes = play()
    finally:
        os.environ.pop(LANES, None)
        if old is not None:
            os.environ[LANES] = old
    _same(lanes, scalar, f"slots {slots}, n {n}, window {window}, seed {seed}:")
