"""crowdsync: support-phase synchronization of blended motions for crowds, on JAX.

The public API is this module; everything else is private.
"""

from . import _xla  # noqa: F401  (must run before JAX initialises its CPU backend)
from ._algebra import COMBINE_TABLE as COMBINE_TABLE
from ._algebra import Phase as Phase
from ._algebra import combine as combine
from ._algebra import combine_all as combine_all
from ._algebra import compatible as compatible
from ._crowd import Crowd as Crowd
from ._crowd import CrowdConfig as CrowdConfig
from ._engine import CharState as CharState
from ._engine import Commands as Commands
from ._engine import Frame as Frame
from ._engine import Params as Params
from ._engine import StepRecord as StepRecord
from ._motion import FootJoints as FootJoints
from ._motion import Motion as Motion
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
from ._warp import smooth_warp as smooth_warp
from ._warp import step_warp as step_warp
from ._warp import warp_tangents as warp_tangents
from ._weights import layered_weights as layered_weights

__version__ = "0.1.0"
