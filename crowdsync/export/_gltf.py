"""glTF 2.0 export of posed characters: a skinned skeleton per character with its animation.

The coordinate frame is glTF's and the project's: metres, +Y up, a character with heading
0 faces +Z (right-handed, so its left is +X). Each chosen character is one scene node
(``character_<i>`` or a given name, identity transform) whose child is the root joint; the joints are
nodes on the rig's skeleton (joint names of the clips), their rest pose a translation by
the rest offset times the character's leg length and no rotation (the root's rest
translation is 0). A skin lists those joint nodes with their inverse bind matrices (the
inverse of each joint's rest world transform: a translation) and skins a simple mesh, a
four-sided pyramid along every bone with its vertices bound to the bone's parent joint,
so that a viewer shows the character. The mesh node (``<name>_mesh``) is a root
node of the scene, as the glTF specification recommends for skinned meshes.

One animation (``crowd``) holds, for every chosen character, a rotation channel per joint
(the pose's local rotations, quaternions ``(x, y, z, w)``, signs made continuous along
frames) and a translation channel on the root joint (the world root position), sampled
at the frame times ``k / fps`` with ``LINEAR`` interpolation. With spans (a living
population), a ``STEP`` scale channel on each character's node hides it (scale 0) before it
enters and after it leaves; an origin goes into the character nodes' translations. At those times the joints'
world positions equal the in-memory poses (the tests bound the difference by 1 mm, read
back with pygltflib and checked with the Khronos glTF validator).

pygltflib (the optional ``export`` extra: ``pip install "crowdsync[export]"``) writes the
file: the binary layout (buffer views, accessors, GLB chunks) by a maintained library
rather than by hand.
"""

from __future__ import annotations

import os

import numpy as np

from .._geometry import quat as Q

_FLOAT, _UBYTE, _USHORT, _UINT = 5126, 5121, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_TYPES = {1: "SCALAR", 3: "VEC3", 4: "VEC4", 16: "MAT4"}
BONE_RADIUS = 0.08
"""Radius of a bone's pyramid in the skinned mesh, as a fraction of the bone's length (at most 3 cm)."""


def _pygltflib():
    try:
        import pygltflib
    except ImportError:
        raise ImportError('write_gltf needs pygltflib: pip install "crowdsync[export]" '
                          "(or pip install pygltflib)") from None
    return pygltflib


class _Blob:
    """One binary buffer with a buffer view and an accessor per array (4-byte aligned)."""

    def __init__(self, g):
        self.g, self.data = g, bytearray()

    def add(self, array, component: int, *, target=None, minmax=False) -> int:
        g = _pygltflib()
        a = np.ascontiguousarray(array)
        count, width = a.shape[0], int(np.prod(a.shape[1:], dtype=int))
        while len(self.data) % 4:
            self.data.append(0)
        offset = len(self.data)
        self.data.extend(a.tobytes())
        self.g.bufferViews.append(g.BufferView(buffer=0, byteOffset=offset, byteLength=a.nbytes, target=target))
        acc = g.Accessor(bufferView=len(self.g.bufferViews) - 1, componentType=component, count=count,
                         type=_TYPES[width])
        if minmax:
            flat = a.reshape(count, width)
            acc.min, acc.max = flat.min(axis=0).tolist(), flat.max(axis=0).tolist()
        self.g.accessors.append(acc)
        return len(self.g.accessors) - 1


