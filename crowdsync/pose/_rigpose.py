"""The pose stage in rotations: a crowd frame to world joint positions, bone lengths exact.

Each character's pose is built from its crowd :class:`~crowdsync.Frame`: every playing
slot's clip is sampled at its ``motion_time`` and the neutral clip at ``neutral_time``;
the local joint rotations (the root's relative to the heading frame) are blended with
the normalized weights (the slots' ``weight`` and the ``neutral`` weight), the root
height is blended linearly, and the root moves with the blended root velocity turned by
the blended heading rate, each slot's scaled by its motion-time speed ``dτ/dt`` (a clip
played at half speed moves its root at half speed), or follows root positions and headings
given per character (from a crowd simulator). Forward kinematics on the skeleton's rest offsets
times the character's leg length then gives world positions in metres: every bone has
exactly its rest length, whatever the blend (a blend of positions shortens bones where the
blended clips disagree; ``benchmarks/bone_lengths.py`` measures by how much).

**Sampling and blending.** Between two frames of a clip the rotation is interpolated
linearly in the blend weights (cyclic clips wrap, others clamp).
By default the frame interpolation is folded into the blend: each slot contributes its
two frames with weights ``w (1 - f)`` and ``w f`` to one
:func:`~crowdsync._geometry.quat.quat_blend` per joint (hemisphere-aligned normalized sum and
``refine`` Markley power steps); ``slerp=True`` interpolates each slot's frames with
slerp first. Measured on the built-in walk → run at 60 fps (6 request
times): the two differ by at most 6.5e-4 rad in any joint rotation and 0.3 mm in any
joint position; ``refine=0`` differs from the exact eigenvector average by up to 2.6e-2
rad and 16 mm, ``refine=1`` by 2.3e-3 rad and 1.9 mm (each power step costs about a
fifth of the kernel for 10 000 characters: ``benchmarks/pose_stage.py``).

**Online state.** The root integration and the motion-time speeds need the previous
frame: a :class:`PoseState` per character (its root, heading, and the clips and motion
times of the last frame). A slot's speed is the increment of its motion time since the
last frame (a cyclic clip's wrap removed) over ``dt``; on the frame a clip starts in a
slot, the character's ``rate``.

**The compiled CPU stage.** On the CPU (``backend="auto"``, where the crowd's compiled
frame is built) a frame is posed by one C++ custom call instead
(``crowdsync/_engine/fast/pose.cc``): the same sampling, blend with its refinement, root and
FK, fused per character, so no gathered sample is ever stored; it agrees with the JAX
stages to float32 rounding (``tests/test_pose_kernel.py`` states the tolerances) and
differentiates through them. ``slerp=True``, accelerators and ``backend="xla"`` run the JAX
stages, which stay the reference.

Everything else is pure JAX: one jitted call poses a crowd frame, :func:`pose_frames` scans a
whole timeline. The crowd kernel is written batch-first over the characters (no ``vmap``),
in named stages: *sample* (weights, speeds, and each clip's two frames gathered as
``[N, 4, J]`` blocks of :attr:`RigLibrary.table`, which stores every (clip, frame) with
its next frame as one contiguous row, quaternion components first and joints in depth
order), *blend* (the samples in a fixed loop, one pass over them per step), *root*, *FK*
(one batched quaternion product per depth level, no rotation matrices until the output)
and *output* (back to the skeleton's joint order). It gives the per-character ``vmap`` of
:func:`~crowdsync._geometry.quat.quat_blend` and matrix FK that it replaced to float32
rounding (``tests/test_rigpose.py``) for about a third of the CPU time at 10 000
characters (``benchmarks/pose_stage.py``, where both are timed side by side).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .._engine import fast as _fast
from .._engine.clips import ClipLibrary
from .._geometry import fk as _fk
from .._geometry import quat as Q
from .._geometry.rig import local_rotations_from_positions, yaw_quat
from ..motion import FootJoints, NormalizedMotion
from ._positions import COMMON_FEET, COMMON_PARENTS, common_joints, frame_weights, integrate_root, lerp


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RigLibrary:
    """Normalized clips as rotations, padded into shared arrays (``C`` rows, ``Fmax`` frames).

    Row ``c`` holds the clip with id ``c`` of the :class:`~crowdsync.ClipLibrary` it was
    built from (rows past its clips: a one-frame rest pose), so ``Frame.clip`` indexes it.

    Attributes:
      rotations: ``float32[C, Fmax, J, 4]`` local rotations ``(x, y, z, w)``, the root's
        relative to the heading frame (padded with each clip's last frame).
      root_height: ``float32[C, Fmax]`` root height in leg lengths.
      root_velocity: ``float32[C, Fmax, 2]`` horizontal root velocity in the heading
        frame, leg lengths per second.
      heading_rate: ``float32[C, Fmax]`` rad/s.
      num_frames: ``int32[C]``.
      fps: ``float32[C]``.
      cyclic: ``bool[C]``.
      offsets: ``float32[J, 3]`` the skeleton's rest offsets in leg lengths.
      neutral: ``int32[]`` id of the neutral clip (-1: none).
      table: ``float32[C * Fmax, 2, 4, J]`` the rotations as the crowd kernel samples them:
        one contiguous row per (clip, frame) holding that frame and the next one the
        interpolation reads (cyclic clips wrap, others clamp), components first, joints in
        depth order (``order``), so one row gather fetches both frames of a sample.
      root_table: ``float32[C * Fmax, 2, 4]`` the same pairs of root height, root velocity
        (2) and heading rate.
      offsets_ordered: ``float32[3, J]`` the rest offsets, joints in depth order.
      leg_length: the skeleton's leg length in metres (the default scale), static.
      parents, joint_names, feet: the skeleton (static).
      order: the joints in depth order (roots first, then each depth level), static;
        ``unorder`` its inverse, ``level_spans`` each level's ``(start, stop)`` in that
        order and ``level_parents`` each joint's parent within the level before.
    """

    rotations: jax.Array
    root_height: jax.Array
    root_velocity: jax.Array
    heading_rate: jax.Array
    num_frames: jax.Array
    fps: jax.Array
    cyclic: jax.Array
    offsets: jax.Array
    neutral: jax.Array
    table: jax.Array
    root_table: jax.Array
    offsets_ordered: jax.Array
    leg_length: float = dataclasses.field(metadata=dict(static=True))
    parents: tuple[int, ...] = dataclasses.field(metadata=dict(static=True))
    joint_names: tuple[str, ...] = dataclasses.field(metadata=dict(static=True))
    feet: FootJoints = dataclasses.field(metadata=dict(static=True))
    order: tuple[int, ...] = dataclasses.field(metadata=dict(static=True))
    unorder: tuple[int, ...] = dataclasses.field(metadata=dict(static=True))
    level_spans: tuple[tuple[int, int], ...] = dataclasses.field(metadata=dict(static=True))
    level_parents: tuple[tuple[int, ...], ...] = dataclasses.field(metadata=dict(static=True))

    @property
    def root(self) -> int:
        return self.parents.index(-1)

    @property
    def num_joints(self) -> int:
        return len(self.parents)


def make_rig_library(library, *, skeleton: str | int | None = None, common: bool = False) -> RigLibrary:
    """Builds the :class:`RigLibrary` of a :class:`~crowdsync.ClipLibrary` (host-side).

    Args:
      library: the clips; each clip's ``poses`` must be a
        :class:`~crowdsync.motion.NormalizedMotion` with rotations (clips made from BVH, ASF/AMC
        or the built-in generator have them), all on one skeleton (the same joint names),
        unless ``common``.
      skeleton: the clip (name or id) whose rest offsets and leg length the characters
        get; default the neutral clip, else clip 0. Other clips' rotations are played on
        that skeleton.
      common: play clips of any skeletons together on the common leg joint set
        (:data:`crowdsync.pose.COMMON_JOINTS`: root, then hip, knee, ankle and toe of each
        leg). Every clip is reduced to those joints, its rotations are fitted to its own
        joint positions on the ``skeleton`` clip's bones (that clip's bone vectors at its
        first frame are the rest offsets), and its heights are raised by how much lower
        its hips hang below its root than that skeleton's do (median over frames), so a
        clip of another subject keeps its feet at the floor's height; its other proportions
        (thigh against shin, hip width) become the skeleton's, as on any rig that plays one
        subject's rotations on another.

    Raises:
      ValueError: a clip without rotations (and not ``common``), on another skeleton, or an
        unknown ``skeleton``.
    """
    if not isinstance(library, ClipLibrary):
        raise TypeError(f"library: expected a crowdsync.ClipLibrary, got {type(library).__name__}")
    clips = library.clips
    if not clips:
        raise ValueError("library: expected at least one clip, got none")
    if common:
        return make_rig_library(_common_library(library, skeleton), skeleton=skeleton)
    for i, c in enumerate(clips):
        n = c.poses
        if not isinstance(n, NormalizedMotion):
            raise ValueError(f"library clip {c.name!r}: poses: expected a NormalizedMotion, got {type(n).__name__}")
        if n.rotations is None:
            raise ValueError(f"library clip {c.name!r}: poses.rotations: expected local rotations, got None "
                             "(normalize a Motion that has rotations; common_joints() drops them)")
        if n.joint_names != clips[0].poses.joint_names:
            raise ValueError(f"library clip {c.name!r}: joints differ from clip {clips[0].name!r} "
                             f"({n.num_joints} vs {clips[0].poses.num_joints}); one skeleton per rig library")
    if skeleton is None:
        ref = library.neutral if library.neutral >= 0 else 0
    else:
        ref = library.index(skeleton)
    base = clips[ref].poses
    cap = library.capacity
    fmax = max(c.poses.num_frames for c in clips)
    j = base.num_joints

    def pad(x):
        x = np.asarray(x, np.float32)
        return np.concatenate([x, np.repeat(x[-1:], fmax - x.shape[0], 0)])

    rot = np.zeros((cap, fmax, j, 4), np.float32)
    rot[..., 3] = 1.0
    height = np.zeros((cap, fmax), np.float32)
    vel = np.zeros((cap, fmax, 2), np.float32)
    rate = np.zeros((cap, fmax), np.float32)
    nf = np.ones((cap,), np.int32)
    fps = np.ones((cap,), np.float32)
    cyc = np.zeros((cap,), bool)
    height[len(clips):] = float(base.offsets[base.root, 1])
    for i, c in enumerate(clips):
        n = c.poses
        rot[i] = pad(n.rotations)
        height[i] = pad(np.asarray(n.local)[:, n.root, 1])
        vel[i] = pad(n.root_velocity)
        rate[i] = pad(n.heading_rate)
        nf[i], fps[i], cyc[i] = n.num_frames, n.fps, c.cyclic
    levels = _fk.depth_levels(base.parents)
    order = [jj for lv in levels for jj in lv]
    unorder = [order.index(jj) for jj in range(j)]
    spans, level_parents, start = [], [], 0
    for d, lv in enumerate(levels):
        spans.append((start, start + len(lv)))
        if d:
            prev = levels[d - 1]
            level_parents.append(tuple(prev.index(int(base.parents[jj])) for jj in lv))
        else:
            level_parents.append(())
        start += len(lv)
    # Each row pairs a frame with the next one the interpolation reads (cyclic clips wrap,
    # others clamp; the rows past a clip's end repeat its last frame).
    nxt = np.zeros((cap, fmax), np.int64)
    for i in range(cap):
        f = np.arange(fmax)
        nxt[i] = np.where(f >= nf[i], f, (f + 1) % nf[i] if cyc[i] else np.minimum(f + 1, nf[i] - 1))
    rows = np.swapaxes(rot[:, :, order], 2, 3)                                                  # [C, F, 4, J]
    pair = np.stack([rows, np.take_along_axis(rows, nxt[:, :, None, None], 1)], 2)             # [C, F, 2, 4, J]
    table = np.ascontiguousarray(pair.reshape(cap * fmax, 2, 4, j))
    chan = np.stack([height, vel[..., 0], vel[..., 1], rate], -1)                              # [C, F, 4]
    root_table = np.ascontiguousarray(np.stack([chan, np.take_along_axis(chan, nxt[:, :, None], 1)], 2)
                                      .reshape(cap * fmax, 2, 4))
    offsets = np.asarray(base.offsets, np.float32)
    return RigLibrary(
        rotations=jnp.asarray(rot), root_height=jnp.asarray(height), root_velocity=jnp.asarray(vel),
        heading_rate=jnp.asarray(rate), num_frames=jnp.asarray(nf), fps=jnp.asarray(fps),
        cyclic=jnp.asarray(cyc), offsets=jnp.asarray(offsets),
        neutral=jnp.asarray(library.neutral, jnp.int32), table=jnp.asarray(table),
        root_table=jnp.asarray(root_table, jnp.float32),
        offsets_ordered=jnp.asarray(np.ascontiguousarray(offsets[order].T)), leg_length=float(base.leg_length),
        parents=tuple(int(p) for p in base.parents), joint_names=tuple(base.joint_names), feet=base.feet,
        order=tuple(order), unorder=tuple(unorder), level_spans=tuple(spans), level_parents=tuple(level_parents))


def _common_library(library, skeleton):
    """The library's clips on the common joint set with rotations fitted on one skeleton
    (:func:`make_rig_library` with ``common``)."""
    for c in library.clips:
        if not isinstance(c.poses, NormalizedMotion):
            raise ValueError(f"library clip {c.name!r}: poses: expected a NormalizedMotion, got "
                             f"{type(c.poses).__name__}")
    ref_id = (library.neutral if library.neutral >= 0 else 0) if skeleton is None else library.index(skeleton)
    parents = np.asarray(COMMON_PARENTS)
    hips = [COMMON_FEET.left_hip, COMMON_FEET.right_hip]
    reduced = {}
    for c in library.clips:   # clips that share their poses (rotated copies of a cycle) are fitted once
        if id(c.poses) not in reduced:
            reduced[id(c.poses)] = common_joints(c.poses)

    def drop(n):
        loc = np.asarray(n.local, np.float64)
        return float(np.median(loc[:, 0, 1] - loc[:, hips, 1].mean(1)))

    ref = reduced[id(library.clips[ref_id].poses)]
    first = np.asarray(ref.local[0], np.float64)
    offsets = first - first[np.maximum(parents, 0)]
    offsets[parents < 0] = first[parents < 0]
    ref_drop = drop(ref)
    fitted = {}
    for key, n in reduced.items():
        loc = np.array(n.local, np.float64)
        loc[..., 1] += ref_drop - drop(n)
        rot = local_rotations_from_positions(loc, COMMON_PARENTS, offsets)
        fitted[key] = dataclasses.replace(n, local=loc.astype(np.float32), rotations=rot,
                                          offsets=offsets.astype(np.float32))
    out = [dataclasses.replace(c, poses=fitted[id(c.poses)]) for c in library.clips]
    neutral = library.clips[library.neutral].name if library.neutral >= 0 else None
    return ClipLibrary(out, capacity=library.capacity, neutral=neutral)


class PoseState(NamedTuple):
    """What the pose stage keeps between frames (leading ``N`` in a crowd).

    Attributes:
      root_xz: ``float32[2]`` the root's position in the ground plane (metres) for the
        next frame.
      heading: ``float32[]`` radians (``+Z`` turned by it is forward).
      clip: ``int32[A]`` each slot's clip at the last frame (-1: none).
      motion_time: ``float32[A]`` each slot's motion time at the last frame.
      neutral_time: ``float32[]`` the neutral clip's motion time at the last frame.
      started: ``bool[]`` whether a frame has been posed (the last-frame fields hold).
    """

    root_xz: jax.Array
    heading: jax.Array
    clip: jax.Array
    motion_time: jax.Array
    neutral_time: jax.Array
    started: jax.Array


def init_pose_state(slots: int, n: int | None = None, *, root_xz=None, heading=None) -> PoseState:
    """A fresh :class:`PoseState` for ``n`` characters (``None``: one, no leading axis).

    Args:
      slots: ``A``, the crowd's action slots.
      n: number of characters.
      root_xz: ``float[N, 2]`` (or ``[2]``) starting root positions, metres (default 0).
      heading: ``float[N]`` (or ``[]``) starting headings, radians (default 0).
    """
    if isinstance(slots, bool) or not isinstance(slots, (int, np.integer)) or slots < 1:
        raise ValueError(f"slots: expected an integer >= 1, got {slots!r}")
    lead = () if n is None else (int(n),)
    xz = jnp.broadcast_to(jnp.asarray(0.0 if root_xz is None else root_xz, jnp.float32), lead + (2,))
    th = jnp.broadcast_to(jnp.asarray(0.0 if heading is None else heading, jnp.float32), lead)
    return PoseState(root_xz=xz, heading=th, clip=jnp.full(lead + (slots,), -1, jnp.int32),
                     motion_time=jnp.zeros(lead + (slots,), jnp.float32),
                     neutral_time=jnp.zeros(lead, jnp.float32), started=jnp.zeros(lead, bool))


class RigPose(NamedTuple):
    """Posed characters (leading ``N`` in a crowd, ``[F, N]`` from :func:`pose_frames`).

    Attributes:
      positions: ``float32[J, 3]`` world joint positions in metres, Y up.
      rotations: ``float32[J, 4]`` local rotations ``(x, y, z, w)`` on the rig's skeleton,
        the root's in the world (what a BVH or glTF exporter writes).
      orientations: ``float32[J, 3, 3]`` world rotation of every joint's frame.
      root_xz: ``float32[2]`` the root's ground position used for this pose.
      heading: ``float32[]`` the heading used for this pose (radians).
    """

    positions: jax.Array
    rotations: jax.Array
    orientations: jax.Array
    root_xz: jax.Array
    heading: jax.Array


def _speeds(rig, ids, taus, prev_ids, prev_taus, same, dt, rate):
    """Motion-time speed of each sampled clip from the last frame's motion time (wrap removed)."""
    take = lambda x: jnp.take(x, ids, mode="clip")  # noqa: E731
    period = jnp.where(take(rig.cyclic), take(rig.num_frames).astype(jnp.float32) / take(rig.fps), jnp.inf)
    d = taus - prev_taus
    same = same & (ids == prev_ids)
    d = jnp.where(same & (d < -0.5 * period), d + period, d)
    # A clip restarted in its slot, or the neutral clock reset, jumps back for one frame:
    # clamped as the demo's motion_speed does, so the root never runs backwards.
    return jnp.clip(jnp.where(same, d / dt, rate), 0.0, 10.0)


