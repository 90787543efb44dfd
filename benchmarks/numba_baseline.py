"""Event-driven scalar baseline compiled with numba: what an engine would write in C++.

The same discrete algorithm as crowdsync and as the plain-Python oracle
``tests/reference.py``, transcribed from the
reference into fixed-shape per-character arrays (a struct of arrays, ``N`` first) and
``@numba.njit`` loops over characters. Float64, element indices bounded (``e mod n`` for a
cyclic clip, ``min(e, n)`` otherwise, holds and advances kept per row), time relative to
the current step.

Event-driven, as lean as a game engine's loop (``lean=True``, the default): a frame applies
the commands of the few characters that have one (a serial pass over the frame's event
list, which marks them), then one loop over characters. A character with an event this
frame (a command, or a step boundary falling in the frame: the planning work of shift,
leave, plan rules 1–3, pending starts, joins, freeze) runs the full scalar step and
evaluates every output from its state, then caches what stays fixed until its next event:
per slot the warp's Hermite segment (ends and tangents), the fade ramp, the clip's length
and fade-out, the slot's kind (joined, fading, cyclic), the blend order by priority, and the
character's standing flags. Every other character (about 94 % of them per frame on natural
traffic) only advances its clock and evaluates its warp, activations and layered weights
from that cache in a tight loop; its clip, phase, element and support outputs keep the
values written at its last event. Outputs are identical to the full evaluation (same
expressions in the same order). ``lean=False`` is the previous loop: every character
evaluates all its outputs from the full state every frame (``numba_full`` in
``crowd_budget.py``).

``NumbaCrowd(clips, N, parallel=True)`` runs the character loop with ``numba.prange``
over the machine's cores; ``parallel=False`` runs it on one thread. Compiled code is cached
in ``benchmarks/__pycache__`` (numba ``cache=True``): the first run compiles for a few
minutes on a busy 2-core machine, later runs load it in about a second. Every kernel is
compiled with ``_nrt=False`` (no reference counting; nothing is allocated inside): with
numba's runtime on, each call of a helper taking the state namedtuple increfs and decrefs
its ~40 arrays, which measured 25x slower (49.7 against 2.0 ms for 10 000 characters).

Run ``python benchmarks/crowd_budget.py --check`` to compare it with the reference.
"""

from __future__ import annotations

import collections
import time

import numba
import numpy as np
from numba import prange
from numpy_baseline import (
    ACTIVE,
    BOUNDARY_EPS,
    CLAMPED,
    CUT,
    DROPPED,
    DS,
    ERR,
    FREE,
    LEAVING,
    LS,
    MAX_BOUNDARIES,
    OVERFLOW,
    PENDING,
    PENDING_FLAG,
    RELEASED,
    RESET,
    RS,
    STOP_IGNORED,
    STOPPING,
    clip_tables,
)

State = collections.namedtuple("State", [
    # per slot [N, A]
    "status", "clip", "prio", "fi", "fo", "best", "qframe", "fails",
    "t0", "a0", "slope", "seg_u0", "seg_tau0", "seg_len", "prev_t", "prev_tau", "has_prev", "rem",
    # per slot and row [N, A, K]
    "e", "present", "adv", "rel",
    # frozen rows 0 and 1: d, v [N, 2, A]; D, voted, clamped [N, 2]
    "d", "v", "D", "voted", "clamped",
    # time [N], frame accumulators [N]
    "u", "fl", "nb",
    # per-character scratch (thread-safe under prange)
    "s_mask", "s_tmp", "s_done", "s_new", "s_sup",
])
Lib = collections.namedtuple("Lib", ["ph", "dur", "starts", "n", "cyc", "total", "table"])
Out = collections.namedtuple("Out", ["clip", "tau", "act", "weight", "phase", "elem", "neutral",
                                     "support", "flags", "boundaries"])

_SCRATCH = ("s_mask", "s_tmp", "s_done", "s_new", "s_sup")

# What the quiet loop reads: fixed between a character's events, refreshed by its full step.
Hot = collections.namedtuple("Hot", [
    "hf",      # float64 [N, A, 11]: per slot t0, h, tau0, tau1, m0, m1 (warp segment),
               #   a0, slope, ramp t0 (fade ramp), clip total, fade-out (end cap)
    "kind",    # int8 [N, A]: bit field of K_JOINED, K_ACT, K_CYC, K_FLAT (0: slot not joined)
    "order",   # int8 [N, A]: joined slots by priority, descending (ties: lower slot first)
    "newlvl",  # bool [N, A]: order[j] starts a new priority level
    "cnt",     # int8 [N]: joined slots
    "sflags",  # int32 [N]: standing flags (released in row 0, pending, clamped)
    "valid",   # bool [N]: the cache matches the state (cleared by a command)
])
K_JOINED, K_ACT, K_CYC, K_FLAT = 1, 2, 4, 8
H_T0, H_H, H_TAU0, H_TAU1, H_M0, H_M1, H_A0, H_SLOPE, H_RT0, H_TOT, H_FO = range(11)


def make_hot(n: int, a: int) -> Hot:
    return Hot(hf=np.zeros((n, a, 11)), kind=np.zeros((n, a), np.int8), order=np.zeros((n, a), np.int8),
               newlvl=np.zeros((n, a), np.bool_), cnt=np.zeros(n, np.int8), sflags=np.zeros(n, np.int32),
               valid=np.zeros(n, np.bool_))


