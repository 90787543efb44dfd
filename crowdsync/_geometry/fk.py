"""Forward kinematics of a joint hierarchy, vectorized over frames.

Both readers (BVH, ASF/AMC) reduce their file to the same thing: per frame, a local
rotation and a local translation of every joint relative to its parent, and a parent
table in which every parent comes before its children. :func:`forward_kinematics` turns
that into world positions. It is pure JAX (jit-able, differentiable) and walks the
hierarchy in passes over all joints at once (one gather and one batched product per
depth level, see :func:`_fk`), never joint by joint or frame by frame.

Rotation matrices act on column vectors: a point ``p`` in a joint's frame is
``R @ p + t`` in its parent's frame.
"""

from __future__ import annotations

import functools
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

AXES = "XYZ"


def depth_levels(parents: Sequence[int]) -> tuple[tuple[int, ...], ...]:
    """Groups joints by depth in the hierarchy (host-side, static).

    Args:
      parents: ``int[J]`` parent index of each joint, ``-1`` for a root; every parent
        index is smaller than its child's.

    Returns:
      One tuple of joint indices per depth, roots first.

    Raises:
      ValueError: if a parent index is not smaller than its child's.
    """
    parents = [int(p) for p in parents]
    depth = []
    for j, p in enumerate(parents):
        if p >= j or p < -1:
            raise ValueError(f"parents[{j}] = {p}: a parent must come before its child (and be >= -1)")
        depth.append(0 if p < 0 else depth[p] + 1)
    levels: list[list[int]] = [[] for _ in range(max(depth, default=-1) + 1)]
    for j, d in enumerate(depth):
        levels[d].append(j)
    return tuple(tuple(lv) for lv in levels)


def axis_rotations(angles: jax.Array, axes: jax.Array) -> jax.Array:
    """Rotation matrices about coordinate axes.

    Args:
      angles: ``float32[...]`` angles in radians.
      axes: ``int32[...]`` (same shape) axis of each rotation: 0 = X, 1 = Y, 2 = Z.

    Returns:
      ``float32[..., 3, 3]`` the rotations (right-handed, acting on column vectors).
    """
    e = jax.nn.one_hot(axes, 3, dtype=angles.dtype)  # [..., 3]
    c = jnp.cos(angles)[..., None, None]
    s = jnp.sin(angles)[..., None, None]
    # Rodrigues with a unit axis e: R = cos I + sin [e]x + (1 - cos) e eᵀ.
    zero = jnp.zeros_like(e[..., 0])
    k = jnp.stack([
        jnp.stack([zero, -e[..., 2], e[..., 1]], -1),
        jnp.stack([e[..., 2], zero, -e[..., 0]], -1),
        jnp.stack([-e[..., 1], e[..., 0], zero], -1),
    ], -2)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=angles.dtype), k.shape)
    return c * eye + s * k + (1.0 - c) * (e[..., :, None] * e[..., None, :])


def euler_to_matrix(angles: jax.Array, axes: jax.Array) -> jax.Array:
    """Composes per-joint Euler rotations in their declared order.

    The first declared rotation is the outermost (BVH convention): channels
    ``Zrotation Xrotation Yrotation`` give ``R = Rz @ Rx @ Ry``. A joint with fewer
    than three rotations pads with zero angles (any axis).

    Args:
      angles: ``float32[F, J, 3]`` angles in radians, in declared order.
      axes: ``int32[J, 3]`` the axis of each declared rotation (0 = X, 1 = Y, 2 = Z).

    Returns:
      ``float32[F, J, 3, 3]`` local rotation matrices.
    """
    axes = jnp.broadcast_to(axes, angles.shape)
    r = axis_rotations(angles, axes)
    return r[..., 0, :, :] @ r[..., 1, :, :] @ r[..., 2, :, :]


def forward_kinematics(rotations: jax.Array, translations: jax.Array,
                       parents: Sequence[int]) -> tuple[jax.Array, jax.Array]:
    """World positions and orientations of every joint.

    Args:
      rotations: ``float32[F, J, 3, 3]`` local rotation of each joint relative to its
        parent's frame.
      translations: ``float32[F, J, 3]`` (or ``float32[J, 3]``, shared by all frames)
        position of each joint's origin in its parent's frame (the BVH ``OFFSET`` plus
        any position channels); for a root, its world position.
      parents: ``int[J]`` static parent table (``-1`` for roots), parents before children.

    Returns:
      ``(positions float32[F, J, 3], orientations float32[F, J, 3, 3])`` in the world frame.
    """
    levels = depth_levels(parents)
    return _fk(rotations, translations, jnp.asarray(parents, jnp.int32), len(levels))


