"""Frame budget of the crowd engine beside three baselines, on the same command traffic.

What it measures:

* ``jax``: ``cs.Crowd.step`` (one jitted call per frame for the whole crowd) for
  N = 1 000 .. 1 000 000 characters and A = 2, 4, 8 action slots, window 5, 60 Hz, on
  the built-in library. Compile time apart (the first call minus a steady frame), then
  per-frame wall time with ``block_until_ready``: median and p95 ms, characters·frames
  per second, bytes of state per character, share of a 16.7 ms frame.
* ``jax_full`` (optional): the same with ``Crowd(buffer=0)``, every character running the
  full frame step every frame (a plain ``vmap``; what the compaction of busy characters
  saves).
* ``python``: the plain-Python per-character reference (``tests/reference.py``,
  ``RefCharacter``), small N only.
* ``numpy``: the same algorithm vectorized over characters with NumPy
  (``benchmarks/numpy_baseline.py``).
* ``numba`` / ``numba_par``: an event-driven scalar implementation compiled with numba,
  one thread / every core (``benchmarks/numba_baseline.py``), what an engine would write
  by hand in C++: the full step only for the characters with an event this frame (a
  command or a step boundary), a cached evaluation of warp, activations and weights for
  the others.
* ``numba_full`` / ``numba_par_full``: the same without the cache (every character
  evaluates every output from its full state every frame; the previous baseline).

Traffic: every character starts or stops an action every 1–3 s (uniform), on a random
slot (a start if the host believes the slot free, else a stop), a random clip (walk,
run, hop_left, hop_right, idle cycles; jump and punch once), priority 0–2, fades
0.1–0.4 s, ``entry="best"`` for 30 % of the cyclic starts; and, to reach a steady state
quickly, each character starts A/2 actions during its first second. Events are generated
on the host, vectorized, before anything is timed; each frame's batch is built (and for
JAX validated by ``Crowd.commands`` and copied to the device) before its timer starts.

Boundary mix: characters walking in lock step, so that in a frame either no character,
about 1, 6 or 25 % of them (or the rest), or all of them cross a step boundary; ms per
frame in each case. An engine whose frame cost follows the number of characters crossing shows it here.

``--check`` compares the baselines' per-frame element tables, supports, flags (exactly)
and motion times and weights (to 1e-9) with the reference on a few characters.

Usage::

    python benchmarks/crowd_budget.py                 # full sweep (long: N = 10^6, A = 8)
    python benchmarks/crowd_budget.py --quick         # N = 1 000, A = 4, 10 frames: under a minute
    python benchmarks/crowd_budget.py --check         # baselines against the reference
    python benchmarks/crowd_budget.py -N 100000 -A 8 --methods jax,numba_par --frames 30
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))

import jax  # noqa: E402
import numpy as np  # noqa: E402
from _data import BENCH_EXTRA, have  # noqa: E402

import crowdsync as cs  # noqa: E402
from crowdsync._xla import machine_line  # noqa: E402

FPS = 60.0
DT = 1.0 / FPS
BUDGET_MS = 1000.0 / FPS
EVENT_KEYS = ("char", "kind", "slot", "clip", "prio", "fade_in", "fade_out", "stop_fade", "best")
RESET, STOP, START = 0, 1, 2


# --- traffic ---------------------------------------------------------------------------------

def make_traffic(lib: cs.ClipLibrary, n: int, slots: int, n_frames: int, *, seed: int = 0,
                 gap=(1.0, 3.0), burst: bool = True, p_reset: float = 0.0, clips=None) -> dict:
    """Random commands for ``n`` characters over ``n_frames`` frames (host, vectorized).

    Returns:
      A dict of event arrays sorted by (frame, char, kind, slot): ``frame`` int64, ``char``
      int32, ``kind`` int8 (0 reset, 1 stop, 2 start), ``slot`` int32, ``clip`` int32,
      ``prio``/``fade_in``/``fade_out``/``stop_fade`` float64 (``stop_fade < 0``: the
      action's own), ``best`` bool; and ``offsets`` int64[F + 1] (frame f's events are
      ``offsets[f]:offsets[f + 1]``).
    """
    rng = np.random.default_rng(seed)
    duration = n_frames / FPS
    names = clips or ("walk", "run", "hop_left", "hop_right", "idle", "jump", "punch")
    ids = np.array([lib.index(x) for x in names])
    cyclic = np.array([c.cyclic for c in lib.clips])
    cols = []  # one batch of events per "column" (the k-th event of every character)
    busy = np.zeros((n, slots), bool)  # what the host believes
    chars = np.arange(n)

    def starts(mask, slot, t):
        c = ids[rng.integers(len(ids), size=n)]
        best = cyclic[c] & (rng.uniform(size=n) < 0.3)
        return dict(t=t[mask], char=chars[mask], kind=np.full(mask.sum(), START, np.int8),
                    slot=slot[mask], clip=c[mask], prio=rng.integers(0, 3, n)[mask].astype(float),
                    fade_in=rng.uniform(0.1, 0.4, n)[mask], fade_out=rng.uniform(0.1, 0.4, n)[mask],
                    stop_fade=np.full(mask.sum(), -1.0), best=best[mask])

    if burst:  # A/2 starts per character during its first second, on distinct slots
        perm = np.argsort(rng.uniform(size=(n, slots)), axis=1)
        for j in range(max(1, slots // 2)):
            slot = perm[:, j]
            t = rng.uniform(0.0, min(1.0, duration), n)
            ok = np.ones(n, bool)
            col = starts(ok, slot, t)
            busy[chars, slot] = cyclic[col["clip"]]
            cols.append(col)
    t = rng.uniform(0.0, gap[1], n) + (1.0 if burst else 0.0)
    while True:
        live = t < duration
        if not live.any():
            break
        slot = rng.integers(slots, size=n)
        is_stop = busy[chars, slot]
        reset = live & (rng.uniform(size=n) < p_reset)
        st = live & ~is_stop & ~reset
        col = starts(st, slot, t)
        cols.append(col)
        sp = live & is_stop & ~reset
        cols.append(dict(t=t[sp], char=chars[sp], kind=np.full(sp.sum(), STOP, np.int8), slot=slot[sp],
                         clip=np.zeros(sp.sum(), np.int64), prio=np.zeros(sp.sum()),
                         fade_in=np.zeros(sp.sum()), fade_out=np.zeros(sp.sum()),
                         stop_fade=np.where(rng.uniform(size=n) < 0.5, -1.0, 0.3)[sp],
                         best=np.zeros(sp.sum(), bool)))
        cols.append(dict(t=t[reset], char=chars[reset], kind=np.full(reset.sum(), RESET, np.int8),
                         slot=np.zeros(reset.sum(), np.int64), clip=np.zeros(reset.sum(), np.int64),
                         prio=np.zeros(reset.sum()), fade_in=np.zeros(reset.sum()),
                         fade_out=np.zeros(reset.sum()), stop_fade=np.full(reset.sum(), -1.0),
                         best=np.zeros(reset.sum(), bool)))
        new_clip = col["clip"]
        busy[chars[st], slot[st]] = cyclic[new_clip]
        busy[chars[sp], slot[sp]] = False
        busy[reset] = False
        t = t + rng.uniform(gap[0], gap[1], n)
    ev = {k: np.concatenate([c[k] for c in cols]) for k in cols[0]}
    frame = np.ceil(ev["t"] * FPS - 1e-6).astype(np.int64)
    # One command of a kind per (frame, char, slot); a reset makes the rest of its frame moot.
    order = np.lexsort((ev["slot"], ev["kind"], ev["char"], frame))
    ev = {k: v[order] for k, v in ev.items()}
    frame = frame[order]
    key = np.stack([frame, ev["char"], ev["kind"], ev["slot"]], 1)
    keep = np.ones(len(frame), bool)
    keep[1:] = np.any(key[1:] != key[:-1], axis=1)
    out = dict(frame=frame[keep], char=ev["char"][keep].astype(np.int32), kind=ev["kind"][keep].astype(np.int8),
               slot=ev["slot"][keep].astype(np.int32), clip=ev["clip"][keep].astype(np.int32),
               prio=ev["prio"][keep].astype(np.float64), fade_in=ev["fade_in"][keep].astype(np.float64),
               fade_out=ev["fade_out"][keep].astype(np.float64),
               stop_fade=ev["stop_fade"][keep].astype(np.float64), best=ev["best"][keep].astype(np.bool_))
    out["offsets"] = np.searchsorted(out["frame"], np.arange(n_frames + 1)).astype(np.int64)
    return out


def frame_events(traffic: dict, f: int) -> dict:
    lo, hi = traffic["offsets"][f], traffic["offsets"][f + 1]
    return {k: traffic[k][lo:hi] for k in EVENT_KEYS}


def dense_commands(crowd: cs.Crowd, ev: dict):
    """One frame's events as ``Crowd.commands`` (host arrays, validated, copied to the device)."""
    n, a = crowd.num_characters, crowd.config.slots
    ch, sl, kind = ev["char"], ev["slot"], ev["kind"]
    s = kind == START
    p = kind == STOP
    start = np.zeros((n, a), bool)
    start[ch[s], sl[s]] = True
    clip = np.zeros((n, a), np.int32)
    clip[ch[s], sl[s]] = ev["clip"][s]
    prio = np.zeros((n, a))
    prio[ch[s], sl[s]] = ev["prio"][s]
    fi = np.zeros((n, a))
    fi[ch[s], sl[s]] = ev["fade_in"][s]
    fo = np.zeros((n, a))
    fo[ch[s], sl[s]] = ev["fade_out"][s]
    best = np.zeros((n, a), bool)
    best[ch[s], sl[s]] = ev["best"][s]
    stop = np.zeros((n, a), bool)
    stop[ch[p], sl[p]] = True
    sfade = np.full((n, a), np.nan)
    sfade[ch[p], sl[p]] = np.where(ev["stop_fade"][p] >= 0, ev["stop_fade"][p], np.nan)
    reset = np.zeros(n, bool)
    reset[ch[kind == RESET]] = True
    return crowd.commands(start=start, clip=clip, priority=prio, fade_in=fi, fade_out=fo, entry=best,
                          stop=stop, stop_fade=sfade, reset=reset)


