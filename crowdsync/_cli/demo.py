"""The ``crowdsync demo`` and ``crowdsync bench`` commands: a crowd, its metrics, a report.

**The demo.** ``N`` characters (default 1000) play the built-in clips (or the user's BVH
files): every character starts or stops something every 1-3 s at random (walk, run,
stand, jump, punch), through :meth:`crowdsync.Crowd.commands`, and the crowd is advanced
frame by frame with :meth:`crowdsync.Crowd.step`, synchronized. A sample of characters is
then posed twice with the same blend weights: synchronized (each slot at its warped
motion time) and as a *naive crossfade* (each clip at its own clock from the moment its
start was requested, as a plain crossfade starts a clip when asked; no warp), and the two are compared with the GMD foot-skating ratio and the mean
sliding speed of the feet (:func:`crowdsync.pose.skating_ratio`, :func:`crowdsync.pose.sliding_speed`,
at 20 fps, above the floor ``y = 0`` for the built-in clips). One sampled character's
commands are replayed through :func:`crowdsync.synchronize` (the same frame step) for the
timeline and warp plots. Everything lands in a report folder: ``index.html``,
``metrics.json``, PNG plots and an animated ``preview.gif``.

**Posing.** Each slot's pose is sampled at its motion time and blended with the frame's
weights (the library's neutral clip, the stand, fills the rest). The root moves by the
blended root velocity, each clip's velocity multiplied by the speed at which its motion
time advances (``dτ/dt``, from consecutive frames): a warped or rate-scaled clip moves
its root as fast as it moves its legs, so a planted foot stays planted.

**The bench.** A self-contained crowd budget: for each ``N``, the same kind of random
traffic precomputed for ``F`` frames, timed per frame with :meth:`Crowd.step` (one jitted
call and a host sync per frame, what a game loop does) and with :meth:`Crowd.run` (all
``F`` frames in one ``lax.scan``), compile time apart, medians of repeats.
"""

from __future__ import annotations

import dataclasses
import html
import json
import math
import pathlib
import sys
import time
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .. import _xla
from .. import pose as P
from .._engine import fast as _fast
from .._engine import state as S
from .._engine.algebra import Phase as _Phase
from .._engine.clips import ClipLibrary
from .._engine.crowd import Crowd
from .._engine.naive import naive_times
from .._engine.timeline import Start, Stop, synchronize
from ..motion import FootJoints, builtin_library, detect_phases, extract_cycle, read_bvh
from ..pose import (
    CONSTRAINED,
    compare_locks,
    lock_table,
    make_leg_joints,
    skating_ratio,
    sliding_speed,
)

LOOP_PRIORITY, SHOT_PRIORITY = 1.0, 2.0
LOOP_FADE, SHOT_FADE_IN, SHOT_FADE_OUT = 0.4, 0.15, 0.2
SHOT_SHARE = 0.3          # share of events that trigger a one-shot (jump, punch)


# --- clips ------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class DemoClips:
    """A clip library and what the demo does with it.

    Attributes:
      library: the :class:`ClipLibrary` (with a neutral clip).
      poses: the clips' poses padded into a :class:`crowdsync.pose.PoseLibrary` (row = clip id).
      parents: parent of each pose joint (for drawing).
      feet: the pose skeleton's feet.
      loops: ids of the cyclic clips characters switch between (walk, run).
      shots: ids of the non-cyclic one-shots (jump, punch).
      leg_length: the characters' base leg length in metres.
      floor: height datum of the metrics (0 for the built-in clips; None: lowest foot).
      source: a description for the report.
    """

    library: ClipLibrary
    poses: P.PoseLibrary
    parents: tuple[int, ...]
    feet: FootJoints
    loops: tuple[int, ...]
    shots: tuple[int, ...]
    leg_length: float
    floor: float | None
    source: str


def builtin_demo_clips() -> DemoClips:
    """The built-in clips: walk and run as loops, jump and punch as one-shots, idle neutral."""
    lib = builtin_library()
    norms = [c.poses for c in lib.clips]
    return DemoClips(
        library=lib, poses=P.make_pose_library(norms, [c.cyclic for c in lib.clips]),
        parents=tuple(norms[0].parents), feet=norms[0].feet,
        loops=(lib.index("walk"), lib.index("run")), shots=(lib.index("jump"), lib.index("punch")),
        leg_length=float(norms[0].leg_length), floor=0.0, source="built-in clips")


LOOP_MIN_SPEED = 0.5
"""Root speed (leg lengths per second) a gait cycle needs to count as locomotion."""


def load_clip(path) -> "Clip":  # noqa: F821
    """Reads one BVH file and detects its phases; a walk or run cycle is cut out of a gait.

    A take with a clean gait cycle (:func:`crowdsync.motion.extract_cycle`) that alternates the
    feet (both ``RS`` and ``LS``) and moves its root at least :data:`LOOP_MIN_SPEED` leg
    lengths per second becomes a cyclic clip of that cycle (a walk, a run); any other take
    (a jump, a punch, hops in place) is used whole, non-cyclic.
    """
    from .._engine.algebra import Phase

    path = pathlib.Path(path)
    motion = read_bvh(path)
    try:
        clip = detect_phases(extract_cycle(motion), cyclic=True, name=path.stem)
    except ValueError:
        clip = None
    if clip is not None:
        feet = {int(Phase.RS), int(Phase.LS)} <= {int(p) for p in clip.phases}
        speed = float(np.linalg.norm(np.asarray(clip.poses.root_velocity).mean(axis=0)))
        if feet and speed >= LOOP_MIN_SPEED:
            return clip
    return detect_phases(motion, cyclic=False, name=path.stem)


def user_demo_clips(folder) -> DemoClips:
    """The user's ``*.bvh`` files in ``folder`` (cyclic ones loop, the others are one-shots).

    Clips are brought to the common leg skeleton (:func:`crowdsync.pose.common_joints`) so that
    any skeletons can blend; the built-in stand is the neutral clip.

    Raises:
      ValueError: no ``.bvh`` file, or no file usable as a loop or a one-shot.
      crowdsync.motion.MotionFileError: a malformed file.
    """
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise ValueError(f"--clips: {str(folder)!r} is not a folder")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".bvh")
    if not files:
        raise ValueError(f"--clips: no .bvh files in {str(folder)!r}")
    clips = [load_clip(p) for p in files]
    idle = builtin_library()["idle"]
    names = {c.name for c in clips}
    neutral = "idle" if "idle" not in names else "crowdsync_idle"
    idle = dataclasses.replace(idle, name=neutral)
    lib = ClipLibrary(clips + [idle], capacity=len(clips) + 2, neutral=neutral)
    norms = [P.common_joints(c.poses) for c in lib.clips]
    loops = tuple(i for i, c in enumerate(clips) if c.cyclic)
    shots = tuple(i for i, c in enumerate(clips) if not c.cyclic)
    if not loops and not shots:  # pragma: no cover - clips is never empty here
        raise ValueError(f"--clips: no usable clip in {str(folder)!r}")
    legs = [c.poses.leg_length for c in clips]
    return DemoClips(
        library=lib, poses=P.make_pose_library(norms, [c.cyclic for c in lib.clips]),
        parents=P.COMMON_PARENTS, feet=P.COMMON_FEET, loops=loops, shots=shots,
        leg_length=float(np.median(legs)), floor=None,
        source=f"{len(clips)} BVH files from {folder} ({len(loops)} loops, {len(shots)} one-shots)")


# --- command traffic ----------------------------------------------------------------------

