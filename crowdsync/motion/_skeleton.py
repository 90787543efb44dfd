"""Skeleton conventions, leg length, mirroring and the normalized skeleton.

The normalized skeleton is the paper's morphology-independent representation: every
frame is expressed in its own *heading frame* (root yaw removed), horizontally relative
to the root, and divided by the leg length, so one clip drives characters of any size.

**Axes.** Y is up. In the heading frame ``+Z`` is forward and ``+X`` is the character's
left (the left hip is on ``+X``; a right-handed frame, as in the CMU rest pose). The
heading ``θ`` is the right-handed yaw about ``+Y`` that turns ``+Z`` onto the forward
direction, so a positive heading rate is a turn to the left.

**Heading.** Forward is the horizontal perpendicular of the hip axis: with ``a`` the
vector from the right hip (thigh joint) to the left hip, ``forward = a × up``. The pelvis
swings with every stride, so the per-frame forward vectors are smoothed with a Gaussian
of ``heading_smoothing`` seconds (default 0.25 s, about a quarter of a gait cycle; edges
use the nearest frame) before the angle is taken; it is then unwrapped, so heading rates
have no 2π jumps. Hips are used rather than a root orientation because a
:class:`~crowdsync.motion.Motion` holds positions only, and the hips are what every leg
convention has.

**Rotations.** When the motion has joint rotations (:class:`~crowdsync.motion.Motion`
``rotations``/``offsets``), the normalized clip keeps them: every joint's local rotation as
it is, the root's relative to the heading frame (``yaw(-θ) ⊗ q_root``), and the rest
offsets divided by the leg length. Placed with a root at ``(x, h·leg, z)`` and heading
``θ`` (root orientation ``yaw(θ) ⊗ q``), forward kinematics on offsets times the leg
length gives back the clip.

**Root motion.** ``root_velocity[f]`` and ``heading_rate[f]`` describe the interval from
frame ``f`` to ``f + 1`` (the last frame repeats the one before): the root's horizontal
displacement over that interval, expressed in the heading frame at the interval's
midpoint heading, in leg lengths per second, and the heading change in rad/s. Integrating
them with the midpoint rule (:func:`crowdsync.pose._positions.integrate_root`) at ``dt = 1/fps``
reproduces the clip's root path exactly.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Mapping, Sequence

import jax
import numpy as np

from .._geometry import quat as _quat
from .._geometry.rig import mirror_rotations, yaw_quat
from ._motion import FootJoints, Motion

ROLES = tuple(f.name for f in dataclasses.fields(FootJoints))
"""The :class:`FootJoints` fields: ``left_hip, left_knee, left_ankle, left_toe, right_...``."""

# (convention, left names (hip, knee, ankle, toe alternatives)); the right side is
# derived by the same substitution the mirror uses. Names are compared case-insensitively
# after dropping any namespace prefix ("mixamorig:", "Armature|").
_CONVENTIONS = (
    ("cmu_mb2 / Mixamo", ("LeftUpLeg", "LeftLeg", "LeftFoot", ("LeftToeBase", "LeftToe")),
     ("RightUpLeg", "RightLeg", "RightFoot", ("RightToeBase", "RightToe"))),
    ("cmu_max", ("LeftHip", "LeftKnee", "LeftAnkle", ("LeftToe", "LeftToeBase")),
     ("RightHip", "RightKnee", "RightAnkle", ("RightToe", "RightToeBase"))),
    ("cmu_daz", ("lThigh", "lShin", "lFoot", ("lToe", "lToes")),
     ("rThigh", "rShin", "rFoot", ("rToe", "rToes"))),
    ("asf", ("lfemur", "ltibia", "lfoot", ("ltoes",)),
     ("rfemur", "rtibia", "rfoot", ("rtoes",))),
    ("smpl", ("L_Hip", "L_Knee", "L_Ankle", ("L_Foot", "L_Toe")),
     ("R_Hip", "R_Knee", "R_Ankle", ("R_Foot", "R_Toe"))),
    ("smpl lower-case / common", ("left_hip", "left_knee", "left_ankle", ("left_foot", "left_toe")),
     ("right_hip", "right_knee", "right_ankle", ("right_foot", "right_toe"))),
    ("unity humanoid", ("LeftUpperLeg", "LeftLowerLeg", "LeftFoot", ("LeftToes",)),
     ("RightUpperLeg", "RightLowerLeg", "RightFoot", ("RightToes",))),
)


def _base(name: str) -> str:
    return re.split(r"[:|]", name)[-1]


def _key(name: str) -> str:
    return _base(name).lower()


def _is_ancestor(parents, a: int, b: int) -> bool:
    """Whether joint ``a`` is a strict ancestor of ``b``."""
    p = int(parents[b])
    while p >= 0:
        if p == a:
            return True
        p = int(parents[p])
    return False


def _toe_fallback(names, parents, ankle: int) -> int:
    """A toe for a foot without a toe joint: the ankle's End Site (its only child)."""
    kids = [j for j, p in enumerate(parents) if int(p) == ankle]
    ends = [j for j in kids if _key(names[j]).endswith("end") or "toe" in _key(names[j])]
    if ends:
        return ends[0]
    if len(kids) == 1:
        return kids[0]
    return -1


