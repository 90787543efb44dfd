"""The exported USD imported by Blender's USD importer (``bpy``, Blender as a Python module):
one armature per character, every pose bone's head per frame the in-memory joint position
within 1 mm, the frame range the stage's.

``bpy`` pins NumPy below 2 (crowdsync's JAX needs 2), so it lives in its own virtual
environment: the Python named by ``CROWDSYNC_BPY_PYTHON``, else ``.ci/bpy/bin/python``
(``.ci/run`` installs it there in the background for the heavy lane), else this one if it
imports ``bpy``. The test skips with a message where none has it. Blender is Z up: its
importer converts from the stage's +Y up, ``(x, y, z)_blender = (x, -z, y)_ours``.
"""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

import crowdsync as cs

pytest.importorskip("pxr", reason='usd-core missing: pip install -e ".[usd]"')

from exports import walk_run_crowd  # noqa: E402

READ_BACK = 1e-3   # metres: the bound for exported poses read back
FPS = 30.0
ORIGIN = (250.0, -40.0)
ROOT = pathlib.Path(__file__).resolve().parents[1]

SCRIPT = r'''
import json, sys
import bpy
path, out, fps, frames = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
sc = bpy.context.scene
sc.render.fps = int(fps)
bpy.ops.wm.usd_import(filepath=path)
arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
res = {"frame_start": sc.frame_start, "frame_end": sc.frame_end, "armatures": {}}
for o in arms:
    res["armatures"][o.parent.name if o.parent else o.name] = {pb.name: [] for pb in o.pose.bones}
for k in range(int(frames)):
    sc.frame_set(k)
    for o in arms:
        bones = res["armatures"][o.parent.name if o.parent else o.name]
        for pb in o.pose.bones:
            bones[pb.name].append(list(o.matrix_world @ pb.head))
json.dump(res, open(out, "w"))
'''


def _bpy_python():
    """A Python that imports bpy, or None."""
    for cand in (os.environ.get("CROWDSYNC_BPY_PYTHON"), str(ROOT / ".ci" / "bpy" / "bin" / "python"),
                 sys.executable):
        if cand and pathlib.Path(cand).exists():
            ok = subprocess.run([cand, "-c", "import bpy"], capture_output=True, timeout=120)
            if ok.returncode == 0:
                return cand
    return None


BPY = _bpy_python()
pytestmark = [pytest.mark.heavy,
              pytest.mark.skipif(BPY is None, reason="no Python with bpy (python -m venv .ci/bpy && "
                                                     ".ci/bpy/bin/pip install bpy, or set CROWDSYNC_BPY_PYTHON)")]


def test_blender_imports_the_skeletons_as_posed(tmp_path):
    rig, pose, scale = walk_run_crowd([0.86, 1.0], [[0, 0], [-2, 3]], [0.0, -2.5])
    f = pose.positions.shape[0]
    path = cs.export.write_usd(tmp_path / "crowd.usd", rig, pose, FPS, scale=scale, names=["walker", "tall"],
                               spans=[(0, f), (12, f)], origin=ORIGIN)
    script = tmp_path / "dump.py"
    script.write_text(SCRIPT)
    out = tmp_path / "bones.json"
    run = subprocess.run([BPY, str(script), "--", path, str(out), str(int(FPS)), str(f)],
                         capture_output=True, text=True, timeout=600)
    assert out.exists(), run.stdout[-3000:] + run.stderr[-3000:]
    res = json.loads(out.read_text())
    assert (res["frame_start"], res["frame_end"]) == (0, f - 1)
    assert sorted(res["armatures"]) == ["tall", "walker"]
    pos = np.asarray(pose.positions, np.float64) + np.array([ORIGIN[0], 0.0, ORIGIN[1]])
    for c, name in enumerate(("walker", "tall")):
        bones = res["armatures"][name]
        got = np.stack([np.asarray(bones[j], np.float64) for j in rig.joint_names], axis=1)   # [F, J, 3]
        ours = np.stack([got[..., 0], got[..., 2], -got[..., 1]], axis=-1)
        assert np.abs(ours - pos[:, c]).max() <= READ_BACK, name
