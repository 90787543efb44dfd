"""Writes ``crowdsync/samples/tracks.csv``, the sample tracks file that ships with crowdsync.

Six agents for 6 s at 25 Hz on a simulator's ground (x, y in metres, z up), each given by a
speed profile along a path, so that the file shows what ``crowdsync animate-tracks`` does
with the usual cases: a steady walk, a walk that stops and goes on, a jog on a curve, a
start from standing, an agent that enters late, and one that speeds up to a run and
leaves early. No random numbers: running it again writes the same file.

    python examples/make_sample_tracks.py [OUT.csv]

The file is checked by reading it back with ``crowdsync.tracks.read_tracks``.
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np

FPS = 25
SECONDS = 6.0
DEFAULT_OUT = pathlib.Path(__file__).resolve().parents[1] / "crowdsync" / "samples" / "tracks.csv"


def _speed(t, knots):
    """Piecewise-linear speed (m/s) through ``[(time, speed), ...]``."""
    ts, vs = zip(*knots)
    return np.interp(t, ts, vs)


def agents():
    """``(id, start xy, start heading, speed knots, turn rate rad/s, first time, last time)``."""
    return [
        (0, (-6.0, -3.0), 0.0, [(0, 1.3), (6, 1.3)], 0.0, 0.0, SECONDS),             # steady walk
        (1, (-5.0, 2.0), -0.5, [(0, 1.1), (2.2, 1.1), (3.0, 0.0), (4.0, 0.0),          # stops, goes on
                                (4.8, 1.1), (6, 1.1)], 0.0, 0.0, SECONDS),
        (2, (0.0, -4.0), 0.0, [(0, 2.4), (6, 2.4)], 0.6, 0.0, SECONDS),               # jogs on a curve
        (3, (2.0, 3.0), np.pi, [(0, 0.0), (2.0, 0.0), (3.0, 1.4), (6, 1.4)], 0.0, 0.0, SECONDS),
        (4, (7.0, 0.5), np.pi, [(0, 1.2), (6, 1.2)], -0.15, 1.5, SECONDS),            # enters at 1.5 s
        (5, (-7.0, 0.0), 0.1, [(0, 1.3), (2.5, 1.3), (3.5, 3.2), (6, 3.2)], 0.0, 0.0, 5.0),  # runs, leaves
    ]


def rows():
    """The CSV rows ``(agent, time, x, y, heading)`` of every agent, in time order."""
    dt = 1.0 / FPS
    t = np.arange(round(SECONDS * FPS) + 1) * dt
    out = []
    for ident, (x0, y0), h0, knots, turn, first, last in agents():
        v = _speed(t, knots)
        heading = h0 + turn * t
        step_x = np.r_[0.0, (v[:-1] * np.cos(heading[:-1]) * dt)]
        step_y = np.r_[0.0, (v[:-1] * np.sin(heading[:-1]) * dt)]
        x, y = x0 + np.cumsum(step_x), y0 + np.cumsum(step_y)
        for k in np.flatnonzero((t >= first - 1e-9) & (t <= last + 1e-9)):
            out.append((ident, t[k], x[k], y[k], heading[k]))
    out.sort(key=lambda r: (round(r[1] * FPS), r[0]))
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    out = pathlib.Path(argv[0]) if argv else DEFAULT_OUT
    with open(out, "w", encoding="utf-8", newline="\n") as fh:
        fh.write("agent,time,x,y,heading\n")
        for ident, t, x, y, h in rows():
            fh.write(f"{ident},{t:.2f},{x:.3f},{y:.3f},{(h + np.pi) % (2 * np.pi) - np.pi:.4f}\n")
    import crowdsync as cs

    tracks = cs.tracks.read_tracks(out)
    print(f"{out}: {tracks.alive.shape[1]} agents, {tracks.alive.shape[0]} frames at "
          f"{1 / tracks.dt:g} Hz, {int(tracks.alive.sum())} samples")
    return 0


if __name__ == "__main__":
    sys.exit(main())
