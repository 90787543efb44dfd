"""Foot skating of real CMU transitions: crowdsync against three engine-style baselines.

Each transition of the suite is one character's schedule of starts and stops over real
captures (``/work/shared/mocap``), played by four methods that differ only in timing
(``benchmarks/baselines.py``): a naive crossfade, normalized-time sync (Unity blend
trees, Godot ``CYCLIC_MUTABLE``), marker sync (Unreal sync markers, EMotionFX sync
tracks) and crowdsync's :func:`crowdsync.synchronize`. Every method poses the character
with the same rotation blend, the one every exported file comes from
(:func:`crowdsync.pose.pose_frames`: local joint rotations blended, forward kinematics, bones
at their rest lengths), on the common joint set (``baselines.make_rig``: each transition on
the skeleton of its first clip, the character whose leg length is the scale, every other
clip's rotations fitted to its own joints and played on that skeleton), and is measured
with the GMD foot-skating ratio and the mean contact sliding speed.

**Clips.** Every take is read with :func:`crowdsync.motion.read_bvh` and moved down by the
contact detector's floor estimate of the whole take, so every clip's floor is y = 0. Walks
and runs are cut to one cycle with :func:`crowdsync.motion.extract_cycle` from a *right*-foot
strike (``foot="right"``: every loop starts at a right heel strike, the authoring
convention that normalized-time sync relies on; Unity asks for foot contacts at the same
normalized times), marked cyclic; the other clips are fixed segments (table
``SEGMENTS``), non-cyclic except the stand. Phases come from
:func:`crowdsync.motion.detect_phases` with its default thresholds and ``floor=0``, poses are
normalized and reduced to :data:`crowdsync.pose.COMMON_JOINTS`. The stand (the library's
neutral clip, which takes whatever weight the actions leave) is the quiet standing at the
end of 02_04 (3.25-4.0 s, one ``DS`` phase, joints moving 0.1 m/s on average), looped.

**Schedules.** The outgoing clip plays from t = 0 at full weight (fade-in 0). At the
request time t the transition's commands are given (fades 0.3 s): a *switch* stops the
outgoing clip and starts the incoming one at equal priority; a *layered* one-shot (jump,
kick) starts at priority 2 over the walk, which keeps playing, and stops itself at its
clip's end. Each transition is run at ``--offsets`` request times spread over the
outgoing clip's cycle, ``t = 2 s + j·C/K``, so the phase at which it is requested varies.
Timelines run 8 s at 60 fps; crowdsync uses its defaults (``entry="same"``, window 5;
``--entry first|best``; ``--join-vote``: its ``join_vote`` option).

**When a switch stops the outgoing clip.** The baselines join every start at once, so
their stop is at the request, which is also the join. crowdsync may delay a join until it
can synchronize; two modes place its stop (both are always run and reported; the flag
picks the primary one, the ``crowdsync`` entries of the JSON, the targets and the plot's
order):

- ``--stop-on-join`` (default): what a game does with the crowd engine's ``joined``
  report: stop the old action once the new one has joined. A first synchronize leaves
  the outgoing clip playing and reads the incoming start's ``join_time``; the stop is
  moved there and the schedule synchronized again (same join, checked). A start that can
  never join while the outgoing clip plays (a one-element hop on one foot against a walk:
  the window always holds the other foot) falls back to the stop at the request, as a
  game would have to (``fallback``). So every method stops the outgoing clip when the
  incoming one joins: the fair comparison.
- ``--stop-at-request``: the stop as written, at the request; a delayed join leaves a gap
  that the stand fills.

**Counterfactual ``cs:same``** (always run, never primary): stop on join, and the incoming
cyclic clip entered at the element whose next four phases equal the outgoing clip's most
often from the element it shows at the request (so a walk joins a walk in the same
support, at once, mid-step). The library's ``entry`` rules cannot ask for that (``first``
takes element 0, ``best`` the first element that is merely compatible, which a single
support against a double support is), so it is emulated with rotated copies of each
cyclic clip (``name@k``: the same motion, its sequence starting at element ``k``) entered
with ``entry="first"``. It measures what a same-support entry rule would buy; it is not a
method of the library.

**Measure.** World positions at 60 fps are resampled by the metric to 20 fps (GMD's
constants: contact below 5 cm on two consecutive frames, skating above 0.5 m/s,
5-interval mean). Height datum: y = 0, each clip's floor (see above), the same for all
methods. The toes are measured. The window runs from the request to 0.5 s after the last
frame where, in any method or mode, more than one motion (the stand included) has
weight; every method and mode is measured on the same window. Root motion: each slot's
root velocity and turn rate are scaled by its time-warp speed dτ/dt before blending (a
clip played slower moves slower; the rotation stage does it from the motion-time
increments, ``baselines.pose``); the ablation with the root on the path of the clips' own
speeds (given to the stage as ``root_xz``/``heading``) is in the JSON.
Every 20 fps interval is also put in one frame category by what its frames blend
(``blend, other phase``: two actions with weight whose support phases differ; ``blend,
same phase``; ``with the stand``; ``one motion``), per method, so the skating can be
traced to shifted steps.

**The constraint stage** (:func:`crowdsync.pose.constrain_clip`, the same parameters for every
method): each method's posed character also goes through the support constraints after
blending. The baselines' locks come from contacts detected on their own blended pose (what
an engine without phase synchronization can do), by two rules, both reported (the targets
take the better baseline figure of each cell): the stage's own
(:func:`crowdsync.pose.contact_support`, about 17 cm and 1.1 m/s: loose, which flatters them)
and an engine-like one (``baselines.engine_contacts``: 4 cm and 15 cm/s to land, 6 cm and
30 cm/s to lift);
crowdsync's from its synchronized support (``Timeline.support``), contacts filling in
where the support is ``FL`` and (as ``"union"``) on frames where the neutral stand is blended
in, since the stand is not part of the synchronized support (``--no-stand-contacts``: only
where it is ``FL``; ``--lock NAME=VALUE``: other ``ConstraintParams``, for every method)
(``crowdsync U``: any foot the support or the contacts plant;
``cs:same``: the counterfactual timing with the support lock). Reported per method and per
group (gait switches: cycle to cycle; one-shots: layered, or a switch to a non-cyclic clip;
stand transitions), raw and with the stage: GMD at y = 0 and at the window datum (the
lowest toe in the window), the locked toe's slide (cm/s; raw: the same frames before the
stage), every release's gap (what the ease-out gives back: mean, p95, count above 5 cm, so a
lock that pins a foot far from its pose cannot hide), IK misses (locked foot-frames more
than 2 cm short), lengthened legs, the root's drift from its intended trajectory, the
ease-out lag (a released foot's distance from its blended one while the lock still has
weight: mean, p95), and what a lock does to the knees, raw and with the stage: the share of
leg-frames with the knee above 178 deg (``straight_knee_share``) and with the knee more
than 5 mm behind the hip-ankle line (``hyperextension_share``). ``rates``: per method and
group, the time-warp rates dτ/dt of the blended slot-frames (``warp_rates.slot_rates``):
the share within [0.67, 1.5], the extremes, and the slot-frames the rules hold (outside
both).

**Measured** (library defaults: the root within 5 cm of its track, hip and knee terms, the
lock waiting for the foot to come down, ``join_rate=1.5``; 64 runs, 2-core machine at load
about 5.5, 82.2 s; GMD at y = 0 / window datum; pops: release gaps above 5 cm; IK misses;
drift mean / max; the baselines' lock by the stage's contact rule, the better of the two
rules in every cell):

================== ============= ============= ============= ============= ==== ====== =============
method             gait switches one-shots     stand         overall       pops IK     drift (cm)
================== ============= ============= ============= ============= ==== ====== =============
naive + lock       0.057 / 0.161 0.010 / 0.025 0.075 / 0.075 0.031 / 0.076 72   2.48 % 3.3 / 5.0
normalized + lock  0.024 / 0.100 0.010 / 0.025 0.075 / 0.075 0.020 / 0.055 72   1.40 % 3.4 / 5.0
marker + lock      0.020 / 0.089 0.010 / 0.025 0.075 / 0.075 0.019 / 0.051 69   0.65 % 3.4 / 5.0
crowdsync + lock   0.007 / 0.063 0.004 / 0.010 0.050 / 0.050 0.009 / 0.031 55   0.85 % 3.4 / 5.0
crowdsync raw      0.033 / 0.117 0.139 / 0.154 0.200 / 0.200 0.107 / 0.145
================== ============= ============= ============= ============= ==== ====== =============

Met: crowdsync + lock 0.48x / 0.61x the best baseline + lock (marker; target 0.8x), root
drift max 5.0 cm (target 5.5), IK misses 0.85 % (2 %), straight knees 1.8 % raw to 0.2 %
locked (at most 5 points up). Not met: raw crowdsync 1.09x the best raw baseline (0.098,
marker); 55 release pops above 5 cm, 23 in gait switches (targets 15 and 0);
hyperextension 0.5 % raw to 1.2 % (target no more than raw; every counted leg-frame has its
knee bent below 150 deg: :data:`BENT_DEG`); dτ/dt within [0.67, 1.5] on 93.7 % of blended
slot-frames, max 2.27 (target 99 %, at most 2). Raw, the one-shots are what loses (0.139
against 0.096: the jump, hops and punch join late or are held); locked, crowdsync wins
every group. Ease-out lag p95 26.8 cm; see ``benchmarks/README.md``.

    python benchmarks/foot_skating.py [--quick] [--offsets K] [--entry first|best|same] [--join-vote]
        [--lock NAME=VALUE ...] [--no-stand-contacts] [--datum floor|window]
        [--stop-on-join | --stop-at-request] [--only NAME ...] [--out DIR] [--mocap DIR]

Writes ``DIR/foot_skating.json`` and ``DIR/foot_skating.png`` (default ``benchmarks/out``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import pathlib
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import baselines as B  # noqa: E402
from _data import missing_clip  # noqa: E402

import crowdsync as cs  # noqa: E402
from crowdsync._xla import machine  # noqa: E402
from crowdsync.pose._positions import COMMON_PARENTS  # noqa: E402

DEFAULT_MOCAP = pathlib.Path(os.environ.get("CROWDSYNC_MOCAP", HERE.parents[1] / "shared" / "mocap"))
FPS = 60.0
DURATION = 8.0
FADE = 0.3
LEAD = 2.0
TAIL = 0.5
SLOTS = 2  # no transition of the suite plays more than two actions at once
FLOOR = 0.0  # height datum of the metric (--datum window: None, the lowest toe in the window)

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

    def schedule(self, t: float, entry: str = "first", stop="request"):
        """The commands for a request at ``t`` (``entry`` for cyclic incoming clips).

        ``stop`` places a switch's stop of the outgoing clip: ``"request"`` at ``t``, a
        number at that time, None nowhere (the outgoing clip keeps playing).
        """
        walk = [cs.Start(0.0, 0, self.a, fade_in=0.0, fade_out=FADE)] if self.a else []
        e = entry if self.b in CYCLES or self.b in MIRRORS else "first"
        if self.kind == "switch":
            stops = [] if stop is None else [cs.Stop(t if stop == "request" else float(stop), 0)]
            return walk + stops + [cs.Start(t, 1, self.b, fade_in=FADE, fade_out=FADE, entry=e)]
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
                raise missing_clip(path)
            m = cs.motion.read_bvh(path)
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

BASELINES = tuple(m for m in B.METHODS if m != "crowdsync")
MODES = ("stop_on_join", "stop_at_request")
"""How a switch's outgoing clip is stopped for crowdsync (module docstring)."""
SAME = "same_support_entry"
"""The counterfactual variant (module docstring): stop on join, same-support entry."""
VARIANTS = MODES + (SAME,)
LABEL = {"stop_on_join": "cs:join", "stop_at_request": "cs:request", SAME: "cs:same"}
CATEGORIES = ("blend, other phase", "blend, same phase", "with the stand", "one motion")


