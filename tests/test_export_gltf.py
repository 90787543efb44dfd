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

pygltflib = pytest.importorskip("pygltflib", reason='pygltflib missing: pip install -e ".[dev]"')

READ_BACK = 1e-3   # metres: the issue's bound for exported poses read back
FPS = 30.0
COMPONENTS = {5126: np.float32, 5121: np.uint8, 5123: np.uint16, 5125: np.uint32}
WIDTH = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def accessor(g, blob, i):
    a = g.accessors[i]
    bv = g.bufferViews[a.bufferView]
    dt = COMPONENTS[a.componentType]
    n = a.count * WIDTH[a.type]
    out = np.frombuffer(blob, dt, n, bv.byteOffset + (a.byteOffset or 0))
    return out.reshape(a.count, WIDTH[a.type]).astype(np.float64)


def trs(t, r):
    x, y, z, w = r / np.linalg.norm(r)
    m = np.eye(4)
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, 3] = t
    return m


def world_joints(path):
    """``{character node name: float64[F, J, 3]}`` world joint positions at the keyframe times."""
    g = pygltflib.GLTF2().load(str(path))
    blob = g.binary_blob() if str(path).endswith(".glb") else g.get_data_from_buffer_uri(g.buffers[0].uri)
    anim = g.animations[0]
    times = None
    tracks = {}
    for ch in anim.channels:
        s = anim.samplers[ch.sampler]
        t = accessor(g, blob, s.input)[:, 0]
        times = t if times is None else times
        assert np.array_equal(t, times)
        tracks[(ch.target.node, ch.target.path)] = accessor(g, blob, s.output)
    parent = {c: i for i, n in enumerate(g.nodes) for c in (n.children or [])}
    out = {}
    for skin in g.skins:
        f = len(times)
        world = np.zeros((f, len(skin.joints), 3))
        for k in range(f):
            cache = {}

            def m(i):
                if i not in cache:
                    n = g.nodes[i]
                    t = tracks.get((i, "translation"), [n.translation or [0, 0, 0]] * f)[k]
                    r = tracks.get((i, "rotation"), [n.rotation or [0, 0, 0, 1]] * f)[k]
                    local = trs(np.asarray(t), np.asarray(r))
                    cache[i] = m(parent[i]) @ local if i in parent else local
                return cache[i]

            world[k] = [m(j)[:3, 3] for j in skin.joints]
        out[skin.name] = world
    return g, blob, out


@pytest.fixture(scope="module")
def crowd_pose():
    lib = cs.builtin_library()
    rig = cs.make_rig_library(lib)
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0, fade_out=0.3), cs.Stop(1.5, 0),
             cs.Start(1.5, 1, "run", fade_in=0.3, fade_out=0.3)]
    tl = cs.synchronize(lib, sched, duration=3.0, fps=FPS, max_actions=2)
    stack = lambda f: np.stack([getattr(tl, f)] * 3, axis=1)  # noqa: E731
    fr = type("F", (), {f: stack(f) for f in ("clip", "motion_time", "weight", "neutral", "neutral_time")})()
    scale = np.array([0.86, 0.7, 1.0], np.float32)
    state = cs.init_pose_state(2, 3, root_xz=[[0, 0], [5, 1], [-2, 3]], heading=[0.0, 2.0, -2.5])
    _, pose = cs.pose_frames(rig, state, fr, 1.0 / FPS, scale=scale)
    return rig, pose, scale


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_crowd_reads_back_within_a_millimetre(tmp_path, crowd_pose, suffix):
    rig, pose, scale = crowd_pose
    path = cs.write_gltf(tmp_path / f"crowd{suffix}", rig, pose, FPS, characters=[2, 0], scale=scale)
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
    path = cs.write_gltf(tmp_path / "one.glb", rig, one, FPS, scale=float(scale[1]))
    _, _, got = world_joints(path)
    assert np.abs(got["character_0"] - np.asarray(one.positions, np.float64)).max() <= READ_BACK
    with pytest.raises(ValueError, match=r"characters: expected indices in \[0, 3\), got 7"):
        cs.write_gltf(tmp_path / "x.glb", rig, pose, FPS, characters=[7])
    with pytest.raises(ValueError, match="characters: expected distinct indices"):
        cs.write_gltf(tmp_path / "x.glb", rig, pose, FPS, characters=[1, 1])
    with pytest.raises(ValueError, match="fps: expected > 0, got 0"):
        cs.write_gltf(tmp_path / "x.glb", rig, pose, 0)
    with pytest.raises(ValueError, match="path: expected a .glb or .gltf file"):
        cs.write_gltf(tmp_path / "x.fbx", rig, pose, FPS)
    with pytest.raises(ValueError, match="scale: expected leg lengths > 0"):
        cs.write_gltf(tmp_path / "x.glb", rig, pose, FPS, scale=-1.0)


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


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_khronos_validator_finds_no_issue(tmp_path, crowd_pose, suffix):
    pkg, why = validator_script()
    if pkg is None:
        pytest.skip(why)
    rig, pose, scale = crowd_pose
    path = cs.write_gltf(tmp_path / f"crowd{suffix}", rig, pose, FPS, characters=[0, 1], scale=scale)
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
