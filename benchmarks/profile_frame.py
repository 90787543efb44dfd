"""What one compiled crowd frame launches: the XLA engine against the compiled CPU frame.

For each backend, ``Crowd.step`` is lowered and compiled for ``N`` characters (A slots,
window 5, the built-in library) with JAX's persistent cache off, and the optimized HLO is
counted: fusions, custom calls, loops, gathers, scatters and sorts (static counts: a loop
body's kernels run once per trip), with the compile time. Then the frame runs on natural
traffic (``crowd_budget.py``'s) for the median ms per frame, both backends side by side.

    python benchmarks/profile_frame.py -N 100000 --frames 30

``--copy-floor N``: the time to copy a crowd's whole state once at N characters (NumPy
into existing buffers, and XLA's copy into fresh ones), the floor a frame that reads and
writes every state byte cannot beat. ``--dispatch``: ``Crowd.step``'s cost at N = 10 on
each backend (no commands), what a call costs before any character is stepped.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import sys
import time

os.environ.setdefault("CROWDSYNC_NO_CACHE", "1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import crowdsync as cs  # noqa: E402
from crowdsync._engine import crowd as _crowd  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
from crowd_budget import DT, dense_commands, frame_events, machine, make_traffic  # noqa: E402

KINDS = {"fusions": r"\bfusion\(", "custom calls": r"custom-call\(", "loops": r"\bwhile\(",
         "gathers": r"\bgather\(", "scatters": r"\bscatter\(", "sorts": r"\bsort\("}


def counts(hlo: str) -> dict:
    return {k: len(re.findall(p, hlo)) for k, p in KINDS.items()}


def profile(backend: str, n: int, slots: int, frames: int, warmup: int) -> dict:
    lib = cs.builtin_library()
    crowd = cs.Crowd(lib, n, slots=slots, backend=backend)
    state = crowd.init()
    args = (lib.arrays, crowd._params(), crowd.clip_tau0, state, crowd.no_commands(), jnp.float32(DT),
            crowd._rate(None))
    kw = dict(record=False, buffer=crowd.buffer, chunk=crowd.chunk, fast=crowd._fast_for(state))
    t = time.perf_counter()
    compiled = _crowd._crowd_step.lower(*args, **kw).compile()
    compile_s = time.perf_counter() - t
    c = counts(compiled.as_text())
    traffic = make_traffic(lib, n, slots, warmup + frames)
    ms = []
    for f in range(warmup + frames):
        ev = frame_events(traffic, f)
        cmds = crowd.no_commands() if not len(ev["char"]) else dense_commands(crowd, ev)
        jax.block_until_ready(cmds)
        t = time.perf_counter()
        state, fr = crowd.step(state, cmds, dt=DT)
        jax.block_until_ready((state, fr))
        if f >= warmup:
            ms.append((time.perf_counter() - t) * 1e3)
    return dict(backend=backend, N=n, A=slots, compile_s=compile_s, median_ms=float(np.median(ms)),
                p95_ms=float(np.percentile(ms, 95)), **c)


def _median_ms(fn, repeats: int, warmup: int = 3) -> float:
    ts = []
    for k in range(warmup + repeats):
        t = time.perf_counter()
        fn()
        if k >= warmup:
            ts.append(time.perf_counter() - t)
    return float(np.median(ts)) * 1e3


def copy_floor(n: int, repeats: int = 10) -> dict:
    """Copying the state of ``n`` characters once: all of it (NumPy into existing buffers,
    and XLA into fresh ones), and the blocks the quiet step touches (all but ``cold``)."""
    crowd = cs.Crowd(cs.builtin_library(), n, backend="xla")
    state = crowd.init()
    leaves = jax.tree_util.tree_leaves(state)
    host = {f.name: np.asarray(getattr(state, f.name)) for f in dataclasses.fields(state)}
    outs = {k: np.empty_like(h) for k, h in host.items()}
    copy = jax.jit(lambda s: jax.tree_util.tree_map(lambda x: x.copy(), s))

    def numpy_copy(names):
        for k in names:
            np.copyto(outs[k], host[k])

    hot = [k for k in host if k != "cold"]
    return dict(N=n, state_mb=sum(x.nbytes for x in leaves) / 1e6,
                numpy_ms=_median_ms(lambda: numpy_copy(host), repeats),
                hot_mb=sum(host[k].nbytes for k in hot) / 1e6, hot_ms=_median_ms(lambda: numpy_copy(hot), repeats),
                xla_ms=_median_ms(lambda: jax.block_until_ready(copy(state)), repeats))


def dispatch(backend: str, repeats: int = 500) -> float:
    """``Crowd.step`` at N = 10 (no commands): ms per call."""
    crowd = cs.Crowd(cs.builtin_library(), 10, backend=backend)
    box = [crowd.init()]

    def step():
        box[0], fr = crowd.step(box[0], None, dt=DT)
        jax.block_until_ready((box[0], fr))

    return _median_ms(step, repeats, warmup=50)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-N", "--n", type=int, default=100000)
    ap.add_argument("-A", "--slots", type=int, default=4)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=60)
    ap.add_argument("--backends", default="xla,cpu")
    ap.add_argument("--copy-floor", type=int, default=0, metavar="N",
                    help="also time copying the whole state of N characters once")
    ap.add_argument("--dispatch", action="store_true", help="also time Crowd.step at N = 10 per backend")
    ap.add_argument("--skip-profile", action="store_true", help="only --copy-floor / --dispatch")
    ap.add_argument("--quick", action="store_true", help="N = 1000, 5 frames after 10")
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.frames, args.warmup = 1000, 5, 10
    print(f"machine: {machine()}; load {os.getloadavg()[0]:.1f}")
    if args.copy_floor:
        r = copy_floor(args.copy_floor)
        print(f"copy floor N={r['N']}: state {r['state_mb']:.0f} MB, NumPy into existing buffers "
              f"{r['numpy_ms']:.1f} ms, XLA into fresh ones {r['xla_ms']:.1f} ms; the blocks the quiet step "
              f"touches (all but cold) {r['hot_mb']:.0f} MB, NumPy {r['hot_ms']:.1f} ms (median)")
    if args.dispatch:
        for b in args.backends.split(","):
            if b == "cpu" and not cs.fast_path_available():
                continue
            print(f"dispatch ({b}): Crowd.step at N = 10, {dispatch(b):.3f} ms per call (median)")
    if args.skip_profile:
        return 0
    rows = [profile(b, args.n, args.slots, args.frames, args.warmup) for b in args.backends.split(",")]
    keys = ["backend", "N", "A", "compile_s", "median_ms", "p95_ms", *KINDS]
    print(" | ".join(keys))
    for r in rows:
        print(" | ".join(f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k]) for k in keys))
    return 0


if __name__ == "__main__":
    sys.exit(main())
