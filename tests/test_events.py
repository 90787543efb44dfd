"""Sparse commands and outputs: ``Crowd.events`` against ``Crowd.commands``, padding,
duplicates, errors, ``Crowd.step(out=)`` and ``frame_events`` against NumPy.

Only the public API is used; one crowd shape for the whole file, so each entry point
compiles once per event capacity.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest
from compiles import no_compiles
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import crowdsync as cs
from crowdsync import EventKind

N, A = 48, 4
LIB = cs.builtin_library()
CYCLIC = np.array([c.cyclic for c in LIB.clips])
NAMES = [f.name for f in dataclasses.fields(cs.Events)]


@pytest.fixture(scope="module")
def crowd():
    return cs.Crowd(LIB, N, slots=A)


def requests(rng, p: float, form: str = "mask", population: bool = False) -> dict:
    """Random requests of one frame (``p``: chance of a start per slot, stops and resets
    rarer), as masks for ``Crowd.commands`` and, for ``form == "pairs"``, the same as
    ``(char, slot)`` pairs with one value per pair for ``Crowd.events``."""
    start = rng.uniform(size=(N, A)) < p
    stop = rng.uniform(size=(N, A)) < p / 2
    clip = rng.integers(len(LIB), size=(N, A))
    kw = dict(start=start, clip=clip, priority=rng.choice([0.0, 1.0, 2.0, 3.0], size=(N, A)),
              fade_in=rng.choice([0.0, 0.1, 0.3], size=(N, A)), fade_out=rng.choice([0.0, 0.15, 0.3], size=(N, A)),
              entry=np.where(CYCLIC[clip] & (rng.uniform(size=(N, A)) < 0.3), 1, rng.choice([0, 2], size=(N, A))),
              stop=stop, stop_fade=np.where(rng.uniform(size=(N, A)) < 0.5, np.nan, 0.2),
              reset=rng.uniform(size=N) < p / 4)
    if population:
        who = rng.uniform(size=N)
        kw["spawn"], kw["despawn"] = who < p, who > 1 - p
    return kw


def as_pairs(kw: dict) -> dict:
    """The same requests with ``start``/``stop`` as ``(char, slot)`` pairs and per-pair values."""
    out = dict(kw)
    c, s = np.nonzero(kw["start"])
    out["start"] = np.stack([c, s], axis=1)
    for name in ("clip", "priority", "fade_in", "fade_out", "entry"):
        out[name] = np.asarray(kw[name])[c, s]
    c, s = np.nonzero(kw["stop"])
    out["stop"] = np.stack([c, s], axis=1)
    out["stop_fade"] = np.asarray(kw["stop_fade"])[c, s]
    out["reset"] = np.flatnonzero(kw["reset"])
    return out


def assert_frames_equal(a, b, what=""):
    for (path, x), y in zip(jax.tree_util.tree_flatten_with_path(a)[0], jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=f"{what}{jax.tree_util.keystr(path)}")


def play_both(crowd, frames, rng_alive=None):
    """Steps the crowd with the dense batch and with the event list of each frame's requests."""
    alive = True if rng_alive is None else rng_alive
    sd, se = crowd.init(alive=alive), crowd.init(alive=alive)
    busy = 0
    for k, (dense_kw, event_kw) in enumerate(frames):
        sd, fd = crowd.step(sd, crowd.commands(**dense_kw))
        se, fe = crowd.step(se, crowd.events(**event_kw))
        assert_frames_equal(fd, fe, f"frame {k} ")
        busy += int(np.sum(np.asarray(fd.joined))) + int(np.sum(np.asarray(fd.boundaries)))
    assert_frames_equal(sd, se, "state ")
    return busy


# --- events against the dense batch ---------------------------------------------------------

@settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])  # the first example compiles
@given(seed=st.integers(0, 2**32 - 1), p=st.sampled_from([0.0, 0.02, 0.1, 0.4]),
       form=st.sampled_from(["mask", "pairs"]), population=st.booleans())
def test_events_play_as_the_dense_batch(crowd, seed, p, form, population):
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(4):  # (the longer runs are the next test's)
        kw = requests(rng, p, population=population)
        frames.append((kw, as_pairs(kw) if form == "pairs" else kw))
    alive = rng.uniform(size=N) < 0.7 if population else None
    play_both(crowd, frames, alive)


def test_random_traffic_exercises_the_engine_and_matches(crowd):
    """A longer run at a command rate that starts, stops, joins and crosses boundaries."""
    rng = np.random.default_rng(7)
    frames = [(kw, as_pairs(kw)) for kw in (requests(rng, 0.05, population=True) for _ in range(40))]
    assert play_both(crowd, frames, rng.uniform(size=N) < 0.8) > 50


