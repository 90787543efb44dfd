"""Frame cost of a living population: a crowd of capacity N with 25 %, 50 %, 100 % alive.

What it measures, per capacity N (default 10 000 and 100 000; A = 4, window 5, 60 Hz, the
built-in library, ``benchmarks/crowd_budget.py``'s command traffic):

* ``contiguous P %``: the first P % of the columns alive (``Crowd.init(alive=ids)``).
* ``fragmented P %``: P % alive at random columns (as after random despawns).
* ``churn 50 %``: about half alive, and every frame 0.5 % of the capacity despawned and
  as many spawned (``Crowd.commands(spawn=, despawn=)``): a population that changes every
  frame.
* ``only the live, P %``: a crowd of exactly P % N characters (no dead column: the cost
  to match).
* ``no population``: the full crowd stepped with a state without ``alive`` (the engine
  before the population; its overhead at 100 %). XLA engine only (``--backend xla``): the
  compiled CPU frame steps the stored state, which always has ``alive``; there the
  100 % row compares with ``contiguous 100 %``.

All of one capacity share one compiled step (the alive count is traced): the run checks
that the timed frames compiled nothing. Scenarios are timed in interleaved rounds (every
scenario runs ``--frames`` frames per round) so that load changes hit them all alike;
the table gives the median wall ms per frame over every round and its ratio to ``only the
live`` of the same share, then the same for the process's CPU time (every thread: the
compiled frame splits a large crowd over two).

Usage::

    python benchmarks/population.py                      # N = 10 000 and 100 000
    python benchmarks/population.py -N 10000 --rounds 2  # quicker
    python benchmarks/population.py --backend xla        # the XLA engine
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import jax  # noqa: E402
import numpy as np  # noqa: E402
from crowd_budget import DT, dense_commands, frame_events, make_traffic  # noqa: E402

import crowdsync as cs  # noqa: E402
from crowdsync._engine import crowd as _crowd  # noqa: E402
from crowdsync._engine import population as _population  # noqa: E402
from crowdsync._xla import machine_line  # noqa: E402


class Scenario:
    def __init__(self, name, lib, n, slots, traffic, alive=None, churn=0, share=None, legacy=False, seed=0,
                 backend="auto"):
        self.name, self.share = name, share
        self.crowd = cs.Crowd(lib, n, slots=slots, backend=backend)
        self.traffic = traffic
        self.state = self.crowd.init(alive=True if alive is None else alive)
        if legacy:  # every field its own array, no alive
            self.state = dataclasses.replace(self.state.unpack(), alive=None)
        self.churn = churn
        self.rng = np.random.default_rng(seed)
        self.alive = np.ones(n, bool) if alive is None else _population.alive_mask(alive, n)
        self.times = []
        self.cmds = None

    def prepare(self, f):
        ev = frame_events(self.traffic, f)
        kw = {}
        if self.churn:
            live, dead = np.flatnonzero(self.alive), np.flatnonzero(~self.alive)
            k = min(self.churn, len(live), len(dead))
            out = self.rng.choice(live, k, replace=False)
            inn = self.rng.choice(dead, k, replace=False)
            self.alive[out] = False
            self.alive[inn] = True
            kw = dict(spawn=inn, despawn=out)
        cmds = dense_commands(self.crowd, ev)
        if kw:
            cmds = dataclasses.replace(cmds, spawn=self.crowd.commands(**kw).spawn,
                                       despawn=self.crowd.commands(**kw).despawn)
        self.cmds = cmds
        jax.block_until_ready(self.cmds)

    def frame(self):
        """``(wall s, CPU s)`` of one frame (CPU: the process's, every thread)."""
        t, c = time.perf_counter(), time.process_time()
        self.state, fr = self.crowd.step(self.state, self.cmds, dt=DT)
        jax.block_until_ready((self.state, fr))
        return time.perf_counter() - t, time.process_time() - c


def scenarios(lib, n, slots, frames_total, seed=0, backend="auto"):
    rng = np.random.default_rng(seed)
    traffic = make_traffic(lib, n, slots, frames_total, seed=seed)
    kw = dict(backend=backend)
    out = []
    if not cs.Crowd(lib, 8, slots=slots, backend=backend).fast:
        out.append(Scenario("no population, 100 %", lib, n, slots, traffic, legacy=True, share=1.0, **kw))
    for p in (0.25, 0.5, 1.0):
        k = int(round(p * n))
        out.append(Scenario(f"contiguous {int(p * 100)} %", lib, n, slots, traffic, alive=np.arange(k), share=p,
                            **kw))
        if p < 1:
            out.append(Scenario(f"fragmented {int(p * 100)} %", lib, n, slots, traffic,
                                alive=np.sort(rng.choice(n, k, replace=False)), share=p, **kw))
    out.append(Scenario("churn 50 % (0.5 %/frame in and out)", lib, n, slots, traffic,
                        alive=np.sort(rng.choice(n, n // 2, replace=False)), churn=max(1, n // 200), share=0.5,
                        **kw))
    for p in (0.25, 0.5):
        k = int(round(p * n))
        sub = make_traffic(lib, k, slots, frames_total, seed=seed)
        out.append(Scenario(f"only the live, {int(p * 100)} % ({k})", lib, k, slots, sub, share=p, **kw))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-N", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("-A", type=int, default=4)
    ap.add_argument("--frames", type=int, default=20, help="timed frames per scenario and round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=30)
    ap.add_argument("--backend", default="auto", choices=("auto", "xla", "cpu"),
                    help="the crowd engine (Crowd(backend=)): auto runs the compiled CPU frame where it can")
    ap.add_argument("--quick", action="store_true", help="N = 1000, one round of 5 frames after 10")
    args = ap.parse_args(argv)
    if args.quick:
        args.N, args.frames, args.rounds, args.warmup = [1000], 5, 1, 10
    print(machine_line(), "| load", " ".join(f"{x:.2f}" for x in os.getloadavg()))
    for n in args.N:
        total = args.warmup + args.frames * args.rounds + 1
        sc = scenarios(cs.builtin_library(), n, args.A, total, backend=args.backend)
        t0 = time.perf_counter()
        f = 0
        for f in range(args.warmup):
            for s in sc:
                s.prepare(f)
                s.frame()
        cache0 = _crowd._crowd_step._cache_size()
        for r in range(args.rounds):
            for s in sc:
                for k in range(args.frames):
                    s.prepare(args.warmup + r * args.frames + k)
                    s.times.append(s.frame())
        compiled = _crowd._crowd_step._cache_size() - cache0
        wall = {s.name: np.array([t[0] for t in s.times]) for s in sc}
        cpu = {s.name: np.array([t[1] for t in s.times]) for s in sc}
        full = next(s for s in sc if s.name.startswith(("no population", "contiguous 100")))
        ideal = {s.share: s.name for s in sc if s.name.startswith("only")}
        ideal[1.0] = full.name
        engine = "the compiled CPU frame" if sc[-1].crowd.fast else "the XLA engine"
        print(f"\nN = {n}, A = {args.A}, window 5, {engine}: {args.rounds} rounds x {args.frames} frames "
              f"(setup and warm-up {time.perf_counter() - t0:.0f} s); step executables compiled "
              f"while timed: {compiled}; load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        print(f"{'scenario':<40} {'alive':>7} {'median ms':>10} {'p95 ms':>8} {'vs only the live':>17} "
              f"{'CPU ms':>8} {'CPU vs only the live':>21}")
        for s in sc:
            med, cmed = float(np.median(wall[s.name])), float(np.median(cpu[s.name]))
            alive = int(s.alive.sum()) if not s.name.startswith("only") else s.crowd.num_characters
            base = ideal[s.share]
            print(f"{s.name:<40} {alive:>7} {med * 1e3:>10.2f} {np.percentile(wall[s.name], 95) * 1e3:>8.2f} "
                  f"{med / np.median(wall[base]):>17.2f} {cmed * 1e3:>8.2f} {cmed / np.median(cpu[base]):>21.2f}")


if __name__ == "__main__":
    main()