def rotated(clip: cs.Clip, k: int) -> cs.Clip:
    """A cyclic clip whose sequence starts at element ``k`` (the same motion: ``name@k``)."""
    return dataclasses.replace(clip, name=f"{clip.name}@{k}", phases=np.roll(clip.phases, -k),
                               durations=np.roll(clip.durations, -k),
                               tau0=float(clip.tau0 + np.sum(clip.durations[:k])))


def load_library(mocap: pathlib.Path, suite):
    """The suite's clip library (the stand first: the neutral clip; then the clips by name,
    then the rotations :func:`rotated` of every cyclic gait), its clips and their info."""
    clips, info = load_clips(mocap, [c for t in suite for c in t.clips()])
    names = ["stand"] + sorted(n for n in clips if n != "stand")
    rots = [rotated(clips[n], k) for n in names[1:] if clips[n].cyclic for k in range(1, len(clips[n].phases))]
    every = [clips[n] for n in names] + rots
    return cs.ClipLibrary(every, capacity=len(every), neutral="stand"), clips, info


def incoming(tl: cs.Timeline, sched):
    """The CommandResult of the transition's incoming start (the last start after t = 0), or None."""
    idx = [i for i, c in enumerate(sched) if isinstance(c, cs.Start) and c.t > 0]
    return next(r for r in tl.commands if r.index == idx[-1]) if idx else None


def same_support_rotation(library, tr: Transition, t: float, **kw) -> int:
    """The rotation ``k`` of the incoming cycle whose next 4 phases equal the outgoing clip's
    most often, from the element the outgoing clip shows at the request (ties: smallest)."""
    alone = B.crowdsync_timing(library, [cs.Start(0.0, 0, tr.a, fade_in=0.0, fade_out=FADE)],
                               duration=DURATION, fps=FPS, slots=SLOTS, **kw).timeline
    te = math.ceil(t * FPS - 1e-6) / FPS
    s = int(np.searchsorted(alone.step_start, te + 1e-9) - 1)
    e = int(alone.step_element[s, 0])
    po, pi = library[tr.a].phases, library[tr.b].phases
    score = lambda k: sum(int(pi[(k + i) % len(pi)] == po[(e + i) % len(po)]) for i in range(4))  # noqa: E731
    return max(range(len(pi)), key=lambda k: (score(k), -k))


