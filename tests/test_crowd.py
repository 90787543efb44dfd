"""The crowd engine (SPEC §8): ``cs.Crowd`` against ``cs.synchronize``, vmap against a
loop of single characters, jit against eager, no recompiles, the invariant over long
random traffic, and anomalies reported in the frame flags.

Only the public API (``Crowd.init``, ``commands``, ``step``, ``run``) is used; the
no-recompile guard counts every XLA compile (tests/compiles.py).
"""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest
from compiles import compiles, no_compiles

import crowdsync as cs
from crowdsync import Phase

# Every test here runs on both crowd engines (the XLA engine and the compiled CPU frame).
pytestmark = pytest.mark.usefixtures("both_backends")

DS, RS, LS, FL, ERR = (int(p) for p in Phase)
FPS = 60.0
SLOTS = 4
WINDOW = 5
# The built-in clips plus two that provoke rule 3 (a one-element right-foot stand, and a
# long non-cyclic clip reaching a left support beyond the window); one library shape for
# every test of the file, so each crowd size compiles once.
STAND_R = cs.make_clip("stand_r", ["RS"], [1.0], cyclic=True)
LATE_L = cs.make_clip("late_l", ["DS", "FL", "DS", "FL", "DS", "FL", "DS", "LS"], [0.1] * 8, cyclic=False)
LIB = cs.ClipLibrary(list(cs.builtin_library().clips) + [STAND_R, LATE_L], capacity=16,
                     max_length=8, neutral="idle")
TABLE = cs.COMBINE_TABLE

# Tolerances: the crowd and synchronize run the same float32 frame step; only XLA's
# fusion of a batch of 64 against a batch of 1 may round differently.
TOL_TIME = 1e-5
TOL_WEIGHT = 1e-5
TOL_VMAP = 1e-6

INT_FIELDS = ("clip", "phase", "status", "support", "footsteps", "boundaries")
BOOL_FIELDS = ("joined", "dropped", "pending", "released", "clamped", "overflow", "cut",
               "stop_ignored")
FLOAT_FIELDS = ("motion_time", "weight", "activation", "neutral")


# --- schedules and command batches ------------------------------------------------------

def random_schedule(rng: np.random.Generator, duration: float, slots: int = SLOTS,
                    n_commands: int = 12) -> list:
    """A random schedule over the built-in library (no two commands of one kind on one
    slot in one frame, so nothing is decided on the host)."""
    out, seen = [], set()
    times = np.sort(rng.uniform(0.0, duration * 0.95, n_commands))
    for t in times:
        t = float(round(t, 4))
        k = math.ceil(t * FPS - 1e-6)
        u = rng.uniform()
        slot = int(rng.integers(slots))
        if u < 0.04:
            if (k, "reset") not in seen:
                seen.add((k, "reset"))
                out.append(cs.Reset(t))
            continue
        kind = "stop" if u < 0.35 else "start"
        if (k, kind, slot) in seen:
            continue
        seen.add((k, kind, slot))
        if kind == "stop":
            out.append(cs.Stop(t, slot, fade_out=[None, 0.0, 0.25][int(rng.integers(3))]))
            continue
        clip = int(rng.integers(len(LIB)))
        entry = "best" if LIB.clips[clip].cyclic and rng.uniform() < 0.3 else "first"
        out.append(cs.Start(t, slot, clip, priority=float(rng.choice([0.0, 1.0, 2.0, 3.0])),
                            fade_in=float(rng.choice([0.0, 0.1, 0.3])),
                            fade_out=float(rng.choice([0.0, 0.1, 0.3])), entry=entry))
    return out