class Traffic:
    """Random command traffic: each character starts or stops something every 1-3 s.

    At each of its events a character either triggers a one-shot (jump, punch) in a free
    slot, or changes its locomotion: from standing, walking or running to one of the
    others. Going from one loop to another starts the new loop in a free slot and stops
    the old one only when the new one has joined (a synchronized start may wait for a
    compatible step; stopping at once would let the stand fill the gap). A character whose
    locomotion start was dropped keeps its old loop. Vectorized over characters.

    Args:
      clips: the :class:`DemoClips`.
      num_characters: ``N``.
      slots: ``A``.
      fps: frame rate.
      rng: a ``numpy.random.Generator``.
      log: characters whose commands are recorded (as :class:`Start`/:class:`Stop`).
    """

    def __init__(self, clips: DemoClips, num_characters: int, slots: int, fps: float,
                 rng: np.random.Generator, log: Sequence[int] = ()):
        self.clips = clips
        self.n, self.a, self.fps, self.rng = num_characters, slots, float(fps), rng
        self.next_t = rng.uniform(0.0, 1.0, num_characters)
        self.loop_slot = np.full(num_characters, -1)      # the loop playing (or joining)
        self.loop_clip = np.full(num_characters, -1)
        self.old_slot = np.full(num_characters, -1)       # the loop to stop once the new joins
        self.old_clip = np.full(num_characters, -1)
        self.log = {int(i): [] for i in log}
        self.starts = self.stops = self.no_slot = 0
        self.issued = np.full((num_characters, slots), -1)   # frame of a start not yet joined

    def frame(self, k: int, status: np.ndarray, joined: np.ndarray | None = None):
        """The command arguments of frame ``k`` (a dict for :meth:`Crowd.commands`) or None.

        Args:
          k: the frame index (time ``k / fps``).
          status: ``int8[N, A]`` slot status after the previous frame.
          joined: ``bool[N, A]`` slots that joined in the previous frame (None: none).
        """
        n, a, rng, c = self.n, self.a, self.rng, self.clips
        t = k / self.fps
        rows = np.arange(n)
        start = np.zeros((n, a), bool)
        stop = np.zeros((n, a), bool)
        clip = np.zeros((n, a), np.int64)
        prio = np.full((n, a), LOOP_PRIORITY)
        fin = np.full((n, a), LOOP_FADE)
        fout = np.full((n, a), LOOP_FADE)
        cur = np.maximum(self.loop_slot, 0)
        switching = self.old_slot >= 0
        # A switch resolves: the new loop joined (stop the old one), or it was dropped.
        if joined is not None:
            done = switching & (self.loop_slot >= 0) & joined[rows, cur]
            stop[rows[done], self.old_slot[done]] = True
            self.old_slot[done] = -1
            self.old_clip[done] = -1
        lost = (self.loop_slot >= 0) & (status[rows, cur] == S.FREE)
        back = lost & (self.old_slot >= 0)
        self.loop_slot[lost] = np.where(back[lost], self.old_slot[lost], -1)
        self.loop_clip[lost] = np.where(back[lost], self.old_clip[lost], -1)
        self.old_slot[lost] = -1
        self.old_clip[lost] = -1
        due = self.next_t <= t + 1e-9
        if due.any():
            self.next_t[due] = t + rng.uniform(1.0, 3.0, int(due.sum()))
            free = status == S.FREE
            has_free = free.any(axis=1)
            first_free = np.argmax(free, axis=1)
            shot = due & (rng.random(n) < SHOT_SHARE) & (len(c.shots) > 0)
            loop = due & ~shot & (len(c.loops) > 0) & (self.old_slot < 0)
            # One-shots.
            go = shot & has_free
            fs = first_free[go]
            start[go, fs] = True
            clip[go, fs] = rng.choice(np.asarray(c.shots), int(go.sum())) if go.any() else 0
            prio[go, fs] = SHOT_PRIORITY
            fin[go, fs] = SHOT_FADE_IN
            fout[go, fs] = SHOT_FADE_OUT
            self.no_slot += int((shot & ~has_free).sum())
            # Locomotion: choose among stand (-1) and the loops, other than the current one.
            options = np.asarray((-1,) + tuple(c.loops))
            pick = rng.integers(0, len(options) - 1, n)
            cur_pos = np.argmax(options[None, :] == self.loop_clip[:, None], axis=1)  # stand: 0
            new = options[np.where(pick >= cur_pos, pick + 1, pick)]
            blocked = loop & (new >= 0) & ~has_free
            self.no_slot += int(blocked.sum())
            change = loop & ~blocked
            halt = change & (new < 0) & (self.loop_slot >= 0)     # to standing: stop now
            stop[rows[halt], self.loop_slot[halt]] = True
            go = change & (new >= 0)
            fs = first_free[go]
            start[go, fs] = True
            clip[go, fs] = new[go]
            swap = go & (self.loop_slot >= 0)
            self.old_slot[swap] = self.loop_slot[swap]
            self.old_clip[swap] = self.loop_clip[swap]
            self.loop_slot[change] = np.where(new[change] >= 0, first_free[change], -1)
            self.loop_clip[change] = new[change]
        if not (start.any() or stop.any()):
            return None
        self.starts += int(start.sum())
        self.stops += int(stop.sum())
        self.issued[start] = k
        for i, rec in self.log.items():
            for s in np.flatnonzero(stop[i]):
                rec.append(Stop(t, int(s)))
            for s in np.flatnonzero(start[i]):
                rec.append(Start(t, int(s), int(clip[i, s]), priority=float(prio[i, s]),
                                 fade_in=float(fin[i, s]), fade_out=float(fout[i, s])))
        return dict(start=start, clip=clip, priority=prio, fade_in=fin, fade_out=fout, stop=stop)


# --- posing -------------------------------------------------------------------------------

@jax.jit
def _pose_batch(plib, clip_ids, taus, speed, weights, dt, scale):
    """World positions of ``S`` characters over ``F`` frames.

    Args:
      plib: the :class:`PoseLibrary`.
      clip_ids: ``int32[S, F, A]`` clip of each slot (the neutral included as a slot).
      taus: ``float32[S, F, A]`` motion times.
      speed: ``float32[S, F, A]`` motion-time speed ``dτ/dt`` of each slot.
      weights: ``float32[S, F, A]`` blend weights.
      dt: ``float32[]`` seconds per frame.
      scale: ``float32[S]`` leg lengths in metres.

    Returns:
      ``(float32[S, F, J, 3] positions, float32[S, F, 2] root, float32[S, F] heading)``.
    """
    pose = P.sample_library(plib, clip_ids, taus)
    local = P.blend_poses(pose.local, weights)
    vel, rate = P.blend_root(pose.root_velocity * speed[..., None], pose.heading_rate * speed, weights)
    root, heading = jax.vmap(P.root_path, in_axes=(0, 0, None, 0))(vel, rate, dt, scale)
    return P.to_world(local, root, heading, scale[:, None]), root, heading


def _cycle_lengths(plib: P.PoseLibrary) -> np.ndarray:
    """Seconds of one loop of each pose row (``inf`` for a non-cyclic clip)."""
    n = np.asarray(plib.num_frames, np.float64)
    fps = np.asarray(plib.fps, np.float64)
    return np.where(np.asarray(plib.cyclic), n / fps, np.inf)


def motion_speed(clip_ids: np.ndarray, taus: np.ndarray, cycles: np.ndarray, dt: float) -> np.ndarray:
    """``dτ/dt`` of each slot from frame ``f`` to ``f + 1`` (wraps undone; 1 where the clip changes).

    Args:
      clip_ids: ``int[..., F, A]`` (-1 where nothing plays).
      taus: ``float[..., F, A]`` motion times (kept modulo the cycle for cyclic clips).
      cycles: ``float[C]`` cycle length of each clip (``inf``: non-cyclic).
      dt: seconds per frame.

    Returns:
      ``float32[..., F, A]``.
    """
    taus = np.asarray(taus, np.float64)
    d = np.diff(taus, axis=-2)
    cyc = cycles[np.clip(clip_ids[..., 1:, :], 0, cycles.size - 1)]
    finite = np.isfinite(cyc)
    safe = np.where(finite, cyc, 1.0)
    d = np.where(finite, d - np.round(d / safe) * safe, d)
    same = (clip_ids[..., 1:, :] == clip_ids[..., :-1, :]) & (clip_ids[..., 1:, :] >= 0)
    sp = np.where(same, d / dt, 1.0)
    sp = np.concatenate([sp, sp[..., -1:, :]], axis=-2)
    return np.clip(sp, 0.0, 10.0).astype(np.float32)


def pose_characters(clips: DemoClips, clip_ids, taus, weights, neutral, dt: float, scale,
                    *, naive: bool = False, rate=None, requested=None):
    """Poses ``S`` characters from crowd frames, synchronized or as a naive crossfade.

    Args:
      clips: the :class:`DemoClips`.
      clip_ids: ``int[S, F, A]`` from ``Frame.clip``.
      taus: ``float[S, F, A]`` from ``Frame.motion_time`` (ignored when ``naive``).
      weights: ``float[S, F, A]`` from ``Frame.weight``.
      neutral: ``float[S, F]`` from ``Frame.neutral``.
      dt: seconds per frame.
      scale: ``float[S]`` leg lengths in metres.
      naive: play each clip at its own clock from its start instead of ``taus``.
      rate: ``float[S, F]`` playback rates (default 1).
      requested: for ``naive``, the request frames of :func:`naive_times`.

    Returns:
      ``(positions float32[S, F, J, 3], root float32[S, F, 2], heading float32[S, F])``.
    """
    clip_ids = np.asarray(clip_ids)
    s, f, a = clip_ids.shape
    r = np.ones((s, f), np.float32) if rate is None else np.asarray(rate, np.float32)
    cycles = _cycle_lengths(clips.poses)
    if naive:
        t = naive_times(clip_ids, dt, r, requested)
        sp = np.broadcast_to(r[..., None], t.shape).astype(np.float32)
    else:
        t = np.asarray(taus, np.float32)
        sp = motion_speed(clip_ids, t, cycles, dt)
    nid = clips.library.neutral
    if nid < 0:
        raise ValueError("clips: the library has no neutral clip to fill the remaining weight")
    t_idle = np.mod(np.cumsum(np.broadcast_to(r, (s, f)) * dt, axis=1), cycles[nid] if np.isfinite(cycles[nid]) else 1e9)
    ids = np.concatenate([np.maximum(clip_ids, 0), np.full((s, f, 1), nid)], -1).astype(np.int32)
    taus_all = np.concatenate([t, t_idle[..., None]], -1).astype(np.float32)
    speed = np.concatenate([sp, r[..., None]], -1).astype(np.float32)
    w = np.concatenate([np.where(clip_ids >= 0, weights, 0.0), np.asarray(neutral)[..., None]], -1)
    out = _pose_batch(clips.poses, jnp.asarray(ids), jnp.asarray(taus_all), jnp.asarray(speed),
                      jnp.asarray(w, jnp.float32), jnp.float32(dt), jnp.asarray(scale, jnp.float32))
    return tuple(np.asarray(x) for x in out)


