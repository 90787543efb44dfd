"""The cost of the support constraints per crowd frame, beside the posing they follow.

One jitted call per frame for ``N`` characters: posing (sample each of ``A`` action slots
and the neutral clip of the built-in library at its motion time, blend the poses, advance
the root by the blended velocity, place the pose in the world; the position pipeline of
:func:`crowdsync.pose.animate_library`, one frame at a time) and then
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

import jax
import jax.numpy as jnp
import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import crowdsync as cs  # noqa: E402
from crowdsync._xla import machine  # noqa: E402
from crowdsync.pose import _positions as P  # noqa: E402

SLOTS = 2
FPS = 60.0


def setup(n: int, seed: int = 0):
    lib = cs.builtin_library()
    plib = cs.pose.make_pose_library([c.poses for c in lib.clips], [c.cyclic for c in lib.clips])
    rng = np.random.default_rng(seed)
    c = len(lib.clips)
    ids = np.concatenate([rng.integers(0, c, (n, SLOTS)), np.full((n, 1), lib.neutral)], 1).astype(np.int32)
    taus = rng.uniform(0, 2, ids.shape).astype(np.float32)
    w = rng.uniform(0, 1, ids.shape).astype(np.float32)
    norm = lib.clips[0].poses
    legs = cs.pose.make_leg_joints(norm.feet, norm.parents)
    scale = rng.uniform(0.8, 1.0, (n,)).astype(np.float32)
    support = rng.integers(0, 4, (n,)).astype(np.int8)
    root = np.zeros((n, 2), np.float32)
    heading = rng.uniform(-3, 3, (n,)).astype(np.float32)
    return plib, legs, [jnp.asarray(x) for x in (ids, taus, w, scale, support, root, heading)]


def pose_frame(plib, ids, taus, w, scale, root, heading, dt):
    pose = P.sample_library(plib, ids, taus)
    local = P.blend_poses(pose.local, w)
    vel, rate = P.blend_root(pose.root_velocity, pose.heading_rate, w)
    root, heading = P.integrate_root(root, heading, vel, rate, dt, scale)
    return P.to_world(local, root, heading, scale), root, heading


@functools.partial(jax.jit, static_argnames=("legs",))
def posed(plib, ids, taus, w, scale, root, heading, dt, legs):
    return pose_frame(plib, ids, taus, w, scale, root, heading, dt)[0]


@functools.partial(jax.jit, static_argnames=("legs",))
def stage(state, pos, support, scale, dt, prm, legs):
    return C._crowd_step(state, pos, support, legs, prm, dt, scale, "flight")


@functools.partial(jax.jit, static_argnames=("legs",))
def both(plib, ids, taus, w, scale, root, heading, support, state, dt, prm, legs):
    pos, root, heading = pose_frame(plib, ids, taus, w, scale, root, heading, dt)
    state, out, _ = C._crowd_step(state, pos, support, legs, prm, dt, scale, "flight")
    return out, state, root, heading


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
        plib, legs, (ids, taus, w, scale, support, root, heading) = setup(n)
        pos = posed(plib, ids, taus, w, scale, root, heading, dt, legs)
        state = cs.pose.init_constraints(pos, legs)
        t0 = time.perf_counter()
        both.lower(plib, ids, taus, w, scale, root, heading, support, state, dt, prm, legs).compile()
        compile_s = time.perf_counter() - t0
        tp = timed(lambda: posed(plib, ids, taus, w, scale, root, heading, dt, legs), reps)
        ts = timed(lambda: stage(state, pos, support, scale, dt, prm, legs), reps)
        tb = timed(lambda: both(plib, ids, taus, w, scale, root, heading, support, state, dt, prm, legs), reps)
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
