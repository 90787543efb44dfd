"""Exporting a whole simulated hall: every agent out, time and peak memory.

A JuPedSim hall (``examples/jupedsim_crowd.py``'s ``simulate_living``: agents enter by two
walls, visit points inside, pause, and leave) sampled at ``--fps``, written as a tracks CSV
(``agent,time,x,y``, alive samples only), then ``crowdsync animate-tracks`` run on it as a
user runs it (every agent exported as BVH and, with ``--gltf``, one ``crowd.glb``) under
``/usr/bin/time -v``: wall and CPU seconds and the peak resident memory of the whole
command (reading, synchronizing, posing, locking, writing), with the machine's load.

    python benchmarks/export_hall.py [--quick] [--seconds 60] [--inflow 30] [--width 60] [--depth 30] [--gltf]

Needs jupedsim (``pip install --no-deps "jupedsim<2" shapely deprecated wrapt``).
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import os
import pathlib
import re
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent


def hall(path: pathlib.Path, seconds: float, fps: float, inflow: float, seed: int, width: float = 40.0,
         depth: float = 20.0) -> dict:
    """Simulates the hall and writes its tracks CSV; returns what it holds."""
    spec = importlib.util.spec_from_file_location("jupedsim_crowd", ROOT / "examples" / "jupedsim_crowd.py")
    ex = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ex)
    t0 = time.perf_counter()
    sim = ex.simulate_living(seconds, fps, seed, inflow=inflow, width=width, depth=depth, progress=False)
    sim_s = time.perf_counter() - t0
    pos, alive = sim["pos"], sim["alive"]          # [F, M, 2], [F, M]
    f, m = alive.shape
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["agent", "time", "x", "y"])
        for k in range(f):
            for i in np.flatnonzero(alive[k]):
                w.writerow([int(i), f"{k / fps:.4f}", f"{pos[k, i, 0]:.4f}", f"{pos[k, i, 1]:.4f}"])
    return dict(agents=int(m), frames=int(f), peak_alive=int(sim["peak"]), agent_frames=int(alive.sum()),
                simulation_s=sim_s)


def timed(args: list[str], env) -> dict:
    """``/usr/bin/time -v`` on a command: wall, user + system CPU seconds, peak RSS."""
    r = subprocess.run(["/usr/bin/time", "-v", *args], capture_output=True, text=True, env=env, cwd=ROOT)
    if r.returncode != 0:
        raise SystemExit(f"export_hall: the command failed ({r.returncode}):\n{r.stderr[-3000:]}")

    def field(name):
        return re.search(rf"{re.escape(name)}: (.+)", r.stderr).group(1).strip()

    wall = field("Elapsed (wall clock) time (h:mm:ss or m:ss)").split(":")
    wall_s = sum(float(x) * 60 ** i for i, x in enumerate(reversed(wall)))
    return dict(wall_s=wall_s, cpu_s=float(field("User time (seconds)")) + float(field("System time (seconds)")),
                peak_rss_mb=int(field("Maximum resident set size (kbytes)")) / 1024.0, stdout=r.stdout)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a 12 s hall of a few dozen agents")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--fps", type=float, default=25.0, help="sampling rate (must divide 100)")
    ap.add_argument("--inflow", type=float, default=30.0, help="arrivals per second")
    ap.add_argument("--width", type=float, default=60.0, help="the hall's width (m)")
    ap.add_argument("--depth", type=float, default=30.0, help="the hall's depth (m)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--gltf", action="store_true", help="also write crowd.glb (default: BVH files only)")
    ap.add_argument("--json", type=pathlib.Path, default=None)
    args = ap.parse_args(argv)
    if args.quick:
        args.seconds, args.inflow = 12.0, 4.0
    try:
        import jupedsim  # noqa: F401
    except ImportError:
        print('export_hall: jupedsim is not installed: pip install --no-deps "jupedsim<2" shapely deprecated wrapt',
              file=sys.stderr)
        return 1
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        src = tmp / "hall.csv"
        info = hall(src, args.seconds, args.fps, args.inflow, args.seed, args.width, args.depth)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
        cmd = [sys.executable, "-m", "crowdsync", "animate-tracks", str(src), "--out", str(tmp / "out"), "--quiet",
               "--format", "bvh", *(["gltf"] if args.gltf else [])]
        load = os.getloadavg()
        run = timed(cmd, env)
        out = tmp / "out"
        bvh = sorted(out.glob("*.bvh"))
        with open(out / "agents.csv") as fh:
            rows = sum(1 for _ in fh) - 1
        res = dict(info, exported=len(bvh), index_rows=rows, formats=["bvh"] + (["gltf"] if args.gltf else []),
                   wall_s=run["wall_s"], cpu_s=run["cpu_s"], peak_rss_mb=run["peak_rss_mb"],
                   glb_mb=(out / "crowd.glb").stat().st_size / 2 ** 20 if args.gltf else None,
                   bvh_mb=sum(p.stat().st_size for p in bvh) / 2 ** 20, load_before=list(load),
                   load_after=list(os.getloadavg()), cores=os.cpu_count())
    print(f"export_hall: {res['agents']} agents ({res['peak_alive']} at once), {res['frames']} frames of "
          f"{1 / args.fps:g} s; animate-tracks exported {res['exported']} BVH files"
          + (f" and crowd.glb ({res['glb_mb']:.0f} MB)" if args.gltf else "")
          + f" in {res['wall_s']:.1f} s wall, {res['cpu_s']:.1f} s CPU, peak RSS {res['peak_rss_mb']:.0f} MB "
          f"(load {load[0]:.1f} before, {res['load_after'][0]:.1f} after, {res['cores']} cores)")
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
