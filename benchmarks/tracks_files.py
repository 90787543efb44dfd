"""What a user checks after ``crowdsync animate-tracks``, read back from the files it writes.

Two simulators' crowds, each written as such a tool writes its tracks (a CSV
``agent,time,x,y,heading``: text ids ``ped_<n>``, 4-decimal times and coordinates, the
heading in radians counter-clockwise from +x, alive samples only):

- ``jupedsim hall``: ``examples/jupedsim_crowd.py``'s ``simulate_living`` (a 40 x 20 m
  JuPedSim hall; agents arrive by two walls over the first ``seconds - 8`` s, at about
  ``--agents / (seconds - 8)`` per second, so most enter late; they visit points, some
  pause, and leave by the other walls), headings JuPedSim's orientation vectors;
- ``social-force corridor``: ``benchmarks/controller_tracks.py``'s ``social_force``
  (``--agents`` agents in two opposing flows, runners, late entries, early leavers, stops
  dead at goals), headings the direction of travel (held while standing).

Each CSV is given to ``crowdsync animate-tracks CSV --out DIR --format bvh gltf --quiet``
(every agent, the default) in a subprocess under ``/usr/bin/time -v`` (export_hall.py's
``timed``), and from what it wrote:

- agents: metrics.json's ``agents`` (and ``input.agents_in_file``), agents.csv's rows;
  files: the BVH files and crowd.glb;
- skating: :func:`crowdsync.pose.skating_ratio` (GMD's definition: toes at 20 fps, contact
  below 5 cm on two frames, skating above 0.5 m/s instantaneous and over 5 intervals) on
  the toe joints of every BVH file read back with :func:`crowdsync.motion.read_bvh`
  (metres, ``scale=0.01``), at the window datum (each file's lowest toe height, the
  function's default) and at y = 0; the mean over the agents (as ``compare_locks``);
- root to track: the BVH root's ground position ``(X, Z)`` mapped back to the simulator's
  frame (``crowdsync.tracks.to_simulator``: ``x = X, y = -Z``; the files hold world
  coordinates, the re-centring origin added back), frame ``j`` of an agent's file at
  agents.csv's ``first_time + j * dt``, against the CSV's sample at that time, over each
  agent's span (a filled gap has no sample and is skipped); median and max, in cm
  (target: within ``--root-tolerance``, 5 cm);
- facing: metrics.json's ``facing`` (agents turning more than 30 deg in one frame, target
  0; first-facing error p95), and the same count from the BVH root's yaw (the root's +Z
  axis on the ground, frame to frame: it includes the clip's pelvis sway);
- stride share: metrics.json's ``stride.share`` (moving 2 s windows whose strides go
  within 10 % of the track's path);
- late agents visible before entry: in crowd.glb read back (pygltflib), agents whose first
  frame is not 0 and whose node has no scale key or a non-zero scale key before their first
  frame (target 0), and likewise shown after their last frame;
- export: the command's wall and CPU seconds and peak RSS.

Run::

    python benchmarks/tracks_files.py [--quick] [--agents 120] [--seconds 30] [--fps 25] [--json PATH]

Needs jupedsim (``pip install --no-deps "jupedsim<2" shapely deprecated wrapt``) and
pygltflib (``pip install "crowdsync[export]"``).
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import json
import os
import pathlib
import shutil
import sys
import tempfile
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from _data import have  # noqa: E402


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def write_csv(path, agent, t, x, y, heading) -> int:
    """A simulator's CSV: ``agent,time,x,y,heading``, text ids, 4 decimals. Returns the rows."""
    order = np.lexsort((np.asarray(agent), np.asarray(t)))
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["agent", "time", "x", "y", "heading"])
        for r in order:
            w.writerow([f"ped_{int(agent[r])}", f"{t[r]:.4f}", f"{x[r]:.4f}", f"{y[r]:.4f}", f"{heading[r]:.4f}"])
    return int(order.size)


def hall_samples(agents, seconds, fps, seed):
    """The JuPedSim hall's alive samples ``(agent, time, x, y, heading)``."""
    ex = _load("jupedsim_crowd", ROOT / "examples" / "jupedsim_crowd.py")
    inflow = agents / max(seconds - 8.0, 1.0)
    sim = ex.simulate_living(seconds, fps, seed, inflow=inflow, progress=False)
    k, i = np.nonzero(sim["alive"])
    p = sim["pos"][k, i]
    return i, k / fps, p[:, 0], p[:, 1], sim["heading"][k, i]


def corridor_samples(agents, seconds, fps, seed):
    """The social-force corridor's samples, with the direction of travel as heading."""
    ct = _load("controller_tracks", HERE / "controller_tracks.py")
    a, t, x, y = ct.social_force(seconds, fps, seed, agents=agents)
    heading = np.zeros_like(x)
    for i in np.unique(a):
        rows = np.flatnonzero(a == i)
        rows = rows[np.argsort(t[rows])]
        dx, dy = np.diff(x[rows]), np.diff(y[rows])
        h = np.arctan2(dy, dx)
        moving = np.hypot(dx, dy) * fps > 0.05
        last, out = (h[moving][0] if moving.any() else 0.0), np.zeros(rows.size)
        for j in range(rows.size):
            if j < h.size and moving[j]:
                last = h[j]
            out[j] = last
        heading[rows] = out
    return a, t, x, y, heading