def schedule_arrays(schedules: list, n_frames: int, slots: int = SLOTS) -> dict:
    """Per-frame command arrays ``[F, N, A]`` / ``[F, N]`` (effect frame ``ceil(t·fps - 1e-6)``)."""
    n = len(schedules)
    f = n_frames
    arr = dict(start=np.zeros((f, n, slots), bool), clip=np.zeros((f, n, slots), np.int64),
               priority=np.zeros((f, n, slots)), fade_in=np.zeros((f, n, slots)),
               fade_out=np.zeros((f, n, slots)), entry=np.zeros((f, n, slots), bool),
               stop=np.zeros((f, n, slots), bool), stop_fade=np.full((f, n, slots), np.nan),
               reset=np.zeros((f, n), bool))
    for c, sched in enumerate(schedules):
        for cmd in sched:
            k = min(max(math.ceil(cmd.t * FPS - 1e-6), 0), f - 1)
            if isinstance(cmd, cs.Reset):
                arr["reset"][k, c] = True
            elif isinstance(cmd, cs.Stop):
                arr["stop"][k, c, cmd.slot] = True
                if cmd.fade_out is not None:
                    arr["stop_fade"][k, c, cmd.slot] = cmd.fade_out
            else:
                arr["start"][k, c, cmd.slot] = True
                arr["clip"][k, c, cmd.slot] = LIB.index(cmd.clip)
                arr["priority"][k, c, cmd.slot] = cmd.priority
                arr["fade_in"][k, c, cmd.slot] = cmd.fade_in
                arr["fade_out"][k, c, cmd.slot] = cmd.fade_out
                arr["entry"][k, c, cmd.slot] = cmd.entry == "best"
    return arr


def frame_commands(crowd: cs.Crowd, arr: dict, k: int, rows=slice(None)):
    return crowd.commands(**{name: v[k][rows] for name, v in arr.items()})


def run_frames(crowd: cs.Crowd, arr: dict, n_frames: int, rows=slice(None), rate=None) -> dict:
    """Steps ``crowd`` frame by frame; returns every frame field stacked ``[F, N, ...]``."""
    state = crowd.init()
    out = {name: [] for name in INT_FIELDS + BOOL_FIELDS + FLOAT_FIELDS}
    for k in range(n_frames):
        state, fr = crowd.step(state, frame_commands(crowd, arr, k, rows), dt=1 / FPS, rate=rate)
        for name in out:
            out[name].append(np.asarray(getattr(fr, name)))
    return {name: np.stack(v) for name, v in out.items()}


def wrapped_diff(lib, clips, a, b):
    """|a - b| of motion times, modulo the cycle for cyclic clips (-1: not playing)."""
    d = np.abs(a - b)
    for c in np.unique(clips[clips >= 0]):
        clip = lib.clips[int(c)]
        if clip.cyclic:
            m = clips == c
            t = clip.total
            d[m] = np.abs((a[m] - b[m] + t / 2) % t - t / 2)
    return np.where(clips >= 0, d, 0.0)


def fold(phases, mask):
    """Combination over the last axis of ``phases`` where ``mask`` (others DS)."""
    out = np.zeros(phases.shape[:-1], np.int8)
    for i in range(phases.shape[-1]):
        out = TABLE[out, np.where(mask[..., i], phases[..., i], DS)]
    return out


# --- a crowd of 64 different schedules against synchronize ---------------------------------

N64 = 64
DURATION = 4.0
N_FRAMES = int(round(DURATION * FPS))


@pytest.fixture(scope="module")
def crowd64():
    rng = np.random.default_rng(20260213)
    schedules = [random_schedule(rng, DURATION, n_commands=int(rng.integers(4, 16))) for _ in range(N64)]
    arr = schedule_arrays(schedules, N_FRAMES)
    crowd = cs.Crowd(LIB, N64, slots=SLOTS, window=WINDOW)
    frames = run_frames(crowd, arr, N_FRAMES)
    return schedules, arr, crowd, frames


