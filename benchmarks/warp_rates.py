"""Time-warp rates dτ/dt of crowdsync over the foot-skating suite's transitions.

Every weighted slot of every frame of a transition's blend is one *slot-frame*; its rate
is the motion time its clip advanced per real second over the frame
(``baselines.warp_speed``: a clip played at its own pace has rate 1). A rate far from 1
is a crossfade that squeezes (> 1) or holds (< 1) a clip while it has weight, which drags
the blended feet. The transitions, clips, request times and crowdsync runs are those of
``benchmarks/foot_skating.py`` (imported, not copied): each transition at ``--offsets``
request times, the outgoing clip stopped when the incoming one joins (``--stop-at-request``
for the stop as written).

A slot-frame is *forced* when the step it falls in holds that slot (planning rule 2 or 3:
its element is enlarged to keep the support compatible); the target counts only the
others. The window of a run is the request to the last frame where more than one motion
(the stand included) has weight.

    python benchmarks/warp_rates.py [--quick] [--offsets K] [--only NAME ...]
        [--entry ENTRY] [--stop-at-request] [--lo 0.67] [--hi 1.5] [--mocap DIR]
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import baselines as B  # noqa: E402
import foot_skating as fs  # noqa: E402

from crowdsync._xla import machine  # noqa: E402

EPS_W = 1e-6  # a slot "has weight" above this


def slot_rates(pb, periods, frames) -> dict:
    """Rates of every weighted slot-frame of one playback over ``frames`` (an index array).

    Returns:
      ``dict(rate float[n], forced bool[n], clip int[n], fresh bool[n], time float[n])``;
      ``forced``/``fresh`` come from crowdsync's timeline (its steps' ``held`` and
      ``fresh``), all False for an engine baseline (it holds nothing).
    """
    speed = B.warp_speed(pb, periods)[frames]
    w = pb.weight[frames] > EPS_W
    f_i, s_i = np.nonzero(w)
    tl = pb.timeline
    if tl is not None:
        mid = tl.frame_time[frames] - 0.5 / tl.fps
        step = np.clip(np.searchsorted(tl.step_start, mid, side="right") - 1, 0, tl.num_steps - 1)
        held, fresh = tl.step_held[step][f_i, s_i], tl.step_fresh[step][f_i, s_i]
    else:
        held = fresh = np.zeros(f_i.shape, bool)
    return dict(rate=speed[f_i, s_i], forced=np.asarray(held, bool), clip=pb.clip[frames][f_i, s_i],
                fresh=np.asarray(fresh, bool), time=pb.frame_time[frames][f_i])


def blend_frames(pb, k0):
    """The frames of a run's rates: the request frame ``k0`` to the last frame where more than
    one motion (the stand included) has weight."""
    blend = B.blending_frames(pb)
    last = int(np.flatnonzero(blend)[-1]) if blend.any() else k0
    return np.arange(k0, max(last + 1, k0 + 1))


def run_rates(library, clips, tr, offsets, entry, mode, **kw):
    """Rates of every weighted slot-frame of one transition's crowdsync runs.

    Returns:
      list of dicts per run: ``t`` and :func:`slot_rates`' fields.
    """
    period = clips[tr.a].total if tr.a else clips["stand"].total
    periods = [c.total if c.cyclic else np.inf for c in library.clips]
    out = []
    for j in range(offsets):
        t = round(fs.LEAD + j * period / offsets, 4)  # the request times of foot_skating.run_transition
        pb, _, _ = fs.crowdsync_playback(library, tr, t, entry, mode, **kw)
        k0 = int(math.ceil(t * fs.FPS - 1e-6))
        out.append(dict(t=t, **slot_rates(pb, periods, blend_frames(pb, k0))))
    return out


def summary(rates, forced, lo, hi):
    free = rates[~forced]
    inside = (free >= lo) & (free <= hi)
    q = np.percentile(free, [0, 1, 5, 50, 95, 99, 100]) if free.size else [np.nan] * 7
    return dict(n=int(rates.size), forced=int(forced.sum()), free=int(free.size),
                inside=float(inside.mean()) if free.size else float("nan"),
                below=int((free < lo).sum()), above=int((free > hi).sum()), q=[float(x) for x in q])


def parser():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(fs.QUICK)}, one request time each")
    ap.add_argument("--offsets", type=int, default=None, help="request times per transition (default 4; 1 with --quick)")
    ap.add_argument("--only", nargs="+", default=None, help="transitions to run (names)")
    ap.add_argument("--entry", default=None, help="crowdsync's entry rule for cyclic incoming clips "
                    "(default: foot_skating's default)")
    ap.add_argument("--stop-at-request", dest="mode", action="store_const", const="stop_at_request",
                    default="stop_on_join", help="stop the outgoing clip at the request (default: on the join)")
    ap.add_argument("--join-vote", action="store_true", help="synchronize(join_vote=True): a joiner at a "
                    "step's start votes on that step")
    ap.add_argument("--lo", type=float, default=0.67, help="lowest rate counted as in range")
    ap.add_argument("--hi", type=float, default=1.5, help="highest rate counted as in range")
    ap.add_argument("--mocap", type=pathlib.Path, default=fs.DEFAULT_MOCAP, help="shared mocap folder")
    return ap


def main(argv=None):
    ap = parser()
    args = ap.parse_args(argv)
    offsets = fs.request_offsets(ap, args)
    entry = args.entry if args.entry is not None else fs.parser().get_default("entry")
    suite = fs.select(ap, args)
    library, clips, _ = fs.load_library(args.mocap, suite)
    lo, hi = args.lo, args.hi
    print(f"crowdsync time-warp rates dτ/dt of weighted slot-frames, {len(suite)} transitions x {offsets} "
          f"request times, {fs.FPS:g} fps, entry {entry!r}, {args.mode}, join_vote {args.join_vote}; in range: [{lo}, {hi}]; "
          f"forced: the slot is held by rule 2 or 3 in that step (not counted in the share)")
    print(f"{'transition':<18}{'slot-fr':>8}{'forced':>7}{'in range':>9}{'<lo':>5}{'>hi':>5}"
          f"{'min':>7}{'p1':>7}{'p5':>7}{'p50':>7}{'p95':>7}{'p99':>7}{'max':>7}")
    every_r, every_f, worst = [], [], []
    for tr in suite:
        runs = run_rates(library, clips, tr, offsets, entry, args.mode, join_vote=args.join_vote)
        r = np.concatenate([x["rate"] for x in runs])
        f = np.concatenate([x["forced"] for x in runs])
        every_r.append(r)
        every_f.append(f)
        s = summary(r, f, lo, hi)
        print(f"{tr.name:<18}{s['n']:>8}{s['forced']:>7}{100 * s['inside']:>8.1f}%{s['below']:>5}{s['above']:>5}" +
              "".join(f"{x:>7.2f}" for x in s["q"]))
        for x in runs:
            bad = ~x["forced"] & ((x["rate"] < lo) | (x["rate"] > hi))
            for i in np.flatnonzero(bad):
                worst.append((abs(math.log(max(x["rate"][i], 1e-3))), tr.name, x["t"], float(x["time"][i]),
                              library.clips[int(x["clip"][i])].name, float(x["rate"][i]), bool(x["fresh"][i])))
    r, f = np.concatenate(every_r), np.concatenate(every_f)
    s = summary(r, f, lo, hi)
    print(f"{'overall':<18}{s['n']:>8}{s['forced']:>7}{100 * s['inside']:>8.1f}%{s['below']:>5}{s['above']:>5}" +
          "".join(f"{x:>7.2f}" for x in s["q"]))
    worst.sort(reverse=True)
    if worst:
        print("\nfurthest from 1 (not forced): transition, request t, frame end time, clip, rate, joined in that step")
        for _, name, t, ft, clip, rate, fresh in worst[:12]:
            print(f"  {name:<18} t={t:<7} at {ft:7.3f} s  {clip:<12} {rate:7.3f}  {'fresh' if fresh else ''}")
    m = machine()
    print(f"\nmachine: {m.get('cpu', m) if isinstance(m, dict) else m}")
    return s


if __name__ == "__main__":
    main()
