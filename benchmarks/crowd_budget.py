"""Frame budget of the crowd engine as ratios to the lean anchors, on the same command traffic.

What it measures, round-robin in one process (each frame, every method in turn, the order
rotated frame by frame, so a shared machine's load falls on all of them alike):

* ``fast``: ``cs.Crowd.step`` on the compiled CPU frame (one custom call per frame);
* ``jax``: ``cs.Crowd.step`` on the XLA engine (``backend="xla"``);
* ``clock``: the clock anchor (``benchmarks/anchors.py``: an event-driven numba loop, one
  thread) on the same traffic, which ``--check`` holds to ``tests/reference.py``;

for N = 1 000, 10 000 and 100 000 characters (``-N 1000000`` adds a million), A = 4 action
slots, window 5, 60 Hz, the built-in library. Per method and N: median wall time and median
process CPU time (every thread) per frame, p95 wall time, the share of characters crossing
a step boundary, and the ratios to the clock anchor (CPU to CPU, wall to wall). Compile time
is the first call's minus a steady frame (numba: the anchors' compile or cache load).

Then the posed crowd (``--pose-n``, default 1 000 and 10 000): ``Crowd.step`` (compiled CPU
frame) + ``crowdsync.pose.pose_frame`` (the compiled CPU pose stage, ``backend="auto"``) +
``crowdsync.pose.apply_support_constraints`` (the compiled CPU constraint stage,
``backend="auto"``; 18-joint built-in rig), timed as one frame and part by part (``step``,
``pose``, ``constraints``), against the pose anchor (sample each slot's two frames, blend,
root, FK, numba, one thread) alone and with the clock anchor before it; ``posed (one call)``:
the same frame as ``crowdsync.pose.PosedCrowd.step`` (the three stages in one jitted call: the
crowd frame's custom call, then the pose and the constraints in one; on a crowd of its own
with the same traffic; ``--no-posed-call`` leaves it out); beside them
``pose (JAX)``: ``pose_frame(backend="xla")``, the JAX stages, on the same crowd frames
(``--no-pose-xla`` leaves it out), and ``constraints (JAX)``:
``apply_support_constraints(backend="xla")``, the JAX step, on the same posed frames with
a state of its own (``--no-constraints-xla`` leaves it out).

Traffic: every character starts or stops an action every 1–3 s (uniform), on a random
slot (a start if the host believes the slot free, else a stop), a random clip (walk,
run, hop_left, hop_right, idle cycles; jump and punch once), priority 0–2, fades
0.1–0.4 s, ``entry="best"`` for 30 % of the cyclic starts; and, to reach a steady state
quickly, each character starts A/2 actions during its first second. Events are generated
on the host, vectorized, before anything is timed; each frame's batch is built (and for
JAX validated by ``Crowd.commands`` and copied to the device) before its timer starts.

Usage::

    python benchmarks/crowd_budget.py                 # N = 1k, 10k, 100k and the posed crowd at 1k, 10k
    python benchmarks/crowd_budget.py --quick         # N = 1 000, 10 frames, the posed crowd at 1 000
    python benchmarks/crowd_budget.py --check         # the anchors against the reference
    python benchmarks/crowd_budget.py -N 1000000 --methods fast,clock --frames 20
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import pathlib
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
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
# Each runner: ``prepare(f)`` builds frame f's input (untimed), ``frame(f)`` runs it (timed),
# ``boundaries()`` of the last frame (int[N]), ``state_bytes()``.

class JaxRunner:
    def __init__(self, name, lib, n, slots, traffic, window=5, **crowd_kw):
        self.name = name
        self.crowd = cs.Crowd(lib, n, slots=slots, window=window, **crowd_kw)
        self.traffic = traffic
        self.state = self.crowd.init()
        self.none = self.crowd.no_commands()
        self.cmds = None
        self.fr = None

    def prepare(self, f):
        ev = frame_events(self.traffic, f)
        self.cmds = self.none if not len(ev["char"]) else dense_commands(self.crowd, ev)
        jax.block_until_ready(self.cmds)

    def frame(self, f):
        self.state, self.fr = self.crowd.step(self.state, self.cmds, dt=DT)
        jax.block_until_ready((self.state, self.fr))

    def state_bytes(self):
        return sum(x.nbytes for x in jax.tree_util.tree_leaves(self.state))

    def boundaries(self):
        return np.asarray(self.fr.boundaries)


class ClockRunner:
    name = "clock"

    def __init__(self, lib, n, slots, traffic, window=5):
        from anchors import ClockAnchor, compile_clock
        self.compile_s = compile_clock()
        self.impl = ClockAnchor(list(lib.clips), n, slots=slots, window=window)
        self.traffic = traffic
        self.ev = None
        self.out = None

    def prepare(self, f):
        self.ev = frame_events(self.traffic, f)

    def frame(self, f):
        self.out = self.impl.step(self.ev, f / FPS, DT)

    def state_bytes(self):
        return self.impl.state_bytes()

    def boundaries(self):
        return self.out["boundaries"]


def make_runner(method, lib, n, slots, traffic, window=5):
    if method == "jax":
        return JaxRunner(method, lib, n, slots, traffic, window, backend="xla")
    if method == "fast":
        return JaxRunner(method, lib, n, slots, traffic, window, backend="cpu")
    if method == "clock":
        return ClockRunner(lib, n, slots, traffic, window)
    raise ValueError(f"method: unknown {method!r} (fast, jax, clock)")


def _clock():
    return time.perf_counter(), time.process_time()


def measure(methods, lib, n, slots, *, frames, warmup, seed=0, window=5) -> list:
    """``methods`` at ``n`` characters, round-robin frame by frame on the same traffic."""
    total = warmup + frames
    traffic = make_traffic(lib, n, slots, total, seed=seed)
    runs = []
    for m in methods:
        r = make_runner(m, lib, n, slots, traffic, window)
        r.prepare(0)
        t = time.perf_counter()
        r.frame(0)  # the first call (XLA compiles, the C++ frame may build)
        r.first = time.perf_counter() - t
        runs.append(r)
    wall = {r.name: [] for r in runs}
    cpu = {r.name: [] for r in runs}
    crossing = {r.name: [] for r in runs}
    for f in range(1, total):
        k = f % len(runs)
        for r in runs[k:] + runs[:k]:
            r.prepare(f)
            w0, c0 = _clock()
            r.frame(f)
            w1, c1 = _clock()
            if f >= warmup:
                wall[r.name].append(w1 - w0)
                cpu[r.name].append(c1 - c0)
                crossing[r.name].append(float((r.boundaries() > 0).mean()))
    rows = []
    for r in runs:
        w = np.array(wall[r.name])
        med = float(np.median(w))
        compile_s = getattr(r, "compile_s", None)
        rows.append(dict(kind="budget", method=r.name, N=n, A=slots, window=window, frames=len(w), warmup=warmup,
                         median_ms=med * 1e3, p95_ms=float(np.percentile(w, 95)) * 1e3,
                         cpu_ms=float(np.median(cpu[r.name])) * 1e3,
                         compile_s=float(compile_s if compile_s is not None else max(r.first - med, 0.0)),
                         bytes_per_char=r.state_bytes() / n, budget_share=med * 1e3 / BUDGET_MS,
                         crossing_mean=float(np.mean(crossing[r.name])), load=os.getloadavg()[0]))
    base = next((x for x in rows if x["method"] == "clock"), None)
    for x in rows:
        x["cpu_ratio"] = None if base is None else x["cpu_ms"] / base["cpu_ms"]
        x["wall_ratio"] = None if base is None else x["median_ms"] / base["median_ms"]
    return rows


# --- the posed crowd ------------------------------------------------------------------------

def measure_posed(lib, n, slots, *, frames, warmup, seed=0, anchors=True, pose_xla=True,
                  constraints_xla=True, posed_call=True) -> list:
    """``Crowd.step`` + ``pose_frame`` + ``apply_support_constraints`` against the pose anchor
    (with ``posed_call``, ``PosedCrowd.step``, the same frame in one call, on the same traffic;
    with ``pose_xla``, the JAX pose stage on the same frames; with ``constraints_xla``, the JAX
    constraint step on the same posed frames)."""
    rig = cs.pose.make_rig_library(lib)
    legs = cs.pose.make_leg_joints(rig.feet, rig.parents, rig.root)
    total = warmup + frames
    traffic = make_traffic(lib, n, slots, total, seed=seed)
    eng = JaxRunner("posed", lib, n, slots, traffic, backend="cpu")
    pst = cs.pose.init_pose_state(slots, n)
    cst = None
    scale = jnp.float32(rig.leg_length)
    if anchors:
        from anchors import ClockAnchor, PoseAnchor, compile_clock, compile_pose
        compile_clock()
        compile_pose()
        clock = ClockAnchor(list(lib.clips), n, slots=slots)
        pose = PoseAnchor(rig, n, slots)
        ntime = np.zeros(n, np.float32)
        period = lib.clips[lib.neutral].total if lib.neutral >= 0 else 1.0
        ones = np.ones(n, np.float32)
    names = ("posed", "  step", "  pose", "  constraints", "posed (one call)", "pose (JAX)", "constraints (JAX)",
             "clock anchor", "pose anchor")
    if posed_call:
        one = JaxRunner("posed (one call)", lib, n, slots, traffic, backend="cpu")
        fused = cs.pose.PosedCrowd(one.crowd, rig, legs=legs)
        fst = fused.init()

    def fused_frame(f):
        nonlocal fst
        fst, out = fused.step(fst, one.cmds, dt=DT)
        jax.block_until_ready((fst, out))
    times = {k: ([], []) for k in names}
    parts = {}
    xst = cs.pose.init_pose_state(slots, n)
    xcst = None
    posed = {}

    def engine_frame(f):
        nonlocal pst, cst
        c0 = _clock()
        eng.frame(f)
        fr = eng.fr
        c1 = _clock()
        pst, p = cs.pose.pose_frame(rig, pst, fr, DT)
        jax.block_until_ready((pst, p))
        c2 = _clock()
        if cst is None:
            cst = cs.pose.init_constraints(p.positions, legs)
        cst, pos, _ = cs.pose.apply_support_constraints(cst, p.positions, fr.support, legs, dt=DT, scale=scale)
        jax.block_until_ready((pst, cst, pos))
        c3 = _clock()
        posed.update(positions=p.positions, support=fr.support)
        for name, a, b in (("  step", c0, c1), ("  pose", c1, c2), ("  constraints", c2, c3)):
            parts[name] = (b[0] - a[0], b[1] - a[1])

    def xla_pose_frame():
        nonlocal xst
        xst, p = cs.pose.pose_frame(rig, xst, eng.fr, DT, backend="xla")
        jax.block_until_ready((xst, p))

    def xla_constraints_frame():
        nonlocal xcst
        if xcst is None:
            xcst = cs.pose.init_constraints(posed["positions"], legs)
        xcst, pos, _ = cs.pose.apply_support_constraints(xcst, posed["positions"], posed["support"], legs, dt=DT,
                                                         scale=scale, backend="xla")
        jax.block_until_ready((xcst, pos))

    first = None
    for f in range(total):
        eng.prepare(f)
        ev = frame_events(traffic, f)
        jobs = [("posed", functools.partial(engine_frame, f))]
        if posed_call:
            one.prepare(f)
            jobs.append(("posed (one call)", functools.partial(fused_frame, f)))
        if anchors:
            ntime[:] = ((f + 1) / FPS) % period
            box = {}

            def run_clock(ev=ev, f=f, box=box):
                box["o"] = clock.step(ev, f / FPS, DT)

            def run_pose(box=box):
                o = box["o"]
                pose.step_raw(o["clip"], o["tau"].astype(np.float32), o["weight"].astype(np.float32),
                              o["neutral"].astype(np.float32), ntime, ones, DT)
            jobs += [("clock anchor", run_clock), ("pose anchor", run_pose)]
        if f % 2:
            jobs = jobs[1:] + jobs[:1]  # the anchors first every other frame
        if pose_xla:  # right after the engine's step, whose crowd frame it poses
            jobs.insert([nm for nm, _ in jobs].index("posed") + 1, ("pose (JAX)", xla_pose_frame))
        if constraints_xla:  # after the engine's frame, whose posed crowd it constrains
            jobs.insert([nm for nm, _ in jobs].index("posed") + 1, ("constraints (JAX)", xla_constraints_frame))
        for name, job in jobs:
            w0, c0 = _clock()
            job()
            w1, c1 = _clock()
            if f == 0 and name == "posed":
                first = w1 - w0
            if f >= warmup:
                times[name][0].append(w1 - w0)
                times[name][1].append(c1 - c0)
                if name == "posed":
                    for part, (w, c) in parts.items():
                        times[part][0].append(w)
                        times[part][1].append(c)
    rows = []
    for name, (w, c) in times.items():
        if w:
            rows.append(dict(kind="posed", method=name, N=n, A=slots, frames=len(w), median_ms=float(np.median(w)) * 1e3,
                             p95_ms=float(np.percentile(w, 95)) * 1e3, cpu_ms=float(np.median(c)) * 1e3,
                             load=os.getloadavg()[0], first_call_s=first if name == "posed" else None))
    return rows


# --- reporting ----------------------------------------------------------------------------------------

def machine() -> str:
    """The machine (crowdsync's one description of it), numpy, and the load when printed."""
    return f"{machine_line()}, numpy {np.__version__}, load average {os.getloadavg()[0]:.2f}"


def _ratio(x):
    return "-" if x is None else f"{x:.2f}x"


def print_table(rows):
    head = (f"{'method':7s} {'N':>8s} {'wall ms':>9s} {'p95 ms':>8s} {'CPU ms':>8s} {'CPU/clock':>9s} "
            f"{'wall/clock':>10s} {'ns/char CPU':>11s} {'compile s':>9s} {'B/char':>6s} {'crossing':>8s} {'load':>5s}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['method']:7s} {r['N']:>8d} {r['median_ms']:>9.3f} {r['p95_ms']:>8.3f} {r['cpu_ms']:>8.3f} "
              f"{_ratio(r['cpu_ratio']):>9s} {_ratio(r['wall_ratio']):>10s} {r['cpu_ms'] * 1e6 / r['N']:>11.0f} "
              f"{r['compile_s']:>9.2f} {r['bytes_per_char']:>6.0f} {r['crossing_mean']:>8.1%} {r['load']:>5.2f}")


def print_posed(rows):
    by = {r["method"]: r for r in rows}
    pa, ca = by.get("pose anchor"), by.get("clock anchor")
    print(f"{'posed crowd':17s} {'N':>7s} {'wall ms':>9s} {'p95 ms':>8s} {'CPU ms':>8s} {'CPU/pose anchor':>15s} "
          f"{'CPU/both anchors':>16s} {'wall/both':>9s} {'load':>5s}")
    for r in rows:
        both = None if pa is None or ca is None else pa["cpu_ms"] + ca["cpu_ms"]
        both_w = None if pa is None or ca is None else pa["median_ms"] + ca["median_ms"]
        print(f"{r['method']:17s} {r['N']:>7d} {r['median_ms']:>9.3f} {r['p95_ms']:>8.3f} {r['cpu_ms']:>8.3f} "
              f"{_ratio(None if pa is None else r['cpu_ms'] / pa['cpu_ms']):>15s} "
              f"{_ratio(None if both is None else r['cpu_ms'] / both):>16s} "
              f"{_ratio(None if both_w is None else r['median_ms'] / both_w):>9s} {r['load']:>5.2f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-N", "--n", default="1000,10000,100000", help="comma-separated crowd sizes")
    ap.add_argument("-A", "--slots", type=int, default=4, help="action slots")
    ap.add_argument("--methods", default="fast,jax,clock",
                    help="comma-separated: fast (Crowd.step on the compiled CPU frame), jax (Crowd.step on "
                         "the XLA engine), clock (the clock anchor, numba)")
    ap.add_argument("--frames", type=int, default=60, help="timed frames (each method, round-robin)")
    ap.add_argument("--warmup", type=int, default=60, help="untimed frames first (frame 0 compiles)")
    ap.add_argument("--pose-n", default="1000,10000", help="comma-separated crowd sizes of the posed crowd (0 skips it)")
    ap.add_argument("--no-pose-xla", action="store_true", help="leave the JAX pose stage out of the posed crowd")
    ap.add_argument("--no-constraints-xla", action="store_true",
                    help="leave the JAX constraint step out of the posed crowd")
    ap.add_argument("--no-posed-call", action="store_true",
                    help="leave PosedCrowd.step (the posed frame in one call) out of the posed crowd")
    ap.add_argument("--pose-frames", type=int, default=30, help="timed frames of the posed crowd")
    ap.add_argument("--quick", action="store_true",
                    help="a smoke run: N = 1 000, 10 frames, the posed crowd at 1 000 (the numba anchors "
                         "compile for about two minutes unless numba's cache has them: --check first)")
    ap.add_argument("--check", action="store_true", help="only hold the anchors to the reference")
    ap.add_argument("--out", default=str(HERE / "out" / "crowd_budget.json"))
    args = ap.parse_args(argv)
    if args.check:
        if not have("numba"):
            raise SystemExit(f"--check holds the numba anchors to the reference; numba is not installed: {BENCH_EXTRA}")
        from anchors import check_clock, check_pose
        ok = check_clock()
        ok &= check_pose()
        return 0 if ok else 1
    ns = [int(x) for x in args.n.split(",") if x]
    methods = [m for m in args.methods.split(",") if m]
    pose_ns = [int(x) for x in str(args.pose_n).split(",") if x and int(x) > 0]
    pose_frames, warmup, frames = args.pose_frames, args.warmup, args.frames
    if args.quick:
        ns, frames, warmup, pose_ns, pose_frames = [1000], 10, 10, [min(x, 1000) for x in pose_ns[:1]], 5
    anchors = have("numba")
    if not anchors and ("clock" in methods or pose_ns):
        print(f"numba is not installed, so the clock and pose anchors are skipped: {BENCH_EXTRA} installs it",
              file=sys.stderr)
        methods = [m for m in methods if m != "clock"]
    if "fast" in methods and not cs.fast_path_available():
        print(f"the compiled CPU frame is not available, so 'fast' is skipped: {cs.fast_path_reason()}",
              file=sys.stderr)
        methods = [m for m in methods if m != "fast"]
    if pose_ns and not cs.fast_path_available():
        pose_ns = []
    print(f"machine: {machine()}")
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}; A = {args.slots}, window 5, {FPS:.0f} Hz, built-in library")
    lib = cs.builtin_library()
    rows = []
    for n in ns:
        if not methods:
            break
        print(f"... N={n}: {', '.join(methods)} round-robin, {frames} frames after {warmup}", flush=True)
        rows.extend(measure(methods, lib, n, args.slots, frames=frames, warmup=warmup))
        print_table(rows[-len(methods):])
    posed = []
    for pose_n in pose_ns:
        print(f"... posed crowd N={pose_n}: {pose_frames} frames after {warmup}", flush=True)
        rows_n = measure_posed(lib, pose_n, args.slots, frames=pose_frames, warmup=warmup, anchors=anchors,
                               pose_xla=not args.no_pose_xla, constraints_xla=not args.no_constraints_xla,
                               posed_call=not args.no_posed_call)
        print_posed(rows_n)
        posed += rows_n
    print()
    print(f"machine: {machine()}")
    if rows:
        print_table(rows)
    for pose_n in pose_ns:
        print()
        print_posed([r for r in posed if r["N"] == pose_n])
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows + posed, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
