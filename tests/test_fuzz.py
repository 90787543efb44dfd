"""Fuzzing the boundaries (SPEC §7, §9): only the documented exceptions ever escape.

* The BVH reader (``cs.motion.parse_bvh`` on text) and the ASF/AMC reader (``cs.motion.read_asf_amc`` on
  temporary files), fed mutated real CMU files (cut to a few frames) and synthetic ones:
  truncations, bit flips, inserted tokens, numbers replaced by garbage, deleted and
  duplicated lines. A mutant either parses into finite positions or raises
  ``cs.motion.MotionFileError``; nothing else (no ``IndexError``, ``KeyError``, NaN...).
* ``Crowd.commands`` with random shapes, dtypes and values in every field: a batch of the
  right shapes and ranges, or ``ValueError``/``TypeError``, never anything else.
* Valid random traffic on random libraries (hypothesis draws the library, the traffic's
  parameters, extreme but valid priorities, fades and rates): no frame ever has an ``ERR``
  support or phase, or a NaN, and the weights always sum to 1.
"""

from __future__ import annotations

import pathlib
import re
import tempfile
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import strategies
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import crowdsync as cs

ERR = int(cs.Phase.ERR)
SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

SYNTHETIC_BVH = """HIERARCHY
ROOT Hips
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
\tJOINT LeftUpLeg
\t{
\t\tOFFSET 1 -1 0
\t\tCHANNELS 3 Zrotation Xrotation Yrotation
\t\tJOINT LeftLeg
\t\t{
\t\t\tOFFSET 0 -8 0
\t\t\tCHANNELS 3 Xrotation Yrotation Zrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0 -8 0
\t\t\t}
\t\t}
\t}
\tJOINT RightUpLeg
\t{
\t\tOFFSET -1 -1 0
\t\tCHANNELS 2 Xrotation Zposition
\t\tEnd Site
\t\t{
\t\t\tOFFSET 0 -16 0
\t\t}
\t}
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 17 0 0 0 0 0 0 0 0 0 0 0 0
0 17 1 0 5 0 10 0 0 -10 0 0 5 0
0 17 2 0 10 0 20 0 0 -20 0 0 10 0.5
"""

SYNTHETIC_ASF = """:version 1.10
:name t
:units
  mass 1.0
  length 0.45
  angle deg
:documentation
   synthetic
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name lfemur
     direction 0.34 -0.94 0
     length 7
     axis 0 0 20  XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
     id 2
     name ltibia
     direction 0 -1 0
     length 7.5
     axis 0 0 20 XYZ
    dof rx
    limits (-10.0 170.0)
  end
:hierarchy
  begin
    root lfemur
    lfemur ltibia
  end
"""

SYNTHETIC_AMC = """:FULLY-SPECIFIED
:DEGREES
1
root 0 17 0 0 0 0
lfemur 10 0 0
ltibia 5
2
root 0 17 1 0 0 0
lfemur 20 0 0
ltibia 15
"""

GARBAGE = ["nan", "inf", "-inf", "1e400", "1e9", "1e10", "abc", "", "--1", "0x10", "1,5", "{", "}", "JOINT",
           "End", "Site", "ROOT", "MOTION", "CHANNELS", "OFFSET", "HIERARCHY", "Frames:", "Frame Time:", "0",
           "-0", "\t", "\n", "\x00", "é", "3 Xrotation", "begin", "end", ":root", ":bonedata", ":hierarchy",
           "dof", "length", "root", "999999999999", "-1e-320"]
NUMBER = re.compile(r"-?\d+(\.\d*)?([eE][-+]?\d+)?|-?\.\d+")


def _cut(text: str, frames: int) -> str:
    """A real BVH cut to its first ``frames`` frames (and the header's Frames: fixed)."""
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    head, motion = text.split("MOTION\n", 1)
    lines = [ln for ln in motion.split("\n") if ln.strip()]
    rows = lines[2:2 + frames]
    return f"{head}MOTION\nFrames: {len(rows)}\n{lines[1]}\n" + "\n".join(rows) + "\n"


def _cut_amc(text: str, frames: int) -> str:
    lines = text.replace("\r\n", "\n").split("\n")
    starts = [i for i, ln in enumerate(lines) if ln.strip().isdigit()]
    return "\n".join(lines[: starts[frames]]) + "\n"