def crowdsync_playback(library, tr: Transition, t: float, entry: str, mode: str, **kw):
    """crowdsync on one request of a transition, the outgoing clip stopped as ``mode`` says.

    ``stop_at_request``: the stop is given with the request (the schedule as written).
    ``stop_on_join``: the outgoing clip is stopped when the incoming one has joined (what
    a game does with the engine's ``joined`` report). A first :func:`crowdsync.synchronize`
    leaves the outgoing clip playing (all the game has until the engine reports the join)
    and reads the incoming start's ``join_time``; the stop is moved there and the schedule
    synchronized again. Everything before the stop is the same in both runs, so the second
    one joins at the same time (``consistent``). A stop placed at a frame-aligned join
    takes effect in the join's own frame, one frame before a game could react. A start
    that never joins while the outgoing clip plays (``fallback``: a one-element hop on one
    foot against a walk) would leave the game on the old clip: its stop stays at the
    request. ``same_support_entry``: ``stop_on_join`` with the incoming cyclic clip rotated
    by :func:`same_support_rotation` (the counterfactual of the module docstring). Only
    switches have a stop to move (and a cyclic incoming clip to rotate); every other
    transition is the same in all modes. ``kw`` go to :func:`crowdsync.synchronize`.

    Returns:
      ``(Playback, schedule, info)``, ``info = dict(stop_s, fallback, consistent, probe_join_s,
      rotation)``.
    """
    rotation = 0
    if mode == SAME and tr.kind == "switch" and library[tr.b].cyclic:
        rotation = same_support_rotation(library, tr, t, **kw)
        if rotation:
            tr = dataclasses.replace(tr, b=f"{tr.b}@{rotation}")
    sched = tr.schedule(t, entry)
    info = dict(stop_s=t if tr.kind in ("switch", "stop") else None, fallback=None, consistent=True,
                probe_join_s=None, rotation=rotation)
    if mode in ("stop_on_join", SAME) and tr.kind == "switch":
        probe_sched = tr.schedule(t, entry, stop=None)
        probe = B.crowdsync_timing(library, probe_sched, duration=DURATION, fps=FPS, slots=SLOTS, **kw).timeline
        res = incoming(probe, probe_sched)
        if res.join_time is None:
            info["fallback"] = f"never joins while the outgoing clip plays ({res.reason})"
        else:
            sched = tr.schedule(t, entry, stop=res.join_time)
            info.update(stop_s=float(res.join_time), probe_join_s=float(res.join_time))
    pb = B.crowdsync_timing(library, sched, duration=DURATION, fps=FPS, slots=SLOTS, **kw)
    if info["probe_join_s"] is not None:
        got = incoming(pb.timeline, sched).join_time
        info["consistent"] = bool(got is not None and abs(got - info["probe_join_s"]) < 1e-9)
    return pb, sched, info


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
    res = incoming(tl, sched)
    if res is None:
        return None
    if res.join_time is None:
        return dict(kind="never", old=None, new=None, progress=None, max_speed=None)
    slot = res.command.slot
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


def phases_of(pb: B.Playback, library) -> np.ndarray:
    """``int8[F, A]``: each slot's support phase at its motion time (DS where nothing plays)."""
    out = np.zeros(pb.clip.shape, np.int8)
    for c in np.unique(pb.clip[pb.clip >= 0]):
        clip = library.clips[int(c)]
        starts = clip.tau0 + np.concatenate([[0.0], np.cumsum(clip.durations)])
        on = pb.clip == c
        tau = pb.motion_time[on]
        if clip.cyclic:
            tau = clip.tau0 + np.mod(tau - clip.tau0, clip.total)
        i = np.clip(np.searchsorted(starts, tau + 1e-9, side="right") - 1, 0, len(clip.phases) - 1)
        out[on] = np.asarray(clip.phases)[i]
    return out


def skating_by_frame(pb: B.Playback, library, positions, frames: slice, eps: float = 1e-6) -> dict:
    """Skating intervals and intervals of the window per frame category (:data:`CATEGORIES`).

    An interval (20 fps: frames ``3i .. 3i+3`` of the window) takes the first category in
    :data:`CATEGORIES` order that any of its frames has.
    """
    sk = cs.pose.skating_ratio(np.asarray(positions)[frames], FPS, B.COMMON_FEET, floor=FLOOR).skating
    w = pb.weight[frames] > eps
    ph = phases_of(pb, library)[frames]
    two = w.sum(1) >= 2
    same = two & np.all(np.where(w, ph, ph[np.arange(len(ph)), np.argmax(w, 1)][:, None]) ==
                        ph[np.arange(len(ph)), np.argmax(w, 1)][:, None], axis=1)
    cat = np.where(two & ~same, 0, np.where(same, 1, np.where(pb.neutral[frames] > eps, 2, 3)))
    step = int(round(FPS / 20.0))
    out = {c: [0, 0] for c in CATEGORIES}
    for i, s in enumerate(sk):
        c = CATEGORIES[int(cat[step * i: step * i + step + 1].min())]
        out[c][0] += int(s)
        out[c][1] += 1
    return out


LOCK_PARAMS = None
"""The constraint stage's parameters, the same for every method (None: the library's
defaults; ``--lock NAME=VALUE`` changes them)."""

LEGS = cs.pose.make_leg_joints(B.COMMON_FEET, COMMON_PARENTS)
"""The common joint set's legs, for the constraint stage."""


SUPPORT_CONTACTS = "flight"
"""crowdsync's lock: its synchronized support, with contacts detected on the pose only where
the support is ``FL`` (which plants nothing: the algebra makes a blend ``FL`` as soon as one
motion is in flight). ``"union"`` (any foot the support or the contacts plant) is reported
beside it."""

STAND_CONTACTS = True
"""crowdsync's lock also takes the contacts detected on the pose (as ``"union"``) on frames
where the neutral stand is blended in: the stand stands in double support but is not part
of the synchronized support (``--no-stand-contacts``: the support alone there)."""


RULES = ("loose", "engine")
"""The baselines' contact rules: the stage's own (``loose``: :func:`crowdsync.pose.contact_support`,
about 17 cm and 1.1 m/s) and an engine-like one (``engine``: :func:`baselines.engine_contacts`,
4 cm and 15 cm/s to land, 6 cm and 30 cm/s to lift)."""

STRAIGHT_DEG = cs.pose.STRAIGHT_KNEE_DEG
"""A knee above this angle (degrees between thigh and shin) is straight."""

HYPER_M = cs.pose.HYPEREXTENSION_M
"""A knee more than this behind the hip-ankle line (metres, against the foot's forward) is hyperextended."""

BENT_DEG = 150.0
"""A knee counted as hyperextended with its angle below this (degrees) is a folded leg whose
foot points back (a tuck, a kick): the foot's direction, the count's "forwards", is not the
leg's there. ``hyperextension_bent_share`` says how many of the counted leg-frames are such."""


def knee_counts(p, frames: slice) -> dict:
    """Straight and hyperextended leg-frames of a posed character over ``frames``.

    Per leg and frame: the knee angle between thigh and shin (:func:`crowdsync.pose.knee_angles`),
    straight above :data:`STRAIGHT_DEG`; the knee's distance behind the hip-ankle line
    along the foot's forward (:func:`crowdsync.pose.knee_behind`), hyperextended above
    :data:`HYPER_M` (the knee bent backwards).
    """
    q = np.asarray(p, np.float64)[frames]
    angle = cs.pose.knee_angles(q, LEGS)
    hyper = cs.pose.knee_behind(q, LEGS) > HYPER_M
    return dict(straight=int((angle > STRAIGHT_DEG).sum()), hyper=int(hyper.sum()),
                hyper_bent=int((hyper & (angle < BENT_DEG)).sum()), leg_frames=2 * q.shape[0])