def phases_at(library: ClipLibrary, clip_ids, taus) -> np.ndarray:
    """The phase each clip shows at its motion time (host-side, from the clips' sequences).

    Args:
      library: the clips.
      clip_ids: ``int[...]`` (-1: nothing, reported as ``DS``).
      taus: ``float[...]`` motion times in seconds (including each clip's ``tau0``).

    Returns:
      ``int8[...]`` phase codes (a non-cyclic clip past its end shows its last phase).
    """
    clips = library.clips
    length = max(c.length for c in clips)
    cum = np.full((len(clips), length + 1), np.inf)
    ph = np.zeros((len(clips), length), np.int8)
    for i, c in enumerate(clips):
        cum[i, 0] = 0.0
        cum[i, 1:c.length + 1] = np.cumsum(c.durations)
        ph[i, :c.length] = c.phases
    tau0 = np.array([c.tau0 for c in clips])
    total = np.array([c.total for c in clips])
    cyc = np.array([c.cyclic for c in clips])
    n = np.array([c.length for c in clips])
    ids = np.asarray(clip_ids)
    cid = np.clip(ids, 0, len(clips) - 1)
    rel = np.asarray(taus, np.float64) - tau0[cid]
    rel = np.where(cyc[cid], np.mod(rel, total[cid]), rel)
    e = (rel[..., None] >= cum[cid][..., 1:]).sum(-1)
    e = np.minimum(e, n[cid] - 1)
    return np.where(ids >= 0, ph[cid, e], 0).astype(np.int8)


def blended_support(library: ClipLibrary, clip_ids, taus, weights, *, min_weight: float = 1e-3):
    """The phase the weighted clips of each frame combine to (``ERR``: a right foot
    planted in one clip while another plants the left), counting the slots whose weight
    exceeds ``min_weight``.

    Returns:
      ``int64[...]`` phase codes over the leading axes of ``clip_ids`` (``[..., A]``).
    """
    from .._engine.algebra import COMBINE_TABLE

    ph = phases_at(library, clip_ids, taus)
    ph = np.where((np.asarray(weights) > min_weight) & (np.asarray(clip_ids) >= 0), ph, 0)
    table = np.asarray(COMBINE_TABLE)
    acc = np.zeros(ph.shape[:-1], np.int64)
    for a in range(ph.shape[-1]):
        acc = table[acc, ph[..., a]]
    return acc


def incompatible_frames(library: ClipLibrary, clip_ids, taus, weights, *, min_weight: float = 1e-3):
    """Which frames blend phases that combine to ``ERR`` (:func:`blended_support`).

    Returns:
      ``bool[...]`` over the leading axes of ``clip_ids`` (``[..., A]``).
    """
    from .._engine.algebra import Phase

    return blended_support(library, clip_ids, taus, weights, min_weight=min_weight) == int(Phase.ERR)


# --- progress and statistics --------------------------------------------------------------

def say(message: str, enabled: bool = True, stream=None) -> None:
    """One progress line on stderr (what the demo is doing, and how long it should take)."""
    if enabled:
        out = stream if stream is not None else sys.stderr
        out.write(message + "\n")
        out.flush()


FIRST_COMPILE_S = {"crowd": 40, "pose": 15, "fast": 5}
ENGINES = {True: "the compiled CPU frame", False: "the XLA engine"}
"""How the demo names the crowd engine that ran (``Crowd.fast``)."""
"""Seconds the demo's kernels took to compile the first time on this project's 2-core
machine (jax 0.10.2, CPU, lightly loaded): the estimates printed before compiling."""


def _cache_note() -> str:
    from .. import _xla

    if _xla.CACHE_DIR is None:
        return "the compile cache is off, so every run compiles"
    return f"later runs load the compiled kernels from {_xla.CACHE_DIR}"


class Progress:
    """A plain-text progress bar on stderr (one updating line on a terminal, else 10 % lines)."""

    def __init__(self, total: int, label: str, *, enabled: bool = True, stream=None):
        self.total, self.label, self.enabled = max(int(total), 1), label, enabled
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.shown = -1
        self.t0 = time.perf_counter()

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        frac = min(max(done / self.total, 0.0), 1.0)
        pct = int(frac * 100)
        if self.tty:
            if pct == self.shown and done != self.total:
                return
            bar = "#" * int(frac * 30)
            el = time.perf_counter() - self.t0
            self.stream.write(f"\r{self.label} [{bar:<30}] {pct:3d}%  {done}/{self.total}  {el:5.1f} s")
            self.stream.flush()
            self.shown = pct
        elif pct // 10 != self.shown // 10 or (done == self.total and self.shown != 100):
            self.stream.write(f"{self.label}: {pct:3d}%  {done}/{self.total}\n")
            self.stream.flush()
            self.shown = pct

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _stats(x) -> dict:
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"count": 0, "median": 0.0, "mean": 0.0, "p95": 0.0, "max": 0.0}
    return {"count": int(x.size), "median": float(np.median(x)), "mean": float(x.mean()),
            "p95": float(np.percentile(x, 95)), "max": float(x.max())}


def _finite(obj):
    """``obj`` with every non-finite float replaced by 0 (metrics.json holds finite figures)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else 0.0
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


machine = _xla.machine_line  # a short description of this machine


# --- the demo -----------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class DemoResult:
    """What :func:`run_demo` measured (``metrics`` is what ``metrics.json`` holds)."""

    metrics: dict
    out: pathlib.Path | None
    files: tuple[str, ...]


DEMO_SLOTS = 4
"""Action slots of the demo's crowd."""


def demo_crowd(clips: DemoClips, n: int, fps: float, seed: int, sample: int):
    """The demo's crowd, measured sample, character sizes and traffic for a seed.

    Returns:
      ``(crowd, sample_idx int[K], scale float64[N] leg lengths in metres, traffic)``.
    """
    rng = np.random.default_rng(seed)
    crowd = Crowd(clips.library, n, slots=DEMO_SLOTS)
    sample_idx = np.sort(rng.choice(n, size=min(sample, n), replace=False))
    scale = clips.leg_length * rng.uniform(0.9, 1.1, n)
    return crowd, sample_idx, scale, Traffic(clips, n, DEMO_SLOTS, fps, rng, log=sample_idx)


