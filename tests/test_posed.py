"""``crowdsync.pose.PosedCrowd``: the crowd step, the pose stage and the support constraints in one jitted call.

Its frame is the three calls' (``Crowd.step``, ``pose_frame``, ``apply_support_constraints``
on the frame's support) traced into one program. On the compiled CPU stages it runs the
crowd's custom call, then the pose and the constraints in one (``cs_posed``, the same
per-character code block by block), so the two runs are held to the same bits, frame after
frame with each side's state carried (``tests/mutants.py`` has one-line bugs of
``cs_posed`` that these tests kill); on the JAX stages (``backend="xla"``) XLA
may fuse the one program differently from the three, so the poses are held to the pose
kernel's float32 tolerance (``tests/test_pose_kernel.py``) and the constrained positions
to the constraint kernel's multi-frame one (``tests/test_constraints_kernel.py``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import crowdsync as cs
from crowdsync._engine import fast as F

DT = 1 / 60
N, A, FRAMES = 150, 3, 40  # N: three of cs_posed's blocks of 64 characters (the last one short)


def traffic(lib, crowd, frames, seed=0):
    """A command batch per frame (None where nothing happens): random starts and stops."""
    rng = np.random.default_rng(seed)
    out = []
    for f in range(frames):
        start = rng.random((N, A)) < (0.3 if f == 0 else 0.04)
        stop = ~start & (rng.random((N, A)) < 0.02)
        clip = rng.integers(0, len(lib), (N, A))
        out.append(crowd.commands(start=start, clip=clip, priority=rng.integers(0, 3, (N, A)).astype(float),
                                  fade_in=0.2, fade_out=0.2, stop=stop) if start.any() or stop.any() else None)
    return out


def three_calls(crowd, rig, legs, cmds, backend, scale=None, contacts="none"):
    """The reference: the three calls a frame, each side's state carried."""
    state, pst, cst = crowd.init(), cs.pose.init_pose_state(A, N), None
    sc = rig.leg_length if scale is None else scale
    out = []
    for c in cmds:
        state, fr = crowd.step(state, c, dt=DT)
        pst, pose = cs.pose.pose_frame(rig, pst, fr, DT, scale=scale, backend=backend)
        if cst is None:
            cst = cs.pose.init_constraints(pose.positions, legs)
        cst, pos, rep = cs.pose.apply_support_constraints(cst, pose.positions, fr.support, legs, dt=DT, scale=sc,
                                                          backend=backend, contacts=contacts)
        out.append((fr, pose, pos, rep, cst))
    return out


def fused(posed, cmds):
    state = posed.init()
    out = []
    for c in cmds:
        state, o = posed.step(state, c, dt=DT)
        out.append((o.frame, o.pose, o.positions, o.report, state.constraints))
    return out


@pytest.fixture(scope="module")
def crowd(lib):
    return cs.Crowd(lib, N, slots=A)


@pytest.fixture(scope="module")
def legs(rig):
    return cs.pose.make_leg_joints(rig.feet, rig.parents, rig.root)


def _leaves(x):
    return [np.asarray(v) for v in jax.tree_util.tree_leaves(x)]


@pytest.mark.parametrize("scale", [None, "per character"])
def test_the_fused_frame_is_the_three_calls_on_the_compiled_stages(lib, rig, legs, crowd, scale):
    if not F.available():
        pytest.skip(f"the compiled CPU path is not available: {F.reason()}")
    sc = None if scale is None else np.linspace(0.8, 1.1, N).astype(np.float32)
    cmds = traffic(lib, crowd, FRAMES)
    want = three_calls(crowd, rig, legs, cmds, "auto", sc)
    got = fused(cs.pose.PosedCrowd(crowd, rig, legs=legs, scale=sc, backend="cpu"), cmds)
    assert len(got) == len(want) == FRAMES
    moving = 0
    for f, (g, w) in enumerate(zip(got, want)):
        for i, (a, b) in enumerate(zip(_leaves(g), _leaves(w))):
            assert a.shape == b.shape and a.dtype == b.dtype, (f, i)
            np.testing.assert_array_equal(a, b, err_msg=f"frame {f}, leaf {i}")
        moving += int(np.any(np.asarray(g[1].positions) != np.asarray(got[0][1].positions)))
    assert moving > FRAMES // 2  # the crowd moves: the frames differ
    assert np.asarray(got[-1][3].planted).any()  # and feet get planted