def ease_lags(raw, out, rep, frames: slice) -> list:
    """The ease-out lag (metres) of every foot-frame easing out on ``frames``: the largest
    horizontal distance (ankle or toe) between the constrained foot and its blended one at
    the moved root, where the lock has let go but still has weight."""
    r, o = np.asarray(raw, np.float64)[frames], np.asarray(out, np.float64)[frames]
    w, hold = np.asarray(rep.weight)[frames], np.asarray(rep.holding)[frames]
    off = np.asarray(rep.offset, np.float64)[frames]
    lags = []
    for s_ in (0, 1):
        j = [LEGS.ankle[s_], LEGS.toe[s_]]
        d = (o[:, j] - r[:, j] - off[:, None])[..., [0, 2]]
        lag = np.linalg.norm(d, axis=-1).max(-1)
        easing = (w[:, s_] > 1e-6) & ~hold[:, s_]
        lags += [float(x) for x in lag[easing]]
    return lags


def locked(pb: B.Playback, positions, frames: slice, scale: float, params=None,
           contacts: str = SUPPORT_CONTACTS, rule: str = "loose") -> dict:
    """The constraint stage on one playback: crowdsync's locks driven by its synchronized
    support (``Timeline.support``; ``contacts`` says where detected contacts add to it), a
    baseline's by contacts detected on its blended pose, by the stage's own rule
    (``rule="loose"``: :func:`crowdsync.pose.contact_support`) or the engine-like one
    (``"engine"``: :func:`baselines.engine_contacts`). Measured on ``frames``: GMD at both
    datums, :func:`crowdsync.pose.constraint_metrics`, :func:`knee_counts` of the output and
    the :func:`ease_lags`."""
    tl = pb.timeline
    kw = dict(support=np.asarray(tl.support), contacts=contacts) if tl is not None else {}
    if tl is not None and STAND_CONTACTS:
        kw["union"] = np.asarray(pb.neutral) > 1e-3
    if tl is None and rule == "engine":
        kw = dict(support=B.engine_contacts(positions, FPS, legs=LEGS, floor=0.0), contacts="none")
    params = LOCK_PARAMS if params is None else params
    out, rep = cs.pose.constrain_clip(positions, LEGS, dt=1.0 / FPS, scale=scale, params=params, **kw)
    out = np.asarray(out)
    driver = "support" if tl is not None else ("contacts" if rule == "loose" else "engine contacts")
    return dict(B.measure(out, FPS, frames=frames), window=B.measure(out, FPS, frames=frames, floor=None),
                driver=driver, knees=knee_counts(out, frames), lags_m=ease_lags(positions, out, rep, frames),
                **cs.pose.constraint_metrics(positions, out, rep, FPS, LEGS, frames))


def rate_cells(pb: B.Playback, periods, k0: int) -> dict:
    """The time-warp rates of one playback's blend (``warp_rates.slot_rates`` from the request
    to the last blended frame): the rates of its free slot-frames and how many the rules held."""
    import warp_rates as WR  # it imports this module

    r = WR.slot_rates(pb, periods, WR.blend_frames(pb, k0))
    return dict(rates=r["rate"][~r["forced"]], held=int(r["forced"].sum()))


def character_rig(library, rigs: dict, tr: Transition):
    """The rig a transition is posed on: the common joint set on the skeleton of its first clip
    (the outgoing one, else the incoming one: the character whose leg length is the scale),
    every clip retargeted to it (:func:`baselines.make_rig`), cached in ``rigs`` by name."""
    name = tr.a or tr.b
    if name not in rigs:
        rigs[name] = B.make_rig(library, skeleton=name)
    return rigs[name]


def run_transition(tr: Transition, library, rigs: dict, clips, offsets: int, entry: str = "first",
                   primary: str = "stop_on_join", sync_kw: dict | None = None):
    """Every method and crowdsync variant on one transition at ``offsets`` request times
    (``sync_kw`` go to :func:`crowdsync.synchronize`, e.g. ``join_vote``; ``rigs``: the
    :func:`character_rig` cache)."""
    period = clips[tr.a].total if tr.a else clips["stand"].total
    scale = clips[tr.a or tr.b].poses.leg_length
    rig = character_rig(library, rigs, tr)
    periods = [c.total if c.cyclic else np.inf for c in library.clips]
    runs = []
    for j in range(offsets):
        t = round(LEAD + j * period / offsets, 4)
        pbs = B.play_all(library, tr.schedule(t, entry), duration=DURATION, fps=FPS, slots=SLOTS, methods=BASELINES)
        cs_runs = {v: crowdsync_playback(library, tr, t, entry, v, **(sync_kw or {})) for v in VARIANTS}
        k0 = int(math.ceil(t * FPS - 1e-6))
        # One window for every method and variant, so the baselines have one figure.
        every = list(pbs.values()) + [pb for pb, _, _ in cs_runs.values()]
        last = max(int(np.flatnonzero(B.blending_frames(pb))[-1]) if B.blending_frames(pb).any() else k0
                   for pb in every)
        k1 = min(pbs["naive"].clip.shape[0], last + 1 + int(round(TAIL * FPS)))
        frames = slice(k0, k1)
        run = dict(t=t, window_s=[k0 / FPS, k1 / FPS], clipped=k1 >= pbs["naive"].clip.shape[0])

        def measured(pb):
            pos = B.pose(pb, rig, library, scale=scale)
            out = B.measure(pos, FPS, frames=frames, floor=FLOOR)
            out["window"] = B.measure(pos, FPS, frames=frames, floor=None)
            out["knees"] = knee_counts(pos, frames)
            out["lock"] = locked(pb, pos, frames, scale)
            if pb.timeline is not None:
                out["lock_union"] = locked(pb, pos, frames, scale, contacts="union")
            else:
                out["lock_engine"] = locked(pb, pos, frames, scale, rule="engine")
            out["by_frame"] = skating_by_frame(pb, library, pos, frames)
            out["clip_speed_root"] = B.measure(B.pose(pb, rig, library, scale=scale, warp_root=False), FPS,
                                               frames=frames, floor=FLOOR)
            out["rate"] = rate_cells(pb, periods, k0)
            return out

        for m, pb in pbs.items():
            run[m] = measured(pb)
        run["crowdsync_modes"] = {}
        for v, (pb, sched, info) in cs_runs.items():
            starts = [i for i, c in enumerate(sched) if isinstance(c, cs.Start)]
            tl = pb.timeline
            run["crowdsync_modes"][v] = dict(
                measured(pb), delays=[pb.delays[n] for n, i in enumerate(starts) if sched[i].t > 0],
                dropped=[r.reason for r in tl.commands if isinstance(r.command, cs.Start) and r.dropped],
                join=join_info(tl, sched, periods, frames), neutral_peak=float(pb.neutral[frames].max()), **info)
        run["crowdsync"] = run["crowdsync_modes"][primary]
        run["neutral_peak"] = {m: float(pb.neutral[frames].max()) for m, pb in pbs.items()}
        runs.append(run)
    return dict(name=tr.name, what=tr.what, kind=tr.kind, a=tr.a, b=tr.b, scale_m=round(scale, 4),
                runs=runs, pooled={m: pool([r[m] for r in runs]) for m in B.METHODS},
                pooled_modes={v: pool([r["crowdsync_modes"][v] for r in runs]) for v in VARIANTS},
                pooled_clip_speed_root={m: pool([r[m]["clip_speed_root"] for r in runs]) for m in B.METHODS},
                delays=[d for r in runs for d in r["crowdsync"]["delays"]],
                delays_modes={v: [d for r in runs for d in r["crowdsync_modes"][v]["delays"]] for v in VARIANTS})