def _fk(rotations, translations, parents, n_levels):
    """Every joint composed with its parent's current transform, ``n_levels`` times.

    After pass ``k`` every joint of depth ``< k`` is exact (its parent was exact one pass
    earlier), so ``depth + 1`` passes give the whole skeleton. Each pass is one gather
    and one batched product over all joints: the loop body is compiled once, whatever
    the skeleton, and the parent table can be traced. (Unrolling per depth level
    compiled in ~0.5-1.3 s per skeleton on XLA:CPU; this compiles in a fraction of it.)
    """
    f, j = rotations.shape[0], rotations.shape[1]
    translations = jnp.broadcast_to(translations, (f, j, 3))
    parents = jnp.asarray(parents, jnp.int32)
    is_root = parents < 0
    par = jnp.where(is_root, 0, parents)

    def step(_, carry):
        rot, pos = carry
        pr = jnp.take(rot, par, axis=1, mode="clip")
        pp = jnp.take(pos, par, axis=1, mode="clip")
        new_rot = jnp.where(is_root[None, :, None, None], rotations, pr @ rotations)
        new_pos = jnp.where(is_root[None, :, None], translations,
                            pp + jnp.einsum("fjab,fjb->fja", pr, translations))
        return new_rot, new_pos

    rot, pos = jax.lax.fori_loop(0, n_levels, step, (rotations, translations))
    return pos, rot


def fk_unrolled(rotations: jax.Array, translations: jax.Array,
                parents: Sequence[int]) -> tuple[jax.Array, jax.Array]:
    """:func:`forward_kinematics` for any leading batch shape, one static product per joint.

    For a crowd's hot path: the joints are unrolled in Python (the parent table is
    static), so each joint costs one batched product, where :func:`_fk`'s passes cost
    ``depth`` products per joint. For 10 000 characters of 18 joints this took 12.5 ms
    against 169 ms for :func:`_fk` under ``vmap`` (2-core Xeon, loaded machine); it
    compiles in proportion to the joint count.

    Args:
      rotations: ``float32[..., J, 3, 3]`` local rotations.
      translations: ``float32[..., J, 3]`` local translations (a root's: its world position).
      parents: ``int[J]`` static parent table, parents before children.

    Returns:
      ``(positions float32[..., J, 3], orientations float32[..., J, 3, 3])``.
    """
    parents = [int(p) for p in parents]
    depth_levels(parents)  # validates the order
    rot, pos = [], []
    for j, p in enumerate(parents):
        if p < 0:
            rot.append(rotations[..., j, :, :])
            pos.append(translations[..., j, :])
        else:
            rot.append(rot[p] @ rotations[..., j, :, :])
            pos.append(pos[p] + jnp.einsum("...ab,...b->...a", rot[p], translations[..., j, :]))
    return jnp.stack(pos, axis=-2), jnp.stack(rot, axis=-3)


CHUNK = 1024
"""Frames per compiled FK call: files of any length share one compilation per skeleton."""


def _chunks(f):
    return [(a, min(a + CHUNK, f)) for a in range(0, f, CHUNK)]


def _pad_frames(x, n, fill=0.0):
    if x.shape[0] == n:
        return x
    pad = np.broadcast_to(np.asarray(fill, x.dtype), (n - x.shape[0],) + x.shape[1:])
    return np.concatenate([x, pad])


@functools.partial(jax.jit, static_argnames=("n_levels",))
def _fk_euler_jit(angles, axes, translations, parents, n_levels):
    return _fk(euler_to_matrix(angles, axes), translations, parents, n_levels)[0]


def fk_euler(angles: np.ndarray, axes: np.ndarray, translations: np.ndarray,
             parents: Sequence[int]) -> np.ndarray:
    """Host entry point of the BVH reader: Euler angles in, world positions out.

    Frames go through in blocks of :data:`CHUNK` (the last one padded), so that every
    file with the same skeleton layout reuses one compiled kernel.

    Args:
      angles: ``float32[F, J, 3]`` radians, declared order.
      axes: ``int32[J, 3]`` axes of the declared rotations.
      translations: ``float32[F, J, 3]`` local translations.
      parents: ``int[J]`` parent table.

    Returns:
      ``float32[F, J, 3]`` world positions (NumPy).
    """
    n_levels = len(depth_levels(parents))
    parents = jnp.asarray(parents, jnp.int32)
    axes = jnp.asarray(axes, jnp.int32)
    out = []
    for a, b in _chunks(angles.shape[0]):
        r = _fk_euler_jit(jnp.asarray(_pad_frames(angles[a:b], CHUNK), jnp.float32), axes,
                          jnp.asarray(_pad_frames(translations[a:b], CHUNK), jnp.float32),
                          parents, n_levels)
        out.append(np.asarray(r)[:b - a])
    return np.concatenate(out)


@functools.partial(jax.jit, static_argnames=("n_levels",))
def _fk_matrix_jit(rotations, translations, parents, n_levels):
    return _fk(rotations, translations, parents, n_levels)[0]


def fk_matrices(rotations: np.ndarray, translations: np.ndarray,
                parents: Sequence[int]) -> np.ndarray:
    """Like :func:`fk_euler` with local rotation matrices ``float32[F, J, 3, 3]``."""
    n_levels = len(depth_levels(parents))
    parents = jnp.asarray(parents, jnp.int32)
    eye = np.eye(3, dtype=np.float32)
    out = []
    for a, b in _chunks(rotations.shape[0]):
        r = _fk_matrix_jit(jnp.asarray(_pad_frames(rotations[a:b].astype(np.float32), CHUNK, eye)),
                           jnp.asarray(_pad_frames(translations[a:b], CHUNK), jnp.float32),
                           parents, n_levels)
        out.append(np.asarray(r)[:b - a])
    return np.concatenate(out)
