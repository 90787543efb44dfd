"""Time-warp rates dτ/dt of crowdsync over the foot-skating suite's transitions.

Every weighted slot of every frame of a transition's blend is one *slot-frame*; its rate
is the motion time its clip advanced per real second over the frame
(``baselines.warp_speed``: a clip played at its own pace has rate 1). A rate far from 1
is a crossfade that squeezes (> 1) or holds (< 1) a clip while it has weight, which drags
the blended feet. The transitions, clips, request times and crowdsync runs are those of
``benchmarks/foot_skating.py`` (imported, not copied): each transition at ``--offsets``
request times, the outgoing clip stopped when the incoming one joins (``--stop-at-request``
for the stop as written).

A slot-frame is *forced* (held) when the step it falls in holds that slot (planning rule
2 or 3, or a join's hold under ``join_rate``: its element is enlarged over several steps);
the in-range share counts only the others (the share with them is printed too). The
window of a run is the request to the last frame where more than one motion (the stand
included) has weight. The last line gives, with the options run (by default the
library's defaults), the in-range share, the max and min over every slot-frame (held ones
included) and the held slot-frames.

    python benchmarks/warp_rates.py [--quick] [--offsets K] [--only NAME ...]
        [--entry ENTRY] [--stop-at-request] [--join-vote] [--join-rate R|none]
        [--lo 0.67] [--hi 1.5] [--mocap DIR]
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
    """Counts and quantiles of one set of slot-frames.

    ``inside`` (also ``in_range_share``): the share of the slot-frames not forced within
    ``[lo, hi]``; ``in_range_share_all``: the share of all of them; ``max``, ``min``: over all
    of them (held ones included); ``held``: the forced (held) slot-frames, ``held_max``,
    ``held_min`` their extremes; ``q``: quantiles
    0, 1, 5, 50, 95, 99, 100 of the ones not forced.
    """
    free = rates[~forced]
    inside = (free >= lo) & (free <= hi)
    q = np.percentile(free, [0, 1, 5, 50, 95, 99, 100]) if free.size else [np.nan] * 7
    share = float(inside.mean()) if free.size else float("nan")
    every = (rates >= lo) & (rates <= hi)
    return dict(n=int(rates.size), forced=int(forced.sum()), free=int(free.size),
                inside=share, in_range_share=share,
                in_range_share_all=float(every.mean()) if rates.size else float("nan"),
                max=float(rates.max()) if rates.size else float("nan"),
                min=float(rates.min()) if rates.size else float("nan"), held=int(forced.sum()),
                held_max=float(rates[forced].max()) if forced.any() else float("nan"),
                held_min=float(rates[forced].min()) if forced.any() else float("nan"),
                below=int((free < lo).sum()), above=int((free > hi).sum()), q=[float(x) for x in q])


def join_rate_arg(text: str):
    """``--join-rate``: a number, ``none`` (no limit) or ``default`` (the library's)."""
    if text.lower() == "default":
        return "default"
    return None if text.lower() == "none" else float(text)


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
    ap.add_argument("--join-rate", type=join_rate_arg, default="default",
                    help="synchronize(join_rate=R): the fastest a joiner plays the step it joins at its start "
                         "(a longer entry element is held); 'none': no limit (default: the library's)")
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
    sync_kw = dict(join_vote=args.join_vote)
    if args.join_rate != "default":
        sync_kw["join_rate"] = args.join_rate
    rate_name = repr(sync_kw.get("join_rate", "default"))
    print(f"crowdsync time-warp rates dτ/dt of weighted slot-frames, {len(suite)} transitions x {offsets} "
          f"request times, {fs.FPS:g} fps, entry {entry!r}, {args.mode}, join_vote {args.join_vote}, join_rate "
          f"{rate_name}; in range: [{lo}, {hi}]; forced: the slot is held in that step (rules 2-3 or a join's "
          f"hold; not counted in the share)")
    print(f"{'transition':<18}{'slot-fr':>8}{'forced':>7}{'in range':>9}{'<lo':>5}{'>hi':>5}"
          f"{'min':>7}{'p1':>7}{'p5':>7}{'p50':>7}{'p95':>7}{'p99':>7}{'max':>7}")
    every_r, every_f, worst = [], [], []
    for tr in suite:
        runs = run_rates(library, clips, tr, offsets, entry, args.mode, **sync_kw)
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
    print(f"\nsuite ({len(suite)} transitions x {offsets}): in range [{lo}, {hi}] {100 * s['in_range_share']:.1f} % of "
          f"{s['free']} slot-frames not held ({100 * s['in_range_share_all']:.1f} % of all {s['n']}); max "
          f"{s['max']:.2f}, min {s['min']:.2f} (held included); held slot-frames {s['held']} "
          f"(rates {s['held_min']:.2f} to {s['held_max']:.2f})")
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
