"""Engine-style timing baselines for one character's schedule, beside crowdsync.

Every method turns the same schedule of :class:`crowdsync.Start` / :class:`crowdsync.Stop`
commands into what a :class:`crowdsync.Timeline` reports per frame: each slot's clip id,
motion time and blend weight, plus the neutral clip's weight. The three baselines share
one weight pass that follows the crowd engine's rules exactly (a command at ``t`` takes
effect at frame ``ceil(t·fps - 1e-6)``, at that frame's start; activations ramp over the
fade-in in real time and fall over the fade-out from a stop; a non-cyclic clip's
activation is capped at ``(τ_end - τ) / fade_out``; blend weights are
:func:`crowdsync.layered_weights` of the priorities and activations; outputs describe the
character at the frame's end). A baseline action joins at its effect frame, never later:
engines have no delayed start. So for the same schedule the three baselines have
identical weights, and crowdsync's weights equal theirs wherever crowdsync joins every
start at once; **only the timing differs**:

``naive`` (a plain crossfade)
    every clip plays at its own clock from its entry point.

Every baseline enters a clip where crowdsync's ``entry="first"`` does: at the start of
its first support phase, motion time ``clip.tau0`` (0 for a one-shot; for a cycle cut at
a heel strike, the end of the double support that follows it). So a clip that plays
alone plays identically in all four methods, and a transition is requested at the same
phase of the outgoing clip whichever method plays it.

``normalized`` (Unity blend trees, Godot 4.7 ``CYCLIC_MUTABLE``, Unity's legacy
``SyncLayer``)
    all cyclic clips share one normalized phase ``φ`` that advances at the blend-weighted
    mean of their frequencies, ``dφ/dt = Σ wᵢ/Cᵢ / Σ wᵢ`` (``Cᵢ`` the cycle; weights of the
    cyclic slots at the frame, their activations if those are all 0). A cyclic clip plays
    at ``τᵢ = φ · Cᵢ``. ``φ`` starts at 0 when a cyclic clip starts while no other one
    plays (at ``τ0 / C`` of that clip), so a clip alone plays at its own pace.

``marker`` (Unreal sync groups with sync markers, EMotionFX sync tracks)
    markers come from each clip's detected support phases: a *left-foot-down* marker at
    every phase boundary where the left foot's contact starts (from ``RS`` or ``FL`` into
    ``DS`` or ``LS``), a *right-foot-down* marker where the right foot's starts (from
    ``LS`` or ``FL`` into ``DS`` or ``RS``); at one boundary both feet may land (left
    listed first). The cyclic clips form one sync group; its leader is, at every frame,
    the member with the highest blend weight (ties: the lower slot). The leader plays at
    its own clock (it continues from where it was, so a change of leader does not jump).
    At the leader's motion time, take its previous and next markers (wrapping around the
    cycle) and the fraction ``f`` of the way from one to the other. Each follower looks,
    from its current marker segment forward and wrapping around (EMotionFX
    ``FindMatchingEvents``), for the first consecutive pair of its own markers with the
    same two names in the same order, and sits at the same fraction ``f`` of that pair's
    segment. A follower that has no such pair, or a leader without markers, leaves the
    follower at its own clock for that frame (Unreal ignores markers that are not common
    to the group; EMotionFX skips the follower). A new member takes the leader's marker
    position at once.

``crowdsync``
    :func:`crowdsync.synchronize` on the same schedule.

One-shot (non-cyclic) clips are never part of a sync group: in every baseline they play
at their own clock from their start, as an Unreal montage or a separate
Unity/Godot state would. The library's neutral clip (``timeline.neutral`` of the weight)
plays at its own clock from time 0 in every method.

:func:`pose` then poses the character with crowdsync's rotation pose stage
(:func:`crowdsync.pose.pose_frames` on the :func:`make_rig` of the clips; the neutral clip is
one more slot): every slot's local joint rotations blended with the frame's weights, forward
kinematics on one skeleton, so every method is the same rotation blend with its own clock,
the one every exported file comes from. The stage scales each slot's root velocity and turn
rate by its time-warp speed ``dτ/dt`` (from the motion-time increments), so a clip played at
half speed also moves its root at half speed; ``warp_root=False`` places the root on the
path the clips' own speeds give instead (the ablation: a time-warped clip's feet then slide
by the difference). :func:`measure` applies
:func:`crowdsync.pose.skating_ratio` and :func:`crowdsync.pose.sliding_speed` above a given floor.
:func:`clip_from_motion` turns a captured take into a clip on the common joint set, its
floor at height 0.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

import crowdsync as cs
from crowdsync._engine.weights import layered_weights
from crowdsync.motion._contacts import foot_features
from crowdsync.pose import _positions as _P
from crowdsync.pose._positions import COMMON_FEET, COMMON_PARENTS  # noqa: F401  (the suite and tests read them here)

METHODS = ("naive", "normalized", "marker", "crowdsync")
"""The methods, in the order they are reported."""

LEFT_DOWN, RIGHT_DOWN = 0, 1
"""Marker names."""

_LEFT_ON = {int(cs.Phase.DS), int(cs.Phase.LS)}
_RIGHT_ON = {int(cs.Phase.DS), int(cs.Phase.RS)}
_FREE, _ACTIVE, _STOPPING = 0, 1, 2


# --- results -----------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Playback:
    """Per-frame playback of one schedule by one method (``F`` frames, ``A`` slots).

    Attributes:
      method: one of :data:`METHODS`.
      fps: frames per second.
      frame_time: ``float64[F]`` the end of each frame (what its outputs describe).
      clip: ``int32[F, A]`` clip id per slot, -1 where nothing plays.
      motion_time: ``float64[F, A]`` motion time in seconds (cyclic clips may exceed their
        cycle: the pose sampler wraps them).
      weight: ``float32[F, A]`` blend weights.
      activation: ``float32[F, A]`` activations.
      neutral: ``float32[F]`` the neutral clip's weight.
      leader: ``int32[F]`` the marker method's leading slot (-1: no sync group), else None.
      delays: one entry per :class:`crowdsync.Start` of the schedule, in order: seconds
        from the request to the join (always 0 for the baselines), None if it never joined.
      timeline: crowdsync's :class:`crowdsync.Timeline` (None for the baselines).
    """

    method: str
    fps: float
    frame_time: np.ndarray
    clip: np.ndarray
    motion_time: np.ndarray
    weight: np.ndarray
    activation: np.ndarray
    neutral: np.ndarray
    leader: np.ndarray | None
    delays: tuple
    timeline: cs.Timeline | None = None


@dataclasses.dataclass(frozen=True)
class Markers:
    """Foot-down markers of a clip, in motion time.

    Attributes:
      names: ``int8[M]`` :data:`LEFT_DOWN` or :data:`RIGHT_DOWN`.
      times: ``float64[M]`` nondecreasing motion times (in ``[0, total)`` for a cyclic clip).
      cyclic: whether the clip loops.
      total: its cycle (cyclic) or span, seconds.
    """

    names: np.ndarray
    times: np.ndarray
    cyclic: bool
    total: float


def foot_markers(clip: cs.Clip) -> Markers:
    """The foot-down markers of a clip's support phases (module docstring).

    Args:
      clip: the clip (its phases, durations and ``tau0``).

    Returns:
      :class:`Markers`; the boundaries of a cyclic clip include the wrap, those of a
      non-cyclic one only the interior ones.
    """
    if not isinstance(clip, cs.Clip):
        raise TypeError(f"clip: expected a crowdsync.Clip, got {type(clip).__name__}")
    p = [int(x) for x in clip.phases]
    n = len(p)
    starts = clip.tau0 + np.concatenate([[0.0], np.cumsum(clip.durations)])[:n]
    total = clip.total
    names, times = [], []
    bounds = range(n) if clip.cyclic else range(1, n)
    for i in bounds:
        before, after = p[i - 1], p[i]  # p[-1] is the wrap for a cyclic clip
        t = float(starts[i] % total) if clip.cyclic else float(starts[i])
        if before not in _LEFT_ON and after in _LEFT_ON:
            names.append(LEFT_DOWN)
            times.append(t)
        if before not in _RIGHT_ON and after in _RIGHT_ON:
            names.append(RIGHT_DOWN)
            times.append(t)
    order = np.argsort(np.asarray(times, np.float64), kind="stable")
    return Markers(np.asarray(names, np.int8)[order], np.asarray(times, np.float64)[order],
                   clip.cyclic, float(total))


# --- the shared weight pass ------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class _Actions:
    """What the weight pass gives every baseline (``F`` frames, ``A`` slots)."""

    fps: float
    frame_time: np.ndarray  # float64[F], frame ends
    clip: np.ndarray  # int32[F, A], -1 free
    action: np.ndarray  # int32[F, A], which start command occupies the slot, -1 free
    join: np.ndarray  # float64[F, A], join time of that action
    entry: np.ndarray  # float64[F, A], the clip's entry motion time (tau0)
    cyclic: np.ndarray  # bool[F, A]
    total: np.ndarray  # float64[F, A], cycle or span of the clip
    activation: np.ndarray  # float32[F, A]
    weight: np.ndarray  # float32[F, A]
    neutral: np.ndarray  # float32[F]
    starts: tuple  # indices of the schedule's Start commands
    dropped: tuple  # schedule indices of starts dropped (slot busy)


@jax.jit
def _layered(priority, activation, mask):
    return jax.vmap(layered_weights)(priority, activation, mask)


def _check_schedule(library, schedule, duration, fps, slots):
    if not isinstance(library, cs.ClipLibrary):
        raise TypeError(f"library: expected a crowdsync.ClipLibrary, got {type(library).__name__}")
    for name, v in (("duration", duration), ("fps", fps)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                or not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name}: {v!r} must be a finite number > 0")
    if isinstance(slots, bool) or not isinstance(slots, (int, np.integer)) or slots < 1:
        raise ValueError(f"slots: {slots!r} must be an integer >= 1")
    n_frames = max(1, int(math.ceil(duration * fps - 1e-9)))
    cmds = []
    for i, c in enumerate(schedule):
        if isinstance(c, cs.Reset) or not isinstance(c, (cs.Start, cs.Stop)):
            raise TypeError(f"schedule[{i}]: the baselines take Start and Stop commands, got {c!r}")
        if not (isinstance(c.t, (int, float, np.integer, np.floating)) and 0 <= c.t < duration):
            raise ValueError(f"schedule[{i}].t: {c.t!r} must be in [0, duration={duration})")
        if isinstance(c.slot, bool) or not isinstance(c.slot, (int, np.integer)) or not 0 <= c.slot < slots:
            raise ValueError(f"schedule[{i}].slot: {c.slot!r} is outside [0, {slots})")
        if isinstance(c, cs.Start):
            clip = library.index(c.clip)
            for field in ("priority", "fade_in", "fade_out"):
                v = getattr(c, field)
                if not (isinstance(v, (int, float, np.integer, np.floating)) and math.isfinite(v)):
                    raise ValueError(f"schedule[{i}].{field}: {v!r} must be finite")
                if field != "priority" and v < 0:
                    raise ValueError(f"schedule[{i}].{field}: {v!r} must be >= 0")
        else:
            clip = -1
            if c.fade_out is not None and not (math.isfinite(c.fade_out) and c.fade_out >= 0):
                raise ValueError(f"schedule[{i}].fade_out: {c.fade_out!r} must be finite and >= 0")
        k = min(max(int(math.ceil(c.t * fps - 1e-6)), 0), n_frames - 1)
        cmds.append((k, i, c, clip))
    return n_frames, cmds


def schedule_weights(library: cs.ClipLibrary, schedule: Sequence, *, duration: float,
                     fps: float = 60.0, slots: int = 4) -> _Actions:
    """The weight pass shared by the baselines (module docstring): every start joins at once.

    Args:
      library: the clips.
      schedule: :class:`crowdsync.Start` and :class:`crowdsync.Stop` commands.
      duration: seconds (frames ``ceil(duration·fps)``).
      fps: frames per second.
      slots: action slots ``A``.

    Returns:
      The per-frame actions, activations and layered weights.

    Raises:
      ValueError, TypeError: a bad schedule (naming the command and field).
    """
    n_frames, cmds = _check_schedule(library, schedule, duration, fps, slots)
    a = slots
    clips = library.clips
    by_frame: dict[int, list] = {}
    for k, i, c, clip in cmds:
        by_frame.setdefault(k, []).append((i, c, clip))
    status = [_FREE] * a
    info = [None] * a  # per slot: dict of the action's parameters
    f = n_frames
    out_clip = np.full((f, a), -1, np.int32)
    out_action = np.full((f, a), -1, np.int32)
    out_join = np.zeros((f, a))
    out_entry = np.zeros((f, a))
    out_cyc = np.zeros((f, a), bool)
    out_total = np.ones((f, a))
    out_act = np.zeros((f, a))
    out_prio = np.zeros((f, a))
    dropped = []

    def ramp(s, t):
        d = info[s]
        if status[s] == _STOPPING:
            return 0.0 if d["stop_fade"] <= 0 else min(1.0, max(0.0, d["stop_from"] - (t - d["stop_t"]) / d["stop_fade"]))
        return 1.0 if d["fade_in"] <= 0 else min(1.0, max(0.0, (t - d["join"]) / d["fade_in"]))

    def cap(s, t):
        d = info[s]
        if d["cyclic"]:
            return 1.0
        left = d["total"] - min(max(t - d["join"], 0.0), d["total"])
        if d["fade_out"] <= 0:
            return 1.0 if left > 0 else 0.0
        return min(1.0, max(0.0, left / d["fade_out"]))

    for k in range(f):
        t0, t1 = k / fps, (k + 1) / fps
        todo = sorted(by_frame.get(k, []), key=lambda x: (isinstance(x[1], cs.Start), x[1].slot, x[0]))
        for i, c, clip in todo:
            s = c.slot
            if isinstance(c, cs.Stop):
                if status[s] == _ACTIVE:
                    d = info[s]
                    d["stop_from"] = min(ramp(s, t0), cap(s, t0))
                    d["stop_t"] = t0
                    d["stop_fade"] = d["fade_out"] if c.fade_out is None else float(c.fade_out)
                    status[s] = _STOPPING
                continue
            if status[s] != _FREE:
                dropped.append(i)
                continue
            cl = clips[clip]
            status[s] = _ACTIVE
            info[s] = dict(index=i, clip=clip, join=t0, entry=cl.tau0, cyclic=cl.cyclic, total=cl.total,
                           priority=float(c.priority), fade_in=float(c.fade_in),
                           fade_out=float(c.fade_out))
        for s in range(a):
            if status[s] == _FREE:
                continue
            d = info[s]
            c_now = cap(s, t1)
            eff = min(ramp(s, t1), c_now)
            out_clip[k, s], out_action[k, s], out_join[k, s] = d["clip"], d["index"], d["join"]
            out_entry[k, s] = d["entry"]
            out_cyc[k, s], out_total[k, s] = d["cyclic"], d["total"]
            out_act[k, s], out_prio[k, s] = eff, d["priority"]
            # The slot is free for the next frame once its fade-out or its clip's end is over.
            if (status[s] == _STOPPING and eff <= 0) or c_now <= 0:
                status[s] = _FREE
    w, neutral = _layered(jnp.asarray(out_prio, jnp.float32), jnp.asarray(out_act, jnp.float32),
                          jnp.asarray(out_clip >= 0))
    starts = tuple(i for k, i, c, clip in sorted(cmds, key=lambda x: x[1]) if isinstance(c, cs.Start))
    return _Actions(fps=float(fps), frame_time=(np.arange(f) + 1.0) / fps, clip=out_clip,
                    action=out_action, join=out_join, entry=out_entry, cyclic=out_cyc, total=out_total,
                    activation=out_act.astype(np.float32), weight=np.asarray(w, np.float32),
                    neutral=np.asarray(neutral, np.float32), starts=starts, dropped=tuple(dropped))


# --- timing ----------------------------------------------------------------------------------

def _own_clock(acts: _Actions) -> np.ndarray:
    """Each action's own clock from its entry (cyclic clips wrap, one-shots clamp)."""
    tau = acts.entry + np.maximum(acts.frame_time[:, None] - acts.join, 0.0)
    tau = np.where(acts.cyclic, np.mod(tau, acts.total), np.minimum(tau, acts.total))
    return np.where(acts.clip >= 0, tau, 0.0)


