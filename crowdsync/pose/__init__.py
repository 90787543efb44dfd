"""Posing a crowd: what a synchronized frame looks like on a skeleton.

One pose model, in rotations (sample each slot's local joint rotations, blend them with
the frame's weights, integrate the root, forward kinematics: bones at their rest lengths),
the one every exported file comes from; clips of different skeletons play together on the
common leg joint set (:func:`make_rig_library` with ``common=True``). Then the support
constraints that plant a foot while the synchronized support says it stands (two-bone IK,
releases eased out), and the foot-skating metrics that measure both. :class:`PosedCrowd` runs
a crowd's step, its pose and its constraints as one jitted call a frame.
"""

from ._rigpose import (
    PoseState as PoseState,
    RigLibrary as RigLibrary,
    RigPose as RigPose,
    init_pose_state as init_pose_state,
    make_rig_library as make_rig_library,
    pose_frame as pose_frame,
    pose_frames as pose_frames,
)
from ._positions import (
    COMMON_FEET as COMMON_FEET,
    COMMON_JOINTS as COMMON_JOINTS,
    COMMON_PARENTS as COMMON_PARENTS,
)
from ._constraints import (
    CONSTRAINED as CONSTRAINED,
    HYPEREXTENSION_M as HYPEREXTENSION_M,
    MISS_LIMIT as MISS_LIMIT,
    POP_LIMIT as POP_LIMIT,
    STRAIGHT_KNEE_DEG as STRAIGHT_KNEE_DEG,
    ConstraintParams as ConstraintParams,
    ConstraintReport as ConstraintReport,
    ConstraintState as ConstraintState,
    LegJoints as LegJoints,
    apply_support_constraints as apply_support_constraints,
    compare_locks as compare_locks,
    constrain_clip as constrain_clip,
    constrain_crowd as constrain_crowd,
    constraint_metrics as constraint_metrics,
    contact_support as contact_support,
    init_constraints as init_constraints,
    knee_angles as knee_angles,
    knee_behind as knee_behind,
    lock_costs as lock_costs,
    lock_table as lock_table,
    make_leg_joints as make_leg_joints,
)
from ._posed import (
    PosedCrowd as PosedCrowd,
    PosedFrame as PosedFrame,
    PosedState as PosedState,
)
from ._ik import (
    LegSolution as LegSolution,
    two_bone_ik as two_bone_ik,
)
from ._metrics import (
    GMD_HEIGHT as GMD_HEIGHT,
    GMD_RATE as GMD_RATE,
    GMD_SPEED as GMD_SPEED,
    GMD_WINDOW as GMD_WINDOW,
    SkatingRatio as SkatingRatio,
    SlidingSpeed as SlidingSpeed,
    foot_indices as foot_indices,
    skating_ratio as skating_ratio,
    sliding_speed as sliding_speed,
    window_mean as window_mean,
)
from .._geometry.rig import (
    local_rotations_from_positions as local_rotations_from_positions,
    rotations_fk as rotations_fk,
)
