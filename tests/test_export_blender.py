"""Exported BVH and glTF imported by Blender (headless): every pose bone's head, the joint's
world position, per frame equals the in-memory pose within 1 mm.

Needs ``blender`` on PATH (Debian's package, 3.4; ``.ci/run`` installs it) and skips with a
message where it is missing. Blender is Z up: its BVH importer converts from the file's
axes with ``axis_forward``/``axis_up`` and its glTF importer from glTF's +Y up; both ways
are undone here, ``(x, y, z)_blender = (x, -z, y)_ours``.
"""

import json
import shutil
import subprocess

import numpy as np
import pytest
from exports import capture_pose, walk_run_crowd

import crowdsync as cs

READ_BACK = 1e-3   # metres: the bound for exported poses read back
FPS = 30.0

BLENDER_SCRIPT = r'''
import builtins, json, sys
import bpy
import numpy
# Debian's Blender 3.4 runs Python 3.11 and NumPy 1.24: its BVH importer opens files with
# mode "rU" (gone in 3.11) and its glTF importer uses numpy.bool (gone in 1.24).
_open = builtins.open
builtins.open = lambda f, mode="r", *a, **k: _open(f, mode.replace("U", ""), *a, **k)
numpy.bool = bool
kind, path, out, fps, frames, forward, up, scale = sys.argv[sys.argv.index("--") + 1:]
fps, frames = int(fps), int(frames)
sc = bpy.context.scene
if kind == "bvh":
    bpy.ops.import_anim.bvh(filepath=path, axis_forward=forward, axis_up=up, global_scale=float(scale),
                            update_scene_fps=True, frame_start=1, rotate_mode="NATIVE")
    first = 1                     # BVH frame k is Blender frame k + 1
else:
    sc.render.fps = fps
    bpy.ops.import_scene.gltf(filepath=path)
    first = 0                     # glTF time t is Blender frame t * fps
arms = [o for o in bpy.data.objects if o.type == "ARMATURE"]
res = {"fps": sc.render.fps / sc.render.fps_base, "armatures": {}}
for o in arms:
    res["armatures"][o.name] = {pb.name: [] for pb in o.pose.bones}
for k in range(frames):
    sc.frame_set(first + k)
    for o in arms:
        for pb in o.pose.bones:
            res["armatures"][o.name][pb.name].append(list(o.matrix_world @ pb.head))
json.dump(res, open(out, "w"))
'''


def blender(tmp_path, kind, path, frames, forward="-Z", up="Y", scale=1.0, fps=FPS):
    """``{armature: {bone: float64[F, 3]}}`` from Blender (a ``blender`` subprocess)."""
    script = tmp_path / "dump_bones.py"
    script.write_text(BLENDER_SCRIPT)
    out = tmp_path / f"{kind}.json"
    run = subprocess.run(["blender", "--background", "--factory-startup", "--python", str(script), "--",
                          kind, str(path), str(out), str(round(fps)), str(frames), forward, up, str(scale)],
                         capture_output=True, text=True, timeout=300)
    assert out.exists(), run.stdout[-3000:] + run.stderr[-3000:]
    res = json.loads(out.read_text())
    assert res["fps"] == pytest.approx(fps)
    return {a: {b: np.asarray(v, np.float64) for b, v in bones.items()} for a, bones in res["armatures"].items()}


def from_blender_z_up(p):
    """Blender's ``(x, y, z)`` (Z up, the default conversions) to ours (Y up): ``(x, z, -y)``."""
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)


pytestmark = [pytest.mark.heavy,  # CI's heavy lane, once .ci/run has installed Blender
              pytest.mark.skipif(shutil.which("blender") is None,
                                 reason="blender is not on PATH (Debian: apt-get install blender)")]


@pytest.fixture(scope="module")
def crowd_pose():
    return walk_run_crowd([0.86, 0.72], [[0, 0], [4, -1]], [0.0, 2.2])


def joint_bones(rig):
    """The rig joints Blender makes bones of (a BVH End Site, named ``<parent>_end``, is a bone's tail)."""
    return [n for j, n in enumerate(rig.joint_names)
            if not (rig.parents[j] >= 0 and n == f"{rig.joint_names[rig.parents[j]]}_end")]


@pytest.mark.parametrize("forward, up", [("Y", "Z"), ("-Z", "Y")])
def test_bvh_in_blender_matches_the_poses(tmp_path, crowd_pose, forward, up):
    rig, pose, scale = crowd_pose
    path = cs.export.write_bvh(tmp_path / "c1.bvh", rig, pose, FPS, character=1, scale=float(scale[1]), unit=0.01)
    want = np.asarray(pose.positions[:, 1], np.float64)
    (bones,) = blender(tmp_path, "bvh", path, want.shape[0], forward, up, scale=0.01).values()
    names = joint_bones(rig)
    assert sorted(bones) == sorted(names)
    got = np.stack([bones[n] for n in names], axis=1)
    if (forward, up) == ("-Z", "Y"):      # Blender's default: the file's Y up becomes Blender's Z up
        got = from_blender_z_up(got)
    # ("Y", "Z") is the identity conversion: Blender's coordinates are the file's.
    idx = [rig.joint_names.index(n) for n in names]
    assert np.abs(got - want[:, idx]).max() <= READ_BACK


def test_gltf_in_blender_matches_the_poses(tmp_path, crowd_pose):
    pytest.importorskip("pygltflib", reason='pygltflib missing: pip install -e ".[dev]"')
    rig, pose, scale = crowd_pose
    path = cs.export.write_gltf(tmp_path / "crowd.glb", rig, pose, FPS, scale=scale)
    want = np.asarray(pose.positions, np.float64)
    arms = blender(tmp_path, "gltf", path, want.shape[0])
    assert sorted(arms) == ["character_0", "character_1"]
    for c in (0, 1):
        bones = arms[f"character_{c}"]
        assert sorted(bones) == sorted(rig.joint_names)
        got = from_blender_z_up(np.stack([bones[n] for n in rig.joint_names], axis=1))
        assert np.abs(got - want[:, c]).max() <= READ_BACK


@pytest.mark.mocap
def test_capture_skeleton_bvh_in_blender(tmp_path, mocap_dir):
    """A CMU capture's skeleton (End Sites written back as End Sites: bone tails, no bones)."""
    n = 60
    walk, rig, pose = capture_pose(mocap_dir, n)
    path = cs.export.write_bvh(tmp_path / "walk.bvh", rig, pose, walk.fps)
    (bones,) = blender(tmp_path, "bvh", path, n, "-Z", "Y", scale=0.01, fps=walk.fps).values()
    names = joint_bones(rig)
    assert len(names) < rig.num_joints and sorted(bones) == sorted(names)
    got = from_blender_z_up(np.stack([bones[nm] for nm in names], axis=1))
    want = np.asarray(pose.positions, np.float64)[:, [rig.joint_names.index(nm) for nm in names]]
    assert np.abs(got - want).max() <= READ_BACK
