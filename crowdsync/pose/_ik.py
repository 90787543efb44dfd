"""Analytic two-bone leg IK (hip, knee, ankle) and the rigid foot.

**The leg.** Given the hip ``H``, the blended knee ``K`` and ankle ``A`` of a pose and an
ankle target ``T``, the thigh and shin keep their lengths ``l1 = |K - H|`` and
``l2 = |A - K|`` (exactly: the knee is placed on the circle where two spheres meet) and
the knee bends in the plane that contains the hip-target axis and the blended pose's knee
direction (the pole: the blended knee's offset from that axis). A target farther than the
leg reaches is handled as Kovar, Schreiner and Gleicher (Footskate cleanup for motion
capture editing, SCA 2002) do: both bones may lengthen by up to ``max_stretch`` (a few
per cent, which a viewer does not see, against a knee that snaps straight and an ankle
that misses); beyond that the reach is clamped and the ankle stops short on the hip-target
line (the miss is reported). A target closer than ``|l1 - l2|`` folds the leg. A blended
leg that is straight gives no pole; then the knee bends towards ``hint`` (the foot's
direction, so knees bend forwards), and if that is degenerate too, towards any
perpendicular. A leg that is nearly straight (``straight``) gives an unreliable one: its
knee's offset loses any part that points against ``hint``, so a knee that the blend left a
few millimetres behind its hip-ankle line bends forwards as the IK folds the leg, instead
of folding it backwards (hyperextended).

**The foot** is a rigid body carried by the ankle: :func:`turn_foot` turns the ankle's
descendants about the vertical through a pivot and moves them with it, so every distance
inside the foot is kept.

Gradient-free and pure JAX: one character's leg per call, any leading batch axes.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

DEFAULT_MAX_STRETCH = 0.03
"""Largest lengthening of both leg bones (fraction) before the reach is clamped."""

_EPS = 1e-9


class LegSolution(NamedTuple):
    """The result of :func:`two_bone_ik` (batch shape ``[...]``).

    Attributes:
      knee: ``float32[..., 3]`` the knee.
      ankle: ``float32[..., 3]`` the ankle (the target where it is reached).
      reach: ``float32[...]`` the hip-target distance.
      stretch: ``float32[...]`` the factor both bones were lengthened by (1: none).
      miss: ``float32[...]`` distance from the ankle to the target (0 where reached).
    """

    knee: jax.Array
    ankle: jax.Array
    reach: jax.Array
    stretch: jax.Array
    miss: jax.Array


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def _norm(x):
    return jnp.sqrt(_dot(x, x))


def _unit(x):
    n = _norm(x)
    return x / jnp.maximum(n, _EPS)[..., None], n


def _reject(v, u):
    """``v`` without its component along the unit vector ``u``."""
    return v - _dot(v, u)[..., None] * u


def _any_perpendicular(u):
    """A unit vector perpendicular to the unit vector ``u``."""
    ref = jnp.where((jnp.abs(u[..., 0]) < 0.9)[..., None],
                    jnp.broadcast_to(jnp.asarray([1.0, 0.0, 0.0], u.dtype), u.shape),
                    jnp.broadcast_to(jnp.asarray([0.0, 0.0, 1.0], u.dtype), u.shape))
    return _unit(_reject(ref, u))[0]


def two_bone_ik(hip, knee, ankle, target, *, hint=None, max_stretch=DEFAULT_MAX_STRETCH,
                straight=0.0) -> LegSolution:
    """Places the knee and ankle of a leg so the ankle reaches ``target`` (module docstring).

    Args:
      hip: ``float32[..., 3]`` the hip (not moved).
      knee: ``float32[..., 3]`` the blended pose's knee (gives the thigh length and the pole).
      ankle: ``float32[..., 3]`` the blended pose's ankle (gives the shin length).
      target: ``float32[..., 3]`` where the ankle should go.
      hint: ``float32[..., 3]`` the direction the knee bends towards when the blended leg is
        straight (default: any perpendicular).
      max_stretch: ``float`` (may be traced) largest lengthening of both bones, a fraction.
      straight: ``float`` (may be traced) the knee's offset from the hip-target axis, as a
        fraction of the thigh, below which the leg counts as nearly straight: there the
        offset's component against ``hint`` is removed, and above it that correction fades
        out linearly, to none at twice the offset (a bent knee keeps its own direction).
        0: off. Needs ``hint``.

    Returns:
      :class:`LegSolution`. Bone lengths are exact wherever ``stretch == 1``.
    """
    hip, knee, ankle, target = (jnp.asarray(x, jnp.float32) for x in (hip, knee, ankle, target))
    l1 = _norm(knee - hip)
    l2 = _norm(ankle - knee)
    u, d = _unit(target - hip)
    # A target on the hip: keep the blended leg's direction.
    u = jnp.where((d > _EPS)[..., None], u, _unit(ankle - hip)[0])
    lmax = l1 + l2
    s_max = 1.0 + jnp.asarray(max_stretch, jnp.float32)
    stretch = jnp.clip(d / jnp.maximum(lmax, _EPS), 1.0, s_max)
    a = l1 * stretch
    b = l2 * stretch
    dc = jnp.clip(d, jnp.abs(l1 - l2), lmax * stretch)
    x = (a * a - b * b + dc * dc) / (2.0 * jnp.maximum(dc, _EPS))
    h = jnp.sqrt(jnp.maximum(a * a - x * x, 0.0))
    # The knee direction: the blended knee's offset from the hip-target axis.
    off = _reject(knee - hip, u)
    if hint is None:
        alt = _any_perpendicular(u)
    else:
        alt, an = _unit(_reject(jnp.asarray(hint, jnp.float32), u))
        ok = an > 1e-6
        alt = jnp.where(ok[..., None], alt, _any_perpendicular(u))
        # A nearly straight knee's offset loses what points backwards (against the hint).
        lim = jnp.asarray(straight, jnp.float32) * l1
        fade = jnp.clip(2.0 - _norm(off) / jnp.maximum(lim, _EPS), 0.0, 1.0)
        back = jnp.maximum(-_dot(off, alt), 0.0) * fade
        off = off + jnp.where(ok & (lim > 0), back, 0.0)[..., None] * alt
    pole, pn = _unit(off)
    # A knee (nearly) on the axis gives no direction; below 1e-3 of the thigh its rounding
    # would tilt the pole off the axis' normal plane (and the bones off their lengths).
    pole = jnp.where((pn > 1e-3 * jnp.maximum(l1, _EPS))[..., None], pole, alt)
    pole = _unit(_reject(pole, u))[0]  # exactly normal to the axis, to float rounding
    new_ankle = hip + dc[..., None] * u
    new_knee = hip + x[..., None] * u + h[..., None] * pole
    return LegSolution(knee=new_knee, ankle=new_ankle, reach=d, stretch=stretch,
                       miss=_norm(new_ankle - target))


def yaw_rotate(v, angle):
    """Turns ``float32[..., 3]`` vectors by ``angle`` (radians, ``[...]``) about ``+Y``.

    Positive angles turn ``+Z`` towards ``+X`` (the convention of the pose placement).
    """
    c, s = jnp.cos(angle), jnp.sin(angle)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    return jnp.stack([x * c + z * s, y, z * c - x * s], axis=-1)


def yaw_of(v):
    """``float32[...]``: the heading of a vector's horizontal part (0 along ``+Z``)."""
    return jnp.arctan2(v[..., 0], v[..., 2])


def turn_foot(points, pivot, new_pivot, angle):
    """Moves a rigid foot: turns ``points`` by ``angle`` about the vertical through ``pivot``
    and carries ``pivot`` to ``new_pivot``.

    Args:
      points: ``float32[..., P, 3]`` the foot's joints.
      pivot: ``float32[..., 3]`` the point turned about.
      new_pivot: ``float32[..., 3]`` where that point goes.
      angle: ``float32[...]`` radians about ``+Y``.

    Returns:
      ``float32[..., P, 3]``; every distance between the points is kept.
    """
    rel = points - pivot[..., None, :]
    return new_pivot[..., None, :] + yaw_rotate(rel, angle[..., None])