def find_feet(joint_names: Sequence[str], parents, override: Mapping[str, object] | None = None
              ) -> FootJoints:
    """Finds the hip, knee, ankle and toe joints of both legs by name.

    Recognized conventions (case-insensitive, namespace prefixes like ``mixamorig:``
    ignored): cgspeed mb2 and Mixamo (``LeftUpLeg LeftLeg LeftFoot LeftToeBase``),
    cgspeed 3dsMax (``LeftHip LeftKnee LeftAnkle LeftToe``), cgspeed Daz (``lThigh lShin
    lFoot``, the toe being the foot's End Site), ASF (``lfemur ltibia lfoot ltoes``),
    SMPL (``L_Hip L_Knee L_Ankle L_Foot``; ``left_hip ... left_foot``), Unity humanoid
    (``LeftUpperLeg LeftLowerLeg LeftFoot LeftToes``) and the common joint set of
    :func:`crowdsync.pose._positions.common_joints` (``left_hip ... left_toe``). A convention
    matches when all six leg joints exist and each leg is a chain (hip above knee above
    ankle). Without a toe joint, the ankle's End Site child is the toe; with neither, ``-1``.

    Args:
      joint_names: ``J`` names.
      parents: ``int[J]`` parent table.
      override: optional ``{role: joint name or index}`` with roles among
        ``left_hip left_knee left_ankle left_toe right_...``; applied over what is found
        (``-1`` removes a toe).

    Returns:
      The :class:`FootJoints`.

    Raises:
      ValueError: when no convention matches and the override does not complete the
        legs (the message names the missing joints), or on a bad override.
    """
    names = [str(n) for n in joint_names]
    parents = np.asarray(parents)
    if parents.shape != (len(names),):
        raise ValueError(f"parents: expected shape ({len(names)},), got {parents.shape}")
    index: dict[str, int] = {}
    for j, n in enumerate(names):
        index.setdefault(_key(n), j)
    found = None
    closest = None
    for conv, left, right in _CONVENTIONS:
        got = {}
        missing = []
        for side, spec in (("left", left), ("right", right)):
            for role, nm in zip(("hip", "knee", "ankle"), spec[:3]):
                j = index.get(nm.lower(), -1)
                got[f"{side}_{role}"] = j
                if j < 0:
                    missing.append(nm)
            toe = next((index[t.lower()] for t in spec[3] if t.lower() in index), -1)
            got[f"{side}_toe"] = toe
        if missing:
            if closest is None or len(missing) < closest[0]:
                closest = (len(missing), f"closest convention {conv!r} lacks {', '.join(missing)}")
            continue
        chain_ok = all(
            _is_ancestor(parents, got[f"{s}_hip"], got[f"{s}_knee"])
            and _is_ancestor(parents, got[f"{s}_knee"], got[f"{s}_ankle"]) for s in ("left", "right"))
        if not chain_ok:
            closest = (0, f"convention {conv!r} has the names, but its hip, knee and ankle "
                          "do not form a chain in the hierarchy")
            continue
        for s in ("left", "right"):
            if got[f"{s}_toe"] < 0:
                got[f"{s}_toe"] = _toe_fallback(names, parents, got[f"{s}_ankle"])
        found = got
        break
    roles = found if found is not None else {r: -1 for r in ROLES}
    if override:
        for role, value in dict(override).items():
            if role not in ROLES:
                raise ValueError(f"override: unknown role {role!r} (roles: {', '.join(ROLES)})")
            if isinstance(value, str):
                if value not in names:
                    raise ValueError(f"override[{role!r}]: unknown joint {value!r}")
                roles[role] = names.index(value)
            elif isinstance(value, (int, np.integer)) and not isinstance(value, bool):
                if not -1 <= int(value) < len(names):
                    raise ValueError(f"override[{role!r}]: joint index {int(value)} not in [-1, {len(names)})")
                roles[role] = int(value)
            else:
                raise TypeError(f"override[{role!r}]: expected a joint name or index, got {value!r}")
    missing_roles = [r for r in ROLES if not r.endswith("toe") and roles[r] < 0]
    if missing_roles:
        detail = ""
        if closest is not None and found is None:
            detail = f"; {closest[1]}"
        shown = ", ".join(names[:40]) + (" ..." if len(names) > 40 else "")
        raise ValueError(
            f"find_feet: no leg joints for {', '.join(missing_roles)}{detail}. Joints: {shown}. "
            "Pass override={'left_hip': name, ...} to name them.")
    return FootJoints(**{r: int(roles[r]) for r in ROLES})