def pool(rows):
    """Pooled ratio (skating intervals over intervals) and contact-weighted sliding speed."""
    sk = sum(r["skating"] for r in rows)
    n = sum(r["intervals"] for r in rows)
    c = sum(r["contact"] for r in rows)
    sp = sum(r["speed"] * r["contact"] for r in rows if r["contact"] > 0)
    return dict(ratio=sk / n if n else float("nan"), speed=sp / c if c else float("nan"),
                skating=sk, intervals=n, contact=c)


def pool_frames(rows):
    """Skating intervals and intervals per frame category, summed over runs."""
    return {c: [sum(r["by_frame"][c][0] for r in rows), sum(r["by_frame"][c][1] for r in rows)] for c in CATEGORIES}


# --- the constraint stage: pooling and targets -------------------------------------------------

GROUPS = ("gait switches", "one-shots", "stand transitions")


def group_of(result) -> str:
    """The transition's group: a stand transition (stop, start), a one-shot (layered, or a
    switch to a non-cyclic clip) or a gait switch (cycle to cycle)."""
    if result["kind"] in ("stop", "start"):
        return "stand transitions"
    if result["kind"] == "layered" or (result["b"] not in CYCLES and result["b"] not in MIRRORS):
        return "one-shots"
    return "gait switches"


def pool_stage(rows, lock: bool) -> dict:
    """GMD at both datums and the lock's costs, pooled over runs (``rows``: measured dicts).

    ``lock`` False: the raw blend (its slide over the frames its lock driver plants, its
    knees). The costs (item by item): ``straight_knee_share`` and ``hyperextension_share``
    of leg-frames (:func:`knee_counts`), and with the lock the release gaps (``pops`` above
    5 cm), the ease-out lag (:func:`ease_lags`: mean, p95), IK misses and the root's drift."""
    def gmd(key):
        cells = [(r["lock"] if lock else r) if key is None else (r["lock"] if lock else r)[key] for r in rows]
        sk, n = sum(c["skating"] for c in cells), sum(c["intervals"] for c in cells)
        return sk / n if n else float("nan")

    lk = [r["lock"] for r in rows]
    n = sum(x["locked"] for x in lk)
    slide_key = "slide_cm_s" if lock else "slide_raw_cm_s"
    slide = sum(x[slide_key] * x["locked"] for x in lk if x["locked"]) / n if n else float("nan")
    knees = [(r["lock"] if lock else r)["knees"] for r in rows]
    legs = sum(k["leg_frames"] for k in knees)
    out = dict(y0=gmd(None), window=gmd("window"), slide_cm_s=slide, runs=len(rows),
               straight_knee_share=sum(k["straight"] for k in knees) / legs if legs else 0.0,
               hyperextension_share=sum(k["hyper"] for k in knees) / legs if legs else 0.0,
               hyperextension_bent_share=(sum(k["hyper_bent"] for k in knees) / max(sum(k["hyper"] for k in knees), 1)))
    if lock:
        gaps = np.asarray([g for x in lk for g in x["gaps_m"]])
        lags = np.asarray([g for x in lk for g in x["lags_m"]])
        out.update(
            releases=int(gaps.size), pop_mean_cm=float(100 * gaps.mean()) if gaps.size else 0.0,
            pop_p95_cm=float(100 * np.percentile(gaps, 95)) if gaps.size else 0.0,
            pops=int(sum(x["pops"] for x in lk)), locked=n,
            ease_lag_mean_cm=float(100 * lags.mean()) if lags.size else 0.0,
            ease_lag_p95_cm=float(100 * np.percentile(lags, 95)) if lags.size else 0.0,
            miss_share=sum(x["misses"] for x in lk) / n if n else 0.0,
            stretch_share=sum(x["stretched"] for x in lk) / n if n else 0.0,
            max_stretch=max(x["max_stretch"] for x in lk),
            drift_mean_cm=float(100 * np.mean([x["drift_mean_m"] for x in lk])),
            drift_max_cm=float(100 * max(x["drift_max_m"] for x in lk)))
    else:
        out.update(drift_mean_cm=0.0, drift_max_cm=0.0)
    return out


def stage_summary(results, primary):
    """``{method: {raw|lock|lock_engine: {group|overall: pooled}}}`` for the baselines (``lock``:
    the stage's own contact rule; ``lock_engine``: the engine-like one) and crowdsync (its
    primary mode; ``crowdsync_union``: its lock from the support or detected contacts;
    ``cs_same``: the same-support-entry counterfactual, not a library method)."""
    out = {}
    def cell(run, m):
        return run["crowdsync_modes"][SAME] if m == "cs_same" else run[m.replace("_union", "")]

    for m in list(BASELINES) + ["crowdsync", "crowdsync_union", "cs_same"]:
        out[m] = {}
        kinds = ["raw", "lock"] if m != "crowdsync_union" else ["lock"]
        if m in BASELINES:
            kinds.append("lock_engine")
        for kind in kinds:
            cells = {}
            for g in GROUPS + ("overall",):
                rows = [cell(run, m) for r in results if g == "overall" or group_of(r) == g for run in r["runs"]]
                if m == "crowdsync_union":
                    rows = [dict(row, lock=row["lock_union"]) for row in rows]
                if kind == "lock_engine":
                    rows = [dict(row, lock=row["lock_engine"]) for row in rows]
                if rows:
                    cells[g] = pool_stage(rows, kind != "raw")
            out[m][kind] = cells
    return out


def best_baseline(summary, kinds=("lock", "lock_engine")) -> dict:
    """``{group: {y0, window: (figure, method, kind)}}``: the best baseline figure of each cell
    over the baselines and the given kinds (both contact rules by default)."""
    groups = summary["crowdsync"]["lock"]
    return {g: {d: min(((summary[m][k][g][d], m, k) for m in BASELINES for k in kinds if g in summary[m][k]),
                       key=lambda x: x[0]) for d in ("y0", "window")} for g in groups}


