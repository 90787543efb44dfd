"""USD export (UsdSkel): read back with pxr, every joint's world transform at every time code equals
the in-memory pose within 0.1 mm and every local rotation the posed one; one shared skeleton;
metres, Y up, the frame rate; the living population's visibility; OpenUSD's validators (those
``usdchecker`` runs) find no error."""

import numpy as np
import pytest

import crowdsync as cs

pxr = pytest.importorskip("pxr", reason='usd-core missing: pip install -e ".[usd]"')

from exports import walk_run_crowd  # noqa: E402
from pxr import Usd, UsdGeom, UsdSkel, UsdValidation  # noqa: E402

READ_BACK = 1e-4   # metres: float32 joint translations and quaternions, composed in float64
ROTATION = 1e-6    # |1 - |<q_file, q_pose>||: float32 quaternions
FPS = 30.0
ORIGIN = (1000.5, -3.25)


@pytest.fixture(scope="module")
def crowd_pose():
    return walk_run_crowd([0.86, 0.7, 1.0], [[0, 0], [5, 1], [-2, 3]], [0.0, 2.0, -2.5])


@pytest.fixture(scope="module")
def written(crowd_pose, tmp_path_factory):
    rig, pose, scale = crowd_pose
    path = tmp_path_factory.mktemp("usd") / "crowd.usda"
    cs.export.write_usd(path, rig, pose, FPS, characters=[2, 0, 1], scale=scale, names=["a", "b", "c"],
                        spans=[(0, 90), (0, 90), (10, 60)], origin=ORIGIN)
    return path, Usd.Stage.Open(str(path))


def _world_joints(stage, name, frames):
    """``float64[F, J, 4, 4]`` (USD row-vector matrices) of the character's joints, through UsdSkel."""
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath(f"/Crowd/{name}"))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    skel = UsdSkel.Skeleton(stage.GetPrimAtPath(f"/Crowd/{name}/Skeleton"))
    query = cache.GetSkelQuery(skel)
    out, local = [], []
    for k in range(frames):
        t = Usd.TimeCode(k)
        w = np.array(UsdGeom.Xformable(skel).ComputeLocalToWorldTransform(t))
        out.append(np.einsum("jab,bc->jac", np.array(query.ComputeJointSkelTransforms(t)), w))
        local.append(np.array(query.ComputeJointLocalTransforms(t)))
    return np.stack(out), np.stack(local)


def test_joints_read_back_as_posed(written, crowd_pose):
    rig, pose, scale = crowd_pose
    _, stage = written
    pos = np.asarray(pose.positions, np.float64)
    rot = np.asarray(pose.rotations, np.float64)
    f = pos.shape[0]
    for name, c in (("a", 2), ("b", 0), ("c", 1)):
        world, local = _world_joints(stage, name, f)
        got = world[:, :, 3, :3]
        want = pos[:, c] + np.array([ORIGIN[0], 0.0, ORIGIN[1]])
        assert np.abs(got - want).max() <= READ_BACK, name
        # Local rotations: the matrices' rotation blocks against the pose's quaternions.
        from pxr import Gf
        q = np.array([[list(Gf.Matrix4d(*m.ravel()).ExtractRotationQuat().GetImaginary())
                       + [Gf.Matrix4d(*m.ravel()).ExtractRotationQuat().GetReal()] for m in fr]
                      for fr in local[::15]])
        dots = np.abs(np.einsum("fjc,fjc->fj", q, rot[::15, c] / np.linalg.norm(rot[::15, c], axis=-1,
                                                                                     keepdims=True)))
        assert (1.0 - dots).max() <= ROTATION, name
        # The bones' lengths are the character's: its leg length times the rig's offsets.
        bones = np.linalg.norm(local[0, :, 3, :3], axis=-1)
        off = np.linalg.norm(np.asarray(rig.offsets, np.float64), axis=-1) * float(scale[c])
        off[rig.root] = bones[rig.root]
        np.testing.assert_allclose(bones, off, atol=1e-6)


