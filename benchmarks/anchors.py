"""The lean anchors the speed figures are ratios to: hand-written numba loops, one thread.

Two loops of the kind a game engine's programmer writes by hand, each held to the project's
reference by ``--check``:

* :class:`ClockAnchor`, the clocks: an event-driven loop over characters. A character
  without a command this frame advances its time inside its step and, unless that crosses
  the step's end, evaluates each joined slot's Hermite warp (a cubic in the step time, its
  coefficients cached at the character's last event), activation ramp and layered blend
  weights from a 64-byte record per slot. A character with a command or a boundary in the
  frame runs the full step (commands, shift, leave, plan rows with the combination lookup
  table, pending starts, votes, freeze) and rebuilds its records. Float64; the state is a
  handful of packed arrays with the character first.
* :class:`PoseAnchor`, the pose: per character, each slot's two frames of local rotations
  (and the neutral clip's) sampled, blended by weight with hemisphere alignment and
  normalized (one Markley step, as ``crowdsync.pose.pose_frame(refine=1)``), the root's
  blended velocity integrated and forward kinematics run over the rig's joints, fused in one
  loop.

What the clock anchor implements, and so the traffic it is given: starts (``entry`` first
or best, fades, priorities, cyclic and one-shot clips), stops (the action's own fade-out or
another), ``max_start_delay``, ``idle_step``, ``min_step``, ``tension``, any window and slot
count (at most 8 slots), every character at rate 1. It has no reset, no ``entry="same"``, no
``join_vote`` and no frame flags (released, clamped, dropped ...): the crowd benchmark's
traffic has none of them. A join plays its entry element in the step frozen before it (the
paper's squeeze, ``join_rate=None``): the library's default ``join_rate`` holds a long entry
element over more steps instead, which changes a few joins' clocks, not the work per frame,
so ``--check`` holds the anchor to the reference with ``join_rate=None``. A held element
(rules 2 and 3) casts no vote on its step while an advancing one votes, as in the library. It computes the reference's clocks for that traffic: elements,
supports, clips and step boundaries exactly, motion times, weights and the neutral weight to
``CLOCK_TOL`` (the warp is evaluated as a cubic's power form, the ramp as ``b + slope * t``,
so the last bits differ).

    python benchmarks/anchors.py --check    # both anchors against the reference (compiling: ~40 s of CPU)
    python benchmarks/anchors.py --quick    # compile both, time 10 frames at N = 1 000
    python benchmarks/anchors.py -N 100000 --frames 120
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

import numba
import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests"))

CLOCK_TOL = 1e-9
"""Motion times (seconds, wrapped), activations, weights and the neutral weight."""
POSE_TOL = 2e-5
"""Joint positions (metres) and root ground position against ``pose_frame`` (float32)."""

DS, RS, LS, FL, ERR = 0, 1, 2, 3, 4
FREE, PENDING, ACTIVE, STOPPING, LEAVING = 0, 1, 2, 3, 4
MAX_BOUNDARIES = 8
EPS = 1e-9  # a boundary within 1e-9 s of the frame's end is crossed (as the engine)
START, STOP = 2, 1  # event kinds (crowd_budget's traffic; 0, a reset, is not implemented)

# per-slot floats F[n, i, :]
PRIO, FI, FO, T0, A0, SLOPE, SU0, STAU0, SLEN, PT, PTAU, REM, D0, D1, V0, V1 = range(16)
# per-slot ints I[n, i, :]
STATUS, CLIP, BEST, QFRAME, FAILS, HASPREV = range(6)
# per-character floats C[n, :]; ints CI[n, :]
U, DD0, DD1 = range(3)
VOTED0, VOTED1, NB, VALID = range(4)
# row bits R[n, i, r]
PRESENT, ADV, REL = 1, 2, 4
# the quiet record H[n, i, :]: t0, h, the cubic's c0..c3, ramp b, slope; G[n, i, :]: total, fade-out
K_JOINED, K_ACT, K_CAP, K_WRAP = 1, 2, 4, 8


def clip_tables(clips):
    """(phases, durations, starts, length, cyclic, total, combine table) of a clip list."""
    from crowdsync import COMBINE_TABLE
    c, width = len(clips), max(cl.length for cl in clips)
    ph = np.zeros((c, width), np.int8)
    dur = np.zeros((c, width))
    starts = np.zeros((c, width + 1))
    length = np.zeros(c, np.int32)
    cyc = np.zeros(c, np.bool_)
    total = np.zeros(c)
    for i, cl in enumerate(clips):
        k = cl.length
        ph[i, :k], ph[i, k:] = cl.phases, cl.phases[-1]
        dur[i, :k] = cl.durations
        acc = 0.0
        for m in range(k):  # sequential sums, as the reference accumulates them
            acc += float(cl.durations[m])
            starts[i, m + 1] = acc
        starts[i, k + 1:] = acc
        length[i], cyc[i], total[i] = k, cl.cyclic, acc
    return ph, dur, starts, length, cyc, total, np.ascontiguousarray(COMBINE_TABLE, np.int8)


jit = numba.njit(cache=True, _nrt=False)  # nothing is allocated inside: no reference counts


# --- clip tables (bounded element indices: in [0, n) if cyclic, else at most n) --------------
# Every stored element index is bounded already, so no lookup needs an integer modulo.

@jit
def _phase(L, c, e):
    return L[0][c, min(e, L[3][c] - 1)]


@jit
def _length(L, c, e):
    return L[1][c, e] if e < L[3][c] else 0.0


@jit
def _start(L, c, e):
    return L[2][c, min(e, L[3][c])]


@jit
def _offset(L, c, e, r):
    n = L[3][c]
    if not L[4][c]:
        return min(e + r, n)
    x = e + r
    while x >= n:
        x -= n
    return x


# --- warp and activation of the full step (the reference's formulas) ---------------------------

@jit
def _tangents(t0, tau0, t1, tau1, hp, pt, ptau, hn, nt, ntau, tension):
    delta = (tau1 - tau0) / (t1 - t0)
    m0 = delta
    if hp and t0 - pt > 0.0:
        m0 = min(max((1.0 - tension) * (tau1 - ptau) / (t1 - pt), 0.0), 3.0 * min((tau0 - ptau) / (t0 - pt), delta))
    m1 = delta
    if hn and nt - t1 > 0.0:
        m1 = min(max((1.0 - tension) * (ntau - tau0) / (nt - t0), 0.0), 3.0 * min((ntau - tau1) / (nt - t1), delta))
    return m0, m1


@jit
def _segment(S, n, i, tension):
    """Slot ``i``'s warp segment: ``(t0, h, tau0, tau1, m0, m1)`` (``h <= 0``: flat)."""
    F, I, R, C = S[0], S[1], S[3], S[4]
    t0, tau0 = F[n, i, SU0], F[n, i, STAU0]
    t1, tau1 = C[n, DD0], F[n, i, STAU0] + F[n, i, SLEN]
    h = t1 - t0
    if not h > 0.0:
        return t0, h, tau0, tau1, 0.0, 0.0
    hp = I[n, i, HASPREV] != 0 and F[n, i, PT] > 0.0
    hn = (R[n, i, 1] & PRESENT) != 0 and F[n, i, D1] > 0.0  # a step that plays nothing of it is no neighbour
    m0, m1 = _tangents(t0, tau0, t1, tau1, hp, t0 - F[n, i, PT], tau0 - F[n, i, PTAU],
                       hn, t1 + C[n, DD1], tau1 + F[n, i, D1], tension)
    return t0, h, tau0, tau1, m0, m1