def _playback(method, acts, tau, leader=None):
    delays = tuple(None if i in acts.dropped else 0.0 for i in acts.starts)
    return Playback(method=method, fps=acts.fps, frame_time=acts.frame_time, clip=acts.clip,
                    motion_time=tau, weight=acts.weight, activation=acts.activation,
                    neutral=acts.neutral, leader=leader, delays=delays)


def naive_timing(acts: _Actions) -> Playback:
    """Plain crossfade: every clip at its own clock."""
    return _playback("naive", acts, _own_clock(acts))


def normalized_timing(acts: _Actions) -> Playback:
    """One normalized phase for all cyclic clips, at the weighted mean frequency."""
    tau = _own_clock(acts)
    dt = 1.0 / acts.fps
    phi = 0.0
    playing_before = False
    for k in range(acts.clip.shape[0]):
        cyc = (acts.clip[k] >= 0) & acts.cyclic[k]
        if not cyc.any():
            playing_before = False
            continue
        if not playing_before:
            # The clips starting now (there is no other one): the first one's entry.
            first = int(np.flatnonzero(cyc)[0])
            phi = float(acts.entry[k, first] / acts.total[k, first])
        w = acts.weight[k][cyc].astype(np.float64)
        if w.sum() <= 0:
            w = acts.activation[k][cyc].astype(np.float64)
        if w.sum() <= 0:
            w = np.ones_like(w)
        phi = (phi + dt * float(np.sum(w / acts.total[k][cyc]) / np.sum(w))) % 1.0
        tau[k, cyc] = phi * acts.total[k][cyc]
        playing_before = True
    return _playback("normalized", acts, tau)


