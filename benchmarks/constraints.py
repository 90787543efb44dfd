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

``--quality``: what the stage costs, and what each of its options buys, on real captures
through the rotation pose (the export path). The foot-skating suite's transitions between
clips of one skeleton (CMU mb2: walks, runs, the stand, a jump, hops, punches), synchronized
by crowdsync (stop on join) at ``--offsets`` request times each, become one crowd (a
character per run); it is posed by :func:`crowdsync.pose.pose_frames` (bones at their rest
lengths) and goes through :func:`crowdsync.pose.constrain_crowd` once per variant of
:class:`crowdsync.pose.ConstraintParams` (the root free, the 5 cm bound alone, then the
bound with each idea: lowering the hips, knee damping, more bone stretch, a held foot that
follows its blend past the slack, a lock that waits for the foot to come down, nearly
straight knees that bend forwards only; the defaults keep the bound, the hips, 2 % damping,
the settling and the knee rule). Per variant, over all frames and characters
(:func:`crowdsync.pose.lock_costs`, :func:`crowdsync.pose.skating_ratio`): root drift mean
and max, release pops above 5 cm, IK misses (share of locked foot-frames), straight knees
(> 178 deg) and hyperextension (knee > 5 mm behind the hip-ankle line) against the raw
blend's, and the GMD skating ratio at y = 0 and at the lowest toe. The figures are on the
constrained joints, which the exported rotations reproduce to 1 mm wherever the IK did not
stretch a leg (tests/test_export.py).

    python benchmarks/constraints.py --quality [--quick] [--offsets 4] [--mocap DIR]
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


QUALITY_SUITE = ("walk>run", "run>walk", "walk>stand", "stand>walk", "walk>jump>walk", "walk>hopL",
                 "walk>hopR", "walk>punch", "walk02>walk07", "walk07>walk12", "walk12>walk02",
                 "run09a>run09b", "run09b>run09a")
"""The foot-skating suite's transitions between clips of one skeleton (one rig library)."""
OFF = dict(hip_drop=0.0, knee_soft=0.0, settle_height=0.0, knee_straight=0.0)
VARIANTS = {
    "root free, no hips/damping (old)": dict(OFF, root_tolerance=float("inf")),
    "root bound 5 cm alone": dict(OFF),
    "bound + adjust hips": dict(OFF, hip_drop=0.1),
    "bound + knee damping 2 %": dict(OFF, knee_soft=0.02),
    "bound + knee damping 4 %": dict(OFF, knee_soft=0.04),
    "bound + bone stretch 6 %": dict(OFF, max_stretch=0.06),
    "bound + follow past the slack": dict(OFF, follow_speed=0.3),
    "bound + settle 5 %": dict(OFF, settle_height=0.05),
    "bound + straight knees forwards": dict(OFF, knee_straight=0.15),
    "bound + hips + damping 2 % (before)": dict(settle_height=0.0, knee_straight=0.0),
    "bound + hips + damping + settle + knees": dict(),
    "bound + hips + damping 4 % + settle + knees": dict(knee_soft=0.04),
    "default, root free": dict(root_tolerance=float("inf")),
}
"""The variants ``--quality`` measures: keyword arguments of ConstraintParams over its
defaults (the 5 cm bound, hips adjusted, knee damping 2 %, the lock settling where the foot
comes down, nearly straight knees bending forwards only; the last row but two is the
default)."""


def suite_crowd(mocap: pathlib.Path, names, offsets: int):
    """The suite's synchronized runs as one crowd: ``(rig, frames [F, K, A], scale [K], labels)``."""
    import foot_skating as FS

    from unittest import mock

    suite = [t for t in FS.SUITE if t.name in names]
    # The suite's clips with their full skeleton and rotations (the rotation pose needs them;
    # the suite's own loader reduces the poses to the common joints for its position blend).
    with mock.patch("crowdsync.pose._positions.common_joints", lambda poses: poses):
        library, clips, _ = FS.load_library(mocap, suite)
    tls, scales, labels = [], [], []
    for tr in suite:
        period = clips[tr.a].total if tr.a else clips["stand"].total
        for j in range(offsets):
            t = round(FS.LEAD + j * period / offsets, 4)
            pb, _, _ = FS.crowdsync_playback(library, tr, t, "first", "stop_on_join")
            tls.append(pb.timeline)
            scales.append(clips[tr.a or tr.b].poses.leg_length)
            labels.append(f"{tr.name}@{t:g}")
    fields = ("clip", "motion_time", "weight", "neutral", "neutral_time", "support")
    frames = type("Frames", (), {f: np.stack([np.asarray(getattr(tl, f)) for tl in tls], 1) for f in fields})()
    return cs.pose.make_rig_library(library), frames, np.asarray(scales, np.float32), labels


