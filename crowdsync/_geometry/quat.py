"""Unit quaternions for joint rotations: products, conversions, interpolation, blending.

**Convention.** A quaternion is an array ``[..., 4]`` in the order ``(x, y, z, w)``: vector
part first, scalar last, as glTF, USD's ``GfQuat`` storage and SciPy use. Products are
Hamilton's (``i j = k``), rotations are active and right-handed, and a quaternion acts on
column vectors like the matrices of :mod:`crowdsync._geometry.fk`: ``rotate(q, v)`` is
``q v q*`` and equals ``quat_to_matrix(q) @ v``; ``quat_multiply(a, b)`` is the rotation
``b`` followed by ``a`` (matrix ``A @ B``). ``q`` and ``-q`` are the same rotation.

**Host and device.** Every function works on NumPy arrays (computing in their dtype, e.g.
float64 on the host, and returning NumPy) and on JAX arrays or tracers (pure ``jnp``:
jit-able, vmap-able, differentiable where the rotation is); the module picks ``numpy`` when
every array argument is a NumPy array or a Python number, ``jax.numpy`` otherwise.

**Blending.** :func:`quat_blend` is the weighted sum of hemisphere-aligned quaternions,
normalized (each quaternion's sign is chosen so that it lies in the hemisphere of the one
with the largest weight), optionally followed by ``refine`` power-iteration steps towards
the exact weighted average of Markley et al. (2007), the unit eigenvector of largest
eigenvalue of ``M = Σ wᵢ qᵢ qᵢᵀ``. That average maximizes ``Σ wᵢ (qᵢ·q)²``, i.e. it
minimizes the weighted sum of squared chordal (Frobenius) distances between the rotation
matrices, so it is the maximum-likelihood mean of rotations, does not depend on the signs
of the inputs and is invariant to relabelling; the normalized sum maximizes ``Σ wᵢ |qᵢ·q|``
instead, which agrees to second order in the spread. Measured against the float64
eigenvector average on random weighted sets (``K`` = 2..8 rotations, all within a
geodesic angle ``s`` of one another, ``benchmarks/quat_blend.py``):

===========  ====================  ====================  ====================
spread s     refine=0 (max / p99)  refine=1 (max / p99)  refine=2 (max / p99)
===========  ====================  ====================  ====================
0.1 rad      1.1e-5 / 6.1e-6       4.3e-9 / 1.9e-9       1.9e-12 / 6.5e-13
0.5 rad      1.3e-3 / 7.6e-4       1.2e-5 / 5.9e-6       1.7e-7 / 5.1e-8
1.0 rad      1.2e-2 / 6.3e-3       5.1e-4 / 2.0e-4       2.3e-5 / 7.1e-6
2.0 rad      1.0e-1 / 5.8e-2       2.0e-2 / 8.0e-3       4.7e-3 / 1.2e-3
3.0 rad      5.3e-1 / 2.6e-1       3.1e-1 / 9.4e-2       2.2e-1 / 3.6e-2
===========  ====================  ====================  ====================

(geodesic error in radians, float64, 20 000 sets per spread; in float32 under ``jit``
the same, floored at 3e-7 rad). The normalized sum's error grows as ``s³``; one power
step takes it to ``s⁵``-like orders.

The default ``refine=1`` is the normalized sum plus one power step; each step multiplies
the error by about ``λ₂/λ₁`` of ``M`` (small when the rotations are clustered, as the
poses of synchronized clips are).
"""

from __future__ import annotations

from typing import Sequence

import jax.numpy as jnp
import numpy as np

AXES = "XYZ"


def array_module(*xs):
    """``numpy`` when every argument is a NumPy array or a Python/NumPy scalar, else ``jax.numpy``."""
    for x in xs:
        if x is None or isinstance(x, (np.ndarray, np.generic, int, float, bool)):
            continue
        return jnp
    return np


def identity(shape: Sequence[int] = (), dtype=np.float32) -> np.ndarray:
    """Identity quaternions ``(0, 0, 0, 1)`` of batch shape ``shape`` (NumPy)."""
    q = np.zeros(tuple(shape) + (4,), dtype)
    q[..., 3] = 1.0
    return q


def quat_multiply(a, b):
    """Hamilton product ``a ⊗ b``: the rotation ``b`` followed by ``a``.

    Args:
      a, b: ``float[..., 4]`` quaternions ``(x, y, z, w)`` (broadcast against each other).

    Returns:
      ``float[..., 4]``.
    """
    xp = array_module(a, b)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return xp.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


def quat_conjugate(q):
    """``q*``: the inverse rotation of a unit quaternion, ``float[..., 4]``."""
    xp = array_module(q)
    return xp.concatenate([-q[..., :3], q[..., 3:]], axis=-1)