def make_state(n: int, a: int, k: int, idle_step: float, min_step: float) -> State:
    f = lambda *s: np.zeros(s, np.float64)  # noqa: E731
    b = lambda *s: np.zeros(s, np.bool_)  # noqa: E731
    st = State(
        status=np.zeros((n, a), np.int8), clip=np.zeros((n, a), np.int32), prio=f(n, a), fi=f(n, a),
        fo=f(n, a), best=b(n, a), qframe=np.zeros((n, a), np.int64), fails=np.zeros((n, a), np.int32),
        t0=f(n, a), a0=f(n, a), slope=f(n, a), seg_u0=f(n, a), seg_tau0=f(n, a), seg_len=f(n, a),
        prev_t=f(n, a), prev_tau=f(n, a), has_prev=b(n, a), rem=f(n, a),
        e=np.zeros((n, a, k), np.int32), present=b(n, a, k), adv=b(n, a, k), rel=b(n, a, k),
        d=f(n, 2, a), v=f(n, 2, a), D=f(n, 2), voted=b(n, 2), clamped=b(n, 2),
        u=f(n), fl=np.zeros(n, np.int32), nb=np.zeros(n, np.int32),
        s_mask=b(n, a), s_tmp=f(n, a), s_done=b(n, a), s_new=b(n, a), s_sup=np.zeros((n, k), np.int8))
    st.D[:] = max(idle_step, min_step)
    st.clamped[:] = idle_step < min_step
    return st


def make_out(n: int, a: int) -> Out:
    return Out(clip=np.full((n, a), -1, np.int32), tau=np.zeros((n, a)), act=np.zeros((n, a)),
               weight=np.zeros((n, a)), phase=np.zeros((n, a), np.int8), elem=np.full((n, a), -1, np.int32),
               neutral=np.ones(n), support=np.zeros(n, np.int8), flags=np.zeros(n, np.int32),
               boundaries=np.zeros(n, np.int32))


# --- extended indexing (bounded element indices) ------------------------------------------

@numba.njit(cache=True, _nrt=False)
def _phase(L, c, e):
    n = L.n[c]
    if L.cyc[c]:
        return L.ph[c, e % n]
    return L.ph[c, min(e, n - 1)]


@numba.njit(cache=True, _nrt=False)
def _length(L, c, e):
    n = L.n[c]
    if L.cyc[c]:
        return L.dur[c, e % n]
    return L.dur[c, e] if e < n else 0.0


@numba.njit(cache=True, _nrt=False)
def _start(L, c, e):
    n = L.n[c]
    if L.cyc[c]:
        return L.starts[c, e % n]
    return L.starts[c, min(e, n)]


@numba.njit(cache=True, _nrt=False)
def _past_end(L, c, e):
    return (not L.cyc[c]) and e >= L.n[c]


@numba.njit(cache=True, _nrt=False)
def _offset(L, c, e, r):
    n = L.n[c]
    if L.cyc[c]:
        return (e + r) % n
    return min(e + r, n)


@numba.njit(cache=True, _nrt=False)
def _wrap(L, c, tau):
    if not L.cyc[c]:
        return tau
    tot = L.total[c]
    r = tau % tot
    return 0.0 if r >= tot else r


# --- warp, activation, weights --------------------------------------------------------------

@numba.njit(cache=True, _nrt=False)
def _tangents(t0, tau0, t1, tau1, hp, pt, ptau, hn, nt, ntau, tension):
    """The segment's end tangents (monotone cardinal, secant at an open end); ``t1 > t0``."""
    delta = (tau1 - tau0) / (t1 - t0)
    m0 = delta
    if hp and t0 - pt > 0.0:
        dm = (tau0 - ptau) / (t0 - pt)
        m0 = (1.0 - tension) * (tau1 - ptau) / (t1 - pt)
        m0 = min(max(m0, 0.0), 3.0 * min(dm, delta))
    m1 = delta
    if hn and nt - t1 > 0.0:
        dp = (ntau - tau1) / (nt - t1)
        m1 = (1.0 - tension) * (ntau - tau0) / (nt - t0)
        m1 = min(max(m1, 0.0), 3.0 * min(dp, delta))
    return m0, m1


@numba.njit(cache=True, _nrt=False)
def _hermite(x, t0, tau0, t1, tau1, hp, pt, ptau, hn, nt, ntau, tension):
    h = t1 - t0
    if not h > 0.0:
        return tau0
    m0, m1 = _tangents(t0, tau0, t1, tau1, hp, pt, ptau, hn, nt, ntau, tension)
    s = min(max((x - t0) / h, 0.0), 1.0)
    s2 = s * s
    s3 = s2 * s
    return ((2.0 * s3 - 3.0 * s2 + 1.0) * tau0 + (s3 - 2.0 * s2 + s) * h * m0
            + (-2.0 * s3 + 3.0 * s2) * tau1 + (s3 - s2) * h * m1)


@numba.njit(cache=True, _nrt=False)
def _tau_local(S, n, i, u, tension):
    t0 = S.seg_u0[n, i]
    tau0 = S.seg_tau0[n, i]
    t1 = S.D[n, 0]
    tau1 = tau0 + S.seg_len[n, i]
    hp = S.has_prev[n, i] and S.prev_t[n, i] > 0.0
    hn = S.present[n, i, 1] and S.d[n, 1, i] > 0.0  # a step that plays nothing of it is no neighbour
    return _hermite(u, t0, tau0, t1, tau1, hp, t0 - S.prev_t[n, i], tau0 - S.prev_tau[n, i],
                    hn, t1 + S.D[n, 1], tau1 + S.d[n, 1, i], tension)