@pytest.fixture(scope="module")
def bvh_texts(mocap_dir) -> list[str]:
    files = ["cmu_mb2/09_02.bvh", "cmu_daz/135_04.bvh", "cmu_max/131_01.bvh", "cmu_amc2bvh/02_01.bvh"]
    out = [_cut((mocap_dir / f).read_text(encoding="latin-1"), 4) for f in files]
    return out + [SYNTHETIC_BVH]


@pytest.fixture(scope="module")
def asf_amc_texts(mocap_dir) -> list[tuple[str, str]]:
    real = (mocap_dir / "cmu_asfamc/11.asf").read_text(encoding="latin-1")
    amc = _cut_amc((mocap_dir / "cmu_asfamc/11_01.amc").read_text(encoding="latin-1"), 3)
    return [(real, amc), (SYNTHETIC_ASF, SYNTHETIC_AMC)]


@st.composite
def mutations(draw, max_ops: int = 3):
    """A list of ``(kind, where, token)`` edits; ``where`` is a fraction of the text."""
    ops = []
    for _ in range(draw(st.integers(1, max_ops))):
        kind = draw(st.sampled_from(["truncate", "flip", "insert", "number", "delete_line", "dup_line"]))
        ops.append((kind, draw(st.floats(0, 1, exclude_max=True)), draw(st.sampled_from(GARBAGE)),
                    draw(st.integers(0, 7))))
    return ops


def mutate(text: str, ops) -> str:
    for kind, where, token, bit in ops:
        if not text:
            return text
        i = int(where * len(text))
        if kind == "truncate":
            text = text[:i]
        elif kind == "flip":
            b = bytearray(text.encode("utf-8"))
            j = int(where * len(b))
            b[j] ^= 1 << bit
            text = b.decode("latin-1")
        elif kind == "insert":
            text = f"{text[:i]} {token} {text[i:]}"
        elif kind == "number":
            ms = list(NUMBER.finditer(text))
            if ms:
                m = ms[int(where * len(ms))]
                text = text[: m.start()] + token + text[m.end():]
        else:
            lines = text.split("\n")
            j = int(where * len(lines))
            if kind == "delete_line":
                del lines[j]
            else:
                lines.insert(j, lines[(j * 7 + bit) % len(lines)])
            text = "\n".join(lines)
    return text


def _check_motion(m: cs.motion.Motion):
    assert m.positions.ndim == 3 and m.positions.shape[1:] == (len(m.joint_names), 3)
    assert m.positions.shape[0] >= 1
    assert np.isfinite(m.positions).all()
    assert np.isfinite(m.fps) and m.fps > 0


def test_unmutated_inputs_parse(bvh_texts, asf_amc_texts, tmp_path):
    for text in bvh_texts:
        _check_motion(cs.motion.parse_bvh(text))
    for asf, amc in asf_amc_texts:
        (tmp_path / "a.asf").write_text(asf, encoding="latin-1")
        (tmp_path / "a.amc").write_text(amc, encoding="latin-1")
        _check_motion(cs.motion.read_asf_amc(tmp_path / "a.asf", tmp_path / "a.amc"))


@settings(**SETTINGS)
@given(data=st.data())
def test_bvh_reader_raises_only_motion_file_errors(bvh_texts, data):
    text = data.draw(st.sampled_from(bvh_texts))
    bad = mutate(text, data.draw(mutations()))
    try:
        m = cs.motion.parse_bvh(bad, filename="fuzz.bvh")
    except cs.motion.MotionFileError as e:
        assert str(e).startswith("fuzz.bvh"), str(e)
        return
    _check_motion(m)


@settings(**SETTINGS)
@given(data=st.data())
def test_asf_amc_reader_raises_only_motion_file_errors(asf_amc_texts, data):
    asf, amc = data.draw(st.sampled_from(asf_amc_texts))
    which = data.draw(st.sampled_from(["asf", "amc", "both"]))
    if which in ("asf", "both"):
        asf = mutate(asf, data.draw(mutations()))
    if which in ("amc", "both"):
        amc = mutate(amc, data.draw(mutations()))
    with tempfile.TemporaryDirectory() as d:
        pa, pm = pathlib.Path(d) / "f.asf", pathlib.Path(d) / "f.amc"
        pa.write_text(asf, encoding="latin-1", errors="replace")
        pm.write_text(amc, encoding="latin-1", errors="replace")
        try:
            m = cs.motion.read_asf_amc(pa, pm)
        except cs.motion.MotionFileError as e:
            assert "f.asf" in str(e) or "f.amc" in str(e), str(e)
            return
    _check_motion(m)


