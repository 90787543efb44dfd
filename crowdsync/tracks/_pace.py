"""Feet that keep pace: how far the clips' strides carry each character against how far its track goes.

A character's feet carry it as far as its clips' roots advance: a captured gait's toes
cover, step after step, the distance its root covers, so over whole steps the toes' path
is the blend's root advance ``scale × Σ_slots w V Δτ`` (weights ``w``, clip root speeds
``V`` in leg lengths per second, each slot's played motion time ``Δτ`` this frame, the
synchronized warp included). Where that falls short of (or runs past) the track, the
support constraints can only hold a planted foot by dragging the leg: the stride does not
keep pace.

:func:`stride_share` compares the two over moving windows (default 2 s): the share of
windows in which the toes' path is within ``tolerance`` (10 %) of the track's. The track's
path is measured on the track sampled every ``sample`` seconds (0.25 s: a simulator's
frame-to-frame jitter would lengthen it, a person's curve is kept). A window counts when
the agent is present throughout it and its track goes at least ``moving`` m/s on average.

:func:`pace_speeds` is what :func:`crowdsync.tracks.play_tracks` gives the controller with
``pace=True`` (the default): each agent's speed from its whole track, smoothed without lag
(a centred window, as offline tracks allow), so that the rate follows the speed as it
changes rather than a quarter second behind, and, frame by frame, the distance the
strides have fallen behind the track (or run ahead of it) made up over ``catch_up``
seconds.
"""

from __future__ import annotations

import numpy as np


def stride_advance(frames, clip_speed, clip_cycle, scale) -> np.ndarray:
    """``float64[F, N]`` metres the clips' roots (and so the toes) advance at each frame.

    Args:
      frames: the crowd's frames stacked ``[F, N, ...]`` (``clip``, ``motion_time``, ``weight``).
      clip_speed, clip_cycle: ``float[C]`` each clip's root speed (leg lengths per second)
        and cycle duration (s): :class:`crowdsync.LocomotionController`'s ``clip_speed`` and
        ``clip_cycle``.
      scale: ``float[N]`` leg lengths in metres.

    Returns:
      ``float64[F, N]`` (frame 0 and a frame whose slot changed clip advance 0 there).
    """
    clip = np.asarray(frames.clip, np.int64)
    tau = np.asarray(frames.motion_time, np.float64)
    w = np.asarray(frames.weight, np.float64)
    cid = np.maximum(clip, 0)
    speed, cycle = np.asarray(clip_speed, np.float64), np.asarray(clip_cycle, np.float64)
    same = (clip[1:] == clip[:-1]) & (clip[1:] >= 0)
    d = np.mod(tau[1:] - tau[:-1], cycle[cid[1:]])
    out = np.zeros(clip.shape[:2])
    out[1:] = (np.where(same, w[1:], 0.0) * speed[cid[1:]] * d).sum(-1) * np.asarray(scale, np.float64)[None, :]
    return out


def _track_path(pos, alive, sample_frames):
    """``float64[F, N]`` cumulative path of each track sampled every ``sample_frames`` frames."""
    f = pos.shape[0]
    idx = np.arange(0, f, sample_frames)
    if idx[-1] != f - 1:
        idx = np.append(idx, f - 1)
    step = np.linalg.norm(np.diff(pos[idx], axis=0), axis=-1)           # [S-1, N]
    both = alive[idx][1:] & alive[idx][:-1]
    cum_s = np.concatenate([np.zeros((1, pos.shape[1])), np.cumsum(np.where(both, step, 0.0), 0)])
    k = np.arange(f)
    return np.stack([np.interp(k, idx, cum_s[:, i]) for i in range(pos.shape[1])], axis=1)


def track_path(tracks, *, sample: float = 0.25) -> np.ndarray:
    """``float64[F, N]`` metres each agent's track has gone since frame 0, sampled every ``sample`` s."""
    dt = float(tracks.dt)
    return _track_path(np.asarray(tracks.position, np.float64), np.asarray(tracks.alive, bool),
                       max(1, int(round(sample / dt))))


