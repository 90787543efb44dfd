"""USD export of posed characters (UsdSkel): one shared skeleton, an animation per character.

For film and VFX pipelines that read Universal Scene Description. The stage is in metres
(``metersPerUnit = 1``), +Y up, and runs at the export's frame rate (``timeCodesPerSecond``
and ``framesPerSecond`` both the fps; time code ``k`` is frame ``k``, ``k / fps`` seconds,
as in the glTF file). Its layout::

    class Skeleton "CrowdSkeleton"          the shared skeleton: joints, bind and rest transforms
    def Xform "Crowd"                       the default prim
        def SkelRoot "<name>"               one per character: its origin (xformOp:translate,
                                            float64) and its visibility over time
            def Skeleton "Skeleton"         inherits </CrowdSkeleton>; skel:animationSource
            def SkelAnimation "Animation"   the character's joints over time

The skeleton is defined once (a ``class`` prim that every character's ``Skeleton``
inherits): the clips' joint names as UsdSkel joint paths (``Hips/LeftUpLeg/...``), the
rest pose a translation of every joint by its rest offset times the rig's leg length and
no rotation, the bind transforms the matching world (skeleton-space) matrices. Each
character's ``SkelAnimation`` holds, per time code, the pose's local rotations (``quatf``,
signs made continuous along frames), the translations (the root joint's: its position in
the world, relative to the origin; every other joint's: its rest offset times the
character's own leg length, so characters of different sizes share the skeleton) and unit
scales. With spans (a living population), the character's ``SkelRoot`` is ``invisible``
before it enters and from the frame it leaves on, ``inherited`` (shown) in between.

Read back with ``pxr.UsdSkel`` (the joints' world transforms at every time code), the
stage gives the in-memory poses (the tests bound the difference by 0.1 mm) and passes
OpenUSD's validators (those ``usdchecker`` runs). usd-core (the optional ``usd`` extra:
``pip install "crowdsync[usd]"``) writes it.
"""

from __future__ import annotations

import os

import numpy as np

from .._geometry import quat as Q
from ._gltf import character_names, crowd_arrays, ground_origin, visibility_keys

SUFFIXES = (".usd", ".usda", ".usdc")
"""The file suffixes :func:`write_usd` writes (``.usd`` and ``.usdc`` binary, ``.usda`` text)."""


def _pxr():
    try:
        from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt
    except ImportError:
        raise ImportError('write_usd needs usd-core: pip install "crowdsync[usd]" (or pip install usd-core)') from None
    return Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt


def joint_paths(joint_names, parents) -> list[str]:
    """UsdSkel joint paths (``Hips/LeftUpLeg``): each joint's valid, sibling-unique name under its parent's.

    Args:
      joint_names: ``J`` names (made valid USD identifiers: other characters become ``_``).
      parents: ``int[J]`` parent table, parents before children.

    Returns:
      ``J`` paths.
    """
    Tf = _pxr()[2]
    paths, seen = [], set()
    for j, (name, p) in enumerate(zip(joint_names, parents)):
        base = Tf.MakeValidIdentifier(str(name))
        stem = base if p < 0 else f"{paths[p]}/{base}"
        path, n = stem, 1
        while path in seen:
            path, n = f"{stem}_{n}", n + 1
        seen.add(path)
        paths.append(path)
    return paths


def _matrices(translations) -> np.ndarray:
    """``float64[J, 4, 4]`` USD (row-vector) matrices translating by ``float[J, 3]``."""
    m = np.tile(np.eye(4), (len(translations), 1, 1))
    m[:, 3, :3] = translations
    return m


def prim_names(names) -> list[str]:
    """Each character's ``SkelRoot`` prim name: its name made a valid USD identifier (other
    characters become ``_``; the name as given goes into the prim's ``displayName``).

    Raises:
      ValueError: two names give the same prim name.
    """
    Tf = _pxr()[2]
    prims = [Tf.MakeValidIdentifier(str(n)) for n in names]
    if len(set(prims)) != len(prims):
        dup = next(str(n) for n, p in zip(names, prims) if prims.count(p) > 1)
        raise ValueError(f"names: {dup!r} is not unique as a USD prim name ({Tf.MakeValidIdentifier(dup)!r})")
    return prims


