"""BVH import: hierarchy, motion, forward kinematics to world positions.

What the reader accepts:

* ``HIERARCHY`` with one ``ROOT``, nested ``JOINT`` and ``End Site`` blocks, each with
  an ``OFFSET`` (three numbers on its line) and, for joints, ``CHANNELS n name...``
  (the ``n`` names on the same line; any subset of ``X/Y/Zposition`` and
  ``X/Y/Zrotation`` in any order, so 3 or 6 channels as usual, but also 1, 2, 4 or 5).
  Keywords are case-insensitive. Rotations compose in declared order, the first
  declared outermost (``Zrotation Xrotation Yrotation`` is ``Rz @ Rx @ Ry``), angles in
  degrees. Position channels are added to the joint's ``OFFSET``. The motion keeps the
  channels as rotations too (``Motion.rotations``: the composed Euler rotations as
  quaternions, identity for End Sites; ``Motion.offsets``: the ``OFFSET`` in metres), so
  a rotation rig of the file's own skeleton reproduces its positions.
* ``MOTION`` with ``Frames: N`` and ``Frame Time: t`` (any float spelling: ``.0083333``,
  ``0.00833333``, ``8.3e-3``; a ``:`` and tabs or spaces), then exactly ``N`` rows of
  exactly as many numbers as declared channels; blank lines are ignored.
* LF, CRLF, CR or mixed line endings; UTF-8 text (Latin-1 if it is not UTF-8).

**End Sites are kept as joints**, named ``<parent>_end`` (``LeftToeBase_end``,
``lFoot_end``), so a skeleton without a toe joint (the Daz foot) still has its toe, and
the joint list is every point of the skeleton in file order (parents before children).

**Units.** ``scale`` (metres per file unit) can be given. Otherwise it is inferred from
the leg length ``hip-knee + knee-ankle`` measured in file units (:func:`infer_scale`):
the first of the usual units (metre, CMU unit ``0.0254 / 0.45`` m, inch, centimetre,
millimetre) that makes the leg a plausible human 0.5-1.4 m, taking the one nearest
0.85 m; if none does, the scale that makes the leg 0.9 m. For the cgspeed CMU files this
gives 0.05644 m per unit; for the Daz files (leg ≈ 82 units) centimetres. Without
recognizable legs it falls back to the rest-pose height (1.7 m plausible), then to 1.

**Artificial T-pose.** cgspeed's MotionBuilder-friendly converter prepends a T-pose
frame. With ``drop_tpose="auto"`` the first frame is dropped when all of these hold: the
clip has at least 3 frames; every rotation value in frame 0 is a whole number of degrees
and the root's rotations are all zero; frame 1 has at least one rotation value that is
not a whole number (it is real capture); the root position channels of frames 0 and 1
are equal to 1e-3 file units (the converter copies them). ``True`` always drops the first
frame, ``False`` never does.

Errors are :class:`MotionFileError` (a ``ValueError``) whose message names the file, the
line and what is wrong; no value that is not finite, and none larger than ``1e9`` in
magnitude, is ever accepted, so the positions are never silently NaN.
"""

from __future__ import annotations

import math
import os
import re
import warnings

import numpy as np

from .._geometry import fk as _fk
from .._geometry import quat as _quat
from ._motion import Motion

MAX_ABS_VALUE = 1e9
"""Largest magnitude accepted for any number in a motion file (degrees or file units)."""

CMU_UNIT = 0.0254 / 0.45
"""Metres per unit of the CMU skeletons (ASF ``length 0.45``, inches): 0.05644 m."""

_UNITS = (("metre", 1.0), ("CMU unit", CMU_UNIT), ("inch", 0.0254),
          ("centimetre", 0.01), ("millimetre", 0.001))

_CHANNELS = {"xposition": ("pos", 0), "yposition": ("pos", 1), "zposition": ("pos", 2),
             "xrotation": ("rot", 0), "yrotation": ("rot", 1), "zrotation": ("rot", 2)}


class MotionFileError(ValueError):
    """A malformed motion file (BVH, ASF or AMC).

    Attributes:
      path: the file (or ``"<string>"``).
      line: 1-based line number of the problem, or ``None`` if it concerns the whole file.
      problem: what is wrong.
    """

    def __init__(self, path, line: int | None, problem: str):
        self.path = str(path)
        self.line = line
        self.problem = problem
        where = f"{self.path}, line {line}" if line is not None else self.path
        super().__init__(f"{where}: {problem}")


