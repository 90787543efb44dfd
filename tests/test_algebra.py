"""The phase algebra (SPEC §2): laws on all triples, NumPy and JAX alike."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import crowdsync as cs
from crowdsync import Phase

P = list(Phase)
DS, RS, LS, FL, ERR = (int(p) for p in P)


def test_table_is_int8_and_readonly():
    assert cs.COMBINE_TABLE.dtype == np.int8 and cs.COMBINE_TABLE.shape == (5, 5)
    with pytest.raises(ValueError):
        cs.COMBINE_TABLE[0, 0] = 1


@pytest.mark.parametrize("a,b", list(itertools.product(P, P)))
def test_commutative_and_laws(a, b):
    t = cs.COMBINE_TABLE
    assert t[a, b] == t[b, a]
    assert t[DS, a] == a  # DS neutral
    assert t[FL, a] == FL  # FL absorbs everything
    if a in (RS, LS, DS, ERR):
        assert t[ERR, a] == ERR  # ERR absorbs the ground phases and itself


def test_foot_rules():
    t = cs.COMBINE_TABLE
    assert t[RS, RS] == RS and t[LS, LS] == LS and t[RS, LS] == ERR


@pytest.mark.parametrize("a,b,c", list(itertools.product(P, P, P)))
def test_associative_all_125_triples(a, b, c):
    t = cs.COMBINE_TABLE
    assert t[t[a, b], c] == t[a, t[b, c]]


def test_combine_numpy_and_jax_agree_on_all_pairs():
    a, b = np.meshgrid(np.arange(5), np.arange(5), indexing="ij")
    want = cs.COMBINE_TABLE[a, b]
    np.testing.assert_array_equal(cs.combine(a, b), want)
    got = jax.jit(cs.combine)(jnp.asarray(a, jnp.int8), jnp.asarray(b, jnp.int8))
    np.testing.assert_array_equal(np.asarray(got), want)
    assert got.dtype == jnp.int8


def _fold(row):
    out = DS
    for x in row:
        out = cs.COMBINE_TABLE[out, x]
    return out


def test_combine_all_equals_left_fold_exhaustive_triples_and_random():
    rows = np.array(list(itertools.product(range(5), repeat=3)), np.int8)
    rng = np.random.default_rng(0)
    rows8 = rng.integers(0, 5, size=(500, 8)).astype(np.int8)
    for r in (rows, rows8):
        want = np.array([_fold(x) for x in r], np.int8)
        np.testing.assert_array_equal(cs.combine_all(r, axis=1), want)
        np.testing.assert_array_equal(np.asarray(jax.jit(lambda x: cs.combine_all(x, 1))(jnp.asarray(r))), want)
        np.testing.assert_array_equal(cs.combine_all(r.T, axis=0), want)


def test_combine_all_empty_axis_is_ds():
    assert cs.combine_all(np.zeros((0,), np.int8)) == DS
    assert int(cs.combine_all(jnp.zeros((0,), jnp.int8))) == DS


def test_compatible():
    assert bool(cs.compatible(np.array([RS, DS, RS])))
    assert not bool(cs.compatible(np.array([RS, LS])))
    assert bool(cs.compatible(jnp.array([RS, LS, FL], jnp.int8)))


@pytest.mark.parametrize("bad", [5, -1])
def test_out_of_range_codes_raise_naming_the_value(bad):
    with pytest.raises(ValueError, match=str(bad)):
        cs.combine(np.array([bad]), np.array([0]))


def test_non_integer_codes_raise():
    with pytest.raises(TypeError, match="dtype"):
        cs.combine(np.array([0.5]), np.array([0]))
