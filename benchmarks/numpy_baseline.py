"""NumPy baseline: the same discrete algorithm vectorized over characters with NumPy.

What a team without JAX would write first: the per-character algorithm of crowdsync and of
the plain-Python oracle ``tests/reference.py``, with
every scalar turned into an array over characters and Python loops over the few slots
(``A``) and window rows (``K = nk + 1``). Float64; element indices bounded (``e mod n``
for a cyclic clip, ``min(e, n)`` otherwise); time relative to the current step; the warp
is the same 4-knot cardinal Hermite.

Per frame: the commands of the characters that have one (gathered into a small batch),
then the characters that cross a step boundary (gathered, up to 8 times), then every
character's outputs (warp, activations, blend weights, support) in one vectorized pass.
Like the numba baseline it is event-driven at the granularity NumPy allows: boundary work
costs in proportion to the characters that cross.

This module also holds what both baselines share: phase and status codes, frame flag bits
and :func:`clip_tables`.
"""

from __future__ import annotations

import numpy as np

from crowdsync import COMBINE_TABLE, Phase

DS, RS, LS, FL, ERR = (int(p) for p in Phase)
FREE, PENDING, ACTIVE, STOPPING, LEAVING = range(5)
MAX_BOUNDARIES = 8
BOUNDARY_EPS = 1e-9  # as tests/reference.py: a boundary within 1e-9 s of the frame's end is crossed

# Frame flag bits (``Out.flags``), as the reference's frame flags.
OVERFLOW, DROPPED, RELEASED, CLAMPED, STOP_IGNORED, PENDING_FLAG, CUT, RESET = (1 << k for k in range(8))
FLAG_NAMES = {"overflow": OVERFLOW, "dropped": DROPPED, "released": RELEASED, "clamped": CLAMPED,
              "stop_ignored": STOP_IGNORED, "pending": PENDING_FLAG, "cut": CUT, "reset": RESET}


def clip_tables(clips) -> dict:
    """Padded per-clip tables (float64) of a sequence of :class:`crowdsync.Clip`."""
    c = len(clips)
    width = max(cl.length for cl in clips)
    ph = np.zeros((c, width), np.int8)
    dur = np.zeros((c, width), np.float64)
    starts = np.zeros((c, width + 1), np.float64)
    length = np.zeros(c, np.int32)
    cyc = np.zeros(c, np.bool_)
    total = np.zeros(c, np.float64)
    for i, cl in enumerate(clips):
        k = cl.length
        ph[i, :k] = cl.phases
        ph[i, k:] = cl.phases[-1]
        dur[i, :k] = cl.durations
        acc = 0.0
        for m in range(k):  # sequential sums, as the reference accumulates them
            acc = acc + float(cl.durations[m])
            starts[i, m + 1] = acc
        starts[i, k + 1:] = acc
        length[i] = k
        cyc[i] = cl.cyclic
        total[i] = acc
    return dict(phases=ph, durations=dur, starts=starts, length=length, cyclic=cyc, total=total,
                table=np.ascontiguousarray(COMBINE_TABLE, np.int8), width=width)


# --- state ---------------------------------------------------------------------------------

_SLOT_F = ("prio", "fi", "fo", "t0", "a0", "slope", "seg_u0", "seg_tau0", "seg_len", "prev_t",
           "prev_tau", "rem")
_FIELDS = ("status", "clip", "best", "qframe", "fails", "has_prev") + _SLOT_F + (
    "e", "present", "adv", "rel", "d", "v", "D", "voted", "clamped", "u", "fl", "nb")


