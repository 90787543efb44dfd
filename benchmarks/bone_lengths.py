"""Bone lengths after blending: the position pose stage against the rotation pose stage.

Both stages pose the same playbacks (same clips, motion times and weights, the neutral
clip included) on the clips' whole skeleton:

* **positions**: a blend of heading-frame joint positions, linearly (:func:`position_pose`,
  the library's private position blend, which crowdsync no longer offers as a pose stage);
* **rotations**: :func:`crowdsync.pose.pose_frames` (local rotations blended, FK on the rig
  skeleton's rest offsets: ``baselines.pose``, the pose every method and export uses).

Error of a bone in a frame: its length minus its reference length, in millimetres and in
per cent of the reference. For the rotation stage the reference is the rig skeleton's
offset times the character's scale. For the position stage it is the weighted mean of the
lengths the blended clips give that bone (each clip's normalized bone length times the
scale), so that only what the blend does is counted, not that subjects differ.
Statistics over every bone of every frame from the request to the end of the run
(``all``), and over the frames where more than one motion has weight (``blend``).

Suites:

* ``builtin``: the generated walk → run (``crowdsync.synchronize`` on
  ``builtin_library``, stop walk / start run with 0.3 s fades), requested at 8 times over
  the walk cycle;
* ``mocap``: the transitions of ``benchmarks/foot_skating.py`` whose clips are all on the
  cgspeed mb2 skeleton (all but ``walk+kick`` and ``amc>mb2``), clips cut and phased as
  there but on the full 31-joint skeleton, every method (naive, normalized, marker,
  crowdsync), ``--offsets`` request times each.

    python benchmarks/bone_lengths.py [--offsets 4] [--mocap DIR] [--out DIR]

Writes ``DIR/bone_lengths.json`` (default ``benchmarks/out``).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import baselines as B  # noqa: E402
import foot_skating as FS  # noqa: E402

import crowdsync as cs  # noqa: E402
from crowdsync._xla import machine  # noqa: E402
from crowdsync.pose import _positions as P  # noqa: E402  (the position blend is private)


def bone_table(parents):
    return np.array([j for j, p in enumerate(parents) if p >= 0]), np.array([p for p in parents if p >= 0])


def lengths(pos, kids, pars):
    return np.linalg.norm(pos[..., kids, :] - pos[..., pars, :], axis=-1)


def stats(err, ref):
    a = np.abs(err)
    r = a / np.maximum(ref, 1e-9)
    return dict(max_mm=float(a.max() * 1e3), p95_mm=float(np.quantile(a, 0.95) * 1e3),
                max_pct=float(r.max() * 100), p95_pct=float(np.quantile(r, 0.95) * 100), n=int(a.size))


def position_library(lib):
    """The clips' poses for the position blend (by clip id)."""
    return P.make_pose_library([c.poses for c in lib.clips], [c.cyclic for c in lib.clips])


def position_pose(pb, poses, library, scale):
    """World positions of a playback by the position blend: the slots and the neutral clip (at
    its own clock) sampled, their heading-frame joint positions blended linearly, the root
    moved by each slot's root velocity times its warp speed (``baselines.warp_speed``)."""
    fr = B.frames_of(pb, library)
    n = pb.clip.shape[0]
    ids = np.concatenate([np.maximum(fr.clip, 0), np.full((n, 1), library.neutral)], 1).astype(np.int32)
    taus = np.concatenate([fr.motion_time, fr.neutral_time[:, None]], 1)
    w = np.concatenate([fr.weight, fr.neutral[:, None]], 1)
    speeds = B.warp_speed(pb, [c.total if c.cyclic else np.inf for c in library.clips])
    speeds = np.concatenate([speeds, np.ones((n, 1))], 1).astype(np.float32)
    return np.asarray(P.animate_library(poses, ids, taus, w, 1.0 / pb.fps, scale, speeds=speeds))


def measure_playback(pb, library, poses, rig, scale, k0):
    """Bone errors of one playback from frame ``k0``: ``{stage: (err, ref, blending mask)}``."""
    kids, pars = bone_table(rig.parents)
    nid = library.neutral
    pos_p = position_pose(pb, poses, library, scale)
    pos_r = B.pose(pb, rig, library, scale=scale)
    # Position stage reference: the weighted mean of the blended clips' own bone lengths.
    own = np.stack([np.median(lengths(np.asarray(c.poses.local), kids, pars), axis=0) for c in library.clips])
    ids = np.concatenate([np.maximum(pb.clip, 0), np.full((pb.clip.shape[0], 1), nid)], 1)
    w = np.concatenate([np.where(pb.clip >= 0, pb.weight, 0.0), pb.neutral[:, None]], 1)
    w = w / np.maximum(w.sum(1, keepdims=True), 1e-12)
    ref_p = np.einsum("fa,fab->fb", w, own[ids]) * scale
    ref_r = np.broadcast_to(np.linalg.norm(np.asarray(rig.offsets)[kids], axis=-1) * scale, ref_p.shape)
    blend = B.blending_frames(pb)
    sl = slice(k0, None)
    return dict(positions=(lengths(pos_p, kids, pars)[sl] - ref_p[sl], ref_p[sl], blend[sl]),
                rotations=(lengths(pos_r, kids, pars)[sl] - ref_r[sl], ref_r[sl], blend[sl]))


