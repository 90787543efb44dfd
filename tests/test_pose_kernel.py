"""The compiled CPU pose stage (``crowdsync/_engine/fast/pose.cc``) against the JAX stages.

Both run ``_pose_crowd`` on the same inputs: the JAX stages (``compiled=False``, the
reference) and the one custom call (``compiled=True``). They are not bit-identical: XLA:CPU
fuses some products into FMAs and has its own sin / cos, the C++ has neither, and it leaves
samples of weight 0 out of the blend's sums. So every output field is held to a tolerance of
float32 rounding at its magnitude: integers and booleans exact; rotations (unit quaternions)
and orientation matrices to 2e-6; positions (metres, a few metres from the origin, through up
to 8 joints of FK) and root places to 2e-5; headings to 2e-6 rad (compared modulo 2π). A
one-line slip in the kernel (a sign, an index, a clamp) moves some field by far more.
"""

from __future__ import annotations

import dataclasses
import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import crowdsync as cs
from crowdsync._engine import fast as F
from crowdsync.pose import _rigpose as RP

N = 8          # characters in the random and edge-case frames (one shape: one compile per case)
DT = 1.0 / 60.0
TOL = dict(positions=2e-5, rotations=2e-6, orientations=2e-6, root_xz=2e-5, heading=2e-6)


@pytest.fixture(scope="module", autouse=True)
def _compiled_stage():
    """Skips where the compiled CPU path is not available; fails under CROWDSYNC_REQUIRE_FAST=1."""
    if not F.available():
        pytest.skip(f"the compiled CPU pose stage is not available: {F.reason()}")


