"""crowdsync: support-phase synchronization of blended motions for crowds, on JAX.

The public API is this module; everything else is private.
"""

from ._args import answer_early as _answer_early

_answer_early()  # the `crowdsync` command: --help and usage errors answer before JAX loads
from . import _xla  # noqa: E402, F401  (XLA flags and compile cache, before JAX computes)
from ._algebra import COMBINE_TABLE as COMBINE_TABLE
from ._algebra import Phase as Phase
from ._algebra import combine as combine
from ._algebra import combine_all as combine_all
from ._algebra import compatible as compatible
from .motion._asfamc import read_asf_amc as read_asf_amc
from .motion._bvh import MotionFileError as MotionFileError
from .motion._bvh import parse_bvh as parse_bvh
from .motion._bvh import read_bvh as read_bvh
from .motion._contacts import ContactCalibration as ContactCalibration
from .motion._contacts import calibrate_contacts as calibrate_contacts
from .motion._contacts import contact_agreement as contact_agreement
from .motion._contacts import detect_contacts as detect_contacts
from .motion._contacts import detect_phases as detect_phases
from .motion._contacts import displacement_contacts as displacement_contacts
from .motion._contacts import extract_cycle as extract_cycle
from .motion._contacts import format_phases as format_phases
from .motion._contacts import phases_from_contacts as phases_from_contacts
from .motion._contacts import plot_phases as plot_phases
from .motion._contacts import print_phases as print_phases
from .motion._contacts import soft_contacts as soft_contacts
from .motion._export import write_bvh as write_bvh
from .motion._gltf import write_gltf as write_gltf
from .motion._generate import builtin_clips as builtin_clips
from .motion._generate import builtin_contacts as builtin_contacts
from .motion._generate import builtin_library as builtin_library
from .motion._generate import builtin_motions as builtin_motions
from .motion._metrics import SkatingRatio as SkatingRatio
from .motion._metrics import SlidingSpeed as SlidingSpeed
from .motion._metrics import skating_ratio as skating_ratio
from .motion._metrics import sliding_speed as sliding_speed
from .motion._pose import COMMON_JOINTS as COMMON_JOINTS
from .motion._pose import Pose as Pose
from .motion._pose import PoseLibrary as PoseLibrary
from .motion._pose import animate as animate
from .motion._pose import animate_library as animate_library
from .motion._pose import blend_poses as blend_poses
from .motion._pose import common_joints as common_joints
from .motion._pose import integrate_root as integrate_root
from .motion._pose import make_pose_library as make_pose_library
from .motion._pose import sample_library as sample_library
from .motion._pose import sample_pose as sample_pose
from .motion._pose import to_world as to_world
from .motion._rig import local_rotations_from_positions as local_rotations_from_positions
from .motion._rig import rotations_fk as rotations_fk
from .motion._rigpose import PoseState as PoseState
from .motion._rigpose import RigLibrary as RigLibrary
from .motion._rigpose import RigPose as RigPose
from .motion._rigpose import init_pose_state as init_pose_state
from .motion._rigpose import make_rig_library as make_rig_library
from .motion._rigpose import pose_frame as pose_frame
from .motion._rigpose import pose_frames as pose_frames
from ._shard import make_mesh as make_mesh
from ._shard import shard_commands as shard_commands
from ._shard import shard_state as shard_state
from .motion._skeleton import NormalizedMotion as NormalizedMotion
from .motion._skeleton import find_feet as find_feet
from .motion._skeleton import leg_length as leg_length
from .motion._skeleton import mirror_motion as mirror_motion
from .motion._skeleton import normalize as normalize
from ._controller import LocomotionController as LocomotionController
from ._crowd import Crowd as Crowd
from ._crowd import CrowdConfig as CrowdConfig
from ._engine import CharState as CharState
from ._engine import Commands as Commands
from ._engine import Frame as Frame
from ._engine import Params as Params
from ._engine import StepRecord as StepRecord
from .motion._motion import FootJoints as FootJoints
from .motion._motion import Motion as Motion
from ._sequence import Clip as Clip
from ._sequence import ClipLibrary as ClipLibrary
from ._sequence import LibraryArrays as LibraryArrays
from ._sequence import make_clip as make_clip
from ._timeline import CommandResult as CommandResult
from ._timeline import Reset as Reset
from ._timeline import Start as Start
from ._timeline import Stop as Stop
from ._timeline import Timeline as Timeline
from ._timeline import synchronize as synchronize
from ._warp import RefineResult as RefineResult
from ._warp import acceleration_integral as acceleration_integral
from ._warp import hermite_warp as hermite_warp
from ._warp import refine_warp as refine_warp
from ._warp import smooth_warp as smooth_warp
from ._warp import step_warp as step_warp
from ._warp import warp_tangents as warp_tangents
from ._weights import layered_weights as layered_weights

__version__ = "0.1.0"