def bone_mesh(rest_world: np.ndarray, parents) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A pyramid along every bone (parent joint to child joint), bound to the parent joint.

    Args:
      rest_world: ``float[J, 3]`` joint positions in the bind pose (metres).
      parents: ``int[J]`` parent table.

    Returns:
      ``(positions float32[V, 3], joints uint16[V], triangles uint32[T, 3])``: vertex
      positions in the bind pose, each vertex's joint, and counter-clockwise triangles
      (bones shorter than 0.1 mm get none).
    """
    pos, joint, tri = [], [], []
    for j, p in enumerate(parents):
        if p < 0:
            continue
        a, b = np.asarray(rest_world[p], np.float64), np.asarray(rest_world[j], np.float64)
        length = float(np.linalg.norm(b - a))
        if length < 1e-4:
            continue
        u = (b - a) / length
        ref = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        v1 = np.cross(u, ref)
        v1 /= np.linalg.norm(v1)
        v2 = np.cross(u, v1)
        r = min(BONE_RADIUS * length, 0.03)
        base = len(pos)
        pos += [a + r * v1, a + r * v2, a - r * v1, a - r * v2, b]
        joint += [p] * 5
        tri += [(base + k, base + (k + 1) % 4, base + 4) for k in range(4)]
        tri += [(base, base + 2, base + 1), (base, base + 3, base + 2)]
    return (np.asarray(pos, np.float32).reshape(-1, 3), np.asarray(joint, np.uint16),
            np.asarray(tri, np.uint32).reshape(-1, 3))


def leg_lengths(rig, scale, n: int) -> np.ndarray:
    """``float64[n]``: ``scale`` (a float or one per character; default the rig's) checked > 0."""
    sc = np.broadcast_to(np.asarray(rig.leg_length if scale is None else scale, np.float64), (n,))
    if not (np.isfinite(sc).all() and (sc > 0).all()):
        raise ValueError(f"scale: expected leg lengths > 0, got {np.asarray(scale)!r}")
    return sc


def crowd_arrays(rig, pose, characters, scale):
    """``(rotations float[F, K, J, 4], root positions float64[F, K, 3], ids, scales float64[K])``."""
    rot = np.asarray(pose.rotations)   # float32 as posed: a crowd's rotations are not copied
    if not np.issubdtype(rot.dtype, np.floating):
        rot = rot.astype(np.float64)
    pos = np.asarray(pose.positions, np.float64)
    jn = rig.num_joints
    if rot.ndim == 3:
        rot, pos = rot[:, None], pos[:, None]
    if rot.ndim != 4 or rot.shape[2:] != (jn, 4) or pos.shape[:3] != rot.shape[:3]:
        raise ValueError(f"pose: expected rotations [F, N, {jn}, 4] (or [F, {jn}, 4]) and positions to match, "
                         f"got {rot.shape} and {pos.shape}")
    n = rot.shape[1]
    ids = list(range(n)) if characters is None else [int(c) for c in np.atleast_1d(characters)]
    if not ids:
        raise ValueError("characters: expected at least one index, got none")
    for c in ids:
        if not 0 <= c < n:
            raise ValueError(f"characters: expected indices in [0, {n}), got {c}")
    if len(set(ids)) != len(ids):
        raise ValueError(f"characters: expected distinct indices, got {ids}")
    sc = leg_lengths(rig, scale, n)
    return (rot if ids == list(range(n)) else rot[:, ids]), pos[:, ids, rig.root], ids, sc[ids]


def character_names(names, ids) -> list[str]:
    """One name per written character (default ``character_<i>``, ``i`` its index)."""
    names = [f"character_{c}" for c in ids] if names is None else [str(x) for x in names]
    if len(names) != len(ids):
        raise ValueError(f"names: expected {len(ids)} names (one per character written), got {len(names)}")
    return names


def ground_origin(origin) -> np.ndarray:
    """``float64[2]``: the ``(x, z)`` origin checked (default 0)."""
    o = np.zeros(2) if origin is None else np.asarray(origin, np.float64)
    if o.shape != (2,) or not np.isfinite(o).all():
        raise ValueError(f"origin: expected (x, z): two finite numbers, got {origin!r}")
    return o


def visibility_keys(spans, k, f):
    """The per-character ``(key frames, scales)`` of a ``STEP`` scale channel, or None (always shown)."""
    if spans is None:
        return None
    lo, hi = (int(v) for v in spans[k])
    if not 0 <= lo < hi <= f:
        raise ValueError(f"spans[{k}]: expected 0 <= first < stop <= {f}, got {(lo, hi)}")
    if lo == 0 and hi == f:
        return None
    keys = [0] + ([lo] if lo > 0 else []) + ([hi] if hi < f else [])
    vals = [1.0 if lo == 0 else 0.0] + ([1.0] if lo > 0 else []) + ([0.0] if hi < f else [])
    return np.asarray(keys), np.asarray(vals)


def gltf_document(rig, pose, fps: float, *, characters=None, scale=None, names=None, spans=None,
                  origin=None):
    """The :class:`pygltflib.GLTF2` of :func:`write_gltf` (binary data in one buffer).

    Args:
      spans: ``(first, stop)`` frames per written character: outside them the character's
        node is scaled to 0 (hidden), with ``STEP`` keys at the edges; default always shown.
      origin: ``(x, z)`` metres: every character node's translation (float64 in the JSON),
        the roots' animated positions relative to it; default 0.
      (the rest: :func:`write_gltf`).

    Returns:
      ``(gltf, blob)``: the document and its buffer's bytes.
    """
    g = _pygltflib()
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected > 0, got {fps!r}")
    rot, root_pos, ids, sc = crowd_arrays(rig, pose, characters, scale)
    names = character_names(names, ids)
    f = rot.shape[0]
    parents = list(rig.parents)
    jn = len(parents)
    offsets = np.asarray(rig.offsets, np.float64)
    doc = g.GLTF2(asset=g.Asset(version="2.0", generator="crowdsync"), scene=0)
    blob = _Blob(doc)
    times = blob.add((np.arange(f) / float(fps)).astype(np.float32)[:, None], _FLOAT, minmax=True)
    anim = g.Animation(name="crowd")
    scene_nodes = []
    o = ground_origin(origin)
    if spans is not None and len(spans) != len(ids):
        raise ValueError(f"spans: expected {len(ids)} (first, stop) pairs (one per character), got {len(spans)}")
    for k, (name, s) in enumerate(zip(names, sc)):
        first = len(doc.nodes)
        rest = offsets * s
        rest[rig.root] = 0.0
        world = np.zeros((jn, 3))
        for j, p in enumerate(parents):                       # parents come before children
            world[j] = rest[j] + (world[p] if p >= 0 else 0.0)
        joint_nodes = [first + 1 + j for j in range(jn)]
        node = g.Node(name=name, children=[joint_nodes[rig.root]])
        if o.any():
            node.translation = [float(o[0]), 0.0, float(o[1])]
        doc.nodes.append(node)
        shown = visibility_keys(spans, k, f)
        if shown is not None:
            key_t = blob.add((shown[0] / float(fps)).astype(np.float32)[:, None], _FLOAT, minmax=True)
            key_s = blob.add(np.repeat(shown[1][:, None], 3, axis=1).astype(np.float32), _FLOAT)
            anim.samplers.append(g.AnimationSampler(input=key_t, output=key_s, interpolation="STEP"))
            anim.channels.append(g.AnimationChannel(sampler=len(anim.samplers) - 1,
                                                    target=g.AnimationChannelTarget(node=first, path="scale")))
        for j in range(jn):
            kids = [joint_nodes[i] for i, p in enumerate(parents) if p == j]
            node = g.Node(name=rig.joint_names[j], translation=rest[j].tolist(), rotation=[0.0, 0.0, 0.0, 1.0])
            if kids:
                node.children = kids
            doc.nodes.append(node)
        ibm = np.tile(np.eye(4), (jn, 1, 1))
        ibm[:, :3, 3] = -world
        ibm_acc = blob.add(np.transpose(ibm, (0, 2, 1)).astype(np.float32).reshape(jn, 16), _FLOAT)
        doc.skins.append(g.Skin(name=name, joints=joint_nodes, inverseBindMatrices=ibm_acc,
                                skeleton=first))
        vpos, vjoint, tri = bone_mesh(world, parents)
        joints4 = np.zeros((len(vjoint), 4), np.uint8 if jn < 256 else np.uint16)
        joints4[:, 0] = vjoint
        weights4 = np.zeros((len(vjoint), 4), np.float32)
        weights4[:, 0] = 1.0
        prim = g.Primitive(
            attributes=g.Attributes(
                POSITION=blob.add(vpos, _FLOAT, target=_ARRAY_BUFFER, minmax=True),
                JOINTS_0=blob.add(joints4, _UBYTE if jn < 256 else _USHORT, target=_ARRAY_BUFFER),
                WEIGHTS_0=blob.add(weights4, _FLOAT, target=_ARRAY_BUFFER)),
            indices=blob.add(tri.reshape(-1, 1), _UINT, target=_ELEMENT_ARRAY_BUFFER))
        doc.meshes.append(g.Mesh(name=name, primitives=[prim]))
        doc.nodes.append(g.Node(name=f"{name}_mesh", mesh=len(doc.meshes) - 1, skin=len(doc.skins) - 1))
        scene_nodes += [first, len(doc.nodes) - 1]
        q = Q.quat_continuous(Q.quat_normalize(rot[:, k]), axis=0).astype(np.float32)   # [F, J, 4]
        for j in range(jn):
            anim.samplers.append(g.AnimationSampler(input=times, output=blob.add(q[:, j], _FLOAT),
                                                    interpolation="LINEAR"))
            anim.channels.append(g.AnimationChannel(sampler=len(anim.samplers) - 1,
                                                    target=g.AnimationChannelTarget(node=joint_nodes[j],
                                                                                    path="rotation")))
        anim.samplers.append(g.AnimationSampler(input=times, output=blob.add(root_pos[:, k].astype(np.float32),
                                                                             _FLOAT), interpolation="LINEAR"))
        anim.channels.append(g.AnimationChannel(sampler=len(anim.samplers) - 1,
                                                target=g.AnimationChannelTarget(node=joint_nodes[rig.root],
                                                                                path="translation")))
    doc.animations.append(anim)
    doc.scenes.append(g.Scene(name="crowd", nodes=scene_nodes))
    while len(blob.data) % 4:
        blob.data.append(0)
    doc.buffers.append(g.Buffer(byteLength=len(blob.data)))
    return doc, bytes(blob.data)


def write_gltf(path, rig, pose, fps: float, *, characters=None, scale=None, names=None, spans=None,
               origin=None) -> str:
    """Writes posed characters as glTF 2.0: a skinned, animated skeleton each (module docstring).

    Args:
      path: ``.glb`` (binary glTF, one file) or ``.gltf`` (JSON with the buffer embedded
        as a base64 data URI).
      rig: the :class:`~crowdsync.pose.RigLibrary` the poses came from.
      pose: a :class:`~crowdsync.pose.RigPose` over ``F`` frames from
        :func:`crowdsync.pose.pose_frames`: ``rotations float32[F, N, J, 4]`` (local, the
        root's in the world, ``(x, y, z, w)``) and ``positions float32[F, N, J, 3]``
        (world, metres, y up), or ``[F, J, ...]`` for one character.
      fps: frames per second (frame ``k`` is at ``k / fps`` seconds).
      characters: indices into ``N`` to write (default all), each its own skeleton.
      scale: ``float[N]`` or a float: each character's leg length in metres as posed
        (default the rig's), which sets the rest offsets.
      names: one name per written character for its node, skin and mesh (default
        ``character_<i>``, ``i`` its index into ``N``).
      spans: ``(first, stop)`` frames per written character, the living population: the
        character's node has scale 0 before ``first`` and from ``stop`` on (``STEP`` keys,
        so it appears and vanishes at once); default always shown.
      origin: ``(x, z)`` metres added to every character (its node's translation).

    Returns:
      ``path`` as a string.

    Raises:
      ValueError: bad shapes, ``fps``, ``characters``, ``scale`` or file suffix.
      ImportError: pygltflib is not installed.
    """
    g = _pygltflib()
    p = os.fspath(path)
    suffix = os.path.splitext(p)[1].lower()
    if suffix not in (".glb", ".gltf"):
        raise ValueError(f"path: expected a .glb or .gltf file, got {p!r}")
    doc, data = gltf_document(rig, pose, fps, characters=characters, scale=scale, names=names, spans=spans,
                              origin=origin)
    doc.set_binary_blob(data)
    if suffix == ".glb":
        doc.save_binary(p)
    else:
        doc.convert_buffers(g.BufferFormat.DATAURI)
        doc.save_json(p)
    return p