@jit
def _cap(S, L, n, i, tension):
    F, I = S[0], S[1]
    c = I[n, i, CLIP]
    if L[4][c]:
        return 1.0
    t0, h, tau0, tau1, m0, m1 = _segment(S, n, i, tension)
    tau = tau0
    if h > 0.0:
        s = min(max((S[4][n, U] - t0) / h, 0.0), 1.0)
        s2 = s * s
        s3 = s2 * s
        tau = ((2.0 * s3 - 3.0 * s2 + 1.0) * tau0 + (s3 - 2.0 * s2 + s) * h * m0
               + (-2.0 * s3 + 3.0 * s2) * tau1 + (s3 - s2) * h * m1)
    fo, tot = F[n, i, FO], L[5][c]
    if fo == 0.0:
        return 1.0 if tau < tot else 0.0
    return min(max((tot - tau) / fo, 0.0), 1.0)


@jit
def _act(S, L, n, i, t, tension):
    F, st = S[0], S[1][n, i, STATUS]
    if st != ACTIVE and st != STOPPING:
        return 0.0
    r = F[n, i, A0] if F[n, i, SLOPE] == 0.0 else F[n, i, A0] + F[n, i, SLOPE] * (t - F[n, i, T0])
    return min(min(max(r, 0.0), 1.0), _cap(S, L, n, i, tension))


@jit
def _layered(S, n, mask, act, out):
    """Layered blend weights of the slots in ``mask`` (priority levels, ties to the lower slot)."""
    F = S[0]
    a = mask.shape[0]
    done = S[6][2]
    for i in range(a):
        out[i] = 0.0
        done[i] = 0.0 if mask[i] else 1.0
    rem = 1.0
    while True:
        top = -1
        for i in range(a):
            if done[i] == 0.0 and (top < 0 or F[n, i, PRIO] > F[n, top, PRIO]):
                top = i
        if top < 0:
            return rem
        level = F[n, top, PRIO]
        s = 0.0
        for i in range(a):
            if done[i] == 0.0 and F[n, i, PRIO] == level:
                s += act[i]
        take = rem * min(1.0, s)
        for i in range(a):
            if done[i] == 0.0 and F[n, i, PRIO] == level:
                if s > 0.0:
                    out[i] = take * act[i] / s
                done[i] = 1.0
        if s > 0.0:
            rem -= take


# --- rows -----------------------------------------------------------------------------------

@jit
def _support(S, L, n, r, exclude):
    """Combination of row ``r`` (released slots count as DS) without the slots ``exclude`` marks."""
    I, E, R, T = S[1], S[2], S[3], L[6]
    out = DS
    for i in range(R.shape[1]):
        if (R[n, i, r] & (PRESENT | REL)) == PRESENT and exclude[i] == 0.0:
            out = T[out, _phase(L, I[n, i, CLIP], E[n, i, r])]
    return out


@jit
def _remove(S, n, i, r):
    S[2][n, i, r] = 0
    S[3][n, i, r] = 0
    if r == 0:
        S[0][n, i, D0] = 0.0
        S[0][n, i, V0] = 0.0
    elif r == 1:
        S[0][n, i, D1] = 0.0
        S[0][n, i, V1] = 0.0


@jit
def _clear(S, n, i):
    F, I = S[0], S[1]
    I[n, i, STATUS] = FREE
    I[n, i, FAILS] = 0
    I[n, i, HASPREV] = 0
    for k in (T0, A0, SLOPE, SU0, STAU0, SLEN, PT, PTAU, REM):
        F[n, i, k] = 0.0


@jit
def _plan(S, L, n, j):
    """Plans row ``j`` from row ``j - 1``: advance all (rule 1), hold the opposite foot of the
    highest-priority single support (rule 2), else by priority advance, hold or release (rule 3)."""
    F, I, E, R, T = S[0], S[1], S[2], S[3], L[6]
    a = R.shape[1]
    comb = DS
    for i in range(a):
        if (R[n, i, j - 1] & PRESENT) and I[n, i, STATUS] != LEAVING:
            E[n, i, j] = _offset(L, I[n, i, CLIP], E[n, i, j - 1], 1)
            R[n, i, j] = PRESENT | ADV
            comb = T[comb, _phase(L, I[n, i, CLIP], E[n, i, j])]
        else:
            E[n, i, j] = 0
            R[n, i, j] = 0
    if comb != ERR:
        return
    top = -1
    for i in range(a):
        if R[n, i, j] & PRESENT:
            p = _phase(L, I[n, i, CLIP], E[n, i, j])
            if (p == RS or p == LS) and (top < 0 or F[n, i, PRIO] > F[n, top, PRIO]):
                top = i
    opp = LS if _phase(L, I[n, top, CLIP], E[n, top, j]) == RS else RS
    comb = DS
    for i in range(a):
        if R[n, i, j] & PRESENT:
            if _phase(L, I[n, i, CLIP], E[n, i, j]) == opp:
                E[n, i, j] = E[n, i, j - 1]
                R[n, i, j] = PRESENT
            comb = T[comb, _phase(L, I[n, i, CLIP], E[n, i, j])]
    if comb != ERR:
        return
    done = S[6][2]
    for i in range(a):
        done[i] = 0.0 if R[n, i, j] & PRESENT else 1.0
    run = DS
    while True:
        k = -1
        for i in range(a):
            if done[i] == 0.0 and (k < 0 or F[n, i, PRIO] > F[n, k, PRIO]):
                k = i
        if k < 0:
            return
        done[k] = 1.0
        c = I[n, k, CLIP]
        cand = _offset(L, c, E[n, k, j - 1], 1)
        r = T[run, _phase(L, c, cand)]
        if r != ERR:
            run = r
            E[n, k, j] = cand
            R[n, k, j] = PRESENT | ADV
            continue
        r = T[run, _phase(L, c, E[n, k, j - 1])]
        if r != ERR:
            run = r
            E[n, k, j] = E[n, k, j - 1]
            R[n, k, j] = PRESENT
        else:
            E[n, k, j] = cand
            R[n, k, j] = PRESENT | ADV | REL