def test_to_commands_equals_the_dense_batch_where_it_is_read(crowd):
    rng = np.random.default_rng(3)
    kw = requests(rng, 0.3, population=True)
    dense = crowd.commands(**kw)
    sparse = jax.jit(cs.to_commands, static_argnums=(1, 2))(crowd.events(**as_pairs(kw)), N, A)
    for name in ("reset", "start", "stop", "spawn", "despawn"):
        np.testing.assert_array_equal(getattr(dense, name), getattr(sparse, name), err_msg=name)
    start, stop = np.asarray(dense.start), np.asarray(dense.stop)
    assert start.any() and stop.any()
    for name in ("clip", "priority", "fade_in", "fade_out", "entry"):
        np.testing.assert_array_equal(np.asarray(getattr(dense, name))[start],
                                      np.asarray(getattr(sparse, name))[start], err_msg=name)
    np.testing.assert_array_equal(np.asarray(dense.stop_fade)[stop], np.asarray(sparse.stop_fade)[stop])
    # Where nothing is requested, the dense defaults (so scalar defaults give the same batch).
    assert_frames_equal(crowd.commands(), jax.jit(cs.to_commands, static_argnums=(1, 2))(crowd.events(), N, A))


def test_capacity_is_a_power_of_two_and_counts_in_a_bucket_compile_nothing(crowd):
    assert crowd.events().capacity == 64
    assert crowd.events(reset=np.arange(N)).capacity == 64
    starts = np.stack(np.nonzero(np.ones((N, A), bool)), axis=1)
    assert crowd.events(start=starts[:65], clip=0).capacity == 128
    assert crowd.events(start=starts, clip=0, reset=np.arange(N)).capacity == 256
    assert crowd.events(start=starts[:3], clip=0, capacity=8).capacity == 8
    s = crowd.init()
    s, _ = crowd.step(s, crowd.events(start=starts[:5], clip=1))
    with no_compiles():
        for k in (0, 1, 17, 40, 64):
            s, _ = crowd.step(s, crowd.events(start=starts[N - k:N] if k else None, clip=2,
                                              priority=float(k), fade_in=0.01 * k))


# --- padding and duplicates -----------------------------------------------------------------

def test_padding_rows_do_nothing(crowd):
    """Rows of kind NONE, characters out of range and slots out of range change nothing,
    whatever their other fields hold; nor does a larger capacity."""
    rng = np.random.default_rng(11)
    kws = [as_pairs(requests(rng, 0.1)) for _ in range(5)]
    s1, s2, s3 = crowd.init(), crowd.init(), crowd.init()
    for k, kw in enumerate(kws):
        ev = crowd.events(**kw)
        big = crowd.events(**kw, capacity=512)
        junk = crowd.events(**kw, capacity=256)
        m = ev.capacity
        host = {nm: np.asarray(getattr(junk, nm)).copy() for nm in NAMES}
        pad = slice(m, 256)
        host["kind"][pad] = rng.choice([int(EventKind.NONE), int(EventKind.START), int(EventKind.RESET),
                                        int(EventKind.SPAWN), int(EventKind.DESPAWN)], size=256 - m)
        host["char"][pad] = np.where(host["kind"][pad] == EventKind.NONE, rng.integers(N, size=256 - m),
                                     rng.choice([N, N + 5, -1, -N], size=256 - m))
        # Starts and stops on a live character but no slot.
        host["kind"][m:m + 4] = [EventKind.START, EventKind.STOP, EventKind.START, EventKind.STOP]
        host["char"][m:m + 4] = 0
        host["slot"][m:m + 4] = [A, -1, A + 3, -A]
        host["clip"][pad] = rng.integers(len(LIB), size=256 - m)
        host["priority"][pad] = 7.0
        s1, f1 = crowd.step(s1, ev)
        s2, f2 = crowd.step(s2, big)
        s3, f3 = crowd.step(s3, cs.Events(**host))
        assert_frames_equal(f1, f2, f"frame {k} capacity 512 ")
        assert_frames_equal(f1, f3, f"frame {k} junk padding ")


