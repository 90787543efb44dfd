"""Does sharding the character axis over two devices beat one device?

Runs the crowd of ``crowd_budget.py`` (same traffic: a start or stop every 1–3 s per
character, A/2 starts in each character's first second) in two subprocesses:

* ``1 device``: the default CPU backend (XLA splits each fusion over its intra-op threads);
* ``2 devices``: ``XLA_FLAGS=--xla_force_host_platform_device_count=2``, the state and
  every command batch sharded ``P("chars")`` over a ``("chars",)`` mesh with
  ``crowdsync._engine.shard`` (``make_mesh``, ``shard_state``, ``shard_commands``).

Both report compile time apart, median and p95 ms per frame (``block_until_ready``), and
a checksum of the last frames so that one can see the two runs computed the same thing.
On a machine with one CPU socket the two "devices" share the same cores as the intra-op
thread pool, so a gain is not expected; on several hosts
(``jax.distributed``) each device is a machine and the crowd scales like independent
processes.

Usage::

    python benchmarks/sharding.py                       # N = 100 000 and 1 000 000, A = 4
    python benchmarks/sharding.py -N 100000 -A 8 --frames 30
    python benchmarks/sharding.py --quick               # N = 1000, a few frames
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent


def worker(n: int, slots: int, frames: int, warmup: int, sharded: bool) -> dict:
    sys.path.insert(0, str(HERE))
    import jax
    import numpy as np
    from crowd_budget import DT, dense_commands, frame_events, make_traffic

    import crowdsync as cs
    from crowdsync._engine.shard import make_mesh, shard_commands, shard_state

    lib = cs.builtin_library()
    total = warmup + frames
    traffic = make_traffic(lib, n, slots, total, seed=0)
    crowd = cs.Crowd(lib, n, slots=slots, window=5)
    mesh = make_mesh() if sharded else None
    state = crowd.init()
    if sharded:
        state = shard_state(state, mesh)
    times = []
    first = None
    checksum = 0.0
    for f in range(total):
        cmds = dense_commands(crowd, frame_events(traffic, f))
        if sharded:
            cmds = shard_commands(cmds, mesh)
        jax.block_until_ready(cmds)
        t = time.perf_counter()
        state, fr = crowd.step(state, cmds, dt=DT)
        jax.block_until_ready((state, fr))
        dt = time.perf_counter() - t
        if f == 0:
            first = dt
        elif f >= warmup:
            times.append(dt)
        if f >= total - 3:
            checksum += float(np.asarray(fr.motion_time, np.float64).sum()) + float(np.asarray(fr.support).sum())
    devices = sorted({d.id for x in jax.tree_util.tree_leaves(state) for d in x.sharding.device_set})
    times = np.asarray(times)
    med = float(np.median(times))
    return dict(method="jax_2dev" if sharded else "jax_1dev", N=n, A=slots, devices=len(devices),
                frames=len(times), median_ms=med * 1e3, p95_ms=float(np.percentile(times, 95)) * 1e3,
                compile_s=max(first - med, 0.0), chars_frames_per_s=n / med, checksum=checksum)


def run(n, slots, frames, warmup, sharded, timeout) -> dict:
    env = dict(os.environ)
    env.pop("JAX_NUM_CPU_DEVICES", None)
    if sharded:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    cmd = [sys.executable, str(pathlib.Path(__file__).resolve()), "--worker", "-N", str(n), "-A", str(slots),
           "--frames", str(frames), "--warmup", str(warmup)] + (["--sharded"] if sharded else [])
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    if proc.returncode:
        raise RuntimeError(f"worker failed ({' '.join(cmd)}):\n{proc.stderr[-3000:]}")
    line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[len("RESULT "):])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-N", "--n", default="100000,1000000", help="comma-separated crowd sizes (even)")
    ap.add_argument("-A", "--slots", type=int, default=4)
    ap.add_argument("--frames", type=int, default=30, help="timed frames")
    ap.add_argument("--warmup", type=int, default=60, help="untimed frames first (frame 0 compiles)")
    ap.add_argument("--quick", action="store_true", help="N = 1000, 10 frames after 20")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per subprocess")
    ap.add_argument("--out", default=str(HERE / "out" / "sharding.json"))
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--sharded", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print("RESULT " + json.dumps(worker(int(args.n), args.slots, args.frames, args.warmup, args.sharded)))
        return 0
    ns = [int(x) for x in args.n.split(",") if x]
    if args.quick:
        ns, args.frames, args.warmup = [1000], 10, 20
    sys.path.insert(0, str(HERE))
    from crowd_budget import machine
    print(f"machine: {machine()}")
    rows = []
    for n in ns:
        for sharded in (False, True):
            print(f"... N={n} A={args.slots} {'2 devices' if sharded else '1 device'}", flush=True)
            rows.append(run(n, args.slots, args.frames, args.warmup, sharded, args.timeout))
    print(f"{'method':9s} {'N':>8s} {'A':>2s} {'dev':>3s} {'median ms':>10s} {'p95 ms':>9s} {'compile s':>9s} "
          f"{'chars*frames/s':>15s}  same result")
    for r in rows:
        ref = next(x for x in rows if x["N"] == r["N"] and x["method"] == "jax_1dev")
        same = abs(r["checksum"] - ref["checksum"]) <= 1e-6 * max(1.0, abs(ref["checksum"]))
        r["same_as_1dev"] = bool(same)
        print(f"{r['method']:9s} {r['N']:>8d} {r['A']:>2d} {r['devices']:>3d} {r['median_ms']:>10.2f} "
              f"{r['p95_ms']:>9.2f} {r['compile_s']:>9.2f} {r['chars_frames_per_s']:>15.3g}  {'yes' if same else 'NO'}")
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(rows, indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
