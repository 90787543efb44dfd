"""Cost of posing a crowd frame: the rotation pose stage against the position pose stage.

Both pose ``N`` characters of the built-in library (18 joints) from one crowd frame with
``A`` = 4 slots plus the neutral clip (random clips, motion times and weights, the same
for both), in one jitted call each:

* ``rotations``: :func:`crowdsync.pose.pose_frame` (sample two frames per slot, blend the
  local rotations with ``refine`` Markley steps, root integration, FK);
* ``pose_frame``: the same through :func:`crowdsync.pose.pose_frame` from host arrays (its
  argument checks and conversions included; ``rotations`` is its jitted core on device
  arrays), with ``backend="xla"``: the JAX stages this script measures (on the CPU
  ``pose_frame`` runs the compiled pose stage by default, which ``crowd_budget.py`` times);
* ``positions``: the position blend per frame (the library's private position stage:
  ``sample_library``, ``blend_poses``, ``blend_root``, ``integrate_root``, ``to_world``), the
  pose crowdsync offered before it posed in rotations only.

Compile time apart; run time the median of ``--repeats`` calls after a warm-up, with
``block_until_ready``, the stages taking turns call by call (a shared machine's load
changes by 2x within a minute). Reports ms per frame and characters·frames per second.

Then the stage table (``--no-stages`` leaves it out): the rotation stage's kernel cut after
each of its named stages and jitted alone (``sample + blend``: weights, speeds, the
gathered table rows and the blended local rotations; ``+ root + FK``; ``pose``: the whole
kernel with its outputs; a cut after the sampling alone would copy every sample out as
an output of its own, which the kernel does not do, so there is none),
the support constraints alone (:func:`crowdsync.pose.apply_support_constraints` on the posed
crowd, a random support), pose + constraints in one jitted call, and the same two with
the previous kernel (``vmapped``: the per-character ``vmap`` of the quaternion blend and
matrix FK, kept as the reference the batch-first kernel is tested against). Each row:
median wall time and median process CPU time (all threads) per frame; under load the CPU
time is the steadier of the two. The load average is printed before and after.

    python benchmarks/pose_stage.py [--n 1000 10000] [--repeats 30] [--refine 1] [--no-stages]
"""

from __future__ import annotations

import argparse
import os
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
from crowdsync.pose import _constraints as C  # noqa: E402
from crowdsync.pose import _positions as P  # noqa: E402
from crowdsync.pose import _rigpose as RP  # noqa: E402


class _Frame:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def crowd_frame(rng, n, a, lib):
    clip = rng.integers(0, len(lib), size=(n, a)).astype(np.int32)
    clip[rng.uniform(size=(n, a)) < 0.3] = -1
    return _Frame(clip=clip, motion_time=rng.uniform(0, 2, (n, a)).astype(np.float32),
                  weight=rng.uniform(0, 1, (n, a)).astype(np.float32),
                  neutral=rng.uniform(0, 0.3, n).astype(np.float32),
                  neutral_time=rng.uniform(0, 2, n).astype(np.float32), rate=np.ones(n, np.float32))


@jax.jit
def position_stage(plib, ids, taus, weights, root_xz, heading, dt, scale):
    pose = P.sample_library(plib, ids, taus)
    local = P.blend_poses(pose.local, weights)
    vel, rate = P.blend_root(pose.root_velocity, pose.heading_rate, weights)
    nxt = P.integrate_root(root_xz, heading, vel, rate, dt, scale)
    return P.to_world(local, root_xz, heading, scale), nxt


def timed(fn, repeats):
    return timed_together([fn], repeats)[0]


def timed_together(fns, repeats):
    """Median seconds of each of ``fns``, called in turn ``repeats`` times after a warm-up."""
    for fn in fns:
        jax.block_until_ready(fn())
    ts = [[] for _ in fns]
    for _ in range(repeats):
        for fn, t_fn in zip(fns, ts):
            t = time.perf_counter()
            jax.block_until_ready(fn())
            t_fn.append(time.perf_counter() - t)
    return [float(np.median(t)) for t in ts]


