"""Activations, priority-layered blend weights and step durations.

All kernels here are for one character (axis ``A`` of slots) and are vmapped by the
crowd engine; they are plain jnp, branch-free and fixed-shape.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def layered_weights(priority: jax.Array, activation: jax.Array, mask: jax.Array):
    """Priority-layered blend weights.

    Going from the highest priority level down with ``rem = 1``, a level whose activations
    sum to ``s > 0`` takes ``rem * min(1, s)``, shared in proportion to the activations,
    and ``rem`` shrinks by that. The neutral motion takes the final ``rem``.

    Args:
      priority: ``float[A]`` priorities (higher wins; equal values form one level).
      activation: ``float[A]`` activations in ``[0, 1]``.
      mask: ``bool[A]`` which slots take part.

    Returns:
      ``(weights float[A], neutral float[])``: weights are 0 outside ``mask``; they and the
      neutral weight sum to 1.
    """
    a = jnp.where(mask, jnp.clip(activation, 0.0, 1.0), 0.0)
    n = priority.shape[0]
    # Pairwise over the static, small slot axis as [A, A] arrays (row i, column j), each sum
    # and product written out column by column in slot order (no small-axis reductions):
    # the same operations, in the same order, as one scalar loop per slot, in a few
    # vector ops instead of O(A^2) scalar ones (the XLA engine's compile follows the count).
    same = (priority[:, None] == priority[None, :]) & mask[:, None] & mask[None, :]
    level_sum = _add(_columns(jnp.where(same, a[None, :], 0.0)))
    take = jnp.minimum(level_sum, 1.0)
    # One representative per level (its lowest slot) so each level counts once.
    lower = np.tri(n, n, -1, dtype=bool)  # [j, k]: k < j
    rep = mask & ~_or(_columns(same & lower), jnp.zeros((n,), bool))
    above = rep[None, :] & (priority[None, :] > priority[:, None])
    rem_before = _mul(_columns(jnp.where(above, 1.0 - take[None, :], 1.0)), jnp.ones_like(a))
    safe_s = jnp.where(level_sum > 0, level_sum, 1.0)
    w = jnp.where(mask & (level_sum > 0), rem_before * take * a / safe_s, 0.0)
    neutral = jnp.clip(1.0 - _add([w[i] for i in range(n)]), 0.0, 1.0)
    return w, neutral


def _columns(x):
    """The columns of a ``[A, A]`` array, in order."""
    return [x[:, j] for j in range(x.shape[1])]


def _mul(xs, first):
    out = first
    for x in xs:
        out = out * x
    return out


def _add(xs):
    out = xs[0]
    for x in xs[1:]:
        out = out + x
    return out


def _or(xs, first=None):
    out = jnp.zeros((), bool) if first is None else first
    for x in xs:
        out = out | x
    return out


def weighted_duration(votes: jax.Array, shares: jax.Array, idle_step):
    """``Σ v d / Σ v`` (the paper's eq. 6 with the blend weights as votes); ``idle_step`` if no vote.

    Args:
      votes: ``float[A]`` votes (0 for slots that do not vote).
      shares: ``float[A]`` each slot's share of the step.
      idle_step: the duration of a step nobody votes on.

    Returns:
      ``(duration float[], voted bool[])``.
    """
    total = _add([votes[i] for i in range(votes.shape[0])])
    voted = total > 0
    safe = jnp.where(voted, total, 1.0)
    vd = votes * shares
    d = jnp.where(voted, _add([vd[i] for i in range(vd.shape[0])]) / safe, idle_step)
    return d.astype(shares.dtype), voted


def ramp_advance(ramp: jax.Array, slope: jax.Array, h):
    """The activation ramp after ``h`` seconds of real time (clipped to ``[0, 1]``)."""
    return jnp.clip(ramp + slope * h, 0.0, 1.0)


def activation_cap(tau, total, fade_out, cyclic):
    """The automatic stop of a non-cyclic clip: ``(τ_end - τ) / fade_out``.

    With a fade of 0 the cap is 1 before the end and 0 at it; for cyclic clips it is 1.
    """
    left = total - tau
    safe_f = jnp.where(fade_out > 0, fade_out, 1.0)
    cap = jnp.where(fade_out > 0, left / safe_f, jnp.where(left > 0, 1.0, 0.0))
    cap = jnp.clip(cap, 0.0, 1.0)
    return jnp.where(cyclic, jnp.ones_like(cap), cap)
