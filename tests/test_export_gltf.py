"""glTF export: the Khronos validator finds no error, and the file read back (pygltflib,
world joints from the nodes' TRS and the animation samplers, float64 matrices) gives the
in-memory poses within 1 mm."""

import json
import os
import pathlib
import shutil
import subprocess

import numpy as np
import pytest

import crowdsync as cs

pytest.importorskip("pygltflib", reason='pygltflib missing: pip install -e ".[dev]"')

from exports import accessor, capture_pose, walk_run_crowd, world_joints  # noqa: E402

READ_BACK = 1e-3   # metres: the issue's bound for exported poses read back
FPS = 30.0


@pytest.fixture(scope="module")
def crowd_pose():
    return walk_run_crowd([0.86, 0.7, 1.0], [[0, 0], [5, 1], [-2, 3]], [0.0, 2.0, -2.5])


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_crowd_reads_back_within_a_millimetre(tmp_path, crowd_pose, suffix):
    rig, pose, scale = crowd_pose
    path = cs.export.write_gltf(tmp_path / f"crowd{suffix}", rig, pose, FPS, characters=[2, 0], scale=scale)
    g, blob, got = world_joints(path)
    assert sorted(got) == ["character_0", "character_2"]
    pos = np.asarray(pose.positions, np.float64)
    for c in (0, 2):
        w = got[f"character_{c}"]
        assert w.shape == pos[:, c].shape
        assert np.abs(w - pos[:, c]).max() <= READ_BACK
    times = accessor(g, blob, g.animations[0].samplers[0].input)[:, 0]
    np.testing.assert_allclose(times, np.arange(pos.shape[0]) / FPS, rtol=0, atol=1e-6)
    # The bind pose: inverse bind matrices undo the joints' rest world transforms.
    skin = g.skins[0]
    ibm = accessor(g, blob, skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    rest = np.asarray(rig.offsets, np.float64) * scale[2]
    rest[rig.root] = 0
    world = np.zeros_like(rest)
    for j, p in enumerate(rig.parents):
        world[j] = rest[j] + (world[p] if p >= 0 else 0)
    np.testing.assert_allclose(ibm[:, :3, 3], -world, atol=1e-6)
    np.testing.assert_array_equal(ibm[:, :3, :3], np.broadcast_to(np.eye(3), ibm[:, :3, :3].shape))


def test_one_character_pose_and_bad_input(tmp_path, crowd_pose):
    rig, pose, scale = crowd_pose
    one = type(pose)(*(np.asarray(x)[:, 1] for x in pose))
    path = cs.export.write_gltf(tmp_path / "one.glb", rig, one, FPS, scale=float(scale[1]))
    _, _, got = world_joints(path)
    assert np.abs(got["character_0"] - np.asarray(one.positions, np.float64)).max() <= READ_BACK
    with pytest.raises(ValueError, match=r"characters: expected indices in \[0, 3\), got 7"):
        cs.export.write_gltf(tmp_path / "x.glb", rig, pose, FPS, characters=[7])
    with pytest.raises(ValueError, match="characters: expected distinct indices"):
        cs.export.write_gltf(tmp_path / "x.glb", rig, pose, FPS, characters=[1, 1])
    with pytest.raises(ValueError, match="fps: expected > 0, got 0"):
        cs.export.write_gltf(tmp_path / "x.glb", rig, pose, 0)
    with pytest.raises(ValueError, match="path: expected a .glb or .gltf file"):
        cs.export.write_gltf(tmp_path / "x.fbx", rig, pose, FPS)
    with pytest.raises(ValueError, match="scale: expected leg lengths > 0"):
        cs.export.write_gltf(tmp_path / "x.glb", rig, pose, FPS, scale=-1.0)


def validator_script():
    """The path of the validator's node package, or a reason to skip."""
    if shutil.which("node") is None:
        return None, "node is not on PATH (install Node.js and npm install gltf-validator)"
    roots = [os.environ.get("GLTF_VALIDATOR_DIR", ""), str(pathlib.Path(__file__).parents[1] / ".ci" / "node")]
    for root in filter(None, roots):
        pkg = pathlib.Path(root) / "node_modules" / "gltf-validator"
        if pkg.is_dir():
            return pkg, None
    return None, ("the Khronos glTF validator is missing: npm install gltf-validator in a folder and set "
                  "GLTF_VALIDATOR_DIR to it (.ci/run installs it in .ci/node)")


VALIDATE_JS = """
const fs = require('fs');
const validator = require(process.argv[2]);
const data = new Uint8Array(fs.readFileSync(process.argv[3]));
validator.validateBytes(data, {maxIssues: 100}).then(r => console.log(JSON.stringify(r)))
  .catch(e => { console.error(String(e)); process.exit(2); });
"""


@pytest.mark.heavy  # the validator: CI's heavy lane, once .ci/run has installed it
@pytest.mark.parametrize("suffix, living", [(".glb", False), (".gltf", False), (".glb", True)])
def test_khronos_validator_finds_no_issue(tmp_path, crowd_pose, suffix, living):
    pkg, why = validator_script()
    if pkg is None:
        pytest.skip(why)
    rig, pose, scale = crowd_pose
    f = np.asarray(pose.rotations).shape[0]
    # living: one character enters late and leaves early (STEP scale keys), far from 0 (an origin).
    kw = dict(spans=[(0, f), (5, f - 3)], origin=(500000.0, -5600000.0)) if living else {}
    path = cs.export.write_gltf(tmp_path / f"crowd{suffix}", rig, pose, FPS, characters=[0, 1], scale=scale, **kw)
    js = tmp_path / "validate.js"
    js.write_text(VALIDATE_JS)
    run = subprocess.run(["node", str(js), str(pkg), str(path)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    issues = report["issues"]
    assert issues["numErrors"] == 0, issues["messages"]
    assert issues["numWarnings"] == 0, issues["messages"]
    assert issues["numInfos"] == 0 and issues["numHints"] == 0, issues["messages"]
    info = report["info"]
    assert info["animationCount"] == 1 and info["hasSkins"] and info["drawCallCount"] == 2


@pytest.mark.heavy
@pytest.mark.mocap
def test_capture_skeleton_reads_back_and_validates(tmp_path, mocap_dir):
    """A CMU capture's skeleton (31 joints, End Sites as joints) through glTF."""
    walk, rig, pose = capture_pose(mocap_dir, 60)
    path = cs.export.write_gltf(tmp_path / "walk.glb", rig, pose, walk.fps)
    _, _, got = world_joints(path)
    assert np.abs(got["character_0"] - np.asarray(pose.positions, np.float64)).max() <= READ_BACK
    pkg, why = validator_script()
    if pkg is None:
        pytest.skip(why)
    js = tmp_path / "validate.js"
    js.write_text(VALIDATE_JS)
    run = subprocess.run(["node", str(js), str(pkg), str(path)], capture_output=True, text=True, timeout=120)
    issues = json.loads(run.stdout)["issues"]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]


def test_living_population_keys_and_origin_read_back(tmp_path, crowd_pose):
    import pygltflib

    rig, pose, scale = crowd_pose
    f = np.asarray(pose.rotations).shape[0]
    path = cs.export.write_gltf(tmp_path / "crowd.glb", rig, pose, FPS, characters=[0, 1, 2], scale=scale,
                                names=["a", "b", "c"], spans=[(0, f), (5, f), (0, f - 3)], origin=(12.5, -3.0))
    g = pygltflib.GLTF2().load(path)
    blob = g.binary_blob()
    nodes = {n.name: i for i, n in enumerate(g.nodes)}
    anim = g.animations[0]
    keys = {ch.target.node: anim.samplers[ch.sampler] for ch in anim.channels if ch.target.path == "scale"}
    assert nodes["a"] not in keys                                   # always there: no key
    for name, times, shown in (("b", [0, 5], [0, 1]), ("c", [0, f - 3], [1, 0])):
        s = keys[nodes[name]]
        assert s.interpolation == "STEP"
        np.testing.assert_allclose(accessor(g, blob, s.input).reshape(-1), np.array(times) / FPS, atol=1e-6)
        np.testing.assert_array_equal(accessor(g, blob, s.output), np.repeat(np.array(shown, float)[:, None], 3, 1))
    for name in "abc":
        assert g.nodes[nodes[name]].translation == [12.5, 0.0, -3.0]
    with pytest.raises(ValueError, match=r"spans\[1\]: expected 0 <= first < stop"):
        cs.export.write_gltf(tmp_path / "x.glb", rig, pose, FPS, characters=[0, 1], spans=[(0, f), (4, 4)])