def ref_commands(ev: dict, n: int) -> list:
    """One frame's events as per-character command dicts for ``RefCharacter.step``."""
    per = [[] for _ in range(n)]
    for q in range(len(ev["char"])):
        c, k, s = int(ev["char"][q]), int(ev["kind"][q]), int(ev["slot"][q])
        if k == RESET:
            per[c].append(dict(kind="reset"))
        elif k == STOP:
            sf = float(ev["stop_fade"][q])
            per[c].append(dict(kind="stop", slot=s, fade_out=None if sf < 0 else sf))
        else:
            per[c].append(dict(kind="start", slot=s, clip=int(ev["clip"][q]), priority=float(ev["prio"][q]),
                               fade_in=float(ev["fade_in"][q]), fade_out=float(ev["fade_out"][q]),
                               entry="best" if ev["best"][q] else "first"))
    return per


# --- the methods -------------------------------------------------------------------------------
# Each runner: ``setup()`` -> seconds of compile/first call; ``frame(f)`` runs frame f (its
# input prepared by ``prepare(f)`` outside the timer); ``state_bytes()``; ``boundaries()`` of
# the last frame (int[N]).

class JaxRunner:
    name = "jax"

    def __init__(self, lib, n, slots, traffic, window=5, **crowd_kw):
        self.crowd = cs.Crowd(lib, n, slots=slots, window=window, **crowd_kw)
        self.traffic = traffic
        self.state = self.crowd.init()
        self.none = self.crowd.no_commands()
        self.cmds = None
        self.fr = None

    def prepare(self, f):
        ev = frame_events(self.traffic, f) if self.traffic is not None else None
        self.cmds = self.none if ev is None or not len(ev["char"]) else dense_commands(self.crowd, ev)
        jax.block_until_ready(self.cmds)

    def frame(self, f):
        self.state, self.fr = self.crowd.step(self.state, self.cmds, dt=DT)
        jax.block_until_ready((self.state, self.fr))

    def state_bytes(self):
        return sum(x.nbytes for x in jax.tree_util.tree_leaves(self.state))

    def boundaries(self):
        return np.asarray(self.fr.boundaries)

    def cache_size(self):
        fn = getattr(getattr(cs, "_crowd", None), "_crowd_step", None)
        try:
            return fn._cache_size()
        except Exception:  # noqa: BLE001 - informational only
            return None


