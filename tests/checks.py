"""Invariant checks on a synchronized Timeline (SPEC §4–§6), shared by several tests."""

import numpy as np

import crowdsync as cs
from crowdsync import Phase

ERR = int(Phase.ERR)
T = cs.COMBINE_TABLE


def fold(phases):
    out = 0
    for p in phases:
        out = T[out, p]
    return int(out)


def clip_phase(clip, e):
    p, _, _ = clip.element(np.asarray(e))
    return int(p)


def check_timeline(lib, tl, schedule, *, idle_step=0.25, min_step=0.02, tol=2e-4):
    clips = lib.clips
    # Which priority each slot's action had: from the schedule, by the join order.
    prio_at = _slot_priorities(tl, schedule)
    S, A = tl.step_clip.shape
    # 1. No step and no frame combines to ERR.
    assert (tl.step_support != ERR).all(), "a step combined to ERR"
    assert (tl.support != ERR).all(), "a frame combined to ERR"
    for s in range(S):
        ph = [int(tl.step_phase[s, i]) for i in range(A)
              if tl.step_clip[s, i] >= 0 and not tl.step_released[s, i]]
        assert fold(ph) == int(tl.step_support[s])
    for s in range(1, S):
        for i in range(A):
            if tl.step_clip[s, i] < 0 or tl.step_fresh[s, i]:
                continue
            # 2. Element indices move by 0 or 1.
            d = tl.step_element[s, i] - tl.step_element[s - 1, i]
            assert d in (0, 1), (s, i, d)
            # 4. Every advance starts exactly at the element's start.
            if tl.step_adv[s, i]:
                c = clips[tl.step_clip[s, i]]
                want = c.tau0 + float(c.element_start(tl.step_element[s, i]))
                got = tl.step_knot[s, i]
                if c.cyclic:
                    diff = (got - want + c.total / 2) % c.total - c.total / 2
                else:
                    diff = got - want
                assert abs(diff) < tol, (s, i, got, want)
    # 3. Holds only when advancing all planned slots gives ERR; rule 2 exactly when it
    # suffices. The engine records the planning snapshot: a slot planned into a step may
    # have left it since (its candidate is still there), and a new action may have joined
    # that slot after the step was planned. Rows 0 and 1 are never re-planned, so an
    # action that joined during step s - 1 or s took no part in planning step s.
    for s in range(1, S):
        planned = [i for i in range(A) if tl.step_planned[s, i]]
        rule = int(tl.step_rule[s])
        here = {i for i in planned if tl.step_clip[s, i] >= 0
                and not tl.step_fresh[s, i] and not tl.step_fresh[s - 1, i]}
        held = {i for i in here if tl.step_held[s, i]}
        released = {i for i in here if tl.step_released[s, i]}
        if not planned:
            assert not held
            continue
        cand = {i: int(tl.step_candidate[s, i]) for i in planned}
        all_adv = fold([cand[i] for i in planned])
        # the candidates are the elements after step s - 1's (where still visible)
        for i in here:
            if tl.step_clip[s - 1, i] >= 0:
                c = clips[tl.step_clip[s, i]]
                assert cand[i] == clip_phase(c, tl.step_element[s - 1, i] + 1), (s, i)
        if rule == 1:
            assert all_adv != ERR and not held and not released, f"step {s}: rule 1 with holds"
            continue
        assert all_adv == ERR, f"step {s}: rule {rule} although advancing all is compatible"
        foot = [i for i in planned if cand[i] in (Phase.RS, Phase.LS)]
        if all(i in here for i in planned):
            best = max(foot, key=lambda i: (tl.step_priority[s, i], -i))
            x = cand[best]
            opp = Phase.LS if x == Phase.RS else Phase.RS
            r2 = {i for i in planned if cand[i] == opp}
            ph2 = [int(tl.step_phase[s, i]) if i in r2 else cand[i] for i in planned]
            if rule == 2:
                assert x == tl.step_constraint[s] and held == r2 and not released, (s, held, r2)
                assert fold(ph2) != ERR
            else:
                assert fold(ph2) == ERR, f"step {s}: rule 3 although rule 2 sufficed"
    # 6. Blend weights and the neutral sum to 1.
    np.testing.assert_allclose(tl.weight.sum(1) + tl.neutral, 1.0, atol=1e-5)
    # 7. Step durations are the vote-weighted mean of the shares.
    for s in range(S):
        if tl.step_cut[s] or tl.step_reset[s] or not tl.step_finished[s]:
            continue
        v, d = tl.step_vote[s], tl.step_share[s]
        want = (v * d).sum() / v.sum() if v.sum() > 0 else idle_step
        if tl.step_clamped[s]:
            assert want < min_step + 1e-6 and abs(tl.step_duration[s] - min_step) < 1e-6
        else:
            assert abs(tl.step_duration[s] - want) < 1e-4 * max(1.0, want), (s, tl.step_duration[s], want)
    # 8. Warped motion time never runs backwards while an action plays.
    for i in range(A):
        t = tl.motion_time[:, i]
        c = tl.clip[:, i]
        for f in range(1, len(t)):
            if c[f] >= 0 and c[f] == c[f - 1] and tl.activation[f - 1, i] > 0:
                clip = clips[c[f]]
                d = t[f] - t[f - 1]
                if clip.cyclic:  # a small step backwards shows up just below a full cycle
                    d = d % clip.total
                    assert not (clip.total - 1e-3 < d < clip.total - 1e-4), (f, i, d)
                else:
                    assert d > -1e-4, (f, i, d)


def _slot_priorities(tl, schedule):
    """priority(step, slot) of the action shown there, from the joined commands."""
    joins = []
    for r in tl.commands:
        if isinstance(r.command, cs.Start) and r.join_time is not None:
            joins.append((r.join_time, r.command.slot, r.command.priority))
    joins.sort()

    def prio(s, i):
        t = tl.step_start[s] + 1e-9 + (tl.step_join_offset[s, i] if tl.step_fresh[s, i] else 0.0)
        p = 0.0
        for jt, slot, pr in joins:
            if slot == i and jt <= t + 1e-6:
                p = pr
        return p

    return prio