def test_crowd_matches_synchronize_per_character(crowd64):
    schedules, arr, _, frames = crowd64
    for c, sched in enumerate(schedules):
        tl = cs.synchronize(LIB, sched, duration=DURATION, fps=FPS, window=WINDOW, max_actions=SLOTS)
        assert tl.clip.shape == (N_FRAMES, SLOTS)
        where = f"character {c}, schedule {sched}"
        # Element tables: clips and phases of every slot, the support and footsteps, exactly.
        np.testing.assert_array_equal(frames["clip"][:, c], tl.clip, err_msg=where)
        np.testing.assert_array_equal(frames["phase"][:, c], tl.phase, err_msg=where)
        np.testing.assert_array_equal(frames["support"][:, c], tl.support, err_msg=where)
        np.testing.assert_array_equal(frames["footsteps"][:, c], tl.footsteps, err_msg=where)
        for name, v in tl.flags.items():
            np.testing.assert_array_equal(frames[name][:, c], v, err_msg=f"flag {name}: {where}")
        # Motion times and weights to float32 noise.
        err = wrapped_diff(LIB, tl.clip, frames["motion_time"][:, c], tl.motion_time)
        assert err.max() <= TOL_TIME, (err.max(), where)
        np.testing.assert_allclose(frames["weight"][:, c], tl.weight, atol=TOL_WEIGHT, err_msg=where)
        np.testing.assert_allclose(frames["activation"][:, c], tl.activation, atol=TOL_WEIGHT, err_msg=where)
        np.testing.assert_allclose(frames["neutral"][:, c], tl.neutral, atol=TOL_WEIGHT, err_msg=where)
        # Delays: every join of the timeline is a join flag of the crowd in the frame that
        # contains the join time, and every drop a drop flag in its frame.
        frame_start = np.arange(N_FRAMES) / FPS
        for slot in range(SLOTS):
            joins = sorted(r.join_time for r in tl.commands
                           if isinstance(r.command, cs.Start) and r.command.slot == slot
                           and r.join_time is not None)
            crowd_joins = np.flatnonzero(frames["joined"][:, c, slot])
            assert len(joins) == len(crowd_joins), (slot, joins, crowd_joins, where)
            for jt, k in zip(joins, crowd_joins):
                assert frame_start[k] - 1e-6 <= jt <= frame_start[k] + 1 / FPS + 1e-6, (slot, jt, k, where)
            drops = set()
            for r in tl.commands:
                if isinstance(r.command, cs.Start) and r.command.slot == slot and r.dropped:
                    t = r.effect_time if r.drop_time is None else r.drop_time
                    if r.reason == "max_start_delay":
                        t -= 1 / FPS  # reported at the end of the frame that dropped it
                    drops.add(int(round(t * FPS)))
            assert drops == set(np.flatnonzero(frames["dropped"][:, c, slot]).tolist()), (slot, where)


def test_schedules_exercise_the_engine(crowd64):
    """The random traffic above is not trivial: joins, drops, holds' releases or not,
    boundaries crossed in most frames, several clips at once."""
    _, _, _, frames = crowd64
    assert frames["joined"].sum() > 200
    assert frames["dropped"].sum() > 10
    assert frames["boundaries"].sum() > N64 * 10
    assert ((frames["clip"] >= 0).sum(-1) >= 2).mean() > 0.2
    assert frames["cut"].any() and frames["stop_ignored"].any()


def test_vmap_equals_a_loop_of_single_characters(crowd64):
    _, arr, _, frames = crowd64
    single = cs.Crowd(LIB, 1, slots=SLOTS, window=WINDOW)
    n_frames = 150
    for c in (0, 17, 42):
        one = run_frames(single, arr, n_frames, rows=slice(c, c + 1))
        for name in INT_FIELDS + BOOL_FIELDS:
            np.testing.assert_array_equal(one[name][:, 0], frames[name][:n_frames, c], err_msg=f"{name}, character {c}")
        for name in FLOAT_FIELDS:
            np.testing.assert_allclose(one[name][:, 0], frames[name][:n_frames, c], atol=TOL_VMAP,
                                       err_msg=f"{name}, character {c}")