def read_text(path) -> str:
    """Reads a text file as UTF-8 (Latin-1 if it is not), line endings normalized to LF."""
    with open(path, "rb") as fh:
        raw = fh.read()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        text = raw.decode("latin-1")
    if text.startswith("\ufeff"):
        text = text[1:]
    return text.replace("\r\n", "\n").replace("\r", "\n")


def parse_number(tok: str, path, line: int, what: str) -> float:
    """A finite float of magnitude at most :data:`MAX_ABS_VALUE`, or a :class:`MotionFileError`."""
    try:
        v = float(tok)
    except ValueError:
        raise MotionFileError(path, line, f"{what}: {tok!r} is not a number") from None
    if not math.isfinite(v):
        raise MotionFileError(path, line, f"{what}: {tok!r} is not finite")
    if abs(v) > MAX_ABS_VALUE:
        raise MotionFileError(path, line, f"{what}: {tok!r} is out of range (|x| > {MAX_ABS_VALUE:g})")
    return v


def snap_fps(fps: float) -> float:
    """Rounds a frame rate to a whole number when it is within 2e-4 of it (``1/.0083333``)."""
    r = round(fps)
    if r > 0 and abs(fps - r) <= 2e-4 * fps:
        return float(r)
    return float(fps)


def parse_bool_or_auto(drop_tpose):
    if drop_tpose is True or drop_tpose is False or drop_tpose == "auto":
        return drop_tpose
    raise ValueError(f"drop_tpose: expected True, False or 'auto', got {drop_tpose!r}")


def check_scale(scale):
    if scale is None:
        return None
    try:
        s = float(scale)
    except (TypeError, ValueError):
        raise TypeError(f"scale: expected a positive number (metres per file unit), got {scale!r}") from None
    if not (math.isfinite(s) and s > 0):
        raise ValueError(f"scale: expected a positive finite number (metres per file unit), got {scale!r}")
    return s


# --- hierarchy -------------------------------------------------------------------------

class _Joint:
    __slots__ = ("name", "parent", "offset", "channels", "end_site", "line")

    def __init__(self, name, parent, end_site, line):
        self.name = name
        self.parent = parent
        self.offset = None
        self.channels: list[tuple[str, int]] = []
        self.end_site = end_site
        self.line = line