def run_demo(*, characters: int = 1000, seconds: float = 10.0, fps: float = 60.0, seed: int = 0,
             clips_dir=None, out="crowdsync-report", sample: int = 32, preview: int = 3,
             preview_seconds: float = 6.0, progress: bool = True, report: bool = True) -> DemoResult:
    """Runs the demo crowd and writes its report (module docstring).

    Args:
      characters: ``N`` (>= 1).
      seconds: simulated seconds (> 0).
      fps: frame rate (> 0).
      seed: seed of the random traffic and sizes.
      clips_dir: a folder of BVH files to use instead of the built-in clips.
      out: the report folder (created; existing report files are overwritten).
      sample: how many characters are posed and measured for foot skating.
      preview: characters side by side in ``preview.gif`` (0: no GIF).
      preview_seconds: length of the GIF.
      progress: show a progress bar on stderr.
      report: write the report folder (else only measure).

    Returns:
      :class:`DemoResult`.

    Raises:
      ValueError, TypeError: bad arguments; crowdsync.motion.MotionFileError: a bad BVH file.
    """
    from .._engine import validate as V

    n = V.check_int("--characters", characters, minimum=1)
    seconds = V.check_float("--seconds", seconds, positive=True)
    fps = V.check_float("--fps", fps, positive=True)
    seed = V.check_int("--seed", seed)
    sample = V.check_int("--sample", sample, minimum=1)
    preview = V.check_int("--preview", preview, minimum=0)
    clips = builtin_demo_clips() if clips_dir is None else user_demo_clips(clips_dir)
    lib = clips.library
    frames = max(1, int(round(seconds * fps)))
    dt = 1.0 / fps
    slots = DEMO_SLOTS
    crowd, sample_idx, scale, traffic = demo_crowd(clips, n, fps, seed, sample)

    if crowd.fast:
        say(f"preparing the crowd step for {n:,} characters: the compiled CPU frame "
            f"(built once per machine, about {FIRST_COMPILE_S['fast']} s, in {_fast.cache_folder()})", progress)
    else:
        say(f"compiling the crowd step for {n:,} characters (first run: about "
            f"{FIRST_COMPILE_S['crowd']} s on an idle 2-core machine, more when it is busy; "
            f"{_cache_note()})", progress)
    t0 = time.perf_counter()
    warm, fr = crowd.step(crowd.init(), None, dt)
    jax.block_until_ready(fr)
    compile_s = time.perf_counter() - t0
    del warm, fr
    say(f"  ready in {compile_s:.1f} s; running {frames} frames", progress)

    state = crowd.init()
    status = np.zeros((n, slots), np.int8)
    s_clip = np.zeros((len(sample_idx), frames, slots), np.int32)
    s_tau = np.zeros((len(sample_idx), frames, slots), np.float32)
    s_w = np.zeros((len(sample_idx), frames, slots), np.float32)
    s_neutral = np.zeros((len(sample_idx), frames), np.float32)
    s_req = np.full((len(sample_idx), frames, slots), -1, np.int64)
    s_sup = np.zeros((len(sample_idx), frames), np.int8)
    step_ms = np.zeros(frames)
    counts = dict(joins=0, dropped_starts=0, releases=0, clamps=0, overflows=0, stops_ignored=0,
                  rate_clamped=0, pending_character_frames=0)
    delays = []
    bar = Progress(frames, "crowd", enabled=progress)
    joined = None
    for k in range(frames):
        kw = traffic.frame(k, status, joined)
        cmds = crowd.commands(**kw) if kw is not None else None
        t0 = time.perf_counter()
        state, fr = crowd.step(state, cmds, dt)
        jax.block_until_ready(fr)
        step_ms[k] = 1e3 * (time.perf_counter() - t0)
        (status, joined, dropped, released, clamped, overflow, ignored, rclamp, pending,
         clip, tau, w, neu, sup) = jax.device_get(
            (fr.status, fr.joined, fr.dropped, fr.released, fr.clamped, fr.overflow,
             fr.stop_ignored, fr.rate_clamped, fr.pending, fr.clip, fr.motion_time, fr.weight,
             fr.neutral, fr.support))
        j = joined & (traffic.issued >= 0)
        delays.extend(((k - traffic.issued[j]) * dt).tolist())
        s_req[:, k] = np.where(j[sample_idx], traffic.issued[sample_idx], -1)
        traffic.issued[j | dropped] = -1
        counts["joins"] += int(joined.sum())
        counts["dropped_starts"] += int(dropped.sum())
        counts["releases"] += int(released.sum())
        counts["clamps"] += int(clamped.sum())
        counts["overflows"] += int(overflow.sum())
        counts["stops_ignored"] += int(ignored.sum())
        counts["rate_clamped"] += int(rclamp.sum())
        counts["pending_character_frames"] += int(pending.sum())
        s_clip[:, k] = clip[sample_idx]
        s_tau[:, k] = tau[sample_idx]
        s_w[:, k] = w[sample_idx]
        s_neutral[:, k] = neu[sample_idx]
        s_sup[:, k] = sup[sample_idx]
        bar.update(k + 1)
    bar.close()
    counts.update(starts=traffic.starts, stops=traffic.stops, events_without_free_slot=traffic.no_slot)

    say(f"posing {len(sample_idx)} sampled characters both ways (first run: about "
        f"{FIRST_COMPILE_S['pose']} s to compile)", progress)
    t0 = time.perf_counter()
    sc = scale[sample_idx]
    pos_s, root_s, head_s = pose_characters(clips, s_clip, s_tau, s_w, s_neutral, dt, sc)
    pos_n, root_n, head_n = pose_characters(clips, s_clip, s_tau, s_w, s_neutral, dt, sc, naive=True,
                                            requested=s_req)
    feet = clips.feet
    sk_s = skating_ratio(pos_s, fps, feet, floor=clips.floor)
    sk_n = skating_ratio(pos_n, fps, feet, floor=clips.floor)
    sl_s = sliding_speed(pos_s, fps, feet, floor=clips.floor)
    sl_n = sliding_speed(pos_n, fps, feet, floor=clips.floor)
    t_naive = naive_times(s_clip, dt, requested=s_req)
    bad_s = incompatible_frames(lib, s_clip, s_tau, s_w)
    sup_n = blended_support(lib, s_clip, t_naive, s_w)
    bad_n = sup_n == int(_Phase.ERR)
    pose_s = time.perf_counter() - t0
    say(f"  posed in {pose_s:.1f} s", progress)

    say("support constraints: synchronized with the lock its support drives, naive with the lock "
        "contacts detected on its pose drive", progress)
    t0 = time.perf_counter()
    locks = compare_locks(pos_s, s_sup, pos_n, make_leg_joints(feet, clips.parents), dt=dt, scale=sc,
                          feet=feet)
    con_s, con_n = locks["synchronized"]["lock"]["positions"], locks["naive"]["lock"]["positions"]
    sk_cs = skating_ratio(con_s, fps, feet, floor=clips.floor)
    sk_cn = skating_ratio(con_n, fps, feet, floor=clips.floor)
    constraints_s = time.perf_counter() - t0
    say(f"  constrained in {constraints_s:.1f} s", progress)

    run_ms = step_ms[1:] if frames > 1 else step_ms
    metrics = {
        "characters": n, "seconds": seconds, "fps": fps, "frames": frames, "seed": seed,
        "slots": slots, "clips": list(lib.names), "source": clips.source, "machine": machine(),
        "compile_s": compile_s, "engine": ENGINES[crowd.fast],
        "ms_per_frame": {"median": float(np.median(run_ms)), "mean": float(run_ms.mean()),
                         "p90": float(np.percentile(run_ms, 90)), "min": float(run_ms.min())},
        "character_frames_per_s": float(n / (np.median(run_ms) / 1e3)),
        "skating": {
            "sample_characters": int(len(sample_idx)), "metric_fps": sk_s.fps,
            "floor": "y = 0" if clips.floor is not None else "lowest foot height per character",
            "sync": {"ratio_mean": float(sk_s.ratio.mean()), "ratio_max": float(sk_s.ratio.max()),
                     "sliding_cm_s": float(np.nanmean(sl_s.speed)) if np.isfinite(sl_s.speed).any() else 0.0},
            "naive": {"ratio_mean": float(sk_n.ratio.mean()), "ratio_max": float(sk_n.ratio.max()),
                      "sliding_cm_s": float(np.nanmean(sl_n.speed)) if np.isfinite(sl_n.speed).any() else 0.0},
        },
        "constraints": lock_table(locks),
        "incompatible_blend_frames": {
            "sync": float(bad_s.mean()), "naive": float(bad_n.mean()),
            "what": "share of sampled character-frames whose weighted clips show phases "
                    "combining to ERR (one clip on the right foot, another on the left)"},
        "start_delay_s": _stats(delays),
        "counts": counts,
        "pose_s": pose_s,
        "constraints_s": constraints_s,
    }
    files: list[str] = []
    out_path = None
    if report:
        out_path = pathlib.Path(out)
        out_path.mkdir(parents=True, exist_ok=True)
        say(f"writing the report in {out_path}: replaying up to {MECHANISM_CANDIDATES} sampled "
            "characters through synchronize (its first call takes about 15 s to trace and "
            "compile), plots, then preview.gif", progress)
        t0 = time.perf_counter()
        # The versions compared, in drawing order (each plot takes this list).
        versions = {
            "synchronized": Version(pos_s, root_s, head_s, sk_s.ratio, s_tau),
            "naive crossfade": Version(pos_n, root_n, head_n, sk_n.ratio, t_naive, sup_n),
            "synchronized + support lock": Version(con_s, _moved_root(root_s, pos_s, con_s), head_s,
                                                   sk_cs.ratio, s_tau),
            "naive + contact lock": Version(con_n, _moved_root(root_n, pos_n, con_n), head_n, sk_cn.ratio,
                                            t_naive, sup_n),
        }
        files = _write_report(out_path, clips, metrics, traffic, sample_idx, s_clip, s_w,
                              versions, np.asarray(delays), frames, fps, seconds, preview,
                              preview_seconds, progress)
        say(f"  written in {time.perf_counter() - t0:.1f} s", progress)
    metrics = _finite(metrics)
    if report:
        (out_path / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        files = ["metrics.json"] + files
        _write_html(out_path, metrics, files)
        files = ["index.html"] + files
    return DemoResult(metrics=metrics, out=out_path, files=tuple(files))




def _moved_root(root, raw, constrained):
    """The root on the floor after the constraint stage moved the pose (``float32[S, F, 2]``)."""
    return root + (constrained[:, :, 0] - raw[:, :, 0])[..., [0, 2]]


def summary(metrics: dict) -> str:
    """The demo's printed summary."""
    m = metrics
    sk = m["skating"]
    d = m["start_delay_s"]
    c = m["counts"]
    ms = m["ms_per_frame"]
    lines = [
        f"crowdsync demo: {m['characters']} characters, {m['frames']} frames at {m['fps']:g} fps "
        f"({m['seconds']:g} s), {m['source']}",
        f"  crowd step      {ms['median']:.2f} ms per frame (median; p90 {ms['p90']:.2f}, "
        f"min {ms['min']:.2f}); compile {m['compile_s']:.1f} s apart; {m.get('engine', ENGINES[False])}",
        f"                  {m['character_frames_per_s']:,.0f} character-frames per second",
        f"  foot skating    on {sk['sample_characters']} characters, GMD ratio at {sk['metric_fps']:g} fps, "
        f"floor {sk['floor']}",
        f"                  synchronized    ratio {sk['sync']['ratio_mean']:.4f}  "
        f"sliding {sk['sync']['sliding_cm_s']:.2f} cm/s",
        f"                  naive crossfade ratio {sk['naive']['ratio_mean']:.4f}  "
        f"sliding {sk['naive']['sliding_cm_s']:.2f} cm/s",
        "  constraints     GMD ratio at y = 0 | at the lowest toe, planted-foot slide, pops at release",
        *(_constraint_line(label, metrics["constraints"][label]) for _, _, label in CONSTRAINED),
        f"  incompatible    blends of RS with LS: synchronized {100 * m['incompatible_blend_frames']['sync']:.2f} % "
        f"of frames, naive {100 * m['incompatible_blend_frames']['naive']:.2f} %",
        f"  start delays    median {d['median']:.3f} s, p95 {d['p95']:.3f} s, max {d['max']:.3f} s "
        f"({d['count']} joins)",
        f"  commands        {c['starts']} starts, {c['stops']} stops; dropped starts {c['dropped_starts']}, "
        f"releases {c['releases']}, clamps {c['clamps']}, overflows {c['overflows']}",
    ]
    return "\n".join(lines)


def _constraint_line(label: str, row: dict) -> str:
    line = (f"    {label:<28} {row['ratio_y0']:.4f} | {row['ratio_window']:.4f}  "
            f"slide {row['slide_cm_s']:.2f} cm/s")
    if "pops" in row:
        line += (f"  pops {row['pops']} of {row['releases']} releases (gap p95 "
                 f"{100 * row['release_gap_p95_m']:.1f} cm)")
    return line


# --- the report ---------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Version:
    """One way of playing the sampled characters' clips (synchronized, naive crossfade, ...).

    Attributes:
      positions: ``float32[S, F, J, 3]`` world joint positions, metres.
      root: ``float32[S, F, 2]`` root position on the floor.
      heading: ``float32[S, F]`` heading, radians.
      ratio: ``float[S]`` GMD foot-skating ratio of each sampled character.
      motion_time: ``float32[S, F, A]`` the motion time each slot played.
      support: ``int[S, F]`` the phase its weighted clips combine to per frame (None: the
        synchronized support, taken from the timeline).
    """

    positions: np.ndarray
    root: np.ndarray
    heading: np.ndarray
    ratio: np.ndarray
    motion_time: np.ndarray
    support: np.ndarray | None = None


MECHANISM_CANDIDATES = 8
"""Sampled characters replayed through :func:`synchronize` (about a second each) to find one
that shows the mechanism."""


def representative(gain: np.ndarray, count: int) -> list[tuple[int, float]]:
    """``count`` sampled characters at evenly spaced quantiles of ``gain`` (median for one).

    Returns:
      ``[(index into the sample, quantile in [0, 1])]``, lowest gain first.
    """
    order = np.argsort(np.asarray(gain), kind="stable")
    out = []
    for k in range(count):
        q = (k + 0.5) / count
        out.append((int(order[int(round(q * (order.size - 1)))]), q))
    return out


def find_mechanism(lib: ClipLibrary, traffic: "Traffic", sample_idx, conflict, seconds: float,
                   fps: float, slots: int):
    """The sampled character and moment that show synchronization at work.

    Each candidate's commands are replayed through :func:`synchronize` (the crowd's own
    frame step). A moment is a step where an element was held (rule 2); it scores by
    whether a start was delayed within a second of it and by how many frames the naive
    crossfade of the same clips and weights blends ``RS`` with ``LS`` within that second.

    Args:
      conflict: ``bool[S, F]`` naive-crossfade ``ERR`` frames of the sampled characters.

    Returns:
      ``(index into the sample, timeline, moment in seconds or None, what it shows: dict)``.
    """
    best = None
    total_held = replayed = 0
    for i, who in enumerate(list(sample_idx)[:MECHANISM_CANDIDATES]):
        sched = traffic.log[int(who)]
        if not sched:
            continue
        tl = synchronize(lib, sched, duration=seconds, fps=fps, max_actions=slots)
        ft = np.asarray(tl.frame_time, np.float64)
        held = np.asarray(tl.step_held) & ~np.asarray(tl.step_released)
        total_held += int(held.sum())
        replayed += 1
        joins = np.array([r.join_time for r in tl.commands if isinstance(r.command, Start)
                          and r.delay is not None and r.delay > 1e-6], np.float64)
        bad = np.asarray(conflict[i][:ft.size])
        moments = [float(tl.step_start[k]) for k in np.flatnonzero(held.any(axis=1))]
        if not moments:
            moments = [float(t) for t in joins] or [None]
        for t in moments:
            if t is None:
                score = (0, 0, 0, 0)
            else:
                near = np.abs(ft - t) <= 1.0
                n_bad = int(bad[near[:bad.size]].sum())
                score = (int(held.any()), int(np.any(np.abs(joins - t) <= 1.0)), int(n_bad > 0), n_bad)
            if best is None or score > best[0]:
                best = (score, i, tl, t)
        if best is not None and all(best[0][:3]):
            break                                   # a hold, a delay and a conflict: enough
    if best is None:
        return None
    score, i, tl, t = best
    shows = {"hold": bool(score[0]), "delayed_start": bool(score[1]),
             "naive_conflict": bool(score[2]), "naive_conflict_frames": int(score[3]),
             "replayed_characters": replayed, "held_elements_in_all_replays": total_held}
    return i, tl, t, shows


def _most_bent_slot(tl, lib: ClipLibrary, lo: float, hi: float) -> int:
    """The slot whose warp speed ``dτ/dt`` departs most from 1 within ``[lo, hi]`` seconds."""
    t = np.asarray(tl.frame_time, np.float64)
    cycles = np.array([c.total if c.cyclic else np.inf for c in lib.clips])
    sp = motion_speed(np.asarray(tl.clip)[None], np.asarray(tl.motion_time)[None], cycles,
                      1.0 / tl.fps)[0]
    inside = (t >= lo) & (t <= hi)
    on = (np.asarray(tl.clip) >= 0) & (np.asarray(tl.weight) > 1e-3) & inside[:, None]
    dev = np.where(on, np.abs(sp - 1.0), 0.0).max(axis=0)
    return int(np.argmax(dev))


def _write_report(out, clips, metrics, traffic, sample_idx, s_clip, s_w, versions, delays,
                  frames, fps, seconds, preview, preview_seconds, progress):
    import matplotlib.pyplot as plt

    from .. import plot as cp

    files = []
    lib = clips.library
    names = list(versions)
    sync, naive = versions[names[0]], versions[names[1]]
    n_s = len(sample_idx)
    conflict = naive.support == int(_Phase.ERR)

    # 1. The mechanism: one character where a hold, a delayed start and a naive conflict met.
    found = find_mechanism(lib, traffic, sample_idx, conflict, seconds, fps, traffic.a)
    if found is not None:
        i, tl, moment, shows = found
        who = int(sample_idx[i])
        f = min(frames, tl.weight.shape[0])
        lo = 0.0 if moment is None else max(0.0, moment - 1.5)
        hi = min(seconds, lo + 4.0)
        lo = max(0.0, hi - 4.0)
        held = np.asarray(tl.step_held) & ~np.asarray(tl.step_released)
        seen = [k for k, v in (("a hold", shows["hold"]), ("a delayed start", shows["delayed_start"]),
                               ("a naive-crossfade conflict", shows["naive_conflict"])) if v]
        missing = [k for k, v in (("hold", shows["hold"]), ("delayed start", shows["delayed_start"]),
                                  ("naive conflict", shows["naive_conflict"])) if not v]
        why = (f"chosen among {shows['replayed_characters']} sampled characters for showing "
               + (" and ".join(seen) if seen else "the most") + " within a second"
               + (f"; none of them had a {' or '.join(missing)} there" if missing else ""))
        if not shows["hold"]:
            why += (f" (no element was held in any of the {shows['replayed_characters']}: a start "
                    "joins only where the whole planned window stays compatible, and the built-in "
                    "cycles then stay in step, so here synchronization works by delaying starts "
                    "and by the step durations it shares)")
        metrics["timeline"] = {
            "character": who, "commands": len(traffic.log[who]), "steps": tl.num_steps,
            "held_elements": int(held.sum()),
            "delayed_starts": int(sum(1 for r in tl.commands if isinstance(r.command, Start)
                                      and r.delay is not None and r.delay > 1e-6)),
            "moment_s": moment, "window_s": [lo, hi], "shows": shows, "chosen_because": why,
            "max_weight_difference_vs_crowd": float(np.abs(tl.weight[:f] - s_w[i, :f]).max()) if f else 0.0,
        }
        compare = {label: np.asarray(v.support[i][:len(tl.frame_time)])
                   for label, v in versions.items() if v.support is not None}
        import textwrap

        fig = cp.plot_timeline(tl, compare=compare, title="\n".join(
            [f"character {who}: support-phase timeline ({int(held.sum())} held elements),",
             "with the support a naive crossfade of the same clips and weights would blend"]
            + textwrap.wrap(why, 115)))
        ax = fig.axes[0]
        ax.title.set_fontsize(9)
        ax.axvspan(lo, hi, color="#fee391", alpha=0.35, zorder=0, lw=0)
        fig.savefig(out / "timeline.png", dpi=90)
        plt.close(fig)
        files.append("timeline.png")
        # The warp of the slot that held (else the busiest), over the window.
        slot = None
        if moment is not None:
            k = int(np.argmin(np.abs(np.asarray(tl.step_start) - moment)))
            if held[k].any():
                slot = int(np.flatnonzero(held[k])[0])
        if slot is None:
            slot = _most_bent_slot(tl, lib, lo, hi)
        fig, (a0, a1) = plt.subplots(2, 1, figsize=(9, 7), sharex=True, constrained_layout=True)
        cp.plot_warp(tl, slot, library=lib, ax=(a0, a1),
                     title=f"character {who}, slot {slot}: time warp, {lo:.1f}-{hi:.1f} s "
                           "(the window shaded in the timeline)")
        for axx in (a0, a1):
            axx.set_xlim(lo, hi)
        shown = []
        for ln in a0.get_lines():
            x, y = (np.asarray(v, np.float64) for v in ln.get_data())
            if x.size == y.size and x.size:
                shown.append(y[(x >= lo) & (x <= hi)])
        shown = np.concatenate(shown) if shown else np.zeros(0)
        if shown.size:
            a0.set_ylim(float(shown.min()) - 0.1, float(shown.max()) + 0.1)
        fig.savefig(out / "warp.png", dpi=90)
        plt.close(fig)
        files.append("warp.png")
        # Feet traced on the floor from above over the same window, every version side by side.
        k0, k1 = int(round(lo * fps)), int(round(hi * fps))
        fig = cp.plot_footprints({label: v.positions[i] for label, v in versions.items()}, fps,
                                 clips.feet, floor=clips.floor, frames=(k0, k1),
                                 title=f"character {who}, {lo:.1f}-{hi:.1f} s: feet on the floor, "
                                       "seen from above")
        fig.savefig(out / "footprints.png", dpi=90)
        plt.close(fig)
        files.append("footprints.png")

    # 2. A representative character's feet: the median of the sample for the skating gain
    # of the constrained pair when there is one (naive + contact lock minus synchronized +
    # support lock), else of the raw pair.
    a, b = (names[2], names[3]) if len(names) >= 4 else (names[0], names[1])
    gain = versions[b].ratio - versions[a].ratio
    (i, _), = representative(gain, 1)
    rule = (f"the median of the {n_s} sampled characters for {b} minus {a} "
            "skating ratio (not a best case)")
    fig = cp.plot_feet({label: v.positions[i] for label, v in versions.items()}, fps=fps,
                       feet=clips.feet, floor=clips.floor)
    fig.suptitle(f"character {int(sample_idx[i])}: {rule}", fontsize="medium")
    fig.savefig(out / "feet.png", dpi=90)
    plt.close(fig)
    files.append("feet.png")
    metrics["feet_character"] = int(sample_idx[i])
    metrics["feet_character_rule"] = rule
    # 3. Skating ratio of every sampled character, every version.
    fig, ax = plt.subplots(figsize=(8, 4), constrained_layout=True)
    order = np.argsort(naive.ratio, kind="stable")
    x = np.arange(len(order))
    width = 0.8 / len(versions)
    for k, (label, v) in enumerate(versions.items()):
        ax.bar(x + (k - (len(versions) - 1) / 2) * width, v.ratio[order], width,
               color=cp.METHOD_COLORS[k % len(cp.METHOD_COLORS)],
               label=f"{label} (mean {float(np.mean(v.ratio)):.3f})")
    ax.set_xlabel(f"sampled character (sorted by {names[1]} skating)")
    ax.set_ylabel(f"GMD foot-skating ratio ({metrics['skating']['metric_fps']:g} fps)")
    ax.set_title("foot skating per character: share of frames with a foot sliding in contact")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3, axis="y")
    fig.savefig(out / "skating.png", dpi=90)
    plt.close(fig)
    files.append("skating.png")
    # 4. Start delays.
    fig, ax = plt.subplots(figsize=(7, 3.5), constrained_layout=True)
    if delays.size:
        ax.hist(delays, bins=np.arange(0.0, max(delays.max(), 0.05) + 1.0 / fps, 1.0 / fps * 3),
                color="#756bb1")
    ax.set_xlabel("start delay (s): request to join")
    ax.set_ylabel("starts")
    d = metrics["start_delay_s"]
    ax.set_title(f"start delays: median {d['median']:.3f} s, p95 {d['p95']:.3f} s")
    ax.grid(alpha=0.3)
    fig.savefig(out / "delays.png", dpi=90)
    plt.close(fig)
    files.append("delays.png")
    if preview > 0:
        picks = representative(gain, min(preview, n_s))
        metrics["preview_characters"] = [int(sample_idx[j]) for j, _ in picks]
        t0 = time.perf_counter()
        write_gif(out / "preview.gif", clips, versions, sample_idx, picks, fps,
                  min(preview_seconds, seconds), progress)
        metrics["preview_s"] = time.perf_counter() - t0
        files.append("preview.gif")
    return files