def _segment(m: Markers, tau: float):
    """``(j, prev_time, next_time)``: the marker segment around ``tau`` (cyclic markers)."""
    j = int(np.searchsorted(m.times, tau, side="right")) - 1
    n = m.times.size
    if j < 0:
        return n - 1, m.times[-1] - m.total, m.times[0]
    nxt = m.times[j + 1] if j + 1 < n else m.times[0] + m.total
    return j, m.times[j], nxt


def marker_position(leader: Markers, tau_leader: float, follower: Markers, tau_follower: float):
    """Where marker sync puts a follower, or None where it keeps its own clock.

    Args:
      leader: the leader's markers (cyclic).
      tau_leader: the leader's motion time.
      follower: the follower's markers (cyclic).
      tau_follower: the follower's current motion time (where the pair search starts).

    Returns:
      The follower's motion time in ``[0, total)``, or None without a common marker pair.
    """
    if leader.times.size == 0 or follower.times.size == 0:
        return None
    tl = tau_leader % leader.total
    j, t_prev, t_next = _segment(leader, tl)
    n = leader.times.size
    pair = (int(leader.names[j]), int(leader.names[(j + 1) % n]))
    span = t_next - t_prev
    frac = (tl - t_prev) / span if span > 0 else 0.0
    m = follower.times.size
    start, _, _ = _segment(follower, tau_follower % follower.total)
    for step in range(m):
        i = (start + step) % m
        if (int(follower.names[i]), int(follower.names[(i + 1) % m])) == pair:
            a = follower.times[i]
            b = follower.times[i + 1] if i + 1 < m else follower.times[0] + follower.total
            if m == 1:
                b = a + follower.total
            return float((a + frac * (b - a)) % follower.total)
    return None