def quality(args) -> dict:
    """``--quality``: the module docstring's figures per variant."""
    import dataclasses

    names = QUALITY_SUITE[:3] if args.quick else QUALITY_SUITE
    offsets = 1 if args.quick else args.offsets
    rig, frames, scale, labels = suite_crowd(args.mocap, names, offsets)
    f, k = frames.clip.shape[:2]
    dt = 1.0 / FPS
    _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(frames.clip.shape[2], k), frames, dt, scale=scale)
    raw = np.asarray(pose.positions)
    legs = cs.pose.make_leg_joints(rig.feet, rig.parents)
    feet = rig.feet
    union = np.asarray(frames.neutral) > 0

    def skating(p):
        q = np.swapaxes(p, 0, 1)   # [K, F, J, 3]
        return dict(ratio_y0=float(np.mean(cs.pose.skating_ratio(q, FPS, feet, floor=0.0).ratio)),
                    ratio_window=float(np.mean(cs.pose.skating_ratio(q, FPS, feet).ratio)))

    rows = {"raw blend": dict(skating(raw))}
    base = cs.pose.ConstraintParams()
    for label, kw in VARIANTS.items():
        prm = dataclasses.replace(base, **kw)
        t0 = time.perf_counter()
        out, rep = cs.pose.constrain_crowd(raw, legs, dt=dt, scale=scale, support=frames.support,
                                           contacts="flight", union=union, params=prm)
        out = np.asarray(out)
        rows[label] = dict(cs.pose.lock_costs(raw, out, rep, legs, fps=FPS), **skating(out), params=kw,
                           hip_drop_max_m=float(np.asarray(rep.drop).max()), seconds=time.perf_counter() - t0)
    return dict(benchmark="constraints --quality", transitions=list(names), offsets=offsets, characters=k,
                frames=f, fps=FPS, labels=labels, rows=rows, machine=machine())


def print_quality(res: dict) -> None:
    print(f"support-constraint stage on {res['characters']} synchronized runs ({len(res['transitions'])} "
          f"transitions x {res['offsets']} request times, CMU mb2 captures), {res['frames']} frames at "
          f"{res['fps']:g} fps, rotation pose; machine: {res['machine']}")
    head = (f"{'variant':<44} {'drift mean':>10} {'max cm':>7} {'pops':>5} {'miss %':>7} {'straight %':>10} "
            f"{'hyper %':>8} {'skate y0':>9} {'window':>7}")
    print(head)
    raw = res["rows"]["raw blend"]
    for label, r in res["rows"].items():
        if label == "raw blend":
            print(f"{label:<44} {'':>10} {'':>7} {'':>5} {'':>7} "
                  f"{100 * res['rows']['root bound 5 cm alone']['straight_knee_share_raw']:>10.1f} "
                  f"{100 * res['rows']['root bound 5 cm alone']['hyperextension_share_raw']:>8.1f} "
                  f"{raw['ratio_y0']:>9.4f} {raw['ratio_window']:>7.4f}")
            continue
        print(f"{label:<44} {100 * r['drift_mean_m']:>8.1f}cm {100 * r['drift_max_m']:>7.1f} {r['pops']:>5d} "
              f"{100 * r['miss_share']:>7.2f} {100 * r['straight_knee_share']:>10.1f} "
              f"{100 * r['hyperextension_share']:>8.1f} {r['ratio_y0']:>9.4f} {r['ratio_window']:>7.4f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="N = 1000 only, 5 repeats")
    ap.add_argument("--n", type=int, nargs="+", default=[100, 1000, 10000])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "out")
    ap.add_argument("--quality", action="store_true", help="the stage's costs per variant on real captures")
    ap.add_argument("--offsets", type=int, default=4, help="--quality: request times per transition")
    ap.add_argument("--mocap", type=pathlib.Path, default=None,
                    help="--quality: the captures' folder (default: the foot-skating suite's)")
    args = ap.parse_args(argv)
    if args.quality:
        import foot_skating as FS

        args.mocap = args.mocap or FS.DEFAULT_MOCAP
        res = quality(args)
        print_quality(res)
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "constraints_quality.json").write_text(json.dumps(res, indent=1))
        return res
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