def stage_targets(summary) -> dict:
    """Issue 21's targets for crowdsync + constraints against the best baseline + lock (each cell
    the better of the two contact rules), and raw crowdsync against the best raw baseline."""
    cs_ = summary["crowdsync"]["lock"]
    best_of = best_baseline(summary)
    best = {g: {d: v[0] for d, v in c.items()} for g, c in best_of.items()}
    raw = summary["crowdsync"]["raw"]["overall"]
    best_raw = min(summary[m]["raw"]["overall"]["y0"] for m in BASELINES)
    t = {}
    o = cs_["overall"]
    t["overall y0 <= 0.8 x best baseline + lock"] = bool(o["y0"] <= 0.8 * best["overall"]["y0"])
    t["overall window <= 0.8 x best baseline + lock"] = bool(o["window"] <= 0.8 * best["overall"]["window"])
    t["root drift max <= 5.5 cm"] = bool(o["drift_max_cm"] <= 5.5)
    t["pops above 5 cm <= 15"] = bool(o["pops"] <= 15)
    if "gait switches" in cs_:
        t["gait switches: no pop above 5 cm"] = bool(cs_["gait switches"]["pops"] == 0)
    t["IK misses above 2 cm <= 2 % of locked frames"] = bool(o["miss_share"] <= 0.02)
    t["straight knees <= raw + 5 points"] = bool(
        o["straight_knee_share"] <= summary["crowdsync"]["raw"]["overall"]["straight_knee_share"] + 0.05)
    t["hyperextension <= raw"] = bool(
        o["hyperextension_share"] <= summary["crowdsync"]["raw"]["overall"]["hyperextension_share"])
    t["raw crowdsync y0 <= best raw baseline"] = bool(raw["y0"] <= best_raw)
    return dict(targets=t, best_baseline_lock=best,
                best_baseline_lock_from={g: {d: f"{v[1]} {v[2]}" for d, v in c.items()} for g, c in best_of.items()},
                ratios=dict(y0=o["y0"] / best["overall"]["y0"] if best["overall"]["y0"] else float("nan"),
                            window=o["window"] / best["overall"]["window"] if best["overall"]["window"] else float("nan"),
                            raw_y0=raw["y0"] / best_raw if best_raw else float("nan")),
                best_raw_baseline_y0=best_raw)


def stage_table(summary) -> str:
    head = (f"{'method':<22}{'group':<19}{'GMD y=0':>8}{'window':>8}{'slide':>7}{'rel.':>5}{'pop':>6}{'p95':>6}"
            f"{'>5cm':>5}{'lag95':>6}{'IK miss':>8}{'drift':>6}{'max':>6}{'straight':>9}{'hyper':>7}")
    lines = [head, f"{'':<41}{'(ratio)':>8}{'(ratio)':>8}{'cm/s':>7}{'':>5}{'cm':>6}{'cm':>6}{'':>5}{'cm':>6}"
             f"{'%':>8}{'cm':>6}{'cm':>6}{'%':>9}{'%':>7}"]
    suffix = {"raw": " raw", "lock": " + lock", "lock_engine": " + eng. lock"}
    for m, d in summary.items():
        for kind in ("raw", "lock", "lock_engine"):
            if kind not in d:
                continue
            label = f"{m.replace('_union', ' U').replace('cs_same', 'cs:same')}{suffix[kind]}"
            for g, c in d[kind].items():
                row = f"{label:<22}{g:<19}{c['y0']:>8.3f}{c['window']:>8.3f}{c['slide_cm_s']:>7.1f}"
                if kind != "raw":
                    row += (f"{c['releases']:>5}{c['pop_mean_cm']:>6.1f}{c['pop_p95_cm']:>6.1f}{c['pops']:>5}"
                            f"{c['ease_lag_p95_cm']:>6.1f}{100 * c['miss_share']:>8.2f}"
                            f"{c['drift_mean_cm']:>6.1f}{c['drift_max_cm']:>6.1f}")
                else:
                    row += " " * 53
                row += f"{100 * c['straight_knee_share']:>9.1f}{100 * c['hyperextension_share']:>7.1f}"
                lines.append(row)
                label = ""
    return "\n".join(lines)


def rates_summary(results, primary, lo: float = 0.67, hi: float = 1.5) -> dict:
    """``{method: {group|overall: dict(in_range_share, max, min, held, slot_frames)}}``: the
    time-warp rates dτ/dt of the blended slot-frames (``warp_rates.slot_rates``; held: the
    slot-frames the rules hold, not in the share nor the extremes)."""
    def cell(run, m):
        return run["crowdsync_modes"][primary] if m == "crowdsync" else run[m]

    out = {}
    for m in list(BASELINES) + ["crowdsync"]:
        out[m] = {}
        for g in GROUPS + ("overall",):
            cells = [cell(run, m)["rate"] for r in results if g == "overall" or group_of(r) == g
                     for run in r["runs"]]
            if not cells:
                continue
            r = np.concatenate([c["rates"] for c in cells])
            out[m][g] = dict(in_range_share=float(np.mean((r >= lo) & (r <= hi))) if r.size else float("nan"),
                             max=float(r.max()) if r.size else float("nan"),
                             min=float(r.min()) if r.size else float("nan"),
                             held=int(sum(c["held"] for c in cells)), slot_frames=int(r.size))
    return out


# --- reporting --------------------------------------------------------------------------------

def columns(primary):
    """Table columns: the baselines, crowdsync in the primary mode, the other mode, the counterfactual."""
    return list(BASELINES) + [primary] + [m for m in MODES if m != primary] + [SAME]


def _cell(pooled, pooled_modes, col):
    return pooled_modes[col] if col in VARIANTS else pooled[col]


def table(results, overall, overall_modes, primary, key="pooled"):
    cols = columns(primary)
    names = [LABEL.get(c, c) for c in cols]
    w = 11 * len(cols)
    head = f"{'transition':<18}" + "".join(f"{n:>11}" for n in names) + " |" + \
        "".join(f"{n:>11}" for n in names) + f"  {LABEL[primary]} delays (s)"
    lines = [f"{'':<18}{'skating ratio (GMD, 20 fps)':^{w}} |{'sliding speed (cm/s)':^{w}}", head]
    for r in results:
        p, pm = r[key], r["pooled_modes"]
        d = [x for x in r["delays_modes"][primary] if x is not None]
        dl = f"  mean {np.mean(d):.3f} max {np.max(d):.3f}" if d else ""
        nd = sum(1 for x in r["delays_modes"][primary] if x is None)
        if nd:
            dl += f" ({nd} never joined)"
        nf = sum(1 for run in r["runs"] if run["crowdsync_modes"][primary]["fallback"])
        if nf:
            dl += f" ({nf} stopped at the request: never join)"
        lines.append(f"{r['name']:<18}" + "".join(f"{_cell(p, pm, c)['ratio']:>11.3f}" for c in cols) + " |" +
                     "".join(f"{_cell(p, pm, c)['speed']:>11.1f}" for c in cols) + dl)
    lines.append(f"{'overall':<18}" + "".join(f"{_cell(overall, overall_modes, c)['ratio']:>11.3f}" for c in cols) +
                 " |" + "".join(f"{_cell(overall, overall_modes, c)['speed']:>11.1f}" for c in cols))
    return "\n".join(lines)