def marker_timing(acts: _Actions, markers: Sequence[Markers]) -> Playback:
    """Marker sync: the highest-weight cyclic clip leads, the others follow by markers.

    Args:
      acts: the weight pass.
      markers: :func:`foot_markers` of every clip of the library, by clip id.
    """
    f, a = acts.clip.shape
    dt = 1.0 / acts.fps
    tau = _own_clock(acts)
    leader = np.full((f,), -1, np.int32)
    prev = np.full((a,), np.nan)  # each slot's motion time at the previous frame
    prev_action = np.full((a,), -1)
    for k in range(f):
        cyc = (acts.clip[k] >= 0) & acts.cyclic[k]
        own = np.full((a,), np.nan)
        for s in np.flatnonzero(cyc):
            if prev_action[s] == acts.action[k, s]:
                own[s] = (prev[s] + dt) % acts.total[k, s]
            else:
                own[s] = (acts.entry[k, s] + dt) % acts.total[k, s]
        if cyc.any():
            w = np.where(cyc, acts.weight[k], -1.0)
            lead = int(np.argmax(w))  # ties: the lowest slot
            leader[k] = lead
            lm = markers[acts.clip[k, lead]]
            for s in np.flatnonzero(cyc):
                if s == lead:
                    continue
                pos = marker_position(lm, own[lead], markers[acts.clip[k, s]], own[s])
                if pos is not None:
                    own[s] = pos
            tau[k, cyc] = own[cyc]
        prev = np.where(cyc, tau[k], np.nan)
        prev_action = np.where(cyc, acts.action[k], -1)
    return _playback("marker", acts, tau, leader)