def stride_share(tracks, advance, *, window: float = 2.0, tolerance: float = 0.1, moving: float = 0.3,
                 sample: float = 0.25) -> dict:
    """The share of moving windows in which the toes' path is within ``tolerance`` of the track's.

    Args:
      tracks: the :class:`crowdsync.tracks.Tracks` played.
      advance: ``float[F, N]`` metres the strides carry each agent per frame
        (:func:`stride_advance` of the played frames).
      window: seconds per window (every frame starts one).
      tolerance: the relative bound (0.1: within 10 %).
      moving: m/s: a window counts where the track averages at least this.
      sample: seconds between the track samples its path is measured on.

    Returns:
      ``{"share", "windows", "short", "long", "by_speed"}``: the share within, the windows
      counted, the shares whose strides fall short of / run past the track by more (None
      where no window counts), and per track speed band (m/s) its windows and share within.
    """
    dt = float(tracks.dt)
    f = tracks.num_frames
    w = max(1, int(round(window / dt)))
    pos = np.asarray(tracks.position, np.float64)
    alive = np.asarray(tracks.alive, bool)
    adv = np.asarray(advance, np.float64)
    if adv.shape != alive.shape:
        raise ValueError(f"advance: expected shape {alive.shape} (frames, agents), got {adv.shape}")
    if f <= w:
        return {"share": None, "windows": 0, "short": None, "long": None, "by_speed": {}}
    path = _track_path(pos, alive, max(1, int(round(sample / dt))))
    toes = np.cumsum(np.where(alive, adv, 0.0), axis=0)
    track_w = path[w:] - path[:-w]                                        # [F - w, N]
    toes_w = toes[w:] - toes[:-w]
    live = np.cumsum(np.concatenate([np.zeros((1, alive.shape[1])), ~alive], 0), 0)
    whole = (live[w + 1:] - live[1:-w]) == 0                              # frames k+1 .. k+w present
    whole &= alive[:-w]
    counted = whole & (track_w >= moving * w * dt)
    err = np.where(counted, (toes_w - track_w) / np.where(counted, track_w, 1.0), 0.0)
    n = int(counted.sum())
    share = lambda m: float(m[counted].mean()) if n else None  # noqa: E731
    speed = track_w / (w * dt)
    bands = {}
    for lo, hi in ((0.3, 0.7), (0.7, 1.6), (1.6, 3.0), (3.0, 6.0), (6.0, np.inf)):
        sel = counted & (speed >= lo) & (speed < hi)
        if sel.any():
            bands[f"{lo:g}-{hi:g}"] = {"windows": int(sel.sum()),
                                       "share": float((np.abs(err[sel]) <= tolerance).mean())}
    return {"share": share(np.abs(err) <= tolerance), "windows": n, "short": share(err < -tolerance),
            "long": share(err > tolerance), "by_speed": bands}


def pace_speeds(tracks, *, smoothing: float = 0.25) -> np.ndarray:
    """``float64[F, N]`` each agent's track speed smoothed without lag (a centred window).

    The speed over a centred window of ``2 × smoothing`` seconds (cut to the agent's
    span), the track sampled as :func:`stride_share` measures it; 0 where absent.
    """
    f, n = tracks.num_frames, tracks.num_agents
    alive = np.asarray(tracks.alive, bool)
    if f == 0 or n == 0:
        return np.zeros((f, n))
    dt = float(tracks.dt)
    path = _track_path(np.asarray(tracks.position, np.float64), alive, max(1, int(round(0.25 / dt))))
    k = np.arange(f)[:, None]
    any_alive = alive.any(0)
    lo = np.where(any_alive, np.argmax(alive, 0), 0)[None, :]
    hi = np.where(any_alive, f - 1 - np.argmax(alive[::-1], 0), 0)[None, :]
    h = max(1, int(round(smoothing / dt)))
    kp, km = np.clip(k + h, lo, hi), np.clip(k - h, lo, hi)
    cols = np.arange(n)[None, :]
    v = (path[kp, cols] - path[km, cols]) / (np.maximum(kp - km, 1) * dt)
    return np.where(alive, v, 0.0)