class CrowdStage:
    """An in-memory UsdSkel crowd stage (the module docstring's layout) that takes the
    characters one at a time: :func:`usd_stage` adds them all at once, and
    :func:`crowdsync.export.export_characters` a chunk of them at a time as they are posed.

    Args:
      rig: the :class:`~crowdsync.pose.RigLibrary` the poses came from.
      fps: frames per second (time code ``k`` is frame ``k``).
      frames: ``F``, the time codes ``0 .. F - 1``.
      origin: ``(x, z)`` metres on every character's ``SkelRoot`` (float64), or None.
    """

    def __init__(self, rig, fps: float, frames: int, origin=None):
        Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt = _pxr()
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps: expected > 0, got {fps!r}")
        o = ground_origin(origin)
        self.rig, self.frames, self.origin = rig, int(frames), o
        f, jn = self.frames, rig.num_joints
        parents = [int(p) for p in rig.parents]
        self.joints = Vt.TokenArray(joint_paths(rig.joint_names, parents))
        self.offsets = np.asarray(rig.offsets, np.float64)
        rest = self.offsets * float(rig.leg_length)
        rest[rig.root] = 0.0
        world = np.zeros((jn, 3))
        for j, p in enumerate(parents):                       # parents come before children
            world[j] = rest[j] + (world[p] if p >= 0 else 0.0)

        self.stage = stage = Usd.Stage.CreateInMemory()
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
        stage.SetTimeCodesPerSecond(float(fps))
        stage.SetFramesPerSecond(float(fps))
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(max(f - 1, 0))
        self.shared = stage.CreateClassPrim("/CrowdSkeleton")
        self.shared.SetTypeName("Skeleton")
        skel = UsdSkel.Skeleton(self.shared)
        skel.CreateJointsAttr(self.joints)
        skel.CreateJointNamesAttr(Vt.TokenArray([Tf.MakeValidIdentifier(str(n)) for n in rig.joint_names]))
        skel.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(_matrices(world)))
        skel.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(_matrices(rest)))
        crowd = UsdGeom.Xform.Define(stage, "/Crowd")
        stage.SetDefaultPrim(crowd.GetPrim())
        self.unit_scales = Vt.Vec3hArray.FromNumpy(np.ones((jn, 3), np.float16))

    def add(self, prim_name: str, name: str, scale: float, rotations, root, shown=None) -> None:
        """One character: its ``SkelRoot`` ``/Crowd/<prim_name>`` (``displayName`` ``name``
        where that differs), ``Skeleton`` and ``SkelAnimation``.

        Args:
          scale: its leg length in metres as posed.
          rotations: ``float[F, J, 4]`` its local rotations ``(x, y, z, w)``.
          root: ``float[F, 3]`` its root joint's world positions (relative to the origin).
          shown: :func:`crowdsync.export._gltf.visibility_keys`' ``(key frames, shown)``, or
            None (always shown).
        """
        Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt = _pxr()
        stage, rig, f, o = self.stage, self.rig, self.frames, self.origin
        jn = rig.num_joints
        root_prim = UsdSkel.Root.Define(stage, f"/Crowd/{prim_name}")
        if prim_name != name:
            root_prim.GetPrim().SetDisplayName(name)     # the name as given, where USD needed another
        if o.any():
            root_prim.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(o[0], 0.0, o[1]))
        if shown is not None:
            vis = root_prim.CreateVisibilityAttr()
            for key, on in zip(*shown):
                vis.Set(UsdGeom.Tokens.inherited if on else UsdGeom.Tokens.invisible, Usd.TimeCode(int(key)))
        sk = UsdSkel.Skeleton.Define(stage, f"/Crowd/{prim_name}/Skeleton")
        sk.GetPrim().GetInherits().AddInherit(self.shared.GetPath())
        anim = UsdSkel.Animation.Define(stage, f"/Crowd/{prim_name}/Animation")
        anim.CreateJointsAttr(self.joints)
        anim.CreateScalesAttr(self.unit_scales)
        binding = UsdSkel.BindingAPI.Apply(sk.GetPrim())
        binding.CreateAnimationSourceRel().SetTargets([anim.GetPath()])
        q = Q.quat_continuous(Q.quat_normalize(np.asarray(rotations)), axis=0).astype(np.float32)   # [F, J, 4]
        t = np.broadcast_to(self.offsets * float(scale), (f, jn, 3)).astype(np.float32)
        t[:, rig.root] = np.asarray(root)
        layer = stage.GetRootLayer()
        ta, ra = anim.CreateTranslationsAttr().GetPath(), anim.CreateRotationsAttr().GetPath()
        with Sdf.ChangeBlock():     # the samples straight into the layer (Sdf): several times faster
            for i in range(f):
                layer.SetTimeSample(ta, float(i), Vt.Vec3fArray.FromNumpy(t[i]))
                layer.SetTimeSample(ra, float(i), Vt.QuatfArray.FromNumpy(q[i]))   # (x, y, z, w): GfQuatf's

    def save(self, path) -> str:
        """Writes the stage to ``path`` (:data:`SUFFIXES`) and returns it as a string."""
        return _export(self.stage, _usd_path(path))


