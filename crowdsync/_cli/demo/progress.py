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

