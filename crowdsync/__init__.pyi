# The synchronizer's public API, re-exported explicitly: what a reader, a type checker and
# the documentation see. At run time crowdsync/__init__.py reads this file and loads each
# name on first use (so `import crowdsync` and the command line start without JAX).
from . import export as export
from . import motion as motion
from . import plot as plot
from . import pose as pose
from . import samples as samples
from . import tracks as tracks
from ._engine.algebra import (
    COMBINE_TABLE as COMBINE_TABLE,
    Phase as Phase,
    combine as combine,
    combine_all as combine_all,
    compatible as compatible,
)
from ._engine.codes import (
    Anomaly as Anomaly,
    Entry as Entry,
    Footstep as Footstep,
    SlotStatus as SlotStatus,
    anomaly_flags as anomaly_flags,
)
from ._engine.clips import (
    Clip as Clip,
    ClipLibrary as ClipLibrary,
    LibraryArrays as LibraryArrays,
    make_clip as make_clip,
)
from ._engine.state import (
    CharState as CharState,
    Commands as Commands,
    CrowdState as CrowdState,
    Frame as Frame,
    Params as Params,
    StepRecord as StepRecord,
)
from ._engine.crowd import (
    Crowd as Crowd,
    CrowdConfig as CrowdConfig,
)
from ._engine.fast import (
    FastPathWarning as FastPathWarning,
    available as fast_path_available,
    reason as fast_path_reason,
)
from ._engine.population import (
    ColumnPool as ColumnPool,
)
from ._engine.events import (
    EventKind as EventKind,
    Events as Events,
    FrameEvents as FrameEvents,
    frame_events as frame_events,
    stack_events as stack_events,
    to_commands as to_commands,
)
from ._engine.timeline import (
    CommandResult as CommandResult,
    Reset as Reset,
    Start as Start,
    Stop as Stop,
    Timeline as Timeline,
    synchronize as synchronize,
)
from ._engine.warp import (
    RefineResult as RefineResult,
    acceleration_integral as acceleration_integral,
    hermite_warp as hermite_warp,
    refine_warp as refine_warp,
    smooth_warp as smooth_warp,
    step_warp as step_warp,
    warp_tangents as warp_tangents,
)
from ._engine.weights import (
    layered_weights as layered_weights,
)
from ._engine.naive import (
    naive_times as naive_times,
)
from ._engine.shard import (
    make_mesh as make_mesh,
    shard_commands as shard_commands,
    shard_state as shard_state,
)
from ._engine.controller import (
    LocomotionController as LocomotionController,
    blend_speed as blend_speed,
)
from .motion import (
    builtin_library as builtin_library,
)

__version__: str
