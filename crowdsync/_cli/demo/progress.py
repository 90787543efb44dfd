"""Progress lines on stderr, the compile estimates they print, and small statistics."""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from ... import _xla


def say(message: str, enabled: bool = True, stream=None) -> None:
    """One progress line on stderr (what the demo is doing, and how long it should take)."""
    if enabled:
        out = stream if stream is not None else sys.stderr
        out.write(message + "\n")
        out.flush()


FIRST_COMPILE_S = {"crowd": 40, "pose": 5, "constraints": 10, "fast": 5}
"""Seconds the demo's kernels took to compile the first time on this project's 2-core
machine (jax 0.10.2, CPU; posing 3.7 s and the constraint stage 12.7 s at a load of 14,
with a fresh cache): the estimates printed before compiling."""
ENGINES = {True: "the compiled CPU frame", False: "the XLA engine"}
"""How the demo names the crowd engine that ran (``Crowd.fast``)."""


def cache_note() -> str:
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


class StageProgress:
    """One progress line with an ETA over the stages of a whole export (e.g. sync, pose,
    lock, write), on a terminal only (quiet when the stream is not a TTY, or not enabled).

    Each stage has a size in work units (agent-frames); :meth:`update` gives a stage's
    progress as ``done`` of ``total``; the line shows the stage, the share of all units
    done, the time so far and the remaining time at the pace so far.
    """

    def __init__(self, label: str, stages: dict, *, enabled: bool = True, stream=None):
        self.label = label
        self.units = {k: max(float(v), 0.0) for k, v in stages.items()}
        self.total = max(sum(self.units.values()), 1.0)
        self.done = dict.fromkeys(self.units, 0.0)
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled and bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self.shown = -1.0
        self.line = ""

    def fraction(self) -> float:
        return min(sum(self.done.values()) / self.total, 1.0)

    def update(self, stage: str, done, total) -> None:
        if stage not in self.units:
            raise ValueError(f"stage: expected one of {list(self.units)}, got {stage!r}")
        self.done[stage] = self.units[stage] * min(max(float(done) / max(float(total), 1.0), 0.0), 1.0)
        if not self.enabled:
            return
        now = time.perf_counter()
        frac = self.fraction()
        if now - self.shown < 0.2 and frac < 1.0:
            return
        self.shown = now
        el = now - self.t0
        eta = f"{el * (1.0 - frac) / frac:4.0f} s left" if frac > 0.0 else "   ? s left"
        self.line = (f"{self.label} {stage:<6}[{'#' * int(frac * 30):<30}] {100 * frac:3.0f}%  "
                     f"{el:4.0f} s, {eta}")
        self.stream.write("\r\x1b[K" + self.line)
        self.stream.flush()

    def message(self, text: str) -> None:
        """A line above the bar (the bar is drawn again below it)."""
        if self.enabled:
            self.stream.write("\r\x1b[K" + text + "\n" + self.line)
            self.stream.flush()
        else:
            self.stream.write(text + "\n")
            self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.line:
            self.stream.write("\n")
            self.stream.flush()


def stats(x) -> dict:
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"count": 0, "median": 0.0, "mean": 0.0, "p95": 0.0, "max": 0.0}
    return {"count": int(x.size), "median": float(np.median(x)), "mean": float(x.mean()),
            "p95": float(np.percentile(x, 95)), "max": float(x.max())}


def finite(obj):
    """``obj`` with every non-finite float replaced by 0 (metrics.json holds finite figures)."""
    if isinstance(obj, dict):
        return {k: finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else 0.0
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


machine = _xla.machine_line  # a short description of this machine

