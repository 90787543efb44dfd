"""How long a crowd-sized USD stage takes to write, and Blender's USD importer to read.

``crowdsync.export.write_usd`` writes ``--agents`` characters over ``--frames`` frames at 30
fps on the built-in skeleton (one shared ``Skeleton`` definition, a ``SkelAnimation`` each,
every tenth agent entering late so visibility is animated); the poses are random unit
quaternions and positions (the file's size and the importer's work do not depend on what the
joints do). Then Blender as a Python module (``bpy``, in its own environment: it pins NumPy
below 2) imports the stage with ``bpy.ops.wm.usd_import`` in a subprocess. Printed: the
write's wall and CPU time, the file's size, the import's wall and CPU time, the armatures
Blender made and the importer process's peak resident memory.

Run::

    python benchmarks/usd_import.py --agents 1000 --frames 300 --bpy-python .ci/bpy/bin/python
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time
from collections import namedtuple

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
IMPORT = r'''
import json, resource, sys, time
import bpy
path, out = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
t, c = time.perf_counter(), time.process_time()
bpy.ops.wm.usd_import(filepath=path)
res = {"import_wall_s": time.perf_counter() - t, "import_cpu_s": time.process_time() - c,
       "armatures": sum(o.type == "ARMATURE" for o in bpy.data.objects),
       "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
json.dump(res, open(out, "w"))
'''


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--agents", type=int, default=1000, help="characters (default 1000)")
    p.add_argument("--frames", type=int, default=300, help="frames at 30 fps (default 300)")
    p.add_argument("--bpy-python", default=os.environ.get("CROWDSYNC_BPY_PYTHON", str(ROOT / ".ci/bpy/bin/python")),
                   help="a Python with bpy (default $CROWDSYNC_BPY_PYTHON or .ci/bpy/bin/python)")
    p.add_argument("--json", type=pathlib.Path, help="also write the figures here")
    p.add_argument("--quick", action="store_true", help="20 agents over 30 frames")
    args = p.parse_args(argv)
    if args.quick:
        args.agents, args.frames = 20, 30
    try:
        import pxr  # noqa: F401
    except ImportError:
        print('usd_import: usd-core is not installed: pip install "crowdsync[usd]"', file=sys.stderr)
        return 1
    import crowdsync as cs

    rig = cs.pose.make_rig_library(cs.builtin_library())
    n, f, j = args.agents, args.frames, rig.num_joints
    rng = np.random.default_rng(0)
    q = rng.normal(size=(f, n, j, 4)).astype(np.float32)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    pose = namedtuple("Pose", "positions rotations")(rng.normal(size=(f, n, j, 3)).astype(np.float32), q)
    spans = [((i % 10 == 0) * (f // 3), f) for i in range(n)]
    res = {"agents": n, "frames": f}
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "crowd.usd"
        t, c = time.perf_counter(), time.process_time()
        cs.export.write_usd(path, rig, pose, 30.0, spans=spans)
        res.update(write_wall_s=time.perf_counter() - t, write_cpu_s=time.process_time() - c,
                   file_mb=path.stat().st_size / 2**20)
        print(f"usd_import: write_usd {n} agents x {f} frames: {res['write_wall_s']:.1f} s wall, "
              f"{res['write_cpu_s']:.1f} s CPU, {res['file_mb']:.0f} MB")
        bpy = pathlib.Path(args.bpy_python)
        ok = bpy.exists() and subprocess.run([str(bpy), "-c", "import bpy"], capture_output=True).returncode == 0
        if not ok:
            print(f"usd_import: no bpy at {bpy} (python -m venv .ci/bpy && .ci/bpy/bin/pip install bpy): "
                  "Blender's import not measured", file=sys.stderr)
        else:
            script, out = pathlib.Path(tmp) / "imp.py", pathlib.Path(tmp) / "imp.json"
            script.write_text(IMPORT)
            run = subprocess.run([str(bpy), str(script), "--", str(path), str(out)], capture_output=True, text=True)
            if not out.exists():
                print(run.stdout[-2000:] + run.stderr[-2000:], file=sys.stderr)
                return 1
            res.update(json.loads(out.read_text()))
            print(f"usd_import: Blender imported {res['armatures']} armatures in {res['import_wall_s']:.1f} s wall, "
                  f"{res['import_cpu_s']:.1f} s CPU, peak resident memory {res['peak_rss_mb']:.0f} MB")
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