def _angle(a, b):
    """|a - b| for headings in [-π, π), which the two may round to opposite ends of (a wrap)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert np.all((a >= -np.pi - 1e-6) & (a <= np.pi + 1e-6)), "a heading outside [-π, π)"
    d = np.abs(a - b)
    return np.where(d > np.pi, np.abs(d - 2 * np.pi), d)


def assert_same(got, want, what=""):
    """Every field of ``(PoseState, RigPose)`` pairs: integers exact, floats within :data:`TOL`."""
    (new_g, pose_g), (new_w, pose_w) = got, want
    for name in ("clip", "started"):
        np.testing.assert_array_equal(np.asarray(getattr(new_g, name)), np.asarray(getattr(new_w, name)),
                                      err_msg=f"{what} state.{name}")
    for name in ("motion_time", "neutral_time"):
        np.testing.assert_array_equal(np.asarray(getattr(new_g, name)), np.asarray(getattr(new_w, name)),
                                      err_msg=f"{what} state.{name}")
    np.testing.assert_allclose(np.asarray(new_g.root_xz), np.asarray(new_w.root_xz), atol=TOL["root_xz"], rtol=0,
                               err_msg=f"{what} state.root_xz")
    assert _angle(new_g.heading, new_w.heading).max() <= TOL["heading"], f"{what} state.heading"
    for name in ("positions", "rotations", "orientations", "root_xz"):
        g, w = np.asarray(getattr(pose_g, name)), np.asarray(getattr(pose_w, name))
        assert g.shape == w.shape and g.dtype == w.dtype == np.float32, (what, name, g.shape, w.shape)
        np.testing.assert_allclose(g, w, atol=TOL[name], rtol=0, err_msg=f"{what} pose.{name}")
    assert _angle(pose_g.heading, pose_w.heading).max() <= TOL["heading"], f"{what} pose.heading"


def both(rig, state, fr, *, scale=None, gx=None, gh=None, refine=1, given_root=False):
    """``_pose_crowd`` compiled and with the JAX stages on one crowd frame (``fr``: the six arrays)."""
    n = fr[0].shape[0]
    sc = jnp.full((n,), rig.leg_length, jnp.float32) if scale is None else jnp.asarray(scale, jnp.float32)
    gx = jnp.zeros((n, 2), jnp.float32) if gx is None else jnp.asarray(gx, jnp.float32)
    gh = jnp.zeros((n,), jnp.float32) if gh is None else jnp.asarray(gh, jnp.float32)
    fr = [jnp.asarray(x) for x in fr]
    out = [RP._pose_crowd(rig, state, *fr, jnp.float32(DT), sc, gx, gh, given=given_root, slerp=False,
                          refine=refine, compiled=c) for c in (True, False)]
    return out


def random_rig(rig, rng, *, frames_max):
    """The built-in rig's skeleton with random clips: table rows of random (unnormalized too)
    quaternions, random root channels, clip lengths, rates, cyclic flags and neutral clip."""
    c, fmax = rig.rotations.shape[:2]
    j = rig.num_joints
    table = rng.normal(size=(c * fmax, 2, 4, j)).astype(np.float32)
    table /= np.linalg.norm(table, axis=2, keepdims=True)
    root = rng.normal(size=(c * fmax, 2, 4)).astype(np.float32)
    nf = rng.integers(1, min(frames_max, fmax) + 1, c).astype(np.int32)
    return dataclasses.replace(
        rig, table=jnp.asarray(table), root_table=jnp.asarray(root), num_frames=jnp.asarray(nf),
        fps=jnp.asarray(rng.choice([24.0, 30.0, 60.0, 120.0], c).astype(np.float32)),
        cyclic=jnp.asarray(rng.uniform(size=c) < 0.5), neutral=jnp.asarray(int(rng.integers(-1, c)), jnp.int32),
        offsets_ordered=jnp.asarray(rng.normal(size=(3, j)).astype(np.float32) * 0.2))


def random_frame(rng, n, a, c, *, p_off=0.3, p_zero=0.2):
    clip = rng.integers(0, c, (n, a)).astype(np.int32)
    clip[rng.uniform(size=(n, a)) < p_off] = -1
    tau = rng.uniform(-1.0, 4.0, (n, a)).astype(np.float32)
    w = rng.uniform(0, 1, (n, a)).astype(np.float32)
    w[rng.uniform(size=(n, a)) < p_zero] = 0.0
    neutral = np.where(rng.uniform(size=n) < 0.3, 0.0, rng.uniform(0, 0.5, n)).astype(np.float32)
    return [clip, tau, w, neutral, rng.uniform(0, 3, n).astype(np.float32), rng.uniform(0.5, 1.5, n).astype(np.float32)]


def random_state(rng, fr, a):
    clip, tau = fr[0], fr[1]
    prev_clip = np.where(rng.uniform(size=clip.shape) < 0.8, clip, rng.integers(-1, 3, clip.shape)).astype(np.int32)
    st0 = cs.pose.init_pose_state(a, clip.shape[0], root_xz=rng.normal(size=(clip.shape[0], 2)) * 3,
                                  heading=rng.uniform(-3.1, 3.1, clip.shape[0]))
    return st0._replace(started=jnp.asarray(rng.uniform(size=clip.shape[0]) < 0.8), clip=jnp.asarray(prev_clip),
                        motion_time=jnp.asarray(tau - rng.uniform(-2.0, 0.05, tau.shape).astype(np.float32)),
                        neutral_time=jnp.asarray(fr[4] - np.float32(0.02)))


# derandomize: the examples are the same every run. The two sides pick a sample's hemisphere
# from a dot product each rounds its own way, so a dot within an ulp of 0 (about one in 10^7
# of the random samples) would flip one joint's blend on one side only: a fixed draw keeps
# that chance out of the suite instead of in it once every few hundred runs.
@settings(deadline=None, max_examples=25, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), slots=st.sampled_from([1, 4]), given_root=st.booleans())
def test_random_clips_and_frames(rig, seed, slots, given_root):
    """Random tables (every clip length, rate, wrap and neutral choice), random frames and
    states (restarts, unstarted characters, negative and past-the-end times, zero weights)."""
    rng = np.random.default_rng(seed)
    rr = random_rig(rig, rng, frames_max=6)
    fr = random_frame(rng, N, slots, rr.rotations.shape[0])
    st0 = random_state(rng, fr, slots)
    gx, gh = rng.normal(size=(N, 2)) * 5, rng.uniform(-3.1, 3.1, N)
    sc = rng.uniform(0.5, 1.2, N)
    got, want = both(rr, st0, fr, scale=sc, gx=gx, gh=gh, given_root=given_root)
    assert_same(got, want, f"seed {seed}")


def test_equal_weights_take_the_first_sample_as_the_hemisphere(rig):
    """Slots of equal weight at a frame boundary (motion time 0: the second frames weigh 0):
    the hemisphere is the first of the tied samples' (jnp.argmax), whose signs the sum keeps."""
    rng = np.random.default_rng(9)
    rr = random_rig(rig, rng, frames_max=6)
    c = rr.rotations.shape[0]
    clip = np.stack([rng.permutation(c)[:4] for _ in range(N)]).astype(np.int32)
    fr = [clip, np.zeros((N, 4), np.float32), np.ones((N, 4), np.float32), np.zeros(N, np.float32),
          np.zeros(N, np.float32), np.ones(N, np.float32)]
    got, want = both(rr, cs.pose.init_pose_state(4, N), fr)
    assert_same(got, want, "equal weights")