def timed_cpu(named, repeats):
    """``[(name, wall s, cpu s)]``: medians over ``repeats`` turns, the functions called in turn."""
    for _, fn in named:
        jax.block_until_ready(fn())
    wall = [[] for _ in named]
    cpu = [[] for _ in named]
    for _ in range(repeats):
        for (_, fn), tw, tc in zip(named, wall, cpu):
            t, c = time.perf_counter(), time.process_time()
            jax.block_until_ready(fn())
            tw.append(time.perf_counter() - t)
            tc.append(time.process_time() - c)
    return [(nm, float(np.median(tw)), float(np.median(tc))) for (nm, _), tw, tc in zip(named, wall, cpu)]


def stage_kernels(refine):
    """The rotation kernel cut after each named stage, and pose + constraints, jitted."""
    def blend(rig, st, fa, dt, sc, xz, th):
        smp = RP._sample_stage(rig, st, *fa, dt, slerp=False)
        return RP._blend_samples(smp.qs, smp.ws, refine, smp.ref)

    def fk(rig, st, fa, dt, sc, xz, th):
        smp = RP._sample_stage(rig, st, *fa, dt, slerp=False)
        q = RP._blend_samples(smp.qs, smp.ws, refine, smp.ref)
        xz, th, height, nxz, nth = RP._root_stage(rig, st, smp, dt, sc, xz, th, given=False)
        return RP._fk_stage(rig, q, xz, th, height, sc), nxz, nth

    def pose(kernel):
        def run(rig, st, fa, dt, sc, xz, th):
            return kernel.__wrapped__(rig, st, *fa, dt, sc, xz, th, given=False, slerp=False, refine=refine)
        return run

    def with_constraints(kernel):
        def run(rig, st, fa, dt, sc, xz, th, cst, support, legs):
            new, p = kernel.__wrapped__(rig, st, *fa, dt, sc, xz, th, given=False, slerp=False, refine=refine)
            # The whole pose returned too (else XLA drops the outputs the constraints do not read).
            return new, p, C._crowd_step(cst, p.positions, support, legs, C.ConstraintParams(), dt, sc, "none")
        return jax.jit(run, static_argnames=("legs",))

    ks = {"sample + blend": jax.jit(blend), "+ root + FK": jax.jit(fk),
          "pose": jax.jit(pose(RP._pose_crowd)), "vmapped pose": jax.jit(pose(RP._pose_crowd_vmapped))}
    return ks, with_constraints(RP._pose_crowd), with_constraints(RP._pose_crowd_vmapped)


