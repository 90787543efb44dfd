"""Which sampled character and moment show synchronization at work.

A naive crossfade starts each clip at its own clock when asked, so two clips of a blend
can plant opposite feet at once: their phases combine to ``ERR`` (:func:`blended_support`
on the naive clocks). crowdsync, given the same commands, delays the start to a step
where the feet agree and lets the clips share their step durations (the warp), so its
blend never shows ``ERR``. The demo picks, among the sampled characters, the moment where
the naive crossfade conflicts for the most frames next to a start crowdsync delayed (or a
slot it slowed), read from the crowd's own frames: no replay is needed.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..._engine.algebra import Phase

SLOW = 0.8
"""A slot whose motion time advances slower than this (``dτ/dt``) is counted as slowed (held)."""

NEAR_S = 1.0
"""Seconds around a conflict within which a delayed start or a slowed slot counts as its resolution."""


@dataclasses.dataclass(frozen=True)
class Mechanism:
    """The character and moment the report shows.

    Attributes:
      index: index into the sample (``[0, S)``).
      frame: the first naive ``ERR`` frame of the moment (or the delayed join without one).
      window: ``(first, last + 1)`` frames drawn (about four seconds around ``frame``).
      conflict: whether the naive crossfade blends ``RS`` with ``LS`` there.
      conflict_frames: naive ``ERR`` frames inside the window.
      right, left: ``(slot, clip id)`` the naive crossfade plants the right and the left
        foot with at ``frame`` (None without a conflict).
      delay: ``(slot, request frame, join frame)`` of the conflicting slots' delayed start
        nearest to ``frame`` within :data:`NEAR_S` (None: none).
      slowed_frames: frames within :data:`NEAR_S` of ``frame`` where one of the conflicting
        slots runs below :data:`SLOW` times its own pace.
      characters_with_conflict: sampled characters whose naive crossfade shows ``ERR``.
    """

    index: int
    frame: int
    window: tuple[int, int]
    conflict: bool
    conflict_frames: int
    right: tuple[int, int] | None
    left: tuple[int, int] | None
    delay: tuple[int, int, int] | None
    slowed_frames: int
    characters_with_conflict: int


def _runs(flags: np.ndarray) -> list[int]:
    """First frame of each run of True in ``bool[F]``."""
    f = np.asarray(flags, bool)
    return [int(k) for k in np.flatnonzero(f & ~np.concatenate([[False], f[:-1]]))]


def find_mechanism(conflict, requested, speed, weights, naive_phases, clip_ids, fps: float,
                   window_s: float = 4.0) -> Mechanism | None:
    """The moment of the sample that shows a naive conflict and how crowdsync avoids it.

    Each run of naive ``ERR`` frames is scored by what crowdsync did with the two slots
    that conflict there (the one planting the right foot, the one planting the left):
    first a start of theirs it delayed within :data:`NEAR_S`, then frames where it
    slowed one of them, then the naive ``ERR`` frames within the window drawn. Without any naive conflict in the sample, the longest delayed start
    is shown instead.

    Args:
      conflict: ``bool[S, F]`` naive-crossfade ``ERR`` frames.
      requested: ``int[S, F, A]`` at a join frame, the frame its start was requested
        (-1 elsewhere).
      speed: ``float[S, F, A]`` crowdsync's ``dτ/dt`` of each slot.
      weights: ``float[S, F, A]`` blend weights.
      naive_phases: ``int[S, F, A]`` the phase each slot shows at its naive clock.
      clip_ids: ``int[S, F, A]`` (-1 where nothing plays).
      fps: frame rate.
      window_s: seconds drawn.

    Returns:
      A :class:`Mechanism`, or None for an empty sample.
    """
    conflict = np.asarray(conflict, bool)
    requested = np.asarray(requested)
    s, f = conflict.shape
    if s == 0 or f == 0:
        return None
    near = max(1, int(round(NEAR_S * fps)))
    half = max(1, int(round(window_s * fps / 2)))
    weights, clip_ids = np.asarray(weights), np.asarray(clip_ids)
    naive_phases = np.asarray(naive_phases)
    slowed = (np.asarray(speed) < SLOW) & (weights > 0.05) & (clip_ids >= 0)          # [S, F, A]
    joins = np.argwhere(requested >= 0)                                 # (i, k, a)
    delays = [(int(i), int(a), int(requested[i, k, a]), int(k)) for i, k, a in joins
              if k > requested[i, k, a]]

    def planted(i, k, code):
        on = np.flatnonzero((naive_phases[i, k] == int(code)) & (weights[i, k] > 1e-3) & (clip_ids[i, k] >= 0))
        return (int(on[0]), int(clip_ids[i, k, on[0]])) if on.size else None

    best = None
    for i in range(s):
        for k in _runs(conflict[i]):
            right, left = planted(i, k, Phase.RS), planted(i, k, Phase.LS)
            slots = {x[0] for x in (right, left) if x is not None}
            lo, hi = max(0, k - near), min(f, k + near + 1)
            # What crowdsync did with the conflicting clips: a start of one of them, requested
            # before the conflict, that it delayed; frames where it slowed one of them.
            clips = {x[1] for x in (right, left) if x is not None}
            close = [d for d in delays if d[0] == i and d[1] in slots and d[2] <= k and lo <= d[3] < hi
                     and int(clip_ids[i, d[3], d[1]]) in clips]
            dl = min(close, key=lambda d: abs(d[3] - k)) if close else None
            n_slow = int(slowed[i, lo:hi][:, sorted(slots)].any(axis=-1).sum()) if slots else 0
            w0, w1 = max(0, k - half), min(f, k + half)
            n_bad = int(conflict[i, w0:w1].sum())
            score = (int(dl is not None), int(n_slow > 0), n_bad, n_slow)
            if best is None or score > best[0]:
                best = (score, i, k, dl, n_slow, right, left)
    if best is None:                          # no conflict: the longest delayed start
        if not delays:
            return Mechanism(0, 0, (0, min(f, 2 * half)), False, 0, None, None, None, 0, 0)
        i, a, req, k = max(delays, key=lambda d: (d[3] - d[2], -d[0]))
        lo, hi = max(0, k - near), min(f, k + near + 1)
        w0 = max(0, min(k - half, f - 2 * half))
        return Mechanism(i, k, (w0, min(f, w0 + 2 * half)), False, 0, None, None, (a, req, k),
                         int(slowed[i, lo:hi, a].sum()), 0)
    _, i, k, dl, n_slow, right, left = best
    w0 = max(0, min(k - half, f - 2 * half))
    w1 = min(f, w0 + 2 * half)
    return Mechanism(i, k, (w0, w1), True, int(conflict[i, w0:w1].sum()), right, left,
                     None if dl is None else (dl[1], dl[2], dl[3]), n_slow,
                     int(conflict.any(axis=1).sum()))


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
