"""Activations, priority-layered blend weights and step durations (SPEC §5).

All kernels here are for one character (axis ``A`` of slots) and are vmapped by the
crowd engine; they are plain jnp, branch-free and fixed-shape.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def layered_weights(priority: jax.Array, activation: jax.Array, mask: jax.Array):
    """Priority-layered blend weights (SPEC §5).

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
    same = (priority[:, None] == priority[None, :]) & mask[:, None] & mask[None, :]
    level_sum = jnp.sum(jnp.where(same, a[None, :], 0.0), axis=1)  # s of each slot's level
    take = jnp.minimum(level_sum, 1.0)
    # One representative per level (its lowest slot) so each level counts once.
    n = priority.shape[0]
    lower = jnp.asarray(np.tril(np.ones((n, n), bool), -1))  # lower[i, j]: j < i
    rep = mask & ~jnp.any(same & lower, axis=1)
    higher = (priority[None, :] > priority[:, None]) & rep[None, :]  # [i, j]: level j above i
    factor = jnp.where(higher, 1.0 - take[None, :], 1.0)
    rem_before = jnp.prod(factor, axis=1)
    safe_s = jnp.where(level_sum > 0, level_sum, 1.0)
    w = jnp.where(mask & (level_sum > 0), rem_before * take * a / safe_s, 0.0)
    neutral = jnp.clip(1.0 - jnp.sum(w), 0.0, 1.0)
    return w, neutral


def weighted_duration(votes: jax.Array, shares: jax.Array, idle_step):
    """``Σ v d / Σ v`` (SPEC eq. 6 with the blend weights as votes); ``idle_step`` if no vote.

    Args:
      votes: ``float[A]`` votes (0 for slots that do not vote).
      shares: ``float[A]`` each slot's share of the step.
      idle_step: the duration of a step nobody votes on.

    Returns:
      ``(duration float[], voted bool[])``.
    """
    total = jnp.sum(votes)
    voted = total > 0
    safe = jnp.where(voted, total, 1.0)
    d = jnp.where(voted, jnp.sum(votes * shares) / safe, idle_step)
    return d.astype(shares.dtype), voted


def ramp_advance(ramp: jax.Array, slope: jax.Array, h):
    """The activation ramp after ``h`` seconds of real time (clipped to ``[0, 1]``)."""
    return jnp.clip(ramp + slope * h, 0.0, 1.0)


def activation_cap(tau, total, fade_out, cyclic):
    """The automatic stop of a non-cyclic clip: ``(τ_end - τ) / fade_out`` (SPEC §4).

    With a fade of 0 the cap is 1 before the end and 0 at it; for cyclic clips it is 1.
    """
    left = total - tau
    safe_f = jnp.where(fade_out > 0, fade_out, 1.0)
    cap = jnp.where(fade_out > 0, left / safe_f, jnp.where(left > 0, 1.0, 0.0))
    cap = jnp.clip(cap, 0.0, 1.0)
    return jnp.where(cyclic, jnp.ones_like(cap), cap)