def _pose_one(rig: RigLibrary, state: PoseState, clip, tau, weight, neutral, neutral_time, rate,
              dt, scale, given_xz, given_heading, *, given: bool, slerp: bool, refine: int):
    """One character's blend: ``clip``/``tau``/``weight`` ``[A]``, the rest scalars (``given_xz`` ``[2]``).

    Returns the next state, the local rotations ``[J, 4]`` (the root's in the world), the
    local translations ``[J, 3]`` (the root's: its world position) and the root used.
    """
    a = clip.shape[0]
    nid = jnp.maximum(rig.neutral, 0)
    has_neutral = rig.neutral >= 0
    ids = jnp.concatenate([jnp.maximum(clip, 0), nid[None]]).astype(jnp.int32)            # [A+1]
    taus = jnp.concatenate([tau, neutral_time[None]]).astype(jnp.float32)
    w = jnp.concatenate([jnp.where(clip >= 0, weight, 0.0),
                         jnp.where(has_neutral, neutral, 0.0)[None]]).astype(jnp.float32)
    w = jnp.maximum(w, 0.0)
    total = jnp.sum(w)
    fallback = jnp.zeros((a + 1,), jnp.float32).at[a].set(jnp.where(has_neutral, 1.0, 0.0))
    w = jnp.where(total > 0, w / jnp.where(total > 0, total, 1.0), fallback)

    prev_ids = jnp.concatenate([state.clip, nid[None]])
    prev_taus = jnp.concatenate([state.motion_time, state.neutral_time[None]])
    same = state.started & jnp.concatenate([state.clip >= 0, has_neutral[None]])
    speed = _speeds(rig, ids, taus, prev_ids, prev_taus, same, dt, rate)

    take = lambda x: jnp.take(x, ids, mode="clip")  # noqa: E731
    i0, i1, f = frame_weights(taus, take(rig.num_frames), take(rig.fps), take(rig.cyclic))
    fmax = rig.rotations.shape[1]
    flat0, flat1 = ids * fmax + i0, ids * fmax + i1

    def gather(x, flat):
        return jnp.take(x.reshape((-1,) + x.shape[2:]), flat, axis=0, mode="clip")

    q0, q1 = gather(rig.rotations, flat0), gather(rig.rotations, flat1)                 # [A+1, J, 4]
    if slerp:
        qs = Q.quat_slerp(q0, q1, jnp.broadcast_to(f[:, None], q0.shape[:2]))
        ws = w
    else:
        qs = jnp.concatenate([q0, q1], 0)
        ws = jnp.concatenate([w * (1.0 - f), w * f])
    q = Q.quat_blend(jnp.swapaxes(qs, 0, 1), ws, refine=refine)                           # [J, 4]

    height = jnp.sum(w * lerp(gather(rig.root_height, flat0), gather(rig.root_height, flat1), f))
    vel = jnp.sum((w * speed)[:, None] * lerp(gather(rig.root_velocity, flat0),
                                                gather(rig.root_velocity, flat1), f[:, None]), 0)
    turn = jnp.sum(w * speed * lerp(gather(rig.heading_rate, flat0), gather(rig.heading_rate, flat1), f))

    xz, th = (given_xz, given_heading) if given else (state.root_xz, state.heading)
    r = rig.root
    q = q.at[r].set(Q.quat_multiply(yaw_quat(th), q[r]))
    trans = rig.offsets * scale
    trans = trans.at[r].set(jnp.stack([xz[0], height * scale, xz[1]]))
    nxt_xz, nxt_th = integrate_root(xz, th, vel, turn, dt, scale)
    new = PoseState(root_xz=nxt_xz, heading=nxt_th, clip=clip.astype(jnp.int32), motion_time=tau.astype(jnp.float32),
                    neutral_time=neutral_time.astype(jnp.float32), started=jnp.ones((), bool))
    return new, q, trans, xz, th