def test_new_command_values_compile_nothing(crowd64):
    _, arr, _, _ = crowd64
    crowd = cs.Crowd(LIB, N64, slots=SLOTS, window=WINDOW)  # same shapes, its own params
    state = crowd.init()
    state, _ = crowd.step(state, frame_commands(crowd, arr, 0))  # warm: the shapes exist already
    rng = np.random.default_rng(7)
    cyclic = np.array([c.cyclic for c in LIB.clips])
    batches = []
    for k in range(3):
        clip = rng.integers(len(LIB), size=(N64, SLOTS))  # any clip; "best" where it is cyclic
        batches.append(crowd.commands(
            start=rng.uniform(size=(N64, SLOTS)) < 0.3, clip=clip,
            priority=rng.uniform(0, 5, (N64, SLOTS)), fade_in=rng.uniform(0, 1, (N64, SLOTS)),
            fade_out=rng.uniform(0, 1, (N64, SLOTS)), entry=cyclic[clip],
            stop=rng.uniform(size=(N64, SLOTS)) < 0.2, stop_fade=0.3, reset=rng.uniform(size=N64) < 0.05))
    assert len({int(c) for b in batches for c in np.asarray(b.clip)[np.asarray(b.start)]}) > 3
    with no_compiles():
        for k, cmds in enumerate(batches):
            state, fr = crowd.step(state, cmds, dt=1 / 30 + k * 0.01, rate=rng.uniform(0.5, 2.0, N64))
            crowd.set_params(tension=0.1 * k, idle_step=0.2 + 0.05 * k, max_start_delay=k)
        jax.block_until_ready(fr)


def test_run_equals_step_and_new_frame_counts_reuse_the_compiled_scan(crowd64):
    """``Crowd.run`` over 5 frames (padded to 8 with frames that change nothing) gives the
    frames and the state of 5 steps; 7 frames (also padded to 8) compile no new scan."""
    _, arr, crowd, frames = crowd64
    cmds = lambda lo, hi: jax.tree_util.tree_map(  # noqa: E731
        lambda *xs: np.stack(xs), *[frame_commands(crowd, arr, k) for k in range(lo, hi)])
    state, fr = crowd.run(crowd.init(), cmds(0, 5), dt=1 / FPS)
    for name in INT_FIELDS + BOOL_FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(fr, name)), frames[name][:5], err_msg=name)
    for name in FLOAT_FIELDS:
        np.testing.assert_allclose(np.asarray(getattr(fr, name)), frames[name][:5], atol=TOL_VMAP, err_msg=name)
    stepped = crowd.init()
    for k in range(5):
        stepped, _ = crowd.step(stepped, frame_commands(crowd, arr, k), dt=1 / FPS)
    for a, b in zip(jax.tree_util.tree_leaves(state), jax.tree_util.tree_leaves(stepped)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=TOL_VMAP)
    with compiles() as compiled:  # (the small padding and concatenation kernels may compile)
        state, fr = crowd.run(state, cmds(5, 12), dt=1 / FPS)
    assert not [name for name in compiled if "_crowd_run" in name], compiled
    assert np.asarray(fr.clip).shape[0] == 7


# --- jit against eager -------------------------------------------------------------------

@pytest.mark.slow
def test_jit_equals_eager():
    """A tiny crowd, two frames (a join from standing; a stop, a mid-step join and
    boundaries) under ``jax.disable_jit()`` against the jitted step (an eager frame
    costs 5-30 s: every primitive is dispatched on its own)."""
    crowd = cs.Crowd(LIB, 1, slots=2, window=2)
    walk, hop = LIB.index("walk"), LIB.index("hop_left")
    cmds = [crowd.commands(start=np.array([[True, False]]), clip=np.array([[walk, 0]]), fade_in=0.1),
            crowd.commands(start=np.array([[False, True]]), clip=np.array([[0, hop]]), priority=2.0,
                           stop=np.array([[True, False]]), stop_fade=0.3)]
    dts = [0.05, 0.5]

    def go():
        state = crowd.init()
        out = []
        for c, dt in zip(cmds, dts):
            state, fr = crowd.step(state, c, dt=dt)
            out.append(jax.tree_util.tree_map(np.asarray, fr))
        return out

    jitted = go()
    # Standard promotion for the eager run: eager vmap (unlike jit) gives an IntEnum such
    # as ``Phase.DS`` no weak type, so ``int8 == Phase.DS`` fails under the strict
    # promotion of conftest.py (a JAX quirk, not a difference of results).
    with jax.disable_jit(), jax.numpy_dtype_promotion("standard"):
        eager = go()
    assert int(jitted[1].boundaries[0]) >= 2 and bool(jitted[1].joined[0, 1])
    assert int(jitted[1].status[0, 0]) != 2  # the walk is no longer active
    for k, (a, b) in enumerate(zip(jitted, eager)):
        for name in INT_FIELDS + BOOL_FIELDS:
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=f"frame {k} {name}")
        for name in FLOAT_FIELDS:
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=1e-6, err_msg=f"frame {k} {name}")


