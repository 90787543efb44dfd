"""Sampling, blending and placing poses of the normalized skeleton.

Each action's pose is sampled at its warped motion time (linear interpolation between
frames; a cyclic clip of ``F`` frames loops with period ``F / fps``, frame ``F`` being
frame 0 again, a non-cyclic one clamps to its first and last frames), blended with the
blend weights in the normalized space, scaled by the character's size (its leg length
in metres) and placed by a root that moves with the blended root velocity, turned by the
blended heading rate.

All clips blended together must share one skeleton (the same joint names, so the same
joint count and order). To mix skeletons, bring every clip to the common joint set first
with :func:`common_joints` (root, hips, knees, ankles, toes in a fixed order): enough for
the foot-skating metrics and for support-phase detection.

Everything here is pure JAX, jit-able and batched with ``vmap`` over characters: build a
:class:`PoseLibrary` once on the host (:func:`make_pose_library`, shared by every
character with ``in_axes=None``) and call :func:`animate_library` for one character.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..motion import FootJoints, NormalizedMotion

COMMON_JOINTS = ("root", "left_hip", "left_knee", "left_ankle", "left_toe",
                 "right_hip", "right_knee", "right_ankle", "right_toe")
"""Joint names of :func:`common_joints`, in order."""

COMMON_PARENTS = (-1, 0, 1, 2, 3, 0, 5, 6, 7)
COMMON_FEET = FootJoints(1, 2, 3, 4, 5, 6, 7, 8)


class Pose(NamedTuple):
    """A sampled (or blended) pose in the normalized skeleton.

    Attributes:
      local: ``float32[..., J, 3]`` joint positions in the heading frame, leg lengths.
      root_velocity: ``float32[..., 2]`` horizontal root velocity in the heading frame,
        leg lengths per second.
      heading_rate: ``float32[...]`` rad/s (positive: turning left).
    """

    local: jax.Array
    root_velocity: jax.Array
    heading_rate: jax.Array


def frame_weights(tau, n, fps, cyclic):
    """Frames ``i0, i1`` around motion time ``tau`` and the weight ``w`` of ``i1``.

    Args:
      tau: ``float32[...]`` seconds.
      n: ``int32[...]`` or int, frames in the clip (>= 1).
      fps: ``float32[...]`` or float.
      cyclic: ``bool[...]`` or bool.
    """
    n = jnp.asarray(n, jnp.int32)
    nf = n.astype(jnp.float32)
    u = tau * jnp.asarray(fps, jnp.float32)
    # Cyclic: period n frames, frame n is frame 0.
    uc = jnp.mod(u, nf)
    c0 = jnp.minimum(jnp.floor(uc).astype(jnp.int32), n - 1)
    c1 = jnp.where(c0 + 1 >= n, 0, c0 + 1)
    cw = jnp.clip(uc - c0.astype(jnp.float32), 0.0, 1.0)
    # Non-cyclic: clamped to [0, n - 1].
    un = jnp.clip(u, 0.0, jnp.maximum(nf - 1.0, 0.0))
    k0 = jnp.minimum(jnp.floor(un).astype(jnp.int32), jnp.maximum(n - 2, 0))
    k1 = jnp.minimum(k0 + 1, n - 1)
    kw = jnp.clip(un - k0.astype(jnp.float32), 0.0, 1.0)
    cyclic = jnp.asarray(cyclic, bool)
    return (jnp.where(cyclic, c0, k0), jnp.where(cyclic, c1, k1), jnp.where(cyclic, cw, kw))


def lerp(a, b, w):
    return a + w * (b - a)


def sample_pose(norm: NormalizedMotion, tau, cyclic) -> Pose:
    """The clip's pose at motion time ``tau``.

    Args:
      norm: the normalized clip.
      tau: ``float32[...]`` motion times in seconds (any batch shape).
      cyclic: ``bool`` (may be traced): wrap with period ``F / fps``, else clamp.

    Returns:
      The :class:`Pose` with batch shape ``tau.shape``.
    """
    tau = jnp.asarray(tau, jnp.float32)
    i0, i1, w = frame_weights(tau, norm.num_frames, norm.fps, cyclic)
    local = jnp.asarray(norm.local)
    vel = jnp.asarray(norm.root_velocity)
    rate = jnp.asarray(norm.heading_rate)
    take = lambda x, i: jnp.take(x, i, axis=0, mode="clip")  # noqa: E731
    return Pose(
        local=lerp(take(local, i0), take(local, i1), w[..., None, None]),
        root_velocity=lerp(take(vel, i0), take(vel, i1), w[..., None]),
        heading_rate=lerp(take(rate, i0), take(rate, i1), w),
    )


def _normalized_weights(weights):
    s = jnp.sum(weights, axis=-1, keepdims=True)
    ok = s > 0
    return jnp.where(ok, weights / jnp.where(ok, s, 1.0), 0.0)


def blend_poses(poses, weights):
    """Weighted blend of poses in the normalized space.

    Args:
      poses: ``float32[..., A, J, 3]`` one pose per slot.
      weights: ``float32[..., A]`` blend weights, normalized here to sum to 1 (all
        zero gives a zero pose).

    Returns:
      ``float32[..., J, 3]``.
    """
    poses = jnp.asarray(poses, jnp.float32)
    w = _normalized_weights(jnp.asarray(weights, jnp.float32))
    return jnp.sum(w[..., None, None] * poses, axis=-3)


def blend_root(root_velocity, heading_rate, weights):
    """Weighted blend of the root motion of ``A`` slots.

    Args:
      root_velocity: ``float32[..., A, 2]``.
      heading_rate: ``float32[..., A]``.
      weights: ``float32[..., A]`` (normalized here).

    Returns:
      ``(float32[..., 2], float32[...])`` the blended velocity and heading rate.
    """
    w = _normalized_weights(jnp.asarray(weights, jnp.float32))
    vel = jnp.sum(w[..., None] * jnp.asarray(root_velocity, jnp.float32), axis=-2)
    rate = jnp.sum(w * jnp.asarray(heading_rate, jnp.float32), axis=-1)
    return vel, rate


def _yaw(xz, theta):
    """Rotates ``(x, z)`` by the yaw ``θ`` about ``+Y`` (``+Z`` goes to ``(sin θ, cos θ)``)."""
    c, s = jnp.cos(theta), jnp.sin(theta)
    x, z = xz[..., 0], xz[..., 1]
    return jnp.stack([x * c + z * s, z * c - x * s], axis=-1)


def wrap_angle(theta):
    return jnp.mod(theta + jnp.pi, 2 * jnp.pi) - jnp.pi


def integrate_root(root_xz, heading, root_velocity, heading_rate, dt, scale=1.0):
    """Advances a root by one time step (midpoint rule).

    The root moves by the velocity turned by the heading at the middle of the step,
    ``Δ = scale · R(θ + ω dt / 2) v dt``, and the heading turns by ``ω dt`` (kept in
    ``[-π, π)`` so that long runs stay precise). With a clip's own velocities at
    ``dt = 1 / fps`` this reproduces its root path exactly.

    Args:
      root_xz: ``float32[..., 2]`` world position in the ground plane, metres.
      heading: ``float32[...]`` radians.
      root_velocity: ``float32[..., 2]`` in the heading frame, leg lengths per second.
      heading_rate: ``float32[...]`` rad/s.
      dt: seconds.
      scale: ``float32[...]`` or float: the character's leg length in metres.

    Returns:
      ``(root_xz float32[..., 2], heading float32[...])`` after the step.
    """
    heading = jnp.asarray(heading, jnp.float32)
    rate = jnp.asarray(heading_rate, jnp.float32)
    dt = jnp.asarray(dt, jnp.float32)
    scale = jnp.broadcast_to(jnp.asarray(scale, jnp.float32), heading.shape)
    mid = heading + 0.5 * rate * dt
    step = _yaw(jnp.asarray(root_velocity, jnp.float32), mid) * (scale * dt)[..., None]
    return jnp.asarray(root_xz, jnp.float32) + step, wrap_angle(heading + rate * dt)


def to_world(local, root_xz, heading, scale=1.0):
    """Places normalized poses in the world.

    Args:
      local: ``float32[..., J, 3]`` heading-frame positions in leg lengths.
      root_xz: ``float32[..., 2]`` world root position in the ground plane, metres.
      heading: ``float32[...]`` radians.
      scale: ``float32[...]`` or float: the character's leg length in metres.

    Returns:
      ``float32[..., J, 3]`` world positions in metres, Y up.
    """
    local = jnp.asarray(local, jnp.float32)
    heading = jnp.asarray(heading, jnp.float32)
    scale = jnp.broadcast_to(jnp.asarray(scale, jnp.float32), heading.shape)
    s = scale[..., None]
    xz = _yaw(local[..., [0, 2]], heading[..., None]) * s[..., None] + jnp.asarray(root_xz, jnp.float32)[..., None, :]
    return jnp.stack([xz[..., 0], local[..., 1] * s, xz[..., 1]], axis=-1)


def root_path(root_velocity, heading_rate, dt, scale=1.0, root_xz0=None, heading0=0.0):
    """Integrates a root over ``F`` frames (:func:`integrate_root` in closed form).

    Args:
      root_velocity: ``float32[F, 2]`` blended velocities (heading frame, leg lengths/s).
      heading_rate: ``float32[F]`` blended heading rates.
      dt: seconds per frame.
      scale: the character's leg length in metres.
      root_xz0: ``float32[2]`` position at frame 0 (default the origin).
      heading0: heading at frame 0.

    Returns:
      ``(root_xz float32[F, 2], heading float32[F])`` at each frame (frame 0 is the start).
    """
    rate = jnp.asarray(heading_rate, jnp.float32)
    dt = jnp.asarray(dt, jnp.float32)
    scale = jnp.asarray(scale, jnp.float32)
    turn = rate * dt
    heading = jnp.asarray(heading0, jnp.float32) + jnp.concatenate(
        [jnp.zeros((1,), jnp.float32), jnp.cumsum(turn)[:-1]])
    step = _yaw(jnp.asarray(root_velocity, jnp.float32), heading + 0.5 * turn) * (scale * dt)
    root0 = jnp.zeros((2,), jnp.float32) if root_xz0 is None else jnp.asarray(root_xz0, jnp.float32)
    root = root0[None, :] + jnp.concatenate([jnp.zeros((1, 2), jnp.float32), jnp.cumsum(step, axis=0)[:-1]])
    return root, heading


# --- libraries of clips ------------------------------------------------------------------

@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PoseLibrary:
    """Normalized clips padded into shared arrays (``C`` clips, ``Fmax`` frames).

    Attributes:
      local: ``float32[C, Fmax, J, 3]`` (padded with each clip's last frame).
      root_velocity: ``float32[C, Fmax, 2]``.
      heading_rate: ``float32[C, Fmax]``.
      num_frames: ``int32[C]``.
      fps: ``float32[C]``.
      cyclic: ``bool[C]``.
    """

    local: jax.Array
    root_velocity: jax.Array
    heading_rate: jax.Array
    num_frames: jax.Array
    fps: jax.Array
    cyclic: jax.Array


def make_pose_library(norms: Sequence[NormalizedMotion], cyclic=False) -> PoseLibrary:
    """Pads normalized clips into a :class:`PoseLibrary` (host-side).

    Args:
      norms: the clips, all with the same ``joint_names`` (use :func:`common_joints`
        to mix skeletons).
      cyclic: one bool for all clips or one per clip.

    Raises:
      ValueError: no clips, different skeletons, or a ``cyclic`` of the wrong length.
    """
    norms = list(norms)
    if not norms:
        raise ValueError("norms: expected at least one NormalizedMotion, got none")
    for i, n in enumerate(norms):
        if not isinstance(n, NormalizedMotion):
            raise TypeError(f"norms[{i}]: expected a NormalizedMotion, got {type(n).__name__}")
        if n.joint_names != norms[0].joint_names:
            raise ValueError(
                f"norms[{i}] ({n.name!r}): joints differ from norms[0] ({norms[0].name!r}; "
                f"{n.num_joints} vs {norms[0].num_joints} joints); blend one skeleton only, "
                "or map every clip with common_joints() first")
    cyc = np.broadcast_to(np.asarray(cyclic, bool), (len(norms),)) if np.ndim(cyclic) == 0 else np.asarray(cyclic)
    if cyc.shape != (len(norms),) or cyc.dtype != bool:
        raise ValueError(f"cyclic: expected a bool or {len(norms)} bools, got {cyclic!r}")
    fmax = max(n.num_frames for n in norms)

    def pad(x):
        x = np.asarray(x, np.float32)
        return np.concatenate([x, np.repeat(x[-1:], fmax - x.shape[0], 0)])

    return PoseLibrary(
        local=jnp.asarray(np.stack([pad(n.local) for n in norms])),
        root_velocity=jnp.asarray(np.stack([pad(n.root_velocity) for n in norms])),
        heading_rate=jnp.asarray(np.stack([pad(n.heading_rate) for n in norms])),
        num_frames=jnp.asarray([n.num_frames for n in norms], jnp.int32),
        fps=jnp.asarray([n.fps for n in norms], jnp.float32),
        cyclic=jnp.asarray(cyc),
    )


def sample_library(lib: PoseLibrary, clip_ids, taus) -> Pose:
    """Poses of clips ``clip_ids`` at motion times ``taus`` (same shape ``[...]``).

    Clip ids outside ``[0, C)`` are clamped (validate them on the host).
    """
    ids = jnp.asarray(clip_ids, jnp.int32)
    taus = jnp.asarray(taus, jnp.float32)
    take = lambda x: jnp.take(x, ids, axis=0, mode="clip")  # noqa: E731
    i0, i1, w = frame_weights(taus, take(lib.num_frames), take(lib.fps), take(lib.cyclic))
    fmax = lib.local.shape[1]
    flat0 = ids * fmax + i0
    flat1 = ids * fmax + i1

    def gather(x, flat):
        x = x.reshape((-1,) + x.shape[2:])
        return jnp.take(x, flat, axis=0, mode="clip")

    return Pose(
        local=lerp(gather(lib.local, flat0), gather(lib.local, flat1), w[..., None, None]),
        root_velocity=lerp(gather(lib.root_velocity, flat0), gather(lib.root_velocity, flat1),
                            w[..., None]),
        heading_rate=lerp(gather(lib.heading_rate, flat0), gather(lib.heading_rate, flat1), w),
    )


def animate_library(lib: PoseLibrary, clip_ids, taus, weights, dt, scale,
                    root_xz0=None, heading0=0.0, speeds=None):
    """World joint positions of one character over ``F`` frames.

    Each slot's root velocity and heading rate are multiplied by its motion-time speed
    ``dτ/dt`` before blending: a clip the warp plays at half speed moves its root at
    half speed, as its feet do (otherwise a time-warped clip's feet slide by the
    difference).

    Args:
      lib: the clips.
      clip_ids: ``int32[F, A]`` clip of each slot at each frame.
      taus: ``float32[F, A]`` motion time of each slot (seconds).
      weights: ``float32[F, A]`` blend weights (normalized per frame).
      dt: seconds per frame.
      scale: the character's leg length in metres.
      root_xz0: ``float32[2]`` starting root position (default the origin).
      heading0: starting heading in radians.
      speeds: ``float32[F, A]`` motion-time speeds; default: from the increments of
        ``taus`` (a cyclic clip's wrap removed; an action's first frame takes its second
        frame's speed). Pass ones for each clip's own root speed.

    Returns:
      ``float32[F, J, 3]`` world positions in metres. ``vmap`` it over characters with
      ``in_axes=(None, 0, 0, 0, None, 0)``; new values of the same shapes reuse the
      compiled code.
    """
    root0 = jnp.zeros((2,), jnp.float32) if root_xz0 is None else jnp.asarray(root_xz0, jnp.float32)
    ids = jnp.asarray(clip_ids, jnp.int32)
    taus = jnp.asarray(taus, jnp.float32)
    dt = jnp.asarray(dt, jnp.float32)
    sp = motion_speeds(lib, ids, taus, dt) if speeds is None else jnp.asarray(speeds, jnp.float32)
    return _animate(lib, ids, taus, jnp.asarray(weights, jnp.float32), dt,
                    jnp.asarray(scale, jnp.float32), root0, jnp.asarray(heading0, jnp.float32), sp)


@jax.jit
def motion_speeds(lib: PoseLibrary, clip_ids, taus, dt):
    """``float32[F, A]``: each slot's motion-time speed ``dτ/dt`` from its motion times.

    From the increment since the previous frame, a cyclic clip's wrap removed (a step
    back by more than half a cycle is a wrap); an action's first frame takes the speed
    of its second; 1 where a slot plays a single frame.
    """
    c = jnp.clip(clip_ids, 0, lib.num_frames.shape[0] - 1)
    period = jnp.where(jnp.take(lib.cyclic, c, mode="clip"),
                       jnp.take(lib.num_frames, c, mode="clip").astype(jnp.float32)
                       / jnp.take(lib.fps, c, mode="clip"), jnp.inf)
    d = taus[1:] - taus[:-1]
    same = clip_ids[1:] == clip_ids[:-1]
    d = jnp.where(same & (d < -0.5 * period[1:]), d + period[1:], d)
    inc = jnp.where(same, d / dt, 1.0)
    speed = jnp.concatenate([inc[:1], inc], 0)
    first = jnp.concatenate([jnp.ones_like(same[:1]), ~same], 0)
    nxt = jnp.concatenate([inc, inc[-1:]], 0)
    nxt_same = jnp.concatenate([same, jnp.zeros_like(same[:1])], 0)
    return jnp.where(first, jnp.where(nxt_same, nxt, 1.0), speed).astype(jnp.float32)


@jax.jit
def _animate(lib, clip_ids, taus, weights, dt, scale, root_xz0, heading0, speeds):
    pose = sample_library(lib, clip_ids, taus)
    local = blend_poses(pose.local, weights)
    vel, rate = blend_root(pose.root_velocity * speeds[..., None], pose.heading_rate * speeds, weights)
    root, heading = root_path(vel, rate, dt, scale, root_xz0, heading0)
    return to_world(local, root, heading, scale)


def animate(norms: Sequence[NormalizedMotion], clip_ids, taus, weights, dt, scale, *,
            cyclic=False, root_xz0=None, heading0=0.0, speeds=None):
    """:func:`animate_library` on a library built from ``norms`` (see there).

    Raises:
      ValueError: different skeletons, or clip ids / shapes that do not fit.
    """
    lib = make_pose_library(norms, cyclic)
    ids = np.asarray(clip_ids)
    if not np.issubdtype(ids.dtype, np.integer):
        raise TypeError(f"clip_ids: expected integers, got dtype {ids.dtype}")
    if ids.size and (ids.min() < 0 or ids.max() >= len(norms)):
        bad = ids[(ids < 0) | (ids >= len(norms))].flat[0]
        raise ValueError(f"clip_ids: unknown clip id {int(bad)} (there are {len(norms)} clips)")
    taus = np.asarray(taus, np.float32)
    weights = np.asarray(weights, np.float32)
    if ids.ndim != 2 or taus.shape != ids.shape or weights.shape != ids.shape:
        raise ValueError(f"clip_ids, taus, weights: expected one shape [F, A], got "
                         f"{ids.shape}, {taus.shape}, {weights.shape}")
    return animate_library(lib, ids.astype(np.int32), taus, weights, dt, scale, root_xz0, heading0, speeds)


def common_joints(norm: NormalizedMotion) -> NormalizedMotion:
    """The clip reduced to the common joint set :data:`COMMON_JOINTS`.

    Root, left hip, knee, ankle, toe, right hip, knee, ankle, toe, in that order, so
    clips of different skeletons can be blended together. A foot without a toe repeats
    its ankle.
    """
    f = norm.feet
    idx = [norm.root]
    for s in ("left", "right"):
        ankle = getattr(f, f"{s}_ankle")
        toe = getattr(f, f"{s}_toe")
        idx += [getattr(f, f"{s}_hip"), getattr(f, f"{s}_knee"), ankle, toe if toe >= 0 else ankle]
    local = np.array(np.asarray(norm.local)[:, idx], np.float32)
    local.setflags(write=False)
    # The joints in between (pelvis, toes' parents) are gone, so the rotations do not carry over.
    return dataclasses.replace(norm, local=local, joint_names=COMMON_JOINTS,
                               parents=COMMON_PARENTS, feet=COMMON_FEET, rotations=None, offsets=None)
