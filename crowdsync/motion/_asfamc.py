"""ASF/AMC import (Acclaim skeleton and motion, as in CMU's database).

**Skeleton (ASF).** Sections ``:version :name :units :documentation :root :bonedata
:hierarchy`` (and ``:skin``, ignored); ``#`` lines are comments. ``:units`` ``length L``
means that file lengths divided by ``L`` are inches (CMU's convention: ``L = 0.45``, so
one unit is ``0.0254 / 0.45 = 0.05644`` m); ``angle deg`` or ``rad``. Each bone has a
``direction`` (unit vector in the world rest frame), a ``length``, an ``axis a b c
ORDER`` (the bone's local frame: rotations about the axes named by ``ORDER``, the first
letter applied first, so ``XYZ`` is ``C = Rz(c) Ry(b) Rx(a)``), ``dof`` (any of ``rx ry
rz``) and ``limits`` (checked for count, otherwise unused).

**Motion (AMC).** ``#`` comments and ``:FULLY-SPECIFIED``, ``:DEGREES`` or ``:RADIANS``
lines; then frames, each a frame number (consecutive) followed by one line per moving
bone: the root's six values in ``:root order`` and each bone's values in ``dof`` order.
The AMC holds no frame rate; pass ``fps`` (CMU captures are 120 fps).

**Kinematics.** A bone's rotation relative to its parent is ``C M C⁻¹``, with ``M`` the
AMC rotations composed in ``dof`` order, the first listed applied first (``rx ry rz``:
``M = Rz Ry Rx``); the root's is ``R(orientation) M`` with ``M`` in ``:root order``, at
``position`` plus the AMC translation. The composed rotations of the ancestors turn each
bone's rest vector ``length · direction``. The motion keeps these as rotations too
(``Motion.rotations``: each joint's ``C M C⁻¹`` as a quaternion, identity for End Sites;
``Motion.offsets``: the parent bone's vector in metres, the root's ``position``).

**Joints.** One joint per bone, placed at the bone's *start* and named after the bone
(``lfemur`` is the hip, ``ltibia`` the knee, ``lfoot`` the ankle, ``ltoes`` the toe
base, as the BVH conversions of CMU name their joints), the root first, and an End Site
``<bone>_end`` at the tip of every leaf bone (``ltoes_end``, ``head_end``), in depth-first
order of ``:hierarchy``. This matches the cgspeed BVH layout joint for joint.
"""

from __future__ import annotations

import math
import numbers
import os
import re

import numpy as np

from .._geometry import fk as _fk
from .._geometry import quat as _quat
from ._bvh import MotionFileError, check_scale, infer_scale, parse_number, read_text
from ._motion import Motion

_DOFS = ("rx", "ry", "rz")
_ROOT_ORDER = ("tx", "ty", "tz", "rx", "ry", "rz")


def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    """``float64[..., 3, 3]`` rotations about coordinate axis ``axis`` by ``angle`` (radians)."""
    angle = np.asarray(angle, np.float64)
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(angle), np.zeros_like(angle)
    if axis == 0:
        m = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == 1:
        m = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        m = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.stack([np.stack(r, -1) for r in m], -2)


def _compose(axes, angles) -> np.ndarray:
    """Rotations applied in the given order (first applied first): ``R_n ... R_1``."""
    shape = np.shape(angles[0]) if len(angles) else ()
    r = np.broadcast_to(np.eye(3), shape + (3, 3)).copy()
    for ax, a in zip(axes, angles):
        r = _rot(ax, a) @ r
    return r


class _Bone:
    __slots__ = ("name", "direction", "length", "axis", "axis_order", "dof", "line", "parent")

    def __init__(self, line):
        self.line = line
        self.name = None
        self.direction = None
        self.length = None
        self.axis = (0.0, 0.0, 0.0)
        self.axis_order = "XYZ"
        self.dof: list[str] = []
        self.parent = None


def _order_string(tok, path, line, what):
    s = tok.upper()
    if len(s) != 3 or sorted(s) != ["X", "Y", "Z"]:
        raise MotionFileError(path, line, f"{what}: {tok!r} is not an axis order like XYZ")
    return s