def crowdsync_timing(library: cs.ClipLibrary, schedule: Sequence, *, duration: float,
                     fps: float = 60.0, slots: int = 4, **kw) -> Playback:
    """:func:`crowdsync.synchronize` as a :class:`Playback` (``kw`` go to it)."""
    tl = cs.synchronize(library, schedule, duration=duration, fps=fps, max_actions=slots, **kw)
    delays = tuple(r.delay for r in tl.commands if isinstance(r.command, cs.Start))
    return Playback(method="crowdsync", fps=float(fps), frame_time=np.asarray(tl.frame_time),
                    clip=np.asarray(tl.clip, np.int32), motion_time=np.asarray(tl.motion_time, np.float64),
                    weight=np.asarray(tl.weight, np.float32), activation=np.asarray(tl.activation, np.float32),
                    neutral=np.asarray(tl.neutral, np.float32), leader=None, delays=delays, timeline=tl)


def play_all(library: cs.ClipLibrary, schedule: Sequence, *, duration: float, fps: float = 60.0,
             slots: int = 4, methods: Sequence[str] = METHODS, **kw) -> dict[str, Playback]:
    """Every method on one schedule: ``{method: Playback}`` (``kw`` go to synchronize)."""
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise ValueError(f"methods: unknown method {bad[0]!r} (known: {', '.join(METHODS)})")
    out = {}
    if any(m != "crowdsync" for m in methods):
        acts = schedule_weights(library, schedule, duration=duration, fps=fps, slots=slots)
        markers = [foot_markers(c) for c in library.clips]
    for m in methods:
        if m == "naive":
            out[m] = naive_timing(acts)
        elif m == "normalized":
            out[m] = normalized_timing(acts)
        elif m == "marker":
            out[m] = marker_timing(acts, markers)
        else:
            out[m] = crowdsync_timing(library, schedule, duration=duration, fps=fps, slots=slots, **kw)
    return out


# --- posing and measuring --------------------------------------------------------------------

