"""Skeletons as rotations: positions to local rotations, and forward kinematics of rotations.

A *rig* is a joint hierarchy with a rest offset per joint (its origin in its parent's
frame) and, per frame, a local rotation per joint (unit quaternions ``(x, y, z, w)``,
:mod:`crowdsync._geometry.quat`) and the root's position. World positions follow by forward
kinematics: ``R_j = R_parent ⊗ q_j`` and ``p_j = p_parent + R_parent · offset_j``.

:func:`local_rotations_from_positions` is the inverse for a motion known only as
positions (the built-in generator's clips): each joint's local rotation is the rotation
that best takes the rest offsets of its children onto their measured directions in its
parent's frame, a weighted orthogonal Procrustes (Kabsch) problem solved with Horn's
quaternion eigenvector (1987), with a weak prior towards the identity (``1e-7`` of the
children's hold on the twist, their second singular value, so a short or nearly parallel
child still fixes it). With several children that are rigid relative to each other the fit is
exact; with a single child the children's constraint leaves the twist about the bone
free and the prior picks the smallest rotation (the shortest arc: no twist relative to
the parent). FK of the result reproduces positions whose bone lengths equal the offsets'.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from . import fk as _fk
from . import quat as Q

PRIOR = 1e-7
"""Weight of the identity prior: relative to the children's second singular value (their
hold on the twist), or to their total ``|offset|·|bone|`` where they are collinear.

Relative to the total everywhere, a long child drowned a short or nearly parallel one's hold
on the twist (hypothesis found a 3.4 mm child beside a 1 m one off by 1.3 %)."""

COLLINEAR = 1e-12
"""Children whose second singular value is below this fraction of the first leave the twist free."""


def _horn(s: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(x, y, z, w)`` maximizing ``Σ b·(R a)`` from ``S = Σ a bᵀ`` (``float64[..., 3, 3]``)."""
    sxx, sxy, sxz = s[..., 0, 0], s[..., 0, 1], s[..., 0, 2]
    syx, syy, syz = s[..., 1, 0], s[..., 1, 1], s[..., 1, 2]
    szx, szy, szz = s[..., 2, 0], s[..., 2, 1], s[..., 2, 2]
    n = np.stack([
        np.stack([sxx + syy + szz, syz - szy, szx - sxz, sxy - syx], -1),
        np.stack([syz - szy, sxx - syy - szz, sxy + syx, szx + sxz], -1),
        np.stack([szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy], -1),
        np.stack([sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz], -1),
    ], -2)
    _, vec = np.linalg.eigh(n)
    wxyz = vec[..., -1]
    return np.concatenate([wxyz[..., 1:], wxyz[..., :1]], -1)


def local_rotations_from_positions(positions: np.ndarray, parents: Sequence[int],
                                   offsets: np.ndarray, *, rotations: np.ndarray | None = None,
                                   joints: Sequence[int] | None = None) -> np.ndarray:
    """Local joint rotations whose forward kinematics reproduces ``positions`` (host, float64).

    Args:
      positions: ``float[F, J, 3]`` world joint positions.
      parents: ``int[J]`` parent table (``-1`` for roots; parents before children).
      offsets: ``float[J, 3]`` rest offsets (each joint's origin in its parent's frame);
        their lengths should be the bone lengths of ``positions``. Children with a zero
        offset carry no direction and are ignored; a joint without such children (a leaf,
        an End Site) gets the identity.
      rotations, joints: refit only ``joints`` and keep the other joints' local rotations
        from ``rotations`` (``float[F, J, 4]``), e.g. after a stage that moved only the legs
        (both or neither).

    Returns:
      ``float32[F, J, 4]`` local rotations ``(x, y, z, w)``, a root's relative to the world,
      signs continuous along frames.
    """
    p = np.asarray(positions, np.float64)
    offsets = np.asarray(offsets, np.float64)
    parents = [int(x) for x in parents]
    f, j = p.shape[:2]
    if offsets.shape != (j, 3):
        raise ValueError(f"offsets: expected shape ({j}, 3), got {offsets.shape}")
    _fk.depth_levels(parents)  # validates the order
    if (rotations is None) != (joints is None):
        raise ValueError("rotations, joints: give both (the rotations kept and the joints refitted) or neither")
    refit = set(range(j)) if joints is None else {int(x) for x in joints}
    if rotations is not None:
        rotations = np.asarray(rotations, np.float64)
        if rotations.shape != (f, j, 4):
            raise ValueError(f"rotations: expected shape ({f}, {j}, 4), got {rotations.shape}")
    kids = [[c for c in range(j) if parents[c] == k and np.linalg.norm(offsets[c]) > 1e-12] for k in range(j)]
    world = np.broadcast_to(Q.identity((), np.float64), (f, j, 4)).copy()
    local = world.copy()
    for k in range(j):
        par = world[:, parents[k]] if parents[k] >= 0 else Q.identity((f,), np.float64)
        if k not in refit:
            local[:, k] = rotations[:, k]
        elif kids[k]:
            a = offsets[kids[k]]                                      # [C, 3] rest, in k's frame
            d = p[:, kids[k]] - p[:, k:k + 1]                         # [F, C, 3] world
            b = Q.quat_rotate(Q.quat_conjugate(par)[:, None], d)      # in the parent's frame
            s = np.einsum("ci,fcj->fij", a, b)
            # The twist about the children's common axis is carried by s's second singular
            # value: the prior stays far below it, unless the children are collinear (a single
            # child) and the twist is free; then the prior picks the shortest arc.
            total = np.sum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), axis=-1)
            if len(kids[k]) == 1:
                # s = a bᵀ has rank one: its second singular value is rounding (at most
                # 5e-16 of the first), always below COLLINEAR, so no SVD is needed.
                weight = total
            else:
                sv = np.linalg.svd(s, compute_uv=False)               # [F, 3]
                weight = np.where(sv[:, 1] <= COLLINEAR * sv[:, 0], total, sv[:, 1])
            s = s + (PRIOR * weight)[:, None, None] * np.eye(3)
            local[:, k] = _horn(s)
        world[:, k] = Q.quat_multiply(par, local[:, k])
    return Q.quat_continuous(local, axis=0).astype(np.float32)