def _parse_hierarchy(lines: list[str], path) -> tuple[list[_Joint], int]:
    """Parses ``HIERARCHY``; returns the joints and the index of the ``MOTION`` line."""
    # Tokens with their line numbers, up to the MOTION line.
    toks: list[tuple[str, int]] = []
    motion_at = None
    for i, ln in enumerate(lines):
        parts = ln.split()
        if parts and parts[0].upper() == "MOTION":
            motion_at = i
            break
        toks.extend((t, i + 1) for t in parts)
    n_lines = len(lines)
    end_line = motion_at + 1 if motion_at is not None else n_lines
    pos = 0

    def take(what):
        nonlocal pos
        if pos >= len(toks):
            if motion_at is not None:
                raise MotionFileError(path, end_line, f"MOTION reached while expecting {what}")
            raise MotionFileError(path, end_line, f"file ends while expecting {what}")
        t = toks[pos]
        pos += 1
        return t

    def line_rest(line):
        """The remaining tokens on ``line`` (consumed)."""
        nonlocal pos
        out = []
        while pos < len(toks) and toks[pos][1] == line:
            out.append(toks[pos][0])
            pos += 1
        return out

    def expect_brace():
        t, ln = take("'{'")
        if t != "{":
            raise MotionFileError(path, ln, f"expected '{{', got {t!r} (missing brace?)")

    def joint_name(kw, line):
        rest = line_rest(line)
        brace = bool(rest) and rest[-1] == "{"
        if brace:
            rest = rest[:-1]
        if not rest:
            raise MotionFileError(path, line, f"{kw} without a joint name")
        if "{" in rest or "}" in rest:
            raise MotionFileError(path, line, f"{kw} name {' '.join(rest)!r} contains a brace")
        return " ".join(rest), brace

    t, ln = take("HIERARCHY")
    if t.upper() != "HIERARCHY":
        raise MotionFileError(path, ln, f"expected HIERARCHY, got {t!r}")
    t, ln = take("ROOT")
    if t.upper() != "ROOT":
        raise MotionFileError(path, ln, f"expected ROOT, got {t!r}")
    name, brace = joint_name("ROOT", ln)
    if not brace:
        expect_brace()
    joints = [_Joint(name, -1, False, ln)]
    names = {name}
    stack = [0]
    while stack:
        cur = joints[stack[-1]]
        if pos >= len(toks):
            raise MotionFileError(
                path, end_line,
                f"missing '}}': {'End Site' if cur.end_site else 'joint ' + repr(cur.name)} "
                f"opened at line {cur.line} is not closed")
        t, ln = take("a keyword")
        u = t.upper()
        if u == "OFFSET":
            vals = line_rest(ln)
            if len(vals) != 3:
                raise MotionFileError(path, ln, f"OFFSET of {cur.name!r} needs 3 numbers, got {len(vals)}")
            if cur.offset is not None:
                raise MotionFileError(path, ln, f"second OFFSET for {cur.name!r}")
            cur.offset = [parse_number(v, path, ln, f"OFFSET of {cur.name!r}") for v in vals]
        elif u == "CHANNELS":
            if cur.end_site:
                raise MotionFileError(path, ln, "CHANNELS inside an End Site")
            if cur.channels:
                raise MotionFileError(path, ln, f"second CHANNELS for {cur.name!r}")
            vals = line_rest(ln)
            if not vals or not re.fullmatch(r"\d{1,3}", vals[0]):
                got = vals[0] if vals else "nothing"
                raise MotionFileError(path, ln, f"CHANNELS of {cur.name!r}: expected a channel count, got {got!r}")
            n = int(vals[0])
            if not 1 <= n <= 6:
                raise MotionFileError(path, ln, f"CHANNELS of {cur.name!r}: count {n} is not in 1..6")
            if len(vals) - 1 != n:
                raise MotionFileError(
                    path, ln, f"CHANNELS of {cur.name!r} declares {n} channels but lists {len(vals) - 1}")
            seen = set()
            for c in vals[1:]:
                k = c.lower()
                if k not in _CHANNELS:
                    raise MotionFileError(path, ln, f"CHANNELS of {cur.name!r}: unknown channel {c!r}")
                if k in seen:
                    raise MotionFileError(path, ln, f"CHANNELS of {cur.name!r}: channel {c!r} repeated")
                seen.add(k)
                cur.channels.append(_CHANNELS[k])
        elif u == "JOINT":
            if cur.end_site:
                raise MotionFileError(path, ln, "JOINT inside an End Site")
            name, brace = joint_name("JOINT", ln)
            if name in names:
                raise MotionFileError(path, ln, f"duplicate joint name {name!r}")
            if not brace:
                expect_brace()
            names.add(name)
            joints.append(_Joint(name, stack[-1], False, ln))
            stack.append(len(joints) - 1)
        elif u == "END":
            if cur.end_site:
                raise MotionFileError(path, ln, "End Site inside an End Site")
            t2, ln2 = take("Site")
            if t2.upper() != "SITE" or ln2 != ln:
                raise MotionFileError(path, ln, f"expected 'End Site', got 'End {t2}'")
            rest = line_rest(ln)
            if rest not in ([], ["{"]):
                raise MotionFileError(path, ln, f"unexpected {' '.join(rest)!r} after End Site")
            if not rest:
                expect_brace()
            base = f"{cur.name}_end"
            name, k = base, 2
            while name in names:
                name, k = f"{base}{k}", k + 1
            names.add(name)
            joints.append(_Joint(name, stack[-1], True, ln))
            stack.append(len(joints) - 1)
        elif t == "}":
            if cur.offset is None:
                raise MotionFileError(path, ln, f"{'End Site' if cur.end_site else repr(cur.name)} "
                                                f"(line {cur.line}) has no OFFSET")
            stack.pop()
        elif u == "ROOT":
            raise MotionFileError(path, ln, "ROOT inside a joint (missing '}'?)")
        elif t == "{":
            raise MotionFileError(path, ln, "unexpected '{'")
        else:
            raise MotionFileError(path, ln, f"unknown keyword {t!r}")
    if pos < len(toks):
        t, ln = toks[pos]
        if t.upper() == "ROOT":
            raise MotionFileError(path, ln, "a second ROOT is not supported (one skeleton per file)")
        raise MotionFileError(path, ln, f"unexpected {t!r} after the hierarchy (extra '}}'?)")
    if motion_at is None:
        raise MotionFileError(path, n_lines, "file ends before the MOTION section (truncated?)")
    if not any(j.channels for j in joints):
        raise MotionFileError(path, joints[0].line, "the hierarchy declares no channels")
    return joints, motion_at