def _parse_asf(lines, path):
    units = {"length": None, "angle": "deg"}
    root = {"order": list(_ROOT_ORDER), "axis": "XYZ", "position": (0.0, 0.0, 0.0),
            "orientation": (0.0, 0.0, 0.0)}
    bones: list[_Bone] = []
    hierarchy: list[tuple[int, list[str]]] = []
    section = None
    bone = None
    in_hier = False
    seen_sections = set()
    limits_left = 0
    limits_line = 0
    for ln, raw in enumerate(lines, 1):
        parts = raw.split()
        if not parts or parts[0].startswith("#"):
            continue
        head = parts[0]
        if head.startswith(":"):
            if bone is not None:
                raise MotionFileError(path, ln, f"section {head} inside a bone (missing 'end' for line {bone.line})")
            sec = head.lower()
            if sec not in (":version", ":name", ":units", ":documentation", ":root", ":bonedata",
                           ":hierarchy", ":skin"):
                raise MotionFileError(path, ln, f"unknown section {head!r}")
            section = sec
            seen_sections.add(sec)
            in_hier = False
            limits_left = 0
            continue
        key = head.lower()
        if section in (":documentation", ":skin", ":version", ":name"):
            continue
        if section is None:
            raise MotionFileError(path, ln, f"{head!r} before any section (expected ':version' ...)")
        if section == ":units":
            if len(parts) != 2:
                raise MotionFileError(path, ln, f":units {head} needs one value")
            if key == "angle":
                if parts[1].lower() not in ("deg", "rad"):
                    raise MotionFileError(path, ln, f":units angle {parts[1]!r} is neither deg nor rad")
                units["angle"] = parts[1].lower()
            elif key in ("length", "mass"):
                v = parse_number(parts[1], path, ln, f":units {key}")
                if v <= 0:
                    raise MotionFileError(path, ln, f":units {key} {parts[1]!r} must be > 0")
                units[key] = v
            else:
                raise MotionFileError(path, ln, f"unknown :units keyword {head!r}")
        elif section == ":root":
            if key == "order":
                order = [p.lower() for p in parts[1:]]
                if sorted(order) != sorted(_ROOT_ORDER):
                    raise MotionFileError(path, ln, f":root order {' '.join(parts[1:])!r} must list TX TY TZ RX RY RZ")
                root["order"] = order
            elif key == "axis":
                if len(parts) != 2:
                    raise MotionFileError(path, ln, ":root axis needs one axis order like XYZ")
                root["axis"] = _order_string(parts[1], path, ln, ":root axis")
            elif key in ("position", "orientation"):
                if len(parts) != 4:
                    raise MotionFileError(path, ln, f":root {key} needs 3 numbers, got {len(parts) - 1}")
                root[key] = tuple(parse_number(v, path, ln, f":root {key}") for v in parts[1:])
            else:
                raise MotionFileError(path, ln, f"unknown :root keyword {head!r}")
        elif section == ":bonedata":
            if key == "begin":
                if bone is not None:
                    raise MotionFileError(path, ln, f"'begin' inside the bone opened at line {bone.line} (missing 'end')")
                bone = _Bone(ln)
                continue
            if bone is None:
                raise MotionFileError(path, ln, f"{head!r} outside a bone's begin/end")
            if limits_left > 0 and head.startswith("("):
                limits_left -= _count_limits(raw, path, ln)
                if limits_left < 0:
                    raise MotionFileError(path, ln, f"limits: more ranges than the {len(bone.dof)} dof")
                continue
            if limits_left > 0:
                raise MotionFileError(path, limits_line, f"limits: {len(bone.dof) - limits_left} ranges "
                                                         f"for {len(bone.dof)} dof")
            if key == "end":
                for need in ("name", "direction", "length"):
                    if getattr(bone, need) is None:
                        raise MotionFileError(path, ln, f"bone at line {bone.line} has no {need}")
                if bone.name.lower() == "root" or any(b.name == bone.name for b in bones):
                    raise MotionFileError(path, bone.line, f"duplicate bone name {bone.name!r}")
                bones.append(bone)
                bone = None
            elif key == "id":
                pass
            elif key == "name":
                if len(parts) != 2:
                    raise MotionFileError(path, ln, "name needs one word")
                bone.name = parts[1]
            elif key == "direction":
                if len(parts) != 4:
                    raise MotionFileError(path, ln, f"direction needs 3 numbers, got {len(parts) - 1}")
                d = np.array([parse_number(v, path, ln, "direction") for v in parts[1:]])
                n = np.linalg.norm(d)
                if n == 0:
                    raise MotionFileError(path, ln, "direction is the zero vector")
                bone.direction = d / n
            elif key == "length":
                if len(parts) != 2:
                    raise MotionFileError(path, ln, "length needs one number")
                v = parse_number(parts[1], path, ln, "length")
                if v < 0:
                    raise MotionFileError(path, ln, f"length {parts[1]!r} is negative")
                bone.length = v
            elif key == "axis":
                if len(parts) != 5:
                    raise MotionFileError(path, ln, "axis needs 3 angles and an order like XYZ")
                bone.axis = tuple(parse_number(v, path, ln, "axis") for v in parts[1:4])
                bone.axis_order = _order_string(parts[4], path, ln, "axis order")
            elif key == "dof":
                dof = [p.lower() for p in parts[1:]]
                if not dof:
                    raise MotionFileError(path, ln, "dof lists nothing")
                for d in dof:
                    if d in ("tx", "ty", "tz", "l"):
                        raise MotionFileError(path, ln, f"dof {d!r} (translation or length) is not supported")
                    if d not in _DOFS:
                        raise MotionFileError(path, ln, f"unknown dof {d!r}")
                if len(set(dof)) != len(dof):
                    raise MotionFileError(path, ln, f"dof {' '.join(parts[1:])!r} repeats an axis")
                bone.dof = dof
            elif key == "limits":
                if not bone.dof:
                    raise MotionFileError(path, ln, "limits before dof")
                limits_left = len(bone.dof) - _count_limits(" ".join(parts[1:]), path, ln)
                limits_line = ln
                if limits_left < 0:
                    raise MotionFileError(path, ln, f"limits: more ranges than the {len(bone.dof)} dof")
            elif key in ("bodymass", "cofmass"):
                pass
            else:
                raise MotionFileError(path, ln, f"unknown bone keyword {head!r}")
        elif section == ":hierarchy":
            if key == "begin":
                in_hier = True
            elif key == "end":
                in_hier = False
            elif not in_hier:
                raise MotionFileError(path, ln, f"{head!r} outside :hierarchy begin/end")
            else:
                if len(parts) < 2:
                    raise MotionFileError(path, ln, f"hierarchy line for {head!r} lists no children")
                hierarchy.append((ln, parts))
    n_lines = len(lines)
    if bone is not None:
        raise MotionFileError(path, n_lines, f"file ends inside the bone opened at line {bone.line}")
    for sec in (":root", ":bonedata", ":hierarchy"):
        if sec not in seen_sections:
            raise MotionFileError(path, n_lines, f"no {sec} section (truncated file?)")
    if in_hier:
        raise MotionFileError(path, n_lines, ":hierarchy has no 'end' (truncated file?)")
    by_name = {b.name: i for i, b in enumerate(bones)}
    children: dict[str, list[str]] = {"root": []}
    for b in bones:
        children[b.name] = []
    for ln, parts in hierarchy:
        par = parts[0]
        if par != "root" and par not in by_name:
            raise MotionFileError(path, ln, f"hierarchy: unknown parent {par!r}")
        for ch in parts[1:]:
            if ch not in by_name:
                raise MotionFileError(path, ln, f"hierarchy: unknown bone {ch!r}")
            b = bones[by_name[ch]]
            if b.parent is not None:
                raise MotionFileError(path, ln, f"hierarchy: bone {ch!r} already has parent {b.parent!r}")
            b.parent = par
            children[par].append(ch)
    # Depth-first order from the root (parents before children); unreachable bones are an error.
    order = []
    stack = list(reversed(children["root"]))
    while stack:
        n = stack.pop()
        order.append(n)
        stack.extend(reversed(children[n]))
    if len(order) != len(bones):
        missing = [b.name for b in bones if b.name not in set(order)]
        raise MotionFileError(path, bones[by_name[missing[0]]].line,
                              f"bone {missing[0]!r} is not attached to the root by :hierarchy")
    return units, root, bones, by_name, children, order