@jit
def _votes(S, L, P, n, j, t):
    """Votes and duration of row ``j`` (0 or 1) from its shares."""
    F, I, E, R, C, CI = S[0], S[1], S[2], S[3], S[4], S[5]
    a = R.shape[1]
    mask, act = S[6][0], S[6][1]
    advancing = False
    for i in range(a):
        c = I[n, i, CLIP]
        m = (R[n, i, j] & PRESENT) != 0 and I[n, i, STATUS] != LEAVING and (L[4][c] or E[n, i, j] < L[3][c])
        mask[i] = 1.0 if m else 0.0
        advancing = advancing or (m and (R[n, i, j] & ADV) != 0)
    for i in range(a):
        if advancing and (R[n, i, j] & ADV) == 0:
            mask[i] = 0.0   # a held element casts no vote while an advancing one votes
        act[i] = 0.0
        if mask[i] != 0.0:
            act[i] = min(1.0, _cap(S, L, n, i, P[3])) if I[n, i, STATUS] == ACTIVE else _act(S, L, n, i, t, P[3])
    v = S[6][3]
    _layered(S, n, mask, act, v)
    sv = 0.0
    num = 0.0
    for i in range(a):
        if mask[i] != 0.0:
            F[n, i, V0 + j] = v[i]
            sv += v[i]
        else:
            F[n, i, V0 + j] = 0.0
    for i in range(a):
        if mask[i] != 0.0:
            num += v[i] * F[n, i, D0 + j]
    dur = num / sv if sv > 0.0 else P[0]
    CI[n, VOTED0 + j] = sv > 0.0
    C[n, DD0 + j] = max(dur, P[1])


@jit
def _freeze_row1(S, L, P, n, t):
    F, I, E, R = S[0], S[1], S[2], S[3]
    a, k = R.shape[1], R.shape[2]
    for i in range(a):
        if not R[n, i, 1] & PRESENT:
            F[n, i, D1] = 0.0
            continue
        m = _length(L, I[n, i, CLIP], E[n, i, 1]) if R[n, i, 1] & ADV else F[n, i, REM]
        count = 1
        for r in range(2, k):
            if (R[n, i, r] & (PRESENT | ADV)) == PRESENT:
                count += 1
            else:
                break
        F[n, i, D1] = m / count
        F[n, i, REM] = m - F[n, i, D1]
    _votes(S, L, P, n, 1, t)


# --- starts -------------------------------------------------------------------------------

@jit
def _try(S, L, P, n, i, f, t, boundary):
    """One try of slot ``i``'s pending start on row 0 at progress ``f``; joins if it can."""
    F, I, E, R, C, T = S[0], S[1], S[2], S[3], S[4], L[6]
    k = R.shape[2]
    c = I[n, i, CLIP]
    none, sup = S[6][4], S[6][5]
    for r in range(k):
        sup[r] = _support(S, L, n, r, none)
    for e0 in range(L[3][c] if (I[n, i, BEST] and L[4][c]) else 1):
        ok = True
        for r in range(k):
            if T[int(sup[r]), _phase(L, c, _offset(L, c, e0, r))] == ERR:
                ok = False
                break
        if not ok:
            continue
        I[n, i, STATUS] = ACTIVE
        F[n, i, T0] = t
        F[n, i, A0], F[n, i, SLOPE] = (1.0, 0.0) if F[n, i, FI] == 0.0 else (0.0, 1.0 / F[n, i, FI])
        for r in range(k):
            E[n, i, r] = _offset(L, c, e0, r)
            R[n, i, r] = PRESENT | ADV
        l0 = _length(L, c, e0)
        F[n, i, SU0] = C[n, U]
        F[n, i, STAU0] = _start(L, c, e0) + f * l0
        F[n, i, SLEN] = (1.0 - f) * l0
        I[n, i, HASPREV] = 0
        F[n, i, PT] = 0.0
        F[n, i, PTAU] = 0.0
        F[n, i, D0] = l0
        F[n, i, V0] = 0.0
        if not boundary:
            F[n, i, D1] = _length(L, c, _offset(L, c, e0, 1))
            F[n, i, V1] = 0.0
            F[n, i, REM] = 0.0
        return True
    I[n, i, FAILS] += 1
    if P[2] >= 0 and I[n, i, FAILS] > P[2]:
        _clear(S, n, i)  # dropped
    return False


# --- the boundary -------------------------------------------------------------------------

@jit
def _boundary(S, L, P, n, tb, d_actual):
    """Ends the current step after ``d_actual`` and runs the boundary work at real time ``tb``."""
    F, I, E, R, C, CI = S[0], S[1], S[2], S[3], S[4], S[5]
    a, k = R.shape[1], R.shape[2]
    CI[n, NB] += 1
    ends, was = S[6][1], S[6][0]
    for i in range(a):
        was[i] = 1.0 if R[n, i, 0] & PRESENT else 0.0
        if was[i] != 0.0:
            ends[i] = F[n, i, STAU0] + F[n, i, SLEN]
            F[n, i, PT] = d_actual - F[n, i, SU0]
            F[n, i, PTAU] = F[n, i, SLEN]
        # a. shift
        for r in range(k - 1):
            E[n, i, r] = E[n, i, r + 1]
            R[n, i, r] = R[n, i, r + 1]
        E[n, i, k - 1] = 0
        R[n, i, k - 1] = 0
        F[n, i, D0], F[n, i, V0], F[n, i, D1], F[n, i, V1] = F[n, i, D1], F[n, i, V1], 0.0, 0.0
    C[n, DD0], C[n, DD1] = C[n, DD1], 0.0
    CI[n, VOTED0], CI[n, VOTED1] = CI[n, VOTED1], 0
    C[n, U] = 0.0
    for i in range(a):
        if not R[n, i, 0] & PRESENT:
            I[n, i, HASPREV] = 0
            continue
        c = I[n, i, CLIP]
        if R[n, i, 0] & ADV:
            F[n, i, STAU0] = _start(L, c, E[n, i, 0])
        elif L[4][c]:
            w = ends[i] % L[5][c]
            F[n, i, STAU0] = 0.0 if w >= L[5][c] else w
        else:
            F[n, i, STAU0] = ends[i]
        F[n, i, SU0] = 0.0
        F[n, i, SLEN] = F[n, i, D0]
        I[n, i, HASPREV] = 1 if was[i] != 0.0 else 0
    # b. actions whose activation is 0 begin leaving
    changed = False
    for i in range(a):
        st = I[n, i, STATUS]
        if st != ACTIVE and st != STOPPING:
            continue
        if (_cap(S, L, n, i, P[3]) if st == ACTIVE else _act(S, L, n, i, tb, P[3])) <= 0.0:
            I[n, i, STATUS] = LEAVING
            for r in range(2, k):
                _remove(S, n, i, r)
            changed = True
    # c. leave pass in slot order, seeing the removals made before
    ex = S[6][4]
    for i in range(a):
        if I[n, i, STATUS] != LEAVING:
            continue
        ex[i] = 1.0
        if _support(S, L, n, 0, ex) != ERR and _support(S, L, n, 1, ex) != ERR:
            for r in range(k):
                _remove(S, n, i, r)
            _clear(S, n, i)
            changed = True
            ex[i] = 0.0  # removed: no longer in any row
        else:
            ex[i] = 0.0
    # d. re-plan after a change, then the new frontier
    if changed:
        for j in range(2, k - 1):
            _plan(S, L, n, j)
    _plan(S, L, n, k - 1)
    # e. pending starts in queue order (effect frame, then slot)
    idle_before = True
    for i in range(a):
        if (R[n, i, 0] & PRESENT) and I[n, i, STATUS] != LEAVING:
            idle_before = False
    done = S[6][3]
    for i in range(a):
        done[i] = 0.0 if I[n, i, STATUS] == PENDING else 1.0
    joined = False
    while True:
        q = -1
        for i in range(a):
            if done[i] == 0.0 and (q < 0 or I[n, i, QFRAME] < I[n, q, QFRAME]):
                q = i
        if q < 0:
            break
        done[q] = 1.0
        if I[n, q, STATUS] == PENDING and _try(S, L, P, n, q, 0.0, tb, True):
            joined = True
    # f. freeze
    if joined and (CI[n, VOTED0] == 0 or idle_before):
        _votes(S, L, P, n, 0, tb)
    _freeze_row1(S, L, P, n, tb)


