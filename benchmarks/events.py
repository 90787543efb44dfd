"""Sparse commands and donated outputs: what a frame costs the user, dense against sparse.

What it measures, at N characters (default 100 000), A = 4 slots, 60 Hz, on the natural
traffic of ``benchmarks/crowd_budget.py`` (every character starts or stops an action every
1–3 s: about 0.8 % of the characters have a command in a frame):

* ``dense``: each frame's requests built into ``bool[N, A]``/``float[N, A]`` arrays and
  ``Crowd.commands`` (host validation + transfer of the dense batch), then ``Crowd.step``.
* ``events``: the same requests given to ``Crowd.events`` as ``(char, slot)`` pairs with
  one value per pair (host validation + transfer of the padded event list), then
  ``Crowd.step`` (which scatters the list into the dense batch inside jit).
* ``events_mask``: ``Crowd.events`` given the same dense masks and arrays as ``dense``
  (what a caller that already holds dense arrays pays).
* each again with ``out=`` the previous frame (its output buffers donated and reused).
* ``--alloc-n``: writing a frame's outputs alone (a jitted ``x + 1`` over every leaf),
  into fresh buffers against donated ones, at N = 100 000 and 1 000 000.

All methods run side by side in one process, frame by frame in turn (each on its own
state, the same requests), so load changes hit them alike. Per frame: wall time of build
+ step with ``block_until_ready`` (the user's cost), and of the build alone; medians over
the timed frames, after warm-up frames that compile every capacity seen. Also the bytes
sent per frame. Frames of every method are checked equal at the end.

Usage::

    python benchmarks/events.py                 # N = 100 000, 120 timed frames
    python benchmarks/events.py -N 1000000 --frames 60
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import jax  # noqa: E402
import numpy as np  # noqa: E402
from crowd_budget import DT, RESET, START, STOP, dense_commands, frame_events, make_traffic  # noqa: E402

import crowdsync as cs  # noqa: E402
from crowdsync._xla import machine_line  # noqa: E402


def event_kwargs(ev: dict) -> dict:
    """One frame's requests as ``Crowd.events`` arguments: pairs and one value per pair."""
    kind = ev["kind"]
    s, p = kind == START, kind == STOP
    pairs = lambda m: np.stack([ev["char"][m], ev["slot"][m]], axis=1)  # noqa: E731
    sf = ev["stop_fade"][p]
    return dict(start=pairs(s), clip=ev["clip"][s], priority=ev["prio"][s], fade_in=ev["fade_in"][s],
                fade_out=ev["fade_out"][s], entry=ev["best"][s], stop=pairs(p),
                stop_fade=np.where(sf >= 0, sf, np.nan), reset=ev["char"][kind == RESET])


class MaskCapture:
    """Stands in for a crowd in ``dense_commands`` to capture its ``commands`` keywords."""

    def __init__(self, crowd):
        self.num_characters, self.config = crowd.num_characters, crowd.config

    def commands(self, **kw):
        return kw