@numba.njit(cache=True, _nrt=False)
def _cap(S, L, n, i, tension):
    c = S.clip[n, i]
    if L.cyc[c]:
        return 1.0
    tau = _tau_local(S, n, i, S.u[n], tension)
    fo = S.fo[n, i]
    tot = L.total[c]
    if fo == 0.0:
        return 1.0 if tau < tot else 0.0
    return min(max((tot - tau) / fo, 0.0), 1.0)


@numba.njit(cache=True, _nrt=False)
def _ramp(S, n, i, t):
    if S.slope[n, i] == 0.0:
        return min(max(S.a0[n, i], 0.0), 1.0)
    return min(max(S.a0[n, i] + S.slope[n, i] * (t - S.t0[n, i]), 0.0), 1.0)


@numba.njit(cache=True, _nrt=False)
def _act(S, L, n, i, t, tension):
    st = S.status[n, i]
    if st == ACTIVE or st == STOPPING:
        return min(_ramp(S, n, i, t), _cap(S, L, n, i, tension))
    return 0.0


@numba.njit(cache=True, _nrt=False)
def _layered(prio, act, mask, done, w):
    """Layered blend weights over ``mask``, written into ``w``; returns the rest."""
    a = prio.shape[0]
    for i in range(a):
        w[i] = 0.0
        done[i] = not mask[i]
    rem = 1.0
    while True:
        top = -1
        for i in range(a):
            if not done[i] and (top < 0 or prio[i] > prio[top]):
                top = i
        if top < 0:
            break
        level = prio[top]
        s = 0.0
        for i in range(a):
            if not done[i] and prio[i] == level:
                s += act[i]
        if s > 0.0:
            take = rem * min(1.0, s)
            for i in range(a):
                if not done[i] and prio[i] == level:
                    w[i] = take * act[i] / s
            rem -= take
        for i in range(a):
            if not done[i] and prio[i] == level:
                done[i] = True
    return rem


# --- rows ---------------------------------------------------------------------------------

@numba.njit(cache=True, _nrt=False)
def _row_support(S, L, T, n, r):
    """Combination of row ``r`` (released slots count as DS)."""
    out = DS
    for i in range(S.status.shape[1]):
        if S.present[n, i, r] and not S.rel[n, i, r]:
            out = T[out, _phase(L, S.clip[n, i], S.e[n, i, r])]
    return out


@numba.njit(cache=True, _nrt=False)
def _row_support_without(S, L, T, n, r, exclude):
    """Combination of row ``r`` without the slots where ``exclude``."""
    out = DS
    for i in range(S.status.shape[1]):
        if S.present[n, i, r] and not S.rel[n, i, r] and not exclude[i]:
            out = T[out, _phase(L, S.clip[n, i], S.e[n, i, r])]
    return out


@numba.njit(cache=True, _nrt=False)
def _remove(S, n, i, r):
    S.present[n, i, r] = False
    S.e[n, i, r] = 0
    S.adv[n, i, r] = False
    S.rel[n, i, r] = False
    if r < 2:
        S.d[n, r, i] = 0.0
        S.v[n, r, i] = 0.0


@numba.njit(cache=True, _nrt=False)
def _clear_slot(S, n, i):
    S.status[n, i] = FREE
    S.fails[n, i] = 0
    S.t0[n, i] = 0.0
    S.a0[n, i] = 0.0
    S.slope[n, i] = 0.0
    S.seg_u0[n, i] = 0.0
    S.seg_tau0[n, i] = 0.0
    S.seg_len[n, i] = 0.0
    S.has_prev[n, i] = False
    S.prev_t[n, i] = 0.0
    S.prev_tau[n, i] = 0.0
    S.rem[n, i] = 0.0


@numba.njit(cache=True, _nrt=False)
def _plan(S, L, T, n, j):
    """Plans row ``j`` from row ``j - 1`` with rules 1–3."""
    a = S.status.shape[1]
    comb = DS
    for i in range(a):
        part = S.present[n, i, j - 1] and S.status[n, i] != LEAVING
        S.present[n, i, j] = part
        S.rel[n, i, j] = False
        if part:
            S.e[n, i, j] = _offset(L, S.clip[n, i], S.e[n, i, j - 1], 1)
            S.adv[n, i, j] = True
            comb = T[comb, _phase(L, S.clip[n, i], S.e[n, i, j])]
        else:
            S.e[n, i, j] = 0
            S.adv[n, i, j] = False
    if comb != ERR:
        return
    # Rule 2: the highest-priority foot among the candidates is the constraint.
    top = -1
    for i in range(a):
        if S.present[n, i, j]:
            p = _phase(L, S.clip[n, i], S.e[n, i, j])
            if (p == RS or p == LS) and (top < 0 or S.prio[n, i] > S.prio[n, top]):
                top = i
    x = _phase(L, S.clip[n, top], S.e[n, top, j])
    opp = LS if x == RS else RS
    comb = DS
    for i in range(a):
        if S.present[n, i, j]:
            if _phase(L, S.clip[n, i], S.e[n, i, j]) == opp:
                S.e[n, i, j] = S.e[n, i, j - 1]
                S.adv[n, i, j] = False
            comb = T[comb, _phase(L, S.clip[n, i], S.e[n, i, j])]
    if comb != ERR:
        return
    # Rule 3: by priority (ties: lower slot) advance, else hold, else advance released.
    done = S.s_done[n]
    for i in range(a):
        done[i] = not S.present[n, i, j]
    run = DS
    released = False
    while True:
        k = -1
        for i in range(a):
            if not done[i] and (k < 0 or S.prio[n, i] > S.prio[n, k]):
                k = i
        if k < 0:
            break
        done[k] = True
        c = S.clip[n, k]
        cand = _offset(L, c, S.e[n, k, j - 1], 1)
        S.e[n, k, j] = cand
        S.adv[n, k, j] = True
        r = T[run, _phase(L, c, cand)]
        if r != ERR:
            run = r
            continue
        r = T[run, _phase(L, c, S.e[n, k, j - 1])]
        if r != ERR:
            run = r
            S.e[n, k, j] = S.e[n, k, j - 1]
            S.adv[n, k, j] = False
        else:
            S.rel[n, k, j] = True
            released = True
    if released:
        S.fl[n] |= RELEASED