def leg_length_of(positions: np.ndarray, feet: FootJoints, frames: int = 10) -> float:
    """Mean over both legs of ``|hip - knee| + |knee - ankle|`` over the first ``frames`` frames.

    Args:
      positions: ``float[F, J, 3]`` joint positions (any unit; the result is in it).
      feet: the leg joints.
      frames: how many leading frames to average over.

    Returns:
      The leg length.
    """
    p = np.asarray(positions[:max(1, frames)], np.float64)
    total = 0.0
    for s in ("left", "right"):
        h, k, a = (getattr(feet, f"{s}_{r}") for r in ("hip", "knee", "ankle"))
        total += np.mean(np.linalg.norm(p[:, h] - p[:, k], axis=-1)
                         + np.linalg.norm(p[:, k] - p[:, a], axis=-1))
    return float(total / 2.0)


def _feet_of(motion: Motion, feet: FootJoints | None) -> FootJoints:
    if feet is not None:
        return feet
    if motion.feet is not None:
        return motion.feet
    return find_feet(motion.joint_names, motion.parents)


def leg_length(motion: Motion, feet: FootJoints | None = None) -> float:
    """The motion's leg length in metres (hip-knee-ankle, mean of both legs, first 10 frames).

    Raises:
      ValueError: if the legs cannot be found (see :func:`find_feet`).
    """
    return leg_length_of(motion.positions, _feet_of(motion, feet))


# --- mirroring -------------------------------------------------------------------------

_SWAPS = tuple((re.compile(a), b) for a, b in (
    ("Left", "Right"), ("Right", "Left"), ("left", "right"), ("right", "left"),
    ("LEFT", "RIGHT"), ("RIGHT", "LEFT"),
    (r"^L(?=[A-Z_])", "R"), (r"^R(?=[A-Z_])", "L"),
    (r"^l(?=[A-Za-z_])", "r"), (r"^r(?=[A-Za-z_])", "l"),
    (r"_l$", "_r"), (r"_r$", "_l"), (r"_L$", "_R"), (r"_R$", "_L"),
    (r"\.L$", ".R"), (r"\.R$", ".L"), (r"\.l$", ".r"), (r"\.r$", ".l"),
))


