"""Sampling, blending, root integration and placing poses of the normalized skeleton."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from compiles import no_compiles

from crowdsync.motion._bvh import read_bvh
from crowdsync.motion._skeleton import NormalizedMotion, find_feet, heading_of, normalize
from crowdsync.pose._positions import (
    COMMON_JOINTS,
    animate,
    animate_library,
    blend_poses,
    blend_root,
    common_joints,
    integrate_root,
    make_pose_library,
    root_path,
    sample_library,
    sample_pose,
    to_world,
)

_sample = jax.jit(sample_pose, static_argnums=2)


def _ramp(frames=5, fps=10.0, joints=2):
    """A clip whose frame f has every value equal to f (easy to interpolate by hand)."""
    f = np.arange(frames, dtype=np.float32)
    names = ("root", "left_hip", "left_knee", "left_ankle", "left_toe",
             "right_hip", "right_knee", "right_ankle", "right_toe")[:joints]
    return NormalizedMotion(
        local=np.broadcast_to(f[:, None, None], (frames, joints, 3)).copy(),
        root_velocity=np.stack([f, 2 * f], -1), heading_rate=-f, leg_length=1.0, fps=fps,
        joint_names=names, parents=(-1,) + (0,) * (joints - 1), feet=None, name="ramp")


@pytest.mark.parametrize("tau, cyclic, value", [
    (0.0, False, 0.0), (0.15, False, 1.5), (0.4, False, 4.0), (0.45, False, 4.0), (9.0, False, 4.0),
    (-1.0, False, 0.0), (0.15, True, 1.5), (0.45, True, 2.0), (0.5, True, 0.0), (0.65, True, 1.5),
    (-0.05, True, 2.0), (-0.35, True, 1.5), (50.15, True, 1.5)])
def test_sample_pose_interpolates_wraps_and_clamps(tau, cyclic, value):
    pose = _sample(_ramp(), jnp.float32(tau), cyclic)
    np.testing.assert_allclose(pose.local, np.full((2, 3), value), atol=1e-4)
    np.testing.assert_allclose(pose.root_velocity, [value, 2 * value], atol=1e-4)
    np.testing.assert_allclose(pose.heading_rate, -value, atol=1e-4)


def test_sample_pose_batches_and_traced_cyclic():
    clip = _ramp()
    taus = jnp.asarray([[0.0, 0.15, 0.45], [0.5, -0.05, 0.3]], jnp.float32)
    fn = jax.jit(sample_pose)
    for cyclic, expect in ((True, [[0, 1.5, 2], [0, 2, 3]]), (False, [[0, 1.5, 4], [4, 0, 3]])):
        pose = fn(clip, taus, jnp.asarray(cyclic))
        assert pose.local.shape == (2, 3, 2, 3) and pose.root_velocity.shape == (2, 3, 2)
        np.testing.assert_allclose(pose.local[..., 0, 0], expect, atol=1e-4)
    # A single-frame clip is a constant pose.
    one = _ramp(frames=1)
    for cyclic in (True, False):
        np.testing.assert_allclose(fn(one, taus, cyclic).local, 0.0)


@pytest.fixture(scope="module")
def walks(mocap_dir):
    return [normalize(read_bvh(mocap_dir / f"cmu_mb2/{t}.bvh")) for t in ("02_01", "02_02")]


@pytest.mark.mocap
def test_sample_pose_hits_frames(walks):
    w = walks[0]
    frames = np.array([0, 1, 17, w.num_frames - 1])
    pose = _sample(w, jnp.asarray(np.append(frames, 17.5) / w.fps, jnp.float32), False)
    np.testing.assert_allclose(pose.local[:-1], w.local[frames], atol=1e-5)
    np.testing.assert_allclose(pose.local[-1], 0.5 * (w.local[17] + w.local[18]), atol=1e-5)


@pytest.mark.mocap
def test_blend_weights(walks):
    a, b = walks
    poses = jnp.stack([_sample(a, jnp.float32(0.3), True).local,
                       _sample(b, jnp.float32(0.7), True).local])  # [A=2, J, 3]
    np.testing.assert_array_equal(blend_poses(poses, jnp.asarray([1.0, 0.0])), poses[0])
    np.testing.assert_array_equal(blend_poses(poses, jnp.asarray([0.0, 1.0])), poses[1])
    np.testing.assert_allclose(blend_poses(poses, jnp.asarray([0.25, 0.75])),
                               0.25 * poses[0] + 0.75 * poses[1], atol=1e-6)
    # Weights are normalized; all-zero weights give a zero pose, not NaN.
    np.testing.assert_allclose(blend_poses(poses, jnp.asarray([2.0, 2.0])), 0.5 * (poses[0] + poses[1]), atol=1e-6)
    np.testing.assert_array_equal(blend_poses(poses, jnp.zeros(2)), jnp.zeros(poses.shape[1:]))
    # Batched over frames: [F, A, J, 3] with [F, A].
    many = jnp.stack([poses, poses[::-1]])
    out = blend_poses(many, jnp.asarray([[1.0, 0.0], [1.0, 0.0]]))
    np.testing.assert_array_equal(out, jnp.stack([poses[0], poses[1]]))
    vel, rate = blend_root(jnp.asarray([[1.0, 2.0], [3.0, 4.0]]), jnp.asarray([0.5, -0.5]), jnp.asarray([0.75, 0.25]))
    np.testing.assert_allclose(vel, [1.5, 2.5])
    np.testing.assert_allclose(rate, 0.25)


def test_to_world_by_hand():
    local = jnp.asarray([[[0.0, 0.5, 0.0], [1.0, 2.0, 0.0]]])  # [1, J=2, 3]: root, a joint on the left
    out = to_world(local, jnp.asarray([[10.0, 20.0]]), jnp.asarray([math.pi / 2]), jnp.asarray([2.0]))
    # Heading π/2: forward (+z) turns to +x, so the left (+x) turns to -z; scale 2.
    np.testing.assert_allclose(out[0], [[10.0, 1.0, 20.0], [10.0, 4.0, 18.0]], atol=1e-5)


def test_integrate_root_steps_match_root_path():
    rng = np.random.default_rng(0)
    vel = rng.normal(size=(50, 2)).astype(np.float32)
    rate = rng.normal(size=(50,)).astype(np.float32)
    root, heading = jax.jit(root_path)(vel, rate, 0.05, 1.3, np.asarray([1.0, -2.0], np.float32), 0.4)
    root, heading = np.asarray(root), np.asarray(heading)
    r, h = np.asarray([1.0, -2.0], np.float32), np.float32(0.4)
    step = jax.jit(integrate_root)
    for f in range(50):
        np.testing.assert_allclose(root[f], r, atol=1e-4)
        np.testing.assert_allclose([math.cos(heading[f]), math.sin(heading[f])], [math.cos(h), math.sin(h)], atol=1e-5)
        r, h = (np.asarray(x) for x in step(r, h, vel[f], rate[f], 0.05, 1.3))
    # A straight walk at 1 leg length/s, heading 0 (forward +z), with no turn.
    r, h = integrate_root(jnp.zeros(2), jnp.float32(0.0), jnp.asarray([0.0, 1.0]), jnp.float32(0.0), 0.5, 0.9)
    np.testing.assert_allclose(r, [0.0, 0.45], atol=1e-7)


@pytest.mark.mocap
def test_animate_reproduces_the_clip_and_its_speed(mocap_dir):
    m = read_bvh(mocap_dir / "cmu_mb2/02_01.bvh")
    n = normalize(m)
    f = n.num_frames
    ids = np.zeros((f, 1), np.int32)
    taus = (np.arange(f) / n.fps)[:, None].astype(np.float32)
    w = np.ones((f, 1), np.float32)
    theta0 = heading_of(m)[0]
    out = np.asarray(animate([n], ids, taus, w, 1.0 / n.fps, n.leg_length,
                             root_xz0=m.positions[0, 0, [0, 2]], heading0=theta0))
    assert out.shape == m.positions.shape
    # Same size, same start: the original motion back (float32 integration over 343 frames).
    np.testing.assert_allclose(out, m.positions, atol=1e-3)
    # The root moves forward at the clip's speed; a character twice as big goes twice as far.
    travelled = np.linalg.norm(out[-1, 0, [0, 2]] - out[0, 0, [0, 2]])
    clip = np.linalg.norm(m.positions[-1, 0, [0, 2]] - m.positions[0, 0, [0, 2]])
    assert travelled == pytest.approx(clip, rel=1e-3)
    big = np.asarray(animate([n], ids, taus, w, 1.0 / n.fps, 2 * n.leg_length))
    assert np.linalg.norm(big[-1, 0, [0, 2]] - big[0, 0, [0, 2]]) == pytest.approx(2 * clip, rel=1e-3)
    np.testing.assert_allclose(big[..., 1], 2 * m.positions[..., 1], rtol=1e-4, atol=1e-5)


@pytest.mark.mocap
def test_animate_jit_vmap_and_library(walks):
    lib = make_pose_library(walks, cyclic=[True, True])
    rng = np.random.default_rng(1)
    n, f, a = 3, 40, 2
    ids = np.tile(np.array([0, 1], np.int32), (n, f, 1))
    taus = np.cumsum(np.full((n, f, a), 1 / 120, np.float32), axis=1) + rng.uniform(0, 2, (n, 1, a)).astype(np.float32)
    weights = rng.uniform(0, 1, (n, f, a)).astype(np.float32)
    scale = np.asarray([0.8, 1.0, 1.2], np.float32)
    batched = jax.vmap(animate_library, in_axes=(None, 0, 0, 0, None, 0))(lib, ids, taus, weights, 1 / 120, scale)
    assert batched.shape == (n, f, walks[0].num_joints, 3)
    for i in range(n):
        one = animate_library(lib, ids[i], taus[i], weights[i], 1 / 120, scale[i])
        np.testing.assert_allclose(batched[i], one, atol=1e-5)
    # New values, same shapes: nothing recompiles.
    with no_compiles():
        jax.block_until_ready(animate_library(lib, ids[0], taus[0] + 1.0, weights[0] * 0.5, 1 / 60, 1.7, heading0=2.0))
    # The library samples like the clip itself (per-clip cyclic flags).
    pose = sample_library(lib, jnp.asarray([1, 0]), jnp.asarray([5.0, 0.1]))
    np.testing.assert_allclose(pose.local[0], _sample(walks[1], jnp.float32(5.0), True).local, atol=1e-5)
    np.testing.assert_allclose(pose.local[1], _sample(walks[0], jnp.float32(0.1), True).local, atol=1e-5)


@pytest.mark.mocap
def test_common_joints_mix_skeletons(mocap_dir, walks):
    daz = normalize(read_bvh(mocap_dir / "cmu_daz/135_04.bvh"))
    with pytest.raises(ValueError, match="common_joints"):
        make_pose_library([walks[0], daz])
    a, b = common_joints(walks[0]), common_joints(daz)
    assert a.joint_names == b.joint_names == COMMON_JOINTS
    assert b.local.shape == (daz.num_frames, 9, 3)
    np.testing.assert_array_equal(b.local[:, 4], daz.local[:, daz.feet.left_toe])  # the Daz toe End Site
    assert find_feet(a.joint_names, a.parents) == a.feet
    f = 30
    ids = np.tile(np.array([0, 1], np.int32), (f, 1))
    taus = np.tile((np.arange(f) / 120.0).astype(np.float32)[:, None], (1, 2))
    out = animate([a, b], ids, taus, np.full((f, 2), 0.5, np.float32), 1 / 120, 0.9)
    assert out.shape == (f, 9, 3) and np.all(np.isfinite(out))
    # The mirror of the common set swaps the legs.
    np.testing.assert_array_equal(a.mirrored().local[:, 1, 1:], a.local[:, 5, 1:])


def test_animate_validates():
    clip = _ramp()
    ok = dict(taus=np.zeros((3, 1), np.float32), weights=np.ones((3, 1), np.float32), dt=0.1, scale=1.0)
    with pytest.raises(ValueError, match="unknown clip id 1"):
        animate([clip], clip_ids=np.ones((3, 1), np.int32), **ok)
    with pytest.raises(ValueError, match=r"\[F, A\]"):
        animate([clip], np.zeros((3, 2), np.int32), **ok)
    with pytest.raises(ValueError, match="cyclic"):
        make_pose_library([clip, clip], cyclic=[True])
    with pytest.raises(ValueError, match="at least one"):
        make_pose_library([])
