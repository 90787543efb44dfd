"""Soak test: a crowd under random command traffic for a long simulated time.

``N`` characters (default 1 000) are advanced for ``--seconds`` of simulated time (default
one hour: 216 000 frames at 60 Hz) with :meth:`crowdsync.Crowd.run`, ``--chunk`` frames per
call (default 600). Each chunk's commands are drawn on the host for the whole chunk at
once, vectorized, and validated by :meth:`crowdsync.Crowd.commands` on a crowd of
``chunk × N`` characters (reshaped to the leading ``[F, N]`` axes ``run`` expects); the
traffic characters also get a new random rate in ``[0.5, 2]`` every chunk.

After every chunk it checks:

* frames: no ``ERR`` support or phase, every float finite, weights and activations in
  ``[0, 1]``, weights plus the neutral clip's summing to 1, no overflow and no clamped
  rate (the traffic never asks for one), at most 8 boundaries a frame;
* state: every float leaf finite; no counter that grows without bound: ``age`` in
  ``[0, 2**30]`` (saturating), ``retries`` in ``[0, max_start_delay]``, element indices in
  ``[0, n)`` for cyclic clips and ``[0, n]`` for non-cyclic ones (``n`` the clip's length),
  ``u`` in ``[0, D_c]``, step durations in ``[min_step, max(idle_step, longest element)]``,
  shares and remainders within the longest element, knot sequence times within the clip;
* accuracy: the first ``--reference`` characters play one cyclic clip each (walk, walk at
  rate 1.37, run at 0.8, hop_left; slot 0, from frame 0, nothing else ever) and their
  motion time is compared with a float64 host prediction from the same float32 inputs
  (``dt``, rate, durations): ``tau0 + (k + 1) · fl32(rate · dt) mod cycle``. Since time is
  kept relative to the step, the error after an hour must stay as small as after a
  second. Beside it, the baseline: the same prediction from a float32 clock that grows
  (``t += dt``), what an engine that keeps absolute time would show.

Before the last chunk every slot's ``age`` is pushed to ``2**30 - chunk / 2``, so the last
chunk checks that ages saturate instead of overflowing (an hour is only 216 000 frames).

    python benchmarks/soak.py                              # 1000 characters, one hour
    python benchmarks/soak.py --characters 32 --seconds 300

Prints a summary and writes ``benchmarks/out/soak.json``; exits with status 1 if any check
failed. ``tests/test_soak.py`` runs the same checks for 5 simulated minutes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import crowdsync as cs  # noqa: F401  (applies the XLA:CPU flags before JAX starts)
from crowdsync._xla import machine  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
ERR = int(cs.Phase.ERR)
AGE_MAX = 2**30
# (clip, rate) of the reference characters 0, 1, 2, ...: one cyclic clip, nothing else.
REFERENCE = (("walk", 1.0), ("walk", 1.37), ("run", 0.8), ("hop_left", 1.0))
# Tolerance of the float checks on the state and frames (float32 arithmetic).
TOL = 1e-5


# --- traffic ---------------------------------------------------------------------------------

@dataclasses.dataclass
class Traffic:
    """Random command traffic for ``N`` characters, drawn a chunk at a time.

    Each traffic character issues one command every ``interval`` seconds on average: a
    start (55 %: random slot, clip, priority, fades, ``entry="best"`` for a third of the
    cyclic ones), a stop (42 %: random slot, its own fade or 0 or 0.25 s) or a reset (3 %).
    The reference characters get their start at frame 0 and nothing else.
    """

    library: cs.ClipLibrary
    n: int
    slots: int
    fps: float
    chunk: int
    reference: int
    seed: int = 0
    interval: float = 1.5

    def __post_init__(self):
        self.rng = np.random.default_rng(self.seed)
        self.validator = cs.Crowd(self.library, self.chunk * self.n, slots=self.slots)
        self.cyclic = np.array([c.cyclic for c in self.library.clips])
        self.ref_clip = np.array([self.library.index(c) for c, _ in REFERENCE[:self.reference]], np.int64)
        self.ref_rate = np.array([r for _, r in REFERENCE[:self.reference]], np.float32)

    def commands(self, first: bool):
        """``(Commands with leading [F, N], events)`` for the next chunk."""
        f, n, a, rng = self.chunk, self.n, self.slots, self.rng
        shape = (f, n)
        event = rng.random(shape) < 1.0 / (self.interval * self.fps)
        event[:, :self.reference] = False
        kind = rng.random(shape)
        slot = rng.integers(0, a, shape)
        onehot = np.arange(a) == slot[..., None]
        start = (event & (kind < 0.55))[..., None] & onehot
        stop = (event & (kind >= 0.55) & (kind < 0.97))[..., None] & onehot
        reset = event & (kind >= 0.97)
        clip = rng.integers(0, len(self.library), (f, n, a))
        priority = rng.choice(np.array([0.0, 1.0, 2.0, 3.0]), (f, n, a))
        fade_in = rng.choice(np.array([0.0, 0.1, 0.3]), (f, n, a))
        fade_out = rng.choice(np.array([0.0, 0.1, 0.3]), (f, n, a))
        best = self.cyclic[clip] & (rng.random((f, n, a)) < 1 / 3)
        stop_fade = rng.choice(np.array([np.nan, 0.0, 0.25]), (f, n, a))
        if first:
            r = self.reference
            start[0, :r] = False
            start[0, :r, 0] = True
            clip[0, :r, 0] = self.ref_clip
            fade_in[0, :r, 0] = 0.0
            best[0, :r, 0] = False
        flat = lambda x: x.reshape((f * n,) + x.shape[2:])  # noqa: E731
        cmds = self.validator.commands(
            start=flat(start), clip=flat(clip), priority=flat(priority), fade_in=flat(fade_in),
            fade_out=flat(fade_out), entry=flat(best), stop=flat(stop), stop_fade=flat(stop_fade),
            reset=flat(reset))
        cmds = jax.tree_util.tree_map(lambda x: x.reshape((f, n) + x.shape[1:]), cmds)
        counts = dict(starts=int(start.sum()), stops=int(stop.sum()), resets=int(reset.sum()))
        return cmds, counts

    def rates(self):
        r = self.rng.uniform(0.5, 2.0, self.n).astype(np.float32)
        r[:self.reference] = self.ref_rate
        return r


# --- checks ----------------------------------------------------------------------------------

class Checker:
    """Accumulates violations (strings) and figures over the chunks."""

    def __init__(self, library: cs.ClipLibrary, crowd: cs.Crowd, fps: float, dt32: np.float32,
                 reference: int, ref_rates: np.ndarray):
        self.lib = library
        self.crowd = crowd
        self.cfg = crowd.config
        self.fps = fps
        self.violations: list[str] = []
        self.flags = dict(joined=0, dropped=0, released=0, clamped=0, cut=0, stop_ignored=0,
                          pending_frames=0, overflow=0, rate_clamped=0)
        n_clips = len(library)
        self.length = np.array([c.length for c in library.clips] + [1] * (library.capacity - n_clips))
        self.cyclic = np.array([c.cyclic for c in library.clips] + [True] * (library.capacity - n_clips))
        d32 = [np.asarray(c.durations, np.float32).astype(np.float64) for c in library.clips]
        self.total = np.array([d.sum() for d in d32] + [0.0] * (library.capacity - n_clips))
        self.longest = max(float(np.max(d)) for d in d32)
        self.tau0 = np.array([c.tau0 for c in library.clips], np.float64)
        # Reference predictions: tau0 + (k + 1) * fl32(rate * dt) mod cycle, in float64.
        self.reference = reference
        self.ref_clip = np.array([library.index(c) for c, _ in REFERENCE[:reference]], np.int64)
        self.ref_h = np.array([float(np.float32(np.float32(r) * dt32)) for r in ref_rates[:reference]])
        self.ref_h32 = np.array([np.float32(np.float32(r) * dt32) for r in ref_rates[:reference]], np.float32)
        self.clock32 = np.zeros((reference,), np.float32)  # the baseline's growing float32 clock
        self.err = []  # per chunk: max error over the reference characters
        self.err_first_second = None
        self.err_last_second = None
        self.clock_err = []
        self.age_probe = None

    def fail(self, msg: str):
        if len(self.violations) < 50:
            self.violations.append(msg)

    def frames(self, fr, frame0: int):
        """Checks one chunk's frames ``[F, N, ...]`` starting at global frame ``frame0``."""
        g = lambda x: np.asarray(x)  # noqa: E731
        support, phase, clip = g(fr.support), g(fr.phase), g(fr.clip)
        where = f"frames {frame0}..{frame0 + support.shape[0] - 1}"
        if (support == ERR).any() or (support < 0).any() or (support > ERR).any():
            self.fail(f"{where}: support ERR or out of range at {np.argwhere(support >= ERR)[:3].tolist()}")
        if (phase >= ERR).any() or (phase < 0).any():
            self.fail(f"{where}: phase ERR or out of range")
        if (clip < -1).any() or (clip >= len(self.lib)).any():
            self.fail(f"{where}: clip id out of range")
        for name in ("motion_time", "weight", "activation", "neutral", "rate"):
            x = g(getattr(fr, name))
            if not np.isfinite(x).all():
                self.fail(f"{where}: {name} not finite ({int((~np.isfinite(x)).sum())} values)")
        w, act, neu = g(fr.weight), g(fr.activation), g(fr.neutral)
        for name, x in (("weight", w), ("activation", act), ("neutral", neu)):
            if (x < -TOL).any() or (x > 1 + TOL).any():
                self.fail(f"{where}: {name} outside [0, 1]: [{x.min()}, {x.max()}]")
        total = w.sum(-1) + neu
        if np.abs(total - 1).max() > 1e-4:
            self.fail(f"{where}: weights + neutral sum to {total.min()}..{total.max()}, not 1")
        bnd = g(fr.boundaries)
        if (bnd < 0).any() or (bnd > 9).any():
            self.fail(f"{where}: boundaries outside [0, 9]: {bnd.max()}")
        for k in ("joined", "dropped"):
            self.flags[k] += int(g(getattr(fr, k)).sum())
        for k in ("released", "clamped", "cut", "stop_ignored", "overflow", "rate_clamped"):
            self.flags[k] += int(g(getattr(fr, k)).sum())
        self.flags["pending_frames"] += int(g(fr.pending).sum())
        if g(fr.overflow).any():
            self.fail(f"{where}: overflow on {int(g(fr.overflow).sum())} character-frames")
        if g(fr.rate_clamped).any():
            self.fail(f"{where}: rate_clamped on {int(g(fr.rate_clamped).sum())} character-frames")
        self._accuracy(fr, frame0)

    def _accuracy(self, fr, frame0: int):
        r = self.reference
        if r == 0:
            return
        mt = np.asarray(fr.motion_time)[:, :r, 0].astype(np.float64)
        cl = np.asarray(fr.clip)[:, :r, 0]
        f = mt.shape[0]
        if (cl != self.ref_clip).any():
            self.fail(f"reference characters stopped playing their clip near frame {frame0}")
        k = np.arange(frame0, frame0 + f, dtype=np.float64)[:, None]
        total = self.total[self.ref_clip]
        tau0 = self.tau0[self.ref_clip]
        pred = tau0 + np.mod((k + 1) * self.ref_h, total)
        err = self._circular(mt - pred, total)
        # The baseline: a growing float32 clock, t += fl32(rate * dt) each frame.
        steps = np.broadcast_to(self.ref_h32, (f, r))
        clock = (self.clock32 + np.cumsum(steps, axis=0, dtype=np.float32)).astype(np.float32)
        self.clock32 = clock[-1].copy()
        base = tau0 + np.mod(clock.astype(np.float64), total)
        self.clock_err.append(float(self._circular(base - pred, total).max()))
        self.err.append(float(err.max()))
        sec = int(round(self.fps))
        if frame0 == 0:
            self.err_first_second = float(err[:sec].max())
        self._last = err

    def finish_accuracy(self):
        sec = int(round(self.fps))
        if self.reference and self.err:
            self.err_last_second = float(self._last[-sec:].max())

    @staticmethod
    def _circular(d, total):
        d = np.mod(d, total)
        return np.minimum(d, total - d)

    def state(self, s, chunk_index: int):
        g = lambda x: np.asarray(x)  # noqa: E731
        where = f"state after chunk {chunk_index}"
        s = s.unpack() if isinstance(s, cs.CrowdState) else s  # every field its own array
        for field in dataclasses.fields(s):
            x = getattr(s, field.name)
            if x is None:
                continue
            x = g(x)
            if np.issubdtype(x.dtype, np.floating) and not np.isfinite(x).all():
                self.fail(f"{where}: {field.name} not finite")
        age, retries = g(s.age), g(s.retries)
        if (age < 0).any() or (age > AGE_MAX).any():
            self.fail(f"{where}: age outside [0, 2**30]: [{age.min()}, {age.max()}]")
        msd = self.cfg.max_start_delay
        if (retries < 0).any() or (msd is not None and (retries > msd).any()):
            self.fail(f"{where}: retries outside [0, {msd}]: [{retries.min()}, {retries.max()}]")
        clip = np.clip(g(s.clip), 0, self.lib.capacity - 1)
        n = self.length[clip][..., None]
        cyc = self.cyclic[clip][..., None]
        elem, present = g(s.elem), g(s.present)
        bad = present & ((elem < 0) | np.where(cyc, elem >= n, elem > n))
        if bad.any():
            i = tuple(np.argwhere(bad)[0])
            self.fail(f"{where}: element index {elem[i]} out of [0, {n[i[:2]][0]}] at {i}")
        if (elem < 0).any() or (elem > self.lib.max_length).any():
            self.fail(f"{where}: element index outside [0, max_length]: [{elem.min()}, {elem.max()}]")
        u, dur = g(s.u), g(s.dur)
        if (u < 0).any() or (u > dur[:, 0] + TOL).any():
            self.fail(f"{where}: u outside [0, D_c]: u max {u.max()}, (u - D_c) max {(u - dur[:, 0]).max()}")
        hi = max(self.cfg.idle_step, self.longest) + TOL
        if (dur < self.cfg.min_step - TOL).any() or (dur > hi).any():
            self.fail(f"{where}: step durations outside [min_step, {hi}]: [{dur.min()}, {dur.max()}]")
        for name in ("share", "rem", "share_prev"):
            x = g(getattr(s, name))
            if (x < -TOL).any() or (x > self.longest + TOL).any():
                self.fail(f"{where}: {name} outside [0, longest element]: [{x.min()}, {x.max()}]")
        t_prev = g(s.t_prev)
        if (t_prev > TOL).any() or (t_prev < -hi).any():
            self.fail(f"{where}: t_prev outside [-{hi}, 0]: [{t_prev.min()}, {t_prev.max()}]")
        tau0 = g(s.tau0)
        tot = self.total[clip]
        joined = g(s.status) >= 2  # ACTIVE, STOPPING, LEAVING (a free slot keeps stale values)
        if (joined & ((tau0 < -TOL) | (tau0 > tot + TOL))).any():
            self.fail(f"{where}: knot sequence time outside [0, clip total]")
        ramp = g(s.ramp)
        if (ramp < 0).any() or (ramp > 1).any():
            self.fail(f"{where}: activation ramp outside [0, 1]")

    def probe_ages(self, s, chunk: int):
        """Pushes every age to ``2**30 - chunk // 2`` (so the next chunk saturates)."""
        self.age_probe = AGE_MAX - chunk // 2
        return s.replace(age=jnp.full_like(s.age, self.age_probe))

    def check_probe(self, s):
        age = np.asarray(s.age)
        saturated = int((age == AGE_MAX).sum())
        if saturated == 0:
            self.fail("age probe: no age saturated at 2**30")
        if (age > AGE_MAX).any() or (age < 0).any():
            self.fail(f"age probe: ages outside [0, 2**30]: [{age.min()}, {age.max()}]")
        return saturated