# --- commands -------------------------------------------------------------------------------

@jit
def _commands(S, L, P, ev_char, ev_kind, ev_slot, ev_clip, ev_prio, ev_fi, ev_fo, ev_sfade, ev_best, tk, frame):
    """This frame's commands (sorted by character, kind, slot): stops, then starts."""
    F, I, R, C, CI = S[0], S[1], S[3], S[4], S[5]
    a = R.shape[1]
    new = S[6][7]
    q, m = 0, ev_char.shape[0]
    while q < m:
        n = ev_char[q]
        CI[n, VALID] = 0  # the full step this frame
        hi = q
        while hi < m and ev_char[hi] == n:
            hi += 1
        for i in range(a):
            new[i] = 0.0
        any_new = False
        for e in range(q, hi):
            i = ev_slot[e]
            st = I[n, i, STATUS]
            if ev_kind[e] == STOP:
                if st == PENDING:
                    _clear(S, n, i)  # dropped
                elif st == ACTIVE:
                    act = _act(S, L, n, i, tk, P[3])
                    fo = ev_sfade[e] if ev_sfade[e] >= 0.0 else F[n, i, FO]
                    I[n, i, STATUS] = STOPPING
                    F[n, i, T0] = tk
                    F[n, i, A0], F[n, i, SLOPE] = (0.0, 0.0) if fo == 0.0 else (act, -1.0 / fo)
            elif st == FREE:  # a start into a busy slot is dropped
                _clear(S, n, i)
                I[n, i, STATUS] = PENDING
                I[n, i, CLIP] = ev_clip[e]
                I[n, i, BEST] = ev_best[e]
                I[n, i, QFRAME] = frame
                F[n, i, PRIO], F[n, i, FI], F[n, i, FO] = ev_prio[e], ev_fi[e], ev_fo[e]
                new[i] = 1.0
                any_new = True
        q = hi
        if not any_new:
            continue
        idle = True
        for i in range(a):
            if (R[n, i, 0] & PRESENT) and I[n, i, STATUS] != LEAVING:
                idle = False
        if idle and C[n, U] > 0.0:  # a cut: the idle step ends now, the starts join at its boundary
            _boundary(S, L, P, n, tk, C[n, U])
            continue
        joined = False
        f = 0.0 if idle else min(max(C[n, U] / C[n, DD0], 0.0), 1.0)
        for i in range(a):
            if new[i] != 0.0 and (idle or L[4][I[n, i, CLIP]]) and _try(S, L, P, n, i, f, tk, False):
                joined = True
        if joined and (idle or (C[n, U] == 0.0 and CI[n, VOTED0] == 0)):
            _votes(S, L, P, n, 0, tk)
            _votes(S, L, P, n, 1, tk)


# --- the frame -------------------------------------------------------------------------------

@jit
def _record(S, L, P, Hh, G, K, O, n):
    """After character ``n``'s full step: its quiet records and the outputs fixed until its next event."""
    F, I, E, R = S[0], S[1], S[2], S[3]
    a = R.shape[1]
    cnt = 0
    for i in range(a):
        st = I[n, i, STATUS]
        c = I[n, i, CLIP]
        present = (R[n, i, 0] & PRESENT) != 0
        O[4][n, i] = E[n, i, 0] if present else -1
        if not (st == ACTIVE or st == STOPPING or st == LEAVING):
            K[0][n, i] = 0
            O[3][n, i] = -1
            O[0][n, i] = 0.0
            continue
        O[3][n, i] = c
        t0, h, tau0, tau1, m0, m1 = _segment(S, n, i, P[3])
        hr = Hh[n, i]
        hr[0], hr[1], hr[2] = t0, h, tau0
        if h > 0.0:  # tau0 + s h m0 + s^2 (3 (tau1 - tau0) - h (2 m0 + m1)) + s^3 (2 (tau0 - tau1) + h (m0 + m1))
            hr[3] = h * m0
            hr[4] = 3.0 * (tau1 - tau0) - h * (2.0 * m0 + m1)
            hr[5] = 2.0 * (tau0 - tau1) + h * (m0 + m1)
        else:
            hr[1], hr[3], hr[4], hr[5] = 1.0, 0.0, 0.0, 0.0
        hr[6] = F[n, i, A0] - F[n, i, SLOPE] * F[n, i, T0]
        hr[7] = F[n, i, SLOPE]
        tot = L[5][c]
        G[n, i, 0], G[n, i, 1] = tot, F[n, i, FO]
        kind = K_JOINED
        if st != LEAVING:
            kind |= K_ACT
        if not L[4][c]:
            kind |= K_CAP
        elif not (min(tau0, tau1) >= 0.0 and max(tau0, tau1) < tot * (1.0 - 1e-12)):
            kind |= K_WRAP
        K[0][n, i] = kind
        # the blend order: priority descending, ties to the lower slot; bit 4 marks a new level
        j = cnt
        while j > 0 and F[n, K[1][n, j - 1] & 7, PRIO] < F[n, i, PRIO]:
            K[1][n, j] = K[1][n, j - 1] & 7
            j -= 1
        K[1][n, j] = i
        cnt += 1
    for j in range(cnt):
        if j == 0 or F[n, K[1][n, j] & 7, PRIO] != F[n, K[1][n, j - 1] & 7, PRIO]:
            K[1][n, j] |= 16
    K[2][n] = cnt
    O[5][n] = _support(S, L, n, 0, S[6][4])
    S[5][n, VALID] = 1