@numba.njit(cache=True, _nrt=False)
def _votes(S, L, P, n, j, t):
    """Votes and duration of row ``j`` from its shares."""
    a = S.status.shape[1]
    idle_step, min_step, tension = P[0], P[1], P[3]
    mask = S.s_mask[n]
    act = S.s_tmp[n]
    for i in range(a):
        c = S.clip[n, i]
        mask[i] = S.present[n, i, j] and S.status[n, i] != LEAVING and not _past_end(L, c, S.e[n, i, j])
        act[i] = 0.0
        if mask[i]:
            if S.status[n, i] == ACTIVE:
                act[i] = min(1.0, _cap(S, L, n, i, tension))
            else:
                act[i] = _act(S, L, n, i, t, tension)
    v = S.v[n, j]
    _layered(S.prio[n], act, mask, S.s_done[n], v)
    sv = 0.0
    for i in range(a):
        if mask[i]:
            sv += v[i]
    voted = sv > 0.0
    if voted:
        num = 0.0
        for i in range(a):
            if mask[i]:
                num += v[i] * S.d[n, j, i]
        dur = num / sv
    else:
        dur = idle_step
    S.voted[n, j] = voted
    S.clamped[n, j] = dur < min_step
    if dur < min_step:
        dur = min_step
        S.fl[n] |= CLAMPED
    S.D[n, j] = dur


@numba.njit(cache=True, _nrt=False)
def _freeze_row1(S, L, P, n, t):
    a, k = S.e.shape[1], S.e.shape[2]
    for i in range(a):
        if not S.present[n, i, 1]:
            S.d[n, 1, i] = 0.0
            continue
        m = _length(L, S.clip[n, i], S.e[n, i, 1]) if S.adv[n, i, 1] else S.rem[n, i]
        count = 1
        for r in range(2, k):
            if S.present[n, i, r] and not S.adv[n, i, r]:
                count += 1
            else:
                break
        S.d[n, 1, i] = m / count
        S.rem[n, i] = m - S.d[n, 1, i]
    _votes(S, L, P, n, 1, t)


# --- requests -----------------------------------------------------------------------------

@numba.njit(cache=True, _nrt=False)
def _join(S, L, n, i, e0, f, t, boundary):
    k = S.e.shape[2]
    c = S.clip[n, i]
    S.status[n, i] = ACTIVE
    S.t0[n, i] = t
    if S.fi[n, i] == 0.0:
        S.a0[n, i] = 1.0
        S.slope[n, i] = 0.0
    else:
        S.a0[n, i] = 0.0
        S.slope[n, i] = 1.0 / S.fi[n, i]
    for r in range(k):
        S.present[n, i, r] = True
        S.e[n, i, r] = _offset(L, c, e0, r)
        S.adv[n, i, r] = True
        S.rel[n, i, r] = False
    l0 = _length(L, c, e0)
    S.seg_u0[n, i] = S.u[n]
    S.seg_tau0[n, i] = _start(L, c, e0) + f * l0
    S.seg_len[n, i] = (1.0 - f) * l0
    S.has_prev[n, i] = False
    S.prev_t[n, i] = 0.0
    S.prev_tau[n, i] = 0.0
    S.d[n, 0, i] = l0
    S.v[n, 0, i] = 0.0
    if not boundary:
        S.d[n, 1, i] = _length(L, c, _offset(L, c, e0, 1))
        S.v[n, 1, i] = 0.0
        S.rem[n, i] = 0.0


@numba.njit(cache=True, _nrt=False)
def _try(S, L, T, P, n, i, f, t, boundary):
    """One try of slot ``i``'s pending request on row 0 at progress ``f``."""
    k = S.e.shape[2]
    c = S.clip[n, i]
    sup = S.s_sup[n]
    for r in range(k):
        sup[r] = _row_support(S, L, T, n, r)
    n_entries = L.n[c] if S.best[n, i] else 1
    for e0 in range(n_entries):
        ok = True
        for r in range(k):
            if T[sup[r], _phase(L, c, _offset(L, c, e0, r))] == ERR:
                ok = False
                break
        if ok:
            _join(S, L, n, i, e0, f, t, boundary)
            return True
    S.fails[n, i] += 1
    msd = P[2]
    if msd >= 0 and S.fails[n, i] > msd:
        _clear_slot(S, n, i)
        S.fl[n] |= DROPPED
    return False


# --- the boundary ---------------------------------------------------------------------------