# --- motion ----------------------------------------------------------------------------

_FRAMES = re.compile(r"frames\s*:?\s*(\S*)\s*$", re.IGNORECASE)
_FRAME_TIME = re.compile(r"frame\s+time\s*:?\s*(\S*)\s*$", re.IGNORECASE)


def _next_nonblank(lines, i):
    while i < len(lines) and not lines[i].strip():
        i += 1
    return i


def _parse_motion(lines, motion_at, n_channels, path, channel_names):
    """Parses the ``MOTION`` block; returns ``(float64[F, C] values, frame_time, first row line)``."""
    extra = lines[motion_at].split()[1:]
    if extra:
        raise MotionFileError(path, motion_at + 1, f"unexpected {' '.join(extra)!r} after MOTION")
    i = _next_nonblank(lines, motion_at + 1)
    if i >= len(lines):
        raise MotionFileError(path, len(lines), "file ends before 'Frames:' (truncated?)")
    m = _FRAMES.match(lines[i].strip())
    if not m:
        raise MotionFileError(path, i + 1, f"expected 'Frames: N', got {lines[i].strip()[:60]!r}")
    if not re.fullmatch(r"\d{1,9}", m.group(1)):
        raise MotionFileError(path, i + 1, f"Frames: {m.group(1)!r} is not a whole number")
    n_frames = int(m.group(1))
    if n_frames == 0:
        raise MotionFileError(path, i + 1, "Frames: 0, the file has no motion")
    i = _next_nonblank(lines, i + 1)
    if i >= len(lines):
        raise MotionFileError(path, len(lines), "file ends before 'Frame Time:' (truncated?)")
    m = _FRAME_TIME.match(lines[i].strip())
    if not m:
        raise MotionFileError(path, i + 1, f"expected 'Frame Time: t', got {lines[i].strip()[:60]!r}")
    ft = parse_number(m.group(1), path, i + 1, "Frame Time")
    if ft <= 0:
        raise MotionFileError(path, i + 1, f"Frame Time: {m.group(1)!r} must be > 0")
    start = i + 1
    rows = []
    row_lines = []
    for k in range(start, len(lines)):
        parts = lines[k].split()
        if parts:
            rows.append(parts)
            row_lines.append(k + 1)
    for r, parts in enumerate(rows):
        if len(parts) != n_channels:
            if r >= n_frames:
                break
            trunc = " (truncated row?)" if r == len(rows) - 1 and len(parts) < n_channels else ""
            raise MotionFileError(
                path, row_lines[r],
                f"frame {r + 1} has {len(parts)} values, expected {n_channels} (one per channel){trunc}")
    if len(rows) < n_frames:
        last = row_lines[-1] if row_lines else start
        raise MotionFileError(
            path, last, f"truncated motion: 'Frames: {n_frames}' but the file ends after "
                        f"{len(rows)} frame rows")
    if len(rows) > n_frames:
        raise MotionFileError(
            path, row_lines[n_frames],
            f"more frame rows than 'Frames: {n_frames}' ({len(rows)} rows)")
    try:
        data = np.array(rows, dtype=np.float64)
    except ValueError:
        data = None
    if data is None or not np.all(np.isfinite(data)) or np.any(np.abs(data) > MAX_ABS_VALUE):
        _locate_bad_value(rows, row_lines, path, channel_names)
    return data, ft, row_lines[0]


def _locate_bad_value(rows, row_lines, path, channel_names):
    for r, parts in enumerate(rows):
        for c, tok in enumerate(parts):
            try:
                v = float(tok)
                ok = math.isfinite(v) and abs(v) <= MAX_ABS_VALUE
            except ValueError:
                ok = False
            if not ok:
                parse_number(tok, path, row_lines[r],
                             f"frame {r + 1}, value {c + 1} ({channel_names[c]})")
    raise AssertionError("unreachable: a bad value was reported but not found")