def test_one_shared_skeleton_metres_y_up_and_the_frame_rate(written, crowd_pose):
    rig, pose, _ = crowd_pose
    _, stage = written
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert stage.GetTimeCodesPerSecond() == FPS and stage.GetFramesPerSecond() == FPS
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, pose.positions.shape[0] - 1)
    assert stage.GetDefaultPrim().GetPath() == "/Crowd"
    skeletons = [p for p in stage.TraverseAll() if p.IsA(UsdSkel.Skeleton)]
    shared = [p for p in skeletons if p.IsAbstract()]
    assert [p.GetPath() for p in shared] == ["/CrowdSkeleton"]
    per_agent = [p for p in skeletons if not p.IsAbstract()]
    assert len(per_agent) == 3
    joints = list(UsdSkel.Skeleton(shared[0]).GetJointsAttr().Get())
    assert len(joints) == rig.num_joints and joints[0] == rig.joint_names[rig.root]
    for p in per_agent:
        assert p.GetInherits().GetAllDirectInherits() == ["/CrowdSkeleton"]
        # Only the binding is authored on the character's skeleton: the rest comes from the shared one.
        spec = stage.GetRootLayer().GetPrimAtPath(p.GetPath())
        assert set(spec.properties.keys()) == {"skel:animationSource"}
        assert list(UsdSkel.Skeleton(p).GetJointsAttr().Get()) == joints
        anim = UsdSkel.BindingAPI(p).GetAnimationSource()
        assert anim.IsA(UsdSkel.Animation) and list(UsdSkel.Animation(anim).GetJointsAttr().Get()) == joints


def test_the_living_population_is_visible_only_in_its_span(written):
    _, stage = written

    def shown(name, k):
        return UsdGeom.Imageable(stage.GetPrimAtPath(f"/Crowd/{name}")).ComputeVisibility(Usd.TimeCode(k))

    assert [shown("c", k) for k in (0, 9, 10, 59, 60, 89)] == ["invisible", "invisible", "inherited",
                                                                 "inherited", "invisible", "invisible"]
    assert {shown("a", k) for k in range(90)} == {"inherited"}
    # Always shown: no visibility opinion authored at all.
    assert not stage.GetPrimAtPath("/Crowd/a").GetAttribute("visibility").HasAuthoredValue()


def _validators():
    reg = UsdValidation.ValidationRegistry()
    # All that usdchecker runs on a file that is not a package: every registered validator
    # but the root-package one.
    names = [m.name for m in reg.GetAllValidatorMetadata()
             if m.name != "usdUtilsValidators:RootPackageValidator"]
    assert any("usdSkel" in n for n in names) and any("StageMetadataChecker" in n for n in names)
    return UsdValidation.ValidationContext(reg.GetOrLoadValidatorsByName(names))


@pytest.mark.parametrize("suffix", [".usda", ".usdc", ".usd"])
def test_openusd_validators_find_no_error(crowd_pose, tmp_path, suffix):
    rig, pose, scale = crowd_pose
    path = cs.export.write_usd(tmp_path / f"crowd{suffix}", rig, pose, FPS, scale=scale,
                               spans=[(0, 90), (5, 40), (30, 90)])
    stage = Usd.Stage.Open(path)
    errors = [e.GetErrorAsString() for e in _validators().Validate(stage)]
    assert errors == []
    # The same validators do find a stage's missing metadata and a skeleton binding off its schema.
    bad = Usd.Stage.CreateInMemory()
    bad.DefinePrim("/X", "Xform").CreateRelationship("skel:skeleton")
    found = " ".join(e.GetErrorAsString() for e in _validators().Validate(bad))
    assert "metersPerUnit" in found and "upAxis" in found and "SkelBindingAPI" in found