@functools.partial(jax.jit, static_argnames=("given", "slerp", "refine"))
def _pose_crowd_vmapped(rig, state, clip, tau, weight, neutral, neutral_time, rate, dt, scale, given_xz,
                        given_heading, *, given, slerp, refine):
    """The previous kernel (``vmap`` of :func:`_pose_one`, matrix FK): the reference the
    batch-first :func:`_pose_crowd` is tested and timed against."""
    one = functools.partial(_pose_one, given=given, slerp=slerp, refine=refine)
    new, q, trans, xz, th = jax.vmap(one, in_axes=(None, 0, 0, 0, 0, 0, 0, 0, None, 0, 0, 0))(
        rig, state, clip, tau, weight, neutral, neutral_time, rate, dt, scale, given_xz, given_heading)
    # FK batch-first over the crowd, joint by joint (see fk_unrolled for the figures).
    pos, ori = _fk.fk_unrolled(Q.quat_to_matrix(q), trans, rig.parents)
    return new, RigPose(positions=pos, rotations=q, orientations=ori, root_xz=xz, heading=th)


# --- the batch-first crowd kernel --------------------------------------------------------------
#
# Characters lead every array and a quaternion's components are an axis of their own before
# the joints (``[N, 4, J]``: one component of every joint contiguous), so each step below is
# elementwise over ``[N, J]`` slices that XLA:CPU vectorizes. The sample table holds each
# (clip, frame) row as ``[4, J]`` with the joints in depth order (``RigLibrary.order``), so a
# row gather fetches one contiguous 288-byte block and FK walks contiguous depth levels.