def test_headings_wrap_into_minus_pi_pi(rig):
    """Characters facing just short of ±π turn across it: the next heading wraps to the other end."""
    rng = np.random.default_rng(12)
    rr = random_rig(rig, rng, frames_max=6)
    fr = random_frame(rng, N, 4, rr.rotations.shape[0], p_off=0.0, p_zero=0.0)
    st0 = random_state(rng, fr, 4)._replace(heading=jnp.asarray(np.tile([np.pi - 1e-3, -np.pi + 1e-3], N // 2),
                                                                 jnp.float32))
    got, want = both(rr, st0, fr)
    assert_same(got, want, "near ±π")
    th = np.asarray(st0.heading, np.float64)
    crossed = np.abs(np.asarray(got[0].heading, np.float64) - th) > np.pi
    assert crossed.any()  # some turned across the wrap


@pytest.mark.parametrize("refine", [0, 2])
def test_refine_steps(rig, refine):
    rng = np.random.default_rng(11)
    fr = random_frame(rng, N, 4, rig.rotations.shape[0])
    got, want = both(rig, random_state(rng, fr, 4), fr, refine=refine)
    assert_same(got, want, f"refine {refine}")


def _edge(lib, rig):
    """Named edge-case frames on the built-in clips, N characters each, A = 4."""
    walk, jump, idle = lib.index("walk"), lib.index("jump"), lib.index("idle")
    walk_len = float(np.asarray(rig.num_frames)[walk] / np.asarray(rig.fps)[walk])
    jump_len = float(np.asarray(rig.num_frames)[jump] / np.asarray(rig.fps)[jump])
    ones, zeros = np.ones(N, np.float32), np.zeros(N, np.float32)
    none = np.full((N, 4), -1, np.int32)
    z4 = np.zeros((N, 4), np.float32)

    def frame(clip=None, tau=None, w=None, neutral=zeros, ntime=zeros):
        return [none if clip is None else np.asarray(clip, np.int32), z4 if tau is None else np.asarray(tau, np.float32),
                z4 if w is None else np.asarray(w, np.float32), np.asarray(neutral, np.float32),
                np.asarray(ntime, np.float32), ones]

    one_slot = none.copy()
    one_slot[:, 2] = walk
    w_one = z4.copy()
    w_one[:, 2] = 1.0
    spread = np.linspace(-2 * walk_len, 3 * walk_len, N, dtype=np.float32)
    wrap_tau = z4.copy()
    wrap_tau[:, 2] = spread
    ends = np.concatenate([np.linspace(-0.5, 0.0, N // 2), np.linspace(jump_len - 0.05, jump_len + 1, N - N // 2)])
    end_clip = none.copy()
    end_clip[:, 0] = jump
    end_tau = z4.copy()
    end_tau[:, 0] = ends
    w_end = z4.copy()
    w_end[:, 0] = 1.0
    mixed = np.array([[walk, jump, idle, -1]] * N, np.int32)
    return {
        "zero weights (no neutral weight either)": frame(clip=mixed, tau=np.full((N, 4), 0.3)),
        "neutral only": frame(neutral=ones, ntime=np.linspace(0, 5, N)),
        "nothing playing, neutral weight 0": frame(),
        "one slot": frame(clip=one_slot, tau=wrap_tau * 0 + 0.4, w=w_one),
        "cyclic wrap (negative and past the period)": frame(clip=one_slot, tau=wrap_tau, w=w_one,
                                                             neutral=ones * 0.25, ntime=spread),
        "clip ends (before 0, at and past the last frame)": frame(clip=end_clip, tau=end_tau, w=w_end),
        "negative weights": frame(clip=mixed, tau=np.full((N, 4), 0.7), w=np.tile([-1.0, 0.5, 2.0, 1.0], (N, 1)),
                                  neutral=-ones),
        "clip ids past the library": frame(clip=np.full((N, 4), len(lib) + 5), tau=np.full((N, 4), 0.2),
                                           w=np.full((N, 4), 0.5)),
    }


@pytest.mark.parametrize("case", ["zero weights (no neutral weight either)", "neutral only",
                                  "nothing playing, neutral weight 0", "one slot",
                                  "cyclic wrap (negative and past the period)",
                                  "clip ends (before 0, at and past the last frame)", "negative weights",
                                  "clip ids past the library"])
def test_edge_cases(lib, rig, case):
    fr = _edge(lib, rig)[case]
    rng = np.random.default_rng(5)
    started = cs.pose.init_pose_state(4, N)
    st1 = random_state(rng, fr, 4)
    for what, st0 in (("fresh state", started), ("started state", st1)):
        got, want = both(rig, st0, fr)
        assert_same(got, want, f"{case}, {what}")
    # and without a neutral clip in the rig
    got, want = both(dataclasses.replace(rig, neutral=jnp.asarray(-1, jnp.int32)), st1, fr)
    assert_same(got, want, f"{case}, no neutral clip")


def test_a_synchronized_timeline_on_both(lib, rig):
    """A walk → run → hop timeline through ``pose_frames`` (the scan) on both backends,
    state carried frame to frame: the compiled stage does not drift from the JAX one."""
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0, fade_out=0.3), cs.Stop(1.0, 0),
             cs.Start(1.0, 1, "run", fade_in=0.3, fade_out=0.3), cs.Start(2.0, 2, "hop_left", fade_in=0.2)]
    tl = cs.synchronize(lib, sched, duration=3.0, fps=60.0, max_actions=4)
    st0 = cs.pose.init_pose_state(4)
    got = cs.pose.pose_frames(rig, st0, tl, DT, backend="cpu")
    want = cs.pose.pose_frames(rig, st0, tl, DT, backend="xla")
    assert_same(got, want, "timeline")
    assert float(np.abs(np.asarray(got[1].root_xz)).max()) > 1.0  # the root walked off


@pytest.mark.mocap
def test_captures_on_both(mocap_dir):
    """Real CMU captures (31 joints, three clips, two cyclic) in a crowd of random frames,
    ten frames with the state carried."""
    names = ("02_01.bvh", "02_02.bvh", "02_03.bvh")
    clips = [cs.motion.detect_phases(cs.motion.read_bvh(mocap_dir / "cmu_mb2" / nm), cyclic=i < 2, name=f"c{i}")
             for i, nm in enumerate(names)]
    library = cs.ClipLibrary(clips, neutral="c0")
    rig = cs.pose.make_rig_library(library)
    assert rig.num_joints > 18
    rng = np.random.default_rng(2)
    fr = random_frame(rng, N, 4, len(clips))
    sa = sb = cs.pose.init_pose_state(4, N)
    for k in range(10):
        cur = [fr[0], fr[1] + np.float32(k * DT), *fr[2:]]
        (sa, pa), (sb, pb) = [RP._pose_crowd(rig, s, *[jnp.asarray(x) for x in cur], jnp.float32(DT),
                                             jnp.full((N,), rig.leg_length, jnp.float32), jnp.zeros((N, 2)),
                                             jnp.zeros((N,)), given=False, slerp=False, refine=1, compiled=c)
                              for s, c in ((sa, True), (sb, False))]
        assert_same((sa, pa), (sb, pb), f"capture frame {k}")


def test_auto_chooses_the_compiled_stage_on_the_cpu(rig, monkeypatch):
    fr = types.SimpleNamespace(clip=np.full((2, 4), -1, np.int32), motion_time=np.zeros((2, 4), np.float32),
                               weight=np.zeros((2, 4), np.float32), neutral=np.ones(2, np.float32),
                               neutral_time=np.zeros(2, np.float32))
    st0 = cs.pose.init_pose_state(4, 2)

    def text(**kw):
        return str(jax.make_jaxpr(lambda s: cs.pose.pose_frame(rig, s, fr, DT, **kw))(st0))

    assert F.POSE_TARGET in text()
    assert F.POSE_TARGET in text(backend="cpu")
    assert F.POSE_TARGET not in text(backend="xla")
    assert F.POSE_TARGET not in text(slerp=True)  # slerp runs the JAX stages
    monkeypatch.setenv("CROWDSYNC_FAST", "0")
    assert F.POSE_TARGET not in text()


def test_backend_errors_name_the_value(rig):
    fr = types.SimpleNamespace(clip=np.full((2, 4), -1, np.int32), motion_time=np.zeros((2, 4), np.float32),
                               weight=np.zeros((2, 4), np.float32), neutral=np.ones(2, np.float32),
                               neutral_time=np.zeros(2, np.float32))
    st0 = cs.pose.init_pose_state(4, 2)
    with pytest.raises(ValueError, match="backend: 'gpu' is not one of"):
        cs.pose.pose_frame(rig, st0, fr, DT, backend="gpu")
    with pytest.raises(ValueError, match="backend: 'cpu' cannot pose this frame: slerp=True"):
        cs.pose.pose_frame(rig, st0, fr, DT, backend="cpu", slerp=True)
    assert F.pose_supports(17, 18) and F.pose_supports(4, 300) and F.pose_supports(16, 256) is None


def test_gradients_are_the_jax_stages(rig):
    """The compiled stage differentiates through the JAX stages' VJP: the same gradient."""
    rng = np.random.default_rng(4)
    fr = random_frame(rng, 4, 4, rig.rotations.shape[0], p_off=0.0, p_zero=0.0)
    st0 = random_state(rng, fr, 4)

    def loss(weight, scale, compiled):
        args = [jnp.asarray(fr[0]), jnp.asarray(fr[1]), weight, *[jnp.asarray(x) for x in fr[3:]]]
        new, pose = RP._pose_crowd(rig, st0, *args, jnp.float32(DT), scale, jnp.zeros((4, 2)), jnp.zeros(4),
                                   given=False, slerp=False, refine=1, compiled=compiled)
        return jnp.sum(pose.positions ** 2) + jnp.sum(new.root_xz)

    w, sc = jnp.asarray(fr[2]), jnp.full((4,), 0.9, jnp.float32)
    ga = jax.grad(loss, argnums=(0, 1))(w, sc, True)
    gb = jax.grad(loss, argnums=(0, 1))(w, sc, False)
    for a, b in zip(ga, gb):
        assert np.abs(np.asarray(b)).max() > 0
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-6)
