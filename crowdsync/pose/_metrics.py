"""Foot-skating metrics (the measure of the paper's Figure 12).

Two forms, measured on the same frames against the same height datum:

* :func:`skating_ratio`, the foot-skating ratio of Guided Motion Diffusion (GMD,
  ``calculate_skating_ratio``), with its exact constants: positions at **20 fps**; a foot
  is in contact over an interval ``t → t+1`` when its height is **below 5 cm** on both
  frames ``t`` and ``t+1``; it skates there when its horizontal speed
  ``|Δp_xz| · 20`` exceeds **0.5 m/s** both on that interval and on average over a
  centred **5-interval** window (SciPy's ``uniform_filter1d(size=5, mode="constant")``:
  zeros outside the clip, always divided by 5); an interval counts when **either** foot
  skates, and the ratio divides their number by the number of intervals ``K - 1``.
* :func:`sliding_speed`, the mean horizontal speed of the feet over the contact intervals
  (same 5 cm test, every (interval, foot) pair with a contact weighs the same), in cm/s.

**Resampling to 20 fps.** The clip is sampled at ``t_k = k / 20`` s for
``k = 0 .. ⌊(F-1) · 20 / fps⌋`` by linear interpolation between the two frames around
``t_k``; when ``fps`` is a multiple of 20 this is exactly every ``fps/20``-th frame. The
metric is not frame-rate invariant (GMD's constants are per 20 fps frame), which is why
every result states the rate it was measured at.

**Height datum.** Heights are measured above ``floor``: by default the lowest height
reached by the measured foot joints in the (resampled) clip, per character (what the
30 fps GMD fork does); pass ``floor=0.0`` for generated or synthesized motion whose floor
is known. The result states which.

The feet are the joints GMD measures, SMPL's "foot" joints at the ball of the foot: given
a :class:`~crowdsync.motion.FootJoints`, the toe joints (the ankle where a foot has no toe).
Everything is vectorized NumPy over any leading axes (``N`` characters).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from ..motion import FootJoints

GMD_RATE = 20.0
"""Frame rate (fps) at which GMD's constants hold."""
GMD_HEIGHT = 0.05
"""Contact height (m): below it on two consecutive frames."""
GMD_SPEED = 0.5
"""Skating speed (m/s), instantaneous and window-averaged."""
GMD_WINDOW = 5
"""Averaging window, in 20 fps intervals."""


@dataclasses.dataclass(frozen=True)
class SkatingRatio:
    """The GMD foot-skating ratio of each character.

    Attributes:
      ratio: ``float64[...]`` fraction of the ``K - 1`` intervals on which a foot skates.
      skating: ``bool[..., K-1]`` which intervals skate (either foot).
      fps: the frame rate the metric was measured at (20).
      floor: ``float64[...]`` the height datum used, in metres.
      datum: ``"lowest foot height"`` or ``"given floor"``.
    """

    ratio: np.ndarray
    skating: np.ndarray
    fps: float
    floor: np.ndarray
    datum: str


@dataclasses.dataclass(frozen=True)
class SlidingSpeed:
    """The mean horizontal foot speed over contact intervals.

    Attributes:
      speed: ``float64[...]`` cm/s; NaN for a character with no contact interval.
      contact: ``int64[...]`` how many (interval, foot) pairs were in contact.
      fps: the frame rate the metric was measured at.
      floor: ``float64[...]`` the height datum used, in metres.
      datum: ``"lowest foot height"`` or ``"given floor"``.
    """

    speed: np.ndarray
    contact: np.ndarray
    fps: float
    floor: np.ndarray
    datum: str


def foot_indices(feet, num_joints: int) -> np.ndarray:
    if isinstance(feet, FootJoints):
        idx = []
        for side in ("left", "right"):
            toe, ankle = getattr(feet, f"{side}_toe"), getattr(feet, f"{side}_ankle")
            j = toe if toe >= 0 else ankle
            if j < 0:
                raise ValueError(f"feet: the {side} foot has neither a toe nor an ankle joint")
            idx.append(j)
        idx = np.asarray(idx, np.int64)
    else:
        try:
            idx = np.asarray(list(feet))
        except TypeError:
            raise TypeError(f"feet: expected a FootJoints or a sequence of joint indices, got {feet!r}")
        if idx.ndim != 1 or idx.size == 0 or not np.issubdtype(idx.dtype, np.integer):
            raise TypeError(f"feet: expected a non-empty sequence of joint indices, got {feet!r}")
    bad = idx[(idx < 0) | (idx >= num_joints)]
    if bad.size:
        raise ValueError(f"feet: joint index {int(bad[0])} is outside [0, {num_joints})")
    return idx


