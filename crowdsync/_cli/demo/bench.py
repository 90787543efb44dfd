"""``crowdsync bench``: a self-contained crowd budget.

For each ``N``, the same kind of random traffic as the demo's, precomputed for ``F`` frames,
timed per frame with :meth:`Crowd.step` (one jitted call and a host sync per frame, what a
game loop does) and with :meth:`Crowd.run` (all ``F`` frames in one ``lax.scan``), compile
time apart, medians of repeats.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from ..._engine import state as S
from ..._engine.crowd import Crowd
from .clips import DemoClips, builtin_demo_clips
from .progress import Progress, machine
from .traffic import Traffic


def bench_commands(crowd: Crowd, frames: int, fps: float, rng: np.random.Generator, clips: DemoClips):
    """``F`` frames of random traffic that does not depend on the state (for timing)."""
    n, a = crowd.num_characters, crowd.config.slots
    status = np.zeros((n, a), np.int8)
    traffic = Traffic(clips, n, a, fps, rng)
    cmds = []
    joined = np.zeros((n, a), bool)
    for k in range(frames):
        kw = traffic.frame(k, status, joined)
        # Pretend every start joins at once and stays busy until stopped, and that
        # stopped slots are free again within two seconds.
        cmds.append(crowd.commands(**kw) if kw is not None else crowd.no_commands())
        joined = kw["start"] if kw is not None else np.zeros((n, a), bool)
        if kw is not None:
            status = np.where(kw["start"], S.ACTIVE, status).astype(np.int8)
            status = np.where(kw["stop"], S.STOPPING, status).astype(np.int8)
        if k % int(2 * fps) == 0:
            status = np.where(status == S.STOPPING, S.FREE, status).astype(np.int8)
    return cmds


def run_bench(sizes=(1000, 10000), *, frames: int = 240, repeats: int = 3, fps: float = 60.0,
              seed: int = 0, methods=("step", "run"), progress: bool = True) -> list[dict]:
    """Times the crowd engine for each ``N`` (:mod:`crowdsync._cli.demo.bench`).

    Returns:
      a list of ``{"method", "N", "frames", "median_ms", "p10_ms", "p90_ms", "compile_s",
      "character_frames_per_s", "machine"}`` dicts (for :func:`crowdsync.plot.plot_budget`).
    """
    from ..._engine import validate as V

    sizes = [V.check_int("--sizes", s, minimum=1) for s in sizes]
    frames = V.check_int("--frames", frames, minimum=2)
    repeats = V.check_int("--repeats", repeats, minimum=1)
    for m in methods:
        if m not in ("step", "run"):
            raise ValueError(f"--methods: {m!r} must be 'step' or 'run'")
    clips = builtin_demo_clips()
    dt = 1.0 / fps
    results = []
    mach = machine()
    for n in sizes:
        crowd = Crowd(clips.library, n)
        cmds = bench_commands(crowd, frames, fps, np.random.default_rng(seed), clips)
        if "step" in methods:
            t0 = time.perf_counter()
            st, fr = crowd.step(crowd.init(), cmds[0], dt)
            jax.block_until_ready(fr)
            compile_s = time.perf_counter() - t0
            per = []
            bar = Progress(repeats * frames, f"step N={n}", enabled=progress)
            for r in range(repeats):
                st = crowd.init()
                for k in range(frames):
                    t0 = time.perf_counter()
                    st, fr = crowd.step(st, cmds[k], dt)
                    jax.block_until_ready(fr)
                    per.append(time.perf_counter() - t0)
                    bar.update(r * frames + k + 1)
            bar.close()
            per = 1e3 * np.asarray(per)
            results.append(dict(method="step", N=n, frames=frames, median_ms=float(np.median(per)),
                                p10_ms=float(np.percentile(per, 10)), p90_ms=float(np.percentile(per, 90)),
                                compile_s=compile_s, character_frames_per_s=float(n / np.median(per) * 1e3),
                                machine=mach))
        if "run" in methods:
            batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *cmds)
            t0 = time.perf_counter()
            st, fr = crowd.run(crowd.init(), batch, dt)
            jax.block_until_ready(fr)
            compile_s = time.perf_counter() - t0
            per = []
            bar = Progress(repeats, f"run N={n}", enabled=progress)
            for r in range(repeats):
                st = crowd.init()
                jax.block_until_ready(st)
                t0 = time.perf_counter()
                st, fr = crowd.run(st, batch, dt)
                jax.block_until_ready(fr)
                per.append((time.perf_counter() - t0) / frames)
                bar.update(r + 1)
            bar.close()
            per = 1e3 * np.asarray(per)
            results.append(dict(method="run (lax.scan)", N=n, frames=frames, median_ms=float(np.median(per)),
                                p10_ms=float(np.percentile(per, 10)), p90_ms=float(np.percentile(per, 90)),
                                compile_s=compile_s, character_frames_per_s=float(n / np.median(per) * 1e3),
                                machine=mach))
    return results


def bench_table(results: list[dict]) -> str:
    """The bench's printed table."""
    lines = [f"{'method':<16} {'N':>8} {'frames':>7} {'ms/frame':>9} {'p10':>8} {'p90':>8} "
             f"{'char-frames/s':>14} {'compile s':>10}"]
    for r in results:
        ok = "" if r["median_ms"] <= 1000 / 60 else "  (over 16.7 ms)"
        lines.append(f"{r['method']:<16} {r['N']:>8} {r['frames']:>7} {r['median_ms']:>9.2f} "
                     f"{r['p10_ms']:>8.2f} {r['p90_ms']:>8.2f} {r['character_frames_per_s']:>14,.0f} "
                     f"{r['compile_s']:>10.1f}{ok}")
    if results:
        lines.append(f"machine: {results[0]['machine']}")
    return "\n".join(lines)