LEG_COLORS = {"left": (33, 113, 181), "right": (230, 85, 13)}
"""Left leg blue, right leg orange in the preview (red is kept for sliding feet)."""


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # pragma: no cover - Pillow < 10.1
        return ImageFont.load_default()


def write_gif(path, clips: DemoClips, versions: dict, sample_idx, picks, fps: float, seconds: float,
              progress: bool = True, *, gif_fps: int = 12, cell=(200, 230)) -> None:
    """Stick figures seen from the side, one row per version, one column per character.

    Drawn with Pillow (a few milliseconds a frame). Each cell's header names the version,
    the character, why it was picked (its quantile of the skating gain) and its skating
    ratio; the bottom band explains the colours.
    """
    from PIL import Image, ImageDraw

    step = max(1, int(round(fps / gif_fps)))
    first = next(iter(versions.values()))
    last = min(first.positions.shape[1], int(round(seconds * fps)))
    ks = np.arange(0, last, step)
    who = [j for j, _ in picks]
    bones = [(j, p) for j, p in enumerate(clips.parents) if p >= 0]
    ft = clips.feet
    left = {ft.left_hip, ft.left_knee, ft.left_ankle, ft.left_toe} - {-1}
    right = {ft.right_hip, ft.right_knee, ft.right_ankle, ft.right_toe} - {-1}
    colors = [LEG_COLORS["left"] if j in left else (LEG_COLORS["right"] if j in right else (0, 0, 0))
              for j, _ in bones]
    feet = [j for j in (ft.left_toe, ft.right_toe) if j >= 0] or [ft.left_ankle, ft.right_ankle]
    floor = 0.0 if clips.floor is not None else float(min(
        np.min(v.positions[who][..., 1]) for v in versions.values()))
    height = max(float(np.max(v.positions[who][..., 1])) for v in versions.values()) - floor
    height = max(height, 1.0) * 1.1
    cw, ch = cell
    header, legend_h = 44, 40
    rows, cols = len(versions), len(who)
    width, total_h = cw * cols, (ch + header) * rows + legend_h
    scale = (ch - 14) / (height + 0.1)
    font, small = _font(12), _font(10)

    views, travel, speeds = [], [], []
    for v in versions.values():
        pos, root, head = v.positions[who], v.root[who], v.heading[who]
        rel = pos[..., [0, 2]] - root[..., None, :]
        fwd = rel[..., 0] * np.sin(head)[..., None] + rel[..., 1] * np.cos(head)[..., None]
        views.append(np.stack([fwd, pos[..., 1] - floor], -1))
        travel.append(np.concatenate([np.zeros((len(who), 1)),
                                      np.cumsum(np.linalg.norm(np.diff(root, axis=1), axis=-1), 1)], 1))
        sp = np.zeros(pos[..., 0].shape)
        sp[:, 1:] = np.linalg.norm(np.diff(pos[..., [0, 2]], axis=1), axis=-1) * fps
        speeds.append(sp)

    base = Image.new("RGB", (width, total_h), "white")
    d = ImageDraw.Draw(base)
    for r, (label, v) in enumerate(versions.items()):
        for c, (j, q) in enumerate(picks):
            x0, y0 = c * cw, r * (ch + header)
            d.rectangle([x0, y0, x0 + cw - 1, y0 + header + ch - 1], outline=(200, 200, 200))
            d.text((x0 + 6, y0 + 4), label, fill=(0, 0, 0), font=font)
            d.text((x0 + 6, y0 + 20), f"char {int(sample_idx[j])} (p{round(100 * q)} of gain), "
                                      f"skating {float(v.ratio[j]):.2f}", fill=(70, 70, 70), font=small)
    ly = total_h - legend_h + 6
    d.text((6, ly), "left leg", fill=LEG_COLORS["left"], font=small)
    d.text((60, ly), "right leg", fill=LEG_COLORS["right"], font=small)
    d.text((125, ly), "foot dot: green planted, red sliding (< 5 cm, > 0.5 m/s)", fill=(60, 60, 60), font=small)
    d.text((6, ly + 16), "characters at evenly spaced quantiles of the skating gain (median for one)",
           fill=(60, 60, 60), font=small)

    bar = Progress(len(ks), "preview", enabled=progress)
    images = []
    for n_k, k in enumerate(ks):
        im = base.copy()
        d = ImageDraw.Draw(im)
        for r in range(rows):
            for c in range(cols):
                ox = c * cw + cw / 2
                oy = r * (ch + header) + header + ch - 10     # the floor line
                d.line([c * cw + 4, oy, c * cw + cw - 4, oy], fill=(110, 110, 110), width=1)
                off = -np.mod(travel[r][c, k], 0.25)
                for m in off + np.arange(-1.25, 1.5, 0.25):
                    if abs(m) < (cw / 2 - 6) / scale:
                        d.line([ox + m * scale, oy, ox + m * scale, oy + 4], fill=(150, 150, 150))
                xy = views[r][c, k]
                px = ox + xy[:, 0] * scale
                py = oy - xy[:, 1] * scale
                for (jj, pp), col in zip(bones, colors):
                    d.line([px[jj], py[jj], px[pp], py[pp]], fill=col, width=2)
                for jf in feet:
                    slide = xy[jf, 1] < 0.05 and speeds[r][c, k, jf] > 0.5
                    fill = (222, 45, 38) if slide else (49, 163, 84)
                    d.ellipse([px[jf] - 3, py[jf] - 3, px[jf] + 3, py[jf] + 3], fill=fill)
        images.append(im.convert("P", palette=Image.Palette.ADAPTIVE, colors=64))
        bar.update(n_k + 1)
    bar.close()
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / gif_fps), loop=0)


