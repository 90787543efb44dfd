"""The demo's clips: the built-in cycles, or the user's BVH files brought to one leg skeleton."""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from ... import pose as P
from ..._engine.algebra import Phase
from ..._engine.clips import ClipLibrary
from ...motion import FootJoints, builtin_library, detect_phases, extract_cycle, read_bvh


@dataclasses.dataclass(frozen=True)
class DemoClips:
    """A clip library and what the demo does with it.

    Attributes:
      library: the :class:`ClipLibrary` (with a neutral clip).
      rig: the clips as rotations, a :class:`crowdsync.pose.RigLibrary` (row = clip id).
      parents: parent of each pose joint (for drawing).
      feet: the pose skeleton's feet.
      loops: ids of the cyclic clips characters switch between (walk, run).
      shots: ids of the non-cyclic one-shots (jump, punch).
      leg_length: the characters' base leg length in metres.
      floor: height datum of the metrics (0 for the built-in clips; None: lowest foot).
      source: a description for the report.
    """

    library: ClipLibrary
    rig: P.RigLibrary
    parents: tuple[int, ...]
    feet: FootJoints
    loops: tuple[int, ...]
    shots: tuple[int, ...]
    leg_length: float
    floor: float | None
    source: str


def builtin_demo_clips() -> DemoClips:
    """The built-in clips: walk and run as loops, jump and punch as one-shots, idle neutral."""
    lib = builtin_library()
    norms = [c.poses for c in lib.clips]
    return DemoClips(
        library=lib, rig=P.make_rig_library(lib),
        parents=tuple(norms[0].parents), feet=norms[0].feet,
        loops=(lib.index("walk"), lib.index("run")), shots=(lib.index("jump"), lib.index("punch")),
        leg_length=float(norms[0].leg_length), floor=0.0, source="the built-in clips")


LOOP_MIN_SPEED = 0.5
"""Root speed (leg lengths per second) a gait cycle needs to count as locomotion."""


def load_clip(path) -> Clip:  # noqa: F821
    """Reads one BVH file and detects its phases; a walk or run cycle is cut out of a gait.

    A take with a clean gait cycle (:func:`crowdsync.motion.extract_cycle`) that alternates the
    feet (both ``RS`` and ``LS``) and moves its root at least :data:`LOOP_MIN_SPEED` leg
    lengths per second becomes a cyclic clip of that cycle (a walk, a run); any other take
    (a jump, a punch, hops in place) is used whole, non-cyclic.
    """
    path = pathlib.Path(path)
    motion = read_bvh(path)
    try:
        clip = detect_phases(extract_cycle(motion), cyclic=True, name=path.stem)
    except ValueError:
        clip = None
    if clip is not None:
        feet = {int(Phase.RS), int(Phase.LS)} <= {int(p) for p in clip.phases}
        speed = float(np.linalg.norm(np.asarray(clip.poses.root_velocity).mean(axis=0)))
        if feet and speed >= LOOP_MIN_SPEED:
            return clip
    return detect_phases(motion, cyclic=False, name=path.stem)


def user_demo_clips(folder) -> DemoClips:
    """The user's ``*.bvh`` files in ``folder`` (cyclic ones loop, the others are one-shots).

    Clips are played on the common leg joint set (:func:`crowdsync.pose.make_rig_library` with
    ``common=True``, on the built-in stand's bones) so that any skeletons can blend; the
    built-in stand is the neutral clip.

    Raises:
      ValueError: no ``.bvh`` file, or no file usable as a loop or a one-shot.
      crowdsync.motion.MotionFileError: a malformed file.
    """
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise ValueError(f"--clips: {str(folder)!r} is not a folder")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".bvh")
    if not files:
        raise ValueError(f"--clips: no .bvh files in {str(folder)!r}")
    clips = [load_clip(p) for p in files]
    idle = builtin_library()["idle"]
    names = {c.name for c in clips}
    neutral = "idle" if "idle" not in names else "crowdsync_idle"
    idle = dataclasses.replace(idle, name=neutral)
    lib = ClipLibrary(clips + [idle], capacity=len(clips) + 2, neutral=neutral)
    loops = tuple(i for i, c in enumerate(clips) if c.cyclic)
    shots = tuple(i for i, c in enumerate(clips) if not c.cyclic)
    if not loops and not shots:  # pragma: no cover - clips is never empty here
        raise ValueError(f"--clips: no usable clip in {str(folder)!r}")
    legs = [c.poses.leg_length for c in clips]
    return DemoClips(
        library=lib, rig=P.make_rig_library(lib, common=True),
        parents=P.COMMON_PARENTS, feet=P.COMMON_FEET, loops=loops, shots=shots,
        leg_length=float(np.median(legs)), floor=None,
        source=f"{len(clips)} BVH files from {folder} ({len(loops)} loops, {len(shots)} one-shots)")

