"""The ``crowdsync demo``, ``crowdsync bench`` and ``crowdsync export`` commands.

**The demo.** ``N`` characters (default 1000) play the built-in clips (or the user's BVH
files): every character starts or stops something every 1-3 s at random (walk, run,
stand, jump, punch), through :meth:`crowdsync.Crowd.commands`, and the crowd is advanced
frame by frame with :meth:`crowdsync.Crowd.step`, synchronized. A sample of characters is
then posed twice with the same blend weights: synchronized (each slot at its warped
motion time) and as a *naive crossfade* (each clip at its own clock from the moment its
start was requested, as a plain crossfade starts a clip when asked; no warp), and the two
are compared with the GMD foot-skating ratio and the mean sliding speed of the feet. The
report picks a sampled character whose naive crossfade plants the right foot in one clip
while another plants the left, and shows from the crowd's own frames what crowdsync did
with the same commands instead (a delayed start, a clip slowed until the feet agree).
Everything lands in a report folder:
``index.html``, ``metrics.json``, PNG plots and an animated ``preview.gif``.

One concept per file, each importing only the ones before it:

* ``clips``: the clip library (built-in or the user's BVH files);
* ``progress``: progress lines, compile estimates, small statistics;
* ``traffic``: the crowd and its random commands;
* ``posing``: poses and blended support of the sampled characters, both ways;
* ``preview``: the animated GIF;
* ``mechanism``: which character and moment show synchronization at work;
* ``report``: the PNG plots; ``page``: ``index.html``;
* ``run``: :func:`run_demo` and its printed :func:`summary`;
* ``bench``: ``crowdsync bench``; ``export``: ``crowdsync export``.
"""

from .bench import (
    bench_commands as bench_commands,
    bench_table as bench_table,
    run_bench as run_bench,
)
from .export import export_demo_crowd as export_demo_crowd
from .run import (
    DemoResult as DemoResult,
    run_demo as run_demo,
    summary as summary,
)