def quat_rotate(q, v):
    """Rotates vectors: ``q v q*`` for unit ``q``.

    Args:
      q: ``float[..., 4]``.
      v: ``float[..., 3]`` (broadcast against ``q``'s batch shape).

    Returns:
      ``float[..., 3]``.
    """
    xp = array_module(q, v)
    u = q[..., :3]
    w = q[..., 3:]
    # v + 2 w (u × v) + 2 u × (u × v), the expansion of q v q* for |q| = 1.
    t = 2.0 * xp.cross(u, v)
    return v + w * t + xp.cross(u, t)


def quat_normalize(q, eps: float = 1e-12):
    """``q / |q|``; a zero quaternion becomes the identity."""
    xp = array_module(q)
    n = xp.sqrt(xp.sum(q * q, axis=-1, keepdims=True))
    ok = n > eps
    ident = xp.asarray([0.0, 0.0, 0.0, 1.0], dtype=q.dtype)
    return xp.where(ok, q / xp.where(ok, n, 1.0), ident)


def quat_to_matrix(q):
    """Rotation matrices of unit quaternions.

    Args:
      q: ``float[..., 4]`` ``(x, y, z, w)``.

    Returns:
      ``float[..., 3, 3]`` acting on column vectors (``R @ v == quat_rotate(q, v)``).
    """
    xp = array_module(q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return xp.stack([
        xp.stack([1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy)], -1),
        xp.stack([2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx)], -1),
        xp.stack([2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy)], -1),
    ], -2)


def quat_from_matrix(m):
    """Unit quaternions of rotation matrices (Shepperd's method, branch-free).

    Of the four candidate formulas (one per largest of ``w², x², y², z²``) each element
    uses the best conditioned one, so the result is accurate for every rotation,
    including half turns. The sign is ``w >= 0`` where ``w`` is the largest component.

    Args:
      m: ``float[..., 3, 3]`` rotation matrices (column-vector convention).

    Returns:
      ``float[..., 4]`` ``(x, y, z, w)``, normalized.
    """
    xp = array_module(m)
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4·(component)² for each candidate, and the candidate quaternions times that component·4.
    cands = xp.stack([
        xp.stack([m21 - m12, m02 - m20, m10 - m01, 1 + m00 + m11 + m22], -1),   # w largest
        xp.stack([1 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12], -1),   # x largest
        xp.stack([m01 + m10, 1 - m00 + m11 - m22, m12 + m21, m02 - m20], -1),   # y largest
        xp.stack([m02 + m20, m12 + m21, 1 - m00 - m11 + m22, m10 - m01], -1),   # z largest
    ], -2)
    diag = xp.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22,
                     1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    best = xp.argmax(diag, axis=-1)
    pick = xp.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    return quat_normalize(pick)


def quat_from_axis_angle(axis, angle):
    """Rotation by ``angle`` radians about the unit vector ``axis``.

    Args:
      axis: ``float[..., 3]`` unit axes.
      angle: ``float[...]``.

    Returns:
      ``float[..., 4]``.
    """
    xp = array_module(axis, angle)
    h = 0.5 * xp.asarray(angle)
    return xp.concatenate([axis * xp.sin(h)[..., None], xp.cos(h)[..., None]], axis=-1)


def quat_from_euler(angles, order):
    """Composes rotations about coordinate axes, the first listed outermost.

    ``order="ZXY"`` gives ``q = qz ⊗ qx ⊗ qy`` (matrix ``Rz @ Rx @ Ry``), the BVH
    convention for channels listed ``Zrotation Xrotation Yrotation``; for a convention
    that applies the first listed axis first (ASF ``axis ... XYZ``: ``Rz Ry Rx``), pass the
    axes reversed. Any of the 27 sequences (including repeated axes like ``ZXZ``) works.

    Args:
      angles: ``float[..., K]`` radians, in the listed order.
      order: a string of ``K`` letters from ``XYZ``, or ``int[..., K]`` axes (0 = X,
        1 = Y, 2 = Z) broadcast against ``angles`` (per-joint orders, may be traced).

    Returns:
      ``float[..., 4]``.
    """
    if isinstance(order, str):
        up = order.upper()
        if not up or any(c not in AXES for c in up):
            raise ValueError(f"order: expected letters from 'XYZ' like 'ZXY', got {order!r}")
        order = np.array([AXES.index(c) for c in up], np.int32)
    xp = array_module(angles, order)
    k = angles.shape[-1]
    order = xp.broadcast_to(xp.asarray(order), angles.shape)
    eye = xp.eye(3, dtype=angles.dtype)
    axes = eye[order]  # [..., K, 3]
    q = quat_from_axis_angle(axes, angles)
    out = q[..., 0, :]
    for i in range(1, k):
        out = quat_multiply(out, q[..., i, :])
    return out