def plot(results, overall, overall_modes, primary, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    cols = columns(primary)
    names = [r["name"] for r in results] + ["overall"]
    fig, axes = plt.subplots(2, 1, figsize=(max(8, 1.1 * len(names) + 2), 7), sharex=True)
    x = np.arange(len(names))
    wdt = 0.8 / len(cols)
    for i, c in enumerate(cols):
        cells = [_cell(r["pooled"], r["pooled_modes"], c) for r in results] + [_cell(overall, overall_modes, c)]
        off = (i - (len(cols) - 1) / 2) * wdt
        axes[0].bar(x + off, [v["ratio"] for v in cells], wdt, label=LABEL.get(c, c))
        axes[1].bar(x + off, [v["speed"] for v in cells], wdt, label=LABEL.get(c, c))
    axes[0].set_ylabel("skating ratio (GMD, 20 fps)")
    axes[1].set_ylabel("contact sliding speed (cm/s)")
    axes[0].legend(ncol=len(cols), fontsize=8)
    axes[1].set_xticks(x)
    axes[1].set_xticklabels(names, rotation=40, ha="right", fontsize=8)
    fig.suptitle(f"Foot skating of CMU transitions ({FPS:g} fps timelines, metric at 20 fps, floor y = 0; "
                 f"cs:same is a counterfactual)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def select(ap, args):
    """The transitions the arguments ask for (``--quick``, ``--only``)."""
    wanted = args.only or (QUICK if args.quick else [t.name for t in SUITE])
    unknown = [n for n in wanted if n not in {t.name for t in SUITE}]
    if unknown:
        ap.error(f"--only: unknown transition {unknown[0]!r}")
    return [t for t in SUITE if t.name in wanted]


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}, one request time each")
    ap.add_argument("--offsets", type=int, default=None, help="request times per transition (default 4; 1 with --quick)")
    ap.add_argument("--only", nargs="+", default=None, help="transitions to run (names)")
    ap.add_argument("--entry", choices=("first", "best", "same"), default="same",
                    help="crowdsync's entry rule for cyclic incoming clips (default: the library's 'same'; "
                    "the paper's is 'first')")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--stop-on-join", dest="mode", action="store_const", const="stop_on_join",
                      help="primary mode (default): crowdsync's outgoing clip stops when the incoming one joins")
    mode.add_argument("--stop-at-request", dest="mode", action="store_const", const="stop_at_request",
                      help="primary mode: the outgoing clip stops at the request (the stand fills a delayed join)")
    ap.set_defaults(mode="stop_on_join")
    ap.add_argument("--join-vote", action="store_true",
                    help="crowdsync's join_vote option: a one-shot joining at a step's start plays its own durations")
    ap.add_argument("--lock", nargs="+", default=[], metavar="NAME=VALUE",
                    help="constraint-stage parameters (crowdsync.pose.ConstraintParams), the same for every method")
    ap.add_argument("--no-stand-contacts", dest="stand_contacts", action="store_false",
                    help="crowdsync's lock: no detected contacts where the neutral stand is blended in")
    ap.add_argument("--datum", choices=("floor", "window"), default="floor",
                    help="height datum: y = 0 (default) or the lowest toe in the window (the metric's default)")
    ap.add_argument("--mocap", type=pathlib.Path, default=DEFAULT_MOCAP, help="shared mocap folder")
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "out", help="output folder")
    return ap


def request_offsets(ap, args) -> int:
    """``--offsets`` (request times per transition), 1 with ``--quick``, else 4; checked."""
    offsets = args.offsets if args.offsets is not None else (1 if args.quick else 4)
    if offsets < 1:
        ap.error(f"--offsets: {offsets} must be >= 1")
    return offsets