class HostRunner:
    """numpy / numba / python baselines share this driver."""

    def __init__(self, name, impl, traffic, n):
        self.name = name
        self.impl = impl
        self.traffic = traffic
        self.n = n
        self.rate = np.ones(n)
        self.ev = None
        self.out = None

    def prepare(self, f):
        self.ev = frame_events(self.traffic, f) if self.traffic is not None else None
        if self.ev is None:
            from numba_baseline import empty_events
            self.ev = empty_events()
        if self.name == "python":
            self.ev = ref_commands(self.ev, self.n)

    def frame(self, f):
        tk = f / FPS
        if self.name == "python":
            outs = [ch.step(c, DT, 1.0, time=tk) for ch, c in zip(self.impl, self.ev)]
            self.out = dict(boundaries=np.array([o["boundaries"] for o in outs]))
        else:
            out = self.impl.step(self.ev, tk, DT, self.rate)
            self.out = out if isinstance(out, dict) else out._asdict()

    def state_bytes(self):
        if self.name == "python":
            return None
        return self.impl.state_bytes()

    def boundaries(self):
        return np.asarray(self.out["boundaries"])


def make_runner(method, lib, n, slots, traffic, window=5):
    if method == "jax":  # the XLA engine
        return JaxRunner(lib, n, slots, traffic, window, backend="xla")
    if method == "fast":  # Crowd.step on the compiled CPU frame (one custom call per frame)
        r = JaxRunner(lib, n, slots, traffic, window, backend="cpu")
        r.name = method
        return r
    if method == "jax_full":  # every character runs the full frame step (a plain vmap)
        r = JaxRunner(lib, n, slots, traffic, window, buffer=0, backend="xla")
        r.name = method
        return r
    if method == "numpy":
        from numpy_baseline import NumpyCrowd
        return HostRunner("numpy", NumpyCrowd(list(lib.clips), n, slots=slots, window=window), traffic, n)
    if method in ("numba", "numba_par", "numba_full", "numba_par_full"):
        from numba_baseline import NumbaCrowd
        impl = NumbaCrowd(list(lib.clips), n, slots=slots, window=window, parallel=method.startswith("numba_par"),
                          lean=not method.endswith("_full"))
        r = HostRunner(method, impl, traffic, n)
        r.compile_s = impl.compile()
        return r
    if method == "python":
        from reference import RefCharacter
        chars = [RefCharacter(list(lib.clips), window=window, slots=slots) for _ in range(n)]
        return HostRunner("python", chars, traffic, n)
    raise ValueError(f"method: unknown {method!r}")


