"""Foot contacts and support phases (the paper's §4.2).

**The rule.** A foot is in contact on a frame when the lowest of its joints (ankle, toe)
is less than ``height`` above the floor *and* that joint moves slower than ``speed``: the
height test keeps a foot held still in the air (the free leg of a hop) out of contact,
the speed test keeps a swing foot brushing the floor out of it (the paper's two
parameters). Both thresholds are relative to the clip's leg length (hip-knee-ankle):

* ``height = 0.2`` leg lengths (17 cm for a 0.86 m leg). On the shared CMU walks the
  lowest joint of a planted foot sits 0-10 cm above the floor estimate (the ankle while
  the heel carries the weight; one foot of 02_02 rides 4 cm higher than the other),
  while the free foot of a hop is held 28 cm or more up (49_03). At 0.1 stance frames of
  02_02 are lost; from 0.15 to 0.3 the detected phases of the walks and runs do not change.
* ``speed = 1.3`` leg lengths per second (1.1 m/s for a 0.86 m leg). A planted foot
  reads 0.05-0.6 leg/s on the 120 fps captures (marker noise amplified by differencing)
  and a swinging one 2-9 leg/s, but a foot rolling onto or off the floor (heel strike,
  toe off) still moves at about 1 leg/s while it carries weight: below 1.2 the double
  supports of 02_02 and 07_01 partly vanish, from 1.2 to 2.0 every shared walk and run
  gives the same alternating phases. Fitting the thresholds to HumanML3D's labels
  (:func:`calibrate_contacts`, ``benchmarks/contacts.py``) lands at 1.29.

The built-in clips resolve every event to the exact frame for any speed threshold from
0.8 to 1.5 leg/s and any height threshold below 0.34 (see :mod:`crowdsync.motion._generate`).

**The floor** is estimated per clip, in the clip's own units: the per-frame lowest
foot-joint height, median-filtered over 0.05 s (at least 3 frames), and its minimum.
The median drops single-frame glitches; the minimum (not a percentile) keeps it right on a
clip that is mostly airborne, as long as some foot rests for a few frames. A known floor
can be given instead (``floor=0.0`` for generated or synthesized motion).

**The speed** is the 3-D speed of the lowest joint, by central differences (one-sided at
the ends of a non-cyclic clip; across the wrap of a cyclic one, with the root's
displacement over the cycle added back, so a loop has no seam; a loop that turns is
treated as going straight across its seam). 3-D rather than
horizontal because a foot lifting straight up (a jump, a hop in place) is leaving the
floor though its horizontal speed is zero.

**Phases** (:func:`phases_from_contacts`): each frame's phase is ``DS`` (both feet),
``RS``/``LS`` (one) or ``FL`` (none). A run of frames ``a .. b-1`` spans motion time
``[(a - 1/2)/fps, (b - 1/2)/fps)``: boundaries lie midway between frames, the best
estimate of when the event happened. A non-cyclic clip's first run starts at 0 and its
last ends at ``(F-1)/fps`` (the clip's span); a cyclic clip of ``F`` frames is a cycle of
``F/fps``. Runs shorter than ``min_duration`` (default 0.04 s, 5 frames at 120 fps: the
flicker of capture noise, shorter than any real double support or flight) are removed,
shortest first: between two runs of the same phase it fuses with them; between two
different phases it is split at its middle between them (the event happened somewhere
inside it); at the ends of a non-cyclic clip it joins its only neighbour. For a cyclic
clip the runs across the wrap are merged, and ``tau0`` is the start of the first run
after time 0.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import sys

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._engine.algebra import Phase
from .._engine.clips import Clip
from ._motion import FootJoints, Motion
from ._skeleton import find_feet, leg_length, normalize

DEFAULT_HEIGHT = 0.2
"""Default contact height threshold, in leg lengths above the floor."""
DEFAULT_SPEED = 1.3
"""Default contact speed threshold, in leg lengths per second."""
DEFAULT_MIN_DURATION = 0.04
"""Default shortest phase kept by :func:`phases_from_contacts`, in seconds."""
FLOOR_WINDOW = 0.05
"""Seconds of the median filter in the floor estimate."""


# --- skeleton access --------------------------------------------------------------------
def _feet(motion: Motion) -> FootJoints:
    return motion.feet if motion.feet is not None else find_feet(motion.joint_names, motion.parents)


def _foot_table(feet: FootJoints, name: str) -> np.ndarray:
    """``int[2, 2]``: (ankle, toe) of the left and right foot; a missing one repeats the other."""
    rows = []
    for side in ("left", "right"):
        j = [getattr(feet, f"{side}_ankle"), getattr(feet, f"{side}_toe")]
        j = [i for i in j if i >= 0]
        if not j:
            raise ValueError(f"motion {name!r}: the {side} foot has neither an ankle nor a toe joint")
        rows.append((j[0], j[-1]))
    return np.asarray(rows, np.int64)


def _leg_length(motion: Motion) -> float:
    """The hip-knee-ankle leg length (:func:`crowdsync.motion._skeleton.leg_length`), checked."""
    leg = float(leg_length(motion, _feet(motion)))
    if not (math.isfinite(leg) and leg > 0):
        raise ValueError(f"motion {motion.name!r}: leg length is {leg!r}; it must be > 0")
    return leg


def _root(motion: Motion) -> int:
    roots = np.flatnonzero(np.asarray(motion.parents) < 0)
    return int(roots[0]) if roots.size else 0


# --- features ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class FootFeatures:
    """What the contact rule looks at, per frame and foot.

    Attributes:
      heights: ``float64[..., F, 2]`` height of each foot's lowest joint above the floor
        (left, right), in the clip's units.
      speeds: ``float64[..., F, 2]`` 3-D speed of that joint, units per second.
      floor: ``float64[...]`` the floor height used.
      leg_length: ``float64[...]`` the clip's leg length.
    """

    heights: np.ndarray
    speeds: np.ndarray
    floor: np.ndarray
    leg_length: np.ndarray


def _check_positive(name, value):
    if value is None:
        return None
    v = np.asarray(value, np.float64)
    if not np.all(np.isfinite(v) & (v > 0)):
        raise ValueError(f"{name}: {value!r} must be finite and > 0")
    return v


def _running_median_min(lo: np.ndarray, window: int, cyclic: bool) -> np.ndarray:
    """Minimum over frames of a running median of ``lo`` (``float[..., F]``)."""
    f = lo.shape[-1]
    window = min(window, f if f % 2 else f - 1)
    if window < 3:
        return lo.min(axis=-1)
    r = window // 2
    mode = "wrap" if cyclic else "edge"
    pad = np.pad(lo, [(0, 0)] * (lo.ndim - 1) + [(r, r)], mode=mode)
    med = np.median(np.lib.stride_tricks.sliding_window_view(pad, window, axis=-1), axis=-1)
    return med.min(axis=-1)


def _velocities(p: np.ndarray, root: np.ndarray, fps: np.ndarray, cyclic: bool) -> np.ndarray:
    """Central-difference velocities of ``p`` (``float64[..., F, K, 3]``) per second.

    ``root`` (``float64[..., F, 3]``) gives the displacement over a cycle for the wrap.
    """
    f = p.shape[-3]
    rate = fps[..., None, None, None]
    if f < 2:
        return np.zeros_like(p)
    if cyclic:
        # Frame F would be frame 0 moved by the cycle's horizontal root displacement,
        # extrapolated from the steps on both sides of the seam.
        step = 0.5 * ((root[..., -1, :] - root[..., -2, :]) + (root[..., 1, :] - root[..., 0, :])) \
            if f >= 3 else root[..., -1, :] - root[..., 0, :]
        shift = root[..., -1, :] + step - root[..., 0, :]
        shift = shift * np.array([1.0, 0.0, 1.0])
        after = p[..., :1, :, :] + shift[..., None, None, :]
        before = p[..., -1:, :, :] - shift[..., None, None, :]
        ext = np.concatenate([before, p, after], axis=-3)
        return (ext[..., 2:, :, :] - ext[..., :-2, :, :]) * (rate / 2)
    v = np.empty_like(p)
    v[..., 1:-1, :, :] = (p[..., 2:, :, :] - p[..., :-2, :, :]) * (rate / 2)
    v[..., 0, :, :] = (p[..., 1, :, :] - p[..., 0, :, :]) * rate[..., 0, :, :]
    v[..., -1, :, :] = (p[..., -1, :, :] - p[..., -2, :, :]) * rate[..., 0, :, :]
    return v


def _features_from_arrays(feet_pos, root, fps, leg, *, cyclic, floor):
    """Vectorized features. ``feet_pos``: ``float64[..., F, 2, 2, 3]`` (foot, ankle/toe)."""
    batch = feet_pos.shape[:-4]
    f = feet_pos.shape[-4]
    flat = feet_pos.reshape(batch + (f, 4, 3))
    y = flat[..., 1]
    if floor is None:
        lo = y.min(axis=-1)  # [..., F]
        floor_v = np.empty(batch)
        for rate in np.unique(fps):
            window = max(3, int(round(FLOOR_WINDOW * rate)) | 1)
            sel = fps == rate
            floor_v[sel] = _running_median_min(lo[sel], window, cyclic)
    else:
        floor_v = np.broadcast_to(np.asarray(floor, np.float64), batch).copy()
    vel = _velocities(flat, root, fps, cyclic)
    speed = np.linalg.norm(vel, axis=-1).reshape(batch + (f, 2, 2))
    yy = y.reshape(batch + (f, 2, 2))
    k = np.argmin(yy, axis=-1)[..., None]
    heights = np.take_along_axis(yy, k, axis=-1)[..., 0] - floor_v[..., None, None]
    speeds = np.take_along_axis(speed, k, axis=-1)[..., 0]
    return FootFeatures(heights, speeds, floor_v, np.asarray(leg, np.float64))


def _as_batch(motion):
    if isinstance(motion, Motion):
        return [motion], False
    try:
        motions = list(motion)
    except TypeError:
        raise TypeError(f"motion: expected a crowdsync.motion.Motion or a sequence of them, got {type(motion).__name__}")
    if not motions:
        raise ValueError("motion: empty sequence of motions")
    for i, m in enumerate(motions):
        if not isinstance(m, Motion):
            raise TypeError(f"motion[{i}]: expected a crowdsync.motion.Motion, got {type(m).__name__}")
    frames = {m.num_frames for m in motions}
    if len(frames) > 1:
        raise ValueError(f"motion: clips batched together need equal frame counts, got {sorted(frames)}")
    return motions, True


def foot_features(motion, *, cyclic: bool = False, floor=None) -> FootFeatures:
    """The heights and speeds the contact rule thresholds (see the module docstring).

    Args:
      motion: a :class:`~crowdsync.motion.Motion`, or a sequence of them with equal frame counts
        (any skeletons and frame rates): the result then has a leading ``N`` axis.
      cyclic: whether the clip loops (velocities are taken across the wrap).
      floor: the floor height (a number, or ``float[N]``); ``None`` estimates it.

    Returns:
      :class:`FootFeatures`.

    Raises:
      ValueError: fewer than 2 frames, feet not found, a zero leg length.
    """
    motions, batched = _as_batch(motion)
    for m in motions:
        if m.num_frames < 2:
            raise ValueError(f"motion {m.name!r}: needs at least 2 frames, got {m.num_frames}")
    if floor is not None:
        fl = np.asarray(floor, np.float64)
        if not np.all(np.isfinite(fl)):
            raise ValueError(f"floor: {floor!r} must be finite")
    feet_pos = np.stack([np.asarray(m.positions, np.float64)[:, _foot_table(_feet(m), m.name)]
                         for m in motions])
    root = np.stack([np.asarray(m.positions, np.float64)[:, _root(m)] for m in motions])
    fps = np.array([float(m.fps) for m in motions])
    leg = np.array([_leg_length(m) for m in motions])
    feats = _features_from_arrays(feet_pos, root, fps, leg, cyclic=bool(cyclic), floor=floor)
    if batched:
        return feats
    return FootFeatures(feats.heights[0], feats.speeds[0], feats.floor[0], feats.leg_length[0])


def detect_contacts(motion, *, cyclic: bool = False, height: float | None = None,
                    speed: float | None = None, floor=None) -> np.ndarray:
    """Per-frame foot contacts (the paper's §4.2 rule; see the module docstring).

    Args:
      motion: a :class:`~crowdsync.motion.Motion`, or a sequence of them with equal frame counts.
      cyclic: whether the clip loops.
      height: height threshold in leg lengths above the floor (default
        :data:`DEFAULT_HEIGHT`).
      speed: speed threshold in leg lengths per second (default :data:`DEFAULT_SPEED`).
      floor: the floor height in the clip's units; ``None`` estimates it per clip.

    Returns:
      ``bool[F, 2]`` (left, right), or ``bool[N, F, 2]`` for a sequence of motions.
    """
    height = _check_positive("height", DEFAULT_HEIGHT if height is None else height)
    speed = _check_positive("speed", DEFAULT_SPEED if speed is None else speed)
    f = foot_features(motion, cyclic=cyclic, floor=floor)
    leg = f.leg_length[..., None, None]
    return (f.heights < height * leg) & (f.speeds < speed * leg)


# --- phases -----------------------------------------------------------------------------
def frame_phases(contacts) -> np.ndarray:
    """Per-frame phase codes from contacts.

    Args:
      contacts: ``bool[..., F, 2]`` (left, right).

    Returns:
      ``int8[..., F]``: ``DS`` both, ``RS`` right only, ``LS`` left only, ``FL`` none.
    """
    c = np.asarray(contacts)
    if c.ndim < 2 or c.shape[-1] != 2:
        raise ValueError(f"contacts: expected shape [..., F, 2], got {c.shape}")
    left, right = c[..., 0].astype(bool), c[..., 1].astype(bool)
    return np.where(left & right, Phase.DS,
                    np.where(right, Phase.RS, np.where(left, Phase.LS, Phase.FL))).astype(np.int8)


def _merge_runs(codes: np.ndarray, fps: float, min_duration: float, cyclic: bool):
    """Runs of equal codes with short ones removed (module docstring).

    Returns:
      ``(phases, starts, total)``: run codes, start times (non-cyclic: the first is 0;
      cyclic: ascending, the first the smallest start in ``[0, total)``) and the span.
    """
    f = codes.shape[0]
    dt = 1.0 / fps
    if cyclic:
        total = f * dt
        change = np.flatnonzero(codes != np.roll(codes, 1))
        if change.size == 0:
            return [int(codes[0])], [0.0], total
        phases = [int(codes[a]) for a in change]
        starts = [(a - 0.5) * dt for a in change]
    else:
        total = (f - 1) * dt
        change = np.flatnonzero(codes[1:] != codes[:-1]) + 1
        phases = [int(codes[0])] + [int(codes[a]) for a in change]
        starts = [0.0] + [(a - 0.5) * dt for a in change]

    def durations():
        n = len(starts)
        if cyclic:
            if n == 1:
                return [total]
            return [(starts[(i + 1) % n] - starts[i]) % total for i in range(n)]
        return [e - s for s, e in zip(starts, starts[1:] + [total])]

    # A cyclic list's starts may leave [0, total) as runs merge across the wrap;
    # ``durations`` only uses their circular order.
    while len(phases) > 1:
        d = durations()
        i = int(np.argmin(d))
        if not d[i] < min_duration:
            break
        n = len(phases)
        if cyclic:
            prev, nxt = (i - 1) % n, (i + 1) % n
            if phases[prev] == phases[nxt]:
                for k in sorted({i, nxt} - {prev}, reverse=True):
                    del phases[k], starts[k]
                if len(phases) == 1:
                    starts = [0.0]
            else:
                mid = starts[i] + d[i] / 2
                starts[nxt] = mid
                del phases[i], starts[i]
        elif i == 0:  # the next run takes over from time 0
            del phases[0], starts[1]
        elif i == n - 1:
            del phases[i], starts[i]
        elif phases[i - 1] == phases[i + 1]:
            del phases[i + 1], starts[i + 1]
            del phases[i], starts[i]
        else:
            starts[i + 1] = starts[i] + d[i] / 2
            del phases[i], starts[i]
    if cyclic and len(phases) > 1:
        starts = [s % total for s in starts]
        k = int(np.argmin(starts))
        phases = phases[k:] + phases[:k]
        starts = starts[k:] + starts[:k]
    return phases, starts, total


def _check_fps(fps) -> float:
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)):
        raise TypeError(f"fps: expected a number, got {fps!r}")
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: {fps!r} must be finite and > 0")
    return float(fps)


def _check_min_duration(min_duration) -> float:
    if isinstance(min_duration, bool) or not isinstance(min_duration, (int, float, np.integer, np.floating)):
        raise TypeError(f"min_duration: expected a number of seconds, got {min_duration!r}")
    if not (math.isfinite(min_duration) and min_duration >= 0):
        raise ValueError(f"min_duration: {min_duration!r} must be finite and >= 0")
    return float(min_duration)


def phases_from_contacts(contacts, fps: float, *, min_duration: float = DEFAULT_MIN_DURATION,
                         cyclic: bool):
    """A support-phase sequence from per-frame contacts (module docstring for the rules).

    Args:
      contacts: ``bool[F, 2]`` (left, right) contacts of one clip.
      fps: frames per second.
      min_duration: runs shorter than this (seconds) are merged away; 0 keeps all.
      cyclic: whether the clip loops (its ``F`` frames are one cycle of ``F / fps``).

    Returns:
      ``(phases, durations, tau0)``: ``int8[L]`` codes with no two successive equal (nor
      last and first, for a cyclic clip with ``L >= 2``), ``float64[L]`` durations in
      seconds (summing to ``(F-1)/fps``, or ``F/fps`` if cyclic) and the motion time at
      which the first phase starts (0 for a non-cyclic clip).

    Raises:
      ValueError: bad shapes or values.
    """
    c = np.asarray(contacts)
    if c.ndim != 2 or c.shape[1] != 2:
        raise ValueError(f"contacts: expected shape [F, 2], got {c.shape}")
    if c.dtype != np.bool_:
        if not np.all((c == 0) | (c == 1)):
            raise ValueError("contacts: expected booleans (or 0/1)")
    fps = _check_fps(fps)
    min_duration = _check_min_duration(min_duration)
    if not isinstance(cyclic, (bool, np.bool_)):
        raise TypeError(f"cyclic: expected a bool, got {cyclic!r}")
    need = 1 if cyclic else 2
    if c.shape[0] < need:
        raise ValueError(f"contacts: a {'cyclic' if cyclic else 'non-cyclic'} clip needs at least "
                         f"{need} frames, got {c.shape[0]}")
    phases, starts, total = _merge_runs(frame_phases(c), fps, min_duration, bool(cyclic))
    n = len(phases)
    if cyclic:
        if n == 1:
            durations = [total]
            tau0 = 0.0
        else:
            durations = [(starts[(i + 1) % n] - starts[i]) % total for i in range(n)]
            tau0 = float(starts[0])
    else:
        durations = [e - s for s, e in zip(starts, starts[1:] + [total])]
        tau0 = 0.0
    return np.asarray(phases, np.int8), np.asarray(durations, np.float64), tau0


def detect_phases(motion: Motion, *, cyclic: bool = False, height: float | None = None,
                  speed: float | None = None, floor=None,
                  min_duration: float = DEFAULT_MIN_DURATION, name: str | None = None) -> Clip:
    """Detects a motion's support phases and returns it as a :class:`~crowdsync.Clip`.

    Args:
      motion: the motion (world positions).
      cyclic: whether it loops (use :func:`extract_cycle` to cut a loop from a long take).
      height, speed, floor: the contact rule's parameters (:func:`detect_contacts`).
      min_duration: shortest phase kept, in seconds (:func:`phases_from_contacts`).
      name: the clip's name (default: the motion's).

    Returns:
      The clip, with ``poses`` the :class:`~crowdsync.motion._skeleton.NormalizedMotion`
      (:func:`crowdsync.motion._skeleton.normalize`) and ``fps`` the motion's.
    """
    if not isinstance(motion, Motion):
        raise TypeError(f"motion: expected a crowdsync.motion.Motion, got {type(motion).__name__}")
    contacts = detect_contacts(motion, cyclic=cyclic, height=height, speed=speed, floor=floor)
    phases, durations, tau0 = phases_from_contacts(contacts, motion.fps, min_duration=min_duration,
                                                   cyclic=bool(cyclic))
    return Clip(name or motion.name, phases, durations, bool(cyclic), tau0, normalize(motion),
                float(motion.fps))


# --- cycles -----------------------------------------------------------------------------
def _strikes(contact: np.ndarray, fps: float, min_duration: float) -> np.ndarray:
    """First frames of the contact runs of one foot (after noise removal), not at frame 0."""
    runs, starts, _ = _merge_runs(contact.astype(np.int8), fps, min_duration, False)
    frames = [int(round(s * fps + 0.5)) for p, s in zip(runs, starts) if p == 1 and s > 0]
    return np.asarray(frames, np.int64)


def extract_cycle(motion: Motion, *, foot: str | None = None, height: float | None = None,
                  speed: float | None = None, floor=None,
                  min_duration: float = DEFAULT_MIN_DURATION,
                  min_cycle: float = 0.3, max_cycle: float = 3.0) -> Motion:
    """Cuts one clean gait cycle out of a longer walk or run, ready to be marked cyclic.

    Candidates run from a foot strike (the first contact frame of a foot) to the same
    foot's next strike, ``min_cycle`` to ``max_cycle`` seconds apart, with exactly one
    strike of the other foot in between. The chosen one is the candidate whose end pose
    best matches its start: the mean distance, over all joints, of the root-relative
    positions (root's horizontal position removed) at the two strikes, plus the same
    for the positions one frame later (so velocities match too), in leg lengths.

    Args:
      motion: a long locomotion take.
      foot: ``"left"``, ``"right"`` or ``None`` (both feet's strikes are candidates).
      height, speed, floor, min_duration: as for :func:`detect_phases`.
      min_cycle, max_cycle: bounds on the cycle duration, in seconds.

    Returns:
      The frames ``[s, e)`` of the best cycle (frame ``e`` is the next strike, i.e. frame
      0 again): a :class:`~crowdsync.motion.Motion` named ``"<name>_cycle"``.

    Raises:
      ValueError: no complete cycle in the motion.
    """
    if not isinstance(motion, Motion):
        raise TypeError(f"motion: expected a crowdsync.motion.Motion, got {type(motion).__name__}")
    if foot not in (None, "left", "right"):
        raise ValueError(f"foot: expected 'left', 'right' or None, got {foot!r}")
    for nm, v in (("min_cycle", min_cycle), ("max_cycle", max_cycle)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{nm}: {v!r} must be finite and > 0")
    contacts = detect_contacts(motion, height=height, speed=speed, floor=floor)
    fps = float(motion.fps)
    min_duration = _check_min_duration(min_duration)
    strikes = [_strikes(contacts[:, i], fps, min_duration) for i in range(2)]
    p = np.asarray(motion.positions, np.float64)
    root = _root(motion)
    rel = p.copy()
    rel[..., [0, 2]] -= p[:, root:root + 1, [0, 2]]
    leg = _leg_length(motion)
    sides = {"left": [0], "right": [1], None: [0, 1]}[foot]
    best = None
    for side in sides:
        own, other = strikes[side], strikes[1 - side]
        for s, e in zip(own[:-1], own[1:]):
            if not (min_cycle <= (e - s) / fps <= max_cycle) or e + 1 >= p.shape[0]:
                continue
            if np.count_nonzero((other > s) & (other < e)) != 1:
                continue
            cost = (np.linalg.norm(rel[e] - rel[s], axis=-1).mean()
                    + np.linalg.norm(rel[e + 1] - rel[s + 1], axis=-1).mean()) / leg
            if best is None or cost < best[0]:
                best = (cost, int(s), int(e))
    if best is None:
        raise ValueError(
            f"motion {motion.name!r}: no complete gait cycle found (strikes: left "
            f"{strikes[0].tolist()}, right {strikes[1].tolist()}; cycles must last "
            f"{min_cycle}-{max_cycle} s with one strike of the other foot inside)")
    _, s, e = best
    positions = np.array(motion.positions[s:e])
    positions.setflags(write=False)
    rotations = None if motion.rotations is None else np.array(motion.rotations[s:e])
    return Motion(name=f"{motion.name}_cycle", joint_names=motion.joint_names,
                  parents=motion.parents, positions=positions, fps=motion.fps,
                  feet=motion.feet, source=motion.source, rotations=rotations,
                  offsets=motion.offsets)


# --- listing and plotting ---------------------------------------------------------------
def format_phases(clip: Clip) -> str:
    """A readable text listing of a clip's support phases (see :func:`print_phases`)."""
    if not isinstance(clip, Clip):
        raise TypeError(f"clip: expected a crowdsync.Clip, got {type(clip).__name__}")
    kind = "cyclic" if clip.cyclic else "non-cyclic"
    span = "cycle" if clip.cyclic else "span"
    lines = [f"{clip.name}: {kind}, {clip.length} phase{'s' if clip.length != 1 else ''}, "
             f"{span} {clip.total:.3f} s, tau0 {clip.tau0:.3f} s"
             + (f", {clip.fps:g} fps" if clip.fps else ""),
             f"  {'#':>3}  {'phase':<5}  {'start':>8}  {'end':>8}  {'duration':>8}"]
    start = clip.tau0
    for i, (p, d) in enumerate(zip(clip.phases, clip.durations)):
        frames = f"  ({d * clip.fps:.1f} frames)" if clip.fps else ""
        lines.append(f"  {i:>3}  {Phase(int(p)).name:<5}  {start:8.3f}  {start + d:8.3f}  {d:8.3f}{frames}")
        start += d
    return "\n".join(lines)


def print_phases(clip: Clip, *, file=None) -> None:
    """Prints a clip's phases: one line per element with its start, end and duration."""
    print(format_phases(clip), file=file if file is not None else sys.stdout)


PHASE_COLORS = {Phase.DS: "#9ecae1", Phase.RS: "#fdae6b", Phase.LS: "#a1d99b", Phase.FL: "#dadaeb"}


def plot_phases(motion: Motion, clip: Clip, ax=None, *, floor=None):
    """Plots both feet's heights over time with the clip's phases as coloured bands.

    Args:
      motion: the motion the clip was detected on.
      clip: its phases (cyclic clips are repeated over the motion's span).
      ax: a matplotlib ``Axes`` (default: a new figure's).
      floor: as for :func:`detect_contacts`.

    Returns:
      The ``Axes``.
    """
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    if ax is None:
        _, ax = plt.subplots(figsize=(10, 3))
    feats = foot_features(motion, cyclic=clip.cyclic, floor=floor)
    t = np.arange(motion.num_frames) / motion.fps
    end = t[-1] if not clip.cyclic else motion.num_frames / motion.fps
    bounds = clip.tau0 + np.concatenate([[0.0], np.cumsum(clip.durations)])
    shifts = [0.0]
    if clip.cyclic:
        k0 = math.floor((0.0 - bounds[-1]) / clip.total)
        k1 = math.ceil((end - bounds[0]) / clip.total)
        shifts = [k * clip.total for k in range(k0, k1 + 1)]
    for sh in shifts:
        for p, a, b in zip(clip.phases, bounds[:-1] + sh, bounds[1:] + sh):
            lo, hi = max(a, 0.0), min(b, end)
            if hi > lo:
                ax.axvspan(lo, hi, color=PHASE_COLORS[Phase(int(p))], alpha=0.6, lw=0)
    ax.plot(t, feats.heights[:, 0], color="tab:green", label="left foot")
    ax.plot(t, feats.heights[:, 1], color="tab:orange", label="right foot")
    ax.axhline(DEFAULT_HEIGHT, color="0.3", lw=0.8, ls=":",
               label=f"contact height ({DEFAULT_HEIGHT:g} leg lengths)")
    ax.set_xlim(0.0, end)
    ax.set_xlabel("motion time (s)")
    ax.set_ylabel("foot height\n(leg lengths)")
    shown = " ".join(Phase(int(p)).name for p in clip.phases[:16])
    ax.set_title(f"{clip.name}: {shown}" + (" ..." if clip.length > 16 else ""))
    handles = ax.get_legend_handles_labels()[0] + [
        Patch(color=PHASE_COLORS[p], alpha=0.6, label=f"{p.name} band") for p in PHASE_COLORS]
    # Beside the axes, not over the curves.
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small",
              title="height of the lowest joint of each foot; bands: phases", title_fontsize="x-small")
    return ax


# --- soft contacts and calibration ------------------------------------------------------
def soft_contacts(heights, speeds, height_threshold, speed_threshold, sharpness):
    """A differentiable (sigmoid) version of the contact rule.

    ``σ(k (1 - h / h_t)) · σ(k (1 - s / s_t))``: the product of a soft "below the height
    threshold" and a soft "slower than the speed threshold", with the distances measured
    relative to each threshold so that the sharpness ``k`` is unit-free. As ``k → ∞`` it
    tends to the hard rule ``(h < h_t) & (s < s_t)`` wherever ``h ≠ h_t`` and ``s ≠ s_t``.
    Pure JAX: differentiable in all arguments, jit- and vmap-friendly.

    Args:
      heights: ``float[..., F, 2]`` heights above the floor (any unit, the thresholds' unit).
      speeds: ``float[..., F, 2]`` speeds.
      height_threshold: ``float`` (or an array of the same rank) height threshold, ``> 0``.
      speed_threshold: ``float`` (or an array of the same rank) speed threshold, ``> 0``.
      sharpness: ``float`` the sigmoid's slope ``k``.

    Returns:
      ``float[..., F, 2]`` contact probabilities in ``(0, 1)``, in the dtype of ``heights``.
    """
    h = jnp.asarray(heights)
    dtype = h.dtype if jnp.issubdtype(h.dtype, jnp.floating) else jnp.float32
    h = h.astype(dtype)
    s = jnp.asarray(speeds).astype(dtype)
    ht = jnp.asarray(height_threshold).astype(dtype)
    st = jnp.asarray(speed_threshold).astype(dtype)
    k = jnp.asarray(sharpness).astype(dtype)
    return jax.nn.sigmoid(k * (1 - h / ht)) * jax.nn.sigmoid(k * (1 - s / st))


@dataclasses.dataclass(frozen=True)
class ContactCalibration:
    """The result of :func:`calibrate_contacts`.

    Attributes:
      height: fitted height threshold, leg lengths above the floor.
      speed: fitted speed threshold, leg lengths per second.
      init_height, init_speed: the starting thresholds.
      loss: ``float64[steps]`` binary cross-entropy at each step (before its update).
      agreement_before: fraction of (frame, foot) labels the hard rule matches with the
        starting thresholds.
      agreement_after: the same with the fitted thresholds.
      sharpness: the sigmoid slope used.
    """

    height: float
    speed: float
    init_height: float
    init_speed: float
    loss: np.ndarray
    agreement_before: float
    agreement_after: float
    sharpness: float


def _per_motion(value, n, name):
    if isinstance(value, (list, tuple)):
        if len(value) != n:
            raise ValueError(f"{name}: expected {n} values (one per motion), got {len(value)}")
        return list(value)
    return [value] * n


def _relative_features(motions, labels, cyclic, floor):
    """Concatenated relative features and labels: ``float32[M, 2]`` ×3 over all frames."""
    if isinstance(motions, Motion):
        motions = [motions]
        if not isinstance(labels, (list, tuple)):
            labels = [labels]
    motions = list(motions)
    labels = list(labels)
    if not motions:
        raise ValueError("motions: at least one motion is needed")
    if len(labels) != len(motions):
        raise ValueError(f"labels: expected {len(motions)} label arrays (one per motion), got {len(labels)}")
    cyclic = _per_motion(cyclic, len(motions), "cyclic")
    floor = _per_motion(floor, len(motions), "floor")
    hs, ss, ys = [], [], []
    for i, (m, y, cy, fl) in enumerate(zip(motions, labels, cyclic, floor)):
        if not isinstance(m, Motion):
            raise TypeError(f"motions[{i}]: expected a crowdsync.motion.Motion, got {type(m).__name__}")
        y = np.asarray(y)
        if y.shape != (m.num_frames, 2):
            raise ValueError(f"labels[{i}]: expected shape ({m.num_frames}, 2) for motion "
                             f"{m.name!r}, got {y.shape}")
        if y.dtype != np.bool_ and not np.all((y == 0) | (y == 1)):
            raise ValueError(f"labels[{i}]: expected booleans (or 0/1)")
        f = foot_features(m, cyclic=cy, floor=fl)
        hs.append(f.heights / f.leg_length)
        ss.append(f.speeds / f.leg_length)
        ys.append(y.astype(bool))
    return np.concatenate(hs), np.concatenate(ss), np.concatenate(ys)


def _check_thresholds(init):
    if init is None:
        return DEFAULT_HEIGHT, DEFAULT_SPEED
    try:
        h, s = (float(x) for x in init)
    except (TypeError, ValueError):
        raise TypeError(f"init: expected (height, speed), got {init!r}")
    if not (math.isfinite(h) and h > 0 and math.isfinite(s) and s > 0):
        raise ValueError(f"init: thresholds {init!r} must be finite and > 0")
    return h, s


_EPS = 1e-6


@functools.partial(jax.jit, static_argnames=("steps",))
def _fit(log_thresholds, heights, speeds, labels, sharpness, learning_rate, steps):
    optimizer = optax.adam(learning_rate)
    y = labels.astype(heights.dtype)

    def loss_fn(theta):
        p = soft_contacts(heights, speeds, jnp.exp(theta[0]), jnp.exp(theta[1]), sharpness)
        p = jnp.clip(p, _EPS, 1 - _EPS)
        return -jnp.mean(y * jnp.log(p) + (1 - y) * jnp.log1p(-p))

    def step(carry, _):
        theta, state = carry
        loss, grad = jax.value_and_grad(loss_fn)(theta)
        updates, state = optimizer.update(grad, state, theta)
        return (optax.apply_updates(theta, updates), state), loss

    (theta, _), losses = jax.lax.scan(step, (log_thresholds, optimizer.init(log_thresholds)),
                                      None, length=steps)
    return theta, losses


def calibrate_contacts(motions, labels, *, init=None, steps: int = 300,
                       learning_rate: float = 0.05, sharpness: float = 10.0,
                       cyclic=False, floor=None) -> ContactCalibration:
    """Fits the two contact thresholds to labelled contacts with optax (Adam).

    The thresholds (relative to each clip's leg length) are parametrized by their
    logarithms, so they stay positive, and fitted by minimizing the binary cross-entropy
    of :func:`soft_contacts` against the labels over every (frame, foot) of every clip.

    Args:
      motions: a :class:`~crowdsync.motion.Motion` or a sequence of them (any lengths).
      labels: per motion, ``bool[F, 2]`` (left, right) contacts given by the user.
      init: starting ``(height, speed)`` in leg lengths and leg lengths per second
        (default: :data:`DEFAULT_HEIGHT`, :data:`DEFAULT_SPEED`).
      steps: optimizer steps.
      learning_rate: Adam's step size (on the log-thresholds).
      sharpness: the sigmoid slope of :func:`soft_contacts`.
      cyclic, floor: per motion (or one for all), as for :func:`detect_contacts`.

    Returns:
      :class:`ContactCalibration` with the fitted thresholds, the loss history and the
      hard rule's agreement with the labels before and after.
    """
    h0, s0 = _check_thresholds(init)
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps: {steps!r} must be an integer >= 1")
    for nm, v in (("learning_rate", learning_rate), ("sharpness", sharpness)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ValueError(f"{nm}: {v!r} must be finite and > 0")
    h, s, y = _relative_features(motions, labels, cyclic, floor)
    theta0 = jnp.log(jnp.asarray([h0, s0], jnp.float32))
    # optax's Adam raises an integer step count to a float power (bias correction), which
    # strict dtype promotion refuses; the fit itself is all float32.
    with jax.numpy_dtype_promotion("standard"):
        theta, losses = _fit(theta0, jnp.asarray(h, jnp.float32), jnp.asarray(s, jnp.float32),
                             jnp.asarray(y), jnp.float32(sharpness), jnp.float32(learning_rate),
                             int(steps))
    h1, s1 = (float(v) for v in np.exp(np.asarray(theta, np.float64)))

    def agreement(ht, st):
        return float(np.mean(((h < ht) & (s < st)) == y))

    return ContactCalibration(height=h1, speed=s1, init_height=h0, init_speed=s0,
                              loss=np.asarray(losses, np.float64),
                              agreement_before=agreement(h0, s0), agreement_after=agreement(h1, s1),
                              sharpness=float(sharpness))


def contact_agreement(motions, labels, *, height: float | None = None, speed: float | None = None,
                      cyclic=False, floor=None) -> np.ndarray:
    """Per motion, the fraction of (frame, foot) labels that :func:`detect_contacts` matches.

    Returns:
      ``float64[N]``.
    """
    ht, st = _check_thresholds(None if height is None and speed is None else
                               (DEFAULT_HEIGHT if height is None else height,
                                DEFAULT_SPEED if speed is None else speed))
    if isinstance(motions, Motion):
        motions, labels = [motions], [labels]
    motions, labels = list(motions), list(labels)
    cyclic = _per_motion(cyclic, len(motions), "cyclic")
    floor = _per_motion(floor, len(motions), "floor")
    out = []
    for i, (m, y, cy, fl) in enumerate(zip(motions, labels, cyclic, floor)):
        h, s, yy = _relative_features([m], [y], cy, fl)
        out.append(float(np.mean(((h < ht) & (s < st)) == yy)))
    return np.asarray(out, np.float64)


# --- an independent labelling rule ------------------------------------------------------
def displacement_contacts(motion: Motion, *, rate: float = 20.0, threshold: float = 0.002) -> np.ndarray:
    """HumanML3D's contact labels (``motion_representation.py``), as a reference rule.

    The motion is resampled to ``rate`` fps (linear interpolation at ``k / rate``); a joint
    is still over ``[t_k, t_{k+1})`` when its squared displacement is below ``threshold``
    m² (0.002 m² at 20 fps: under 4.5 cm per 1/20 s, about 0.89 m/s; HumanML3D's height
    test is commented out, so it is velocity-only). HumanML3D labels the ankle and the toe
    separately; here a foot is in contact when either is still. Each original frame takes
    the label of the resampled interval it falls in (the last interval for the last
    frames). Positions must be in metres.

    Returns:
      ``bool[F, 2]`` (left, right).
    """
    if not isinstance(motion, Motion):
        raise TypeError(f"motion: expected a crowdsync.motion.Motion, got {type(motion).__name__}")
    rate = _check_fps(rate)
    table = _foot_table(_feet(motion), motion.name)
    p = np.asarray(motion.positions, np.float64)[:, table.ravel()]
    f = p.shape[0]
    fps = float(motion.fps)
    k = int(math.floor((f - 1) * rate / fps + 1e-9)) + 1
    if k < 2:
        raise ValueError(f"motion {motion.name!r}: {f} frames at {fps:g} fps is shorter than "
                         f"two samples at {rate:g} fps")
    x = np.arange(k) * (fps / rate)
    i0 = np.minimum(np.floor(x + 1e-9).astype(np.int64), f - 2) if f >= 2 else np.zeros(k, np.int64)
    frac = (x - i0)[:, None, None]
    q = p[i0] * (1 - frac) + p[np.minimum(i0 + 1, f - 1)] * frac
    d2 = np.sum((q[1:] - q[:-1]) ** 2, axis=-1).reshape(k - 1, 2, 2)
    still = np.any(d2 < threshold, axis=-1)
    frame = np.minimum(np.floor(np.arange(f) * rate / fps + 1e-9).astype(np.int64), k - 2)
    return still[frame]