def _prepare(positions, fps, feet, up_axis, floor, rate):
    p = np.asarray(positions, np.float64)
    if p.ndim < 3 or p.shape[-1] != 3:
        raise ValueError(f"positions: expected shape [..., F, J, 3], got {p.shape}")
    if isinstance(fps, bool) or not isinstance(fps, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: {fps!r} must be a finite number > 0")
    if isinstance(rate, bool) or not isinstance(rate, (int, float, np.integer, np.floating)) \
            or not (math.isfinite(rate) and rate > 0):
        raise ValueError(f"rate: {rate!r} must be a finite number > 0")
    if up_axis not in (0, 1, 2) or isinstance(up_axis, bool):
        raise ValueError(f"up_axis: expected 0, 1 or 2, got {up_axis!r}")
    if not np.all(np.isfinite(p)):
        raise ValueError("positions: contains non-finite values")
    idx = foot_indices(feet, p.shape[-2])
    p = p[..., idx, :]                                   # [..., F, n, 3]
    f = p.shape[-3]
    k = int(math.floor((f - 1) * float(rate) / float(fps) + 1e-9)) + 1
    if k < 2:
        raise ValueError(f"positions: {f} frames at {fps:g} fps give fewer than 2 samples at {rate:g} fps")
    x = np.arange(k) * (float(fps) / float(rate))
    i0 = np.minimum(np.floor(x + 1e-9).astype(np.int64), f - 2)
    frac = np.clip(x - i0, 0.0, 1.0)[:, None, None]
    q = p[..., i0, :, :] * (1.0 - frac) + p[..., i0 + 1, :, :] * frac   # [..., K, n, 3]
    heights = q[..., up_axis]
    horiz = q[..., [a for a in range(3) if a != up_axis]]
    batch = p.shape[:-3]
    if floor is None:
        datum = "lowest foot height"
        floor_v = heights.min(axis=(-2, -1))
    else:
        datum = "given floor"
        try:
            floor_v = np.broadcast_to(np.asarray(floor, np.float64), batch).copy()
        except ValueError:
            raise ValueError(f"floor: shape {np.shape(floor)} does not match the batch shape {batch}")
        if not np.all(np.isfinite(floor_v)):
            raise ValueError(f"floor: {floor!r} must be finite")
    heights = heights - floor_v[..., None, None]
    speed = np.linalg.norm(np.diff(horiz, axis=-3), axis=-1) * float(rate)   # [..., K-1, n]
    contact = (heights[..., :-1, :] < GMD_HEIGHT) & (heights[..., 1:, :] < GMD_HEIGHT)
    return speed, contact, floor_v, datum


def window_mean(v: np.ndarray, size: int) -> np.ndarray:
    """Centred moving mean over axis -2 with zeros outside (``uniform_filter1d``, constant)."""
    left = size // 2
    right = size - 1 - left
    pad = [(0, 0)] * v.ndim
    pad[-2] = (left, right)
    c = np.cumsum(np.pad(v, pad), axis=-2)
    c = np.concatenate([np.zeros_like(c[..., :1, :]), c], axis=-2)
    n = v.shape[-2]
    return (c[..., size:size + n, :] - c[..., :n, :]) / size


def skating_ratio(positions, fps: float, feet: FootJoints | Sequence[int], *, up_axis: int = 1,
                  floor=None, rate: float = GMD_RATE) -> SkatingRatio:
    """The GMD foot-skating ratio (module docstring for the exact definition).

    Args:
      positions: ``float[..., F, J, 3]`` world joint positions in metres (any leading axes,
        e.g. ``N`` characters).
      fps: their frame rate.
      feet: a :class:`~crowdsync.motion.FootJoints` (its toe joints are measured) or joint indices.
      up_axis: the vertical axis (1: Y up).
      floor: the height datum in metres (a number or ``float[...]``); ``None``: each
        character's lowest foot height.
      rate: the measuring frame rate; GMD's constants are defined at 20 fps.

    Returns:
      :class:`SkatingRatio`.

    Raises:
      ValueError, TypeError: bad shapes, indices or values.
    """
    speed, contact, floor_v, datum = _prepare(positions, fps, feet, up_axis, floor, rate)
    mean = window_mean(speed, GMD_WINDOW)
    skating = np.any(contact & (speed > GMD_SPEED) & (mean > GMD_SPEED), axis=-1)
    ratio = skating.sum(axis=-1) / skating.shape[-1]
    return SkatingRatio(ratio=np.asarray(ratio, np.float64), skating=skating, fps=float(rate),
                        floor=floor_v, datum=datum)


def sliding_speed(positions, fps: float, feet: FootJoints | Sequence[int], *, up_axis: int = 1,
                  floor=None, rate: float = GMD_RATE) -> SlidingSpeed:
    """Mean horizontal foot speed over contact intervals, in cm/s.

    Same resampling, contact test (below 5 cm on both frames of an interval) and height
    datum as :func:`skating_ratio`; the speed is averaged over every (interval, foot) pair
    in contact.

    Args:
      positions, fps, feet, up_axis, floor: as for :func:`skating_ratio`.
      rate: the measuring frame rate (default 20 fps, as the ratio; finer rates see more
        capture jitter).

    Returns:
      :class:`SlidingSpeed` (NaN speed where a character never touches the floor).
    """
    speed, contact, floor_v, datum = _prepare(positions, fps, feet, up_axis, floor, rate)
    n = contact.sum(axis=(-2, -1))
    total = np.where(contact, speed, 0.0).sum(axis=(-2, -1))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(n > 0, 100.0 * total / np.maximum(n, 1), np.nan)
    return SlidingSpeed(speed=np.asarray(mean, np.float64), contact=np.asarray(n, np.int64),
                        fps=float(rate), floor=floor_v, datum=datum)