def quat_align(q, ref):
    """``q`` with its sign flipped where it lies in the other hemisphere from ``ref`` (``q·ref < 0``)."""
    xp = array_module(q, ref)
    d = xp.sum(q * ref, axis=-1, keepdims=True)
    return xp.where(d < 0, -q, q)


def quat_continuous(q, axis: int = 0):
    """Signs flipped along ``axis`` so that consecutive quaternions have ``q[i]·q[i+1] >= 0`` (NumPy)."""
    q = np.moveaxis(np.asarray(q), axis, 0)
    if q.shape[0] < 2:
        return np.moveaxis(q.copy(), 0, axis)
    d = np.sum(q[1:] * q[:-1], axis=-1)
    flip = np.concatenate([np.ones((1,) + d.shape[1:]), np.cumprod(np.where(d < 0, -1.0, 1.0), axis=0)])
    return np.moveaxis(q * flip[..., None].astype(q.dtype), 0, axis)


def quat_nlerp(a, b, t):
    """Normalized linear interpolation from ``a`` (``t = 0``) to ``b`` (``t = 1``), shorter arc.

    Args:
      a, b: ``float[..., 4]``.
      t: ``float[...]``.
    """
    xp = array_module(a, b, t)
    b = quat_align(b, a)
    t = xp.asarray(t)[..., None]
    return quat_normalize(a + t * (b - a))


def quat_slerp(a, b, t):
    """Spherical linear interpolation along the shorter arc (constant angular speed).

    Falls back to :func:`quat_nlerp` below an angle of 1e-4 rad between ``a`` and ``b``,
    where both agree to float32 precision and ``sin`` of the angle would lose digits.

    Args:
      a, b: ``float[..., 4]`` unit quaternions.
      t: ``float[...]``.
    """
    xp = array_module(a, b, t)
    b = quat_align(b, a)
    d = xp.clip(xp.sum(a * b, axis=-1), -1.0, 1.0)
    theta = xp.arccos(d)
    small = theta < 1e-4
    s = xp.sin(xp.where(small, 1.0, theta))
    t = xp.asarray(t)
    wa = xp.where(small, 1.0 - t, xp.sin((1.0 - t) * theta) / s)
    wb = xp.where(small, t, xp.sin(t * theta) / s)
    return quat_normalize(wa[..., None] * a + wb[..., None] * b)


def quat_angle(a, b):
    """Geodesic angle in radians between the rotations ``a`` and ``b`` (``float[...]``, in ``[0, π]``)."""
    xp = array_module(a, b)
    # atan2 of the relative rotation's parts: accurate near 0 (arccos of a dot product
    # loses half the digits there).
    r = quat_multiply(quat_conjugate(a), b)
    return 2.0 * xp.arctan2(xp.sqrt(xp.sum(r[..., :3] ** 2, axis=-1)), xp.abs(r[..., 3]))


def quat_blend(q, weights, refine: int = 1, axis: int = -2):
    """Weighted average of ``K`` rotations (see the module docstring for the method and its error).

    Args:
      q: ``float[..., K, 4]`` unit quaternions (any signs).
      weights: ``float[..., K]`` non-negative weights (need not sum to 1), broadcast
        against ``q``'s batch shape. Where they are all zero the result is the identity.
      refine: static number of power-iteration steps towards the eigenvector (Markley)
        average after the hemisphere-aligned normalized sum.
      axis: the ``K`` axis of ``q`` (the last batch axis by default).

    Returns:
      ``float[..., 4]`` unit quaternions.
    """
    xp = array_module(q, weights)
    if axis != -2:
        q = xp.moveaxis(q, axis, -2)
    # The reference by a one-hot sum, not a gather: weights may be shared by all joints
    # (``[K]`` against ``q [J, K, 4]``), and a sum vectorizes where a gather does not
    # (2x faster for a crowd frame).
    k = weights.shape[-1]
    onehot = xp.arange(k).reshape((1,) * (weights.ndim - 1) + (k,)) == xp.argmax(weights, axis=-1)[..., None]
    onehot = xp.broadcast_to(onehot, q.shape[:-1])
    weights = xp.broadcast_to(weights, q.shape[:-1])
    w = weights[..., None]
    ref = xp.sum(xp.where(onehot[..., None], q, 0.0), axis=-2, keepdims=True)
    aligned = quat_align(q, ref)
    m = quat_normalize(xp.sum(w * aligned, axis=-2))
    for _ in range(int(refine)):
        # One power step on M = Σ wᵢ qᵢ qᵢᵀ: M m = Σ wᵢ (qᵢ·m) qᵢ (signs cancel).
        d = xp.sum(aligned * m[..., None, :], axis=-1, keepdims=True)
        m = quat_normalize(xp.sum(w * d * aligned, axis=-2))
    return m
