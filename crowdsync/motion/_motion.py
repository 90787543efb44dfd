"""Captured or generated motion as world joint positions, and its joint rotations.

A :class:`Motion` is what the readers (BVH, ASF/AMC) and the built-in generator produce:
per-frame world positions of every joint, in metres, Y up, with the skeleton's hierarchy
and the joints that make the feet. The readers and the generator also give the same
motion as rotations: each joint's local rotation relative to its parent (quaternions
``(x, y, z, w)``, see :mod:`crowdsync._geometry.quat`) and each joint's rest offset in its
parent's frame, with the root following ``positions[:, root]``; forward kinematics of those
reproduces ``positions`` (:func:`crowdsync._geometry.rig.rotations_fk`).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class FootJoints:
    """Joint indices of the legs and feet (``-1`` where a skeleton has no such joint).

    Attributes:
      left_hip, left_knee, left_ankle, left_toe: joints of the left leg.
      right_hip, right_knee, right_ankle, right_toe: joints of the right leg.
    """

    left_hip: int
    left_knee: int
    left_ankle: int
    left_toe: int
    right_hip: int
    right_knee: int
    right_ankle: int
    right_toe: int

    def foot(self, side: str) -> tuple[int, ...]:
        """The contact joints (ankle, and toe where there is one) of ``"left"`` or ``"right"``."""
        if side == "left":
            j = (self.left_ankle, self.left_toe)
        elif side == "right":
            j = (self.right_ankle, self.right_toe)
        else:
            raise ValueError(f"side: expected 'left' or 'right', got {side!r}")
        return tuple(i for i in j if i >= 0)


@dataclasses.dataclass(frozen=True, eq=False)
class Motion:
    """World joint positions of one clip.

    Attributes:
      name: a name for the clip (file stem by default).
      joint_names: ``J`` joint names.
      parents: ``int32[J]`` parent index of each joint, ``-1`` for the root.
      positions: ``float32[F, J, 3]`` world positions in metres, Y up.
      fps: frames per second.
      feet: the leg and foot joints, if known.
      source: the file it was read from, if any.
      rotations: ``float32[F, J, 4]`` or ``None``: each joint's local rotation relative
        to its parent's frame, unit quaternions ``(x, y, z, w)`` (the root's relative to
        the world); identity for End Sites.
      offsets: ``float32[J, 3]`` or ``None`` (given with ``rotations``): each joint's
        origin in its parent's frame in metres (the BVH ``OFFSET``, the ASF bone vector);
        the root's entry is its rest position, while its trajectory is
        ``positions[:, root]``.

    Code that changes ``positions`` must change the rotation fields the same way or drop
    them (``rotations=None, offsets=None``); a frame or joint count that does not match
    ``positions`` is refused.
    """

    name: str
    joint_names: tuple[str, ...]
    parents: np.ndarray
    positions: np.ndarray
    fps: float
    feet: FootJoints | None = None
    source: str | None = None
    rotations: np.ndarray | None = None
    offsets: np.ndarray | None = None

    def __post_init__(self):
        if (self.rotations is None) != (self.offsets is None):
            raise ValueError(f"Motion {self.name!r}: rotations and offsets come together; got "
                             f"rotations={'None' if self.rotations is None else 'an array'}, "
                             f"offsets={'None' if self.offsets is None else 'an array'}")
        if self.rotations is None:
            return
        f, j = np.shape(self.positions)[:2]
        if np.shape(self.rotations) != (f, j, 4):
            raise ValueError(f"Motion {self.name!r}: rotations: expected shape ({f}, {j}, 4) to match "
                             f"positions, got {np.shape(self.rotations)}")
        if np.shape(self.offsets) != (j, 3):
            raise ValueError(f"Motion {self.name!r}: offsets: expected shape ({j}, 3), got {np.shape(self.offsets)}")

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first frame to the last."""
        return (self.num_frames - 1) / self.fps