def _write_html(out, metrics, files):
    m = metrics
    sk = m["skating"]
    d = m["start_delay_s"]
    c = m["counts"]
    ms = m["ms_per_frame"]
    rows = [
        ("characters", f"{m['characters']:,}"),
        ("frames", f"{m['frames']} at {m['fps']:g} fps ({m['seconds']:g} s)"),
        ("clips", html.escape(", ".join(m["clips"]))),
        ("crowd step, ms per frame (median / p90)", f"{ms['median']:.2f} / {ms['p90']:.2f}"),
        ("compile (apart)", f"{m['compile_s']:.1f} s"),
        ("crowd engine", m.get("engine", ENGINES[False])),
        ("character-frames per second", f"{m['character_frames_per_s']:,.0f}"),
        (f"foot-skating ratio, synchronized ({sk['sample_characters']} characters)",
         f"{sk['sync']['ratio_mean']:.4f}"),
        ("foot-skating ratio, naive crossfade", f"{sk['naive']['ratio_mean']:.4f}"),
        ("sliding speed in contact, synchronized", f"{sk['sync']['sliding_cm_s']:.2f} cm/s"),
        ("sliding speed in contact, naive crossfade", f"{sk['naive']['sliding_cm_s']:.2f} cm/s"),
        *((f"{label}: GMD ratio at y = 0 / at the lowest toe, planted-foot slide"
           + (", pops at release" if "pops" in row else ""),
           f"{row['ratio_y0']:.4f} / {row['ratio_window']:.4f}, {row['slide_cm_s']:.2f} cm/s"
           + (f", {row['pops']} of {row['releases']}" if "pops" in row else ""))
          for label, row in ((lb, m["constraints"][lb]) for _, _, lb in CONSTRAINED)),
        ("frames blending RS with LS, synchronized", f"{100 * m['incompatible_blend_frames']['sync']:.2f} %"),
        ("frames blending RS with LS, naive crossfade", f"{100 * m['incompatible_blend_frames']['naive']:.2f} %"),
        ("start delay (median / p95 / max)", f"{d['median']:.3f} / {d['p95']:.3f} / {d['max']:.3f} s"),
        ("starts / stops / joins", f"{c['starts']} / {c['stops']} / {c['joins']}"),
        ("dropped starts", str(c["dropped_starts"])),
        ("releases (character-frames)", str(c["releases"])),
        ("clamps (character-frames)", str(c["clamps"])),
        ("overflows (character-frames)", str(c["overflows"])),
    ]
    table = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{v}</td></tr>" for k, v in rows)
    tlm = m.get("timeline", {})
    why = tlm.get("chosen_because", "")
    win = tlm.get("window_s", [0.0, 0.0])
    captions = {
        "timeline.png": f"How synchronization works, on character {tlm.get('character')} ({why}). "
                        "Each slot's actions step by step, coloured by the support phase they show "
                        "(DS both feet, RS right, LS left, FL flight); hatched: an element held "
                        "(enlarged) until the feet agree; arrow: a start delayed to a compatible step; "
                        "black line: the blend weight. The crowdsync support row is what the "
                        "synchronized blend stands on; the naive-crossfade row is what the same clips "
                        "with the same weights would combine to, played at their own clocks: red ERR "
                        "where one clip plants the right foot while another plants the left. "
                        f"Shaded: the window of the next two figures ({win[0]:.1f}-{win[1]:.1f} s).",
        "warp.png": "The time warp of the slot that held, over the shaded window: motion time "
                    "against real time (knots at step boundaries, linear warp, smoothed warp, the "
                    "clip's own clock), and below, its speed dτ/dt: below 1 the clip is slowed or "
                    "held, above 1 hurried, so the hold shows as a dip (the paper's Figure 10).",
        "footprints.png": "The same character's feet traced on the floor from above over the window, "
                          "each version side by side: raw synchronized and naive crossfade, then "
                          "synchronized with the support lock its synchronized support drives, and "
                          "naive with the lock driven by contacts detected on its pose (left foot "
                          "blue, right orange; a dot per frame in contact; ringed red where a foot "
                          "in contact slides faster than 0.5 m/s).",
        "feet.png": f"Foot heights and horizontal foot speed in contact of character "
                    f"{m.get('feet_character')}: {m.get('feet_character_rule', '')} (the paper's Figure 12).",
        "skating.png": "GMD foot-skating ratio of every sampled character, every version.",
        "preview.gif": "Stick figures seen from the side, one row per version; characters at evenly "
                       "spaced quantiles of the skating gain (naive + contact lock minus synchronized "
                       "+ support lock), so neither "
                       "the best nor the worst case. Left leg blue, right leg orange; a foot dot "
                       "turns red when it slides on the floor (below 5 cm, faster than 0.5 m/s).",
        "delays.png": "Start delays: from each start request to its join.",
    }
    order = ("timeline.png", "warp.png", "footprints.png", "preview.gif", "feet.png", "skating.png",
             "delays.png")
    figs = "\n".join(
        f'<figure><img src="{f}" alt="{html.escape(f)}"><figcaption>{html.escape(captions[f])}'
        f"</figcaption></figure>" for f in order if f in files)
    page = f"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>crowdsync demo report</title>
