"""Posing the sampled characters from crowd frames, synchronized or as a naive crossfade.

Both ways go through the rotation pose stage that exports use (:func:`crowdsync.pose.pose_frames`
on the demo's :class:`crowdsync.pose.RigLibrary`): each slot's local joint rotations are
sampled at its motion time and blended with the frame's weights (the library's neutral
clip, the stand, fills the rest), and the root moves by the blended root velocity, each
clip's velocity multiplied by the speed at which its motion time advances (``dτ/dt``, from
consecutive frames): a warped or rate-scaled clip moves its root as fast as it moves its
legs, so a planted foot stays planted. The support the weighted clips combine to is read
on the host from the clips' phase sequences.
"""

from __future__ import annotations

import dataclasses
import types

import jax.numpy as jnp
import numpy as np

from ... import pose as P
from ..._engine.algebra import COMBINE_TABLE, Phase
from ..._engine.clips import ClipLibrary
from ..._engine.naive import naive_times
from .clips import DemoClips


def cycle_lengths(plib: P.RigLibrary) -> np.ndarray:
    """Seconds of one loop of each rig row (``inf`` for a non-cyclic clip)."""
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
    cycles = cycle_lengths(clips.rig)
    t = naive_times(clip_ids, dt, r, requested) if naive else np.asarray(taus, np.float32)
    nid = clips.library.neutral
    if nid < 0:
        raise ValueError("clips: the library has no neutral clip to fill the remaining weight")
    t_idle = np.mod(np.cumsum(np.broadcast_to(r, (s, f)) * dt, axis=1), cycles[nid] if np.isfinite(cycles[nid]) else 1e9)
    w = np.where(clip_ids >= 0, weights, 0.0)
    by_frame = lambda x, dtype: jnp.asarray(np.swapaxes(np.asarray(x), 0, 1), dtype)  # noqa: E731  [F, S, ...]
    frames = types.SimpleNamespace(clip=by_frame(clip_ids, jnp.int32), motion_time=by_frame(t, jnp.float32),
                                   weight=by_frame(w, jnp.float32), neutral=by_frame(neutral, jnp.float32),
                                   neutral_time=by_frame(t_idle, jnp.float32), rate=by_frame(r, jnp.float32))
    _, pose = P.pose_frames(clips.rig, P.init_pose_state(a, s), frames, dt,
                            scale=jnp.asarray(scale, jnp.float32))
    back = lambda x: np.swapaxes(np.asarray(x), 0, 1)  # noqa: E731  [S, F, ...]
    return back(pose.positions), back(pose.root_xz), back(pose.heading)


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
    return blended_support(library, clip_ids, taus, weights, min_weight=min_weight) == int(Phase.ERR)


@dataclasses.dataclass(frozen=True)
class Version:
    """One way of playing the sampled characters' clips (synchronized, naive crossfade, ...).

    Attributes:
      positions: ``float32[S, F, J, 3]`` world joint positions, metres.
      root: ``float32[S, F, 2]`` root position on the floor.
      heading: ``float32[S, F]`` heading, radians.
      ratio: ``float[S]`` GMD foot-skating ratio of each sampled character.
      motion_time: ``float32[S, F, A]`` the motion time each slot played.
      phases: ``int8[S, F, A]`` the phase each slot shows at that motion time.
      support: ``int[S, F]`` the phase the weighted clips combine to (``ERR``: right and
        left foot planted at once).
      speed: ``float32[S, F, A]`` how fast each slot's motion time advances (``dτ/dt``).
      clip_ids: ``int32[S, F, A]`` the clip of each slot (-1: nothing), the same for every version.
      weights: ``float32[S, F, A]`` the blend weights, the same for every version.
    """

    positions: np.ndarray
    root: np.ndarray
    heading: np.ndarray
    ratio: np.ndarray
    motion_time: np.ndarray
    phases: np.ndarray
    support: np.ndarray
    speed: np.ndarray
    clip_ids: np.ndarray
    weights: np.ndarray