def main(argv=None):
    ap = parser()
    args = ap.parse_args(argv)
    offsets = request_offsets(ap, args)
    suite = select(ap, args)
    primary = args.mode
    global FLOOR, LOCK_PARAMS, STAND_CONTACTS
    STAND_CONTACTS = args.stand_contacts
    try:
        lock = {k: float(v) for k, v in (a.split("=", 1) for a in args.lock)}
        LOCK_PARAMS = cs.pose.ConstraintParams(**lock) if lock else None
    except (ValueError, TypeError) as e:
        ap.error(f"--lock: {args.lock}: {e}")
    FLOOR = None if args.datum == "window" else 0.0

    t_start = time.perf_counter()
    library, clips, info = load_library(args.mocap, suite)
    rigs = {}
    t_load = time.perf_counter() - t_start

    results = []
    for tr in suite:
        t0 = time.perf_counter()
        results.append(run_transition(tr, library, rigs, clips, offsets, args.entry, primary,
                                      dict(join_vote=args.join_vote)))
        print(f"  {tr.name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    every_run = [run for r in results for run in r["runs"]]
    overall = {m: pool([run[m] for run in every_run]) for m in B.METHODS}
    overall_modes = {v: pool([run["crowdsync_modes"][v] for run in every_run]) for v in VARIANTS}
    overall_raw = {m: pool([run[m]["clip_speed_root"] for run in every_run]) for m in B.METHODS}
    overall_raw_modes = {v: pool([run["crowdsync_modes"][v]["clip_speed_root"] for run in every_run])
                         for v in VARIANTS}
    by_frame = {m: pool_frames([run[m] for run in every_run]) for m in BASELINES}
    by_frame.update({v: pool_frames([run["crowdsync_modes"][v] for run in every_run]) for v in VARIANTS})
    elapsed = time.perf_counter() - t_start

    def targets_of(cs_ratio):
        return dict(half_of_naive=bool(cs_ratio <= 0.5 * overall["naive"]["ratio"]),
                    below_normalized=bool(cs_ratio < overall["normalized"]["ratio"]),
                    below_marker=bool(cs_ratio < overall["marker"]["ratio"]))

    targets = targets_of(overall["crowdsync"]["ratio"])
    targets_modes = {v: targets_of(overall_modes[v]["ratio"]) for v in VARIANTS}

    def delay_stats(v):
        d = [x for r in results for x in r["delays_modes"][v]]
        j = [x for x in d if x is not None]
        return dict(joined=len(j), never=len(d) - len(j), mean=float(np.mean(j)) if j else None,
                    max=float(np.max(j)) if j else None,
                    fallback=sum(1 for run in every_run if run["crowdsync_modes"][v]["fallback"]),
                    inconsistent=sum(1 for run in every_run if not run["crowdsync_modes"][v]["consistent"]))

    delays_modes = {v: delay_stats(v) for v in VARIANTS}

    def by_join(v):
        groups = {}
        for run in every_run:
            j = run["crowdsync_modes"][v]["join"]
            groups.setdefault(j["kind"] if j else "no start", []).append(run)
        return {k: dict(runs=len(g), **{m: pool([run[m] for run in g]) for m in BASELINES},
                        crowdsync=pool([run["crowdsync_modes"][v] for run in g]))
                for k, g in sorted(groups.items())}

    by_join_modes = {v: by_join(v) for v in VARIANTS}
    cols = columns(primary)

    print(f"Foot skating, {len(suite)} transitions x {offsets} request times; timelines {FPS:g} fps, "
          f"metric at 20 fps (GMD), height datum y = 0 (each clip's floor), toes measured; crowdsync entry "
          f"{args.entry!r}, join_vote {args.join_vote}. cs:join: the outgoing clip stops when the incoming one joins (default); cs:request: "
          f"at the request; cs:same: counterfactual, stop on join and a same-support entry (rotated cycles). "
          f"The baselines join at once: their stop is at the request in every mode.")
    print(table(results, overall, overall_modes, primary))
    print("\nablation, root at the clips' own speeds (speeds = 1), overall: " +
          ", ".join(f"{LABEL.get(c, c)} {_cell(overall_raw, overall_raw_modes, c)['ratio']:.3f}" for c in cols))
    print("\nskating intervals / intervals by frame category, all runs:")
    for cat in CATEGORIES:
        print(f"  {cat:<20}" + "".join(f"{LABEL.get(c, c):>11} {by_frame[c][cat][0]:>3}/{by_frame[c][cat][1]:<4}"
                                         for c in cols))
    for v in VARIANTS:
        d = delays_modes[v]
        print(f"\n{LABEL[v]}: start delays {d['joined']} joined, mean {d['mean']:.3f} s, max {d['max']:.3f} s; "
              f"{d['never']} never joined; {d['fallback']} stopped at the request (never join while the outgoing "
              f"clip plays); {d['inconsistent']} re-run joins differing from the probe")
        print("  by how crowdsync joined the incoming clip (pooled skating ratio of every method on those runs):")
        for k, g in by_join_modes[v].items():
            print(f"    {k:<15} {g['runs']:>3} runs  " + "  ".join(f"{m} {g[m]['ratio']:.3f}" for m in B.METHODS))
        t = targets_modes[v]
        print(f"  targets: ratio <= half of naive: {t['half_of_naive']}; below normalized: "
              f"{t['below_normalized']}; below marker: {t['below_marker']}")
    stage = stage_summary(results, primary)
    stage_t = stage_targets(stage)
    rates = rates_summary(results, primary)
    for run in every_run:  # the rates' arrays are summarized, not written
        for cell in [run[m] for m in BASELINES] + list(run["crowdsync_modes"].values()):
            cell["rate"] = dict(held=cell["rate"]["held"], slot_frames=int(cell["rate"]["rates"].size))
    print(f"\nconstraint stage (every method the same stage; baselines' locks from contacts detected on "
          f"their blended pose, crowdsync's ({LABEL[primary]}) from its synchronized support, contacts filling in "
          f"only where it is FL; crowdsync U: support or contacts; cs:same: the same-support-entry counterfactual "
          f"with the support lock). GMD at y = 0 "
          f"and at the window datum (lowest toe in the window); slide: toe speed on locked frames (raw: the "
          f"same frames before the stage); rel.: releases; pop: release gap (mean, p95, count above 5 cm); "
          f"IK miss: locked foot-frames more than 2 cm short; stretch: locked foot-frames with lengthened "
          f"bones; drift: root from its intended trajectory (mean, max); lag95: p95 of the ease-out lag (a released "
          f"foot's distance from its blended one while the lock still has weight); straight: leg-frames with the "
          f"knee above {STRAIGHT_DEG:g} deg; hyper: knee more than {1000 * HYPER_M:g} mm behind the hip-ankle line; "
          f"'+ lock': the baselines' contacts by the stage's own rule (about 17 cm, 1.1 m/s), '+ eng. lock': by "
          f"the engine-like rule ({B.ENGINE_CONTACT}):")
    print(stage_table(stage))
    print("\ntime-warp rates dtau/dt of blended slot-frames (request to the last blended frame; held: "
          "slot-frames the rules hold, outside the share and the extremes):")
    print(f"{'method':<12}{'group':<19}{'in [0.67, 1.5]':>15}{'min':>7}{'max':>7}{'held':>6}{'slot-fr':>9}")
    for m, cells in rates.items():
        for i, (g, c) in enumerate(cells.items()):
            print(f"{m if i == 0 else '':<12}{g:<19}"
                  f"{100 * c['in_range_share']:>14.1f}%{c['min']:>7.2f}{c['max']:>7.2f}{c['held']:>6}{c['slot_frames']:>9}")
    print("\ntargets (issue 21; crowdsync + its stage against the best baseline + lock, each cell the better of "
          "the two contact rules):")
    for k, v in stage_t["targets"].items():
        print(f"  {k}: {v}")
    r = stage_t["ratios"]
    print(f"  ratios: y0 {r['y0']:.2f}x, window {r['window']:.2f}x of the best baseline + lock "
          f"({stage_t['best_baseline_lock_from']['overall']}); raw crowdsync y0 {r['raw_y0']:.2f}x the best raw "
          f"baseline; rates in range {100 * rates['crowdsync']['overall']['in_range_share']:.1f} %, "
          f"max {rates['crowdsync']['overall']['max']:.2f}")
    lk, rw = stage["crowdsync"]["lock"]["overall"], stage["crowdsync"]["raw"]["overall"]
    print(f"  hyperextension counts {100 * lk['hyperextension_share']:.1f} % of crowdsync + lock's leg-frames "
          f"(raw {100 * rw['hyperextension_share']:.1f} %); of those, {100 * lk['hyperextension_bent_share']:.0f} % "
          f"(raw {100 * rw['hyperextension_bent_share']:.0f} %) have the knee bent below {BENT_DEG:g} deg: folded "
          f"legs whose foot points back, not knees bent backwards")
    print(f"run time {elapsed:.1f} s (clips {t_load:.1f} s)")

    args.out.mkdir(parents=True, exist_ok=True)
    doc = dict(
        benchmark="foot_skating", suite=[t.name for t in suite], offsets=offsets, mode=primary,
        modes=list(MODES), variants=list(VARIANTS), labels=LABEL,
        config=dict(timeline_fps=FPS, metric_fps=20.0, duration_s=DURATION, fade_s=FADE, lead_s=LEAD,
                    tail_s=TAIL, slots=SLOTS, height_datum="y = 0: each clip's floor (contact floor "
                    "estimate of its whole take) moved to 0 before normalization; same for all methods",
                    measured_joints="toes (common joint set)", root="warp-aware (velocity x dtau/dt)",
                    pose="rotations", rig="crowdsync.pose.pose_frames on the common joint set, each transition on "
                    "the skeleton of its first clip, every clip retargeted to it (baselines.make_rig)", contact_rules=dict(
                        loose="crowdsync.pose.contact_support (ConstraintParams.contact_height, contact_speed)",
                        engine=dict(B.ENGINE_CONTACT, what="baselines.engine_contacts, metres and m/s, "
                                    "land below height and speed, lift above release_height or release_speed")),
                    window="request to 0.5 s after the last frame where any method or variant blends",
                    lock=dict((a.split('=', 1) for a in args.lock)), stand_contacts=args.stand_contacts,
                    crowdsync=dict(entry=args.entry, join_vote=args.join_vote, window=5, max_start_delay=16, mode=primary),
                    same_support_entry="counterfactual: stop on join, incoming cycle rotated to the element whose "
                    "next 4 phases equal the outgoing clip's most often (not a library method)"),
        clips=info, transitions=results, overall=overall, overall_modes=overall_modes,
        overall_clip_speed_root=overall_raw, overall_clip_speed_root_modes=overall_raw_modes,
        skating_by_frame=by_frame, targets=targets, targets_modes=targets_modes,
        by_crowdsync_join=by_join_modes[primary], by_crowdsync_join_modes=by_join_modes,
        crowdsync_delays=delays_modes[primary], crowdsync_delays_modes=delays_modes,
        constraint_stage=stage, constraint_targets=stage_t, rates=rates,
        constraint_params=dataclasses.asdict(cs.pose.ConstraintParams()),
        run_time_s=elapsed, load_time_s=t_load, machine=machine())
    (args.out / "foot_skating.json").write_text(json.dumps(doc, indent=1, default=float))
    plot(results, overall, overall_modes, primary, args.out / "foot_skating.png")
    print(f"wrote {args.out / 'foot_skating.json'} and {args.out / 'foot_skating.png'}")
    return doc


if __name__ == "__main__":
    main()
