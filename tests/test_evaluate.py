"""The frame's evaluation stage (crowdsync/_engine/evaluate.py)."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from crowdsync._engine.evaluate import wrap_step

_f32 = dict(width=32, allow_nan=False, allow_infinity=False)
_mod = jax.jit(lambda x, c, t: jnp.where(c, jnp.mod(x, t), jnp.minimum(x, t)))
_wrap = jax.jit(wrap_step)


@settings(deadline=None)  # the first example compiles
@given(total=st.floats(0.0625, 10.0, **_f32), frac=st.floats(0.0, 2.0, **_f32), neg=st.floats(-2.0**-20, 0.0, **_f32))
def test_wrap_step_has_the_bits_of_mod_on_a_knot_plus_one_step(total, frac, neg):
    """On [-e, 2 total] (a knot plus at most one step of play) the conditional
    subtractions give jnp.mod's bits, so swapping them in changes no output."""
    t = np.float32(total)
    x = np.array([np.float32(frac) * t, np.float32(neg), 0.0, t, 2 * t, np.nextafter(t, np.float32(0)),
                  np.nextafter(t, np.float32(20)), np.nextafter(2 * t, np.float32(0))], np.float32)
    tot = jnp.full(x.shape, t)
    cyc = jnp.array([True, True, True, True, True, True, True, False])
    want = _mod(x, cyc, tot)
    got = _wrap(x, cyc, tot)
    np.testing.assert_array_equal(np.asarray(got).view(np.uint32), np.asarray(want).view(np.uint32))
