"""The unsynchronized baseline: every clip at its own clock (a plain crossfade)."""

from __future__ import annotations

import numpy as np


def naive_times(clip_ids: np.ndarray, dt: float, rate=None, requested=None) -> np.ndarray:
    """Each slot's clip at its own clock from its start (the unsynchronized baseline).

    Args:
      clip_ids: ``int[S, F, A]`` (-1 where nothing plays).
      dt: seconds per frame.
      rate: ``float[S, F]`` playback rate (default 1).
      requested: ``int[S, F, A]``: at the first frame of each run of one clip in a slot,
        the frame its start was requested (the clip's clock starts there, as a plain
        crossfade starts a clip when asked); -1 or None: that first frame.

    Returns:
      ``float32[S, F, A]`` motion times: 0 at the start of the request's frame (or of the
      run's first frame), advancing by ``rate · dt`` per frame.
    """
    s, f, a = clip_ids.shape
    r = np.ones((s, f)) if rate is None else np.asarray(rate, np.float64)
    req = np.full((s, f, a), -1) if requested is None else np.asarray(requested)
    out = np.zeros((s, f, a))
    tau = np.zeros((s, a))
    prev = np.full((s, a), -1)
    for k in range(f):
        cur = clip_ids[:, k]
        new = cur != prev
        # A clip requested ``k - q`` frames ago has already played ``(k - q) · rate · dt``.
        head = np.where(req[:, k] >= 0, (k - req[:, k]) * r[:, k, None] * dt, 0.0)
        tau = np.where(new, head, tau) + r[:, k, None] * dt
        out[:, k] = np.where(cur >= 0, tau, 0.0)
        prev = cur
    return out.astype(np.float32)
