"""The cost of the support constraints per crowd frame, beside the posing they follow.

One jitted call per frame for ``N`` characters: posing (:func:`crowdsync.pose.pose_frame`, the
rotation pose stage: sample each of ``A`` action slots and the neutral clip of the built-in
library at its motion time, blend the local rotations, advance the root by the blended
velocity, forward kinematics) and then
:func:`crowdsync.pose.apply_support_constraints` (support-driven, contacts filling ``FL``; the
two-bone leg IK on both legs of every character every frame: under ``vmap`` nothing is
skipped). Reported: compile time apart, then the median of ``--repeats`` timed frames after
warm-up (``block_until_ready``), for posing alone, the stage alone and both, in ms per frame
and characters·frames per second.

    python benchmarks/constraints.py [--quick] [--n 1000 10000] [--repeats 30]
"""

from __future__ import annotations

import argparse
import functools
import json
import pathlib
import sys
import time
import types

import jax
import jax.numpy as jnp
import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import crowdsync as cs  # noqa: E402
from crowdsync._xla import machine  # noqa: E402

SLOTS = 2
FPS = 60.0


def setup(n: int, seed: int = 0):
    lib = cs.builtin_library()
    rig = cs.pose.make_rig_library(lib)
    rng = np.random.default_rng(seed)
    c = len(lib.clips)
    clip = rng.integers(0, c, (n, SLOTS)).astype(np.int32)
    taus = rng.uniform(0, 2, clip.shape).astype(np.float32)
    w = rng.uniform(0, 1, clip.shape).astype(np.float32)
    neutral = rng.uniform(0, 1, (n,)).astype(np.float32)
    neutral_time = rng.uniform(0, 2, (n,)).astype(np.float32)
    legs = cs.pose.make_leg_joints(rig.feet, rig.parents)
    scale = rng.uniform(0.8, 1.0, (n,)).astype(np.float32)
    support = rng.integers(0, 4, (n,)).astype(np.int8)
    state = cs.pose.init_pose_state(SLOTS, n, heading=rng.uniform(-3, 3, (n,)).astype(np.float32))
    return rig, legs, state, [jnp.asarray(x) for x in (clip, taus, w, neutral, neutral_time, scale, support)]


def pose_frame(rig, pstate, clip, taus, w, neutral, neutral_time, scale, dt):
    frame = types.SimpleNamespace(clip=clip, motion_time=taus, weight=w, neutral=neutral, neutral_time=neutral_time)
    pstate, pose = cs.pose.pose_frame(rig, pstate, frame, dt, scale=scale)
    return pose.positions, pstate


@jax.jit
def posed(rig, pstate, clip, taus, w, neutral, neutral_time, scale, dt):
    return pose_frame(rig, pstate, clip, taus, w, neutral, neutral_time, scale, dt)[0]


@functools.partial(jax.jit, static_argnames=("legs",))
def stage(state, pos, support, scale, dt, prm, legs):
    return C._crowd_step(state, pos, support, legs, prm, dt, scale, "flight")


@functools.partial(jax.jit, static_argnames=("legs",))
def both(rig, pstate, clip, taus, w, neutral, neutral_time, scale, support, state, dt, prm, legs):
    pos, pstate = pose_frame(rig, pstate, clip, taus, w, neutral, neutral_time, scale, dt)
    state, out, _ = C._crowd_step(state, pos, support, legs, prm, dt, scale, "flight")
    return out, state, pstate


from crowdsync.pose import _constraints as C  # noqa: E402


def timed(fn, repeats):
    jax.block_until_ready(fn())
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N = 1000 only, 5 repeats")
    ap.add_argument("--n", type=int, nargs="+", default=[100, 1000, 10000])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "out")
    args = ap.parse_args(argv)
    ns = [1000] if args.quick else args.n
    reps = 5 if args.quick else args.repeats
    dt = jnp.float32(1.0 / FPS)
    prm = cs.pose.ConstraintParams()
    rows = []
    print(f"{'N':>7} {'compile s':>10} {'pose ms':>9} {'stage ms':>9} {'both ms':>9} {'char-frames/s':>14}")
    for n in ns:
        rig, legs, pstate, (clip, taus, w, neutral, ntime, scale, support) = setup(n)
        frame = (clip, taus, w, neutral, ntime, scale)
        pos = posed(rig, pstate, *frame, dt)
        state = cs.pose.init_constraints(pos, legs)
        t0 = time.perf_counter()
        both.lower(rig, pstate, *frame, support, state, dt, prm, legs).compile()
        compile_s = time.perf_counter() - t0
        tp = timed(lambda: posed(rig, pstate, *frame, dt), reps)
        ts = timed(lambda: stage(state, pos, support, scale, dt, prm, legs), reps)
        tb = timed(lambda: both(rig, pstate, *frame, support, state, dt, prm, legs), reps)
        rows.append(dict(n=n, compile_s=compile_s, pose_ms=1e3 * tp, stage_ms=1e3 * ts, both_ms=1e3 * tb,
                         char_frames_per_s=n / tb))
        print(f"{n:>7} {compile_s:>10.2f} {1e3 * tp:>9.3f} {1e3 * ts:>9.3f} {1e3 * tb:>9.3f} {n / tb:>14.3g}")
    m = machine()
    print(f"joints {int(pos.shape[-2])}, slots {SLOTS} + neutral; medians of {reps} frames; machine: {m}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "constraints.json").write_text(json.dumps(dict(benchmark="constraints", rows=rows, repeats=reps,
                                                               joints=int(pos.shape[-2]), slots=SLOTS, machine=m),
                                                          indent=1))
    return rows


if __name__ == "__main__":
    main()