# --- reading ---------------------------------------------------------------------------

def _detect_tpose(data, joints, cols) -> bool:
    """The cgspeed artificial T-pose test (see the module docstring)."""
    if data.shape[0] < 3:
        return False
    rot_cols = [c for j, jc in zip(joints, cols) for (kind, _), c in zip(j.channels, jc) if kind == "rot"]
    root_rot = [c for (kind, _), c in zip(joints[0].channels, cols[0]) if kind == "rot"]
    root_pos = [c for (kind, _), c in zip(joints[0].channels, cols[0]) if kind == "pos"]
    if not rot_cols:
        return False
    f0, f1 = data[0, rot_cols], data[1, rot_cols]
    whole0 = np.all(f0 == np.round(f0))
    whole1 = np.all(f1 == np.round(f1))
    root_zero = np.all(data[0, root_rot] == 0.0)
    same_pos = np.all(np.abs(data[0, root_pos] - data[1, root_pos]) <= 1e-3)
    return bool(whole0 and root_zero and not whole1 and same_pos)


def infer_scale(leg_units: float | None, height_units: float | None = None) -> float:
    """Metres per file unit from the leg length (or rest height) in file units.

    Args:
      leg_units: hip-knee-ankle length in file units, or ``None`` if unknown.
      height_units: rest-pose height of the skeleton in file units (used without legs).

    Returns:
      The first of metre, CMU unit, inch, centimetre, millimetre giving a leg in
      [0.5, 1.4] m (the nearest 0.85 m in ratio), else ``0.9 / leg_units``. Without a leg,
      the same rule on the height ([0.9, 2.4] m, nearest 1.7 m, else 1.7 m). ``1.0`` if
      neither is known or positive.
    """
    for length, lo, hi, target, fallback in ((leg_units, 0.5, 1.4, 0.85, 0.9),
                                             (height_units, 0.9, 2.4, 1.7, 1.7)):
        if length is None or not math.isfinite(length) or length <= 0:
            continue
        best = min(_UNITS, key=lambda u: abs(math.log(length * u[1] / target)))
        if lo <= length * best[1] <= hi:
            return best[1]
        return fallback / length
    return 1.0