def _qmul(a, b):
    """Hamilton products of ``[N, 4, ...]`` quaternions (components on axis 1)."""
    ax, ay, az, aw = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
    bx, by, bz, bw = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return jnp.stack([aw * bx + ax * bw + ay * bz - az * by,
                      aw * by - ax * bz + ay * bw + az * bx,
                      aw * bz + ax * by - ay * bx + az * bw,
                      aw * bw - ax * bx - ay * by - az * bz], axis=1)


def _qrot(q, v):
    """``q v q*`` for ``[N, 4, ...]`` unit quaternions and ``[N, 3, ...]`` vectors."""
    ux, uy, uz, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    vx, vy, vz = v[:, 0], v[:, 1], v[:, 2]
    tx, ty, tz = 2.0 * (uy * vz - uz * vy), 2.0 * (uz * vx - ux * vz), 2.0 * (ux * vy - uy * vx)
    return jnp.stack([vx + w * tx + (uy * tz - uz * ty),
                      vy + w * ty + (uz * tx - ux * tz),
                      vz + w * tz + (ux * ty - uy * tx)], axis=1)


def _dot4(a, b):
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2] + a[:, 3] * b[:, 3]


def _normalize4(m):
    """:func:`~crowdsync._geometry.quat.quat_normalize` of ``[N, 4, J]``."""
    n = jnp.sqrt(_dot4(m, m))[:, None]
    ok = n > 1e-12
    ident = jnp.asarray([0.0, 0.0, 0.0, 1.0], m.dtype)[None, :, None]
    return jnp.where(ok, m / jnp.where(ok, n, 1.0), ident)