def measure(method, lib, n, slots, *, frames, warmup, repeats, seed=0, window=5) -> dict:
    total = warmup + frames * repeats
    traffic = make_traffic(lib, n, slots, total, seed=seed)
    r = make_runner(method, lib, n, slots, traffic, window)
    # Frame 0 (the first call: compiles for jax), then the warm-up frames.
    r.prepare(0)
    t = time.perf_counter()
    r.frame(0)
    first = time.perf_counter() - t
    for f in range(1, warmup):
        r.prepare(f)
        r.frame(f)
    cache0 = r.cache_size() if hasattr(r, "cache_size") else None
    times, crossing = [], []
    for f in range(warmup, total):
        r.prepare(f)
        t = time.perf_counter()
        r.frame(f)
        times.append(time.perf_counter() - t)
        crossing.append(float((r.boundaries() > 0).mean()))
    cache1 = r.cache_size() if hasattr(r, "cache_size") else None
    times = np.array(times)
    med = float(np.median(times))
    reps = times.reshape(repeats, frames).mean(1) if repeats > 1 else times[None].mean(1)
    sb = r.state_bytes()
    compile_s = getattr(r, "compile_s", None)
    if compile_s is None:
        compile_s = max(first - med, 0.0) if method.startswith(("jax", "fast")) else 0.0
    return dict(method=method, N=n, A=slots, window=window, frames=int(len(times)), warmup=warmup,
                median_ms=med * 1e3, p95_ms=float(np.percentile(times, 95)) * 1e3,
                mean_ms=float(times.mean()) * 1e3, best_repeat_ms=float(reps.min()) * 1e3,
                compile_s=float(compile_s), first_call_s=float(first),
                bytes_per_char=None if sb is None else sb / n,
                chars_frames_per_s=n / med, budget_share=med * 1e3 / BUDGET_MS,
                crossing_mean=float(np.mean(crossing)),
                recompiles_timed=None if cache0 is None or cache1 is None else int(cache1 - cache0))