def parse_bvh(text: str, *, filename="<string>", scale: float | None = None,
              name: str | None = None, drop_tpose="auto") -> Motion:
    """Parses BVH text into a :class:`Motion` (see the module docstring for the rules).

    Args:
      text: the file's content.
      filename: the name used in error messages and ``Motion.source``.
      scale: metres per file unit; ``None`` infers it (:func:`infer_scale`).
      name: the motion's name (default: the file's stem).
      drop_tpose: ``"auto"``, ``True`` or ``False`` (cgspeed's artificial first frame).

    Returns:
      The motion: world positions ``float32[F, J, 3]`` in metres (End Sites included as
      ``<parent>_end`` joints), fps from ``Frame Time`` (snapped to a whole number within
      2e-4), and ``feet`` when a known leg convention is found.

    Raises:
      MotionFileError: malformed file (message names file and line).
      ValueError, TypeError: a bad ``scale`` or ``drop_tpose``.
    """
    from ._skeleton import find_feet, leg_length_of  # noqa: PLC0415  (import cycle)

    scale = check_scale(scale)
    drop_tpose = parse_bool_or_auto(drop_tpose)
    path = filename
    if not isinstance(text, str):
        raise TypeError(f"text: expected the BVH file's content as a str, got {type(text).__name__}")
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    lines = text.split("\n")
    joints, motion_at = _parse_hierarchy(lines, path)
    cols = []
    c = 0
    channel_names = []
    for j in joints:
        cols.append(list(range(c, c + len(j.channels))))
        c += len(j.channels)
        for kind, axis in j.channels:
            channel_names.append(f"{j.name} {'XYZ'[axis]}{'position' if kind == 'pos' else 'rotation'}")
    data, frame_time, _ = _parse_motion(lines, motion_at, c, path, channel_names)

    drop = _detect_tpose(data, joints, cols) if drop_tpose == "auto" else drop_tpose
    if drop:
        if data.shape[0] < 2:
            raise MotionFileError(path, None, "drop_tpose=True but the clip has a single frame")
        data = data[1:]

    n_f, n_j = data.shape[0], len(joints)
    offsets = np.array([j.offset for j in joints], np.float64)
    trans = np.broadcast_to(offsets, (n_f, n_j, 3)).copy()
    angles = np.zeros((n_f, n_j, 3), np.float64)
    axes = np.zeros((n_j, 3), np.int32)
    for ji, (j, jc) in enumerate(zip(joints, cols)):
        k = 0
        for (kind, axis), col in zip(j.channels, jc):
            if kind == "pos":
                trans[:, ji, axis] += data[:, col]
            else:
                angles[:, ji, k] = np.deg2rad(np.remainder(data[:, col], 360.0))
                axes[ji, k] = axis
                k += 1
    parents = tuple(j.parent for j in joints)
    pos = _fk.fk_euler(angles.astype(np.float32), axes, trans.astype(np.float32), parents)
    if not np.all(np.isfinite(pos)):
        raise MotionFileError(path, None, "forward kinematics produced non-finite positions")

    names = tuple(j.name for j in joints)
    parents_arr = np.asarray(parents, np.int32)
    try:
        feet = find_feet(names, parents_arr)
    except ValueError:
        feet = None
    if scale is None:
        leg = leg_length_of(pos, feet) if feet is not None else None
        rest = np.zeros((n_j, 3))
        for ji, p in enumerate(parents):
            rest[ji] = offsets[ji] + (rest[p] if p >= 0 else 0.0)
        scale = infer_scale(leg, float(np.ptp(rest[:, 1])))
    pos = (pos * np.float32(scale)).astype(np.float32)
    pos.setflags(write=False)
    parents_arr.setflags(write=False)
    rotations, rest = _rig_of(angles, axes, trans, offsets, scale, names, path)
    stem = os.path.splitext(os.path.basename(str(filename)))[0] if filename != "<string>" else "motion"
    return Motion(name=name if name is not None else stem, joint_names=names, parents=parents_arr,
                  positions=pos, fps=snap_fps(1.0 / frame_time), feet=feet,
                  source=None if filename == "<string>" else str(filename),
                  rotations=rotations, offsets=rest)


def _rig_of(angles, axes, trans, offsets, scale, names, path):
    """The rotation fields of a BVH motion: quaternions of the channels, offsets in metres.

    A joint other than the root whose position channels move makes its offset vary per
    frame, which a rig of fixed offsets cannot hold: then both fields are ``None`` (with a
    warning naming the joint), and the positions stay exact.
    """
    moving = np.ptp(trans[:, 1:], axis=0).max(axis=-1) if trans.shape[1] > 1 else np.zeros(0)
    if moving.size and moving.max() > 0:
        j = 1 + int(np.argmax(moving))
        warnings.warn(f"{path}: joint {names[j]!r} has moving position channels (by {moving.max():g} "
                      "file units); Motion.rotations and offsets are left out", stacklevel=3)
        return None, None
    q = _quat.quat_continuous(_quat.quat_from_euler(angles, axes), axis=0).astype(np.float32)
    rest = (np.concatenate([offsets[:1], trans[0, 1:]]) * scale).astype(np.float32)
    q.setflags(write=False)
    rest.setflags(write=False)
    return q, rest


def read_bvh(path, *, scale: float | None = None, name: str | None = None,
             drop_tpose="auto") -> Motion:
    """Reads a BVH file into a :class:`Motion` in metres, Y up.

    Args:
      path: the ``.bvh`` file.
      scale: metres per file unit; ``None`` infers it from the leg length (CMU files:
        0.05644; see the module docstring).
      name: the motion's name (default: the file's stem).
      drop_tpose: ``"auto"`` (drop cgspeed's artificial T-pose first frame when
        detected), ``True`` or ``False``.

    Returns:
      The :class:`Motion` (End Sites kept as ``<parent>_end`` joints).

    Raises:
      MotionFileError: a malformed file, naming the file, the line and the problem.
      OSError: the file cannot be read.
    """
    text = read_text(path)
    return parse_bvh(text, filename=str(path), scale=scale, name=name, drop_tpose=drop_tpose)