_LIMIT = re.compile(r"\(\s*([^()\s]+)\s+([^()\s]+)\s*\)")


def _count_limits(text, path, ln):
    found = _LIMIT.findall(text)
    rest = _LIMIT.sub("", text).strip()
    if rest:
        raise MotionFileError(path, ln, f"limits: cannot read {rest!r} (expected '(min max)')")
    for lo, hi in found:
        for v in (lo, hi):
            try:
                float(v)
            except ValueError:
                raise MotionFileError(path, ln, f"limits: {v!r} is not a number") from None
    return len(found)


def _parse_amc(lines, path, channels):
    """``channels``: bone name -> (first column, count). Returns ``float64[F, C]``."""
    total = sum(n for _, n in channels.values())
    values: list[str] = []
    cols: list[int] = []
    records: list[tuple[int, int, int]] = []  # (line, first value index, count)
    frame_lines: list[int] = []
    seen: set[str] = set()
    unit = None
    prev_num = None

    def close_frame():
        if frame_lines and len(seen) != len(channels):
            miss = [b for b in channels if b not in seen]
            raise MotionFileError(path, frame_lines[-1],
                                  f"frame {prev_num} does not give bone {miss[0]!r} (:FULLY-SPECIFIED)")

    for ln, raw in enumerate(lines, 1):
        parts = raw.split()
        if not parts:
            continue
        head = parts[0]
        if head[0] == "#":
            continue
        if head[0] == ":":
            kw = head.upper()
            if kw == ":DEGREES":
                unit = "deg"
            elif kw == ":RADIANS":
                unit = "rad"
            elif kw != ":FULLY-SPECIFIED":
                raise MotionFileError(path, ln, f"unknown keyword {head!r}")
            continue
        if len(parts) == 1 and head.isascii() and head.isdigit():
            close_frame()
            num = int(head)
            if prev_num is not None and num != prev_num + 1:
                raise MotionFileError(path, ln, f"frame number {num} follows {prev_num} (expected {prev_num + 1})")
            prev_num = num
            frame_lines.append(ln)
            seen = set()
            continue
        ch = channels.get(head)
        if ch is None:
            raise MotionFileError(path, ln, f"unknown bone {head!r} (or a bone without dof)")
        if not frame_lines:
            raise MotionFileError(path, ln, f"bone {head!r} before the first frame number")
        if head in seen:
            raise MotionFileError(path, ln, f"bone {head!r} given twice in frame {prev_num}")
        col, n = ch
        if len(parts) - 1 != n:
            raise MotionFileError(path, ln, f"bone {head!r} has {len(parts) - 1} values, expected {n}")
        seen.add(head)
        base = (len(frame_lines) - 1) * total + col
        records.append((ln, len(values), n))
        values.extend(parts[1:])
        cols.extend(range(base, base + n))
    if not frame_lines:
        raise MotionFileError(path, len(lines), "no frames (truncated file?)")
    close_frame()
    try:
        flat = np.array(values, np.float64)
    except ValueError:
        flat = None
    if flat is None or not np.all(np.isfinite(flat)) or np.any(np.abs(flat) > 1e9):
        for ln, start, n in records:
            for k in range(n):
                parse_number(values[start + k], path, ln, f"value {k + 1}")
    out = np.zeros(len(frame_lines) * total, np.float64)
    out[np.asarray(cols, np.int64)] = flat
    return out.reshape(len(frame_lines), total), unit