# --- command batches ---------------------------------------------------------------------

LIB = cs.builtin_library()
N, A = 3, 4
CROWD = cs.Crowd(LIB, N, slots=A)
SHAPES = [(N, A), (N,), (A,), (1, A), (N, 1), (), (N + 1, A), (N, A, 1), (0,), (2, N, A)]
DTYPES = [np.bool_, np.int8, np.int32, np.int64, np.uint8, np.float16, np.float32, np.float64, np.complex64,
          np.str_, np.object_]
FLOATS = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                   st.sampled_from([0.0, -0.0, 1.0, -1.0, 0.2, 1e-45, 1e38, 1e39, -1e39, 2.0**70]))


@st.composite
def field_values(draw):
    """Anything a caller might pass for one field of ``Crowd.commands``."""
    kind = draw(st.sampled_from(["scalar", "array", "array", "list", "jax"]))
    if kind == "scalar":
        return draw(st.one_of(st.booleans(), st.integers(-2**70, 2**70), st.integers(-3, 12), FLOATS,
                              st.sampled_from(["walk", "best", "first", "fly", "", None, 1j, b"x"])))
    shape = draw(st.sampled_from(SHAPES))
    size = int(np.prod(shape))
    dtype = draw(st.sampled_from(DTYPES))
    if dtype is np.bool_:
        vals = draw(st.lists(st.booleans(), min_size=size, max_size=size))
    elif np.issubdtype(dtype, np.integer):
        lo = 0 if np.issubdtype(dtype, np.unsignedinteger) else -3
        vals = draw(st.lists(st.integers(lo, 12), min_size=size, max_size=size))
    elif dtype is np.str_:
        vals = draw(st.lists(st.sampled_from(["walk", "run", "best", "x"]), min_size=size, max_size=size))
    elif dtype is np.object_:
        vals = draw(st.lists(st.sampled_from([None, 1, "a", 0.5]), min_size=size, max_size=size))
    else:
        vals = draw(st.lists(FLOATS, min_size=size, max_size=size))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # huge floats in a float32 cast
        arr = np.array(vals, dtype=dtype).reshape(shape)
        if kind == "jax" and dtype not in (np.str_, np.object_, np.complex64, np.uint8, np.float16):
            return jnp.asarray(arr)
    if kind == "list":
        return arr.tolist()
    return arr


FIELDS = ("start", "clip", "priority", "fade_in", "fade_out", "entry", "stop", "stop_fade", "reset")


@settings(**SETTINGS)
@given(data=st.data())
def test_commands_fuzz_raises_only_value_or_type_errors(data):
    names = data.draw(st.lists(st.sampled_from(FIELDS), unique=True, max_size=5))
    kw = {name: data.draw(field_values(), label=name) for name in names}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no overflowing cast either
            cmds = CROWD.commands(**kw)
    except (ValueError, TypeError):
        return
    # Accepted: a batch of the right shapes, dtypes and ranges.
    get = lambda name: np.asarray(getattr(cmds, name))  # noqa: E731
    assert get("reset").shape == (N,) and get("reset").dtype == np.bool_
    for name in ("stop", "stop_fade", "start", "clip", "priority", "fade_in", "fade_out", "entry"):
        assert get(name).shape == (N, A), name
    start = get("start")
    assert start.dtype == np.bool_ and get("stop").dtype == np.bool_ and get("entry").dtype == np.int8
    assert np.isin(get("entry"), (0, 1, 2)).all()   # first, best, same
    clip = get("clip")
    assert ((clip[start] >= 0) & (clip[start] < len(LIB))).all()
    cyclic = np.array([c.cyclic for c in LIB.clips])
    assert cyclic[clip[start & (get("entry") == 1)]].all()   # "best" only for cyclic clips
    for name in ("priority", "fade_in", "fade_out", "stop_fade"):
        assert np.isfinite(get(name)).all(), name
    assert (get("fade_in") >= 0).all() and (get("fade_out") >= 0).all()
    sf = get("stop_fade")
    assert ((sf == -1) | (sf >= 0)).all()


# --- valid traffic never produces ERR or NaN ------------------------------------------------

