"""BVH export of posed characters (the rotation pose stage's output on the clips' skeleton).

The file has the rig's skeleton (joint names and hierarchy of the clips, rest offsets
times the character's leg length, in ``unit`` metres per file unit: centimetres by
default, as Blender and Mixamo write), a root with ``Xposition Yposition Zposition`` and
three rotation channels, every other joint three rotation channels, and an ``End Site``
after every leaf joint (``OFFSET 0 0 0``; a joint named ``<parent>_end``, as the project's
reader names End Sites, is written back as that End Site). Rotations are the local joint
rotations as Euler angles in degrees in ``order`` (the first letter outermost, the BVH
convention; default ``ZXY`` as the CMU files), unwrapped along frames so that no channel
jumps by 360°. Read back with :func:`crowdsync.motion.read_bvh` (``scale=unit``) it gives the
same world joint positions (the tests bound the difference by 1 mm).
"""

from __future__ import annotations

import io
import os

import numpy as np

from .._geometry import quat as Q

TAIT_BRYAN = ("XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX")


def quat_to_euler(q: np.ndarray, order: str = "ZXY") -> np.ndarray:
    """Euler angles ``(a, b, c)`` with ``q = q_a ⊗ q_b ⊗ q_c`` about the axes of ``order`` (NumPy).

    The inverse of :func:`crowdsync._geometry.quat.quat_from_euler` for the six orders with
    three different axes; the middle angle is in ``[-π/2, π/2]``. At gimbal lock (middle
    angle ±π/2) the last angle is set to 0 and the first takes the whole turn.

    Args:
      q: ``float[..., 4]`` unit quaternions.
      order: one of ``XYZ XZY YXZ YZX ZXY ZYX``.

    Returns:
      ``float64[..., 3]`` radians, in the order's order.
    """
    up = str(order).upper()
    if up not in TAIT_BRYAN:
        raise ValueError(f"order: expected one of {', '.join(TAIT_BRYAN)}, got {order!r}")
    i, j, k = ("XYZ".index(c) for c in up)
    s = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    r = Q.quat_to_matrix(np.asarray(q, np.float64))
    cb = np.hypot(r[..., i, i], r[..., i, j])
    b = np.arctan2(s * r[..., i, k], cb)
    a = np.arctan2(-s * r[..., j, k], r[..., k, k])
    c = np.arctan2(-s * r[..., i, j], r[..., i, i])
    lock = cb < 1e-9
    # At the lock only a ± c is defined: take c = 0, a from the rotation of the j axis.
    a_lock = np.arctan2(s * r[..., k, j], r[..., j, j])
    return np.stack([np.where(lock, a_lock, a), b, np.where(lock, 0.0, c)], axis=-1)