# --- the invariant over long random traffic -----------------------------------------------

def traffic_arrays(rng, n_frames: int, n: int, slots: int, p_event: float) -> dict:
    """Vectorized random commands ``[F, N, A]``: starts, stops (with their own fades or
    not) and rare resets, over every clip of the library."""
    shape = (n_frames, n, slots)
    event = rng.uniform(size=(n_frames, n)) < p_event
    slot = rng.integers(slots, size=(n_frames, n))
    onehot = np.arange(slots)[None, None, :] == slot[..., None]
    kind = rng.uniform(size=(n_frames, n))
    start = event[..., None] & onehot & (kind < 0.62)[..., None]
    stop = event[..., None] & onehot & ((kind >= 0.62) & (kind < 0.99))[..., None]
    reset = event & (kind >= 0.995)
    clip = rng.integers(len(LIB), size=shape)
    cyclic = np.array([c.cyclic for c in LIB.clips])
    return dict(start=start, clip=clip, priority=rng.choice([0.0, 1.0, 2.0, 3.0], size=shape),
                fade_in=rng.choice([0.0, 0.1, 0.3], size=shape), fade_out=rng.choice([0.0, 0.15, 0.3], size=shape),
                entry=cyclic[clip] & (rng.uniform(size=shape) < 0.3), stop=stop,
                stop_fade=np.where(rng.uniform(size=shape) < 0.5, np.nan, 0.2), reset=reset)


@pytest.mark.slow
def test_no_frame_ever_combines_to_err_under_random_traffic(both_backends):
    """1 000 characters, 10 000 frames (about 2.8 min of game time each) on the compiled CPU
    frame, run in chunks; the XLA engine plays the first 2 500 of them (the two engines are
    bit-identical on such traffic, tests/test_fast_engine.py; the full run took 107 s in CI
    on XLA, under 31 s on the compiled frame)."""
    n, slots, chunk = 1000, SLOTS, 500
    n_chunks = 5 if both_backends == "xla" else 20
    crowd = cs.Crowd(LIB, n, slots=slots, window=WINDOW)
    rng = np.random.default_rng(99)
    state = crowd.init()
    totals = dict(boundaries=0, joined=0, dropped=0, released=0, multi=0, excused=0)
    steps_done = np.zeros(n, np.int64)  # boundaries crossed so far, per character
    last_release = np.full(n, -10 ** 9)  # steps_done at each character's last release flag
    for c in range(n_chunks):
        arr = traffic_arrays(rng, chunk, n, slots, p_event=1 / 60)
        per = [crowd.commands(**{k: v[f] for k, v in arr.items()}) for f in range(chunk)]
        batch = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *per)
        rate = rng.uniform(0.5, 2.0, n)
        state, fr = crowd.run(state, batch, dt=1 / FPS, rate=rate)
        support = np.asarray(fr.support)
        phase = np.asarray(fr.phase)
        clip = np.asarray(fr.clip)
        released = np.asarray(fr.released)
        assert (support != ERR).all(), f"chunk {c}: a frame combined to ERR"
        assert (phase != ERR).all()
        # The support is the combination of the shown phases, except where a released slot
        # counts as DS: then a release was reported for that character, in this frame or
        # when the shown step was planned. A step is planned at the latest WINDOW boundaries
        # before it is shown (at the boundary that made it the frontier, or a re-plan after),
        # so the flag is at most WINDOW boundaries old.
        steps_now = steps_done[None, :] + np.cumsum(np.asarray(fr.boundaries), axis=0)
        seen = np.maximum.accumulate(np.where(released, steps_now, -10 ** 9), axis=0)
        seen = np.maximum(seen, last_release[None, :])
        last_release, steps_done = seen[-1], steps_now[-1]
        differs = fold(phase, clip >= 0) != support
        age = (steps_now - seen)[differs]
        assert age.max(initial=0) <= WINDOW, f"chunk {c}: support != combination, no release within the window"
        totals["excused"] += int(differs.sum())
        w = np.asarray(fr.weight)
        assert np.isfinite(w).all() and np.isfinite(np.asarray(fr.motion_time)).all()
        np.testing.assert_allclose(w.sum(-1) + np.asarray(fr.neutral), 1.0, atol=1e-5)
        assert (np.asarray(fr.boundaries) <= 8).all()
        totals["boundaries"] += int(np.asarray(fr.boundaries).sum())
        totals["joined"] += int(np.asarray(fr.joined).sum())
        totals["dropped"] += int(np.asarray(fr.dropped).sum())
        totals["released"] += int(released.sum())
        totals["multi"] += int(((clip >= 0).sum(-1) >= 2).sum())
    # The traffic exercised joins, drops and several actions at once.
    share = n_chunks / 20
    assert totals["joined"] > 20_000 * share and totals["dropped"] > 1000 * share, totals
    assert totals["released"] > 100 * share and totals["multi"] > 10 ** 5 * share, totals
    assert totals["excused"] > 0, totals  # the excuse above was exercised