def _usd_path(path) -> str:
    p = os.fspath(path)
    if os.path.splitext(p)[1].lower() not in SUFFIXES:
        raise ValueError(f"path: expected a {', '.join(SUFFIXES)} file, got {p!r}")
    return p


def _export(stage, p: str) -> str:
    if not stage.GetRootLayer().Export(p):
        raise OSError(f"path: USD could not write {p!r}")
    return p


def usd_stage(rig, pose, fps: float, *, characters=None, scale=None, names=None, spans=None, origin=None):
    """The in-memory ``pxr.Usd.Stage`` that :func:`write_usd` saves (arguments: :func:`write_usd`)."""
    rot, root_pos, ids, sc = crowd_arrays(rig, pose, characters, scale)
    names = character_names(names, ids)
    prims = prim_names(names)
    if spans is not None and len(spans) != len(ids):
        raise ValueError(f"spans: expected {len(ids)} (first, stop) pairs (one per character), got {len(spans)}")
    f = rot.shape[0]
    crowd = CrowdStage(rig, fps, f, origin)
    for k, (prim_name, name, s) in enumerate(zip(prims, names, sc)):
        crowd.add(prim_name, name, s, rot[:, k], root_pos[:, k], visibility_keys(spans, k, f))
    return crowd.stage


def write_usd(path, rig, pose, fps: float, *, characters=None, scale=None, names=None, spans=None,
              origin=None) -> str:
    """Writes posed characters as a USD stage: UsdSkel, one shared skeleton (module docstring).

    Args:
      path: ``.usd`` or ``.usdc`` (binary crate) or ``.usda`` (text).
      rig: the :class:`~crowdsync.pose.RigLibrary` the poses came from.
      pose: a :class:`~crowdsync.pose.RigPose` over ``F`` frames from
        :func:`crowdsync.pose.pose_frames`: ``rotations float32[F, N, J, 4]`` (local, the
        root's in the world, ``(x, y, z, w)``) and ``positions float32[F, N, J, 3]``
        (world, metres, y up), or ``[F, J, ...]`` for one character.
      fps: frames per second (time code ``k`` is frame ``k``, at ``k / fps`` seconds).
      characters: indices into ``N`` to write (default all).
      scale: ``float[N]`` or a float: each character's leg length in metres as posed
        (default the rig's), which sets its joints' translations.
      names: one name per written character for its ``SkelRoot`` prim (default
        ``character_<i>``; made a valid USD identifier, other characters becoming ``_``,
        the name as given then in the prim's ``displayName``; unique).
      spans: ``(first, stop)`` frames per written character, the living population: the
        character is ``invisible`` before ``first`` and from ``stop`` on; default always shown.
      origin: ``(x, z)`` metres added to every character (its ``SkelRoot``'s
        ``xformOp:translate``, float64).

    Returns:
      ``path`` as a string.

    Raises:
      ValueError: bad shapes, ``fps``, ``characters``, ``scale``, names or file suffix.
      ImportError: usd-core is not installed.
    """
    p = _usd_path(path)
    stage = usd_stage(rig, pose, fps, characters=characters, scale=scale, names=names, spans=spans,
                      origin=origin)
    return _export(stage, p)
