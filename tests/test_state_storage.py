"""The crowd's stored state (``CrowdState``): five blocks with the characters first.

Packing and unpacking are exact for every field (the window's flags as bits, any window
length), the widths are the documented ones, fields read by name, and a crowd steps the
packed state on both engines to the same bits (``test_fast.py``, ``test_fast_engine.py``).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import crowdsync as cs
from crowdsync._engine import state as S


def _random_state(rng, n: int, a: int, k: int) -> S.CharState:
    """A crowd CharState with every field random over its dtype's useful range."""
    f = lambda *s: rng.standard_normal((n,) + s).astype(np.float32)  # noqa: E731
    b = lambda *s: rng.random((n,) + s) < 0.5  # noqa: E731
    i = lambda lo, hi, dt, *s: rng.integers(lo, hi, (n,) + s).astype(dt)  # noqa: E731
    fields = dict(
        status=i(0, 5, np.int8, a), clip=i(0, 2**31 - 1, np.int32, a), priority=f(a), fade_in=f(a),
        fade_out=f(a), entry=i(0, 3, np.int8, a), ramp=f(a), slope=f(a), tried=b(a),
        retries=i(0, 2**31 - 1, np.int32, a), age=i(0, 2**30 + 1, np.int32, a),
        elem=i(0, 2**15 - 1, np.int16, a, k), present=b(a, k), adv=b(a, k), released=b(a, k),
        dur=f(2), voted=b(2), clamped=b(2), share=f(a, 2), t_prev=f(a), share_prev=f(a), has_prev=b(a),
        rem=f(a), tau0=f(a), seg0=f(a), u=f(), u_err=f(), neutral_tau=f(), support_prev=i(0, 5, np.int8),
        alive=b())
    fields["u"][0] = np.nan  # (a NaN survives as the same bits)
    return S.CharState(**{name: jnp.asarray(x) for name, x in fields.items()})


def _bits_of(x) -> np.ndarray:
    x = np.asarray(x)
    return x.view(np.uint32) if x.dtype == np.float32 else x


# Each new shape compiles the packing kernels (about 1.7 s here): the derandomized CI profile
# draws from a few shapes at the flag bytes' edges (K = 8 | 9 and 16 | 17), the explore
# profile from every shape.
if settings.default.derandomize:
    SHAPES = dict(n=st.sampled_from([1, 3]), a=st.sampled_from([1, 4]), k=st.sampled_from([8, 9, 16, 17]))
else:
    SHAPES = dict(n=st.integers(1, 5), a=st.integers(1, 6), k=st.integers(3, 19))


@settings(deadline=None)
@given(seed=st.integers(0, 2**31 - 1), **SHAPES)
def test_pack_unpack_round_trips_every_field(seed, n, a, k):
    s = _random_state(np.random.default_rng(seed), n, a, k)
    p = S.pack_state(s)
    widths = S.block_widths(a, k)
    for block in S.BLOCKS:
        assert getattr(p, block).shape == (n, widths[block]), block
    back = S.unpack_state(p)
    for field in dataclasses.fields(S.CharState):
        want = getattr(s, field.name)
        got = getattr(back, field.name)
        if want is None:
            assert got is None, field.name
            continue
        assert got.dtype == want.dtype and got.shape == want.shape, field.name
        np.testing.assert_array_equal(_bits_of(got), _bits_of(want), err_msg=field.name)
        # A field read by name unpacks just that field, the same values.
        np.testing.assert_array_equal(_bits_of(getattr(p, field.name)), _bits_of(want), err_msg=field.name)


