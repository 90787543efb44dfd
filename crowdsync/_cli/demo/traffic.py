"""The demo's crowd and its random command traffic (starts and stops every 1-3 s)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..._engine import state as S
from ..._engine.crowd import Crowd
from ..._engine.timeline import Start, Stop
from .clips import DemoClips

LOOP_PRIORITY, SHOT_PRIORITY = 1.0, 2.0
LOOP_FADE, SHOT_FADE_IN, SHOT_FADE_OUT = 0.4, 0.15, 0.2
SHOT_SHARE = 0.3          # share of events that trigger a one-shot (jump, punch)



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