def make_rig(library: cs.ClipLibrary, skeleton: str | int | None = None) -> cs.pose.RigLibrary:
    """The clips as a :class:`crowdsync.pose.RigLibrary` (rotations), by clip id, on the
    ``skeleton`` clip's skeleton (name or id; default the neutral clip, else clip 0).

    Clips that carry local rotations (BVH, ASF/AMC, the built-in generator) are used as
    they are; clips reduced to the common joint set (:func:`clip_from_motion`: captures of
    different skeletons) are played on that set (:func:`crowdsync.pose.make_rig_library`
    with ``common=True``: rotations fitted to each clip's joints on the skeleton's bones).

    Raises:
      ValueError: a clip without poses, or clips of different skeletons.
    """
    for c in library.clips:
        if not isinstance(c.poses, cs.motion.NormalizedMotion):
            raise ValueError(f"library: clip {c.name!r} has no NormalizedMotion poses")
    common = not all(c.poses.rotations is not None for c in library.clips)
    return cs.pose.make_rig_library(library, skeleton=skeleton, common=common)


def warp_speed(pb: Playback, periods) -> np.ndarray:
    """``float64[F, A]``: each slot's motion-time speed ``dτ/dt`` over each frame.

    From the motion-time increment since the previous frame, a cyclic clip's wrap
    removed (a step back by more than half a cycle is a wrap, never a real speed); an
    action's first frame takes the speed of its second; 0 where nothing plays.

    Args:
      pb: the playback.
      periods: ``float[C]`` each clip's cycle (``inf`` for a non-cyclic clip), by clip id.
    """
    tau = np.asarray(pb.motion_time, np.float64)
    clip = pb.clip
    f, a = tau.shape
    period = np.asarray(periods, np.float64)[np.clip(clip, 0, None)]
    speed = np.ones((f, a))
    if f > 1:
        d = tau[1:] - tau[:-1]
        same = (clip[1:] == clip[:-1]) & (clip[1:] >= 0)
        d = np.where(same & (d < -0.5 * period[1:]), d + period[1:], d)
        speed[1:] = np.where(same, d * pb.fps, 1.0)
        first = np.concatenate([np.ones((1, a), bool), ~same], 0) & (clip >= 0)
        follows = np.concatenate([same[:1] & False, same], 0)  # frame k continues frame k-1
        nxt = np.concatenate([follows[1:], np.zeros((1, a), bool)], 0)
        speed[:-1] = np.where(first[:-1] & nxt[:-1], speed[1:], speed[:-1])
    return np.where(clip >= 0, speed, 0.0)


class _Frames:
    """Frame fields for :func:`crowdsync.pose.pose_frames` (one character, ``[F, A]``)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


def frames_of(pb: Playback, library: cs.ClipLibrary) -> _Frames:
    """A playback's frames as :func:`crowdsync.pose.pose_frames` reads them: the slots, the
    neutral clip at its own clock from time 0 (the end of frame 0 is ``1/fps``), and as
    ``rate`` (the speed the stage gives a clip on the frame it starts in its slot, having no
    previous motion time) the :func:`warp_speed` of the clips starting on that frame
    (weighted by their weights; 1 where none starts)."""
    nid = library.neutral
    period = library.clips[nid].total if nid >= 0 else 1.0
    clip = np.asarray(pb.clip, np.int32)
    speed = warp_speed(pb, [c.total if c.cyclic else np.inf for c in library.clips])
    starts = (clip >= 0) & np.concatenate([np.ones((1, clip.shape[1]), bool), clip[1:] != clip[:-1]], 0)
    w = np.where(starts, np.asarray(pb.weight, np.float64) + 1e-6, 0.0)
    rate = np.where(w.sum(1) > 0, np.sum(w * speed, 1) / np.maximum(w.sum(1), 1e-12), 1.0)
    return _Frames(clip=clip, motion_time=np.where(clip >= 0, pb.motion_time, 0.0).astype(np.float32),
                   weight=np.where(clip >= 0, pb.weight, 0.0).astype(np.float32),
                   neutral=np.asarray(pb.neutral, np.float32),
                   neutral_time=np.mod(pb.frame_time, period).astype(np.float32), rate=rate.astype(np.float32))


@jax.jit
def _own_speed_root(rig, clip, tau, weight, neutral, neutral_time, dt, scale):
    """The root path at the clips' own speeds: the rotation stage's root blend with every
    slot's speed 1 (its frame interpolation, normalized weights, midpoint integration)."""
    nid = jnp.maximum(rig.neutral, 0)
    ids = jnp.concatenate([jnp.maximum(clip, 0), jnp.broadcast_to(nid, clip.shape[:1] + (1,))], 1)
    taus = jnp.concatenate([tau, neutral_time[:, None]], 1)
    w = jnp.concatenate([jnp.where(clip >= 0, weight, 0.0),
                         jnp.where(rig.neutral >= 0, neutral, 0.0)[:, None]], 1)
    take = lambda x: jnp.take(x, ids, mode="clip")  # noqa: E731
    i0, i1, f = _P.frame_weights(taus, take(rig.num_frames), take(rig.fps), take(rig.cyclic))
    vel = _P.lerp(rig.root_velocity[ids, i0], rig.root_velocity[ids, i1], f[..., None])
    rate = _P.lerp(rig.heading_rate[ids, i0], rig.heading_rate[ids, i1], f)
    vel, rate = _P.blend_root(vel, rate, w)
    return _P.root_path(vel, rate, dt, scale)