def _blend_samples(qs, ws, refine: int, ref=None):
    """:func:`~crowdsync._geometry.quat.quat_blend` of ``S`` samples ``[N, 4, J]`` with weights ``[N, S]``.

    The same arithmetic: the hemisphere of the largest weight (the first of equal ones;
    ``ref``, that sample, when the caller has gathered it), the normalized signed sum,
    ``refine`` power steps ``Σ wᵢ (qᵢ·m) qᵢ`` (sign-free), the samples written out in a
    fixed loop (one pass over them per step, no reductions over short minor axes).
    """
    wk = [ws[:, k, None] for k in range(len(qs))]
    if ref is None:
        best = jnp.argmax(ws, axis=1)
        ref = sum(jnp.where((best == k)[:, None, None], q, 0.0) for k, q in enumerate(qs))
    m = _normalize4(sum(jnp.where(_dot4(q, ref) < 0, -w, w)[:, None] * q for q, w in zip(qs, wk)))
    for _ in range(int(refine)):
        m = _normalize4(sum((_dot4(q, m) * w)[:, None] * q for q, w in zip(qs, wk)))
    return m


def _fk_levels(q, root_q, root_pos, scale, rig):
    """World quaternions ``[N, 4, J]`` and positions ``[N, 3, J]`` (depth order) from the local
    quaternions ``[N, 4, J]``, the root's world rotation ``root_q [N, 4, 1]`` and position
    ``root_pos [N, 3, 1]`` and the leg lengths ``scale [N]``: one batched product per depth
    level (a level's parents are the level before's; other roots keep their rest place)."""
    b0 = rig.level_spans[0][1]
    off = rig.offsets_ordered[None] * scale[:, None, None]                                    # [N, 3, J]
    wq = [jnp.concatenate([root_q, q[:, :, 1:b0]], axis=2) if b0 > 1 else root_q]
    wp = [jnp.concatenate([root_pos, off[:, :, 1:b0]], axis=2) if b0 > 1 else root_pos]
    for (a, b), par in zip(rig.level_spans[1:], rig.level_parents[1:]):
        pq, pp = wq[-1], wp[-1]
        if len(set(par)) == 1:
            pq, pp = pq[:, :, par[0]:par[0] + 1], pp[:, :, par[0]:par[0] + 1]
        else:
            pq = jnp.concatenate([pq[:, :, i:i + 1] for i in par], axis=2)
            pp = jnp.concatenate([pp[:, :, i:i + 1] for i in par], axis=2)
        wq.append(_qmul(pq, q[:, :, a:b]))
        wp.append(pp + _qrot(pq, off[:, :, a:b]))
    return jnp.concatenate(wq, axis=2), jnp.concatenate(wp, axis=2)


def _unorder(x, rig):
    """``[N, D, J]`` in depth order to ``[N, J, D]`` in the skeleton's order."""
    return jnp.swapaxes(jnp.take(x, jnp.asarray(rig.unorder, jnp.int32), axis=2), 1, 2)


def _matrices(q):
    """:func:`~crowdsync._geometry.quat.quat_to_matrix` of ``[N, 4, J]``, as ``[N, 9, J]`` (row-major)."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return jnp.stack([1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
                      2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
                      2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)], axis=1)


class _Samples(NamedTuple):
    """What the sampling stage gives the blend and the root (``K = A + 1`` clips per character)."""

    qs: list        # 2K (or K with slerp) float32[N, 4, J] sampled rotations, depth order
    ws: jax.Array   # float32[N, 2K] (or [N, K]) their blend weights
    ref: Any        # float32[N, 4, J] the sample of largest weight (None: pick from qs)
    w: jax.Array    # float32[N, K] the normalized clip weights
    f: jax.Array    # float32[N, K] frame interpolation
    speed: jax.Array  # float32[N, K] motion-time speeds
    flat0: jax.Array  # int32[N, K] table rows of the two frames
    flat1: jax.Array


def _sample_stage(rig, state, clip, tau, weight, neutral, neutral_time, rate, dt, *, slerp):
    """Weights, speeds, frame indices and the gathered table rows of every clip sample."""
    n, a = clip.shape
    f32 = jnp.float32
    nid = jnp.maximum(rig.neutral, 0)
    has_neutral = rig.neutral >= 0
    ids = jnp.concatenate([jnp.maximum(clip, 0), jnp.broadcast_to(nid, (n, 1))], 1).astype(jnp.int32)  # [N, K]
    taus = jnp.concatenate([tau, neutral_time[:, None]], 1).astype(f32)
    w = jnp.concatenate([jnp.where(clip >= 0, weight, 0.0),
                         jnp.where(has_neutral, neutral, 0.0)[:, None]], 1).astype(f32)
    w = jnp.maximum(w, 0.0)
    total = jnp.sum(w, axis=1, keepdims=True)
    fallback = jnp.zeros((a + 1,), f32).at[a].set(jnp.where(has_neutral, 1.0, 0.0))
    w = jnp.where(total > 0, w / jnp.where(total > 0, total, 1.0), fallback)

    prev_ids = jnp.concatenate([state.clip, jnp.broadcast_to(nid, (n, 1))], 1)
    prev_taus = jnp.concatenate([state.motion_time, state.neutral_time[:, None]], 1)
    same = state.started[:, None] & jnp.concatenate(
        [state.clip >= 0, jnp.broadcast_to(has_neutral, (n, 1))], 1)
    speed = _speeds(rig, ids, taus, prev_ids, prev_taus, same, dt, rate[:, None])

    take = lambda x: jnp.take(x, ids, mode="clip")  # noqa: E731
    i0, i1, f = frame_weights(taus, take(rig.num_frames), take(rig.fps), take(rig.cyclic))
    fmax = rig.rotations.shape[1]
    flat0, flat1 = ids * fmax + i0, ids * fmax + i1
    k = a + 1
    pairs = [jnp.take(rig.table, flat0[:, i], axis=0, mode="clip") for i in range(k)]          # [N, 2, 4, J]
    q0 = [g[:, 0] for g in pairs]
    q1 = [g[:, 1] for g in pairs]
    row = lambda fl: jnp.take(rig.table, fl, axis=0, mode="clip")[:, 0]  # noqa: E731  [N, 4, J]
    if slerp:
        qs = [jnp.swapaxes(Q.quat_slerp(jnp.swapaxes(x, 1, 2), jnp.swapaxes(y, 1, 2), f[:, i, None]), 1, 2)
              for i, (x, y) in enumerate(zip(q0, q1))]
        return _Samples(qs=qs, ws=w, ref=None, w=w, f=f, speed=speed, flat0=flat0, flat1=flat1)
    ws = jnp.concatenate([w * (1.0 - f), w * f], 1)
    # The reference sample (largest weight) gathered once more: cheaper than selecting it
    # from the gathered samples (a pass over all of them).
    ref = row(jnp.take_along_axis(jnp.concatenate([flat0, flat1], 1), jnp.argmax(ws, axis=1)[:, None], 1)[:, 0])
    return _Samples(qs=q0 + q1, ws=ws, ref=ref, w=w, f=f, speed=speed, flat0=flat0, flat1=flat1)


def _root_stage(rig, state, smp: _Samples, dt, scale, given_xz, given_heading, *, given):
    """The root: its blended height, the place used now and the integrated next one."""
    rt = jnp.take(rig.root_table, smp.flat0, axis=0, mode="clip")                           # [N, K, 2, 4]
    rt = lerp(rt[:, :, 0], rt[:, :, 1], smp.f[..., None])                                  # [N, K, 4]
    height = jnp.sum(smp.w * rt[..., 0], axis=1)
    ws = smp.w * smp.speed
    vel = jnp.sum(ws[..., None] * rt[..., 1:3], axis=1)
    turn = jnp.sum(ws * rt[..., 3], axis=1)
    xz, th = (given_xz, given_heading) if given else (state.root_xz, state.heading)
    nxt_xz, nxt_th = integrate_root(xz, th, vel, turn, dt, scale)
    return xz, th, height, nxt_xz, nxt_th


def _fk_stage(rig, q, xz, th, height, scale):
    """The root placed in the world (heading, ground position, blended height) and FK."""
    h = 0.5 * th
    yaw = jnp.stack([jnp.zeros_like(h), jnp.sin(h), jnp.zeros_like(h), jnp.cos(h)], 1)[:, :, None]
    root_q = _qmul(yaw, q[:, :, :1])                                                         # the root in the world
    root_pos = jnp.stack([xz[:, 0], height * scale, xz[:, 1]], 1)[:, :, None]
    wq, wp = _fk_levels(q, root_q, root_pos, scale, rig)
    return root_q, wq, wp


def _output_stage(rig, q, root_q, wq, wp, xz, th):
    """The :class:`RigPose` in the skeleton's joint order (characters first)."""
    n = q.shape[0]
    local = jnp.concatenate([root_q, q[:, :, 1:]], axis=2)
    return RigPose(positions=_unorder(wp, rig), rotations=_unorder(local, rig),
                   orientations=_unorder(_matrices(wq), rig).reshape(n, -1, 3, 3), root_xz=xz, heading=th)