# The shapes of tests/test_soak.py and tests/test_determinism.py (the built-in library's
# capacity 16 and max_length 4, 32 characters, 600-frame chunks): in one pytest session
# the three files share one compiled Crowd.run.
NV, FV, CAPACITY, MAX_LEN = 32, 600, 16, 4
GROUND = [int(p) for p in (cs.Phase.DS, cs.Phase.RS, cs.Phase.LS, cs.Phase.FL)]


def clips(name: str):
    return strategies.clips(name, max_len=MAX_LEN, durations=(0.03, 0.1, 0.2, 0.45, 1.0), jitter=0,
                            tau0s=(0.0, 0.5))


@st.composite
def libraries(draw):
    """Random libraries (one-element stands on one foot, flights, non-cyclic clips that end
    on a foot: rule 3 happens) with the built-in library's shapes."""
    k = draw(st.integers(1, CAPACITY - 2))
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    return cs.ClipLibrary([idle] + [draw(clips(f"c{i}")) for i in range(k)], capacity=CAPACITY,
                          max_length=MAX_LEN, neutral="idle")


def _random_batch(crowd: cs.Crowd, lib: cs.ClipLibrary, rng: np.random.Generator, density: float,
                  priorities, fades) -> cs.Commands:
    n, a, f = crowd.num_characters, crowd.config.slots, FV
    big = cs.Crowd(lib, n * f, slots=a)
    event = rng.random((f * n,)) < density
    slot = rng.integers(0, a, (f * n,))
    onehot = (np.arange(a) == slot[:, None]) & event[:, None]
    kind = rng.random((f * n, 1))
    clip = rng.integers(0, len(lib), (f * n, a))
    cyclic = np.array([c.cyclic for c in lib.clips])
    cmds = big.commands(
        start=onehot & (kind < 0.6), clip=clip, priority=rng.choice(priorities, (f * n, a)),
        fade_in=rng.choice(fades, (f * n, a)), fade_out=rng.choice(fades, (f * n, a)),
        entry=cyclic[clip] & (rng.random((f * n, a)) < 0.4), stop=onehot & (kind >= 0.6) & (kind < 0.97),
        stop_fade=rng.choice(np.array([np.nan, 0.0] + list(fades)), (f * n, a)),
        reset=event & (kind[:, 0] >= 0.97))
    return jax.tree_util.tree_map(lambda x: x.reshape((f, n) + x.shape[1:]), cmds)


@settings(**SETTINGS)
@given(lib=libraries(), seed=st.integers(0, 2**31 - 1), density=st.sampled_from([0.02, 0.1, 0.4]),
       priorities=st.sampled_from([(0.0, 1.0, 2.0), (1.0,), (-1e30, 0.0, 1e30), (3e38, -3e38)]),
       fades=st.sampled_from([(0.0,), (0.0, 0.1, 0.3), (1e-30, 1e30), (1e-3, 5.0)]),
       rates=st.sampled_from([(1.0, 1.0), (0.25, 4.0), (1e-3, 1e-2), (10.0, 60.0)]),
       window=st.just(5))
def test_valid_traffic_never_gives_err_or_nan(lib, seed, density, priorities, fades, rates, window):
    rng = np.random.default_rng(seed)
    crowd = cs.Crowd(lib, NV, slots=4, window=window, max_start_delay=int(rng.integers(0, 4)))
    state = crowd.init()
    cmds = _random_batch(crowd, lib, rng, density, np.array(priorities), np.array(fades))
    rate = rng.uniform(*rates, NV).astype(np.float32)
    state, fr = crowd.run(state, cmds, 1 / 60, rate)
    support, phase = np.asarray(fr.support), np.asarray(fr.phase)
    assert (support != ERR).all() and (support >= 0).all() and (support < ERR).all()
    assert (phase != ERR).all()
    for name in ("motion_time", "weight", "activation", "neutral", "rate"):
        assert np.isfinite(np.asarray(getattr(fr, name))).all(), name
    total = np.asarray(fr.weight).sum(-1) + np.asarray(fr.neutral)
    np.testing.assert_allclose(total, 1.0, atol=1e-5)
    assert not np.asarray(fr.rate_clamped).any()
    for leaf in jax.tree_util.tree_leaves(state):
        x = np.asarray(leaf)
        if np.issubdtype(x.dtype, np.floating):
            assert np.isfinite(x).all()
