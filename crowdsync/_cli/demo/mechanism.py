"""Which sampled character and moment show synchronization at work, replayed on its own."""

from __future__ import annotations

import numpy as np

from ..._engine.clips import ClipLibrary
from ..._engine.timeline import Start, synchronize
from .posing import motion_speed
from .traffic import Traffic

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


def find_mechanism(lib: ClipLibrary, traffic: Traffic, sample_idx, conflict, seconds: float,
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


def most_bent_slot(tl, lib: ClipLibrary, lo: float, hi: float) -> int:
    """The slot whose warp speed ``dτ/dt`` departs most from 1 within ``[lo, hi]`` seconds."""
    t = np.asarray(tl.frame_time, np.float64)
    cycles = np.array([c.total if c.cyclic else np.inf for c in lib.clips])
    sp = motion_speed(np.asarray(tl.clip)[None], np.asarray(tl.motion_time)[None], cycles,
                      1.0 / tl.fps)[0]
    inside = (t >= lo) & (t <= hi)
    on = (np.asarray(tl.clip) >= 0) & (np.asarray(tl.weight) > 1e-3) & inside[:, None]
    dev = np.where(on, np.abs(sp - 1.0), 0.0).max(axis=0)
    return int(np.argmax(dev))