def _pose_stages(rig, state, clip, tau, weight, neutral, neutral_time, rate, dt, scale, given_xz,
                 given_heading, *, given, slerp, refine):
    """The crowd frame, batch-first (``clip``/``tau``/``weight`` ``[N, A]``, the rest ``[N]``):
    the sampling, blend, root, FK and output stages."""
    smp = _sample_stage(rig, state, clip, tau, weight, neutral, neutral_time, rate, dt, slerp=slerp)
    q = _blend_samples(smp.qs, smp.ws, refine, smp.ref)                                       # [N, 4, J]
    xz, th, height, nxt_xz, nxt_th = _root_stage(rig, state, smp, dt, scale, given_xz, given_heading,
                                                 given=given)
    root_q, wq, wp = _fk_stage(rig, q, xz, th, height, scale)
    new = PoseState(root_xz=nxt_xz, heading=nxt_th, clip=clip.astype(jnp.int32),
                    motion_time=tau.astype(jnp.float32), neutral_time=neutral_time.astype(jnp.float32),
                    started=jnp.ones(clip.shape[:1], bool))
    return new, _output_stage(rig, q, root_q, wq, wp, xz, th)


def _depth_parents(rig) -> np.ndarray:
    """Each joint's parent in depth order (-1 for the roots), as the compiled stage reads it."""
    at = {j: d for d, j in enumerate(rig.order)}
    return np.asarray([at[rig.parents[j]] if rig.parents[j] >= 0 else -1 for j in rig.order], np.int32)


def _compiled_args(rig, state, clip, tau, weight, neutral, neutral_time, rate, dt, scale, given_xz, given_heading):
    """The compiled pose call's rig and input buffers by name (:func:`crowdsync._engine.fast.pose`)."""
    return (dict(table=rig.table, root_table=rig.root_table, num_frames=rig.num_frames, fps=rig.fps, cyclic=rig.cyclic,
                 neutral=rig.neutral, offsets=rig.offsets_ordered, parent=_depth_parents(rig),
                 unorder=np.asarray(rig.unorder, np.int32)),
            dict(root_xz=state.root_xz, heading=state.heading, prev_clip=state.clip, prev_tau=state.motion_time,
                 prev_neutral_time=state.neutral_time, started=state.started, clip=clip, motion_time=tau,
                 weight=weight, neutral_weight=neutral, neutral_time=neutral_time, rate=rate, dt=dt, scale=scale,
                 given_xz=given_xz, given_heading=given_heading))


def _compiled_result(out, state, clip, tau, neutral_time, given_xz, given_heading, given):
    """``(PoseState, RigPose)`` from the compiled pose call's outputs by name."""
    xz, th = (given_xz, given_heading) if given else (state.root_xz, state.heading)
    new = PoseState(root_xz=out["next_xz"], heading=out["next_heading"], clip=clip.astype(jnp.int32),
                    motion_time=tau.astype(jnp.float32), neutral_time=neutral_time.astype(jnp.float32),
                    started=jnp.ones(clip.shape[:1], bool))
    return new, RigPose(positions=out["positions"], rotations=out["rotations"], orientations=out["orientations"],
                        root_xz=xz, heading=th)


@functools.partial(jax.custom_vjp, nondiff_argnums=(12, 13))
def _pose_compiled(rig, state, clip, tau, weight, neutral, neutral_time, rate, dt, scale, given_xz, given_heading,
                   given, refine):
    """:func:`_pose_stages` (slerp=False) as one custom call of the compiled CPU pose stage
    (``crowdsync/_engine/fast/pose.cc``); its gradient is the JAX stages' (recomputed)."""
    out = _fast.pose(*_compiled_args(rig, state, clip, tau, weight, neutral, neutral_time, rate, dt, scale, given_xz,
                                     given_heading), refine=refine, given=given)
    return _compiled_result(out, state, clip, tau, neutral_time, given_xz, given_heading, given)