def summarize(rows):
    out = {}
    for stage in ("positions", "rotations"):
        err = np.concatenate([r[stage][0] for r in rows])
        ref = np.concatenate([r[stage][1] for r in rows])
        bl = np.concatenate([r[stage][2] for r in rows])
        out[stage] = dict(all=stats(err, ref), blend=stats(err[bl], ref[bl]) if bl.any() else None)
    return out


def builtin_suite(offsets=8):
    lib = cs.builtin_library()
    poses = position_library(lib)
    rig = cs.pose.make_rig_library(lib)
    walk = lib["walk"]
    rows = []
    for j in range(offsets):
        t = round(2.0 + j * walk.total / offsets, 4)
        sched = [cs.Start(0.0, 0, "walk", fade_in=0.0, fade_out=0.3), cs.Stop(t, 0),
                 cs.Start(t, 1, "run", fade_in=0.3, fade_out=0.3)]
        pb = B.crowdsync_timing(lib, sched, duration=t + 2.0, fps=60.0, slots=2)
        rows.append(measure_playback(pb, lib, poses, rig, rig.leg_length, int(np.ceil(t * 60.0 - 1e-6))))
    return summarize(rows)


def mocap_clips(mocap, names):
    """The suite's clips on the full mb2 skeleton (cut and phased as ``foot_skating.load_clips``)."""
    takes, clips = {}, {}

    def take(rel):
        if rel not in takes:
            takes[rel] = B.on_floor(cs.motion.read_bvh(mocap / f"{rel}.bvh"))
        return takes[rel]

    for n in sorted(names):
        if n in FS.CYCLES:
            rel, kw = FS.CYCLES[n]
            m = cs.motion.extract_cycle(take(rel), floor=0.0, foot="right", **kw)
            clips[n] = cs.motion.detect_phases(m, cyclic=True, floor=0.0, name=n)
        elif n in FS.SEGMENTS:
            rel, a, b, cyc, _ = FS.SEGMENTS[n]
            clips[n] = cs.motion.detect_phases(B.cut(take(rel), a, b), cyclic=cyc, floor=0.0, name=n)
    for n, src in FS.MIRRORS.items():
        if n in names:
            clips[n] = clips[src].mirrored(name=n)
    return clips


def mocap_suite(mocap, offsets):
    suite = [t for t in FS.SUITE if t.name not in ("walk+kick", "amc>mb2")]
    names = {c for t in suite for c in t.clips()} | {"stand"}
    names |= {FS.MIRRORS[n] for n in names if n in FS.MIRRORS}
    clips = mocap_clips(mocap, names)
    order = ["stand"] + sorted(n for n in clips if n != "stand")
    lib = cs.ClipLibrary([clips[n] for n in order], neutral="stand")
    poses = position_library(lib)
    rig = cs.pose.make_rig_library(lib)
    per = {}
    rows_all = []
    for tr in suite:
        period = clips[tr.a].total if tr.a else clips["stand"].total
        scale = clips[tr.a or tr.b].poses.leg_length
        rows = []
        for j in range(offsets):
            t = round(FS.LEAD + j * period / offsets, 4)
            pbs = B.play_all(lib, tr.schedule(t), duration=FS.DURATION, fps=FS.FPS, slots=FS.SLOTS)
            for pb in pbs.values():
                rows.append(measure_playback(pb, lib, poses, rig, scale, int(np.ceil(t * FS.FPS - 1e-6))))
        per[tr.name] = summarize(rows)
        rows_all += rows
        print(f"  {tr.name:18s} positions max {per[tr.name]['positions']['all']['max_mm']:7.1f} mm  "
              f"rotations max {per[tr.name]['rotations']['all']['max_mm']:.2e} mm", flush=True)
    return dict(pooled=summarize(rows_all), transitions=per, skeleton=f"{len(rig.parents)} joints (cgspeed mb2)")


def show(title, s):
    print(title)
    for stage in ("positions", "rotations"):
        for part in ("all", "blend"):
            v = s[stage][part]
            if v is None:
                continue
            print(f"  {stage:9s} {part:5s}: max {v['max_mm']:9.3g} mm ({v['max_pct']:.3g} %), "
                  f"p95 {v['p95_mm']:9.3g} mm ({v['p95_pct']:.3g} %)  over {v['n']} bone-frames")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--offsets", type=int, default=4, help="request times per mocap transition")
    ap.add_argument("--mocap", type=pathlib.Path, default=FS.DEFAULT_MOCAP)
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "out")
    ap.add_argument("--skip-mocap", action="store_true")
    ap.add_argument("--quick", action="store_true", help="the built-in walk -> run only, at 2 request times (--skip-mocap)")
    args = ap.parse_args(argv)
    if args.quick:
        args.skip_mocap = True
    t0 = time.time()
    k = 2 if args.quick else 8
    res = dict(machine=machine(), builtin=builtin_suite(k))
    show(f"builtin walk -> run ({k} request times, crowdsync timing):", res["builtin"])
    if not args.skip_mocap:
        res["mocap"] = mocap_suite(args.mocap, args.offsets)
        show(f"foot-skating transitions on mb2 (14 transitions x {args.offsets} request times x 4 methods):",
             res["mocap"]["pooled"])
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bone_lengths.json").write_text(json.dumps(res, indent=1))
    print(f"wrote {args.out / 'bone_lengths.json'} in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