def test_contacts_take_the_two_compiled_calls_and_give_the_three_calls_results(lib, rig, legs, crowd):
    """``contacts="union"``: the support is chosen in JAX from the pose, between the two
    compiled calls (not the one ``cs_posed`` call), still the three calls' bits."""
    if not F.available():
        pytest.skip(f"the compiled CPU path is not available: {F.reason()}")
    cmds = traffic(lib, crowd, 16, seed=2)
    want = three_calls(crowd, rig, legs, cmds, "auto", contacts="union")
    got = fused(cs.pose.PosedCrowd(crowd, rig, legs=legs, contacts="union"), cmds)
    for f, (g, w) in enumerate(zip(got, want)):
        for i, (a, b) in enumerate(zip(_leaves(g), _leaves(w))):
            np.testing.assert_array_equal(a, b, err_msg=f"frame {f}, leaf {i}")


def test_the_fused_frame_is_the_three_calls_on_the_jax_stages(lib, rig, legs, crowd):
    cmds = traffic(lib, crowd, 12, seed=1)
    want = three_calls(crowd, rig, legs, cmds, "xla")
    got = fused(cs.pose.PosedCrowd(crowd, rig, legs=legs, backend="xla"), cmds)
    for f, (g, w) in enumerate(zip(got, want)):
        for a, b in zip(_leaves(g[0]), _leaves(w[0])):  # the crowd frame: the same compiled step
            np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(np.asarray(g[1].positions), np.asarray(w[1].positions), atol=1e-4, rtol=0,
                                   err_msg=f"frame {f}: pose")
        np.testing.assert_allclose(np.asarray(g[2]), np.asarray(w[2]), atol=2e-4, rtol=0,
                                   err_msg=f"frame {f}: constrained positions")
        np.testing.assert_array_equal(np.asarray(g[3].planted), np.asarray(w[3].planted))


def test_the_first_frame_starts_the_constraints_from_its_pose(lib, rig, legs, crowd):
    posed = cs.pose.PosedCrowd(crowd, rig)
    state = posed.init()
    assert state.constraints is None
    state, out = posed.step(state, None, dt=DT)
    fresh = cs.pose.init_constraints(out.pose.positions, legs)
    cst, pos, _ = cs.pose.apply_support_constraints(fresh, out.pose.positions, out.frame.support, legs, dt=DT,
                                                    scale=rig.leg_length)
    for a, b in zip(_leaves(state.constraints), _leaves(cst)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.asarray(out.positions), np.asarray(pos))
    assert out.positions.shape == (N, rig.num_joints, 3)


def test_the_crowd_state_is_donated_and_a_second_frame_compiles_nothing(lib, rig, crowd):
    posed = cs.pose.PosedCrowd(crowd, rig)
    state = posed.init()
    state, _ = posed.step(state, None, dt=DT)
    state, _ = posed.step(state, None, dt=DT)
    from crowdsync.pose import _posed
    before = _posed._posed_step._cache_size()
    old = state.crowd
    state, out = posed.step(state, None, dt=DT, rate=np.full(N, 1.5))
    assert _posed._posed_step._cache_size() == before
    assert old.ints.is_deleted()
    assert np.asarray(out.frame.rate) == pytest.approx(1.5)


def test_errors_name_the_field_and_the_value(lib, rig, crowd):
    P = cs.pose.PosedCrowd
    with pytest.raises(TypeError, match="crowd: expected a crowdsync.Crowd, got int"):
        P(3, rig)
    with pytest.raises(TypeError, match="rig: expected a RigLibrary"):
        P(crowd, lib)
    with pytest.raises(TypeError, match="legs: expected a LegJoints"):
        P(crowd, rig, legs=(1, 2))
    with pytest.raises(ValueError, match=r"scale: shape \(3,\) must be \(\) or \(150,\)"):
        P(crowd, rig, scale=np.ones(3))
    with pytest.raises(ValueError, match="scale: leg lengths must be finite and > 0, got -1.0"):
        P(crowd, rig, scale=-1.0)
    with pytest.raises(ValueError, match="refine: expected an integer >= 0, got -1"):
        P(crowd, rig, refine=-1)
    with pytest.raises(ValueError, match="contacts: expected one of"):
        P(crowd, rig, contacts="always")
    with pytest.raises(TypeError, match="params: expected a ConstraintParams, got dict"):
        P(crowd, rig, params={})
    with pytest.raises(ValueError, match="backend: 'gpu' is not one of"):
        P(crowd, rig, backend="gpu")
    posed = P(crowd, rig)
    with pytest.raises(TypeError, match="state: expected a PosedState"):
        posed.step(crowd.init())
    with pytest.raises(ValueError, match=r"state.pose.clip: expected shape \(150, 3\)"):
        posed.step(cs.pose.PosedState(crowd.init(), cs.pose.init_pose_state(A + 1, N), None))
    with pytest.raises(ValueError, match="dt"):
        posed.step(posed.init(), None, dt=-1.0)
    other = cs.Crowd(lib, N + 1, slots=A)
    with pytest.raises(ValueError, match="state"):
        posed.step(cs.pose.PosedState(other.init(), cs.pose.init_pose_state(A, N), None))