@numba.njit(cache=True, _nrt=False)
def _boundary(S, L, T, P, n, tb, d_actual):
    """Ends step c after ``d_actual`` and runs the boundary work at real time ``tb``."""
    a, k = S.e.shape[1], S.e.shape[2]
    tension = P[3]
    S.nb[n] += 1
    ends = S.s_tmp[n]
    was = S.s_mask[n]
    for i in range(a):
        was[i] = S.present[n, i, 0]
        if was[i]:
            ends[i] = S.seg_tau0[n, i] + S.seg_len[n, i]
            S.prev_t[n, i] = d_actual - S.seg_u0[n, i]
            S.prev_tau[n, i] = S.seg_len[n, i]
    # a. shift
    for i in range(a):
        for r in range(k - 1):
            S.e[n, i, r] = S.e[n, i, r + 1]
            S.present[n, i, r] = S.present[n, i, r + 1]
            S.adv[n, i, r] = S.adv[n, i, r + 1]
            S.rel[n, i, r] = S.rel[n, i, r + 1]
        S.e[n, i, k - 1] = 0
        S.present[n, i, k - 1] = False
        S.adv[n, i, k - 1] = False
        S.rel[n, i, k - 1] = False
        S.d[n, 0, i] = S.d[n, 1, i]
        S.v[n, 0, i] = S.v[n, 1, i]
        S.d[n, 1, i] = 0.0
        S.v[n, 1, i] = 0.0
    S.D[n, 0] = S.D[n, 1]
    S.voted[n, 0] = S.voted[n, 1]
    S.clamped[n, 0] = S.clamped[n, 1]
    S.D[n, 1] = 0.0
    S.voted[n, 1] = False
    S.clamped[n, 1] = False
    S.u[n] = 0.0
    for i in range(a):
        if not S.present[n, i, 0]:
            S.has_prev[n, i] = False
            continue
        c = S.clip[n, i]
        if S.adv[n, i, 0]:
            S.seg_tau0[n, i] = _start(L, c, S.e[n, i, 0])
        else:
            S.seg_tau0[n, i] = _wrap(L, c, ends[i])
        S.seg_u0[n, i] = 0.0
        S.seg_len[n, i] = S.d[n, 0, i]
        S.has_prev[n, i] = was[i]
    # b. actions whose activation is 0 begin leaving
    changed = False
    for i in range(a):
        st = S.status[n, i]
        if st != ACTIVE and st != STOPPING:
            continue
        val = _cap(S, L, n, i, tension) if st == ACTIVE else _act(S, L, n, i, tb, tension)
        if val <= 0.0:
            S.status[n, i] = LEAVING
            for r in range(2, k):
                _remove(S, n, i, r)
            changed = True
    # c. leave pass in slot order, seeing the removals made before
    ex = S.s_new[n]  # (free here: the commands are applied already)
    for i in range(a):
        ex[i] = False
    for i in range(a):
        if S.status[n, i] != LEAVING:
            continue
        ex[i] = True
        if _row_support_without(S, L, T, n, 0, ex) != ERR and _row_support_without(S, L, T, n, 1, ex) != ERR:
            for r in range(k):
                _remove(S, n, i, r)
            _clear_slot(S, n, i)
            changed = True
        else:
            ex[i] = False
    # d. re-plan after a change, then the new frontier
    if changed:
        for j in range(2, k - 1):
            _plan(S, L, T, n, j)
    _plan(S, L, T, n, k - 1)
    # e. pending starts in queue order (effect frame, then slot)
    idle_before = True  # every action in the current step is leaving (or none is there)
    for i in range(a):
        if S.present[n, i, 0] and S.status[n, i] != LEAVING:
            idle_before = False
    done = S.s_done[n]
    for i in range(a):
        done[i] = S.status[n, i] != PENDING
    joined = False
    while True:
        q = -1
        for i in range(a):
            if not done[i] and (q < 0 or S.qframe[n, i] < S.qframe[n, q]):
                q = i
        if q < 0:
            break
        done[q] = True
        if S.status[n, q] == PENDING and _try(S, L, T, P, n, q, 0.0, tb, True):
            joined = True
    # f. freeze: re-freeze row 0 if someone joined at f = 0 and it had no vote, or every
    # action in it was leaving (the leavers' votes would squeeze the joiner into their pace)
    if joined and (not S.voted[n, 0] or idle_before):
        _votes(S, L, P, n, 0, tb)
    _freeze_row1(S, L, P, n, tb)


@numba.njit(cache=True, _nrt=False)
def _reset(S, P, n):
    a, k = S.e.shape[1], S.e.shape[2]
    S.fl[n] |= RESET
    for i in range(a):
        if S.status[n, i] == PENDING:
            S.fl[n] |= DROPPED
        _clear_slot(S, n, i)
        for r in range(k):
            _remove(S, n, i, r)
        S.d[n, 0, i] = 0.0
        S.d[n, 1, i] = 0.0
        S.v[n, 0, i] = 0.0
        S.v[n, 1, i] = 0.0
    S.u[n] = 0.0
    idle = max(P[0], P[1])
    for r in range(2):
        S.D[n, r] = idle
        S.clamped[n, r] = P[0] < P[1]
        S.voted[n, r] = False


# --- commands -----------------------------------------------------------------------------