def stage_table(rig, lib, ns, repeats, refine):
    print(f"load average before: {os.getloadavg()}")
    print(f"{'N':>7} {'stage':>30} {'wall ms':>9} {'cpu ms':>9}")
    ks, both, both_v = stage_kernels(refine)
    legs = cs.pose.make_leg_joints(rig.feet, rig.parents, rig.root)
    out = []
    for n in ns:
        rng = np.random.default_rng(1)
        fr = crowd_frame(rng, n, 4, lib)
        fa = [jnp.asarray(getattr(fr, k)) for k in ("clip", "motion_time", "weight", "neutral", "neutral_time", "rate")]
        st = cs.pose.init_pose_state(4, n, root_xz=rng.normal(size=(n, 2)), heading=rng.uniform(-3, 3, n))
        st = st._replace(started=jnp.ones((n,), bool), clip=fa[0], motion_time=fa[1] - 1 / 60)
        sc = jnp.asarray(rng.uniform(0.8, 1.0, n), jnp.float32)
        dt = jnp.float32(1 / 60)
        args = (rig, st, fa, dt, sc, jnp.zeros((n, 2)), jnp.zeros((n,)))
        _, p = ks["pose"](*args)
        cst = cs.pose.init_constraints(p.positions, legs)
        support = jnp.asarray(rng.integers(0, 4, n), jnp.int8)
        cst, _, _ = C._crowd_step(cst, p.positions, support, legs, C.ConstraintParams(), dt, sc, "none")
        pos = p.positions + 0.005
        prm = C.ConstraintParams()
        named = [(nm, (lambda k=k: k(*args))) for nm, k in ks.items() if nm != "vmapped pose"]
        named += [("constraints", lambda: C._crowd_step(cst, pos, support, legs, prm, dt, sc, "none")),
                  ("pose + constraints", lambda: both(*args, cst, support, legs)),
                  ("vmapped pose", lambda: ks["vmapped pose"](*args)),
                  ("vmapped pose + constraints", lambda: both_v(*args, cst, support, legs))]
        for nm, tw, tc in timed_cpu(named, repeats):
            print(f"{n:7d} {nm:>30} {tw * 1e3:9.2f} {tc * 1e3:9.2f}")
            out.append((n, nm, tw, tc))
    print(f"load average after: {os.getloadavg()}")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--refine", type=int, default=1)
    ap.add_argument("--no-stages", action="store_true", help="leave the stage table out")
    ap.add_argument("--quick", action="store_true", help="N = 100, 3 repeats")
    args = ap.parse_args(argv)
    if args.quick:
        args.n, args.repeats = [100], 3
    print(machine())
    lib = cs.builtin_library()
    rig = cs.pose.make_rig_library(lib)
    plib = P.make_pose_library([c.poses for c in lib.clips], [c.cyclic for c in lib.clips])
    rng = np.random.default_rng(0)
    a = 4
    print(f"{'N':>7} {'stage':>10} {'compile s':>10} {'ms/frame':>10} {'chars*frames/s':>15} {'ratio':>7}")
    for n in args.n:
        fr = crowd_frame(rng, n, a, lib)
        state = cs.pose.init_pose_state(a, n)
        t = time.perf_counter()
        jax.block_until_ready(cs.pose.pose_frame(rig, state, fr, 1 / 60, refine=args.refine, backend="xla"))
        c_rot = time.perf_counter() - t
        ids = jnp.asarray(np.concatenate([np.maximum(fr.clip, 0), np.full((n, 1), lib.neutral)], 1), jnp.int32)
        taus = jnp.asarray(np.concatenate([fr.motion_time, fr.neutral_time[:, None]], 1))
        w = jnp.asarray(np.concatenate([np.where(fr.clip >= 0, fr.weight, 0), fr.neutral[:, None]], 1), jnp.float32)
        xz, th, sc = jnp.zeros((n, 2)), jnp.zeros((n,)), jnp.full((n,), 0.86, jnp.float32)
        t = time.perf_counter()
        jax.block_until_ready(position_stage(plib, ids, taus, w, xz, th, jnp.float32(1 / 60), sc))
        c_pos = time.perf_counter() - t
        # The jitted stage on device arrays (pose_frame's argument checks and conversions apart).
        fa = [jnp.asarray(getattr(fr, k)) for k in ("clip", "motion_time", "weight", "neutral", "neutral_time", "rate")]
        fns = [lambda: RP._pose_crowd(rig, state, *fa, jnp.float32(1 / 60), sc, xz, th, given=False, slerp=False,
                                      refine=args.refine),
               lambda: position_stage(plib, ids, taus, w, xz, th, jnp.float32(1 / 60), sc)]
        rows = [("rotations", c_rot), ("positions", c_pos), ("pose_frame", c_rot)]
        fns.append(lambda: cs.pose.pose_frame(rig, state, fr, 1 / 60, refine=args.refine, backend="xla"))
        med = timed_together(fns, args.repeats)
        pos = med[1]
        for (name, c), r in zip(rows, med):
            print(f"{n:7d} {name:>10} {c:10.2f} {r * 1e3:10.2f} {n / r:15.3g} {r / pos:7.2f}")
    if not args.no_stages:
        stage_table(rig, lib, args.n, args.repeats, args.refine)


if __name__ == "__main__":
    main()