def _raw(rows) -> cs.Events:
    """Events from ``(kind, char, slot, clip, priority)`` rows, padded to 64."""
    cap = 64
    f = {nm: np.zeros(cap, dt) for nm, dt in (("char", np.int32), ("kind", np.int8), ("slot", np.int32),
                                              ("clip", np.int32), ("entry", np.int8))}
    f.update({nm: np.full(cap, v, np.float32) for nm, v in (("priority", 1.0), ("fade_in", 0.2),
                                                            ("fade_out", 0.2), ("stop_fade", -1.0))})
    f["char"][:] = N
    for i, (kind, char, slot, clip, prio) in enumerate(rows):
        f["kind"][i], f["char"][i], f["slot"][i], f["clip"][i], f["priority"][i] = kind, char, slot, clip, prio
    return cs.Events(**f)


def test_duplicate_starts_on_one_slot_keep_the_last_row(crowd):
    S = EventKind.START
    dup = _raw([(S, 3, 1, 2, 5.0), (S, 9, 0, 1, 1.0), (S, 3, 1, 4, 2.0)])
    cmds = jax.jit(cs.to_commands, static_argnums=(1, 2))(dup, N, A)
    assert int(cmds.clip[3, 1]) == 4 and float(cmds.priority[3, 1]) == 2.0
    start = np.zeros((N, A), bool)
    start[3, 1] = start[9, 0] = True
    clip = np.zeros((N, A), np.int64)
    clip[3, 1], clip[9, 0] = 4, 1
    prio = np.ones((N, A))
    prio[3, 1] = 2.0
    s1, f1 = crowd.step(crowd.init(), dup)
    s2, f2 = crowd.step(crowd.init(), crowd.commands(start=start, clip=clip, priority=prio))
    assert_frames_equal(f1, f2)


def test_spawn_and_despawn_of_one_character_is_a_spawn(crowd):
    both = _raw([(EventKind.DESPAWN, 5, 0, 0, 0.0), (EventKind.SPAWN, 5, 0, 0, 0.0),
                 (EventKind.SPAWN, 5, 0, 0, 0.0)])
    alive = np.ones(N, bool)
    alive[5] = False
    _, f1 = crowd.step(crowd.init(alive=alive), both)
    s2, f2 = crowd.step(crowd.init(alive=alive), crowd.commands(spawn=[5]))
    assert_frames_equal(f1, f2)
    assert cs.Crowd.alive(s2)[5]


def test_empty_and_unused_fields_are_accepted_as_by_commands(crowd):
    """No pairs (``[]``), and ``[N, A]`` value arrays without any request, as Crowd.commands takes them."""
    full = np.ones((N, A))
    for kw in (dict(start=[], stop=[]), dict(priority=full, fade_in=full, stop_fade=full, clip=np.zeros((N, A), int))):
        ev = crowd.events(**kw)
        assert (np.asarray(ev.kind) == EventKind.NONE).all()
        crowd.commands(**{k: v for k, v in kw.items() if k not in ("start", "stop")})


def test_duplicate_requests_raise_on_the_host(crowd):
    with pytest.raises(ValueError, match=r"start\[2\]: \(char 3, slot 1\) is also start\[0\]"):
        crowd.events(start=[[3, 1], [4, 0], [3, 1]], clip=0)
    with pytest.raises(ValueError, match=r"stop\[1\]: \(char 7, slot 2\)"):
        crowd.events(stop=[[7, 2], [7, 2]])
    with pytest.raises(ValueError, match=r"despawn\[4\]: agent 4 is also spawned"):
        crowd.events(spawn=[1, 4], despawn=[4])
    # Repeated agent ids are one request, as in Crowd.commands.
    assert_frames_equal(jax.jit(cs.to_commands, static_argnums=(1, 2))(crowd.events(reset=[2, 2, 5]), N, A),
                        jax.jit(cs.to_commands, static_argnums=(1, 2))(crowd.events(reset=[5, 2]), N, A))


# --- errors -----------------------------------------------------------------------------------

M = np.zeros((N, A), bool)
M[2, 1] = True
NONCYCLIC = next(i for i, c in enumerate(LIB.clips) if not c.cyclic)