def _glb_visibility(path, index, fps, frames):
    """Agents of crowd.glb shown before their first frame / after their last one."""
    import pygltflib

    g = pygltflib.GLTF2().load(str(path))
    blob = g.binary_blob()

    def acc(i):
        a = g.accessors[i]
        v = g.bufferViews[a.bufferView]
        width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[a.type]
        return np.frombuffer(blob, np.float32, a.count * width,
                             v.byteOffset + (a.byteOffset or 0)).reshape(a.count, width)

    nodes = {n.name: i for i, n in enumerate(g.nodes)}
    scale = {}
    for anim in g.animations:
        for ch in anim.channels:
            if ch.target.path == "scale":
                scale[ch.target.node] = anim.samplers[ch.sampler]
    late = before = after = 0
    for r in index:
        lo, hi = int(r["first_frame"]), int(r["last_frame"]) + 1
        late += lo > 0
        s = scale.get(nodes.get(r["name"]))
        if s is None:
            before += lo > 0
            continue
        t, v = acc(s.input)[:, 0], acc(s.output)
        shown = np.any(v != 0.0, axis=1)
        if lo > 0:
            before += bool(np.any(shown & (t < lo / fps - 1e-6)))
        if hi < frames:
            after += bool(np.any(shown & (t >= hi / fps - 1e-6)))
    return dict(late_agents=int(late), late_visible_before_entry=int(before),
                shown_after_leaving=int(after), scale_keyed=len(scale))


def read_back(csv_path, out, fps) -> dict:
    """The figures of the module docstring from animate-tracks' folder ``out``."""
    import crowdsync as cs

    metrics = json.loads((out / "metrics.json").read_text())
    with open(out / "agents.csv") as fh:
        index = list(csv.DictReader(fh))
    dt = float(metrics["dt"])
    samples = {}
    with open(csv_path) as fh:
        for r in csv.DictReader(fh):
            samples.setdefault(r["agent"], {})[int(round(float(r["time"]) / dt))] = (float(r["x"]), float(r["y"]))
    bvh = sorted(out.glob("*.bvh"))
    ratio_w, ratio_0, dist, turns, turn_max = [], [], [], 0, 0.0
    for r in index:
        m = cs.motion.read_bvh(out / f"{r['name']}.bvh", scale=0.01)
        p = np.asarray(m.positions, np.float64)
        if p.shape[0] >= 2:
            ratio_w.append(float(cs.pose.skating_ratio(p, m.fps, m.feet).ratio))
            ratio_0.append(float(cs.pose.skating_ratio(p, m.fps, m.feet, floor=0.0).ratio))
        sim_xy, _ = cs.tracks.to_simulator(p[:, 0, [0, 2]])
        k0 = int(round(float(r["first_time"]) / dt))
        track = samples[r["agent"].split("~")[0]]
        for j in range(p.shape[0]):
            s = track.get(k0 + j)
            if s is not None:
                dist.append(float(np.hypot(sim_xy[j, 0] - s[0], sim_xy[j, 1] - s[1])))
        q = np.asarray(m.rotations[:, 0], np.float64)                      # (x, y, z, w)
        x, y, z, w = q.T
        yaw = np.arctan2(2 * (x * z + w * y), 1 - 2 * (x * x + y * y))   # the root's +Z on the ground
        if yaw.size >= 2:
            step = np.degrees(np.abs(np.mod(np.diff(yaw) + np.pi, 2 * np.pi) - np.pi)).max()
            turns += step > 30.0
            turn_max = max(turn_max, float(step))
    dist = np.asarray(dist)
    glb = out / "crowd.glb"
    vis = _glb_visibility(glb, index, 1.0 / dt, metrics["frames"]) if glb.exists() and have("pygltflib") else None
    f = metrics["facing"]
    return dict(
        agents=metrics["agents"], agents_in_file=metrics["input"]["agents_in_file"], index_rows=len(index),
        frames=metrics["frames"], dt=dt, bvh_files=len(bvh), glb_files=len(list(out.glob("*.glb"))),
        skating_window=float(np.mean(ratio_w)) if ratio_w else float("nan"),
        skating_y0=float(np.mean(ratio_0)) if ratio_0 else float("nan"),
        root_track_median_m=float(np.median(dist)) if dist.size else float("nan"),
        root_track_max_m=float(dist.max()) if dist.size else float("nan"), root_track_samples=int(dist.size),
        facing=f, bvh_turning_over_30deg=int(turns), bvh_turn_max_deg=turn_max,
        stride_share=metrics["stride"]["share"], stride_windows=metrics["stride"]["windows"],
        glb=vis, input_messages=metrics["input"]["messages"])


