"""The XLA engine's shorter per-character steps give what the full frame step gives.

A crowd frame (crowdsync/_engine/population.py) runs the full frame step only for the characters
with commands or a pending start, the boundary step for the busy ones that only cross a
step boundary, and the quiet step for the rest. On random traffic, every character a
shorter step serves gets from it what the full step with no commands gives it, in every
field of its state and of its frame, every float to the bit. (Where XLA:CPU may fuse
multiply-adds, i.e. crowdsync's cap at AVX is not in ``XLA_FLAGS``, the quiet step's floats
are held within 1e-6: XLA then fuses its ``rate * dt + u_err`` into one FMA while the full
step rounds the product first, so the step clock can differ in its last bit.)
"""

from __future__ import annotations

import dataclasses
import os
import re

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from test_fast import random_commands

import crowdsync as cs
from crowdsync._engine import state as S
from crowdsync._engine import step as E

DT = jnp.float32(1 / 60)
LIB = cs.ClipLibrary([cs.make_clip("idle", ["DS"], [1.0], cyclic=True),
                      cs.make_clip("walk", ["RS", "DS", "LS", "DS"], [0.3, 0.1, 0.3, 0.1], cyclic=True),
                      cs.make_clip("hop", ["LS", "FL", "LS"], [0.2, 0.1, 0.2], cyclic=False),
                      cs.make_clip("run", ["RS", "FL", "LS", "FL"], [0.2, 0.1, 0.2, 0.1], cyclic=True),
                      cs.make_clip("wave", ["DS", "RS"], [0.4, 0.03], cyclic=False)],
                     capacity=8, max_length=4, neutral="idle")
N, FRAMES = 48, 40

_full = jax.jit(jax.vmap(E.frame_step, in_axes=(0, 0, None, None, None, None, 0)))
_boundary = jax.jit(jax.vmap(E.boundary_step, in_axes=(0, None, None, None, None, 0)))
_quiet = jax.jit(jax.vmap(E.quiet_step, in_axes=(0, None, None, None, None, 0)))
_needs = jax.jit(jax.vmap(lambda s, c, r: (E.needs_full_step(s, c, DT, r), E.needs_commands(s, c))))


def _same(got, want, rows, where: str, atol: float):
    got, want = np.asarray(got)[rows], np.asarray(want)[rows]
    assert got.dtype == want.dtype and got.shape == want.shape, where
    same = got == want
    if np.issubdtype(want.dtype, np.floating):
        same |= (np.isnan(got) & np.isnan(want)) | (np.abs(got - want) <= atol)
    if not same.all():
        i = tuple(int(v) for v in np.argwhere(~same)[0])
        raise AssertionError(f"{where}{list(i)}: this step {got[i]!r}, the full step {want[i]!r}")


def _compare(got, want, rows, step: str, atol: float = 0.0):
    (s_g, f_g), (s_w, f_w) = got, want
    for f in dataclasses.fields(s_w):
        if getattr(s_w, f.name) is not None:
            _same(getattr(s_g, f.name), getattr(s_w, f.name), rows, f"{step}: state.{f.name}", atol)
    for name in cs.Frame._fields:
        if getattr(f_w, name) is not None:
            _same(getattr(f_g, name), getattr(f_w, name), rows, f"{step}: frame.{name}", atol)


# Bit for bit where XLA:CPU is capped below FMA (crowdsync/_xla.py), else within the FMA's last bit.
QUIET_ATOL = 0.0 if re.search(r"--xla_cpu_max_isa=AVX(\s|$)", os.environ.get("XLA_FLAGS", "")) else 1e-6


# Each example plays 40 frames through four kernels: a sixteenth of the profile's budget
# (6 examples in CI; 62 under the explore profile's 1000, CROWDSYNC_EXPLORE_EXAMPLES scales it).
@settings(deadline=None, max_examples=max(6, settings.default.max_examples // 16))
@given(seed=st.integers(0, 2**31 - 1), density=st.sampled_from([0.05, 0.2]),
       rates=st.sampled_from([(1.0, 1.0), (0.25, 4.0), (10.0, 60.0)]), join_vote=st.booleans())
@example(seed=0, density=0.2, rates=(0.25, 4.0), join_vote=False)
@example(seed=0, density=0.05, rates=(0.25, 4.0), join_vote=False)  # frame 36: u_err, where XLA fuses an FMA
def test_each_step_is_the_full_step_on_the_characters_it_serves(seed, density, rates, join_vote):
    rng = np.random.default_rng(seed)
    crowd = cs.Crowd(LIB, N, slots=4, window=5, backend="xla", join_vote=join_vote,
                     max_start_delay=[None, 0, 3][seed % 3])
    cmds = random_commands(crowd, rng, FRAMES, density, population=False)
    rate = jnp.asarray(rng.uniform(*rates, N).astype(np.float32))
    args = (crowd.library.arrays, crowd.config.params(), crowd.clip_tau0, DT, rate)
    none = crowd.no_commands()
    state = crowd.init()
    served = {"boundary": 0, "quiet": 0}
    for f in range(FRAMES):
        cmd = jax.tree_util.tree_map(lambda x: x[f], cmds)
        s = dataclasses.replace(S.unpack_state(state), alive=None)
        full, commands = (np.asarray(x) for x in _needs(s, cmd, rate))
        want = _full(s, dataclasses.replace(none, spawn=None, despawn=None), *args)
        rows = full & ~commands
        _compare(_boundary(s, *args), want, rows, f"frame {f}, boundary step")
        _compare(_quiet(s, *args), want, ~full, f"frame {f}, quiet step", atol=QUIET_ATOL)
        served["boundary"] += int(rows.sum())
        served["quiet"] += int((~full).sum())
        state, _ = crowd.step(state, cmd, dt=float(DT), rate=rate)
    assert served["boundary"] > 0 and served["quiet"] > 0, served