@pytest.mark.parametrize("kw, exc, msg", [
    (dict(start=M, clip=99), ValueError, r"clip\[2, 1\]: unknown clip id 99"),
    (dict(start=[[2, 1]], clip=[99]), ValueError, r"clip\[0\]: unknown clip id 99"),
    (dict(start=M), ValueError, r"clip: starts were requested but clip is None"),
    (dict(start=M, clip="nope"), ValueError, r"clip: unknown clip name 'nope'"),
    (dict(start=M, clip=0, priority=np.nan), ValueError, r"priority\[\]: nan must be finite"),
    (dict(start=[[2, 1], [3, 0]], clip=0, priority=[1.0, np.inf]), ValueError, r"priority\[1\]: inf must be finite"),
    (dict(start=M, clip=0, fade_in=-1.0), ValueError, r"fade_in\[2, 1\]: -1.0 must be >= 0"),
    (dict(start=[[2, 1]], clip=0, fade_out=[-0.5]), ValueError, r"fade_out\[0\]: -0.5 must be >= 0"),
    (dict(start=M, clip=NONCYCLIC, entry="best"), ValueError, r"entry\[2, 1\]: 'best' needs a cyclic clip"),
    (dict(start=M, clip=0, entry="worst"), ValueError, r"entry: 'worst' must be"),
    (dict(start=M, clip=0, entry=7), ValueError, r"entry\[2, 1\]: 7 is not an entry code"),
    (dict(stop=[[2, 1]], stop_fade=[-1.0]), ValueError, r"stop_fade\[0\]: -1.0 must be >= 0"),
    (dict(stop=M, stop_fade=np.inf), ValueError, r"stop_fade\[\]: inf must be >= 0"),
    (dict(start=[[N, 0]], clip=0), ValueError, rf"start\[0\]: char {N} is out of range \[0, {N}\)"),
    (dict(stop=[[0, 1], [1, A]]), ValueError, rf"stop\[1\]: slot {A} is out of range \[0, {A}\)"),
    (dict(start=[2, 1], clip=0), ValueError, r"start: \(char, slot\) pairs of shape \(2,\) must be \(k, 2\)"),
    (dict(start=np.ones((N, A)), clip=0), TypeError, r"start: expected a bool\[48, 4\] mask"),
    (dict(start=np.ones((N, 2), bool), clip=0), ValueError, r"start: shape \(48, 2\) does not broadcast"),
    (dict(reset=[N + 1]), ValueError, rf"reset\[0\]: agent id {N + 1} is out of range"),
    (dict(reset=np.ones(3, bool)), ValueError, r"reset: shape \(3,\) does not broadcast"),
    (dict(spawn=[0.5]), TypeError, r"spawn: expected agent ids"),
    (dict(reset=np.arange(N), capacity=16), ValueError, r"capacity: 16 is below the 48 events"),
    (dict(capacity=0), ValueError, r"capacity: 0 is below the minimum 1"),
])
def test_errors_name_the_field_and_the_value(crowd, kw, exc, msg):
    with pytest.raises(exc, match=msg):
        crowd.events(**kw)


def test_step_rejects_malformed_event_lists(crowd):
    ev = crowd.events()
    bad = dataclasses.replace(ev, slot=ev.slot[:10])
    with pytest.raises(ValueError, match=r"events.slot: shape \(10,\) must be \(64,\)"):
        crowd.step(crowd.init(), bad)
    with pytest.raises(TypeError, match=r"events.priority: dtype int32 is not a float type"):
        crowd.step(crowd.init(), dataclasses.replace(ev, priority=ev.char))
    with pytest.raises(ValueError, match=r"events.char: shape \(1, 64\) must be \(E,\)"):
        crowd.step(crowd.init(), cs.stack_events([ev]))
    with pytest.raises(ValueError, match=r"events.char: shape \(64,\) must be \(F, E\)"):
        crowd.run(crowd.init(), ev)


# --- run -----------------------------------------------------------------------------------

def test_run_with_stacked_events_equals_run_with_stacked_batches(crowd):
    rng = np.random.default_rng(5)
    kws = [requests(rng, p) for p in (0.2, 0.0, 0.05, 0.6, 0.1)]
    dense = jax.tree_util.tree_map(lambda *x: np.stack(x), *[crowd.commands(**kw) for kw in kws])
    events = cs.stack_events([crowd.events(**as_pairs(kw)) for kw in kws])
    assert events.char.shape[0] == 5 and len({crowd.events(**kw).capacity for kw in kws}) > 1
    s1, f1 = crowd.run(crowd.init(), dense)
    s2, f2 = crowd.run(crowd.init(), events)
    assert_frames_equal(f1, f2)
    assert_frames_equal(s1, s2)
    # frame_events of a run: one list per frame.
    fe = cs.frame_events(f2, capacity=16)
    assert fe.char.shape == (5, 16)
    for k in range(5):
        who, fs, an = expected(f2, k)
        assert int(fe.count[k]) == who.size and bool(fe.overflow[k]) == (who.size > 16)
        for x, y in zip(listed(fe, k), (who[:16], fs[:16], an[:16])):
            np.testing.assert_array_equal(x, y, err_msg=f"frame {k}")


# --- donated outputs --------------------------------------------------------------------------

