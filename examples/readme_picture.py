"""Draws the README's picture (docs/pages/img/walk_hop.png): a walk joined by a hop.

The walk (DS RS DS LS) stands on its right foot where the hop (FL LS) stands on its left.
The top rows are crowdsync's synchronized timeline (the walk's double support is held for
a step so the feet agree); the bottom row is what a naive crossfade of the same clips with
the same weights combines to, frame by frame: the red ERR where a right-foot support meets
a left-foot one.

    python examples/readme_picture.py [OUT.png]
"""

from __future__ import annotations

import pathlib
import sys

import numpy as np

import crowdsync as cs

DEFAULT_OUT = pathlib.Path(__file__).resolve().parents[1] / "docs" / "pages" / "img" / "walk_hop.png"


def naive_support(lib, tl, starts) -> np.ndarray:
    """``int[F]``: the phase code a naive crossfade shows each frame (every clip on its own clock)."""
    table = np.asarray(cs.COMBINE_TABLE)
    out = np.zeros(len(tl.frame_time), np.int64)
    for k, t in enumerate(np.asarray(tl.frame_time)):
        support = int(cs.Phase.DS)
        for slot, (t0, name) in enumerate(starts):
            if t < t0 or float(tl.weight[k, slot]) <= 0:
                continue
            clip = lib[name]
            ends = np.cumsum(clip.durations)
            e = int(np.searchsorted(ends, (t - t0) % ends[-1], side="right"))
            support = int(table[support, int(clip.phases[min(e, len(ends) - 1)])])
        out[k] = support
    return out


def scene():
    """``(library, timeline, starts)``: the walk (from 0 s) and the hop (from 0.55 s), equal priority."""
    walk = cs.make_clip("walk", ["DS", "RS", "DS", "LS"], [0.25] * 4, cyclic=True)
    hop = cs.make_clip("hop", ["FL", "LS"], [0.25, 0.25], cyclic=True)
    idle = cs.make_clip("idle", ["DS"], [1.0], cyclic=True)
    lib = cs.ClipLibrary([idle, walk, hop], neutral="idle", capacity=6, max_length=6)
    starts = [(0.0, "walk"), (0.55, "hop")]
    tl = cs.synchronize(lib, [cs.Start(0.0, 0, "walk", priority=1.0, fade_in=0.0),
                              cs.Start(0.55, 1, "hop", priority=1.0, fade_in=0.0)],
                        duration=2.0, fps=60, window=2)
    return lib, tl, starts


def main(argv=None) -> int:
    import matplotlib

    matplotlib.use("Agg")
    argv = sys.argv[1:] if argv is None else argv
    out = pathlib.Path(argv[0]) if argv else DEFAULT_OUT
    lib, tl, starts = scene()
    fig = cs.plot.plot_timeline(tl, title="a walk joined by a hop at 0.55 s, half and half",
                                compare={"naive crossfade": naive_support(lib, tl, starts)})
    fig.set_size_inches(8, 3.4)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80, bbox_inches="tight")
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