def _swapped_names(name: str) -> list[str]:
    """Candidate names of the mirror partner of ``name`` (namespace prefix kept)."""
    ns, sep, base = name.rpartition(":")
    out = []
    for pat, rep in _SWAPS:
        cand = pat.sub(rep, base)
        if cand != base:
            out.append(ns + sep + cand)
    return out


def mirror_permutation(joint_names: Sequence[str], parents, feet: FootJoints | None = None
                       ) -> np.ndarray:
    """The left↔right joint permutation of a skeleton.

    Pairs come from ``feet`` (hip, knee, ankle, toe of each side) and from name patterns
    (``Left``/``Right``, ``L``/``R`` or ``l``/``r`` prefixes as in ``LHipJoint``,
    ``lThigh``, ``lfemur``, ``L_Hip``; ``_l``/``_r`` and ``.L``/``.R`` suffixes), applied
    after any namespace prefix. Unpaired joints map to themselves.

    Returns:
      ``int32[J]`` ``perm`` with ``perm[perm] == arange(J)``.

    Raises:
      ValueError: if the pairing is not symmetric or does not respect the hierarchy.
    """
    names = [str(n) for n in joint_names]
    parents = np.asarray(parents)
    where = {n: j for j, n in enumerate(names)}
    perm = np.arange(len(names), dtype=np.int32)
    fixed = set()
    if feet is not None:
        for r in ("hip", "knee", "ankle", "toe"):
            a, b = getattr(feet, f"left_{r}"), getattr(feet, f"right_{r}")
            if a >= 0 and b >= 0:
                perm[a], perm[b] = b, a
                fixed.update((a, b))
    for j, n in enumerate(names):
        if j in fixed:
            continue
        for cand in _swapped_names(n):
            k = where.get(cand)
            if k is not None and k != j and k not in fixed:
                perm[j] = k
                break
    bad = np.flatnonzero(perm[perm] != np.arange(len(names)))
    if bad.size:
        j = int(bad[0])
        raise ValueError(f"mirror: joint {names[j]!r} pairs with {names[perm[j]]!r}, which does not pair back")
    for j in range(len(names)):
        pj, pm = int(parents[j]), int(parents[perm[j]])
        if (pj < 0) != (pm < 0) or (pj >= 0 and perm[pj] != pm):
            raise ValueError(
                f"mirror: joints {names[j]!r} and {names[perm[j]]!r} pair, but their parents do not")
    return perm


def mirror_motion(motion: Motion, name: str | None = None) -> Motion:
    """The motion mirrored through the world plane ``x = 0``, left and right joints swapped.

    Joint names, parents and ``feet`` stay as they are: the joint called ``LeftFoot``
    now carries the mirror image of the right foot, which is a left foot.
    """
    perm = mirror_permutation(motion.joint_names, motion.parents, motion.feet)
    pos = np.array(motion.positions[:, perm], np.float32)
    pos[..., 0] *= -1.0
    pos.setflags(write=False)
    rot = off = None
    if motion.rotations is not None:
        rot, off = mirror_rotations(motion.rotations, motion.offsets, perm)
    return Motion(name=name or f"{motion.name}_mirror", joint_names=motion.joint_names,
                  parents=motion.parents, positions=pos, fps=motion.fps, feet=motion.feet,
                  source=motion.source, rotations=rot, offsets=off)


# --- normalized skeleton ----------------------------------------------------------------

