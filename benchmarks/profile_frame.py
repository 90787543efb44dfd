"""What one compiled crowd frame launches: the XLA engine against the compiled CPU frame.

For each backend, ``Crowd.step`` is lowered and compiled for ``N`` characters (A slots,
window 5, the built-in library) with JAX's persistent cache off, and the optimized HLO is
counted: fusions, custom calls, loops, gathers, scatters and sorts (static counts: a loop
body's kernels run once per trip), with the compile time. Then the frame runs on natural
traffic (``crowd_budget.py``'s) for the median ms per frame, both backends side by side.

    python benchmarks/profile_frame.py -N 100000 --frames 30
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time

os.environ.setdefault("CROWDSYNC_NO_CACHE", "1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import crowdsync as cs  # noqa: E402
from crowdsync import _crowd  # noqa: E402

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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-N", "--n", type=int, default=100000)
    ap.add_argument("-A", "--slots", type=int, default=4)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=60)
    ap.add_argument("--backends", default="xla,cpu")
    args = ap.parse_args(argv)
    print(f"machine: {machine()}; load {os.getloadavg()[0]:.1f}")
    rows = [profile(b, args.n, args.slots, args.frames, args.warmup) for b in args.backends.split(",")]
    keys = ["backend", "N", "A", "compile_s", "median_ms", "p95_ms", *KINDS]
    print(" | ".join(keys))
    for r in rows:
        print(" | ".join(f"{r[k]:.3g}" if isinstance(r[k], float) else str(r[k]) for k in keys))
    return 0


if __name__ == "__main__":
    sys.exit(main())
