"""Foot skating of real CMU transitions: crowdsync against three engine-style baselines.

Each transition of the suite is one character's schedule of starts and stops over real
captures (``/work/shared/mocap``), played by four methods that differ only in timing
(``benchmarks/baselines.py``): a naive crossfade, normalized-time sync (Unity blend
trees, Godot ``CYCLIC_MUTABLE``), marker sync (Unreal sync markers, EMotionFX sync
tracks) and crowdsync's :func:`crowdsync.synchronize`. The character is posed from the
clips' normalized poses on the common joint set and measured with the GMD foot-skating
ratio and the mean contact sliding speed.

**Clips.** Every take is read with :func:`crowdsync.read_bvh` and moved down by the
contact detector's floor estimate of the whole take, so every clip's floor is y = 0. Walks
and runs are cut to one cycle with :func:`crowdsync.extract_cycle` from a *right*-foot
strike (``foot="right"``: every loop starts at a right heel strike, the authoring
convention that normalized-time sync relies on; Unity asks for foot contacts at the same
normalized times), marked cyclic; the other clips are fixed segments (table
``SEGMENTS``), non-cyclic except the stand. Phases come from
:func:`crowdsync.detect_phases` with its default thresholds and ``floor=0``, poses are
normalized and reduced to :data:`crowdsync.COMMON_JOINTS`. The stand (the library's
neutral clip, which takes whatever weight the actions leave) is the quiet standing at the
end of 02_04 (3.25-4.0 s, one ``DS`` phase, joints moving 0.1 m/s on average), looped.

**Schedules.** The outgoing clip plays from t = 0 at full weight (fade-in 0). At the
request time t the transition's commands are given (fades 0.3 s): a *switch* stops the
outgoing clip and starts the incoming one at equal priority; a *layered* one-shot (jump,
kick) starts at priority 2 over the walk, which keeps playing, and stops itself at its
clip's end. Each transition is run at ``--offsets`` request times spread over the
outgoing clip's cycle, ``t = 2 s + j·C/K``, so the phase at which it is requested varies.
Timelines run 8 s at 60 fps; crowdsync uses its defaults (``entry="first"``, window 5).

**Measure.** World positions at 60 fps are resampled by the metric to 20 fps (GMD's
constants: contact below 5 cm on two consecutive frames, skating above 0.5 m/s,
5-interval mean). Height datum: y = 0, each clip's floor (see above), the same for all
four methods. The toes are measured. The window runs from the request to 0.5 s after
the last frame where, in any of the four methods, more than one motion (the stand
included) has weight; all four are measured on the same window. Root motion: each slot's
root velocity and turn rate are scaled by its time-warp speed dτ/dt before blending (a
clip played slower moves slower; ``baselines.pose``). ``crowdsync.animate`` as it stands
moves the root at the clips' own speeds whatever the warp; that variant is reported too
(``clip-speed root``), as it penalises every method that warps.

    python benchmarks/foot_skating.py [--quick] [--offsets K] [--out DIR] [--mocap DIR]

Writes ``DIR/foot_skating.json`` and ``DIR/foot_skating.png`` (default ``benchmarks/out``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import pathlib
import platform
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import crowdsync as cs  # noqa: E402
import baselines as B  # noqa: E402

DEFAULT_MOCAP = pathlib.Path(os.environ.get("CROWDSYNC_MOCAP", HERE.parents[1] / "shared" / "mocap"))
FPS = 60.0
DURATION = 8.0
FADE = 0.3
LEAD = 2.0
TAIL = 0.5
SLOTS = 2  # no transition of the suite plays more than two actions at once

# Cyclic gaits: (clip name, file, extract_cycle arguments).
CYCLES = {
    "walk02": ("cmu_mb2/02_01", {}),
    "run02": ("cmu_mb2/02_03", {}),
    "walk07": ("cmu_mb2/07_01", {}),
    "walk12": ("cmu_mb2/12_01", {}),
    "run09a": ("cmu_mb2/09_01", {}),
    # 09_02 is 130 frames: its last right strike starts a 4.5-frame contact run that the
    # default 0.04 s noise filter merges away; 0.03 s keeps it (the phases themselves are
    # detected with the defaults).
    "run09b": ("cmu_mb2/09_02", {"min_duration": 0.03}),
    "walk02amc": ("cmu_amc2bvh/02_01", {}),
}
# Segments: (clip name, file, start s, stop s, cyclic, what it is).
SEGMENTS = {
    "stand": ("cmu_mb2/02_04", 3.25, 4.0, True, "quiet standing after the jump and balance"),
    "jump": ("cmu_mb2/01_01", 1.2, 2.8, False, "first two-footed forward jump (0.7 m), from standing to standing"),
    "hop_left": ("cmu_mb2/49_03", 4.4, 5.8, False, "hops on the left foot"),
    "hop_right": ("cmu_mb2/49_03", 6.1, 7.6, False, "hops on the right foot"),
    "punch": ("cmu_mb2/02_05", 1.0, 2.5, False, "right-hand punches, both feet planted"),
    "kick": ("cmu_daz/135_04", 2.5, 3.8, False, "front kick with the right leg while stepping forward"),
}
MIRRORS = {"walk02m": "walk02"}


@dataclasses.dataclass(frozen=True)
class Transition:
    """One transition of the suite.

    Attributes:
      name: short name.
      what: description.
      kind: ``"switch"`` (stop ``a``, start ``b``), ``"layered"`` (``b`` at priority 2 over
        ``a``), ``"stop"`` (stop ``a``: the stand takes over), ``"start"`` (start ``b``
        from standing).
      a: the outgoing clip (None for ``start``).
      b: the incoming clip (None for ``stop``).
    """

    name: str
    what: str
    kind: str
    a: str | None
    b: str | None

    def clips(self):
        return [c for c in (self.a, self.b) if c is not None]

    def schedule(self, t: float, entry: str = "first"):
        """The commands for a request at ``t`` (``entry`` for cyclic incoming clips)."""
        walk = [cs.Start(0.0, 0, self.a, fade_in=0.0, fade_out=FADE)] if self.a else []
        e = entry if self.b in CYCLES or self.b in MIRRORS else "first"
        if self.kind == "switch":
            return walk + [cs.Stop(t, 0), cs.Start(t, 1, self.b, fade_in=FADE, fade_out=FADE, entry=e)]
        if self.kind == "layered":
            return walk + [cs.Start(t, 1, self.b, priority=2.0, fade_in=FADE, fade_out=FADE)]
        if self.kind == "stop":
            return walk + [cs.Stop(t, 0)]
        if self.kind == "start":
            return [cs.Start(t, 0, self.b, fade_in=FADE, fade_out=FADE, entry=e)]
        raise ValueError(f"kind: {self.kind!r}")


SUITE = (
    Transition("walk>run", "walk 02_01 to run 02_03 (subject 2)", "switch", "walk02", "run02"),
    Transition("run>walk", "run 02_03 to walk 02_01", "switch", "run02", "walk02"),
    Transition("walk>stand", "walk 02_01 stops; the stand (02_04) takes over", "stop", "walk02", None),
    Transition("stand>walk", "walk 02_01 starts from the stand", "start", None, "walk02"),
    Transition("walk>jump>walk", "forward jump 01_01 over walk 02_01 (priority 2), walk resumes", "layered",
               "walk02", "jump"),
    Transition("walk>hopL", "walk 02_01 to hops on the left foot (49_03)", "switch", "walk02", "hop_left"),
    Transition("walk>hopR", "walk 02_01 to hops on the right foot (49_03)", "switch", "walk02", "hop_right"),
    Transition("walk>walk-mirror", "walk 02_01 to its mirror (starts on the other foot)", "switch",
               "walk02", "walk02m"),
    Transition("walk>punch", "walk 02_01 to punches 02_05 (non-cyclic, feet planted)", "switch",
               "walk02", "punch"),
    Transition("walk+kick", "front kick 135_04 (Daz skeleton) over walk 02_01 (priority 2)", "layered",
               "walk02", "kick"),
    Transition("walk02>walk07", "walk of subject 2 (02_01) to subject 7 (07_01)", "switch", "walk02", "walk07"),
    Transition("walk07>walk12", "walk of subject 7 (07_01) to subject 12 (12_01)", "switch", "walk07", "walk12"),
    Transition("walk12>walk02", "walk of subject 12 (12_01) to subject 2 (02_01)", "switch", "walk12", "walk02"),
    Transition("run09a>run09b", "run 09_01 to run 09_02 (subject 9)", "switch", "run09a", "run09b"),
    Transition("run09b>run09a", "run 09_02 to run 09_01", "switch", "run09b", "run09a"),
    Transition("amc>mb2", "walk 02_01 of the amc2bvh conversion to the mb2 one (same take)", "switch",
               "walk02amc", "walk02"),
)
QUICK = ("walk>run", "run>walk", "walk>stand")


# --- clips ---------------------------------------------------------------------------------

def load_clips(mocap: pathlib.Path, names) -> tuple[dict, dict]:
    """The clips the names need (plus the stand), and a description of each."""
    names = set(names) | {"stand"}
    names |= {MIRRORS[n] for n in names if n in MIRRORS}
    takes, clips, info = {}, {}, {}

    def take(rel):
        if rel not in takes:
            path = mocap / f"{rel}.bvh"
            if not path.exists():
                raise SystemExit(f"missing clip {path} (set --mocap)")
            m = cs.read_bvh(path)
            takes[rel] = (B.on_floor(m), B.floor_of(m))
        return takes[rel]

    for n in sorted(names):
        if n in CYCLES:
            rel, kw = CYCLES[n]
            m, floor = take(rel)
            clips[n] = B.clip_from_motion(m, name=n, cyclic=True, cycle=True, cycle_kw=dict(foot="right", **kw))
            info[n] = dict(source=rel, cut="extract_cycle(foot='right'" + "".join(f", {k}={v}" for k, v in kw.items()) + ")",
                           floor_m=floor)
        elif n in SEGMENTS:
            rel, a, b, cyc, what = SEGMENTS[n]
            m, floor = take(rel)
            clips[n] = B.clip_from_motion(B.cut(m, a, b), name=n, cyclic=cyc)
            info[n] = dict(source=rel, cut=f"{a}-{b} s", what=what, floor_m=floor)
    for n, src in MIRRORS.items():
        if n in names:
            clips[n] = clips[src].mirrored(name=n)
            info[n] = dict(info[src], cut=info[src]["cut"] + ", mirrored")
    for n, c in clips.items():
        info[n].update(cyclic=c.cyclic, phases=[cs.Phase(int(p)).name for p in c.phases],
                       durations=[round(float(d), 4) for d in c.durations], tau0=round(c.tau0, 4),
                       leg_length_m=round(c.poses.leg_length, 4),
                       markers=[("L" if x == B.LEFT_DOWN else "R") + f"@{t:.3f}"
                                for x, t in zip(*(lambda m: (m.names, m.times))(B.foot_markers(c)))])
    return clips, info


# --- running ----------------------------------------------------------------------------------

def join_info(tl: cs.Timeline, sched, periods, frames: slice) -> dict | None:
    """How crowdsync joined the transition's incoming start (None if there is none).

    ``kind``: ``"same support"`` (in the step it joined, the incoming clip shows the same
    phase as the outgoing one), ``"shifted"`` (a different but compatible phase: a single
    support against a double support or a flight, so the two gaits are an element
    apart), ``"outgoing faded"`` (the outgoing clip's activation had already reached 0:
    the stand filled the gap), ``"alone"`` (nothing else playing), ``"never"``.
    ``max_speed`` is the incoming clip's largest time-warp speed dτ/dt while it has weight
    in the window.
    """
    idx = [i for i, c in enumerate(sched) if isinstance(c, cs.Start) and c.t > 0]
    if not idx:
        return None
    res = next(r for r in tl.commands if r.index == idx[-1])
    if res.join_time is None:
        return dict(kind="never", old=None, new=None, progress=None, max_speed=None)
    slot = sched[idx[-1]].slot
    s = int(np.searchsorted(tl.step_start, res.join_time + 1e-9) - 1)  # the step it joined in
    new = cs.Phase(int(tl.step_phase[s, slot])).name
    others = [a for a in range(tl.slots) if a != slot and tl.step_clip[s, a] >= 0]
    k = min(int(round(res.join_time * tl.fps)), tl.activation.shape[0] - 1)
    live = [a for a in others if tl.activation[k, a] > 0]
    k_req = min(int(math.ceil(res.command.t * tl.fps - 1e-6)), tl.activation.shape[0] - 1)
    before = [a for a in range(tl.slots) if a != slot and tl.activation[k_req, a] > 0]
    if not before:
        kind, old = "alone", None
    elif not live:
        kind = "outgoing faded"
        old = cs.Phase(int(tl.step_phase[s, others[0]])).name if others else None
    else:
        old = cs.Phase(int(tl.step_phase[s, live[0]])).name
        kind = "same support" if old == new else "shifted"
    pb = B.Playback("crowdsync", tl.fps, tl.frame_time, tl.clip, tl.motion_time, tl.weight,
                    tl.activation, tl.neutral, None, ())
    speed = B.warp_speed(pb, periods)[frames, slot][tl.weight[frames, slot] > 0]
    return dict(kind=kind, old=old, new=new, progress=float(tl.step_join_offset[s, slot]),
                max_speed=float(speed.max()) if speed.size else None)


def run_transition(tr: Transition, library, poses, clips, offsets: int, entry: str = "first"):
    """All methods on one transition at ``offsets`` request times."""
    period = clips[tr.a].total if tr.a else clips["stand"].total
    scale = clips[tr.a or tr.b].poses.leg_length
    periods = [c.total if c.cyclic else np.inf for c in library.clips]
    runs = []
    for j in range(offsets):
        t = round(LEAD + j * period / offsets, 4)
        sched = tr.schedule(t, entry)
        pbs = B.play_all(library, sched, duration=DURATION, fps=FPS, slots=SLOTS)
        k0 = int(math.ceil(t * FPS - 1e-6))
        last = max(int(np.flatnonzero(B.blending_frames(pb))[-1]) if B.blending_frames(pb).any() else k0
                   for pb in pbs.values())
        k1 = min(pbs["naive"].clip.shape[0], last + 1 + int(round(TAIL * FPS)))
        frames = slice(k0, k1)
        run = dict(t=t, window_s=[k0 / FPS, k1 / FPS], clipped=k1 >= pbs["naive"].clip.shape[0])
        for m, pb in pbs.items():
            pos = B.pose(pb, poses, library, scale=scale)
            run[m] = B.measure(pos, FPS, frames=frames)
            pos_raw = B.pose(pb, poses, library, scale=scale, warp_root=False)
            run[m]["clip_speed_root"] = B.measure(pos_raw, FPS, frames=frames)
        cs_pb = pbs["crowdsync"]
        starts = [i for i, c in enumerate(sched) if isinstance(c, cs.Start)]
        run["crowdsync"]["delays"] = [cs_pb.delays[n] for n, i in enumerate(starts) if sched[i].t > 0]
        tl = cs_pb.timeline
        run["crowdsync"]["dropped"] = [r.reason for r in tl.commands if isinstance(r.command, cs.Start) and r.dropped]
        run["crowdsync"]["join"] = join_info(tl, sched, periods, frames)
        run["neutral_peak"] = {m: float(pb.neutral[frames].max()) for m, pb in pbs.items()}
        runs.append(run)
    return dict(name=tr.name, what=tr.what, kind=tr.kind, a=tr.a, b=tr.b, scale_m=round(scale, 4),
                runs=runs, pooled={m: pool([r[m] for r in runs]) for m in B.METHODS},
                pooled_clip_speed_root={m: pool([r[m]["clip_speed_root"] for r in runs]) for m in B.METHODS},
                delays=[d for r in runs for d in r["crowdsync"]["delays"]])


def pool(rows):
    """Pooled ratio (skating intervals over intervals) and contact-weighted sliding speed."""
    sk = sum(r["skating"] for r in rows)
    n = sum(r["intervals"] for r in rows)
    c = sum(r["contact"] for r in rows)
    sp = sum(r["speed"] * r["contact"] for r in rows if r["contact"] > 0)
    return dict(ratio=sk / n if n else float("nan"), speed=sp / c if c else float("nan"),
                skating=sk, intervals=n, contact=c)


# --- reporting --------------------------------------------------------------------------------

def table(results, overall, key="pooled"):
    head = f"{'transition':<18}" + "".join(f"{m:>11}" for m in B.METHODS) + " |" + \
        "".join(f"{m:>11}" for m in B.METHODS) + "  crowdsync delays (s)"
    lines = [f"{'':<18}{'skating ratio (GMD, 20 fps)':^44} |{'sliding speed (cm/s)':^44}", head]
    for r in results:
        p = r[key]
        d = [x for x in r["delays"] if x is not None]
        dl = f"  mean {np.mean(d):.3f} max {np.max(d):.3f}" if d else ""
        nd = sum(1 for x in r["delays"] if x is None)
        if nd:
            dl += f" ({nd} never joined)"
        lines.append(f"{r['name']:<18}" + "".join(f"{p[m]['ratio']:>11.3f}" for m in B.METHODS) + " |" +
                     "".join(f"{p[m]['speed']:>11.1f}" for m in B.METHODS) + dl)
    lines.append(f"{'overall':<18}" + "".join(f"{overall[m]['ratio']:>11.3f}" for m in B.METHODS) + " |" +
                 "".join(f"{overall[m]['speed']:>11.1f}" for m in B.METHODS))
    return "\n".join(lines)


def plot(results, overall, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = [r["name"] for r in results] + ["overall"]
    fig, axes = plt.subplots(2, 1, figsize=(max(8, 0.9 * len(names) + 2), 7), sharex=True)
    x = np.arange(len(names))
    wdt = 0.8 / len(B.METHODS)
    for i, m in enumerate(B.METHODS):
        ratio = [r["pooled"][m]["ratio"] for r in results] + [overall[m]["ratio"]]
        speed = [r["pooled"][m]["speed"] for r in results] + [overall[m]["speed"]]
        axes[0].bar(x + (i - 1.5) * wdt, ratio, wdt, label=m)
        axes[1].bar(x + (i - 1.5) * wdt, speed, wdt, label=m)
    axes[0].set_ylabel("skating ratio (GMD, 20 fps)")
    axes[1].set_ylabel("contact sliding speed (cm/s)")
    axes[0].legend(ncol=4, fontsize=8)
    axes[1].set_xticks(x)
    axes[1].set_xticklabels(names, rotation=40, ha="right", fontsize=8)
    fig.suptitle(f"Foot skating of CMU transitions ({FPS:g} fps timelines, metric at 20 fps, floor y = 0)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def machine() -> dict:
    cpu = platform.processor() or "?"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import jax
    return dict(cpu=cpu, cores=os.cpu_count(), python=platform.python_version(), jax=jax.__version__)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}, one request time each")
    ap.add_argument("--offsets", type=int, default=None, help="request times per transition (default 4; 1 with --quick)")
    ap.add_argument("--only", nargs="+", default=None, help="transitions to run (names)")
    ap.add_argument("--entry", choices=("first", "best"), default="first",
                    help="crowdsync's entry rule for cyclic incoming clips (default: the paper's 'first')")
    ap.add_argument("--mocap", type=pathlib.Path, default=DEFAULT_MOCAP, help="shared mocap folder")
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "out", help="output folder")
    args = ap.parse_args(argv)
    offsets = args.offsets if args.offsets is not None else (1 if args.quick else 4)
    if offsets < 1:
        ap.error(f"--offsets: {offsets} must be >= 1")
    wanted = args.only or (QUICK if args.quick else [t.name for t in SUITE])
    unknown = [n for n in wanted if n not in {t.name for t in SUITE}]
    if unknown:
        ap.error(f"--only: unknown transition {unknown[0]!r}")
    suite = [t for t in SUITE if t.name in wanted]

    t_start = time.perf_counter()
    clips, info = load_clips(args.mocap, [c for t in suite for c in t.clips()])
    names = ["stand"] + sorted(n for n in clips if n != "stand")
    library = cs.ClipLibrary([clips[n] for n in names], capacity=len(names), neutral="stand")
    poses = B.make_poses(library)
    t_load = time.perf_counter() - t_start

    results = []
    for tr in suite:
        t0 = time.perf_counter()
        results.append(run_transition(tr, library, poses, clips, offsets, args.entry))
        print(f"  {tr.name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    overall = {m: pool([run[m] for r in results for run in r["runs"]]) for m in B.METHODS}
    overall_raw = {m: pool([run[m]["clip_speed_root"] for r in results for run in r["runs"]]) for m in B.METHODS}
    elapsed = time.perf_counter() - t_start

    ratio = {m: overall[m]["ratio"] for m in B.METHODS}
    targets = dict(
        half_of_naive=bool(ratio["crowdsync"] <= 0.5 * ratio["naive"]),
        below_normalized=bool(ratio["crowdsync"] < ratio["normalized"]),
        below_marker=bool(ratio["crowdsync"] < ratio["marker"]))
    delays = [d for r in results for d in r["delays"]]
    joined = [d for d in delays if d is not None]
    by_join = {}
    for r in results:
        for run in r["runs"]:
            j = run["crowdsync"]["join"]
            by_join.setdefault(j["kind"] if j else "no start", []).append(run)
    by_join = {k: dict(runs=len(v), **{m: pool([run[m] for run in v]) for m in B.METHODS})
               for k, v in sorted(by_join.items())}

    print(f"Foot skating, {len(suite)} transitions x {offsets} request times; timelines {FPS:g} fps, "
          f"metric at 20 fps (GMD), height datum y = 0 (each clip's floor), toes measured")
    print(table(results, overall))
    print("\nclip-speed root (crowdsync.animate as is: root at the clips' own speeds, whatever the warp):")
    print(table(results, overall_raw, key="pooled_clip_speed_root"))
    print(f"\ncrowdsync start delays: {len(joined)} joined, mean {np.mean(joined):.3f} s, max "
          f"{np.max(joined):.3f} s; {len(delays) - len(joined)} never joined" if joined else "")
    print("\nby how crowdsync joined the incoming clip (pooled skating ratio of every method on those runs):")
    for k, v in by_join.items():
        print(f"  {k:<15} {v['runs']:>3} runs  " + "  ".join(f"{m} {v[m]['ratio']:.3f}" for m in B.METHODS))
    print(f"targets: crowdsync ratio <= half of naive: {targets['half_of_naive']}; below normalized: "
          f"{targets['below_normalized']}; below marker: {targets['below_marker']}")
    print(f"run time {elapsed:.1f} s (clips {t_load:.1f} s)")

    args.out.mkdir(parents=True, exist_ok=True)
    doc = dict(
        benchmark="foot_skating", suite=[t.name for t in suite], offsets=offsets,
        config=dict(timeline_fps=FPS, metric_fps=20.0, duration_s=DURATION, fade_s=FADE, lead_s=LEAD,
                    tail_s=TAIL, slots=SLOTS, height_datum="y = 0: each clip's floor (contact floor "
                    "estimate of its whole take) moved to 0 before normalization; same for all methods",
                    measured_joints="toes (common joint set)", root="warp-aware (velocity x dtau/dt)",
                    crowdsync=dict(entry=args.entry, window=5, max_start_delay=16)),
        clips=info, transitions=results, overall=overall, overall_clip_speed_root=overall_raw,
        targets=targets, by_crowdsync_join=by_join, crowdsync_delays=dict(joined=len(joined), never=len(delays) - len(joined),
                                               mean=float(np.mean(joined)) if joined else None,
                                               max=float(np.max(joined)) if joined else None),
        run_time_s=elapsed, load_time_s=t_load, machine=machine())
    (args.out / "foot_skating.json").write_text(json.dumps(doc, indent=1, default=float))
    plot(results, overall, args.out / "foot_skating.png")
    print(f"wrote {args.out / 'foot_skating.json'} and {args.out / 'foot_skating.png'}")
    return doc


if __name__ == "__main__":
    main()