def test_block_widths_and_bytes_at_four_slots():
    # Hand counted: hot 10 per slot (priority, fade_out, ramp, slope, share x2, t_prev,
    # share_prev, tau0, seg0) + dur x2 + u, u_err, neutral_tau; cold fade_in, rem; ints
    # clip, retries, age; rows K per slot; codes status, entry, tried, has_prev, three
    # flags' bits (1 byte per slot for K <= 8, 2 up to 16), voted x2, clamped x2, support.
    assert S.block_widths(4, 6) == {"hot": 45, "cold": 8, "ints": 12, "rows": 24, "codes": 33}
    assert S.block_widths(4, 9) == {"hot": 45, "cold": 8, "ints": 12, "rows": 36, "codes": 45}
    assert S.block_widths(1, 8)["codes"] == 4 + 3 + 5
    state = cs.Crowd(cs.builtin_library(), 3).init()
    sizes = state.nbytes_per_character
    assert sizes == {"hot": 180, "cold": 32, "ints": 48, "rows": 48, "codes": 33, "alive": 1}
    assert sum(sizes.values()) == 342
    unpacked = sum(x.nbytes for x in dataclasses.asdict(state.unpack()).values() if x is not None) // 3
    assert unpacked == 402


def test_one_character_sliced_out_of_a_crowd_state_reads_by_name():
    crowd = cs.Crowd(cs.builtin_library(), 4, slots=2)
    state = crowd.init().replace(age=jnp.arange(8, dtype=jnp.int32).reshape(4, 2))
    one = jax.tree_util.tree_map(lambda x: x[2], state)
    np.testing.assert_array_equal(np.asarray(one.age), [4, 5])
    assert one.present.shape == (2, 6)
    back = S.pack_state(one.unpack())
    for block in S.BLOCKS:
        np.testing.assert_array_equal(np.asarray(getattr(back, block)), np.asarray(getattr(one, block)), err_msg=block)


def test_window_bits_are_the_documented_bits():
    # Row r of slot i is bit r % 8 of byte r // 8 of that slot's bytes (engine.h reads them so).
    n, a, k = 1, 2, 10
    s = _random_state(np.random.default_rng(3), n, a, k)
    present = np.zeros((n, a, k), bool)
    present[0, 1, [0, 3, 9]] = True
    p = S.pack_state(dataclasses.replace(s, present=jnp.asarray(present)))
    block, off, width, shape = S.storage_layout(a, k)["present"]
    assert block == "codes" and shape == (a, 2)
    got = np.asarray(p.codes)[0, off:off + width].reshape(shape)
    np.testing.assert_array_equal(got, [[0, 0], [0b1001, 0b10]])


def test_a_crowd_state_is_packed_and_reads_by_name():
    crowd = cs.Crowd(cs.builtin_library(), 5, slots=3, window=4)
    state = crowd.init()
    assert isinstance(state, cs.CrowdState)
    assert state.status.shape == (5, 3) and state.status.dtype == jnp.int8
    assert state.present.shape == (5, 3, 5) and state.present.dtype == jnp.bool_
    assert state.w_start is None and state.planned is None  # recording fields: not kept
    with pytest.raises(AttributeError, match="'nonsense'"):
        state.nonsense  # noqa: B018
    recording = crowd.init(record=True)
    assert isinstance(recording, cs.CharState) and recording.w_start is not None
    with pytest.raises(ValueError, match="recording state is not packed"):
        S.pack_state(recording)


def test_recording_needs_a_recording_state():
    crowd = cs.Crowd(cs.builtin_library(), 4)
    with pytest.raises(ValueError, match=r"record=True.*init\(record=True\)"):
        crowd.step(crowd.init(), None, record=True)


def test_a_state_of_another_crowd_is_refused_by_its_blocks():
    lib = cs.builtin_library()
    other = cs.Crowd(lib, 6, slots=3).init()
    with pytest.raises(ValueError, match=r"state: \(characters, slots\) = \(6, 3\), this crowd's are \(6, 4\)"):
        cs.Crowd(lib, 6, slots=4).step(other, None)
    with pytest.raises(ValueError, match=r"state: \(characters, slots\) = \(6, 4\), this crowd's are \(5, 4\)"):
        cs.Crowd(lib, 5).step(cs.Crowd(lib, 6).init(), None)
    with pytest.raises(ValueError, match=r"state: blocks of shapes ints \(6, 12\), alive \(5,\)"):
        cs.Crowd(lib, 6).step(dataclasses.replace(cs.Crowd(lib, 6).init(), alive=jnp.ones(5, bool)), None)
    with pytest.raises(TypeError, match="expected a crowdsync.CrowdState"):
        cs.Crowd(lib, 5).step({"u": 0}, None)


