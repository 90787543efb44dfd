"""Posed characters of a crowd out to files: BVH each, one glTF and one USD, planted feet held.

Shared by ``crowdsync export`` (the demo's crowd), ``crowdsync animate-tracks`` (a
simulator's tracks) and :func:`crowdsync.export.export_characters`: the frames of the chosen
characters are posed by the rotation pose stage (bones at their rest lengths), their
planted feet held by the support constraints, local rotations refitted to the
constrained joints (which keeps every bone's length), and written in metres, y up.
"""

from __future__ import annotations

import pathlib

import numpy as np

FORMATS = ("bvh", "gltf", "usd")
_FIELDS = ("clip", "motion_time", "weight", "neutral", "neutral_time", "rate", "support")


def _constrain(rig, pose, support, neutral, dt, scale, params, root_tolerance, say):
    """The support constraints on a few posed characters (offline), rotations refitted."""
    import dataclasses

    from .._geometry.rig import local_rotations_from_positions
    from ..pose import ConstraintParams, constrain_clip, make_leg_joints

    legs = make_leg_joints(rig.feet, rig.parents)
    pos = np.array(pose.positions, np.float32)
    rot = np.array(pose.rotations, np.float32)
    say(f"holding the planted feet of {pos.shape[1]} characters (support constraints)")
    params = ConstraintParams() if params is None else params
    for k in range(pos.shape[1]):   # the few exported characters, one clip each (offline)
        prm = params if root_tolerance is None else dataclasses.replace(
            params, max_drift=float(root_tolerance) / float(scale[k]))
        p, _ = constrain_clip(pos[:, k], legs, dt=dt, scale=float(scale[k]), support=support[:, k],
                              contacts="flight", union=neutral[:, k] > 0, params=prm)
        pos[:, k] = np.asarray(p)
        rot[:, k] = local_rotations_from_positions(pos[:, k].astype(np.float64), rig.parents,
                                                   np.asarray(rig.offsets, np.float64) * float(scale[k]))
    return pose._replace(positions=pos, rotations=rot)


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
                      start_time: float = 0.0, agents=None, index: bool = False) -> list[pathlib.Path]:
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
      formats: a subset of :data:`FORMATS` ``("bvh", "gltf", "usd")`` (default bvh and
        gltf; glTF needs pygltflib, USD usd-core: ``crowd.usd``, UsdSkel with one shared
        skeleton, see :func:`crowdsync.export.write_usd`).
      constraints: hold the planted feet (the support constraints driven by the frames'
        synchronized support); False writes the raw synchronized blend.
      slots: ``A`` (default the frames' slot axis).
      params: :class:`crowdsync.pose.ConstraintParams` of the support constraints (default
        its defaults).
      root_tolerance: metres: keep each root within this distance of its intended
        trajectory (``root_xz`` when given), the legs' IK absorbing the rest (sets
        ``params.max_drift`` per character from its leg length); None: ``params``' own.
      say: called with progress messages, or None.
      origin: ``float[2]`` a ground point ``(x, z)`` added to every root position in the
        files (in float64: the BVH text, the glTF characters' node translations), e.g.
        :attr:`crowdsync.tracks.Tracks.origin`; default none.
      start_time: the time of frame 0 in seconds, for the index.
      agents: one id per character for the index (default its name).
      index: also write the index ``agents.csv``.

    Returns:
      The files written: ``<name>.bvh`` per character, then ``crowd.glb``, ``crowd.usd``, then (``index``)
      ``agents.csv`` (per character: agent, name, files, first and last frame, first and
      last time in seconds; a BVH file's frame 0 is the first frame, crowd.glb's and
      crowd.usd's frame 0 is frame 0, at ``start_time``).
    """
    from ..pose import RigLibrary, init_pose_state, make_rig_library, pose_frames
    from ._bvh import write_bvh

    say = say or (lambda message: None)
    formats = tuple(formats)
    for fmt in formats:
        if fmt not in FORMATS:
            raise ValueError(f"formats: expected bvh, gltf or usd, got {fmt!r}")
    if not formats:
        raise ValueError("formats: expected at least one of bvh, gltf, usd, got none")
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
    say(f"posing {k} characters over {f} frames")
    _, pose = pose_frames(rig, init_pose_state(slots or a, k), fr, dt, scale=sc, **kw)
    if constraints:
        if root_tolerance is not None and not (np.isfinite(root_tolerance) and root_tolerance >= 0):
            raise ValueError(f"root_tolerance: expected metres >= 0, got {root_tolerance!r}")
        pose = _constrain(rig, pose, fr.support, fr.neutral, dt, sc, params, root_tolerance, say)
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fps = 1.0 / dt
    written = []
    o = np.zeros(2) if origin is None else np.asarray(origin, np.float64)
    if o.shape != (2,) or not np.isfinite(o).all():
        raise ValueError(f"origin: expected (x, z): two finite numbers, got {origin!r}")
    ranges = []
    for i in range(k):
        lo, hi = (0, f) if spans is None else (int(spans[i][0]), int(spans[i][1]))
        if not 0 <= lo < hi <= f:
            raise ValueError(f"spans[{i}]: expected 0 <= first < stop <= {f}, got {(lo, hi)}")
        ranges.append((lo, hi))
    files = [[] for _ in range(k)]
    if "bvh" in formats:
        shift = np.array([o[0], 0.0, o[1]])
        for i, name in enumerate(names):
            lo, hi = ranges[i]
            piece = type(pose)(*(None if x is None else np.asarray(x)[lo:hi] for x in pose))
            if o.any():      # float64 from here on: the text keeps the far origin's millimetres
                piece = piece._replace(positions=np.asarray(piece.positions, np.float64) + shift)
            written.append(pathlib.Path(write_bvh(out / f"{name}.bvh", rig, piece, fps, character=i,
                                                  scale=float(sc[i]))))
            files[i].append(written[-1].name)
    if "gltf" in formats:
        from ._gltf import write_gltf
        written.append(pathlib.Path(write_gltf(out / "crowd.glb", rig, pose, fps, scale=sc, names=names,
                                               spans=None if spans is None else ranges, origin=o)))
        for i in range(k):
            files[i].append(written[-1].name)
    if "usd" in formats:
        from ._usd import write_usd
        written.append(pathlib.Path(write_usd(out / "crowd.usd", rig, pose, fps, scale=sc, names=names,
                                              spans=None if spans is None else ranges, origin=o)))
        for i in range(k):
            files[i].append(written[-1].name)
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