def bvh_text(joint_names, parents, offsets, rotations, root_positions, fps: float, *,
             order: str = "ZXY", unit: float = 0.01) -> str:
    """A BVH file of one character (see the module docstring).

    Args:
      joint_names: ``J`` names.
      parents: ``int[J]`` parent table, parents before children, one root.
      offsets: ``float[J, 3]`` rest offsets in metres.
      rotations: ``float[F, J, 4]`` local rotations ``(x, y, z, w)`` (the root's in the world).
      root_positions: ``float[F, 3]`` world root positions in metres.
      fps: frames per second (> 0).
      order: rotation channel order (the first outermost).
      unit: metres per file unit (0.01: centimetres).

    Returns:
      The file's text.

    Raises:
      ValueError: bad shapes, several roots, a bad ``fps``, ``unit`` or ``order``.
    """
    names = [str(n) for n in joint_names]
    parents = [int(p) for p in parents]
    jn = len(names)
    rot = np.asarray(rotations, np.float64)
    root_pos = np.asarray(root_positions, np.float64)
    off = np.asarray(offsets, np.float64)
    if len(parents) != jn or off.shape != (jn, 3):
        raise ValueError(f"offsets, parents: expected ({jn}, 3) and {jn} entries, got {off.shape} and {len(parents)}")
    if rot.ndim != 3 or rot.shape[1:] != (jn, 4):
        raise ValueError(f"rotations: expected shape (F, {jn}, 4), got {rot.shape}")
    if root_pos.shape != (rot.shape[0], 3):
        raise ValueError(f"root_positions: expected shape ({rot.shape[0]}, 3), got {root_pos.shape}")
    if parents.count(-1) != 1 or parents[0] != -1:
        raise ValueError(f"parents: expected one root, joint 0, got {parents.count(-1)} roots")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected > 0, got {fps!r}")
    if not (np.isfinite(unit) and unit > 0):
        raise ValueError(f"unit: expected metres per file unit > 0, got {unit!r}")
    up = str(order).upper()
    if up not in TAIT_BRYAN:
        raise ValueError(f"order: expected one of {', '.join(TAIT_BRYAN)}, got {order!r}")
    kids = [[c for c in range(jn) if parents[c] == p] for p in range(jn)]
    end_site = [not kids[j] and parents[j] >= 0 and names[j] == f"{names[parents[j]]}_end" for j in range(jn)]
    channels = [j for j in range(jn) if not end_site[j]]
    rch = " ".join(f"{c}rotation" for c in up)
    out = io.StringIO()
    out.write("HIERARCHY\n")

    def num(v):
        return " ".join(f"{x:.6f}" for x in v)

    def block(j, depth):
        pad = "  " * depth
        if end_site[j]:
            out.write(f"{pad}End Site\n{pad}{{\n{pad}  OFFSET {num(off[j] / unit)}\n{pad}}}\n")
            return
        head = "ROOT" if parents[j] < 0 else "JOINT"
        out.write(f"{pad}{head} {names[j]}\n{pad}{{\n")
        o = np.zeros(3) if parents[j] < 0 else off[j] / unit
        out.write(f"{pad}  OFFSET {num(o)}\n")
        pos = "Xposition Yposition Zposition " if parents[j] < 0 else ""
        out.write(f"{pad}  CHANNELS {6 if parents[j] < 0 else 3} {pos}{rch}\n")
        for c in kids[j]:
            block(c, depth + 1)
        if not kids[j]:
            out.write(f"{pad}  End Site\n{pad}  {{\n{pad}    OFFSET 0.000000 0.000000 0.000000\n{pad}  }}\n")
        out.write(f"{pad}}}\n")

    block(0, 0)
    eul = np.degrees(np.unwrap(quat_to_euler(rot[:, channels], up), axis=0))     # [F, Jc, 3]
    f = rot.shape[0]
    rows = np.concatenate([root_pos / unit, eul.reshape(f, -1)], axis=1)
    out.write(f"MOTION\nFrames: {f}\nFrame Time: {1.0 / fps:.8f}\n")
    out.write(_motion_lines(rows))
    return out.getvalue()


def _motion_lines(rows: np.ndarray) -> str:
    """``np.savetxt(rows, fmt="%.6f")``'s text, formatted in one call (savetxt formats row by
    row: a fifth of a crowd's BVH export)."""
    rows = np.asarray(rows, np.float64)
    if rows.size == 0:
        return ""
    line = " ".join(["%.6f"] * rows.shape[1]) + "\n"
    return (line * rows.shape[0]) % tuple(rows.ravel().tolist())


def write_bvh(path, rig, pose, fps: float, *, character: int | None = None, scale=None,
              order: str = "ZXY", unit: float = 0.01) -> str:
    """Writes one character's posed frames as a BVH file on the rig's skeleton.

    Args:
      path: the ``.bvh`` file to write.
      rig: the :class:`~crowdsync.pose.RigLibrary` the poses came from.
      pose: a :class:`~crowdsync.pose.RigPose` over ``F`` frames (from
        :func:`crowdsync.pose.pose_frames`: fields ``[F, ...]`` for one character, or
        ``[F, N, ...]`` with ``character`` choosing one).
      fps: frames per second.
      character: which character of a crowd pose.
      scale: the character's leg length in metres as posed (default the rig's).
      order, unit: see :func:`bvh_text`.

    Returns:
      ``path`` as a string.
    """
    rot = np.asarray(pose.rotations)
    pos = np.asarray(pose.positions)
    if character is not None:
        if rot.ndim != 4:
            raise ValueError(f"character: the pose has no crowd axis (rotations shape {rot.shape})")
        if not 0 <= int(character) < rot.shape[1]:
            raise ValueError(f"character: expected an index in [0, {rot.shape[1]}), got {character!r}")
        rot, pos = rot[:, int(character)], pos[:, int(character)]
    elif rot.ndim != 3:
        raise ValueError(f"pose: expected one character's frames [F, J, 4], got rotations {rot.shape}; "
                         "pass character=")
    sc = rig.leg_length if scale is None else float(scale)
    text = bvh_text(rig.joint_names, rig.parents, np.asarray(rig.offsets, np.float64) * sc, rot,
                    pos[:, rig.root], fps, order=order, unit=unit)
    with open(os.fspath(path), "w", encoding="utf-8") as fh:
        fh.write(text)
    return os.fspath(path)