def test_the_quiet_step_reads_only_the_hot_fields():
    # benchmarks/claims.py reads the hot/cold split off the quiet step's jaxpr; here the
    # cold fields are scrambled and the quiet step must not notice (frame and new state).
    spec = importlib.util.spec_from_file_location("claims", pathlib.Path(__file__).parents[1] / "benchmarks/claims.py")
    claims = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(claims)
    from crowdsync._engine import step as E

    split = claims.quiet_split()
    assert split["hot_bytes"] + split["cold_bytes"] == 342
    assert set(split["written"]) == {"ramp", "age", "u", "u_err", "neutral_tau"}
    cold = sorted({name for name, _, _ in S.STORAGE} - set(split["read"]))
    assert cold == ["adv", "clamped", "entry", "fade_in", "released", "rem", "retries", "tried", "voted"]
    lib = cs.builtin_library()
    crowd = cs.Crowd(lib, 32, backend="xla")
    rng = np.random.default_rng(5)
    state = crowd.init()
    for k in range(40):
        start = rng.random((32, 4)) < 0.05
        state, _ = crowd.step(state, crowd.commands(start=start, clip=rng.integers(0, len(lib), (32, 4)),
                                                    stop=rng.random((32, 4)) < 0.03), dt=1 / 30)
    s = dataclasses.replace(state.unpack(), alive=None)
    noise = {name: jnp.asarray(rng.integers(0, 2, getattr(s, name).shape).astype(getattr(s, name).dtype)
                               if getattr(s, name).dtype != jnp.float32 else
                               rng.standard_normal(getattr(s, name).shape).astype(np.float32))
             for name in cold}
    quiet = jax.vmap(E.quiet_step, in_axes=(0, None, None, None, None, 0))
    args = (lib.arrays, crowd._params(), crowd.clip_tau0, jnp.float32(1 / 30), jnp.ones(32, jnp.float32))
    s1, f1 = quiet(s, *args)
    s2, f2 = quiet(dataclasses.replace(s, **noise), *args)
    for name in cs.Frame._fields:
        if getattr(f1, name) is not None:
            np.testing.assert_array_equal(np.asarray(getattr(f1, name)), np.asarray(getattr(f2, name)), err_msg=name)
    for name in split["read"]:
        if name != "alive":
            np.testing.assert_array_equal(np.asarray(getattr(s1, name)), np.asarray(getattr(s2, name)), err_msg=name)
    # (and the check can fail: a hot field scrambled the same way shows in the frame)
    _, f3 = quiet(dataclasses.replace(s, share=jnp.asarray(rng.standard_normal(s.share.shape), jnp.float32)), *args)
    assert not np.array_equal(np.asarray(f1.motion_time), np.asarray(f3.motion_time))


def test_replace_changes_fields_by_name():
    state = cs.Crowd(cs.builtin_library(), 3).init()
    new = state.replace(age=jnp.full((3, 4), 7, jnp.int32), u=jnp.asarray([0.5, 0.25, 0.0], jnp.float32))
    assert isinstance(new, cs.CrowdState)
    np.testing.assert_array_equal(np.asarray(new.age), 7)
    np.testing.assert_array_equal(np.asarray(new.u), [0.5, 0.25, 0.0])
    np.testing.assert_array_equal(np.asarray(new.status), np.asarray(state.status))
    with pytest.raises(TypeError, match="nonsense"):
        state.replace(nonsense=1)
