"""crowdsync: support-phase synchronization of blended motions for crowds, on JAX.

This module is the synchronizer's public API: the phase algebra, clips, the crowd engine
(:class:`Crowd`), the per-character timeline (:func:`synchronize`), events, the warp and
the layered weights. The second audience has namespaces of its own:
:mod:`crowdsync.motion` (files to clips), :mod:`crowdsync.pose` (posing, support
constraints, foot-skating metrics), :mod:`crowdsync.tracks` (simulator tracks) and
:mod:`crowdsync.export` (BVH, glTF, play tables); :mod:`crowdsync.plot` draws, and
:mod:`crowdsync.samples` finds the sample files that ship with the package.

The names are listed, with the module each comes from, in ``crowdsync/__init__.pyi`` (what a
type checker and the documentation read). Each loads on first use, so ``import
crowdsync`` costs no JAX import and the ``crowdsync`` command answers ``--help`` and bad
arguments at once.
"""

from __future__ import annotations

import ast as _ast
import importlib as _importlib
import pathlib as _pathlib
import warnings as _warnings

from . import _xla

_xla.apply_flags()  # XLA reads its flags when JAX starts a backend: set them before anything computes

from ._version import __version__ as __version__


def _read_stub() -> dict[str, tuple[str, str]]:
    """``{public name: (module, name there)}`` from the explicit re-exports in ``__init__.pyi``."""
    tree = _ast.parse((_pathlib.Path(__file__).with_suffix(".pyi")).read_text(encoding="utf-8"))
    table = {}
    for node in tree.body:
        if isinstance(node, _ast.ImportFrom):
            for alias in node.names:
                table[alias.asname or alias.name] = ("." * node.level + (node.module or ""), alias.name)
    return table


_NAMES = _read_stub()
__all__ = sorted(n for n in _NAMES if n not in ("export", "motion", "plot", "pose", "samples", "tracks"))

# Names that lived at the top level until 0.2: they keep working, with a warning, for one
# release (removed in 0.4).
_MOVED = {
    "motion": (
        "FootJoints Motion MotionFileError parse_bvh read_bvh read_asf_amc NormalizedMotion find_feet "
        "leg_length mirror_motion normalize ContactCalibration calibrate_contacts contact_agreement "
        "detect_contacts detect_phases displacement_contacts extract_cycle format_phases "
        "phases_from_contacts plot_phases print_phases soft_contacts builtin_clips builtin_contacts "
        "builtin_motions"),
    "pose": (
        "PoseState RigLibrary RigPose init_pose_state make_rig_library pose_frame pose_frames COMMON_JOINTS "
        "ConstraintParams ConstraintReport "
        "ConstraintState LegJoints apply_support_constraints compare_locks constrain_clip "
        "constraint_metrics contact_support init_constraints lock_table make_leg_joints LegSolution "
        "two_bone_ik SkatingRatio SlidingSpeed skating_ratio sliding_speed "
        "local_rotations_from_positions rotations_fk"),
    "tracks": (
        "TrackPlay Tracks from_simulator play_tracks read_jupedsim read_tracks to_simulator "
        "tracks_from_samples write_tracks"),
    "export": "write_bvh write_gltf export_characters read_play_table write_play_table",
}
_MOVED_TO = {name: space for space, names in _MOVED.items() for name in names.split()}

# The position blend's names, top level until 0.2: no longer public (crowdsync poses in
# rotations, crowdsync.pose.pose_frames); they keep working, with a warning, for one release.
_PRIVATE = ("Pose PoseLibrary animate animate_library blend_poses common_joints integrate_root "
            "make_pose_library sample_library sample_pose to_world").split()


def __getattr__(name: str):
    if name in _NAMES:
        module, attr = _NAMES[name]
        if module == ".":  # a namespace: crowdsync.motion, crowdsync.pose, ...
            value = _importlib.import_module(f"{__name__}.{attr}")
        else:
            value = getattr(_importlib.import_module(module, __name__), attr)
        globals()[name] = value
        return value
    if name in _MOVED_TO:
        space = _MOVED_TO[name]
        _warnings.warn(f"crowdsync.{name} is now crowdsync.{space}.{name}; the top-level name is "
                       "removed in crowdsync 0.4", DeprecationWarning, stacklevel=2)
        return getattr(_importlib.import_module(f"{__name__}.{space}"), name)
    if name in _PRIVATE:
        _warnings.warn(f"crowdsync.{name} (the position blend) is no longer public: pose with "
                       "crowdsync.pose.make_rig_library and crowdsync.pose.pose_frames; the top-level name is "
                       "removed in crowdsync 0.4", DeprecationWarning, stacklevel=2)
        return getattr(_importlib.import_module(f"{__name__}.pose._positions"), name)
    raise AttributeError(f"module 'crowdsync' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*_NAMES, "__version__"])