@numba.njit(cache=True, _nrt=False)
def _apply_commands(S, L, T, P, n, lo, hi, ev_kind, ev_slot, ev_clip, ev_prio, ev_fi, ev_fo,
                    ev_sfade, ev_best, tk, frame):
    """The commands of character ``n`` (events ``lo..hi-1``, sorted by kind then slot)."""
    a = S.status.shape[1]
    tension = P[3]
    for q in range(lo, hi):
        if ev_kind[q] == 0:
            _reset(S, P, n)
            break
    for q in range(lo, hi):
        if ev_kind[q] != 1:
            continue
        i = ev_slot[q]
        st = S.status[n, i]
        if st == PENDING:
            S.fl[n] |= DROPPED
            _clear_slot(S, n, i)
        elif st == ACTIVE:
            act = _act(S, L, n, i, tk, tension)
            fo = ev_sfade[q] if ev_sfade[q] >= 0.0 else S.fo[n, i]
            S.status[n, i] = STOPPING
            S.t0[n, i] = tk
            if fo == 0.0:
                S.a0[n, i] = 0.0
                S.slope[n, i] = 0.0
            else:
                S.a0[n, i] = act
                S.slope[n, i] = -1.0 / fo
        else:
            S.fl[n] |= STOP_IGNORED
    new = S.s_new[n]
    any_new = False
    for i in range(a):
        new[i] = False
    for q in range(lo, hi):
        if ev_kind[q] != 2:
            continue
        i = ev_slot[q]
        if S.status[n, i] != FREE:
            S.fl[n] |= DROPPED
            continue
        _clear_slot(S, n, i)
        S.status[n, i] = PENDING
        S.clip[n, i] = ev_clip[q]
        S.prio[n, i] = ev_prio[q]
        S.fi[n, i] = ev_fi[q]
        S.fo[n, i] = ev_fo[q]
        S.best[n, i] = ev_best[q]
        S.qframe[n, i] = frame
        new[i] = True
        any_new = True
    if not any_new:
        return
    idle = True
    for i in range(a):
        if S.present[n, i, 0] and S.status[n, i] != LEAVING:
            idle = False
    if idle and S.u[n] > 0.0:
        S.fl[n] |= CUT
        _boundary(S, L, T, P, n, tk, S.u[n])
        return
    joined = False
    if idle:
        for i in range(a):
            if new[i] and _try(S, L, T, P, n, i, 0.0, tk, False):
                joined = True
        at_start = True
    else:
        f = min(max(S.u[n] / S.D[n, 0], 0.0), 1.0)
        for i in range(a):
            if new[i] and L.cyc[S.clip[n, i]] and _try(S, L, T, P, n, i, f, tk, False):
                joined = True
        at_start = S.u[n] == 0.0
    # Re-freeze rows 0 and 1 with the joiners' votes: always on an idle step at u = 0, on a
    # busy one only if row 0 had no vote and the try landed at u = 0.
    if joined and (idle or (at_start and not S.voted[n, 0])):
        _votes(S, L, P, n, 0, tk)
        _votes(S, L, P, n, 1, tk)


@numba.njit(cache=True, _nrt=False)
def _commands(S, L, T, P, H, ev_char, ev_kind, ev_slot, ev_clip, ev_prio, ev_fi, ev_fo, ev_sfade,
              ev_best, tk, frame):
    q = 0
    m = ev_char.shape[0]
    while q < m:
        n = ev_char[q]
        H.valid[n] = False  # an event: the full step this frame
        hi = q
        while hi < m and ev_char[hi] == n:
            hi += 1
        _apply_commands(S, L, T, P, n, q, hi, ev_kind, ev_slot, ev_clip, ev_prio, ev_fi, ev_fo,
                        ev_sfade, ev_best, tk, frame)
        q = hi


# --- advance and outputs -------------------------------------------------------------------

@numba.njit(cache=True, _nrt=False)
def _one(S, L, T, P, O, n, tk, dt, rate):
    """Advance character ``n`` by one frame (event-driven), then write its outputs."""
    a = S.status.shape[1]
    tension = P[3]
    rest = rate * dt
    t = tk
    count = 0
    while True:
        need = S.D[n, 0] - S.u[n]
        if need > rest + BOUNDARY_EPS:
            S.u[n] += rest
            break
        if count == MAX_BOUNDARIES:
            S.fl[n] |= OVERFLOW
            S.u[n] += rest
            break
        h = min(max(need, 0.0), rest)
        carry = max(S.u[n] - S.D[n, 0], 0.0)
        t += h / rate
        rest = max(rest - h, 0.0)
        _boundary(S, L, T, P, n, t, S.D[n, 0])
        S.u[n] = carry
        count += 1
    # Outputs at the frame's end.
    te = tk + dt
    u = S.u[n]
    mask = S.s_mask[n]
    act = O.act[n]
    flags = S.fl[n]
    for i in range(a):
        st = S.status[n, i]
        joined = st == ACTIVE or st == STOPPING or st == LEAVING
        mask[i] = joined
        act[i] = _act(S, L, n, i, te, tension) if joined else 0.0
        c = S.clip[n, i]
        if joined:
            O.clip[n, i] = c
            O.tau[n, i] = _wrap(L, c, _tau_local(S, n, i, u, tension))
        else:
            O.clip[n, i] = -1
            O.tau[n, i] = 0.0
        if S.present[n, i, 0]:
            O.phase[n, i] = _phase(L, c, S.e[n, i, 0])
            O.elem[n, i] = S.e[n, i, 0]
            if S.rel[n, i, 0]:
                flags |= RELEASED
        else:
            O.phase[n, i] = DS
            O.elem[n, i] = -1
        if st == PENDING:
            flags |= PENDING_FLAG
    O.neutral[n] = _layered(S.prio[n], act, mask, S.s_done[n], O.weight[n])
    O.support[n] = _row_support(S, L, T, n, 0)
    if S.clamped[n, 0]:
        flags |= CLAMPED
    O.flags[n] = flags
    O.boundaries[n] = S.nb[n]
    S.fl[n] = 0
    S.nb[n] = 0