def _gaussian_smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Smooths ``float[F, ...]`` along frames with a Gaussian of ``sigma`` frames (edge padding)."""
    if sigma <= 0 or x.shape[0] < 2:
        return x
    r = int(np.ceil(3 * sigma))
    t = np.arange(-r, r + 1, dtype=np.float64)
    w = np.exp(-0.5 * (t / sigma) ** 2)
    w /= w.sum()
    pad = np.concatenate([np.repeat(x[:1], r, 0), x, np.repeat(x[-1:], r, 0)])
    out = np.zeros_like(x, dtype=np.float64)
    for k in range(2 * r + 1):  # loop over the kernel taps, not over frames
        out += w[k] * pad[k:k + x.shape[0]]
    return out


def heading_of(motion: Motion, *, feet: FootJoints | None = None,
               heading_smoothing: float = 0.25) -> np.ndarray:
    """Smoothed, unwrapped heading per frame (see the module docstring).

    Returns:
      ``float64[F]`` radians; ``θ`` turns ``+Z`` onto the forward direction about ``+Y``.
    """
    feet = _feet_of(motion, feet)
    if not (isinstance(heading_smoothing, (int, float)) and np.isfinite(heading_smoothing)
            and heading_smoothing >= 0):
        raise ValueError(f"heading_smoothing: expected seconds >= 0, got {heading_smoothing!r}")
    p = np.asarray(motion.positions, np.float64)
    a = p[:, feet.left_hip] - p[:, feet.right_hip]
    fwd = np.stack([-a[:, 2], a[:, 0]], -1)  # (x, z) of a × up
    n = np.linalg.norm(fwd, axis=-1, keepdims=True)
    unit = fwd / np.where(n > 0, n, 1.0)
    sm = _gaussian_smooth(unit, heading_smoothing * motion.fps)
    weak = np.linalg.norm(sm, axis=-1) < 1e-3
    sm[weak] = unit[weak]
    return np.unwrap(np.arctan2(sm[:, 0], sm[:, 1]))


def _yaw(xz: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Rotates ``(x, z)`` vectors by the yaw ``θ`` (``+Z`` goes to ``(sin θ, cos θ)``)."""
    c, s = np.cos(theta), np.sin(theta)
    x, z = xz[..., 0], xz[..., 1]
    return np.stack([x * c + z * s, -x * s + z * c], -1)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True, eq=False)
class NormalizedMotion:
    """A clip in the morphology-independent normalized skeleton.

    Attributes:
      local: ``float32[F, J, 3]`` joint positions in each frame's heading frame: ``x``
        (left) and ``z`` (forward) relative to the root, ``y`` the height above the
        floor (``y = 0``); all divided by the leg length.
      root_velocity: ``float32[F, 2]`` horizontal root velocity ``(x, z)`` in the
        heading frame over frame ``f → f + 1``, leg lengths per second.
      heading_rate: ``float32[F]`` heading change over ``f → f + 1`` in rad/s (positive:
        turning left).
      leg_length: the source's leg length in metres.
      fps: frames per second.
      joint_names: ``J`` names.
      parents: ``J`` parent indices (``-1`` for the root), a tuple.
      feet: the leg and foot joints.
      name: the clip's name.
      rotations: ``float32[F, J, 4]`` or ``None`` (when the motion has no rotations):
        local joint rotations ``(x, y, z, w)`` as in :class:`~crowdsync.motion.Motion`, except
        the root's, which is relative to the frame's heading frame (``yaw(-θ) ⊗ q_root``).
        The root's normalized position is ``local[:, root]`` = ``(0, height, 0)``.
      offsets: ``float32[J, 3]`` or ``None``: the rest offsets divided by the leg length.
    """

    local: np.ndarray
    root_velocity: np.ndarray
    heading_rate: np.ndarray
    leg_length: float = dataclasses.field(metadata=dict(static=True))
    fps: float = dataclasses.field(metadata=dict(static=True))
    joint_names: tuple[str, ...] = dataclasses.field(metadata=dict(static=True))
    parents: tuple[int, ...] = dataclasses.field(metadata=dict(static=True))
    feet: FootJoints = dataclasses.field(metadata=dict(static=True))
    name: str = dataclasses.field(default="", metadata=dict(static=True))
    rotations: np.ndarray | None = None
    offsets: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.local.shape[0])

    @property
    def num_joints(self) -> int:
        return int(self.local.shape[1])

    @property
    def root(self) -> int:
        """Index of the root joint."""
        return self.parents.index(-1)

    def mirrored(self) -> "NormalizedMotion":
        """Left↔right mirror: joints swapped by name pairing, lateral axis and turns negated."""
        perm = mirror_permutation(self.joint_names, self.parents, self.feet)
        local = np.array(self.local[:, perm], np.float32)
        local[..., 0] *= -1.0
        vel = np.array(self.root_velocity, np.float32)
        vel[..., 0] *= -1.0
        rate = -np.asarray(self.heading_rate, np.float32)
        rot = off = None
        if self.rotations is not None:
            rot, off = (_ro(x) for x in mirror_rotations(self.rotations, self.offsets, perm))
        return dataclasses.replace(self, local=_ro(local), root_velocity=_ro(vel), heading_rate=_ro(rate),
                                   name=f"{self.name}_mirror", rotations=rot, offsets=off)