def crowd(name, make, args, tmp, env) -> dict:
    """Simulates, writes the CSV, runs animate-tracks, reads its files back."""
    from export_hall import timed

    t0 = time.perf_counter()
    agent, t, x, y, heading = make(args.agents, args.seconds, args.fps, args.seed)
    sim_s = time.perf_counter() - t0
    src = tmp / f"{name.split()[-1]}.csv"
    rows = write_csv(src, agent, t, x, y, heading)
    out = tmp / f"{name.split()[-1]}_out"
    exe = shutil.which("crowdsync", path=str(pathlib.Path(sys.executable).parent))
    cmd = [exe] if exe else [sys.executable, "-m", "crowdsync"]
    cmd += ["animate-tracks", str(src), "--out", str(out), "--format", "bvh", *(["gltf"] if have("pygltflib") else []),
            "--quiet"]
    run = timed(cmd, env)
    r = read_back(src, out, args.fps)
    r.update(crowd=name, csv_rows=rows, simulation_s=sim_s, wall_s=run["wall_s"], cpu_s=run["cpu_s"],
             peak_rss_mb=run["peak_rss_mb"], command=" ".join(["crowdsync", *cmd[cmd.index("animate-tracks"):]]))
    return r


HEADER = ("crowd", "agents (file)", "files", "skating win / y0", "root-track med / max cm",
          "turn>30 json / bvh", "max turn deg json / bvh", "1st facing p95", "stride", "late shown", "wall s", "CPU s", "peak MB")


def row(r) -> tuple:
    f, g = r["facing"], r["glb"]
    return (r["crowd"], f"{r['agents']} ({r['agents_in_file']})", f"{r['bvh_files']} bvh + {r['glb_files']} glb",
            f"{r['skating_window']:.4f} / {r['skating_y0']:.4f}",
            f"{100 * r['root_track_median_m']:.2f} / {100 * r['root_track_max_m']:.2f}",
            f"{f['agents_turning_over_30deg_in_a_frame']} / {r['bvh_turning_over_30deg']}",
            f"{f['turn_max_deg_per_frame']:.1f} / {r['bvh_turn_max_deg']:.1f}",
            f"{f['first_facing_error_p95_deg']:.1f} deg",
            "n/a" if r["stride_share"] is None else f"{100 * r['stride_share']:.1f} %",
            "n/a" if g is None else f"{g['late_visible_before_entry']} of {g['late_agents']}",
            f"{r['wall_s']:.1f}", f"{r['cpu_s']:.1f}", f"{r['peak_rss_mb']:.0f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="12 agents for 6 s per crowd")
    ap.add_argument("--agents", type=int, default=120, help="agents per crowd (default 120)")
    ap.add_argument("--seconds", type=float, default=30.0, help="simulated seconds (default 30)")
    ap.add_argument("--fps", type=float, default=25.0, help="sampling rate dividing 100 (default 25)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", type=pathlib.Path, default=None, help="also write the figures here")
    args = ap.parse_args(argv)
    if args.quick:
        args.agents, args.seconds = 12, 6.0
    if not have("jupedsim"):
        print('tracks_files: skipped, jupedsim is not installed: pip install --no-deps "jupedsim<2" shapely '
              "deprecated wrapt")
        return 0
    if not have("pygltflib"):
        print('tracks_files: no pygltflib, so no crowd.glb and no visibility check (pip install "crowdsync[export]")',
              file=sys.stderr)
    from crowdsync._xla import machine

    env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    load = os.getloadavg()
    res = {"agents": args.agents, "seconds": args.seconds, "fps": args.fps, "seed": args.seed, "crowds": {}}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        for name, make in (("jupedsim hall", hall_samples), ("social-force corridor", corridor_samples)):
            res["crowds"][name] = crowd(name, make, args, tmp, env)
    res.update(load_before=list(load), load_after=list(os.getloadavg()), machine=machine())
    rows = [HEADER] + [row(r) for r in res["crowds"].values()]
    width = [max(len(str(x[c])) for x in rows) for c in range(len(HEADER))]
    print(f"tracks_files: {args.agents} agents x {args.seconds:g} s at {args.fps:g} Hz per crowd (seed {args.seed}); "
          f"crowdsync animate-tracks CSV --out DIR --format bvh gltf --quiet; load {load[0]:.2f} before, "
          f"{res['load_after'][0]:.2f} after, {os.cpu_count()} cores")
    for i, x in enumerate(rows):
        print("| " + " | ".join(str(v).ljust(w) for v, w in zip(x, width)) + " |")
        if i == 0:
            print("|" + "|".join("-" * (w + 2) for w in width) + "|")
    for r in res["crowds"].values():
        g = r["glb"]
        extra = "" if g is None else (f"; crowd.glb: {g['scale_keyed']} nodes with scale keys, "
                                      f"{g['shown_after_leaving']} shown after leaving")
        print(f"  {r['crowd']}: {r['csv_rows']} CSV rows, {r['frames']} frames; {r['root_track_samples']} root samples "
              f"against the CSV; stride over {r['stride_windows']} windows{extra}; reading: "
              + ("; ".join(r["input_messages"]) or "nothing to treat"))
    if args.json:
        args.json.write_text(json.dumps(res, indent=2, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