# --- anomalies are reported, never silent -----------------------------------------------------

def _one(crowd, **kw):
    return crowd.commands(**{k: np.asarray(v)[None] for k, v in kw.items()})


def test_overflow_is_flagged_and_time_is_carried():
    crowd = cs.Crowd(LIB, 1, slots=SLOTS, window=WINDOW)
    state = crowd.init()
    state, fr = crowd.step(state, _one(crowd, start=[True, False, False, False], clip=[1] * 4, fade_in=[0.0] * 4))
    assert not bool(fr.overflow[0])
    state, fr = crowd.step(state, None, dt=1 / FPS)
    assert not bool(fr.overflow[0]) and int(fr.boundaries[0]) <= 1
    # The run's elements last 0.1-0.25 s: 2 s of character time is ~11 boundaries.
    state, fr = crowd.step(state, None, dt=1 / FPS, rate=120.0)
    assert bool(fr.overflow[0]) and int(fr.boundaries[0]) == 8
    assert int(cs.anomaly_flags(fr)[0]) & cs.Anomaly.OVERFLOW
    # The leftover is carried: the next frames at rate 1 keep crossing boundaries.
    state, fr = crowd.step(state, None, dt=1 / FPS)
    assert int(fr.boundaries[0]) >= 1
    # A huge dt overflows too.
    state, fr = crowd.step(state, None, dt=10.0)
    assert bool(fr.overflow[0]) and int(fr.boundaries[0]) == 8


def test_busy_slot_and_max_start_delay_drops_are_flagged():
    lib = LIB
    crowd = cs.Crowd(lib, 1, slots=SLOTS, window=WINDOW, max_start_delay=0)
    walk, sr = lib.index("walk"), lib.index("stand_r")
    state = crowd.init()
    state, fr = crowd.step(state, _one(crowd, start=[True, False, False, False], clip=[walk] * 4))
    assert np.asarray(fr.joined)[0, 0] and not np.asarray(fr.dropped).any()
    # A start into the busy slot 0 is dropped at once.
    for _ in range(20):
        state, fr = crowd.step(state, None)
    state, fr = crowd.step(state, _one(crowd, start=[True, False, False, False], clip=[sr] * 4))
    assert np.asarray(fr.dropped)[0, 0] and int(fr.clip[0, 0]) == walk
    # A right-foot stand can never join a walk whose window shows a left support: with
    # max_start_delay=0 it is dropped at its first try (at once: it is cyclic).
    state, fr = crowd.step(state, _one(crowd, start=[False, True, False, False], clip=[sr] * 4))
    assert np.asarray(fr.dropped)[0, 1] and not np.asarray(fr.joined)[0, 1]
    assert int(fr.status[0, 1]) == 0 and not bool(fr.pending[0])
    # With retries it stays pending (flagged) and is dropped after them.
    crowd.set_params(max_start_delay=2)
    state, fr = crowd.step(state, _one(crowd, start=[False, True, False, False], clip=[sr] * 4))
    assert bool(fr.pending[0]) and not np.asarray(fr.dropped)[0, 1]
    drops = []
    for _ in range(120):
        state, fr = crowd.step(state, None)
        drops.append(bool(np.asarray(fr.dropped)[0, 1]))
    assert sum(drops) == 1 and not bool(fr.pending[0])
    # A stop on a pending request cancels it (a dropped start); a stop on a free slot is
    # ignored (flagged).
    state, fr = crowd.step(state, _one(crowd, start=[False, True, False, False], clip=[sr] * 4))
    assert bool(fr.pending[0])
    state, fr = crowd.step(state, _one(crowd, stop=[False, True, True, False]))
    assert np.asarray(fr.dropped)[0, 1] and bool(fr.stop_ignored[0]) and not bool(fr.pending[0])
    assert int(cs.anomaly_flags(fr)[0]) == cs.Anomaly.DROPPED | cs.Anomaly.STOP_IGNORED
    assert int(fr.status[0, 1]) == cs.SlotStatus.FREE and int(fr.status[0, 0]) == cs.SlotStatus.ACTIVE
    # A reset drops a pending start too.
    state, fr = crowd.step(state, _one(crowd, start=[False, True, False, False], clip=[sr] * 4))
    state, fr = crowd.step(state, crowd.commands(reset=np.array([True])))
    assert np.asarray(fr.dropped)[0, 1] and (np.asarray(fr.clip) == -1).all()