# --- the lean loop: the full step at events, a cached evaluation otherwise ------------------

@numba.njit(cache=True, _nrt=False)
def _cache(S, L, P, H, n):
    """Caches what character ``n``'s outputs need until its next event (after its full step)."""
    a = S.status.shape[1]
    tension = P[3]
    hf = H.hf[n]
    flags = 0
    cnt = 0
    for i in range(a):
        st = S.status[n, i]
        if st == PENDING:
            flags |= PENDING_FLAG
        if S.present[n, i, 0] and S.rel[n, i, 0]:
            flags |= RELEASED
        if not (st == ACTIVE or st == STOPPING or st == LEAVING):
            H.kind[n, i] = 0
            continue
        c = S.clip[n, i]
        k = K_JOINED
        if st == ACTIVE or st == STOPPING:
            k |= K_ACT
        if L.cyc[c]:
            k |= K_CYC
        # the warp segment, as _tau_local and _hermite
        t0 = S.seg_u0[n, i]
        tau0 = S.seg_tau0[n, i]
        t1 = S.D[n, 0]
        tau1 = tau0 + S.seg_len[n, i]
        hp = S.has_prev[n, i] and S.prev_t[n, i] > 0.0
        pt = t0 - S.prev_t[n, i]
        ptau = tau0 - S.prev_tau[n, i]
        hn = S.present[n, i, 1] and S.d[n, 1, i] > 0.0
        nt = t1 + S.D[n, 1]
        ntau = tau1 + S.d[n, 1, i]
        h = t1 - t0
        m0 = 0.0
        m1 = 0.0
        if not h > 0.0:
            k |= K_FLAT
        else:
            m0, m1 = _tangents(t0, tau0, t1, tau1, hp, pt, ptau, hn, nt, ntau, tension)
        hf[i, H_T0] = t0
        hf[i, H_H] = h
        hf[i, H_TAU0] = tau0
        hf[i, H_TAU1] = tau1
        hf[i, H_M0] = m0
        hf[i, H_M1] = m1
        hf[i, H_A0] = S.a0[n, i]
        hf[i, H_SLOPE] = S.slope[n, i]
        hf[i, H_RT0] = S.t0[n, i]
        hf[i, H_TOT] = L.total[c]
        hf[i, H_FO] = S.fo[n, i]
        H.kind[n, i] = k
        # insertion into the blend order: priority descending, ties by slot (i ascending)
        j = cnt
        while j > 0 and S.prio[n, H.order[n, j - 1]] < S.prio[n, i]:
            H.order[n, j] = H.order[n, j - 1]
            j -= 1
        H.order[n, j] = i
        cnt += 1
    for j in range(cnt):
        H.newlvl[n, j] = j == 0 or S.prio[n, H.order[n, j]] != S.prio[n, H.order[n, j - 1]]
    H.cnt[n] = cnt
    if S.clamped[n, 0]:
        flags |= CLAMPED
    H.sflags[n] = flags
    H.valid[n] = True


@numba.njit(cache=True, _nrt=False)
def _quiet(S, O, H, n, te):
    """Outputs of a character without an event this frame, from its cache."""
    a = S.status.shape[1]
    u = S.u[n]
    hf = H.hf[n]
    act = O.act[n]
    for i in range(a):
        k = H.kind[n, i]
        if k == 0:
            continue
        tau0 = hf[i, H_TAU0]
        if k & K_FLAT:
            tau = tau0
        else:
            h = hf[i, H_H]
            s = min(max((u - hf[i, H_T0]) / h, 0.0), 1.0)
            s2 = s * s
            s3 = s2 * s
            tau = ((2.0 * s3 - 3.0 * s2 + 1.0) * tau0 + (s3 - 2.0 * s2 + s) * h * hf[i, H_M0]
                   + (-2.0 * s3 + 3.0 * s2) * hf[i, H_TAU1] + (s3 - s2) * h * hf[i, H_M1])
        tot = hf[i, H_TOT]
        v = 0.0
        if k & K_ACT:
            slope = hf[i, H_SLOPE]
            if slope == 0.0:
                r = min(max(hf[i, H_A0], 0.0), 1.0)
            else:
                r = min(max(hf[i, H_A0] + slope * (te - hf[i, H_RT0]), 0.0), 1.0)
            if k & K_CYC:
                cap = 1.0
            else:
                fo = hf[i, H_FO]
                if fo == 0.0:
                    cap = 1.0 if tau < tot else 0.0
                else:
                    cap = min(max((tot - tau) / fo, 0.0), 1.0)
            v = min(r, cap)
        act[i] = v
        if (k & K_CYC) and not (tau >= 0.0 and tau < tot):  # tau % tot is tau on [0, tot)
            w = tau % tot
            tau = 0.0 if w >= tot else w
        O.tau[n, i] = tau
    # layered weights over the cached order (as _layered: sums in slot order within a level)
    w = O.weight[n]
    cnt = H.cnt[n]
    rem = 1.0
    j = 0
    while j < cnt:
        e = j + 1
        while e < cnt and not H.newlvl[n, e]:
            e += 1
        tot_a = 0.0
        for q in range(j, e):
            tot_a += act[H.order[n, q]]
        if tot_a > 0.0:
            take = rem * min(1.0, tot_a)
            for q in range(j, e):
                i = H.order[n, q]
                w[i] = take * act[i] / tot_a
            rem -= take
        else:
            for q in range(j, e):
                w[H.order[n, q]] = 0.0
        j = e
    O.neutral[n] = rem
    O.flags[n] = H.sflags[n]
    O.boundaries[n] = 0