@jit
def _frame(S, L, P, Hh, G, K, O, tk, dt):
    """One frame of every character (its commands applied already); ``O`` its outputs."""
    C, CI = S[4], S[5]
    a = Hh.shape[1]
    te = tk + dt
    tau_o, w_o, neu_o, nb_o = O[0], O[1], O[2], O[6]
    act = S[6][6]
    for n in range(C.shape[0]):
        rest = dt
        if CI[n, VALID] != 0 and C[n, DD0] - C[n, U] > rest + EPS:
            C[n, U] += rest  # quiet: inside its step
            nb_o[n] = 0
        else:
            t = tk
            count = 0
            while True:
                need = C[n, DD0] - C[n, U]
                if need > rest + EPS:
                    C[n, U] += rest
                    break
                if count == MAX_BOUNDARIES:
                    C[n, U] += rest
                    break
                h = min(max(need, 0.0), rest)
                carry = max(C[n, U] - C[n, DD0], 0.0)
                t += h
                rest = max(rest - h, 0.0)
                _boundary(S, L, P, n, t, C[n, DD0])
                C[n, U] = carry
                count += 1
            _record(S, L, P, Hh, G, K, O, n)
            nb_o[n] = CI[n, NB]
            CI[n, NB] = 0
        # every character: warps, activations and layered weights from its records
        u = C[n, U]
        kinds = K[0][n]
        for i in range(a):
            kd = kinds[i]
            act[i] = 0.0
            if kd == 0:
                continue
            hr = Hh[n, i]
            s = min(max((u - hr[0]) / hr[1], 0.0), 1.0)
            tau = hr[2] + s * (hr[3] + s * (hr[4] + s * hr[5]))
            if kd & K_ACT:
                v = min(max(hr[6] + hr[7] * te, 0.0), 1.0)
                if kd & K_CAP:
                    fo = G[n, i, 1]
                    if fo == 0.0:
                        cap = 1.0 if tau < G[n, i, 0] else 0.0
                    else:
                        cap = min(max((G[n, i, 0] - tau) / fo, 0.0), 1.0)
                    v = min(v, cap)
                act[i] = v
            if kd & K_WRAP:
                tot = G[n, i, 0]
                tau = tau % tot
                if tau >= tot:
                    tau = 0.0
            tau_o[n, i] = tau
        order = K[1][n]
        cnt = K[2][n]
        rem = 1.0
        j = 0
        while j < cnt:
            e = j + 1
            while e < cnt and not order[e] & 16:
                e += 1
            s = 0.0
            for q in range(j, e):
                s += act[order[q] & 7]
            take = rem * min(1.0, s)
            for q in range(j, e):
                i = order[q] & 7
                w_o[n, i] = take * act[i] / s if s > 0.0 else 0.0
            if s > 0.0:
                rem -= take
            j = e
        for i in range(a):
            if kinds[i] == 0:
                w_o[n, i] = 0.0
        neu_o[n] = rem


class ClockAnchor:
    """``N`` characters' clocks, one numba call for the commands and one for the frame.

    Args:
      clips: the library's clips (a clip id indexes them).
      num_characters: ``N``.
      slots, window, idle_step, min_step, max_start_delay, tension: as ``crowdsync.Crowd``.

    ``step(events, tk, dt)`` returns the frame's outputs, a dict of arrays (the anchor's own,
    overwritten next frame): ``tau`` (wrapped motion time, 0 unless joined), ``weight``
    ``[N, A]``, ``neutral`` ``[N]``, ``clip`` (-1 unless joined), ``elem`` (the shown step's
    element, bounded; -1 if absent) ``[N, A]``, ``support`` and ``boundaries`` ``[N]``.
    """

    def __init__(self, clips, num_characters: int, *, slots: int = 4, window: int = 5,
                 idle_step: float = 0.25, min_step: float = 0.02, max_start_delay: int | None = 16,
                 tension: float = 0.0):
        if slots > 8:
            raise ValueError(f"slots: {slots} (the anchor packs a slot index in 3 bits: at most 8)")
        self.lib = clip_tables(clips)
        n, a, k = int(num_characters), int(slots), int(window) + 1
        self.n, self.a, self.k = n, a, k
        self.params = np.array([idle_step, min_step, -1 if max_start_delay is None else max_start_delay,
                                tension], np.float64)
        C = np.zeros((n, 4))
        C[:, DD0] = C[:, DD1] = max(idle_step, min_step)
        scratch = np.zeros((8, max(a, k)))
        self.S = (np.zeros((n, a, 16)), np.zeros((n, a, 6), np.int64), np.zeros((n, a, k), np.int32),
                  np.zeros((n, a, k), np.int8), C, np.zeros((n, 4), np.int64), scratch)
        self.H = np.zeros((n, a, 8))
        self.G = np.zeros((n, a, 2))
        self.K = (np.zeros((n, a), np.int8), np.zeros((n, a), np.int8), np.zeros(n, np.int8))
        self.O = (np.zeros((n, a)), np.zeros((n, a)), np.ones(n), np.full((n, a), -1, np.int32),
                  np.full((n, a), -1, np.int32), np.zeros(n, np.int8), np.zeros(n, np.int32))
        self.frame = 0

    def step(self, events: dict, tk: float, dt: float) -> dict:
        """One frame at real time ``tk``; ``events`` sorted by (char, kind, slot), no resets."""
        if events["char"].shape[0]:
            _commands(self.S, self.lib, self.params, events["char"], events["kind"], events["slot"],
                      events["clip"], events["prio"], events["fade_in"], events["fade_out"],
                      events["stop_fade"], events["best"], float(tk), self.frame)
        _frame(self.S, self.lib, self.params, self.H, self.G, self.K, self.O, float(tk), float(dt))
        self.frame += 1
        return self.outputs()

    def outputs(self) -> dict:
        o = self.O
        return dict(tau=o[0], weight=o[1], neutral=o[2], clip=o[3], elem=o[4], support=o[5], boundaries=o[6])

    def state_bytes(self) -> int:
        return sum(x.nbytes for x in (*self.S[:6], self.H, self.G, *self.K))


def compile_clock() -> float:
    """Compiles (or loads from numba's cache) the clock kernels on 2 characters; seconds."""
    import crowdsync as cs
    t = time.perf_counter()
    anc = ClockAnchor(list(cs.builtin_library().clips), 2)
    ev = dict(char=np.zeros(1, np.int32), kind=np.full(1, START, np.int8), slot=np.zeros(1, np.int32),
              clip=np.zeros(1, np.int32), prio=np.zeros(1), fade_in=np.zeros(1), fade_out=np.zeros(1),
              stop_fade=np.full(1, -1.0), best=np.zeros(1, np.bool_))
    anc.step(ev, 0.0, 1 / 60)
    return time.perf_counter() - t


# --- the clock anchor's check ----------------------------------------------------------------