def pose(pb: Playback, rig: cs.pose.RigLibrary, library: cs.ClipLibrary, *, scale: float,
         warp_root: bool = True) -> np.ndarray:
    """World joint positions of the character a playback describes (the rotation stage).

    :func:`crowdsync.pose.pose_frames` on :func:`frames_of` the playback: the neutral clip
    is one more slot, at its own clock from time 0, with the weight ``pb.neutral``. The
    stage scales each slot's root velocity and heading rate by its motion-time speed
    ``dτ/dt`` (a clip played at half speed moves its root at half speed, as its feet do).
    ``warp_root=False`` gives the stage the root path of the clips' own speeds instead
    (``root_xz``/``heading``): a time-warped clip's feet then slide by the difference.

    Args:
      pb: the playback.
      rig: :func:`make_rig` of ``library``.
      library: the clips (for the neutral clip).
      scale: the character's leg length in metres.
      warp_root: scale root motion by the warp speed.

    Returns:
      ``float32[F, J, 3]`` in metres, Y up.
    """
    fr = frames_of(pb, library)
    kw = {}
    if not warp_root:
        xz, heading = _own_speed_root(rig, *(jnp.asarray(getattr(fr, k)) for k in
                                             ("clip", "motion_time", "weight", "neutral", "neutral_time")),
                                      jnp.float32(1.0 / pb.fps), jnp.float32(scale))
        kw = dict(root_xz=xz, heading=heading)
    _, out = cs.pose.pose_frames(rig, cs.pose.init_pose_state(pb.clip.shape[1]), fr, 1.0 / pb.fps,
                                 scale=scale, **kw)
    return np.asarray(out.positions)


def measure(positions: np.ndarray, fps: float, *, frames: slice | None = None, floor: float = 0.0,
            feet=COMMON_FEET) -> dict:
    """Skating ratio and sliding speed of a character over ``frames``.

    ``floor`` is the height datum in metres, or None for the lowest toe height in ``frames``.

    Returns:
      ``dict(ratio, skating, intervals, speed (cm/s), contact, fps (the metric's), floor,
      datum)``: ``skating`` of ``intervals`` 20 fps intervals skate; ``contact``
      (interval, foot) pairs were in contact.
    """
    p = np.asarray(positions)[frames if frames is not None else slice(None)]
    r = cs.pose.skating_ratio(p, fps, feet, floor=floor)
    s = cs.pose.sliding_speed(p, fps, feet, floor=floor)
    return dict(ratio=float(r.ratio), skating=int(r.skating.sum()), intervals=int(r.skating.size),
                speed=float(s.speed), contact=int(s.contact), fps=r.fps, floor=float(r.floor),
                datum=r.datum)


ENGINE_CONTACT = dict(height=0.04, speed=0.15, release_height=0.06, release_speed=0.3)
"""The engine-like contact rule of :func:`engine_contacts` (metres, metres per second): a
foot lands when its lowest joint is within 4 cm of the floor and moves slower than
15 cm/s, and stays down until it rises above 6 cm or moves faster than 30 cm/s (the
hysteresis). The constraint stage's own rule (:func:`crowdsync.pose.contact_support`, 0.2 and
1.3 leg lengths: about 17 cm and 1.1 m/s, no hysteresis) is the loose one."""