def test_bad_input_names_the_field(crowd_pose, tmp_path):
    rig, pose, scale = crowd_pose
    with pytest.raises(ValueError, match=r"path: expected a \.usd, \.usda, \.usdc file, got '.*crowd\.glb'"):
        cs.export.write_usd(tmp_path / "crowd.glb", rig, pose, FPS)
    with pytest.raises(ValueError, match=r"names: 'a b' is not unique as a USD prim name \('a_b'\)"):
        cs.export.write_usd(tmp_path / "c.usda", rig, pose, FPS, characters=[0, 1], names=["a b", "a_b"])
    with pytest.raises(ValueError, match=r"spans\[0\]: expected 0 <= first < stop <= 90, got \(5, 5\)"):
        cs.export.write_usd(tmp_path / "c.usda", rig, pose, FPS, characters=[0], spans=[(5, 5)])
    with pytest.raises(ValueError, match=r"fps: expected > 0"):
        cs.export.write_usd(tmp_path / "c.usda", rig, pose, 0.0)


def test_export_characters_adds_each_chunk_to_the_stage(tmp_path):
    # export_characters hands the USD writer a chunk of characters at a time (chunk=2 of 3:
    # the last chunk one short): crowd.usd reads back as the poses, each character's span
    # and the far origin on it, as write_usd of the same poses in one go.
    lib = cs.builtin_library()
    rig = cs.pose.make_rig_library(lib)
    sched = [cs.Start(0.0, 0, "walk", fade_in=0.0, fade_out=0.3), cs.Stop(0.6, 0),
             cs.Start(0.6, 1, "run", fade_in=0.3, fade_out=0.3)]
    tl = cs.synchronize(lib, sched, duration=1.2, fps=FPS, max_actions=2)
    fields = ("clip", "motion_time", "weight", "neutral", "neutral_time", "support")
    frames = type("Frames", (), {n: np.stack([np.roll(np.asarray(getattr(tl, n)), 6 * c, axis=0) for c in range(3)],
                                             axis=1) for n in fields})()
    f = frames.clip.shape[0]
    scale = np.array([0.8, 1.0, 0.9], np.float32)
    spans = [(0, f), (5, f), (0, 20)]
    seen = []
    written = cs.export.export_characters(rig, frames, 1.0 / FPS, tmp_path, names=["a", "b c", "d"], scale=scale,
                                          spans=spans, formats=("usd",), constraints=False, origin=ORIGIN,
                                          chunk=2, index=True, progress=lambda *a: seen.append(a))
    assert [p.name for p in written] == ["crowd.usd", "agents.csv"]
    assert [a for a in seen if a[0] == "write"] == [("write", 2, 3), ("write", 3, 3)]
    assert "crowd.usd" in (tmp_path / "agents.csv").read_text()
    _, pose = cs.pose.pose_frames(rig, cs.pose.init_pose_state(frames.clip.shape[2], 3), frames, 1.0 / FPS,
                                  scale=scale)
    one = cs.export.write_usd(tmp_path / "one.usda", rig, pose, FPS, scale=scale, names=["a", "b c", "d"],
                              spans=spans, origin=ORIGIN)
    stages = [Usd.Stage.Open(str(p)) for p in (written[0], one)]
    pos = np.asarray(pose.positions, np.float64)
    for c, name in enumerate(("a", "b_c", "d")):
        got, want = (_world_joints(s, name, f)[0][:, :, 3, :3] for s in stages)
        assert np.abs(got - want).max() <= READ_BACK, name
        assert np.abs(got - (pos[:, c] + np.array([ORIGIN[0], 0.0, ORIGIN[1]]))).max() <= READ_BACK, name
        vis = [[UsdGeom.Imageable(s.GetPrimAtPath(f"/Crowd/{name}")).ComputeVisibility(Usd.TimeCode(k))
                for k in range(f)] for s in stages]
        lo, hi = spans[c]
        assert vis[0] == vis[1] == ["inherited" if lo <= k < hi else "invisible" for k in range(f)], name
    assert stages[0].GetPrimAtPath("/Crowd/b_c").GetDisplayName() == "b c"
    with pytest.raises(ValueError, match=r"names: 'a b' is not unique as a USD prim name"):
        cs.export.export_characters(rig, frames, 1.0 / FPS, tmp_path / "bad", names=["a b", "a_b", "x"],
                                    formats=("usd",), constraints=False)