def check_clock(n: int = 24, slots: int = 4, n_frames: int = 900, seed: int = 3, window: int = 5) -> bool:
    """The clock anchor against ``tests/reference.py`` frame by frame on ``n`` characters."""
    from crowd_budget import FPS, frame_events, make_traffic, ref_commands
    from reference import RefCharacter

    import crowdsync as cs

    dt = 1.0 / FPS
    stand_r = cs.make_clip("stand_r", ["RS"], [1.0], cyclic=True)
    late_l = cs.make_clip("late_l", ["DS", "FL", "DS", "FL", "DS", "FL", "DS", "LS"], [0.1] * 8, cyclic=False)
    lib = cs.ClipLibrary(list(cs.builtin_library().clips) + [stand_r, late_l], capacity=16, max_length=8,
                         neutral="idle")
    clips = list(lib.clips)
    names = ("walk", "run", "hop_left", "hop_right", "idle", "jump", "punch", "stand_r", "late_l")
    traffic = make_traffic(lib, n, slots, n_frames, seed=seed, gap=(0.2, 1.5), clips=names)
    kw = dict(slots=slots, window=window, max_start_delay=4)
    refs = [RefCharacter(clips, join_rate=None, **kw) for _ in range(n)]   # the paper's squeeze (module docstring)
    anc = ClockAnchor(clips, n, **kw)
    length = np.array([c.length for c in clips])
    cyc = np.array([c.cyclic for c in clips])
    total = np.array([c.total for c in clips])
    bad, worst, first, seen = 0, 0.0, None, dict(boundaries=0, joined_slots=0, pending=0)
    for f in range(n_frames):
        ev = frame_events(traffic, f)
        per = ref_commands(ev, n)
        ro = [refs[c].step(per[c], dt, 1.0, time=f / FPS) for c in range(n)]
        o = anc.step(ev, f / FPS, dt)
        r_clip = np.array([x["clip"] for x in ro])
        r_elem = np.array([x["element"] for x in ro])
        safe = np.clip(r_clip, 0, None)
        r_elem = np.where(r_elem < 0, -1, np.where(cyc[safe], r_elem % length[safe], np.minimum(r_elem, length[safe])))
        r_tau = np.nan_to_num(np.array([x["tau"] for x in ro]))
        r_b = np.array([x["boundaries"] for x in ro])
        exact = dict(clip=np.array_equal(o["clip"], r_clip), elem=np.array_equal(o["elem"], r_elem),
                     support=np.array_equal(o["support"], [x["support"] for x in ro]),
                     boundaries=np.array_equal(o["boundaries"], r_b))
        played = r_clip >= 0
        d = np.where(played, o["tau"] - r_tau, 0.0)
        tot = total[safe]
        d = np.where(played & cyc[safe], (d + tot / 2) % tot - tot / 2, d)  # a cyclic time compares modulo its clip
        err = max(float(np.abs(d).max()), float(np.abs(o["weight"] - [x["weight"] for x in ro]).max()),
                  float(np.abs(o["neutral"] - [x["neutral"] for x in ro]).max()))
        worst = max(worst, err)
        seen["boundaries"] += int(r_b.sum())
        seen["joined_slots"] += int(played.sum())
        seen["pending"] += sum(bool(x["pending"]) for x in ro)
        if not all(exact.values()) or err > CLOCK_TOL:
            bad += 1
            if first is None:
                first = (f, [k for k, v in exact.items() if not v], err)
    print(f"clock anchor: {n} characters x {n_frames} frames (A = {slots}, window {window}) against "
          f"tests/reference.py; the reference saw {seen}: "
          + ("OK" if not bad else f"{bad} frames differ, first (frame, fields, error) {first}")
          + f"; largest float error {worst:.1e} (tolerance {CLOCK_TOL:g})")
    return bad == 0


# --- the pose anchor --------------------------------------------------------------------------