def test_out_gives_the_same_frames_in_the_donated_buffers(crowd):
    rng = np.random.default_rng(9)
    kws = [requests(rng, 0.1) for _ in range(6)]
    s1, s2 = crowd.init(), crowd.init()
    s2, prev = crowd.step(s2, None)
    s1, _ = crowd.step(s1, None)
    for k, kw in enumerate(kws):
        c = crowd.commands(**kw)  # (events take the same path: one compile is enough here)
        ptrs = sorted(x.unsafe_buffer_pointer() for x in jax.tree_util.tree_leaves(prev))
        s1, f1 = crowd.step(s1, c)
        s2, f2 = crowd.step(s2, c, out=prev)
        assert_frames_equal(f1, f2, f"frame {k} ")
        assert all(x.is_deleted() for x in jax.tree_util.tree_leaves(prev))
        assert sorted(x.unsafe_buffer_pointer() for x in jax.tree_util.tree_leaves(f2)) == ptrs
        prev = f2
    assert_frames_equal(s1, s2, "state ")


def test_out_rejects_a_used_or_foreign_frame(crowd):
    s, f = crowd.step(crowd.init(), None)
    s, g = crowd.step(s, None, out=f)
    with pytest.raises(ValueError, match=r"out: its buffers were already donated"):
        crowd.step(s, None, out=f)
    with pytest.raises(TypeError, match=r"out: expected a crowdsync.Frame"):
        crowd.step(s, None, out=s)
    with pytest.raises(ValueError, match=r"out.clip: shape \(8, 4\) must be \(48, 4\)"):
        crowd.step(s, None, out=jax.tree_util.tree_map(lambda x: x[:8], g))
    with pytest.raises(ValueError, match=r"out.records: a frame without records for record=True"):
        crowd.step(crowd.init(record=True), None, out=g, record=True)


# --- sparse outputs ---------------------------------------------------------------------------

def listed(fe, k=None):
    """``(char, footsteps, anomaly)`` of the listed rows (as NumPy), frame ``k`` of a stack."""
    pick = (lambda x: np.asarray(x)) if k is None else (lambda x: np.asarray(x)[k])
    m = min(int(pick(fe.count)), pick(fe.char).shape[0])
    return pick(fe.char)[:m], pick(fe.footsteps)[:m], pick(fe.anomaly)[:m]


def expected(frame, k=None):
    fs = np.asarray(frame.footsteps if k is None else frame.footsteps[k])
    an = np.asarray(cs.anomaly_flags(frame))
    an = an if k is None else an[k]
    who = np.flatnonzero((fs != 0) | (an != 0))
    return who, fs[who], an[who]


def test_frame_events_lists_exactly_the_characters_with_bits(crowd):
    rng = np.random.default_rng(13)
    s = crowd.init(alive=rng.uniform(size=N) < 0.9)
    seen_fs = seen_an = 0
    for k in range(30):
        s, fr = crowd.step(s, crowd.events(**as_pairs(requests(rng, 0.08))))
        fe = cs.frame_events(fr, capacity=N)
        who, fs, an = expected(fr)
        got = listed(fe)
        assert int(fe.count) == who.size and not bool(fe.overflow)
        for x, y in zip(got, (who, fs, an)):
            np.testing.assert_array_equal(x, y, err_msg=f"frame {k}")
        pad = np.asarray(fe.char)[who.size:]
        assert (pad == N).all() and (np.asarray(fe.footsteps)[who.size:] == 0).all()
        seen_fs += int((fs != 0).sum())
        seen_an += int((an != 0).sum())
    assert seen_fs > 0 and seen_an > 0


def test_frame_events_reports_overflow_and_keeps_the_first(crowd):
    rng = np.random.default_rng(17)
    s = crowd.init()
    for _ in range(30):
        s, fr = crowd.step(s, crowd.commands(**requests(rng, 0.3)))
        who, fs, an = expected(fr)
        if who.size > 4:
            break
    assert who.size > 4
    fe = cs.frame_events(fr, capacity=4)
    assert bool(fe.overflow) and int(fe.count) == who.size
    np.testing.assert_array_equal(np.asarray(fe.char), who[:4])
    np.testing.assert_array_equal(np.asarray(fe.anomaly), an[:4])
    fe = cs.frame_events(fr, capacity=who.size)
    assert not bool(fe.overflow)


def test_frame_events_rejects_bad_arguments(crowd):
    _, fr = crowd.step(crowd.init(), None)
    with pytest.raises(ValueError, match=r"capacity: 0 is below the minimum 1"):
        cs.frame_events(fr, 0)
    with pytest.raises(TypeError, match=r"frame: expected a crowdsync.Frame"):
        cs.frame_events(crowd.init(), 4)