# --- boundary mix -------------------------------------------------------------------------------

MIX_SETUPS = (("lockstep", 0, 0.0), ("split_1_99", 13, 0.01), ("split_6_94", 13, 0.06),
              ("split_25_75", 13, 0.25))
"""(name, frames the late share starts after the others, the late share)."""

def boundary_mix(method, lib, n, slots, frames=150, window=5) -> list:
    """Lock-step walkers: frames where none, ~1 / 6 / 25 % (and the rest) or all characters
    cross a boundary (a share of them starts 13 frames late)."""
    walk = lib.index("walk")
    rows = []
    for setup, offset, late in MIX_SETUPS:
        n_late = int(round(late * n)) if offset else 0
        ev_frames = {0: np.arange(n_late, n), offset: np.arange(n_late)} if offset else {0: np.arange(n)}
        parts = []
        for f in range(frames):
            chars = ev_frames.get(f)
            if chars is not None and len(chars):
                parts.append(dict(frame=np.full(len(chars), f), char=chars.astype(np.int32),
                                  kind=np.full(len(chars), START, np.int8), slot=np.zeros(len(chars), np.int32),
                                  clip=np.full(len(chars), walk, np.int32), prio=np.ones(len(chars)),
                                  fade_in=np.zeros(len(chars)), fade_out=np.full(len(chars), 0.2),
                                  stop_fade=np.full(len(chars), -1.0), best=np.zeros(len(chars), bool)))
        traffic = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        traffic["offsets"] = np.searchsorted(traffic["frame"], np.arange(frames + 1)).astype(np.int64)
        r = make_runner(method, lib, n, slots, traffic, window)
        bins = {}
        for f in range(frames):
            r.prepare(f)
            t = time.perf_counter()
            r.frame(f)
            dt = time.perf_counter() - t
            if f < 20:  # the starts and the first steps (and for jax the compile)
                continue
            frac = float((r.boundaries() > 0).mean())
            label = "none" if frac == 0 else ("all" if frac == 1 else f"{round(frac * 100):d}%")
            bins.setdefault(label, []).append(dt)
        for label, ts in sorted(bins.items()):
            rows.append(dict(method=method, kind="boundary_mix", setup=setup, N=n, A=slots, crossing=label,
                             frames=len(ts), median_ms=float(np.median(ts)) * 1e3,
                             p95_ms=float(np.percentile(ts, 95)) * 1e3))
    return rows


# --- equivalence check of the baselines ------------------------------------------------------------