class _S:
    """A bag of per-character arrays (leading axis: characters)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)

    def take(self, ix) -> "_S":
        return _S(**{k: self.__dict__[k][ix] for k in _FIELDS})

    def put(self, ix, sub: "_S") -> None:
        for k in _FIELDS:
            self.__dict__[k][ix] = sub.__dict__[k]


def _new_state(n, a, k, idle_step, min_step) -> _S:
    f = lambda *s: np.zeros(s, np.float64)  # noqa: E731
    b = lambda *s: np.zeros(s, np.bool_)  # noqa: E731
    st = _S(status=np.zeros((n, a), np.int8), clip=np.zeros((n, a), np.int32), best=b(n, a),
            qframe=np.zeros((n, a), np.int64), fails=np.zeros((n, a), np.int32), has_prev=b(n, a),
            **{name: f(n, a) for name in _SLOT_F},
            e=np.zeros((n, a, k), np.int32), present=b(n, a, k), adv=b(n, a, k), rel=b(n, a, k),
            d=f(n, 2, a), v=f(n, 2, a), D=np.full((n, 2), max(idle_step, min_step)),
            voted=b(n, 2), clamped=np.full((n, 2), idle_step < min_step), u=f(n),
            fl=np.zeros(n, np.int32), nb=np.zeros(n, np.int32))
    return st


class NumpyCrowd:
    """``N`` characters advanced by vectorized NumPy, one call per frame.

    Args:
      clips: the library's clips (a clip id indexes them).
      num_characters: ``N``.
      slots, window, idle_step, min_step, max_start_delay, tension: as ``cs.Crowd``.
    """

    def __init__(self, clips, num_characters: int, *, slots: int = 4, window: int = 5,
                 idle_step: float = 0.25, min_step: float = 0.02, max_start_delay: int | None = 16,
                 tension: float = 0.0):
        t = clip_tables(clips)
        self.ph, self.dur, self.starts = t["phases"], t["durations"], t["starts"]
        self.ncl, self.cyc, self.total, self.T = t["length"], t["cyclic"], t["total"], t["table"]
        self.width = t["width"]
        self.n, self.a, self.k = int(num_characters), int(slots), int(window) + 1
        self.idle_step, self.min_step = float(idle_step), float(min_step)
        self.msd = -1 if max_start_delay is None else int(max_start_delay)
        self.tension = float(tension)
        self.s = _new_state(self.n, self.a, self.k, self.idle_step, self.min_step)
        self.frame = 0

    def state_bytes(self) -> int:
        return sum(self.s.__dict__[k].nbytes for k in _FIELDS)

    # --- extended indexing ------------------------------------------------------------
    def _idx(self, c, e):
        n = self.ncl[c]
        return np.where(self.cyc[c], e % n, np.minimum(e, n - 1))

    def _phase(self, c, e):
        return self.ph[c, self._idx(c, e)]

    def _length(self, c, e):
        n = self.ncl[c]
        cy = self.cyc[c]
        d = self.dur[c, self._idx(c, e)]
        return np.where(cy | (e < n), d, 0.0)

    def _start(self, c, e):
        n = self.ncl[c]
        return self.starts[c, np.where(self.cyc[c], e % n, np.minimum(e, n))]

    def _offset(self, c, e, r):
        n = self.ncl[c]
        return np.where(self.cyc[c], (e + r) % n, np.minimum(e + r, n)).astype(np.int32)

    def _past_end(self, c, e):
        return ~self.cyc[c] & (e >= self.ncl[c])

    def _wrap(self, c, tau):
        tot = self.total[c]
        safe = np.where(tot > 0, tot, 1.0)
        r = np.mod(tau, safe)
        r = np.where(r >= safe, 0.0, r)
        return np.where(self.cyc[c], r, tau)

    def _fold(self, phases, mask):
        """Combination over the slot axis (axis 1) where ``mask``, in slot order."""
        out = np.zeros(phases.shape[:1] + phases.shape[2:], np.int8)
        for i in range(phases.shape[1]):
            out = self.T[out, np.where(mask[:, i], phases[:, i], DS)]
        return out

    # --- warp, activation, weights -----------------------------------------------------
    def _tau_local(self, s: _S, u):
        """Warped sequence time ``[M, A]`` of every slot at step-relative ``u [M]``."""
        t0, tau0 = s.seg_u0, s.seg_tau0
        t1 = s.D[:, 0:1]
        tau1 = tau0 + s.seg_len
        h = t1 - t0
        ok = h > 0.0
        hs = np.where(ok, h, 1.0)
        delta = (tau1 - tau0) / hs
        pt, ptau = t0 - s.prev_t, tau0 - s.prev_tau
        hp = s.has_prev & (s.prev_t > 0.0) & (t0 - pt > 0.0)
        dpt = np.where(hp, t0 - pt, 1.0)
        dm = (tau0 - ptau) / dpt
        m0 = (1.0 - self.tension) * (tau1 - ptau) / np.where(hp, t1 - pt, 1.0)
        m0 = np.where(hp, np.minimum(np.maximum(m0, 0.0), 3.0 * np.minimum(dm, delta)), delta)
        nt = t1 + s.D[:, 1:2]
        ntau = tau1 + s.d[:, 1]
        # a next step that plays nothing of the slot (a one-shot's end) is no neighbour
        hn = s.present[:, :, 1] & (s.d[:, 1] > 0.0) & (nt - t1 > 0.0)
        dnt = np.where(hn, nt - t1, 1.0)
        dp = (ntau - tau1) / dnt
        m1 = (1.0 - self.tension) * (ntau - tau0) / np.where(hn, nt - t0, 1.0)
        m1 = np.where(hn, np.minimum(np.maximum(m1, 0.0), 3.0 * np.minimum(dp, delta)), delta)
        x = np.minimum(np.maximum((u[:, None] - t0) / hs, 0.0), 1.0)
        x2 = x * x
        x3 = x2 * x
        y = ((2.0 * x3 - 3.0 * x2 + 1.0) * tau0 + (x3 - 2.0 * x2 + x) * h * m0
             + (-2.0 * x3 + 3.0 * x2) * tau1 + (x3 - x2) * h * m1)
        return np.where(ok, y, tau0)

    def _cap(self, s: _S):
        c = s.clip
        tau = self._tau_local(s, s.u)
        tot = self.total[c]
        fo = s.fo
        cap = np.where(fo == 0.0, (tau < tot).astype(np.float64),
                       np.minimum(np.maximum((tot - tau) / np.where(fo == 0.0, 1.0, fo), 0.0), 1.0))
        return np.where(self.cyc[c], 1.0, cap)

    def _act(self, s: _S, t, cap=None):
        ramp = np.where(s.slope == 0.0, np.minimum(np.maximum(s.a0, 0.0), 1.0),
                        np.minimum(np.maximum(s.a0 + s.slope * (t[:, None] - s.t0), 0.0), 1.0))
        cap = self._cap(s) if cap is None else cap
        on = (s.status == ACTIVE) | (s.status == STOPPING)
        return np.where(on, np.minimum(ramp, cap), 0.0)

    @staticmethod
    def _layered(prio, act, mask):
        """Layered blend weights ``[M, A]`` and the rest ``[M]``, level by level."""
        m, a = prio.shape
        w = np.zeros((m, a))
        rem = np.ones(m)
        done = ~mask
        for _ in range(a):
            if done.all():
                break
            top = np.max(np.where(done, -np.inf, prio), axis=1)
            level = ~done & (prio == top[:, None])
            s = np.zeros(m)
            for i in range(a):
                s = s + np.where(level[:, i], act[:, i], 0.0)
            pos = s > 0.0
            take = rem * np.minimum(1.0, s)
            w = np.where(level & pos[:, None], take[:, None] * act / np.where(pos, s, 1.0)[:, None], w)
            rem = np.where(pos, rem - take, rem)
            done = done | level
        return w, rem

    # --- rows -----------------------------------------------------------------------------
    def _row_phases(self, s: _S, r):
        return self._phase(s.clip, s.e[:, :, r])

    def _support(self, s: _S, r, exclude=None):
        mask = s.present[:, :, r] & ~s.rel[:, :, r]
        if exclude is not None:
            mask = mask & ~exclude
        return self._fold(self._row_phases(s, r), mask)

    @staticmethod
    def _remove(s: _S, m, i, rows):
        """Removes slot ``i [len(m)]`` of characters ``m`` from ``rows``."""
        for r in rows:
            s.present[m, i, r] = False
            s.e[m, i, r] = 0
            s.adv[m, i, r] = False
            s.rel[m, i, r] = False
            if r < 2:
                s.d[m, r, i] = 0.0
                s.v[m, r, i] = 0.0

    @staticmethod
    def _clear(s: _S, m, i):
        s.status[m, i] = FREE
        s.fails[m, i] = 0
        s.has_prev[m, i] = False
        for name in ("t0", "a0", "slope", "seg_u0", "seg_tau0", "seg_len", "prev_t", "prev_tau", "rem"):
            s.__dict__[name][m, i] = 0.0

    def _plan(self, s: _S, j, do):
        """Plans row ``j`` from row ``j - 1`` (rules 1–3) for the characters where ``do``."""
        mm, a = s.status.shape
        rows = np.arange(mm)
        prev = s.e[:, :, j - 1]
        part = s.present[:, :, j - 1] & (s.status != LEAVING)
        cand = self._offset(s.clip, prev, 1)
        pc = self._phase(s.clip, cand)
        pp = self._phase(s.clip, prev)
        rule1 = self._fold(pc, part) != ERR
        feet = part & ((pc == RS) | (pc == LS))
        top = np.argmax(np.where(feet, s.prio, -np.inf), axis=1)
        x = pc[rows, top]
        opp = np.where(x == RS, LS, RS).astype(np.int8)
        hold2 = part & (pc == opp[:, None])
        rule2 = ~rule1 & (self._fold(np.where(hold2, pp, pc), part) != ERR)
        rule3 = ~rule1 & ~rule2
        hold3 = np.zeros((mm, a), bool)
        rel3 = np.zeros((mm, a), bool)
        if rule3.any():
            order = np.argsort(np.where(part, -s.prio, np.inf), axis=1, kind="stable")
            run = np.zeros(mm, np.int8)
            for q in range(a):
                i = order[:, q]
                valid = part[rows, i] & rule3
                ra = self.T[run, pc[rows, i]]
                rh = self.T[run, pp[rows, i]]
                ok_a = ra != ERR
                ok_h = rh != ERR
                run = np.where(valid, np.where(ok_a, ra, np.where(ok_h, rh, run)), run).astype(np.int8)
                hold3[rows, i] |= valid & ~ok_a & ok_h
                rel3[rows, i] |= valid & ~ok_a & ~ok_h
        hold = np.where(rule2[:, None], hold2, hold3) & ~rule1[:, None]
        rel = rel3 & rule3[:, None]
        d = do[:, None]
        s.e[:, :, j] = np.where(d, np.where(part, np.where(hold, prev, cand), 0), s.e[:, :, j])
        s.present[:, :, j] = np.where(d, part, s.present[:, :, j])
        s.adv[:, :, j] = np.where(d, part & ~hold, s.adv[:, :, j])
        s.rel[:, :, j] = np.where(d, rel, s.rel[:, :, j])
        s.fl |= np.where(do & rel.any(1), RELEASED, 0).astype(np.int32)

    def _votes(self, s: _S, j, t, do=None):
        """Votes and duration of row ``j`` (where ``do``) from its shares."""
        c = s.clip
        mask = s.present[:, :, j] & (s.status != LEAVING) & ~self._past_end(c, s.e[:, :, j])
        cap = self._cap(s)
        act = np.where(s.status == ACTIVE, np.minimum(1.0, cap), self._act(s, t, cap))
        v, _ = self._layered(s.prio, np.where(mask, act, 0.0), mask)
        sv = np.zeros(len(t))
        num = np.zeros(len(t))
        for i in range(s.status.shape[1]):
            sv = sv + np.where(mask[:, i], v[:, i], 0.0)
            num = num + np.where(mask[:, i], v[:, i] * s.d[:, j, i], 0.0)
        voted = sv > 0.0
        dur = np.where(voted, num / np.where(voted, sv, 1.0), self.idle_step)
        clamped = dur < self.min_step
        dur = np.where(clamped, self.min_step, dur)
        do = np.ones(len(t), bool) if do is None else do
        s.v[:, j] = np.where(do[:, None], v, s.v[:, j])
        s.D[:, j] = np.where(do, dur, s.D[:, j])
        s.voted[:, j] = np.where(do, voted, s.voted[:, j])
        s.clamped[:, j] = np.where(do, clamped, s.clamped[:, j])
        s.fl |= np.where(do & clamped, CLAMPED, 0).astype(np.int32)

    def _freeze_row1(self, s: _S, t):
        pres = s.present[:, :, 1]
        m = np.where(s.adv[:, :, 1], self._length(s.clip, s.e[:, :, 1]), s.rem)
        count = np.ones(pres.shape)
        run = np.ones(pres.shape, bool)
        for r in range(2, self.k):
            run &= s.present[:, :, r] & ~s.adv[:, :, r]
            count += run
        d1 = np.where(pres, m / count, 0.0)
        s.d[:, 1] = d1
        s.rem = np.where(pres, m - d1, s.rem)
        self._votes(s, 1, t)

    # --- requests -------------------------------------------------------------------------
    def _join(self, s: _S, m, i, e0, f, t, boundary):
        c = s.clip[m, i]
        s.status[m, i] = ACTIVE
        s.t0[m, i] = t
        inst = s.fi[m, i] == 0.0
        s.a0[m, i] = np.where(inst, 1.0, 0.0)
        s.slope[m, i] = np.where(inst, 0.0, 1.0 / np.where(inst, 1.0, s.fi[m, i]))
        r = np.arange(self.k)
        s.e[m, i, :] = self._offset(c[:, None], e0[:, None], r[None, :])
        s.present[m, i, :] = True
        s.adv[m, i, :] = True
        s.rel[m, i, :] = False
        l0 = self._length(c, e0)
        s.seg_u0[m, i] = s.u[m]
        s.seg_tau0[m, i] = self._start(c, e0) + f * l0
        s.seg_len[m, i] = (1.0 - f) * l0
        s.has_prev[m, i] = False
        s.prev_t[m, i] = 0.0
        s.prev_tau[m, i] = 0.0
        s.d[m, 0, i] = l0
        s.v[m, 0, i] = 0.0
        if not boundary:
            s.d[m, 1, i] = self._length(c, self._offset(c, e0, 1))
            s.v[m, 1, i] = 0.0
            s.rem[m, i] = 0.0

    def _try(self, s: _S, i, go, f, t, boundary):
        """Tries slot ``i [M]``'s pending request where ``go [M]``; returns who joined."""
        mm = s.status.shape[0]
        if not go.any():
            return np.zeros(mm, bool)
        rows = np.arange(mm)
        sup = np.stack([self._support(s, r) for r in range(self.k)], 1)  # [M, K]
        c = s.clip[rows, i]
        ncl = self.ncl[c]
        best = s.best[rows, i]
        found = np.zeros(mm, bool)
        e0 = np.zeros(mm, np.int32)
        for cand in range(self.width):
            valid = go & ~found & ((cand == 0) | (best & (cand < ncl)))
            if not valid.any():
                break
            ok = valid.copy()
            for r in range(self.k):
                ok &= self.T[sup[:, r], self._phase(c, self._offset(c, cand, r))] != ERR
            e0 = np.where(ok, cand, e0)
            found |= ok
        jm = np.flatnonzero(found)
        if jm.size:
            self._join(s, jm, i[jm], e0[jm], f[jm], t[jm], boundary)
        fm = np.flatnonzero(go & ~found)
        if fm.size:
            fi = i[fm]
            s.fails[fm, fi] += 1
            if self.msd >= 0:
                drop = s.fails[fm, fi] > self.msd
                dm, di = fm[drop], fi[drop]
                self._clear(s, dm, di)
                s.fl[dm] |= DROPPED
        return found

    # --- the boundary ------------------------------------------------------------------------
    def _boundary(self, s: _S, tb, d_actual):
        """Every character of ``s`` ends its step after ``d_actual`` and enters the next at ``tb``."""
        mm, a = s.status.shape
        k = self.k
        rows = np.arange(mm)
        s.nb += 1
        was = s.present[:, :, 0].copy()
        ends = s.seg_tau0 + s.seg_len
        s.prev_t = np.where(was, d_actual[:, None] - s.seg_u0, s.prev_t)
        s.prev_tau = np.where(was, s.seg_len, s.prev_tau)
        # a. shift
        for name in ("e", "present", "adv", "rel"):
            x = s.__dict__[name]
            x[:, :, :-1] = x[:, :, 1:]
            x[:, :, -1] = 0
        s.d[:, 0] = s.d[:, 1]
        s.v[:, 0] = s.v[:, 1]
        s.d[:, 1] = 0.0
        s.v[:, 1] = 0.0
        s.D[:, 0] = s.D[:, 1]
        s.voted[:, 0] = s.voted[:, 1]
        s.clamped[:, 0] = s.clamped[:, 1]
        s.D[:, 1] = 0.0
        s.voted[:, 1] = False
        s.clamped[:, 1] = False
        s.u = np.zeros(mm)
        p0 = s.present[:, :, 0]
        knot = np.where(s.adv[:, :, 0], self._start(s.clip, s.e[:, :, 0]), self._wrap(s.clip, ends))
        s.seg_tau0 = np.where(p0, knot, s.seg_tau0)
        s.seg_u0 = np.where(p0, 0.0, s.seg_u0)
        s.seg_len = np.where(p0, s.d[:, 0], s.seg_len)
        s.has_prev = p0 & was
        # b. actions whose activation is 0 begin leaving
        cap = self._cap(s)
        val = np.where(s.status == ACTIVE, cap, self._act(s, tb, cap))
        newly = ((s.status == ACTIVE) | (s.status == STOPPING)) & (val <= 0.0)
        changed = newly.any(1)
        if newly.any():
            s.status[newly] = LEAVING
            for r in range(2, k):
                s.present[:, :, r] &= ~newly
                s.e[:, :, r] = np.where(newly, 0, s.e[:, :, r])
                s.adv[:, :, r] &= ~newly
                s.rel[:, :, r] &= ~newly
        # c. leave pass, slot order
        leaving = s.status == LEAVING
        if leaving.any():
            ex = np.zeros((mm, a), bool)
            for i in range(a):
                cand = leaving[:, i]
                if not cand.any():
                    continue
                ex[:, i] = cand
                ok = cand & (self._support(s, 0, ex) != ERR) & (self._support(s, 1, ex) != ERR)
                ex[:, i] = ok
                m = np.flatnonzero(ok)
                if m.size:
                    ii = np.full(m.size, i)
                    self._remove(s, m, ii, range(k))
                    self._clear(s, m, ii)
                    changed |= ok
        # d. re-plan after a change, then the new frontier
        if changed.any():
            for j in range(2, k - 1):
                self._plan(s, j, changed)
        self._plan(s, k - 1, np.ones(mm, bool))
        # e. pending starts, queue order (effect frame, then slot)
        pending = s.status == PENDING
        joined = np.zeros(mm, bool)
        idle_before = ~(s.present[:, :, 0] & (s.status != LEAVING)).any(1)
        if pending.any():
            key = np.where(pending, s.qframe * a + np.arange(a)[None, :], np.iinfo(np.int64).max)
            order = np.argsort(key, axis=1, kind="stable")
            zeros = np.zeros(mm)
            for q in range(a):
                i = order[:, q]
                go = s.status[rows, i] == PENDING
                joined |= self._try(s, i, go, zeros, tb, True)
        # f. freeze: re-freeze row 0 if someone joined at f = 0 and it had no vote, or every
        # action in it was leaving (the leavers' votes would squeeze the joiner into their pace)
        refreeze = joined & (~s.voted[:, 0] | idle_before)
        if refreeze.any():
            self._votes(s, 0, tb, refreeze)
        self._freeze_row1(s, tb)

    def _reset(self, s: _S, m):
        s.fl[m] |= RESET
        s.fl[m] |= np.where((s.status[m] == PENDING).any(1), DROPPED, 0).astype(np.int32)
        for i in range(self.a):
            ii = np.full(m.size, i)
            self._clear(s, m, ii)
            self._remove(s, m, ii, range(self.k))
        s.d[m] = 0.0
        s.v[m] = 0.0
        s.u[m] = 0.0
        s.D[m] = max(self.idle_step, self.min_step)
        s.clamped[m] = self.idle_step < self.min_step
        s.voted[m] = False

    # --- commands -----------------------------------------------------------------------
    def _commands(self, s: _S, ev: dict, local, tk):
        """Applies the events (``local``: each event's row in ``s``) at time ``tk``."""
        mm, a = s.status.shape
        kind, slot = ev["kind"], ev["slot"]
        r = local[kind == 0]
        if r.size:
            self._reset(s, np.unique(r))
        sel = kind == 1
        if sel.any():
            m, i = local[sel], slot[sel]
            st = s.status[m, i]
            canc = st == PENDING
            s.fl[m[canc]] |= DROPPED
            self._clear(s, m[canc], i[canc])
            act = self._act(s, np.full(mm, tk))[m, i]
            beg = st == ACTIVE
            mb, ib = m[beg], i[beg]
            sf = ev["stop_fade"][sel][beg]
            fo = np.where(sf >= 0.0, sf, s.fo[mb, ib])
            s.status[mb, ib] = STOPPING
            s.t0[mb, ib] = tk
            inst = fo == 0.0
            s.a0[mb, ib] = np.where(inst, 0.0, act[beg])
            s.slope[mb, ib] = np.where(inst, 0.0, -1.0 / np.where(inst, 1.0, fo))
            ign = ~canc & ~beg
            s.fl[m[ign]] |= STOP_IGNORED
        new = np.zeros((mm, a), bool)
        sel = kind == 2
        if sel.any():
            m, i = local[sel], slot[sel]
            busy = s.status[m, i] != FREE
            s.fl[m[busy]] |= DROPPED
            m, i = m[~busy], i[~busy]
            q = np.flatnonzero(sel)[~busy]
            self._clear(s, m, i)
            s.status[m, i] = PENDING
            s.clip[m, i] = ev["clip"][q]
            s.prio[m, i] = ev["prio"][q]
            s.fi[m, i] = ev["fade_in"][q]
            s.fo[m, i] = ev["fade_out"][q]
            s.best[m, i] = ev["best"][q]
            s.qframe[m, i] = self.frame
            new[m, i] = True
        has_new = new.any(1)
        if not has_new.any():
            return
        idle = ~(s.present[:, :, 0] & (s.status != LEAVING)).any(1)
        cut = has_new & idle & (s.u > 0.0)
        if cut.any():
            s.fl[cut] |= CUT
            m = np.flatnonzero(cut)
            sub = s.take(m)
            self._boundary(sub, np.full(m.size, tk), sub.u.copy())
            s.put(m, sub)
        at_start = has_new & idle & ~cut
        busy = has_new & ~idle
        f = np.where(at_start, 0.0, np.minimum(np.maximum(s.u / s.D[:, 0], 0.0), 1.0))
        tt = np.full(mm, tk)
        joined = np.zeros(mm, bool)
        for i in range(a):
            go = new[:, i] & (at_start | (busy & self.cyc[s.clip[:, i]]))
            joined |= self._try(s, np.full(mm, i), go, f, tt, False)
        refreeze = joined & (at_start | (busy & (s.u == 0.0) & ~s.voted[:, 0]))
        if refreeze.any():
            self._votes(s, 0, tt, refreeze)
            self._votes(s, 1, tt, refreeze)

    # --- the frame ---------------------------------------------------------------------------
    def step(self, events: dict, tk: float, dt: float, rate) -> dict:
        """One frame at real time ``tk`` (events sorted by char, kind, slot); outputs at its end."""
        s = self.s
        if events["char"].size:
            chars, local = np.unique(events["char"], return_inverse=True)
            sub = s.take(chars)
            self._commands(sub, events, local, float(tk))
            s.put(chars, sub)
        rest = rate * dt
        cross = ~((s.D[:, 0] - s.u) > rest + BOUNDARY_EPS)
        s.u = np.where(cross, s.u, s.u + rest)
        ix = np.flatnonzero(cross)
        if ix.size:
            sub = s.take(ix)
            self._advance(sub, rest[ix], rate[ix], float(tk))
            s.put(ix, sub)
        out = self._evaluate(s, float(tk + dt))
        s.fl[:] = 0
        s.nb[:] = 0
        self.frame += 1
        return out

    def _advance(self, s: _S, rest, rate, tk):
        """Characters that cross at least one boundary this frame (all of ``s``)."""
        t = np.full(len(rest), tk)
        count = 0
        active = np.arange(len(rest))
        while active.size:
            sub = s.take(active) if active.size != len(rest) else s
            need = sub.D[:, 0] - sub.u
            stop = need > rest[active] + BOUNDARY_EPS
            if count == MAX_BOUNDARIES:  # a 9th boundary would be needed: carry the time
                sub.fl |= np.where(stop, 0, OVERFLOW).astype(np.int32)
                stop[:] = True
            sub.u = np.where(stop, sub.u + rest[active], sub.u)
            go = ~stop
            if go.any():
                g = np.flatnonzero(go)
                b = sub.take(g)
                ga = active[g]
                h = np.minimum(np.maximum(need[g], 0.0), rest[ga])
                carry = np.maximum(b.u - b.D[:, 0], 0.0)
                t[ga] = t[ga] + h / rate[ga]
                rest[ga] = np.maximum(rest[ga] - h, 0.0)
                self._boundary(b, t[ga], b.D[:, 0].copy())
                b.u = carry
                sub.put(g, b)
            if sub is not s:
                s.put(active, sub)
            active = active[go]
            count += 1

    def _evaluate(self, s: _S, te) -> dict:
        n = s.u.shape[0]
        c = s.clip
        joined = (s.status == ACTIVE) | (s.status == STOPPING) | (s.status == LEAVING)
        tau_l = self._tau_local(s, s.u)
        act = self._act(s, np.full(n, te))
        w, neutral = self._layered(s.prio, act, joined)
        p0 = s.present[:, :, 0]
        flags = s.fl.copy()
        flags |= np.where((p0 & s.rel[:, :, 0]).any(1), RELEASED, 0).astype(np.int32)
        flags |= np.where(s.clamped[:, 0], CLAMPED, 0).astype(np.int32)
        flags |= np.where((s.status == PENDING).any(1), PENDING_FLAG, 0).astype(np.int32)
        return dict(clip=np.where(joined, c, -1), tau=np.where(joined, self._wrap(c, tau_l), 0.0),
                    act=act, weight=w, phase=np.where(p0, self._phase(c, s.e[:, :, 0]), DS).astype(np.int8),
                    elem=np.where(p0, s.e[:, :, 0], -1), neutral=neutral, support=self._support(s, 0),
                    flags=flags, boundaries=s.nb.copy())