def test_rule_3_release_is_flagged():
    """A one-element right-foot stand under a long non-cyclic clip that reaches a left
    support beyond the window: rule 2 cannot hold the stand (its held phase is the foot
    itself), so rule 3 releases it; the frame reports the release and the support shows
    the left foot (the released stand counts as DS)."""
    crowd = cs.Crowd(LIB, 1, slots=SLOTS, window=WINDOW)
    late, stand = LIB.index("late_l"), LIB.index("stand_r")
    state = crowd.init()
    state, fr = crowd.step(state, _one(crowd, start=[True, True, False, False], clip=[late, stand, 0, 0],
                                       priority=[2.0, 1.0, 0, 0], fade_in=[0.0] * 4, fade_out=[0.05, 0.2, 0, 0]))
    assert np.asarray(fr.joined)[0, :2].all()
    released, supports = [], []
    for _ in range(60):
        state, fr = crowd.step(state, None)
        released.append(bool(fr.released[0]))
        supports.append(int(fr.support[0]))
        assert int(fr.support[0]) != ERR
    assert any(released)
    k = released.index(True)
    # Once the late left support is shown, the released stand adds no constraint.
    assert LS in supports[k:]
    assert not any(released[:2])


def test_codes_name_every_bit_once():
    """The public codes: the engine's slot statuses, footstep bits and anomaly bits."""
    assert [int(x) for x in cs.SlotStatus] == [0, 1, 2, 3, 4]
    assert [int(x) for x in cs.Footstep] == [1, 2, 4, 8]
    bits = [int(x) for x in cs.Anomaly]
    assert len(set(bits)) == len(bits) and all(b & (b - 1) == 0 for b in bits)
    # The footstep bits from a support sequence: DS -> RS lifts the left foot, RS -> FL
    # lifts the right one, FL -> LS lands the left one, LS -> DS lands the right one.
    crowd = cs.Crowd(LIB, 1, slots=SLOTS, window=WINDOW)
    state = crowd.init()
    walk = LIB.index("walk")
    state, fr = crowd.step(state, _one(crowd, start=[True, False, False, False], clip=[walk] * 4, fade_in=[0.0] * 4))
    prev, seen = int(fr.support[0]), set()
    for _ in range(120):
        state, fr = crowd.step(state, None)
        now, bits = int(fr.support[0]), cs.Footstep(int(fr.footsteps[0]))
        on = lambda s: ((s in (DS, LS)), (s in (DS, RS)))  # noqa: E731
        (pl, pr), (nl, nr) = on(prev), on(now)
        want = ((cs.Footstep.LEFT_LANDED if nl and not pl else 0) | (cs.Footstep.LEFT_LIFTED if pl and not nl else 0)
                | (cs.Footstep.RIGHT_LANDED if nr and not pr else 0) | (cs.Footstep.RIGHT_LIFTED if pr and not nr else 0))
        assert bits == want, (prev, now, bits)
        seen |= {b for b in cs.Footstep if b & bits}
        prev = now
    assert seen == set(cs.Footstep)
