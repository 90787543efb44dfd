"""Posed characters of a crowd out to files: BVH each, one glTF and one USD, planted feet held.

Shared by ``crowdsync export`` (the demo's crowd), ``crowdsync animate-tracks`` (a
simulator's tracks) and :func:`crowdsync.export.export_characters`: the frames of the chosen
characters are posed by the rotation pose stage (bones at their rest lengths), their
planted feet held by the support constraints, local rotations refitted to the
constrained joints (which keeps every bone's length), and written in metres, y up.

The characters go through in chunks of :data:`CHUNK` (posing, the constraint stage over the
whole chunk at once, the refit), and each chunk is handed to every format's writer: one
call ``add(first, pose)`` per chunk, ``pose`` a :class:`crowdsync.pose.RigPose` of NumPy
arrays ``[F, C, ...]`` (all ``F`` frames of characters ``first .. first + C``; the
writers know the names, leg lengths, frame spans and origin from the start), then
``close()``, which gives the files written per character.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

FORMATS = ("bvh", "gltf", "usd", "glb")
_FIELDS = ("clip", "motion_time", "weight", "neutral", "neutral_time", "rate", "support")
CHUNK = 64
"""Characters posed, constrained and handed to the writers at a time (the memory bound)."""
STAGES = ("pose", "lock", "write")
"""The stages :func:`export_characters` reports progress for, in order, per chunk."""


def _constrain(rig, pose, support, neutral, dt, scale, params):
    """The support constraints on a chunk of posed characters at once (offline: the crowd
    stage scanned over frames), local rotations refitted to the constrained joints."""
    from .._geometry import quat as Q
    from .._geometry.rig import local_rotations_from_positions
    from ..pose import constrain_crowd, make_leg_joints

    legs = make_leg_joints(rig.feet, rig.parents)
    pos, _ = constrain_crowd(pose.positions, legs, dt=dt, scale=scale, support=support, contacts="flight",
                             union=neutral > 0, params=params)
    pos = np.asarray(pos)
    f, c, j = pos.shape[:3]
    # The stage moves the body rigidly (the root's offset, the lowered hips) and the legs:
    # only the legs' joints (hips, knees, feet) are refitted; the local rotations do not
    # depend on the bone lengths' common scale: one refit of all the chunk's frames on the
    # rig's offsets, signs made continuous per character.
    leg = sorted({*legs.hip, *legs.knee, *(i for side in legs.foot for i in side)})
    rot = local_rotations_from_positions(pos.reshape(f * c, j, 3).astype(np.float64), rig.parents,
                                         np.asarray(rig.offsets, np.float64),
                                         rotations=np.asarray(pose.rotations).reshape(f * c, j, 4), joints=leg)
    rot = Q.quat_continuous(rot.reshape(f, c, j, 4), axis=0).astype(np.float32)
    return pose._replace(positions=pos, rotations=rot)


class _EachWriter:
    """A file per character, each written as soon as its chunk is posed, holding the
    character's own frames (its span): ``<name>.bvh`` (``kind="bvh"``) or ``<name>.glb``
    (``kind="glb"``, one skeleton in a file of its own: what a crowd too large for one
    glTF file imports as, agent by agent)."""

    def __init__(self, out, rig, fps, names, scale, ranges, origin, kind):
        self.out, self.rig, self.fps, self.names, self.scale, self.ranges = out, rig, fps, names, scale, ranges
        self.origin, self.kind = origin, kind
        self.shift = np.array([origin[0], 0.0, origin[1]])   # a BVH root's far origin, on the ground
        self.files = {}

    def add(self, first: int, pose) -> None:
        from ._bvh import write_bvh
        from ._gltf import write_gltf

        for c in range(np.asarray(pose.rotations).shape[1]):   # one file per character
            i = first + c
            lo, hi = self.ranges[i]
            piece = type(pose)(*(None if x is None else np.asarray(x)[lo:hi, c] for x in pose))
            path = self.out / f"{self.names[i]}.{self.kind}"
            if self.kind == "glb":
                write_gltf(path, self.rig, piece, self.fps, scale=float(self.scale[i]), names=[self.names[i]],
                           origin=self.origin)
            else:
                if self.shift.any():   # float64 from here on: the text keeps the far origin's millimetres
                    piece = piece._replace(positions=np.asarray(piece.positions, np.float64) + self.shift)
                write_bvh(path, self.rig, piece, self.fps, scale=float(self.scale[i]))
            self.files[i] = [pathlib.Path(path)]

    def close(self) -> dict:
        return self.files


class _GltfWriter:
    """One ``crowd.glb`` for all characters: keeps what it needs of each chunk (local
    rotations, root positions), writes at the end."""

    def __init__(self, out, rig, fps, names, scale, ranges, origin, frames):
        self.out, self.rig, self.fps, self.names, self.scale, self.origin = out, rig, fps, names, scale, origin
        self.ranges = ranges
        k, j = len(names), rig.num_joints
        self.rot = np.zeros((frames, k, j, 4), np.float32)
        self.root = np.zeros((frames, k, 3), np.float64)

    def add(self, first: int, pose) -> None:
        rot = np.asarray(pose.rotations)
        c = rot.shape[1]
        self.rot[:, first:first + c] = rot
        self.root[:, first:first + c] = np.asarray(pose.positions)[:, :, self.rig.root]

    def close(self) -> dict:
        from ._gltf import write_gltf

        f, k, j = self.rot.shape[:3]
        # write_gltf reads the root joint's positions only: a broadcast view, no copy.
        pos = np.broadcast_to(self.root[:, :, None, :], (f, k, j, 3))
        pose = type("Pose", (), {"rotations": self.rot, "positions": pos})()
        path = pathlib.Path(write_gltf(self.out / "crowd.glb", self.rig, pose, self.fps, scale=self.scale,
                                       names=self.names, spans=self.ranges, origin=self.origin))
        self.rot = self.root = None
        return {i: [path] for i in range(k)}


class _UsdWriter:
    """One ``crowd.usd`` for all characters: each chunk's characters go into the in-memory
    stage as they come (the stage keeps their samples, nothing else is kept), saved at the end."""

    def __init__(self, out, rig, fps, names, scale, ranges, origin, frames):
        from ._gltf import leg_lengths
        from ._usd import CrowdStage, prim_names

        self.path, self.rig, self.names, self.ranges, self.frames = out / "crowd.usd", rig, names, ranges, frames
        self.prims = prim_names(names)      # refused before anything is posed
        self.scale = leg_lengths(rig, scale, len(names))
        self.stage = CrowdStage(rig, fps, frames, origin)

    def add(self, first: int, pose) -> None:
        from ._gltf import visibility_keys

        rot, pos = np.asarray(pose.rotations), np.asarray(pose.positions)
        for c in range(rot.shape[1]):
            i = first + c
            self.stage.add(self.prims[i], self.names[i], float(self.scale[i]), rot[:, c], pos[:, c, self.rig.root],
                           visibility_keys(self.ranges, i, self.frames))

    def close(self) -> dict:
        path = pathlib.Path(self.stage.save(self.path))
        self.stage = None
        return {i: [path] for i in range(len(self.names))}


def _frame_field(frames, name, f, k):
    x = getattr(frames, name, None)
    if x is None:
        if name == "rate":
            return np.ones((f, k), np.float32)
        raise ValueError(f"frames: no {name!r} field (expected the crowd's Frame fields stacked [F, K, ...])")
    return np.asarray(x)


def export_characters(library, frames, dt: float, out, *, names=None, scale=None, root_xz=None,
                      heading=None, spans=None, formats=("bvh", "gltf"), constraints: bool = True,
                      slots: int | None = None, params=None,
                      root_tolerance: float | None = None, say=None, origin=None,
                      start_time: float = 0.0, agents=None, index: bool = False, chunk: int | None = None,
                      progress=None) -> list[pathlib.Path]:
    """Poses a few characters' recorded frames and writes them as BVH, glTF and/or USD.

    Args:
      library: the :class:`crowdsync.ClipLibrary` the crowd played (or a
        :class:`crowdsync.pose.RigLibrary` made from it).
      frames: the chosen characters' :class:`crowdsync.Frame` fields stacked over ``F``
        frames, ``[F, K, ...]`` (``clip``, ``motion_time``, ``weight``, ``neutral``,
        ``neutral_time``, ``support``; ``rate`` optional), e.g. a :class:`crowdsync.Frame`
        of NumPy arrays indexed ``[:, chosen]``.
      dt: seconds per frame.
      out: the folder (created if needed).
      names: one file/node name per character (default ``character_<k>``).
      scale: ``float[K]`` or a float: the characters' leg lengths in metres (default the
        clips' own).
      root_xz, heading: ``float[F, K, 2]`` and ``float[F, K]``: place the roots on these
        ground positions (crowdsync's frame: y up, ground (x, z)) and headings (radians,
        0 faces +Z), e.g. a simulator's tracks; default: integrate the blend's root motion
        from the origin facing +Z.
      spans: ``(first, stop)`` frame range per character: its BVH file holds those frames,
        and in the glTF file (which holds all ``F`` frames) the character is hidden (scale
        0, ``STEP`` keys) before ``first`` and from ``stop`` on; default all frames.
      formats: a subset of :data:`FORMATS` ``("bvh", "gltf", "usd", "glb")`` (default bvh
        and gltf): ``bvh`` a ``<name>.bvh`` per character, ``gltf`` one ``crowd.glb`` with a
        skeleton per character, ``usd`` one ``crowd.usd`` (UsdSkel with one shared skeleton,
        see :func:`crowdsync.export.write_usd`; needs usd-core), ``glb`` a ``<name>.glb``
        per character holding its span's frames, like its BVH (a crowd too large to import
        as one glTF file; glTF needs pygltflib).
      constraints: hold the planted feet (the support constraints driven by the frames'
        synchronized support); False writes the raw synchronized blend.
      slots: ``A`` (default the frames' slot axis).
      params: :class:`crowdsync.pose.ConstraintParams` of the support constraints (default
        its defaults).
      root_tolerance: metres: keep each root within this distance of its intended
        trajectory (``root_xz`` when given), the legs' IK absorbing the rest (sets
        ``params.root_tolerance``); None: ``params``' own (5 cm by default).
      say: called with progress messages, or None.
      origin: ``float[2]`` a ground point ``(x, z)`` added to every root position in the
        files (in float64: the BVH text, the glTF characters' node translations), e.g.
        :attr:`crowdsync.tracks.Tracks.origin`; default none.
      start_time: the time of frame 0 in seconds, for the index.
      agents: one id per character for the index (default its name).
      index: also write the index ``agents.csv``.
      chunk: characters posed, constrained and handed to the writers at a time (default
        64): memory grows with it, not with ``K`` (the BVH files are written chunk by
        chunk; the glTF file keeps each character's local rotations and root path until
        it is written at the end, the USD stage each chunk's samples as they come until it
        is saved at the end).
      progress: called as ``progress(stage, done, total)`` after each chunk's stage
        (``stage`` one of :data:`STAGES`: ``"pose"``, ``"lock"``, ``"write"``; ``done``
        of ``total`` characters), or None.

    Returns:
      The files written, in the order of ``formats`` (``<name>.bvh`` or ``<name>.glb`` per
      character, ``crowd.glb``, ``crowd.usd``), then (``index``)
      ``agents.csv`` (per character: agent, name, files, first and last frame, first and
      last time in seconds; a BVH or per-character glb file's frame 0 is the first frame, crowd.glb's and
      crowd.usd's frame 0 is frame 0, at ``start_time``).
    """
    from ..pose import RigLibrary, init_pose_state, make_rig_library, pose_frames

    say = say or (lambda message: None)
    formats = tuple(formats)
    for fmt in formats:
        if fmt not in FORMATS:
            raise ValueError(f"formats: expected bvh, gltf, usd or glb, got {fmt!r}")
    if not formats:
        raise ValueError("formats: expected at least one of bvh, gltf, usd, glb, got none")
    clip = np.asarray(getattr(frames, "clip", None)) if hasattr(frames, "clip") else None
    if clip is None or clip.ndim != 3:
        raise ValueError("frames.clip: expected int[F, K, A] (frames stacked over the chosen characters), "
                         f"got {None if clip is None else clip.shape}")
    f, k, a = clip.shape
    fr = type("Frames", (), {name: _frame_field(frames, name, f, k) for name in _FIELDS})()
    names = [f"character_{i}" for i in range(k)] if names is None else [str(n) for n in names]
    if len(names) != k:
        raise ValueError(f"names: expected {k} names (one per character), got {len(names)}")
    rig = library if isinstance(library, RigLibrary) else make_rig_library(library)
    sc = np.broadcast_to(np.asarray(rig.leg_length if scale is None else scale, np.float32), (k,)).copy()
    if (root_xz is None) != (heading is None):
        raise ValueError("root_xz, heading: give both (the roots' ground positions and headings) or neither")
    kw = {}
    if root_xz is not None:
        rx = np.asarray(root_xz, np.float32)
        hd = np.asarray(heading, np.float32)
        if rx.shape != (f, k, 2):
            raise ValueError(f"root_xz: expected shape {(f, k, 2)} (frames, characters, x/z), got {rx.shape}")
        if hd.shape != (f, k):
            raise ValueError(f"heading: expected shape {(f, k)} (frames, characters), got {hd.shape}")
        kw = dict(root_xz=rx, heading=hd)
    if constraints and root_tolerance is not None and not (np.isfinite(root_tolerance) and root_tolerance >= 0):
        raise ValueError(f"root_tolerance: expected metres >= 0, got {root_tolerance!r}")
    if chunk is not None and (int(chunk) != chunk or chunk < 1):
        raise ValueError(f"chunk: expected a number of characters >= 1, got {chunk!r}")
    from ._gltf import ground_origin

    o = ground_origin(origin)
    ranges = []
    for i in range(k):
        lo, hi = (0, f) if spans is None else (int(spans[i][0]), int(spans[i][1]))
        if not 0 <= lo < hi <= f:
            raise ValueError(f"spans[{i}]: expected 0 <= first < stop <= {f}, got {(lo, hi)}")
        ranges.append((lo, hi))
    from ..pose import ConstraintParams

    prm = ConstraintParams() if params is None else params
    if root_tolerance is not None:
        prm = dataclasses.replace(prm, root_tolerance=float(root_tolerance))
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fps = 1.0 / dt
    writers = {}
    if "bvh" in formats:
        writers["bvh"] = _EachWriter(out, rig, fps, names, sc, ranges, o, "bvh")
    if "gltf" in formats:
        writers["gltf"] = _GltfWriter(out, rig, fps, names, sc, ranges if spans is not None else None, o, f)
    if "glb" in formats:
        writers["glb"] = _EachWriter(out, rig, fps, names, sc, ranges, o, "glb")
    if "usd" in formats:
        writers["usd"] = _UsdWriter(out, rig, fps, names, sc, ranges if spans is not None else None, o, f)
    size = min(k, CHUNK if chunk is None else int(chunk))
    step = progress or (lambda stage, done, total: None)
    say(f"posing {k} characters over {f} frames, {size} at a time"
        + (" (support constraints)" if constraints else ""))
    for first in range(0, k, size):
        # Every chunk has the same shape (the last one padded with its last character), so
        # posing and the constraint stage compile once.
        cols = np.minimum(np.arange(first, first + size), k - 1)
        got = min(size, k - first)
        part = type("Frames", (), {name: getattr(fr, name)[:, cols] for name in _FIELDS})()
        pkw = {key: v[:, cols] for key, v in kw.items()}
        _, pose = pose_frames(rig, init_pose_state(slots or a, size), part, dt, scale=sc[cols], **pkw)
        pose = type(pose)(*(np.asarray(x) for x in pose))
        step("pose", first + got, k)
        if constraints:
            pose = _constrain(rig, pose, part.support, part.neutral, dt, sc[cols], prm)
        step("lock", first + got, k)
        pose = type(pose)(*(x[:, :got] for x in pose))
        for w in writers.values():
            w.add(first, pose)
        del pose
        step("write", first + got, k)
    files = [[] for _ in range(k)]
    written = []
    for name in formats:
        got = writers[name].close()
        paths = []
        for i in range(k):
            for pth in got.get(i, []):
                files[i].append(pth.name)
                if pth not in paths:
                    paths.append(pth)
        written += paths
    if index:
        written.append(_write_index(out / "agents.csv", names, agents, files, ranges, dt, float(start_time)))
    return written


def _write_index(path, names, agents, files, ranges, dt, start_time) -> pathlib.Path:
    """``agents.csv``: where each character is and when (frame k is at ``start_time + k dt``)."""
    import csv

    agents = names if agents is None else [str(a) for a in agents]
    if len(agents) != len(names):
        raise ValueError(f"agents: expected {len(names)} ids (one per character), got {len(agents)}")
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["agent", "name", "files", "first_frame", "last_frame", "first_time", "last_time"])
        for a, name, fl, (lo, hi) in zip(agents, names, files, ranges):
            w.writerow([a, name, " ".join(fl), lo, hi - 1, f"{start_time + lo * dt:.6f}",
                        f"{start_time + (hi - 1) * dt:.6f}"])
    return pathlib.Path(path)