<style>
body {{ font-family: sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }}
table {{ border-collapse: collapse; margin-bottom: 2em; }}
th, td {{ border: 1px solid #ccc; padding: 4px 10px; text-align: left; }}
th {{ background: #f3f3f3; font-weight: normal; }}
figure {{ margin: 0 0 2em 0; }}
img {{ max-width: 100%; border: 1px solid #ddd; }}
figcaption {{ font-size: 90%; color: #555; }}
</style>
</head>
<body>
<h1>crowdsync demo</h1>
<p>{m['characters']:,} characters switching between the clips at random, synchronized by
crowdsync's crowd engine, against a naive crossfade of the same clips with the same blend
weights, each raw and with the support constraints (a planted foot held where it touched
down, the root following the support, the other planted leg by two-bone IK). Machine: {html.escape(m['machine'])}. Figures are in <a href="metrics.json">metrics.json</a>.</p>
<table>
{table}
</table>
{figs}
</body>
</html>
"""
    (out / "index.html").write_text(page)


# --- the bench ----------------------------------------------------------------------------

def bench_commands(crowd: Crowd, frames: int, fps: float, rng: np.random.Generator, clips: DemoClips):
    """``F`` frames of random traffic that does not depend on the state (for timing)."""
    n, a = crowd.num_characters, crowd.config.slots
    status = np.zeros((n, a), np.int8)
    traffic = Traffic(clips, n, a, fps, rng)
    cmds = []
    joined = np.zeros((n, a), bool)
    for k in range(frames):
        kw = traffic.frame(k, status, joined)
        # Pretend every start joins at once and stays busy until stopped, and that
        # stopped slots are free again within two seconds.
        cmds.append(crowd.commands(**kw) if kw is not None else crowd.no_commands())
        joined = kw["start"] if kw is not None else np.zeros((n, a), bool)
        if kw is not None:
            status = np.where(kw["start"], S.ACTIVE, status).astype(np.int8)
            status = np.where(kw["stop"], S.STOPPING, status).astype(np.int8)
        if k % int(2 * fps) == 0:
            status = np.where(status == S.STOPPING, S.FREE, status).astype(np.int8)
    return cmds


def run_bench(sizes=(1000, 10000), *, frames: int = 240, repeats: int = 3, fps: float = 60.0,
              seed: int = 0, methods=("step", "run"), progress: bool = True) -> list[dict]:
    """Times the crowd engine for each ``N`` (module docstring).

    Returns:
      a list of ``{"method", "N", "frames", "median_ms", "p10_ms", "p90_ms", "compile_s",
      "character_frames_per_s", "machine"}`` dicts (for :func:`crowdsync.plot.plot_budget`).
    """
    from .._engine import validate as V

    sizes = [V.check_int("--sizes", s, minimum=1) for s in sizes]
    frames = V.check_int("--frames", frames, minimum=2)
    repeats = V.check_int("--repeats", repeats, minimum=1)
    for m in methods:
        if m not in ("step", "run"):
            raise ValueError(f"--methods: {m!r} must be 'step' or 'run'")
    clips = builtin_demo_clips()
    dt = 1.0 / fps
    results = []
    mach = machine()
    for n in sizes:
        crowd = Crowd(clips.library, n)
        cmds = bench_commands(crowd, frames, fps, np.random.default_rng(seed), clips)
        if "step" in methods:
            t0 = time.perf_counter()
            st, fr = crowd.step(crowd.init(), cmds[0], dt)
            jax.block_until_ready(fr)
            compile_s = time.perf_counter() - t0
            per = []
            bar = Progress(repeats * frames, f"step N={n}", enabled=progress)
            for r in range(repeats):
                st = crowd.init()
                for k in range(frames):
                    t0 = time.perf_counter()
                    st, fr = crowd.step(st, cmds[k], dt)
                    jax.block_until_ready(fr)
                    per.append(time.perf_counter() - t0)
                    bar.update(r * frames + k + 1)
            bar.close()
            per = 1e3 * np.asarray(per)
            results.append(dict(method="step", N=n, frames=frames, median_ms=float(np.median(per)),
                                p10_ms=float(np.percentile(per, 10)), p90_ms=float(np.percentile(per, 90)),
                                compile_s=compile_s, character_frames_per_s=float(n / np.median(per) * 1e3),
                                machine=mach))
        if "run" in methods:
            batch = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *cmds)
            t0 = time.perf_counter()
            st, fr = crowd.run(crowd.init(), batch, dt)
            jax.block_until_ready(fr)
            compile_s = time.perf_counter() - t0
            per = []
            bar = Progress(repeats, f"run N={n}", enabled=progress)
            for r in range(repeats):
                st = crowd.init()
                jax.block_until_ready(st)
                t0 = time.perf_counter()
                st, fr = crowd.run(st, batch, dt)
                jax.block_until_ready(fr)
                per.append((time.perf_counter() - t0) / frames)
                bar.update(r + 1)
            bar.close()
            per = 1e3 * np.asarray(per)
            results.append(dict(method="run (lax.scan)", N=n, frames=frames, median_ms=float(np.median(per)),
                                p10_ms=float(np.percentile(per, 10)), p90_ms=float(np.percentile(per, 90)),
                                compile_s=compile_s, character_frames_per_s=float(n / np.median(per) * 1e3),
                                machine=mach))
    return results


def bench_table(results: list[dict]) -> str:
    """The bench's printed table."""
    lines = [f"{'method':<16} {'N':>8} {'frames':>7} {'ms/frame':>9} {'p10':>8} {'p90':>8} "
             f"{'char-frames/s':>14} {'compile s':>10}"]
    for r in results:
        ok = "" if r["median_ms"] <= 1000 / 60 else "  (over 16.7 ms)"
        lines.append(f"{r['method']:<16} {r['N']:>8} {r['frames']:>7} {r['median_ms']:>9.2f} "
                     f"{r['p10_ms']:>8.2f} {r['p90_ms']:>8.2f} {r['character_frames_per_s']:>14,.0f} "
                     f"{r['compile_s']:>10.1f}{ok}")
    if results:
        lines.append(f"machine: {results[0]['machine']}")
    return "\n".join(lines)


# --- export (crowdsync export) ---------------------------------------------------------------

from ..export import FORMATS as EXPORT_FORMATS  # noqa: E402


def export_demo_crowd(picks, *, crowd: int = 1000, seconds: float = 10.0, fps: float = 60.0,
                      seed: int = 0, formats=EXPORT_FORMATS, out="crowdsync-export",
                      constraints: bool = True, progress: bool = True) -> list[pathlib.Path]:
    """Runs the demo's crowd and writes the chosen characters as BVH and/or glTF files.

    The crowd, its random traffic and its characters' sizes are the demo's for the same
    ``crowd``, ``fps`` and ``seed``. The chosen characters are posed by the rotation pose
    stage (:func:`crowdsync.pose.pose_frames`: the synchronized blend, bones at their rest
    lengths; the root integrated from the blend, starting at the origin facing +z), their
    planted feet held by the support constraints (:func:`crowdsync.pose.constrain_clip` driven by
    the synchronized support, contacts filling its flight and the neutral stand's frames,
    then local rotations refitted to the constrained joints, which keeps every bone's
    length) unless ``constraints`` is False, and written in metres, y up: ``character_<i>.bvh`` each (centimetres in the file, as
    Blender reads by default) and one ``crowd.glb`` with a skeleton per character.

    Args:
      picks: character indices in ``[0, crowd)``.
      crowd: ``N``, the demo crowd's size.
      seconds, fps, seed: as for the demo.
      formats: a subset of ``("bvh", "gltf")``.
      out: the folder (created).
      constraints: apply the support constraints (else the raw synchronized blend).
      progress: progress lines on stderr.

    Returns:
      The files written.
    """
    from .._engine import validate as V
    from ..export import export_characters

    n = V.check_int("--crowd", crowd, minimum=1)
    seconds = V.check_float("--seconds", seconds, positive=True)
    fps = V.check_float("--fps", fps, positive=True)
    seed = V.check_int("--seed", seed)
    picks = [V.check_int("--characters", c, minimum=0) for c in picks]
    if not picks:
        raise ValueError("--characters: expected at least one index, got none")
    bad = [c for c in picks if c >= n]
    if bad:
        raise ValueError(f"--characters: expected indices in [0, {n}) (--crowd {n}), got {bad[0]}")
    picks = sorted(set(picks))
    formats = tuple(formats)
    for f in formats:
        if f not in EXPORT_FORMATS:
            raise ValueError(f"--format: expected bvh or gltf, got {f!r}")
    clips = builtin_demo_clips()
    frames = max(1, int(round(seconds * fps)))
    dt = 1.0 / fps
    slots = DEMO_SLOTS
    crowd_, _, scale, traffic = demo_crowd(clips, n, fps, seed, 32)   # the demo's default --sample
    say(f"running the demo crowd ({n:,} characters, {frames} frames; the first run compiles "
        f"for about {FIRST_COMPILE_S['crowd']} s)", progress)
    keep = ("clip", "motion_time", "weight", "neutral", "neutral_time", "rate", "support")
    rec = {k: [] for k in keep}
    state = crowd_.init()
    status = np.zeros((n, slots), np.int8)
    joined = None
    bar = Progress(frames, "crowd", enabled=progress)
    for k in range(frames):
        kw = traffic.frame(k, status, joined)
        state, fr = crowd_.step(state, crowd_.commands(**kw) if kw is not None else None, dt)
        got = jax.device_get({f: getattr(fr, f) for f in keep + ("status", "joined", "dropped")})
        status, joined = got["status"], got["joined"]
        traffic.issued[(joined & (traffic.issued >= 0)) | got["dropped"]] = -1
        for f in keep:
            rec[f].append(got[f][picks])
        bar.update(k + 1)
    bar.close()
    frames_ = type("Frames", (), {f: np.stack(v) for f, v in rec.items()})()
    return export_characters(clips.library, frames_, dt, out, names=[f"character_{c}" for c in picks],
                             scale=scale[picks], formats=formats, constraints=constraints, slots=slots,
                             say=lambda m: say(m, progress))