@jit
def _pose(tab, rtab, nfr, fps, cyc, off, par, nid, clip, tau, weight, neutral, ntime, rate,
          xz, head, pclip, ptau, pntime, started, dt, scale, pos, sc, rows, bq):
    """Poses every character: samples, blend (hemisphere, one Markley step), root, FK."""
    n, a = clip.shape
    k = a + 1
    jn = off.shape[1]
    fmax = tab.shape[0] // nfr.shape[0]
    w, f, sp, sw = sc[0], sc[1], sc[2], sc[5]
    srow, sh = rows[1], rows[2]
    rows = rows[0]
    for c in range(n):
        # weights, speeds and the two frames of each clip (the slots', then the neutral clip's)
        total = 0.0
        for s in range(k):
            if s < a:
                cid, t, ws = max(clip[c, s], 0), tau[c, s], weight[c, s] if clip[c, s] >= 0 else 0.0
                same = started[c] and pclip[c, s] >= 0 and pclip[c, s] == cid
                dtau = t - ptau[c, s]
            else:
                cid, t, ws = max(nid, 0), ntime[c], neutral[c] if nid >= 0 else 0.0
                same = started[c] and nid >= 0
                dtau = t - pntime[c]
            ws = max(ws, 0.0)
            w[s] = ws
            total += ws
            nf = nfr[cid]
            u = t * fps[cid]
            if cyc[cid]:
                uc = u % nf
                i0 = min(int(np.floor(uc)), nf - 1)
                fr = min(max(uc - i0, 0.0), 1.0)
                period = nf / fps[cid]
                if same and dtau < -0.5 * period:
                    dtau += period
            else:
                un = min(max(u, 0.0), max(nf - 1.0, 0.0))
                i0 = min(int(np.floor(un)), max(nf - 2, 0))
                fr = min(max(un - i0, 0.0), 1.0)
            rows[s] = cid * fmax + i0
            f[s] = fr
            sp[s] = min(max(dtau / dt if same else rate[c], 0.0), 10.0)
        for s in range(k):
            if total > 0.0:
                w[s] = w[s] / total
            else:
                w[s] = 1.0 if (s == a and nid >= 0) else 0.0
        # the 2K samples (each clip's two frames, weights w (1 - f) and w f), zero weights left out;
        # the reference (hemisphere) sample is the largest, the first of equal ones
        best, bw, ns = 0, -1.0, 0
        for h in range(2):
            for s in range(k):
                v = w[s] * (1.0 - f[s]) if h == 0 else w[s] * f[s]
                if v > bw:
                    best, bw = ns if v > 0.0 else best, v
                if v > 0.0:
                    sw[ns] = v
                    srow[ns] = rows[s]
                    sh[ns] = h
                    ns += 1
        rb, hb = srow[best], sh[best]
        # root: height, velocity and turn, each clip's at its speed
        height, vx, vz, turn = 0.0, 0.0, 0.0, 0.0
        for s in range(k):
            r = rows[s]
            ws = w[s] * sp[s]
            height += w[s] * (rtab[r, 0, 0] + f[s] * (rtab[r, 1, 0] - rtab[r, 0, 0]))
            vx += ws * (rtab[r, 0, 1] + f[s] * (rtab[r, 1, 1] - rtab[r, 0, 1]))
            vz += ws * (rtab[r, 0, 2] + f[s] * (rtab[r, 1, 2] - rtab[r, 0, 2]))
            turn += ws * (rtab[r, 0, 3] + f[s] * (rtab[r, 1, 3] - rtab[r, 0, 3]))
        # blend: the hemisphere-aligned weighted sum, normalized, then one power step
        # sum_s w_s (q_s . m) q_s, normalized; each pass elementwise over the joints (float32 lanes)
        for h in range(2):
            for j in range(jn):
                bq[h, 0, j] = 0.0
                bq[h, 1, j] = 0.0
                bq[h, 2, j] = 0.0
                bq[h, 3, j] = 0.0
        for s in range(ns):
            r, h, wv = srow[s], sh[s], np.float32(sw[s])
            for j in range(jn):
                qx, qy, qz, qw = tab[r, h, 0, j], tab[r, h, 1, j], tab[r, h, 2, j], tab[r, h, 3, j]
                d = qx * tab[rb, hb, 0, j] + qy * tab[rb, hb, 1, j] + qz * tab[rb, hb, 2, j] + qw * tab[rb, hb, 3, j]
                g = -wv if d < 0 else wv
                bq[0, 0, j] += g * qx
                bq[0, 1, j] += g * qy
                bq[0, 2, j] += g * qz
                bq[0, 3, j] += g * qw
        for it in range(2):
            for j in range(jn):
                mx, my, mz, mw = bq[it, 0, j], bq[it, 1, j], bq[it, 2, j], bq[it, 3, j]
                nn = np.sqrt(mx * mx + my * my + mz * mz + mw * mw)
                ok = nn > 1e-12
                inv = np.float32(1.0) / nn if ok else np.float32(0.0)
                bq[it, 0, j] = mx * inv
                bq[it, 1, j] = my * inv
                bq[it, 2, j] = mz * inv
                bq[it, 3, j] = mw * inv if ok else np.float32(1.0)
            if it == 1:
                break
            for s in range(ns):
                r, h, wv = srow[s], sh[s], np.float32(sw[s])
                for j in range(jn):
                    qx, qy, qz, qw = tab[r, h, 0, j], tab[r, h, 1, j], tab[r, h, 2, j], tab[r, h, 3, j]
                    g = wv * (qx * bq[0, 0, j] + qy * bq[0, 1, j] + qz * bq[0, 2, j] + qw * bq[0, 3, j])
                    bq[1, 0, j] += g * qx
                    bq[1, 1, j] += g * qy
                    bq[1, 2, j] += g * qz
                    bq[1, 3, j] += g * qw
        # FK in depth order (a joint's parent comes before it)
        th = head[c]
        ch, shh = np.cos(0.5 * th), np.sin(0.5 * th)
        for j in range(jn):
            x, y, z, ww = bq[1, 0, j], bq[1, 1, j], bq[1, 2, j], bq[1, 3, j]
            p = par[j]
            if j == 0:  # the root: the heading's yaw times its rotation, at the ground place and blended height
                x, y, z, ww = ch * x + shh * z, ch * y + shh * ww, ch * z - shh * x, ch * ww - shh * y
                px, py, pz = xz[c, 0], height * scale, xz[c, 1]
            elif p < 0:  # another root keeps its rest place
                px, py, pz = off[0, j] * scale, off[1, j] * scale, off[2, j] * scale
            else:
                bx, by, bz, bw = sc[7, 4 * p], sc[7, 4 * p + 1], sc[7, 4 * p + 2], sc[7, 4 * p + 3]
                vx_, vy_, vz_ = off[0, j] * scale, off[1, j] * scale, off[2, j] * scale
                tx, ty, tz = 2.0 * (by * vz_ - bz * vy_), 2.0 * (bz * vx_ - bx * vz_), 2.0 * (bx * vy_ - by * vx_)
                px = pos[c, p, 0] + vx_ + bw * tx + (by * tz - bz * ty)
                py = pos[c, p, 1] + vy_ + bw * ty + (bz * tx - bx * tz)
                pz = pos[c, p, 2] + vz_ + bw * tz + (bx * ty - by * tx)
                x, y, z, ww = (bw * x + bx * ww + by * z - bz * y, bw * y - bx * z + by * ww + bz * x,
                               bw * z + bx * y - by * x + bz * ww, bw * ww - bx * x - by * y - bz * z)
            sc[7, 4 * j], sc[7, 4 * j + 1], sc[7, 4 * j + 2], sc[7, 4 * j + 3] = x, y, z, ww
            pos[c, j, 0], pos[c, j, 1], pos[c, j, 2] = px, py, pz
        # the next frame: integrate the root (midpoint rule), keep the clocks
        mid = th + 0.5 * turn * dt
        cm, sm = np.cos(mid), np.sin(mid)
        xz[c, 0] += (vx * cm + vz * sm) * (scale * dt)
        xz[c, 1] += (vz * cm - vx * sm) * (scale * dt)
        head[c] = (th + turn * dt + np.pi) % (2.0 * np.pi) - np.pi
        for s in range(a):
            pclip[c, s] = clip[c, s]
            ptau[c, s] = tau[c, s]
        pntime[c] = ntime[c]
        started[c] = True


class PoseAnchor:
    """``N`` characters posed on a :class:`crowdsync.pose.RigLibrary`, one numba call per frame.

    ``step(clip, tau, weight, neutral, neutral_time, rate, dt)`` (a crowd frame's fields as
    host arrays) returns world joint positions ``float32[N, J, 3]`` in the skeleton's joint
    order and the root ground positions used ``float32[N, 2]``, as ``pose_frame`` with
    ``refine=1``, the default scale and the root integrated from the blend.
    """

    def __init__(self, rig, n: int, slots: int):
        self.tab = np.ascontiguousarray(rig.table, np.float32)
        self.rtab = np.ascontiguousarray(rig.root_table, np.float32)
        self.nfr = np.asarray(rig.num_frames, np.int64)
        self.fps = np.asarray(rig.fps, np.float32)
        self.cyc = np.asarray(rig.cyclic, np.bool_)
        self.off = np.ascontiguousarray(rig.offsets_ordered, np.float32)
        order = list(rig.order)
        inv = {j: d for d, j in enumerate(order)}
        self.par = np.array([inv[rig.parents[j]] if rig.parents[j] >= 0 else -1 for j in order], np.int64)
        if self.par[0] >= 0 or any(p >= d for d, p in enumerate(self.par)):
            raise ValueError("rig: expected its first joint in depth order to be the root, parents first")
        self.unorder = np.asarray(rig.unorder)
        self.nid = int(np.asarray(rig.neutral))
        self.scale = float(rig.leg_length)
        self.xz = np.zeros((n, 2), np.float32)
        self.head = np.zeros(n, np.float32)
        self.pclip = np.full((n, slots), -1, np.int32)
        self.ptau = np.zeros((n, slots), np.float32)
        self.pntime = np.zeros(n, np.float32)
        self.started = np.zeros(n, np.bool_)
        self.pos = np.zeros((n, self.off.shape[1], 3), np.float32)
        self.sc = np.zeros((8, max(4 * self.off.shape[1], 2 * (slots + 1))), np.float64)
        self.rows = np.zeros((3, 2 * (slots + 1)), np.int64)
        self.bq = np.zeros((2, 4, self.off.shape[1]), np.float32)

    def step(self, clip, tau, weight, neutral, neutral_time, rate, dt):
        xz = self.xz.copy()  # the place this pose uses (the state moves on)
        _pose(self.tab, self.rtab, self.nfr, self.fps, self.cyc, self.off, self.par, self.nid, clip, tau, weight,
              neutral, neutral_time, rate, self.xz, self.head, self.pclip, self.ptau, self.pntime, self.started,
              np.float32(dt), np.float32(self.scale), self.pos, self.sc, self.rows, self.bq)
        return self.pos[:, self.unorder], xz

    def step_raw(self, clip, tau, weight, neutral, neutral_time, rate, dt):
        """As :meth:`step`, the positions left in depth order (no copies: what the timing runs)."""
        _pose(self.tab, self.rtab, self.nfr, self.fps, self.cyc, self.off, self.par, self.nid, clip, tau, weight,
              neutral, neutral_time, rate, self.xz, self.head, self.pclip, self.ptau, self.pntime, self.started,
              np.float32(dt), np.float32(self.scale), self.pos, self.sc, self.rows, self.bq)
        return self.pos