def read_asf_amc(asf_path, amc_path, *, fps: float = 120.0, scale: float | None = None,
                 name: str | None = None) -> Motion:
    """Reads an ASF skeleton and an AMC motion into a :class:`Motion` in metres, Y up.

    Args:
      asf_path: the ``.asf`` skeleton.
      amc_path: the ``.amc`` motion.
      fps: the capture's frame rate (not stored in AMC files; CMU: 120).
      scale: metres per file unit; ``None`` uses ``0.0254 / length`` from ``:units``
        (or, without it, the leg-length rule of :func:`crowdsync.motion._bvh.infer_scale`).
      name: the motion's name (default: the AMC file's stem).

    Returns:
      The motion, joints as described in the module docstring, ``feet`` set when the
      legs are found (CMU: ``lfemur ltibia lfoot ltoes``).

    Raises:
      MotionFileError: a malformed ASF or AMC file (naming the file and the line).
      ValueError, TypeError: a bad ``fps`` or ``scale``.
    """
    from ._skeleton import find_feet, leg_length_of  # noqa: PLC0415  (import cycle)

    scale = check_scale(scale)
    if isinstance(fps, (bool, np.bool_)) or not isinstance(fps, numbers.Real) or not (
            math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive finite number, got {fps!r}")
    fps = float(fps)
    asf_lines = read_text(asf_path).split("\n")
    units, root, bones, by_name, children, order = _parse_asf(asf_lines, str(asf_path))
    ang = (lambda x: np.deg2rad(x)) if units["angle"] == "deg" else (lambda x: np.asarray(x, np.float64))

    channels = {"root": (0, 6)}
    col = 6
    for bn in order:
        b = bones[by_name[bn]]
        if b.dof:
            channels[bn] = (col, len(b.dof))
            col += len(b.dof)
    data, amc_unit = _parse_amc(read_text(amc_path).split("\n"), str(amc_path), channels)
    amc_ang = ang if amc_unit is None else (np.deg2rad if amc_unit == "deg" else (lambda x: x))
    n_f = data.shape[0]

    # Joints: root, each bone at its start, End Sites at leaf tips (depth-first).
    names, parents, src = ["root"], [-1], [None]
    idx = {"root": 0}
    stack = [(c, 0) for c in reversed(children["root"])]
    while stack:
        bn, par = stack.pop()
        idx[bn] = len(names)
        names.append(bn)
        parents.append(par)
        src.append(bn)
        kids = children[bn]
        if not kids:
            names.append(f"{bn}_end")
            parents.append(idx[bn])
            src.append(("end", bn))
        stack.extend((c, idx[bn]) for c in reversed(kids))
    n_j = len(names)
    rot = np.broadcast_to(np.eye(3), (n_f, n_j, 3, 3)).copy()
    trans = np.zeros((n_f, n_j, 3))

    def vec(bn):
        b = bones[by_name[bn]]
        return b.direction * b.length

    r_cols = {k: v for k, v in zip(root["order"], range(6))}
    # ``axis`` and ``orientation`` values are about the axes in the order of the letters.
    orient = _compose(["XYZ".index(a) for a in root["axis"]], [ang(v) for v in root["orientation"]])
    rot_order = [d for d in root["order"] if d.startswith("r")]
    m_root = _compose([_DOFS.index(d) for d in rot_order], [amc_ang(data[:, r_cols[d]]) for d in rot_order])
    rot[:, 0] = orient @ m_root
    trans[:, 0] = np.stack([data[:, r_cols[t]] for t in ("tx", "ty", "tz")], -1) + np.asarray(root["position"])
    for j in range(1, n_j):
        s = src[j]
        if isinstance(s, tuple):  # End Site at the tip of bone s[1]
            trans[:, j] = vec(s[1])
            continue
        b = bones[by_name[s]]
        par = names[parents[j]]
        if par != "root":
            trans[:, j] = vec(par)
        c = _compose(["XYZ".index(a) for a in b.axis_order], [ang(v) for v in b.axis])
        if b.dof:
            c0, n = channels[s]
            m = _compose([_DOFS.index(d) for d in b.dof], [amc_ang(data[:, c0 + k]) for k in range(n)])
            rot[:, j] = c @ m @ c.T
    parents_t = tuple(parents)
    pos = _fk.fk_matrices(rot.astype(np.float32), trans.astype(np.float32), parents_t)
    if not np.all(np.isfinite(pos)):
        raise MotionFileError(str(amc_path), None, "forward kinematics produced non-finite positions")
    parents_arr = np.asarray(parents, np.int32)
    try:
        feet = find_feet(names, parents_arr)
    except ValueError:
        feet = None
    if scale is None:
        if units["length"] is not None:
            scale = 0.0254 / units["length"]
        else:
            leg = leg_length_of(pos, feet) if feet is not None else None
            scale = infer_scale(leg, float(np.ptp(pos[0, :, 1])))
    pos = (pos * np.float32(scale)).astype(np.float32)
    pos.setflags(write=False)
    parents_arr.setflags(write=False)
    quats = _quat.quat_continuous(_quat.quat_from_matrix(rot), axis=0).astype(np.float32)
    rest = np.concatenate([np.asarray(root["position"], np.float64)[None], trans[0, 1:]])
    rest = (rest * scale).astype(np.float32)
    quats.setflags(write=False)
    rest.setflags(write=False)
    stem = os.path.splitext(os.path.basename(str(amc_path)))[0]
    return Motion(name=name if name is not None else stem, joint_names=tuple(names),
                  parents=parents_arr, positions=pos, fps=float(fps), feet=feet, source=str(amc_path),
                  rotations=quats, offsets=rest)

