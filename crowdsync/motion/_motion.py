"""Captured or generated motion as world joint positions (SPEC §7).

A :class:`Motion` is what the readers (BVH, ASF/AMC) and the built-in generator produce:
per-frame world positions of every joint, in metres, Y up, with the skeleton's hierarchy
and the joints that make the feet.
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
    """

    name: str
    joint_names: tuple[str, ...]
    parents: np.ndarray
    positions: np.ndarray
    fps: float
    feet: FootJoints | None = None
    source: str | None = None

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first frame to the last."""
        return (self.num_frames - 1) / self.fps