@numba.njit(cache=True, _nrt=False)
def _lean(S, L, T, P, O, H, n, tk, dt, rate):
    rest = rate * dt
    if H.valid[n] and S.D[n, 0] - S.u[n] > rest + BOUNDARY_EPS:
        S.u[n] += rest
        _quiet(S, O, H, n, tk + dt)
    else:
        _one(S, L, T, P, O, n, tk, dt, rate)
        _cache(S, L, P, H, n)


@numba.njit(cache=True, _nrt=False)
def _lean_serial(S, L, T, P, O, H, tk, dt, rate):
    for n in range(S.u.shape[0]):
        _lean(S, L, T, P, O, H, n, tk, dt, rate[n])


@numba.njit(cache=True, parallel=True, _nrt=False)
def _lean_parallel(S, L, T, P, O, H, tk, dt, rate):
    for n in prange(S.u.shape[0]):
        _lean(S, L, T, P, O, H, n, tk, dt, rate[n])


@numba.njit(cache=True, _nrt=False)
def _frame_serial(S, L, T, P, O, tk, dt, rate):
    for n in range(S.u.shape[0]):
        _one(S, L, T, P, O, n, tk, dt, rate[n])


@numba.njit(cache=True, parallel=True, _nrt=False)
def _frame_parallel(S, L, T, P, O, tk, dt, rate):
    for n in prange(S.u.shape[0]):
        _one(S, L, T, P, O, n, tk, dt, rate[n])


class NumbaCrowd:
    """``N`` characters, one numba call per frame (commands, then the character loop).

    Args:
      clips: the library's clips (a clip id indexes them).
      num_characters: ``N``.
      slots, window, idle_step, min_step, max_start_delay, tension: as ``cs.Crowd``.
      parallel: run the character loop with ``prange`` over every core.
      lean: the full step only for characters with an event this frame, a cached evaluation
        for the others (the default); ``False``: every character evaluates every output
        from its full state every frame (the previous loop).
    """

    def __init__(self, clips, num_characters: int, *, slots: int = 4, window: int = 5,
                 idle_step: float = 0.25, min_step: float = 0.02, max_start_delay: int | None = 16,
                 tension: float = 0.0, parallel: bool = False, lean: bool = True):
        tab = clip_tables(clips)
        self.lib = Lib(tab["phases"], tab["durations"], tab["starts"], tab["length"], tab["cyclic"],
                       tab["total"], tab["table"])
        self.n, self.a, self.k = int(num_characters), int(slots), int(window) + 1
        self.params = np.array([idle_step, min_step, -1 if max_start_delay is None else max_start_delay,
                                tension], np.float64)
        self.state = make_state(self.n, self.a, self.k, idle_step, min_step)
        self.out = make_out(self.n, self.a)
        self.hot = make_hot(self.n, self.a)
        self.parallel = bool(parallel)
        self.lean = bool(lean)
        self.frame = 0

    def _loop(self, S, O, H, tk, dt, rate):
        L = self.lib
        if self.lean:
            fn = _lean_parallel if self.parallel else _lean_serial
            fn(S, L, L.table, self.params, O, H, tk, dt, rate)
        else:
            fn = _frame_parallel if self.parallel else _frame_serial
            fn(S, L, L.table, self.params, O, tk, dt, rate)

    def compile(self) -> float:
        """Compiles the kernels on a throwaway crowd of 2 characters; returns seconds."""
        t = time.perf_counter()
        tmp = make_state(2, self.a, self.k, self.params[0], self.params[1])
        out = make_out(2, self.a)
        hot = make_hot(2, self.a)
        ev = empty_events()
        _commands(tmp, self.lib, self.lib.table, self.params, hot, *(ev[k] for k in EVENT_KEYS), 0.0, 0)
        self._loop(tmp, out, hot, 0.0, 1 / 60, np.ones(2))
        return time.perf_counter() - t

    def step(self, events: dict, tk: float, dt: float, rate) -> Out:
        """One frame at real time ``tk``: ``events`` sorted by (char, kind, slot)."""
        S, L = self.state, self.lib
        if events["char"].shape[0]:
            _commands(S, L, L.table, self.params, self.hot, *(events[k] for k in EVENT_KEYS), float(tk),
                      self.frame)
        self._loop(S, self.out, self.hot, float(tk), float(dt), rate)
        self.frame += 1
        return self.out

    def state_bytes(self) -> int:
        """Bytes of state (scratch apart), the lean loop's cache included."""
        own = sum(x.nbytes for name, x in self.state._asdict().items() if name not in _SCRATCH)
        return own + (sum(x.nbytes for x in self.hot) if self.lean else 0)


EVENT_KEYS = ("char", "kind", "slot", "clip", "prio", "fade_in", "fade_out", "stop_fade", "best")


def empty_events() -> dict:
    return dict(char=np.zeros(0, np.int32), kind=np.zeros(0, np.int8), slot=np.zeros(0, np.int32),
                clip=np.zeros(0, np.int32), prio=np.zeros(0), fade_in=np.zeros(0), fade_out=np.zeros(0),
                stop_fade=np.zeros(0), best=np.zeros(0, np.bool_))