def check(n=24, slots=4, n_frames=900, seed=3) -> bool:
    """The baselines against ``tests/reference.py`` frame by frame (a few characters)."""
    from numba_baseline import NumbaCrowd
    from numpy_baseline import FLAG_NAMES, NumpyCrowd
    from reference import RefCharacter

    stand_r = cs.make_clip("stand_r", ["RS"], [1.0], cyclic=True)
    late_l = cs.make_clip("late_l", ["DS", "FL", "DS", "FL", "DS", "FL", "DS", "LS"], [0.1] * 8, cyclic=False)
    lib = cs.ClipLibrary(list(cs.builtin_library().clips) + [stand_r, late_l], capacity=16, max_length=8,
                         neutral="idle")
    clips = list(lib.clips)
    names = ("walk", "run", "hop_left", "hop_right", "idle", "jump", "punch", "stand_r", "late_l")
    traffic = make_traffic(lib, n, slots, n_frames, seed=seed, gap=(0.2, 1.5), p_reset=0.03, clips=names)
    rng = np.random.default_rng(seed)
    rate = rng.uniform(0.5, 2.5, n)
    rate[0] = 150.0  # overflows (2.5 s of character time per frame)
    kw = dict(slots=slots, window=5, max_start_delay=4)
    refs = [RefCharacter(clips, **kw) for _ in range(n)]
    impls = dict(numpy=NumpyCrowd(clips, n, **kw), numba=NumbaCrowd(clips, n, **kw),
                 numba_par=NumbaCrowd(clips, n, parallel=True, **kw),
                 numba_full=NumbaCrowd(clips, n, lean=False, **kw),
                 numba_par_full=NumbaCrowd(clips, n, parallel=True, lean=False, **kw))
    tab = {k: v for k, v in zip(("n", "cyc"), (np.array([c.length for c in clips]), np.array([c.cyclic for c in clips])))}
    bad = {k: 0 for k in impls}
    worst = {k: 0.0 for k in impls}
    stats = dict(boundaries=0, released=0, dropped=0, overflow=0, joined_slots=0)
    first_bad = {}
    for f in range(n_frames):
        ev = frame_events(traffic, f)
        per = ref_commands(ev, n)
        tk = f / FPS
        ro = [refs[c].step(per[c], DT, float(rate[c]), time=tk) for c in range(n)]
        r_clip = np.array([o["clip"] for o in ro])
        r_phase = np.array([o["phase"] for o in ro])
        r_elem = np.array([o["element"] for o in ro])
        safe = np.clip(r_clip, 0, None)
        r_elem = np.where(r_elem < 0, -1, np.where(tab["cyc"][safe], r_elem % tab["n"][safe],
                                                   np.minimum(r_elem, tab["n"][safe])))
        r_tau = np.nan_to_num(np.array([o["tau"] for o in ro]))
        r_w = np.array([o["weight"] for o in ro])
        r_act = np.array([o["act"] for o in ro])
        r_neu = np.array([o["neutral"] for o in ro])
        r_sup = np.array([o["support"] for o in ro])
        r_b = np.array([o["boundaries"] for o in ro])
        r_fl = np.zeros(n, np.int64)
        for name, bit in FLAG_NAMES.items():
            r_fl |= np.array([bit if o[name] else 0 for o in ro])
        stats["boundaries"] += int(r_b.sum())
        stats["released"] += int(((r_fl & FLAG_NAMES["released"]) > 0).sum())
        stats["dropped"] += int(((r_fl & FLAG_NAMES["dropped"]) > 0).sum())
        stats["overflow"] += int(((r_fl & FLAG_NAMES["overflow"]) > 0).sum())
        stats["joined_slots"] += int((r_clip >= 0).sum())
        for name, impl in impls.items():
            o = impl.step(ev, tk, DT, rate)
            o = o if isinstance(o, dict) else o._asdict()
            ok = (np.array_equal(o["clip"], r_clip) and np.array_equal(o["phase"], r_phase)
                  and np.array_equal(o["elem"], r_elem)
                  and np.array_equal(o["support"], r_sup) and np.array_equal(o["boundaries"], r_b)
                  and np.array_equal(np.asarray(o["flags"], np.int64), r_fl))
            played = r_clip >= 0
            dt_ = np.abs(np.where(played, np.asarray(o["tau"]) - r_tau, 0.0))
            for c_id in np.unique(r_clip[played]):
                cl = clips[int(c_id)]
                if cl.cyclic:
                    m = r_clip == c_id
                    dt_[m] = np.abs((np.asarray(o["tau"])[m] - r_tau[m] + cl.total / 2) % cl.total - cl.total / 2)
            err = max(float(dt_.max()), float(np.abs(o["weight"] - r_w).max()),
                      float(np.abs(o["act"] - r_act).max()), float(np.abs(o["neutral"] - r_neu).max()))
            worst[name] = max(worst[name], err)
            if not ok or err > 1e-9:
                bad[name] += 1
                if name not in first_bad:
                    rows_bad = [c for c in range(n) if not (
                        np.array_equal(o["clip"][c], r_clip[c]) and np.array_equal(o["phase"][c], r_phase[c])
                        and np.array_equal(o["elem"][c], r_elem[c]) and o["support"][c] == r_sup[c]
                        and o["boundaries"][c] == r_b[c] and int(o["flags"][c]) == int(r_fl[c]))]
                    first_bad[name] = (f, rows_bad[:5], err)
    print(f"check: {n} characters x {n_frames} frames against tests/reference.py; reference saw {stats}")
    good = True
    for name in impls:
        status = "OK" if bad[name] == 0 else f"{bad[name]} frames differ, first {first_bad[name]}"
        print(f"  {name:10s} {status}; max float error {worst[name]:.2e}")
        good &= bad[name] == 0
    return good


