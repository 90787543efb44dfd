"""A living population: agents enter and leave a crowd of fixed capacity.

The live agents' frames are those of a crowd that never had the dead ones (each agent in
its own column, reset when it enters); dead columns stay cleared and report nothing;
population changes compile nothing; bad agent ids and masks are refused by name.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest
from compiles import no_compiles
from hypothesis import given
from hypothesis import strategies as st
from test_crowd import BOOL_FIELDS, FLOAT_FIELDS, FPS, INT_FIELDS, LIB, random_schedule, schedule_arrays

import crowdsync as cs

# Every test here runs on both crowd engines (the XLA engine and the compiled CPU frame).
pytestmark = pytest.mark.usefixtures("both_backends")

CAP = 24
FRAMES = 150
FIELDS = INT_FIELDS + BOOL_FIELDS + FLOAT_FIELDS


def lives(rng, cap=CAP, frames=FRAMES, p=0.012):
    """Random spawns and despawns: ``[(column, first frame, end frame)]`` (columns recycled)."""
    alive = rng.random(cap) < 0.5
    begin = np.where(alive, 0, -1)
    out = []
    for k in range(1, frames):
        flip = rng.random(cap) < p
        for c in np.flatnonzero(flip):
            if alive[c]:
                out.append((int(c), int(begin[c]), k))
                alive[c] = False
            else:
                alive[c], begin[c] = True, k
    out += [(int(c), int(begin[c]), frames) for c in np.flatnonzero(alive)]
    return out


def column_frames(crowd, state, arr, frames, spawn, despawn, use_methods=False):
    out = {f: [] for f in FIELDS}
    states = []
    for k in range(frames):
        cmds = crowd.commands(**{a: v[k] for a, v in arr.items()},
                              spawn=None if use_methods else spawn[k],
                              despawn=None if use_methods else despawn[k])
        if use_methods:
            state = crowd.despawn(state, despawn[k])
            state = crowd.spawn(state, spawn[k])
        state, fr = crowd.step(state, cmds, 1 / FPS)
        for f in FIELDS:
            out[f].append(np.asarray(getattr(fr, f)))
        states.append(jax.tree_util.tree_map(np.asarray, state))
    return {f: np.stack(v) for f, v in out.items()}, states


@pytest.fixture(scope="module")
def crowds():
    # Small chunks and buffers: several chunks and busy rounds per frame.
    return cs.Crowd(LIB, CAP, buffer=4, chunk=4), cs.Crowd(LIB, 48, buffer=8, chunk=4)


@pytest.mark.parametrize("seed,use_methods", [(0, False), (1, True), (2, False)])
def test_live_agents_match_a_crowd_without_the_dead(crowds, seed, use_methods):
    big, ref_crowd = crowds
    rng = np.random.default_rng(seed)
    life = lives(rng)
    assert len(life) <= ref_crowd.num_characters and len(life) > CAP
    alive0 = np.zeros(CAP, bool)
    spawn = np.zeros((FRAMES, CAP), bool)
    despawn = np.zeros((FRAMES, CAP), bool)
    # Column commands: every column, dead or not, gets random traffic (ignored while dead).
    col = schedule_arrays([random_schedule(rng, FRAMES / FPS, n_commands=16) for _ in range(CAP)], FRAMES)
    ref = {a: np.zeros((FRAMES, ref_crowd.num_characters) + v.shape[2:], v.dtype) for a, v in col.items()}
    ref["stop_fade"][:] = np.nan
    owner = np.full((FRAMES, CAP), -1)
    for j, (c, k0, k1) in enumerate(life):
        owner[k0:k1, c] = j
        if k0 == 0:
            alive0[c] = True
        else:
            spawn[k0, c] = True
        if k1 < FRAMES:
            despawn[k1, c] = True
        for a in ref:
            ref[a][k0:k1, j] = col[a][k0:k1, c]
        ref["reset"][k0, j] = k0 > 0
    got, states = column_frames(big, big.init(alive=alive0), col, FRAMES, spawn, despawn, use_methods)
    want, _ = column_frames(ref_crowd, ref_crowd.init(), ref, FRAMES, np.zeros((FRAMES, 48), bool),
                            np.zeros((FRAMES, 48), bool))
    fresh = jax.tree_util.tree_map(np.asarray, big.init(alive=False))
    assert (got["boundaries"] > 0).any() and (got["clip"] >= 0).any()
    for k in range(FRAMES):
        live = owner[k] >= 0
        np.testing.assert_array_equal(states[k].alive, live, err_msg=f"frame {k}: alive")
        for f in FIELDS:
            a, b = got[f][k][live], want[f][k][owner[k][live]]
            if f in FLOAT_FIELDS:
                np.testing.assert_allclose(a, b, atol=1e-6, rtol=0, err_msg=f"frame {k}: {f}")
            else:
                np.testing.assert_array_equal(a, b, err_msg=f"frame {k}: {f}")
            # (the frame a despawn takes effect reports the starts it dropped)
            dead = got[f][k][~live & ~(despawn[k] & (f == "dropped") & (not use_methods))]
            np.testing.assert_array_equal(dead, np.full_like(dead, -1 if f == "clip" else 0),
                                          err_msg=f"frame {k}: a dead column's {f}")
        if not use_methods:
            gone = despawn[k]
            was_pending = states[k - 1].status[gone] == int(cs.SlotStatus.PENDING) if k else False
            np.testing.assert_array_equal(got["dropped"][k][gone], was_pending, err_msg=f"frame {k}")
        # A dead column's state is the cleared (idle) one and never changes.
        for name, leaf in dataclasses.asdict(states[k]).items():
            if leaf is not None and name != "alive":
                np.testing.assert_array_equal(leaf[~live], np.asarray(getattr(fresh, name))[~live],
                                              err_msg=f"frame {k}: state.{name} of a dead column")


def test_despawn_drops_pending_starts_and_clears(crowds):
    crowd = crowds[0]
    state = crowd.init()
    start = np.zeros((CAP, 4), bool)
    start[3, 0] = True
    state, _ = crowd.step(state, crowd.commands(start=start, clip="walk"), 1 / FPS)
    for _ in range(20):
        state, fr = crowd.step(state, None, 1 / FPS)
    start = np.zeros((CAP, 4), bool)
    start[3, 1] = True
    state, fr = crowd.step(state, crowd.commands(start=start, clip="jump"), 1 / FPS)
    assert int(np.asarray(fr.status)[3, 1]) == int(cs.SlotStatus.PENDING)  # waits for a boundary
    state, fr = crowd.step(state, crowd.commands(despawn=[3]), 1 / FPS)
    assert bool(np.asarray(fr.dropped)[3, 1]) and not np.asarray(fr.dropped)[3, 0]
    assert (np.asarray(fr.clip)[3] == -1).all() and float(np.asarray(fr.neutral)[3]) == 0.0
    assert not crowd.alive(state)[3] and crowd.alive(state).sum() == CAP - 1
    assert (np.asarray(state.status)[3] == 0).all() and float(np.asarray(state.u)[3]) == 0.0
    # Spawned again: a fresh agent (the neutral plays from time 0), commands obeyed.
    state, fr = crowd.step(state, crowd.commands(spawn=3), 1 / FPS)
    assert crowd.alive(state)[3] and float(np.asarray(fr.neutral)[3]) == 1.0
    assert float(np.asarray(state.u)[3]) > 0.0


def test_population_changes_compile_nothing(crowds):
    crowd = crowds[0]
    rng = np.random.default_rng(5)
    state = crowd.init(alive=rng.random(CAP) < 0.3)
    start = np.zeros((CAP, 4), bool)
    start[:, 0] = True
    state, _ = crowd.step(state, crowd.commands(start=start, clip="walk"), 1 / FPS)
    state = crowd.spawn(crowd.despawn(state, [0]), [0])
    for _ in range(3):
        state, _ = crowd.step(state, crowd.commands(spawn=[1], despawn=[2]), 1 / FPS)
    with no_compiles():
        for k in range(12):
            mask = rng.random(CAP) < k / 12
            state, fr = crowd.step(state, crowd.commands(spawn=mask & ~crowd.alive(state),
                                                         despawn=~mask & crowd.alive(state)), 1 / FPS)
            state = crowd.despawn(state, rng.integers(0, CAP, 3))
            state = crowd.spawn(state, np.flatnonzero(rng.random(CAP) < 0.2))
        state, fr = crowd.step(state, None, 1 / FPS)
        jax.block_until_ready(fr)


@pytest.mark.parametrize("kw,err,match", [
    (dict(spawn=[CAP]), ValueError, r"spawn\[0\]: agent id 24 is out of range \[0, 24\)"),
    (dict(despawn=[3, -1]), ValueError, r"despawn\[1\]: agent id -1 is out of range"),
    (dict(spawn=np.zeros(5, bool)), ValueError, r"spawn: a mask of shape \(5,\) must be \(24,\)"),
    (dict(spawn=[1.5]), TypeError, r"spawn: expected agent ids \(integers\) or a bool\[24\] mask, got dtype float64"),
    (dict(despawn=np.zeros((2, 2), int)), ValueError, r"despawn: agent ids of shape \(2, 2\) must be a scalar or 1-D"),
    (dict(spawn=[4], despawn=[4]), ValueError, r"despawn\[4\]: agent 4 is also spawned"),
])
def test_bad_population_commands_name_the_field(crowds, kw, err, match):
    with pytest.raises(err, match=match):
        crowds[0].commands(**kw)


def test_bad_spawn_and_init_name_the_field(crowds):
    crowd = crowds[0]
    with pytest.raises(ValueError, match=r"agents\[0\]: agent id 99 is out of range"):
        crowd.spawn(crowd.init(), 99)
    with pytest.raises(TypeError, match=r"agents: expected agent ids .* got dtype <U1"):
        crowd.despawn(crowd.init(), "a")
    with pytest.raises(ValueError, match=r"alive: a mask of shape \(3,\)"):
        crowd.init(alive=np.ones(3, bool))
    with pytest.raises(TypeError, match=r"chunk: expected an integer, got 2.0"):
        cs.Crowd(LIB, 4, chunk=2.0)


@given(ids=st.lists(st.integers(-3, CAP + 3), max_size=6))
def test_agent_ids_and_masks_agree(ids):
    from crowdsync._engine.population import agent_mask

    a = np.asarray(ids, np.int64)
    if ((a < 0) | (a >= CAP)).any():
        with pytest.raises(ValueError, match="out of range"):
            agent_mask("spawn", a, CAP)
        return
    m = agent_mask("spawn", a, CAP)
    assert set(np.flatnonzero(m)) == set(ids)
    np.testing.assert_array_equal(agent_mask("spawn", m, CAP), m)


def test_controller_spawns_and_despawns_with_the_crowd(crowds):
    n = CAP
    ctl = cs.LocomotionController(LIB, n, alive=[0, 1, 2])
    crowd = crowds[0]
    state = crowd.init(alive=ctl.alive)
    pos = np.full((n, 2), np.nan)
    fr = None
    for k in range(60):
        pos[:3] = np.array([[0.0, 1.4 * k / 30]] * 3)      # walking along +z
        spawn = [3] if k == 20 else None
        despawn = [1] if k == 40 else None
        if k >= 20:
            pos[3] = (2.0, 1.0 * (k - 20) / 30)
        if k >= 40:
            pos[1] = np.nan
        cmds, rate = ctl.update(positions=pos, dt=1 / 30, frame=fr, spawn=spawn, despawn=despawn)
        if k == 20:
            assert np.asarray(cmds.spawn)[3] and ctl.alive[3] and not np.asarray(cmds.start)[3].any()
        if k == 40:
            assert np.asarray(cmds.despawn)[1] and not ctl.alive[1]
        assert not np.asarray(cmds.start)[~ctl.alive].any() and (rate[~ctl.alive] == 1).all()
        state, fr = crowd.step(state, cmds, 1 / 30, rate)
    np.testing.assert_array_equal(crowd.alive(state), ctl.alive)
    clip = np.asarray(fr.clip)
    assert (clip[[0, 2, 3]] >= 0).any(axis=1).all()          # the live ones walk
    assert (clip[[1, 4, 5]] == -1).all()                      # the dead play nothing
    with pytest.raises(ValueError, match=r"spawn\[0\]: agent id 24 is out of range"):
        ctl.update(positions=pos, dt=1 / 30, spawn=[24])