def engine_contacts(positions: np.ndarray, fps: float, *, legs, floor: float = 0.0, height: float = 0.04,
                    speed: float = 0.15, release_height: float = 0.06, release_speed: float = 0.3) -> np.ndarray:
    """The support an engine's foot-contact rule detects on a posed character (causal, NumPy).

    Per foot, its lowest joint (ankle or toe) is measured: its height above ``floor`` and
    its 3-D speed since the previous frame (0 at frame 0). A foot lands when the height is
    below ``height`` and the speed below ``speed``; a landed foot stays down while the
    height stays below ``release_height`` and the speed below ``release_speed``.

    Args:
      positions: ``float[F, J, 3]`` world positions, metres.
      fps: frames per second.
      legs: :func:`crowdsync.pose.make_leg_joints` of the skeleton.
      floor, height, speed, release_height, release_speed: metres, metres per second.

    Returns:
      ``int8[F]`` support codes (``DS``, ``LS``, ``RS``, ``FL``) for
      :func:`crowdsync.pose.constrain_clip`'s ``support``.

    Raises:
      ValueError: bad shapes, or release thresholds below the landing ones.
    """
    p = np.asarray(positions, np.float64)
    if p.ndim != 3 or p.shape[-1] != 3:
        raise ValueError(f"positions: expected shape [F, J, 3], got {p.shape}")
    if not (0 < height <= release_height and 0 < speed <= release_speed):
        raise ValueError(f"release_height, release_speed: {release_height}, {release_speed} must be >= "
                         f"height, speed ({height}, {speed}) > 0")
    feet = np.stack([p[:, [legs.ankle[s], legs.toe[s]]] for s in (0, 1)], 1)       # [F, 2 feet, 2 joints, 3]
    h = feet[..., 1] - floor
    v = np.zeros(h.shape)
    v[1:] = np.linalg.norm(np.diff(feet, axis=0), axis=-1) * fps
    low = np.argmin(h, axis=-1)[..., None]
    h, v = np.take_along_axis(h, low, -1)[..., 0], np.take_along_axis(v, low, -1)[..., 0]   # [F, 2]
    land = (h < height) & (v < speed)
    keep = (h < release_height) & (v < release_speed)
    down = np.zeros(h.shape, bool)
    for k in range(h.shape[0]):   # the hysteresis: one pass over frames, both feet at once
        down[k] = land[k] | (keep[k] & down[k - 1]) if k else land[k]
    return np.where(down[:, 0] & down[:, 1], int(cs.Phase.DS), np.where(
        down[:, 1], int(cs.Phase.RS), np.where(down[:, 0], int(cs.Phase.LS), int(cs.Phase.FL)))).astype(np.int8)


def blending_frames(pb: Playback, eps: float = 1e-6) -> np.ndarray:
    """``bool[F]``: frames where more than one motion (the neutral included) has weight."""
    n = np.sum(pb.weight > eps, axis=1) + (pb.neutral > eps)
    return n >= 2


# --- real clips --------------------------------------------------------------------------------

def floor_of(motion: cs.motion.Motion) -> float:
    """The contact detector's floor estimate of a whole take, in metres."""
    return float(foot_features(motion).floor)


def on_floor(motion: cs.motion.Motion, floor: float | None = None) -> cs.motion.Motion:
    """The motion moved down by its floor (default :func:`floor_of`), so the floor is y = 0."""
    floor = floor_of(motion) if floor is None else float(floor)
    p = np.array(motion.positions, np.float32)
    p[..., 1] -= floor
    p.setflags(write=False)
    return dataclasses.replace(motion, positions=p)


def cut(motion: cs.motion.Motion, start: float, stop: float, name: str | None = None) -> cs.motion.Motion:
    """Frames ``[round(start·fps), round(stop·fps))`` of a motion (seconds)."""
    a, b = int(round(start * motion.fps)), int(round(stop * motion.fps))
    if not 0 <= a < b <= motion.num_frames:
        raise ValueError(f"cut: [{start}, {stop}) s is outside {motion.name!r} "
                         f"(0 to {motion.num_frames / motion.fps:.3f} s)")
    p = np.array(motion.positions[a:b])
    p.setflags(write=False)
    q = None if motion.rotations is None else np.array(motion.rotations[a:b])
    return dataclasses.replace(motion, positions=p, rotations=q, name=name or f"{motion.name}_{a}_{b}")


def clip_from_motion(motion: cs.motion.Motion, *, name: str, cyclic: bool, cycle: bool = False,
                     cycle_kw: dict | None = None) -> cs.Clip:
    """A captured motion (already on the floor, y = 0) as a clip on the common joints.

    Args:
      motion: world positions in metres, floor at 0 (:func:`on_floor`).
      name: the clip's name.
      cyclic: whether the clip loops.
      cycle: cut one gait cycle first (:func:`crowdsync.motion.extract_cycle`, ``floor=0``).
      cycle_kw: more arguments for ``extract_cycle`` (e.g. ``foot``, ``min_duration``).

    Returns:
      The clip: phases from :func:`crowdsync.motion.detect_phases` (``floor=0``), poses
      normalized and reduced to :data:`crowdsync.pose.COMMON_JOINTS`.
    """
    if cycle:
        motion = cs.motion.extract_cycle(motion, floor=0.0, **(cycle_kw or {}))
    clip = cs.motion.detect_phases(motion, cyclic=cyclic, floor=0.0, name=name)
    return dataclasses.replace(clip, poses=_P.common_joints(clip.poses))