def _pose_compiled_fwd(*args):
    return _pose_compiled(*args), args[:12]


def _pose_compiled_bwd(given, refine, primals, cotangent):
    _, vjp = jax.vjp(lambda *a: _pose_stages(*a, given=given, slerp=False, refine=refine), *primals)
    return vjp(cotangent)


_pose_compiled.defvjp(_pose_compiled_fwd, _pose_compiled_bwd)


def _pose_crowd_body(rig, state, clip, tau, weight, neutral, neutral_time, rate, dt, scale, given_xz,
                     given_heading, *, given, slerp, refine, compiled=False):
    """The crowd frame: the JAX stages, or (``compiled``) the compiled CPU stage."""
    if compiled:
        return _pose_compiled(rig, state, clip, tau, weight, neutral, neutral_time, rate, dt, scale, given_xz,
                              given_heading, given, refine)
    return _pose_stages(rig, state, clip, tau, weight, neutral, neutral_time, rate, dt, scale, given_xz,
                        given_heading, given=given, slerp=slerp, refine=refine)


_pose_crowd = jax.jit(_pose_crowd_body, static_argnames=("given", "slerp", "refine", "compiled"))


def _pose_frame_inputs(rig, clip, tau, weight, neutral, neutral_time, rate, dt, scale, root_xz, heading):
    """:func:`pose_frame`'s inputs as given (host or device arrays of any dtype, ``rate`` /
    ``scale`` / ``root_xz`` None for their defaults) cast, broadcast and defaulted inside a
    trace: ``(clip, tau, weight, neutral, neutral_time, rate, dt, scale, given_xz,
    given_heading)`` as :func:`_pose_crowd_body` takes them, and ``given``."""
    f32 = jnp.float32
    n = clip.shape[0]
    clip = jnp.asarray(clip, jnp.int32)
    tau, weight, neutral, neutral_time = (jnp.asarray(x, f32) for x in (tau, weight, neutral, neutral_time))
    rate = jnp.ones((n,), f32) if rate is None else jnp.asarray(rate, f32)
    sc = jnp.broadcast_to(jnp.asarray(rig.leg_length if scale is None else scale, f32), (n,))
    given = root_xz is not None
    gx = jnp.broadcast_to(jnp.asarray(root_xz, f32), (n, 2)) if given else jnp.zeros((n, 2), f32)
    gh = jnp.broadcast_to(jnp.asarray(heading, f32), (n,)) if given else jnp.zeros((n,), f32)
    return (clip, tau, weight, neutral, neutral_time, rate, jnp.asarray(dt, f32), sc, gx, gh), given


def _pose_frame_traced(rig, state, clip, tau, weight, neutral, neutral_time, rate, dt, scale, root_xz, heading, *,
                       slerp, refine, compiled):
    """:func:`pose_frame`'s frame inside a trace: :func:`_pose_frame_inputs` (so a frame
    dispatches no JAX operation of its own before the one call), then :func:`_pose_crowd_body`."""
    args, given = _pose_frame_inputs(rig, clip, tau, weight, neutral, neutral_time, rate, dt, scale, root_xz, heading)
    return _pose_crowd_body(rig, state, *args, given=given, slerp=slerp, refine=refine, compiled=compiled)


_pose_frame_jit = jax.jit(_pose_frame_traced, static_argnames=("slerp", "refine", "compiled"))


BACKENDS = _fast.BACKENDS


def _compiled_for(backend: str, rig, slots: int, slerp: bool) -> bool:
    """Whether a frame runs the compiled CPU pose stage (``backend`` as :class:`crowdsync.Crowd`'s)."""
    why = None if backend == "xla" else (
        "slerp=True runs the JAX stage" if slerp else _fast.pose_supports(slots, rig.num_joints))
    return _fast.use_compiled(backend, "pose stage", why, "pose this frame")


def host_array(x, dtype):
    """``x`` as an array without a device operation: a JAX array (or tracer) or a NumPy array
    as it is (cast inside the jitted call), anything else through NumPy as ``dtype``."""
    return x if isinstance(x, (jax.Array, np.ndarray)) else np.asarray(x, dtype)


def host_scalar(x):
    """A float argument as a float32 host scalar (a JAX array or tracer as it is)."""
    return x if isinstance(x, jax.Array) else np.float32(x)


def _frame_arrays(frame: Any, lead: int):
    """``clip, motion_time, weight, neutral, neutral_time, rate`` of a frame-like object
    (arrays as they are, cast inside the jitted call; ``rate`` None where the frame has none)."""
    try:
        clip = host_array(frame.clip, np.int32)
        tau = host_array(frame.motion_time, np.float32)
        weight = host_array(frame.weight, np.float32)
        neutral = host_array(frame.neutral, np.float32)
        neutral_time = host_array(frame.neutral_time, np.float32)
    except AttributeError as e:
        raise TypeError(f"frame: expected a crowdsync.Frame (or an object with clip, motion_time, "
                        f"weight, neutral, neutral_time), missing {e.name!r}") from None
    rate = getattr(frame, "rate", None)
    rate = None if rate is None else host_array(rate, np.float32)
    if clip.ndim != lead + 1 or tau.shape != clip.shape or weight.shape != clip.shape:
        raise ValueError(f"frame: clip, motion_time, weight: expected one shape with {lead + 1} axes, got "
                         f"{clip.shape}, {tau.shape}, {weight.shape}")
    for nm, x in (("neutral", neutral), ("neutral_time", neutral_time), ("rate", rate)):
        if x is not None and x.shape != clip.shape[:-1]:
            raise ValueError(f"frame.{nm}: expected shape {clip.shape[:-1]}, got {x.shape}")
    return clip, tau, weight, neutral, neutral_time, rate


def _check(rig, state, clip, root_xz, heading):
    """``clip``: ``[N, A]`` of one frame; ``state`` with its leading ``N``."""
    if not isinstance(rig, RigLibrary):
        raise TypeError(f"rig: expected a RigLibrary (make_rig_library), got {type(rig).__name__}")
    if not isinstance(state, PoseState):
        raise TypeError(f"state: expected a PoseState (init_pose_state), got {type(state).__name__}")
    if state.clip.shape != clip.shape:
        raise ValueError(f"state.clip: expected shape {clip.shape} (characters, slots) to match the frame, "
                         f"got {state.clip.shape}")
    if (root_xz is None) != (heading is None):
        raise ValueError("root_xz, heading: give both (a root that follows a track) or neither "
                         "(the root integrated from the blend)")