def compile_pose() -> float:
    """Compiles (or loads from numba's cache) the pose kernel on 2 characters; seconds."""
    import crowdsync as cs
    t = time.perf_counter()
    rig = cs.pose.make_rig_library(cs.builtin_library())
    anc = PoseAnchor(rig, 2, 4)
    z = np.zeros((2, 4), np.float32)
    anc.step(np.full((2, 4), -1, np.int32), z, z, np.ones(2, np.float32), np.zeros(2, np.float32),
             np.ones(2, np.float32), 1 / 60)
    return time.perf_counter() - t


def crowd_frames(n: int, n_frames: int, slots: int = 4, seed: int = 5):
    """Crowd frames from the clock anchor on the crowd benchmark's traffic (built-in library):
    ``(clip, tau, weight, neutral, neutral_time, rate)`` float32 host arrays per frame."""
    from crowd_budget import FPS, frame_events, make_traffic

    import crowdsync as cs
    lib = cs.builtin_library()
    traffic = make_traffic(lib, n, slots, n_frames, seed=seed)
    anc = ClockAnchor(list(lib.clips), n, slots=slots)
    period = lib.clips[lib.neutral].total if lib.neutral >= 0 else 1.0
    out = []
    for f in range(n_frames):
        o = anc.step(frame_events(traffic, f), f / FPS, 1 / FPS)
        out.append((o["clip"].copy(), o["tau"].astype(np.float32), o["weight"].astype(np.float32),
                    o["neutral"].astype(np.float32), np.full(n, ((f + 1) / FPS) % period, np.float32),
                    np.ones(n, np.float32)))
    return out


def check_pose(n: int = 64, n_frames: int = 240, slots: int = 4) -> bool:
    """The pose anchor against ``crowdsync.pose.pose_frame`` (refine 1) over ``n_frames`` crowd frames."""
    import jax

    import crowdsync as cs

    rig = cs.pose.make_rig_library(cs.builtin_library())
    frames = crowd_frames(n, n_frames, slots)
    anc = PoseAnchor(rig, n, slots)
    st = cs.pose.init_pose_state(slots, n)
    worst_p, worst_r, blended = 0.0, 0.0, 0
    dt = 1 / 60
    for fr in frames:
        weight, neutral = fr[2], fr[3]

        class Frame:
            pass
        x = Frame()
        x.clip, x.motion_time, x.weight, x.neutral, x.neutral_time, x.rate = fr
        st, pose = cs.pose.pose_frame(rig, st, x, dt)
        pos, xz = anc.step(*fr, dt)
        pose = jax.device_get(pose)
        worst_p = max(worst_p, float(np.abs(pos - pose.positions).max()))
        worst_r = max(worst_r, float(np.abs(xz - pose.root_xz).max()))
        blended += int(((weight > 0).sum(1) + (neutral > 0) >= 2).sum())
    ok = worst_p <= POSE_TOL and worst_r <= POSE_TOL
    print(f"pose anchor: {n} characters x {n_frames} frames (A = {slots}, {len(rig.joint_names)} joints; "
          f"{blended} character-frames blend two clips or more) against crowdsync.pose.pose_frame: "
          f"{'OK' if ok else 'DIFFERS'}; largest joint position error {worst_p:.1e} m, root {worst_r:.1e} m "
          f"(tolerance {POSE_TOL:g} m)")
    return ok


# --- timing -------------------------------------------------------------------------------------

def time_anchors(n: int, frames: int, warmup: int, slots: int = 4) -> dict:
    """Median wall and CPU ms per frame of each anchor at ``n`` characters (after ``warmup`` frames)."""
    from crowd_budget import FPS, frame_events, make_traffic

    import crowdsync as cs
    lib = cs.builtin_library()
    traffic = make_traffic(lib, n, slots, warmup + frames)
    clock = ClockAnchor(list(lib.clips), n, slots=slots)
    pose = PoseAnchor(cs.pose.make_rig_library(lib), n, slots)
    wall = {"clock": [], "pose": []}
    cpu = {"clock": [], "pose": []}
    for f in range(warmup + frames):
        ev = frame_events(traffic, f)
        t0, c0 = time.perf_counter(), time.process_time()
        o = clock.step(ev, f / FPS, 1 / FPS)
        t1, c1 = time.perf_counter(), time.process_time()
        args = (o["clip"], o["tau"].astype(np.float32), o["weight"].astype(np.float32),
                o["neutral"].astype(np.float32), np.full(n, (f + 1) / FPS % 1.0, np.float32), np.ones(n, np.float32))
        t2, c2 = time.perf_counter(), time.process_time()
        pose.step_raw(*args, 1 / FPS)
        t3, c3 = time.perf_counter(), time.process_time()
        if f >= warmup:
            wall["clock"].append(t1 - t0)
            cpu["clock"].append(c1 - c0)
            wall["pose"].append(t3 - t2)
            cpu["pose"].append(c3 - c2)
    return {k: dict(wall_ms=float(np.median(wall[k])) * 1e3, cpu_ms=float(np.median(cpu[k])) * 1e3) for k in wall}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-N", "--n", default="1000,10000,100000", help="comma-separated crowd sizes")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--warmup", type=int, default=90)
    ap.add_argument("--quick", action="store_true", help="compile both anchors and time 10 frames at N = 1 000")
    ap.add_argument("--check", action="store_true",
                    help="hold the clock anchor to tests/reference.py and the pose anchor to pose_frame")
    args = ap.parse_args(argv)
    print(f"compile (or load from numba's cache): clock {compile_clock():.1f} s, pose {compile_pose():.1f} s "
          f"(load average {os.getloadavg()[0]:.2f})", flush=True)
    if args.check:
        ok = check_clock()
        ok &= check_pose()
        return 0 if ok else 1
    ns = [1000] if args.quick else [int(x) for x in args.n.split(",") if x]
    frames, warmup = (10, 10) if args.quick else (args.frames, args.warmup)
    for n in ns:
        r = time_anchors(n, frames, warmup)
        print(f"N = {n:>7d}: clock {r['clock']['wall_ms']:.3f} ms wall, {r['clock']['cpu_ms']:.3f} ms CPU "
              f"({r['clock']['cpu_ms'] * 1e6 / n:.0f} ns per character-frame); pose {r['pose']['wall_ms']:.3f} ms "
              f"wall, {r['pose']['cpu_ms']:.3f} ms CPU; A = 4, window 5, 60 Hz, {frames} frames after {warmup} "
              f"(load average {os.getloadavg()[0]:.2f})", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