def _ro(x: np.ndarray) -> np.ndarray:
    x.setflags(write=False)
    return x


def normalize(motion: Motion, *, feet: FootJoints | None = None,
              heading_smoothing: float = 0.25) -> NormalizedMotion:
    """Expresses a motion in the normalized skeleton.

    Args:
      motion: world positions in metres.
      feet: the leg joints (default: ``motion.feet``, else :func:`find_feet`).
      heading_smoothing: Gaussian smoothing of the hip heading, in seconds (0: none).

    Returns:
      The :class:`NormalizedMotion`; invariant to a yaw rotation and a translation of
      the input in the ground plane and to a uniform scaling.

    Raises:
      ValueError: legs not found, or a zero leg length.
    """
    feet = _feet_of(motion, feet)
    leg = leg_length_of(motion.positions, feet)
    if not (np.isfinite(leg) and leg > 0):
        raise ValueError(f"normalize: leg length of {motion.name!r} is {leg!r}; it must be > 0")
    theta = heading_of(motion, feet=feet, heading_smoothing=heading_smoothing)
    p = np.asarray(motion.positions, np.float64)
    parents = tuple(int(x) for x in np.asarray(motion.parents))
    root = parents.index(-1)
    rel = p[..., [0, 2]] - p[:, root:root + 1, [0, 2]]
    loc_xz = _yaw(rel, -theta[:, None])
    local = np.stack([loc_xz[..., 0], p[..., 1], loc_xz[..., 1]], -1) / leg
    f = p.shape[0]
    if f >= 2:
        d = p[1:, root, :][:, [0, 2]] - p[:-1, root, :][:, [0, 2]]
        mid = 0.5 * (theta[1:] + theta[:-1])
        vel = _yaw(d, -mid) * (motion.fps / leg)
        rate = np.diff(theta) * motion.fps
        vel = np.concatenate([vel, vel[-1:]])
        rate = np.concatenate([rate, rate[-1:]])
    else:
        vel = np.zeros((f, 2))
        rate = np.zeros((f,))
    rot = off = None
    if motion.rotations is not None:
        q = np.array(motion.rotations, np.float64)
        q[:, root] = _quat.quat_multiply(yaw_quat(-theta), q[:, root])
        rot = _ro(_quat.quat_continuous(q, axis=0).astype(np.float32))
        off = _ro((np.asarray(motion.offsets, np.float64) / leg).astype(np.float32))
    return NormalizedMotion(
        local=_ro(local.astype(np.float32)), root_velocity=_ro(vel.astype(np.float32)),
        heading_rate=_ro(rate.astype(np.float32)), leg_length=float(leg), fps=float(motion.fps),
        joint_names=tuple(motion.joint_names), parents=parents, feet=feet, name=motion.name,
        rotations=rot, offsets=off)