def pose_frame(rig: RigLibrary, state: PoseState, frame, dt, *, scale=None, root_xz=None, heading=None,
               slerp: bool = False, refine: int = 1, backend: str = "auto") -> tuple[PoseState, RigPose]:
    """Poses a crowd frame in rotation space (one jitted call; see the module docstring).

    Args:
      rig: the :class:`RigLibrary` of the crowd's clip library.
      state: the :class:`PoseState` (leading ``N``) from :func:`init_pose_state` or the
        previous call.
      frame: the crowd's :class:`~crowdsync.Frame` (``clip int32[N, A]``, ``motion_time``
        and ``weight float32[N, A]``, ``neutral``, ``neutral_time`` and ``rate``
        ``float32[N]``), or any object with those fields (``rate`` optional: 1). Without
        the leading ``N`` (one character) the outputs have none either.
      dt: seconds since the last frame.
      scale: ``float32[N]`` or a float: each character's leg length in metres (default
        the rig skeleton's, so the clips' own size).
      root_xz: ``float32[N, 2]`` root ground positions (metres) to place the characters
        at instead of integrating the blend's root velocity; with ``heading``
        (``float32[N]``, radians). The state then continues from them.
      slerp: interpolate each clip's two frames with slerp before blending.
      refine: Markley power steps of the blend (static).
      backend: ``"auto"`` (default): the compiled CPU pose stage where it is available
        (JAX on the CPU, the crowd's compiled frame built; not with ``slerp``), else the
        JAX stages; ``"xla"``: always the JAX stages (accelerators); ``"cpu"``: the
        compiled stage, or an error when it cannot run. The two agree to float32 rounding
        (the compiled one uses libm's sin / cos and no fused multiply-adds); gradients
        through the compiled stage are the JAX stages' (recomputed in the backward pass).

    Returns:
      ``(state, pose)``: the next :class:`PoseState` and the :class:`RigPose`.
    """
    clip = getattr(frame, "clip", None)
    single = clip is not None and np.ndim(clip) == 1
    fr = _frame_arrays(frame, 0 if single else 1)
    if single:
        fr = tuple(None if x is None else jnp.asarray(x)[None] for x in fr)
        state = jax.tree_util.tree_map(lambda x: x[None], state)
        root_xz = None if root_xz is None else jnp.asarray(root_xz)[None]
        heading = None if heading is None else jnp.asarray(heading)[None]
    _check(rig, state, fr[0], root_xz, heading)
    compiled = _compiled_for(backend, rig, fr[0].shape[1], bool(slerp))
    if root_xz is not None:
        root_xz, heading = host_array(root_xz, np.float32), host_array(heading, np.float32)
    new, pose = _pose_frame_jit(rig, state, *fr, host_scalar(dt), None if scale is None else host_array(scale, np.float32),
                                root_xz, heading, slerp=bool(slerp), refine=int(refine), compiled=compiled)
    if single:
        new, pose = (jax.tree_util.tree_map(lambda x: x[0], t) for t in (new, pose))
    return new, pose


@functools.partial(jax.jit, static_argnames=("given", "slerp", "refine", "compiled"))
def _pose_scan(rig, state, clip, tau, weight, neutral, neutral_time, rate, dt, scale, given_xz,
               given_heading, *, given, slerp, refine, compiled):
    def body(s, xs):
        c, t, w, nw, nt, r, gx, gh = xs
        return _pose_crowd(rig, s, c, t, w, nw, nt, r, dt, scale, gx, gh, given=given, slerp=slerp, refine=refine,
                           compiled=compiled)

    return jax.lax.scan(body, state, (clip, tau, weight, neutral, neutral_time, rate, given_xz, given_heading))


def pose_frames(rig: RigLibrary, state: PoseState, frames, dt, *, scale=None, root_xz=None, heading=None,
                slerp: bool = False, refine: int = 1, backend: str = "auto") -> tuple[PoseState, RigPose]:
    """:func:`pose_frame` over ``F`` frames at once (a ``lax.scan``: offline, whole clips).

    The arguments not listed are as for :func:`pose_frame`.

    Args:
      frames: frame fields with a leading ``F`` axis: ``clip int32[F, N, A]`` etc. (a
        stack of crowd :class:`~crowdsync.Frame` s), or ``[F, A]`` for one character (a
        :class:`~crowdsync.Timeline` has exactly those fields).
      root_xz, heading: ``float32[F, N, 2]`` and ``float32[F, N]`` (or ``[F, 2]``, ``[F]``).

    Returns:
      ``(state, pose)``: the state after the last frame, every :class:`RigPose` field
      with a leading ``F`` (``[F, N, ...]``, or ``[F, ...]`` for one character).
    """
    clip = jnp.asarray(frames.clip) if hasattr(frames, "clip") else None
    single = clip is not None and clip.ndim == 2
    fr = _frame_arrays(frames, 1 if single else 2)
    fr = tuple(jnp.asarray(x, jnp.int32 if i == 0 else jnp.float32) if x is not None else
               jnp.ones(fr[3].shape, jnp.float32) for i, x in enumerate(fr))
    if single:
        fr = tuple(x[:, None] for x in fr)
        state = jax.tree_util.tree_map(lambda x: x[None], state)
        root_xz = None if root_xz is None else jnp.asarray(root_xz)[:, None]
        heading = None if heading is None else jnp.asarray(heading)[:, None]
    f, n = fr[0].shape[:2]
    _check(rig, state, fr[0][0], root_xz, heading)
    sc = jnp.broadcast_to(jnp.asarray(rig.leg_length if scale is None else scale, jnp.float32), (n,))
    given = root_xz is not None
    gx = jnp.broadcast_to(jnp.asarray(root_xz, jnp.float32), (f, n, 2)) if given else jnp.zeros((f, n, 2), jnp.float32)
    gh = jnp.broadcast_to(jnp.asarray(heading, jnp.float32), (f, n)) if given else jnp.zeros((f, n), jnp.float32)
    compiled = _compiled_for(backend, rig, fr[0].shape[2], bool(slerp))
    new, pose = _pose_scan(rig, state, *fr, jnp.asarray(dt, jnp.float32), sc, gx, gh,
                           given=given, slerp=bool(slerp), refine=int(refine), compiled=compiled)
    if single:
        new = jax.tree_util.tree_map(lambda x: x[0], new)
        pose = jax.tree_util.tree_map(lambda x: x[:, 0], pose)
    return new, pose