# --- the run ---------------------------------------------------------------------------------

def run_soak(characters: int = 1000, seconds: float = 3600.0, fps: float = 60.0, chunk: int = 600,
             seed: int = 0, slots: int = 4, window: int = 5, reference: int = 4,
             progress: bool = True) -> dict:
    """Runs the soak and returns its figures; ``result["violations"]`` lists failed checks."""
    if reference > min(len(REFERENCE), characters):
        raise ValueError(f"reference: {reference} must be at most {min(len(REFERENCE), characters)}")
    lib = cs.builtin_library()
    crowd = cs.Crowd(lib, characters, slots=slots, window=window)
    n_frames = int(round(seconds * fps))
    n_chunks = max(1, math.ceil(n_frames / chunk))
    n_frames = n_chunks * chunk
    dt = 1.0 / fps
    dt32 = np.float32(dt)
    traffic = Traffic(lib, characters, slots, fps, chunk, reference, seed)
    checker = Checker(lib, crowd, fps, dt32, reference, traffic.ref_rate)
    state = crowd.init()
    counts = dict(starts=0, stops=0, resets=0)
    t_host = t_run = t_check = 0.0
    t_first = None
    t_all = time.perf_counter()
    saturated = None
    for c in range(n_chunks):
        t0 = time.perf_counter()
        cmds, cnt = traffic.commands(first=(c == 0))
        rates = jnp.asarray(traffic.rates())
        for k, v in cnt.items():
            counts[k] += v
        if c == n_chunks - 1 and n_chunks > 1:
            state = checker.probe_ages(state, chunk)
        t1 = time.perf_counter()
        state, fr = crowd.run(state, cmds, dt, rates)
        jax.block_until_ready(fr)
        t2 = time.perf_counter()
        checker.frames(fr, c * chunk)
        checker.state(state, c)
        if c == n_chunks - 1 and n_chunks > 1:
            saturated = checker.check_probe(state)
        t3 = time.perf_counter()
        t_host += t1 - t0
        t_check += t3 - t2
        if c == 0:
            t_first = t2 - t1
        else:
            t_run += t2 - t1
        if progress:
            done = (c + 1) / n_chunks
            print(f"\r  chunk {c + 1}/{n_chunks} ({done:5.1%}) simulated {(c + 1) * chunk / fps:8.1f} s, "
                  f"err {checker.err[-1] if checker.err else 0:.2e} s, "
                  f"violations {len(checker.violations)}", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    checker.finish_accuracy()
    timed = (n_chunks - 1) * chunk
    cf = characters * timed
    return dict(
        characters=characters, frames=n_frames, simulated_seconds=n_frames / fps, fps=fps, chunk=chunk,
        seed=seed, slots=slots, window=window,
        first_chunk_seconds=t_first, run_seconds=t_run, host_command_seconds=t_host,
        check_seconds=t_check, wall_seconds=time.perf_counter() - t_all,
        us_per_frame=(t_run / timed * 1e6) if timed else None,
        character_frames_per_second=(cf / t_run) if timed else None,
        realtime_factor=(timed / fps / t_run) if timed else None,
        commands=counts, flags=checker.flags,
        reference=[dict(clip=c, rate=r) for c, r in REFERENCE[:reference]],
        err_first_second=checker.err_first_second, err_last_second=checker.err_last_second,
        err_max=max(checker.err) if checker.err else None,
        err_per_chunk_first=checker.err[:3], err_per_chunk_last=checker.err[-3:],
        float32_clock_err_first_chunk=checker.clock_err[0] if checker.clock_err else None,
        float32_clock_err_last_chunk=checker.clock_err[-1] if checker.clock_err else None,
        age_probe=checker.age_probe, ages_saturated=saturated,
        violations=checker.violations, machine=machine())


def summary(r: dict) -> str:
    lines = [
        f"soak: {r['characters']} characters, {r['frames']} frames ({r['simulated_seconds']:.0f} s at "
        f"{r['fps']:g} Hz), Crowd.run chunks of {r['chunk']} frames",
        f"  first chunk (compile + run)  {r['first_chunk_seconds']:.1f} s",
    ]
    if r["us_per_frame"] is not None:
        lines += [
            f"  run                          {r['run_seconds']:.1f} s: {r['us_per_frame']:.0f} us/frame, "
            f"{r['character_frames_per_second']:.3g} character-frames/s, {r['realtime_factor']:.1f}x real time",
        ]
    lines += [
        f"  host: commands {r['host_command_seconds']:.1f} s, checks {r['check_seconds']:.1f} s; "
        f"wall {r['wall_seconds']:.1f} s",
        f"  traffic: {r['commands']}",
        f"  flags: {r['flags']}",
    ]
    if r["err_first_second"] is not None:
        lines += [
            f"  reference motion time error (vs float64 prediction): first second "
            f"{r['err_first_second']:.2e} s, last second {r['err_last_second']:.2e} s, max {r['err_max']:.2e} s",
            f"  baseline growing float32 clock: first chunk {r['float32_clock_err_first_chunk']:.2e} s, "
            f"last chunk {r['float32_clock_err_last_chunk']:.2e} s",
        ]
    if r["ages_saturated"] is not None:
        lines.append(f"  age probe: ages set to {r['age_probe']}, {r['ages_saturated']} saturated at 2**30")
    lines.append(f"  violations: {len(r['violations'])}")
    lines += [f"    {v}" for v in r["violations"][:20]]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--characters", type=int, default=1000)
    ap.add_argument("--seconds", type=float, default=3600.0, help="simulated seconds (default 3600)")
    ap.add_argument("--fps", type=float, default=60.0)
    ap.add_argument("--chunk", type=int, default=600, help="frames per Crowd.run call (default 600)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=pathlib.Path, default=HERE / "out" / "soak.json")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--quick", action="store_true", help="32 characters for 20 s (tests/test_soak.py runs 300 s)")
    args = ap.parse_args(argv)
    if args.quick:
        args.characters, args.seconds = 32, 20.0
    for name in ("characters", "chunk"):
        if getattr(args, name) < 1:
            ap.error(f"--{name}: {getattr(args, name)} must be >= 1")
    for name in ("seconds", "fps"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            ap.error(f"--{name}: {v} must be a finite number > 0")
    r = run_soak(args.characters, args.seconds, args.fps, args.chunk, args.seed,
                 reference=min(len(REFERENCE), args.characters), progress=not args.quiet)
    print(summary(r))
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(r, indent=2) + "\n")
    print(f"json: {args.json}")
    return 1 if r["violations"] else 0


if __name__ == "__main__":
    sys.exit(main())