# --- reporting ----------------------------------------------------------------------------------------

def machine() -> str:
    """The machine (crowdsync's one description of it), numpy, and the load when printed."""
    return f"{machine_line()}, numpy {np.__version__}, load average {os.getloadavg()[0]:.2f}"


def print_table(rows):
    head = f"{'method':10s} {'N':>9s} {'A':>2s} {'median ms':>10s} {'p95 ms':>9s} {'compile s':>9s} " \
           f"{'B/char':>7s} {'chars*frames/s':>15s} {'of 16.7ms':>9s} {'crossing':>8s} {'recomp':>6s}"
    print(head)
    print("-" * len(head))
    for r in rows:
        bpc = "-" if r["bytes_per_char"] is None else f"{r['bytes_per_char']:.0f}"
        print(f"{r['method']:10s} {r['N']:>9d} {r['A']:>2d} {r['median_ms']:>10.3f} {r['p95_ms']:>9.3f} "
              f"{r['compile_s']:>9.2f} {bpc:>7s} {r['chars_frames_per_s']:>15.3g} "
              f"{r['budget_share']:>8.1%} {r['crossing_mean']:>8.1%} "
              f"{'-' if r['recompiles_timed'] is None else r['recompiles_timed']:>6}")


def print_mix(rows):
    print(f"{'method':10s} {'setup':12s} {'N':>8s} {'A':>2s} {'crossing':>8s} {'frames':>6s} {'median ms':>10s} {'p95 ms':>8s}")
    for r in rows:
        print(f"{r['method']:10s} {r['setup']:12s} {r['N']:>8d} {r['A']:>2d} {r['crossing']:>8s} "
              f"{r['frames']:>6d} {r['median_ms']:>10.3f} {r['p95_ms']:>8.3f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-N", "--n", default="100,1000,10000,100000,1000000", help="comma-separated crowd sizes")
    ap.add_argument("-A", "--slots", default="2,4,8", help="comma-separated slot counts")
    ap.add_argument("--methods", default="fast,jax,numba,numba_par,numpy,python",
                    help="comma-separated: jax (Crowd.step on the XLA engine), fast (Crowd.step "
                         "on the compiled CPU frame), jax_full (XLA, buffer=0: the full step for every "
                         "character), numba, numba_par (lean: the full step only at events), "
                         "numba_full, numba_par_full (every character's outputs from its full "
                         "state), numpy, python")
    ap.add_argument("--frames", type=int, default=30, help="timed frames per repeat")
    ap.add_argument("--warmup", type=int, default=90, help="untimed frames first (frame 0 compiles)")
    ap.add_argument("--repeats", type=int, default=1, help="repeats of the timed frames")
    ap.add_argument("--python-max-n", type=int, default=1000, help="largest N for the Python reference")
    ap.add_argument("--numpy-max-n", type=int, default=100000, help="largest N for the NumPy baseline")
    ap.add_argument("--mix-n", default="10000,100000", help="crowd sizes of the boundary-mix measurement ('' skips)")
    ap.add_argument("--mix-methods", default="fast,jax,jax_full,numba,numba_par,numpy")
    ap.add_argument("--quick", action="store_true",
                    help="a smoke run of about a minute: N = 1000, A = 4, 10 frames, fast, jax and "
                         "numpy, no boundary mix (numba compiles for minutes the first time: add it "
                         "with --methods fast,jax,numba,numpy)")
    ap.add_argument("--check", action="store_true", help="only compare the baselines with the reference")
    ap.add_argument("--out", default=str(HERE / "out" / "crowd_budget.json"))
    args = ap.parse_args(argv)
    if args.check:
        if not have("numba"):
            raise SystemExit(f"--check compares the numba baselines too; numba is not installed: {BENCH_EXTRA}")
        return 0 if check() else 1
    ns = [int(x) for x in args.n.split(",") if x]
    slots = [int(x) for x in args.slots.split(",") if x]
    mix_n = [int(x) for x in args.mix_n.split(",") if x]
    methods = [m for m in args.methods.split(",") if m]
    mix_methods = [m for m in args.mix_methods.split(",") if m]
    if args.quick:
        ns, slots, mix_n = [1000], [4], []
        args.frames, args.warmup = 10, 20
        if args.methods == ap.get_default("methods"):
            methods = ["fast", "jax", "numpy"]
    if not have("numba") and any(m.startswith("numba") for m in methods + mix_methods):
        print(f"numba is not installed, so the numba baselines are skipped: {BENCH_EXTRA} installs it",
              file=sys.stderr)
        methods = [m for m in methods if not m.startswith("numba")]
        mix_methods = [m for m in mix_methods if not m.startswith("numba")]
    if "fast" in methods + mix_methods and not cs.fast_path_available():
        print(f"the compiled CPU frame is not available, so 'fast' is skipped: {cs.fast_path_reason()}",
              file=sys.stderr)
        methods = [m for m in methods if m != "fast"]
        mix_methods = [m for m in mix_methods if m != "fast"]
    print(f"machine: {machine()}")
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}; window 5, {FPS:.0f} Hz, built-in library")
    rows = []
    for a in slots:
        for n in ns:
            for m in methods:
                if m == "python" and n > args.python_max_n:
                    continue
                if m == "numpy" and n > args.numpy_max_n:
                    continue
                frames = args.frames
                warmup = args.warmup
                if m == "python":  # ~10-100 ms per character per second of game time
                    frames, warmup = min(frames, 10), min(warmup, 70)
                print(f"... {m} N={n} A={a}", flush=True)
                rows.append(measure(m, cs.builtin_library(), n, a, frames=frames, warmup=warmup,
                                    repeats=args.repeats))
                print_table(rows[-1:])
    mix = []
    for n in mix_n:
        for m in mix_methods:
            if m:
                print(f"... boundary mix {m} N={n}", flush=True)
                mix.extend(boundary_mix(m, cs.builtin_library(), n, 4))
    print()
    print(f"machine: {machine()}")
    print_table(rows)
    if mix:
        print()
        print_mix(mix)
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows + mix, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
