"""Shared by the export tests: a posed crowd, and an independent glTF reader (float64)."""

import numpy as np

import crowdsync as cs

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
    import pygltflib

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


def walk_run_crowd(scale, root_xz, heading, fps=FPS):
    """``(rig, pose, scale)``: a synchronized walk → run posed for characters of given sizes
    (``float32[N]`` leg lengths, m), starting places (``[N, 2]``, m) and headings (``[N]``, rad)."""
    lib = cs.builtin_library()
    rig = cs.pose.make_rig_library(lib)
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0, fade_out=0.3), cs.Stop(1.5, 0),
             cs.Start(1.5, 1, "run", fade_in=0.3, fade_out=0.3)]
    tl = cs.synchronize(lib, sched, duration=3.0, fps=fps, max_actions=2)
    scale = np.asarray(scale, np.float32)
    stack = lambda f: np.stack([getattr(tl, f)] * len(scale), axis=1)  # noqa: E731
    fr = type("F", (), {f: stack(f) for f in ("clip", "motion_time", "weight", "neutral", "neutral_time")})()
    state = cs.pose.init_pose_state(2, len(scale), root_xz=root_xz, heading=heading)
    _, pose = cs.pose.pose_frames(rig, state, fr, 1.0 / fps, scale=scale)
    return rig, pose, scale


def capture_pose(mocap_dir, n):
    """``(motion, rig, pose)``: CMU 02_01 (a walk, 31 joints) posed for its first ``n`` frames
    on its own skeleton, starting at (1, -2) m with heading 0.7 rad."""
    walk = cs.motion.read_bvh(mocap_dir / "cmu_mb2" / "02_01.bvh")
    rig = cs.pose.make_rig_library(cs.ClipLibrary([cs.motion.detect_phases(walk, cyclic=False, name="walk")]))
    fr = type("F", (), dict(clip=np.zeros((n, 1), np.int32), motion_time=(np.arange(n) / walk.fps)[:, None],
                            weight=np.ones((n, 1)), neutral=np.zeros(n), neutral_time=np.zeros(n)))()
    _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(1, root_xz=[1.0, -2.0], heading=0.7), fr, 1.0 / walk.fps)
    return walk, rig, pose