def builders(crowd):
    return {
        "dense": lambda ev: dense_commands(crowd, ev),
        "events": lambda ev: crowd.events(**event_kwargs(ev)),
        "events_mask": lambda ev: crowd.events(**dense_commands(MaskCapture(crowd), ev)),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-N", "--n", type=int, default=100_000, help="characters")
    ap.add_argument("-A", "--slots", type=int, default=4)
    ap.add_argument("--frames", type=int, default=120, help="timed frames")
    ap.add_argument("--warmup", type=int, default=150, help="untimed frames first (the start burst, compiles)")
    ap.add_argument("--methods", default="dense,events,events_mask")
    ap.add_argument("--alloc-n", type=int, nargs="*", default=[100_000, 1_000_000],
                    help="also time writing a frame's outputs alone, fresh vs donated, at these N")
    ap.add_argument("--alloc-repeats", type=int, default=30)
    ap.add_argument("--quick", action="store_true", help="N = 1000, 10 frames after 20, outputs timed at N = 1000 only")
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.frames, args.warmup, args.alloc_n, args.alloc_repeats = 1000, 10, 20, [1000], 3
    n, a = args.n, args.slots
    lib = cs.builtin_library()
    total = args.warmup + args.frames
    traffic = make_traffic(lib, n, a, total, seed=0)
    crowd = cs.Crowd(lib, n, slots=a)
    build = builders(crowd)
    methods = [(m, out) for m in args.methods.split(",") for out in (False, True)]
    state = {k: crowd.init() for k in methods}
    prev = {k: None for k in methods}
    wall = {k: [] for k in methods}
    host = {k: [] for k in methods}
    sent = {m: [] for m, _ in methods}
    counts = []
    for f in range(total):
        ev = frame_events(traffic, f)
        timed = f >= args.warmup
        if timed:
            counts.append(len(ev["char"]))
        for k in methods:
            m, use_out = k
            t0 = time.perf_counter()
            cmds = build[m](ev)
            jax.block_until_ready(cmds)
            t1 = time.perf_counter()
            if use_out and prev[k] is not None:
                state[k], fr = crowd.step(state[k], cmds, dt=DT, out=prev[k])
            else:
                state[k], fr = crowd.step(state[k], cmds, dt=DT)
            jax.block_until_ready((state[k], fr))
            t2 = time.perf_counter()
            prev[k] = fr
            if timed:
                wall[k].append(t2 - t0)
                host[k].append(t1 - t0)
                if not use_out:
                    sent[m].append(sum(x.nbytes for x in jax.tree_util.tree_leaves(cmds)))
    ref = prev[methods[0]]
    for k in methods[1:]:
        for x, y in zip(jax.tree_util.tree_leaves(ref), jax.tree_util.tree_leaves(prev[k])):
            assert np.array_equal(np.asarray(x), np.asarray(y)), f"{k}: frames differ from {methods[0]}"
    base = np.median(wall[methods[0]]) * 1e3
    print(f"# {machine_line()}, load average {os.getloadavg()[0]:.2f} {os.getloadavg()[1]:.2f} "
          f"{os.getloadavg()[2]:.2f}")
    print(f"# N = {n}, A = {a}, {args.frames} timed frames after {args.warmup}; requests per frame: "
          f"median {int(np.median(counts))} ({np.median(counts) / n:.2%} of N), max {max(counts)}")
    print(f"{'method':12s} {'out=':>5s} {'build+step ms':>14s} {'build ms':>9s} {'step ms':>8s} "
          f"{'sent KB':>8s} {'vs dense':>8s}")
    for k in methods:
        m, use_out = k
        w, h = np.array(wall[k]) * 1e3, np.array(host[k]) * 1e3
        print(f"{m:12s} {'yes' if use_out else 'no':>5s} {np.median(w):14.2f} {np.median(h):9.2f} "
              f"{np.median(w - h):8.2f} {np.median(sent[m]) / 1e3:8.1f} {np.median(w) / base:7.2f}x")
    print("all methods' last frames are identical")
    for n_alloc in args.alloc_n:
        alloc_cost(ref, n_alloc, args.alloc_repeats)


def alloc_cost(frame, n: int, repeats: int):
    """What writing a frame's outputs costs, fresh against donated, apart from the step:
    a jitted ``x + 1`` over every leaf of a frame of ``n`` characters."""
    import jax.numpy as jnp  # noqa: PLC0415

    big = jax.tree_util.tree_map(lambda x: jnp.zeros((n,) + x.shape[1:], x.dtype), frame)
    bump = lambda t: jax.tree_util.tree_map(lambda x: ~x if x.dtype == bool else x + jnp.ones((), x.dtype), t)  # noqa: E731
    fresh, donated = jax.jit(bump), jax.jit(bump, donate_argnums=0)
    a = fresh(big)
    b = donated(jax.tree_util.tree_map(jnp.copy, big))
    jax.block_until_ready((a, b))
    ptrs = sorted(x.unsafe_buffer_pointer() for x in jax.tree_util.tree_leaves(b))
    tf, td = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        c = jax.block_until_ready(fresh(a))
        t1 = time.perf_counter()
        b = jax.block_until_ready(donated(b))
        t2 = time.perf_counter()
        del c
        tf.append(t1 - t0)
        td.append(t2 - t1)
    same = sorted(x.unsafe_buffer_pointer() for x in jax.tree_util.tree_leaves(b)) == ptrs
    mb = sum(x.nbytes for x in jax.tree_util.tree_leaves(big)) / 1e6
    print(f"# frame outputs alone, N = {n} ({mb:.0f} MB), load average {os.getloadavg()[0]:.2f}: "
          f"fresh {np.median(tf) * 1e3:.2f} ms, donated {np.median(td) * 1e3:.2f} ms "
          f"({np.median(tf) / np.median(td):.1f}x); donated buffers reused: {same}")


if __name__ == "__main__":
    main()
