"""The discrete core: extended indexing, planning rules 1–3, joins, leaves.

Kernels for one character: slots on axis ``A``, window rows on axis ``K = nk + 1``
(row 0 is the current step). Fixed shapes, no Python control flow on traced values; the
slot loops of rule 3 and of the leave pass are ``jax.lax.fori_loop`` over the static ``A``
(compiled once, not unrolled); only the small reductions of :func:`combine_slots` are
written out over the slot axis.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .algebra import Phase, combine_jnp
from .clips import LibraryArrays
from .codes import Entry

DS = jnp.int8(Phase.DS)
ERR = jnp.int8(Phase.ERR)

# --- extended indexing -------------------------------------------------------

def clip_info(lib: LibraryArrays, clip: jax.Array):
    """Per-slot clip facts: ``(length int32, cyclic bool, total float)``."""
    c = jnp.clip(clip, 0, lib.length.shape[0] - 1)
    return (jnp.take(lib.length, c, mode="clip"), jnp.take(lib.cyclic, c, mode="clip"),
            jnp.take(lib.total, c, mode="clip"))


def _flat(lib: LibraryArrays, clip, e, width):
    c = jnp.clip(clip, 0, lib.length.shape[0] - 1)
    return c * width + jnp.clip(e, 0, width - 1)


def phase_at(lib: LibraryArrays, clip, e):
    """Phase of bounded element ``e`` (``min(e, n)`` past the end shows the last phase)."""
    w = lib.phases.shape[1]
    return jnp.take(lib.phases.reshape(-1), _flat(lib, clip, e, w), mode="clip")


def duration_at(lib: LibraryArrays, clip, e, n, cyclic):
    """Motion time of bounded element ``e``; 0 past the end of a non-cyclic clip."""
    w = lib.durations.shape[1]
    d = jnp.take(lib.durations.reshape(-1), _flat(lib, clip, e, w), mode="clip")
    return jnp.where(cyclic | (e < n), d, jnp.zeros_like(d))


def start_at(lib: LibraryArrays, clip, e):
    """Sequence time at which bounded element ``e`` starts (the end past the end)."""
    w = lib.starts.shape[1]
    return jnp.take(lib.starts.reshape(-1), _flat(lib, clip, e, w), mode="clip")


def next_index(e, n, cyclic):
    """The bounded index one element on: ``(e + 1) mod n`` cyclic, ``min(e + 1, n)`` not."""
    safe_n = jnp.maximum(n, 1)
    return jnp.where(cyclic, (e + 1) % safe_n, jnp.minimum(e + 1, n)).astype(e.dtype)


def offset_index(e0, r, n, cyclic):
    """Bounded index ``r`` elements after ``e0``."""
    safe_n = jnp.maximum(n, 1)
    return jnp.where(cyclic, (e0 + r) % safe_n, jnp.minimum(e0 + r, n)).astype(e0.dtype)


def past_end(e, n, cyclic):
    return ~cyclic & (e >= n)


# --- combinations ---------------------------------------------------------------------

def unrolled_reduce(op, x, axis):
    """``op``-reduction over a small static ``axis`` written as elementwise ops.

    XLA:CPU turns small-axis reductions into slow loops or YNNPACK fusions; explicit ops
    on slices fuse into one loop.
    """
    parts = [jax.lax.index_in_dim(x, i, axis, keepdims=False) for i in range(x.shape[axis])]
    out = parts[0]
    for p in parts[1:]:
        out = op(out, p)
    return out


def combine_slots(phases, mask, axis=0):
    """Combination over slots of ``phases`` where ``mask`` (others count as ``DS``)."""
    p = jnp.where(mask, phases, DS)
    fl = jnp.int8(Phase.FL)
    any_ = lambda c: unrolled_reduce(jnp.logical_or, c, axis)  # noqa: E731
    any_fl = any_(p == fl)
    any_err = any_(p == ERR)
    any_rs = any_(p == jnp.int8(Phase.RS))
    any_ls = any_(p == jnp.int8(Phase.LS))
    m = unrolled_reduce(jnp.maximum, p, axis)
    out = jnp.where(any_err | (any_rs & any_ls), ERR, m)
    return jnp.where(any_fl, fl, out)


def stable_order(key):
    """``jnp.argsort(key, stable=True)`` of a short ``[A]`` key without a sort: each slot's
    rank counts the slots that come before it (a fixed network of ``A²`` comparisons; NaN
    last and ``-0 == +0``, as JAX's sort keys), and slot ``i`` goes to place ``rank[i]``."""
    a = key.shape[-1]
    idx = jnp.arange(a)
    ki, kj = key[:, None], key[None, :]
    if jnp.issubdtype(key.dtype, jnp.floating):
        j_first = (kj < ki) | (jnp.isnan(ki) & ~jnp.isnan(kj))
        i_first = (ki < kj) | (jnp.isnan(kj) & ~jnp.isnan(ki))
    else:
        j_first, i_first = kj < ki, ki < kj
    before = j_first | (~i_first & (idx[None, :] < idx[:, None]))  # [i, j]: slot j comes before slot i
    rank = jnp.sum(before, axis=1, dtype=jnp.int32)
    return jnp.sum(jnp.where(rank[None, :] == idx[:, None], idx[None, :], 0), axis=1, dtype=jnp.int32)


def priority_order(priority):
    """Slot indices by priority, highest first, ties by the lower slot (``int32[A]``)."""
    return stable_order(-priority)


# --- planning one row  ---------------------------------------------

def plan_row(lib, clip, priority, prev_e, participants, n, cyclic):
    """Plans row ``j + 1`` from row ``j``.

    Args:
      lib: the library arrays.
      clip: ``int32[A]`` clip ids.
      priority: ``float[A]``.
      prev_e: ``int32[A]`` bounded element indices at row ``j``.
      participants: ``bool[A]`` slots planned into the new row.
      n, cyclic: ``int32[A]``, ``bool[A]`` clip lengths and loop flags.

    Returns:
      ``(e int32[A], adv bool[A], released bool[A], info)``: the new row's indices,
      which slots advanced, which were released (rule 3), and ``info = (rule int32[],
      constraint int8[], candidates int8[A])``: the rule used, rule 2's constraint phase
      and the candidates' phases.
    """
    cand = next_index(prev_e, n, cyclic)
    pc = phase_at(lib, clip, cand)
    ph = phase_at(lib, clip, prev_e)
    ok1 = combine_slots(pc, participants) != ERR

    # Rule 2: the highest-priority foot candidate sets the constraint.
    foot = participants & ((pc == Phase.RS) | (pc == Phase.LS))
    score = jnp.where(foot, priority, -jnp.inf)
    best = jnp.argmax(score)  # first index among equal maxima: the lower slot
    x = pc[best]
    opposite = jnp.int8(3) - x  # RS <-> LS
    hold2 = participants & (pc == opposite)
    p2 = jnp.where(hold2, ph, pc)
    ok2 = combine_slots(p2, participants) != ERR

    # Rule 3: greedy by priority (a fori_loop: compiled once, not unrolled A times).
    order = priority_order(priority)

    def greedy(k, c):
        run, hold3, rel3 = c
        i = order[k]
        take = participants[i]
        c_adv = combine_jnp(run, pc[i])
        c_hold = combine_jnp(run, ph[i])
        can_adv = c_adv != ERR
        can_hold = c_hold != ERR
        h = take & ~can_adv & can_hold
        r = take & ~can_adv & ~can_hold
        run = jnp.where(take & can_adv, c_adv, jnp.where(h, c_hold, run))
        return run, hold3.at[i].set(h), rel3.at[i].set(r)

    _, hold3, rel3 = jax.lax.fori_loop(
        0, clip.shape[0], greedy, (DS, jnp.zeros_like(participants), jnp.zeros_like(participants)))

    hold = jnp.where(ok1, jnp.zeros_like(hold2), jnp.where(ok2, hold2, hold3))
    released = jnp.where(ok1 | ok2, jnp.zeros_like(rel3), rel3)
    e = jnp.where(hold, prev_e, cand)
    rule = jnp.where(ok1, 1, jnp.where(ok2, 2, 3)).astype(jnp.int32)
    info = (rule, x.astype(jnp.int8), jnp.where(participants, pc, DS))
    return e, participants & ~hold, released & participants, info


# --- joins -----------------------------------------------------------------------------

def row_combination(phases, present, released):
    """``int8[K]``: each window row's combined support (released slots count as DS)."""
    return combine_slots(phases, present & ~released, axis=0)


def hold_count(lib, clip, e0, dc, join_rate, hold_ok, k_rows):
    """``int32[]``: the rows a joiner's entry element ``e0`` is shown in (held ``m - 1`` times).

    A join at a step's start whose duration ``dc`` stays frozen plays its whole entry
    element in that step unless it is held: where ``hold_ok``, ``m`` is one plus the number
    of ``k`` in ``1 .. k_rows - 1`` with ``L[e0] > k · join_rate · dc`` (``ceil(L[e0] /
    (join_rate · dc))`` capped at ``k_rows``, computed without a division), else 1, so the
    joiner plays at most ``join_rate`` times its own pace there (while ``m < k_rows``).
    """
    n, cyclic, _ = clip_info(lib, clip)
    l0 = duration_at(lib, clip, e0, n, cyclic)
    lim = join_rate * dc
    m = 1 + sum((l0 > float(k) * lim).astype(jnp.int32) for k in range(1, k_rows))
    return jnp.where(hold_ok, m, 1).astype(jnp.int32)


def entry_rows(lib, clip, e0, k_rows, m=1):
    """Bounded indices of a clip entering at ``e0`` (``int32[K]``): ``e0`` in the first ``m``
    rows (held), then ``e0 + 1``, ``e0 + 2`` ... (``m = 1``: ``e0 .. e0 + K - 1``)."""
    n, cyclic, _ = clip_info(lib, clip)
    r = jnp.arange(k_rows, dtype=e0.dtype)
    step = jnp.maximum(r - (jnp.asarray(m, e0.dtype) - 1), 0).astype(e0.dtype)
    return offset_index(e0 + jnp.zeros_like(r), step, n, cyclic)


def can_join(lib, clip, e0, comb, m=1):
    """Whether a clip entering at ``e0`` (held over ``m`` rows) keeps every row of ``comb``
    (``int8[K]``) compatible."""
    e = entry_rows(lib, clip, e0, comb.shape[0], m)
    p = phase_at(lib, clip, e)
    return jnp.all(combine_jnp(comb, p) != ERR)


def choose_entry(lib, clip, entry, comb, dc=None, join_rate=None, hold_ok=None):
    """The entry element of a clip joining a window whose rows combine to ``comb``.

    ``entry`` (an :class:`Entry` code) for a cyclic clip: ``Entry.FIRST`` (the paper's)
    element 0; ``Entry.BEST`` the smallest ``e0`` that joins; ``Entry.SAME`` (same support)
    the ``e0`` that joins whose phases equal the window's single supports (``RS``, ``LS``)
    in the most rows, ties to the smallest (so with no single support to match, it is
    ``Entry.BEST``): a walk joining a run enters on the run's foot. A non-cyclic clip
    always enters at 0.

    Args:
      lib: the library arrays.
      clip: ``int32[]`` the clip.
      entry: ``int8[]`` the rule.
      comb: ``int8[K]`` each window row's combined support.
      dc, join_rate, hold_ok: ``float[]``, ``float[]``, ``bool[]``: the step's frozen
        duration, the rate limit and whether it applies (:func:`hold_count`); None: no hold.

    Returns:
      ``(e0 int32[], ok bool[])``.
    """
    n, cyclic, _ = clip_info(lib, clip)
    width = lib.phases.shape[1]
    k_rows = comb.shape[0]
    cands = jnp.arange(width, dtype=jnp.int32)
    if hold_ok is None:
        holds = jnp.ones_like(cands)
    else:
        holds = jax.vmap(lambda e0: hold_count(lib, clip, e0, dc, join_rate, hold_ok, k_rows))(cands)
    oks = jax.vmap(lambda e0, m: can_join(lib, clip, e0, comb, m))(cands, holds) & (cands < n)
    first_ok = oks[0]
    any_ok = jnp.any(oks)
    e_best = jnp.argmax(oks).astype(jnp.int32)
    rows = jax.vmap(lambda e0, m: phase_at(lib, clip, entry_rows(lib, clip, e0, k_rows, m)))(cands, holds)
    foot = (comb == jnp.int8(Phase.RS)) | (comb == jnp.int8(Phase.LS))
    score = jnp.sum((rows == comb[None, :]) & foot[None, :], axis=1, dtype=jnp.int32)
    e_same = jnp.argmax(jnp.where(oks, score, -1)).astype(jnp.int32)
    search = cyclic & (entry != jnp.int8(Entry.FIRST))
    e_pick = jnp.where(entry == jnp.int8(Entry.SAME), e_same, e_best)
    e0 = jnp.where(search & any_ok, e_pick, 0).astype(jnp.int32)
    ok = jnp.where(search, any_ok, first_ok)
    return e0, ok


# --- leaving -----------------------------------------------------------------------------

def leave_pass(phases, present, released, leaving):
    """One pass in slot order: each leaver leaves rows 0 and 1 if both stay compatible.

    Args:
      phases, present, released: ``[A, K]`` window rows.
      leaving: ``bool[A]`` slots that are leaving.

    Returns:
      ``bool[A]``: the slots that left in this pass.
    """
    keep = present[:, :2] & ~released[:, :2]

    def one(i, c):
        keep, left = c
        trial = keep.at[i].set(False)
        ok = jnp.all(combine_slots(phases[:, :2], trial, axis=0) != ERR)
        go = leaving[i] & ok
        return jnp.where(go, trial, keep), left.at[i].set(go)

    _, left = jax.lax.fori_loop(0, leaving.shape[0], one, (keep, jnp.zeros_like(leaving)))
    return left