def rotations_fk(rotations: np.ndarray, offsets: np.ndarray, root_positions: np.ndarray,
                 parents: Sequence[int]) -> np.ndarray:
    """World joint positions of a rig over frames (host entry point; one compiled kernel per skeleton).

    Args:
      rotations: ``float[F, J, 4]`` local rotations ``(x, y, z, w)``.
      offsets: ``float[J, 3]`` rest offsets.
      root_positions: ``float[F, 3]`` world position of the root (every root of the table,
        if there are several, is placed there).
      parents: ``int[J]`` parent table.

    Returns:
      ``float32[F, J, 3]`` (NumPy).
    """
    rotations = np.asarray(rotations, np.float64)
    f, j = rotations.shape[:2]
    trans = np.broadcast_to(np.asarray(offsets, np.float64), (f, j, 3)).copy()
    roots = np.asarray(parents) < 0
    trans[:, roots] = np.asarray(root_positions, np.float64)[:, None]
    return _fk.fk_matrices(Q.quat_to_matrix(rotations).astype(np.float32), trans.astype(np.float32), parents)


def motion_fk(motion) -> np.ndarray:
    """``float32[F, J, 3]``: FK of a :class:`~crowdsync.motion.Motion`'s rotation fields (``ValueError`` without them)."""
    if motion.rotations is None:
        raise ValueError(f"motion {motion.name!r}: rotations: expected local rotations, got None")
    root = list(np.asarray(motion.parents)).index(-1)
    return rotations_fk(motion.rotations, motion.offsets, motion.positions[:, root], motion.parents)


def yaw_quat(theta):
    """Rotations by ``θ`` about ``+Y`` (``+Z`` goes to ``(sin θ, 0, cos θ)``), ``float[..., 4]``."""
    xp = Q.array_module(theta)
    h = 0.5 * xp.asarray(theta)
    z = xp.zeros_like(h)
    return xp.stack([z, xp.sin(h), z, xp.cos(h)], -1)


def mirror_rotations(rotations: np.ndarray, offsets: np.ndarray, perm: np.ndarray):
    """The rig mirrored through the plane ``x = 0`` with joints permuted by ``perm`` (NumPy).

    A reflection ``M = diag(-1, 1, 1)`` turns a rotation ``R`` into ``M R M``: the
    quaternion ``(x, y, z, w)`` becomes ``(x, -y, -z, w)``, and an offset ``v`` becomes ``M v``.

    Returns:
      ``(float32[F, J, 4], float32[J, 3])``.
    """
    q = np.array(np.asarray(rotations)[:, perm], np.float32)
    q[..., 1:3] *= -1.0
    o = np.array(np.asarray(offsets)[perm], np.float32)
    o[..., 0] *= -1.0
    return q, o
